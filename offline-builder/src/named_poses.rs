//! Named pose files: one pose per line, `name tx ty tz qx qy qz qw` (camera-to-world, TUM
//! order); blank lines and lines starting with `#` are skipped. `plumb-build render --poses`
//! and `plumb-build build --work-poses` read them.

use std::path::Path;

use anyhow::{Context, bail};
use plumb_geometry::Pose;

/// Reads a named pose file; errors name the file and line.
pub fn read_named_poses(path: &Path) -> anyhow::Result<Vec<(String, Pose)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let at = || format!("{}:{}", path.display(), i + 1);
        let words: Vec<&str> = line.split_whitespace().collect();
        if words.len() != 8 {
            bail!("{}: expected `name tx ty tz qx qy qz qw`, found {} fields", at(), words.len());
        }
        let name = words[0];
        if name.starts_with('.') || name.contains(['/', '\\']) {
            bail!("{}: pose name {name:?} is not a plain file name", at());
        }
        let mut v = [0.0f64; 7];
        for (k, w) in words[1..].iter().enumerate() {
            v[k] = w.parse().with_context(|| format!("{}: {w:?} is not a number", at()))?;
        }
        let pose = plumb_geometry::pose::pose_from_tum(&v).with_context(|| format!("{}: non-finite value or zero quaternion", at()))?;
        out.push((name.to_string(), pose));
    }
    if out.is_empty() {
        bail!("{}: no poses", path.display());
    }
    Ok(out)
}
