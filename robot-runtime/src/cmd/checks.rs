//! Up-front checks of command-line values and output paths, so bad input is refused in
//! milliseconds with one line (exit 2) instead of after a whole replay, or never.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use plumb_dataset::resolve_path as resolved;

/// A finite number within `[lo, hi]` (`--flag` named in the refusal).
pub fn number_in(flag: &str, value: f64, lo: f64, hi: f64) -> anyhow::Result<()> {
    if value.is_finite() && value >= lo && value <= hi { Ok(()) } else { bail!("{flag} {value}: must be a finite number in [{lo}, {hi}]") }
}

/// A finite number within `(0, hi]`.
pub fn positive(flag: &str, value: f64, hi: f64) -> anyhow::Result<()> {
    if value.is_finite() && value > 0.0 && value <= hi { Ok(()) } else { bail!("{flag} {value}: must be a finite number in (0, {hi}]") }
}

/// The inputs a run reads, which no output may replace.
pub struct Inputs<'a> {
    pub bundle: &'a Path,
    pub config: Option<&'a Path>,
    /// The dataset folder: no output may be written inside it (it would replace or add a
    /// frame's files, e.g. a pose.txt, the ground truth).
    pub sequence: &'a Path,
}

/// Checks every output before any work: each must not be an input (canonicalised paths), nor
/// inside the sequence folder, nor the same file as another output; its folder must exist; it
/// must be a regular file or not exist yet; and the folder must accept a new file there (a
/// probe file is created and removed; an existing output is opened for writing without being
/// truncated). `outputs` pairs each flag with its path.
pub fn outputs(outputs: &[(&str, &Path)], inputs: &Inputs) -> anyhow::Result<()> {
    let bundle = resolved(inputs.bundle);
    let config = inputs.config.and_then(resolved);
    let sequence = inputs.sequence.canonicalize().ok();
    let mut seen: Vec<(&str, PathBuf)> = Vec::new();
    for &(flag, path) in outputs {
        let shown = path.display();
        let Some(out) = resolved(path) else {
            let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
            bail!("{flag} {shown}: folder {} does not exist", parent.display());
        };
        if bundle.as_ref() == Some(&out) {
            bail!("{flag} {shown}: is the bundle (--bundle); an output never replaces an input");
        }
        if config.as_ref() == Some(&out) {
            bail!("{flag} {shown}: is the config (--config); an output never replaces an input");
        }
        if let Some(seq) = &sequence
            && out.starts_with(seq)
        {
            bail!("{flag} {shown}: is inside the sequence folder {}; write outputs elsewhere", inputs.sequence.display());
        }
        if let Some((other, _)) = seen.iter().find(|(_, p)| *p == out) {
            bail!("{flag} {shown}: is also {other}; give each output its own file");
        }
        match std::fs::metadata(&out) {
            Ok(md) if md.is_file() => {
                std::fs::OpenOptions::new().write(true).open(&out).with_context(|| format!("{flag} {shown}: not writable"))?;
            }
            Ok(md) => {
                let kind = if md.is_dir() { "a directory" } else { "not a regular file" };
                bail!("{flag} {shown}: is {kind}");
            }
            Err(_) => {
                let folder = out.parent().unwrap_or(Path::new("/"));
                let probe = folder.join(format!(".plumb-run-probe-{}", std::process::id()));
                std::fs::OpenOptions::new()
                    .write(true)
                    .create_new(true)
                    .open(&probe)
                    .with_context(|| format!("{flag} {shown}: cannot create files in {}", folder.display()))?;
                let _ = std::fs::remove_file(&probe);
            }
        }
        seen.push((flag, out));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_that_are_inputs_or_unwritable_are_refused_before_any_work() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let seq = d.join("seq");
        std::fs::create_dir(&seq).unwrap();
        std::fs::write(seq.join("frame-000000.pose.txt"), "gt").unwrap();
        std::fs::write(d.join("map.plumb"), "map").unwrap();
        std::fs::write(d.join("r.toml"), "").unwrap();
        let inputs = Inputs { bundle: &d.join("map.plumb"), config: Some(&d.join("r.toml")), sequence: &seq };
        let err = |flag: &str, p: &Path| outputs(&[(flag, p)], &inputs).unwrap_err().to_string();
        assert!(err("--report", &d.join("map.plumb")).contains("is the bundle"));
        // The same file through another spelling.
        assert!(err("--poses-out", &seq.join("../map.plumb")).contains("is the bundle"));
        assert!(err("--report", &d.join("r.toml")).contains("is the config"));
        assert!(err("--poses-out", &seq.join("frame-000000.pose.txt")).contains("inside the sequence folder"));
        assert!(err("--poses-out", &seq.join("new.txt")).contains("inside the sequence folder"));
        assert!(err("--report", d).contains("is a directory"));
        assert!(err("--report", &d.join("no/such/r.json")).contains("does not exist"));
        let same = outputs(&[("--report", &d.join("o.txt")), ("--poses-out", &d.join("./o.txt"))], &inputs).unwrap_err().to_string();
        assert!(same.contains("is also --report"), "{same}");
        // Good outputs pass and nothing is left behind.
        outputs(&[("--report", &d.join("r.json")), ("--poses-out", &d.join("p.txt"))], &inputs).unwrap();
        assert!(!d.join("r.json").exists() && !d.join("p.txt").exists());
        assert_eq!(std::fs::read_dir(d).unwrap().count(), 3, "no probe file left");
        for e in [err("--report", &d.join("map.plumb")), err("--report", d)] {
            assert!(!e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn numbers_must_be_finite_and_in_range() {
        assert!(number_in("--prior-noise-m", f64::NAN, 0.0, 100.0).unwrap_err().to_string().contains("--prior-noise-m NaN: must be a finite number"));
        assert!(positive("--max-rot-deg", -1.0, 180.0).is_err());
        assert!(positive("--max-rot-deg", 0.0, 180.0).is_err());
        assert!(positive("--max-rot-deg", 1.0, 180.0).is_ok());
        assert!(number_in("--prior-noise-deg", f64::INFINITY, 0.0, 180.0).is_err());
    }
}
