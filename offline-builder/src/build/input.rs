//! Stage 0: check every input before any work, so bad input fails in seconds naming the file.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use plumb_dataset::Dataset;
use plumb_geometry::Pose;

use super::Log;
use super::cache::{Key, KeyBuilder};

/// The checked inputs.
pub struct Inputs {
    pub dataset: Dataset,
    /// One camera-to-world pose per frame, in frame order.
    pub poses: Vec<Pose>,
    pub ply: Option<PathBuf>,
    /// Hash of every input file's contents.
    pub key: Key,
}

pub fn check(dataset_dir: &Path, ply: Option<&Path>, log: &Log) -> anyhow::Result<Inputs> {
    let dataset = Dataset::open(dataset_dir)?;
    dataset.validate()?;
    // Decoding every image costs seconds; finding a truncated one after the renders costs hours.
    let bar = log.bar(dataset.frames().len() as u64, "checking images");
    for f in dataset.frames() {
        dataset.load_color(f)?;
        dataset.load_depth_m(f)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    let cam = dataset.color_camera();
    if cam.distortion.is_some_and(|d| !d.is_zero()) {
        bail!(
            "{}: the colour camera has lens distortion; renders and lifting are pinhole, undistort the keyframes first",
            dataset.root().join(plumb_dataset::DATASET_TOML_FILE).display()
        );
    }
    let mut poses = Vec::with_capacity(dataset.frames().len());
    for f in dataset.frames() {
        let Some(pose) = dataset.load_pose(f)? else {
            bail!("{}: missing (every keyframe needs a pose)", dataset.root().join(format!("{}.pose.txt", f.name)).display());
        };
        poses.push(pose);
    }
    match ply {
        Some(p) => {
            // Only the header and size here; the full read is the Gaussians stage (cached).
            check_ply_header(p)?;
        }
        None => {
            if let Some(f) = dataset.frames().iter().find(|f| f.depth_path.is_none()) {
                bail!(
                    "{}: missing (without --gaussians the Gaussians are initialised from RGB-D, so every keyframe needs depth)",
                    dataset.root().join(format!("{}.depth.png", f.name)).display()
                );
            }
        }
    }
    let mut kb = KeyBuilder::new("inputs", 1);
    for name in [plumb_dataset::COLOR_INTRINSICS_FILE, plumb_dataset::DEPTH_INTRINSICS_FILE, plumb_dataset::DATASET_TOML_FILE] {
        let p = dataset.root().join(name);
        if p.is_file() {
            kb = kb.file(&p)?;
        }
    }
    for f in dataset.frames() {
        kb = kb.file(&f.color_path)?;
        for p in [&f.depth_path, &f.pose_path].into_iter().flatten() {
            kb = kb.file(p)?;
        }
    }
    if let Some(p) = ply {
        kb = kb.file(p)?;
    }
    Ok(Inputs { dataset, poses, ply: ply.map(Path::to_path_buf), key: kb.finish() })
}

/// A 3DGS PLY must say `ply`, have a vertex element and the Gaussian fields.
fn check_ply_header(path: &Path) -> anyhow::Result<()> {
    use std::io::Read;
    let mut head = vec![0u8; 64 * 1024];
    let mut f = std::fs::File::open(path).with_context(|| format!("{}", path.display()))?;
    let n = f.read(&mut head).with_context(|| format!("{}", path.display()))?;
    let text = String::from_utf8_lossy(&head[..n]);
    let Some(end) = text.find("end_header") else {
        bail!("{}: not a PLY file (no end_header in the first 64 KiB)", path.display());
    };
    if !text.starts_with("ply") {
        bail!("{}: not a PLY file (missing 'ply' magic line)", path.display());
    }
    let header = &text[..end];
    for field in ["x", "y", "z", "f_dc_0", "opacity", "scale_0", "rot_0"] {
        if !header.lines().any(|l| l.split_whitespace().last() == Some(field) && l.starts_with("property")) {
            bail!("{}: not a 3DGS PLY (no '{field}' property)", path.display());
        }
    }
    Ok(())
}
