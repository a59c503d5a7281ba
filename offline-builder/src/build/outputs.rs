//! Output paths, checked before any work: each must name a file (not a folder) in a writable
//! folder, and none may be an input (an image or anything in the dataset folder, the PLY, the
//! config) or another output. Paths are compared canonicalised, so `./x/../ds/a.png` is `ds/a.png`.

use std::path::{Path, PathBuf};

use anyhow::bail;

use super::BuildArgs;

/// One output file path: `what` is `--out` or `--report`.
fn check_file(what: &str, path: &Path) -> anyhow::Result<PathBuf> {
    let text = path.as_os_str().to_string_lossy();
    if path.is_dir() || path.file_name().is_none() {
        bail!("{}: {what} is a folder; give a file path in it (e.g. {}/site.plumb)", path.display(), text.trim_end_matches('/'));
    }
    if text.ends_with('/') {
        bail!("{}: {what} ends in '/', which names a folder; to write the file, drop the '/' ({})", path.display(), text.trim_end_matches('/'));
    }
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        bail!("{}: {what} folder does not exist", dir.display());
    }
    if path.exists() && !path.is_file() {
        bail!("{}: {what} exists and is not a regular file", path.display());
    }
    // Writable: a probe file in the folder (where the bundle's temporary file goes too).
    if let Err(e) = tempfile::Builder::new().prefix(".plumb-build-probe-").tempfile_in(&dir) {
        bail!("{}: cannot write into the {what} folder ({e})", dir.display());
    }
    if path.is_file() && std::fs::OpenOptions::new().append(true).open(path).is_err() {
        bail!("{}: {what} exists and is not writable", path.display());
    }
    plumb_dataset::resolve_path(path).ok_or_else(|| anyhow::anyhow!("{}: cannot resolve the {what} path", path.display()))
}

/// Refuses outputs that would overwrite an input or each other.
pub fn check(args: &BuildArgs) -> anyhow::Result<()> {
    let out = check_file("--out", &args.out)?;
    let report = args.report.as_deref().map(|r| check_file("--report", r).map(|c| (r, c))).transpose()?;
    let dataset = args.dataset.canonicalize().ok();
    let inputs: Vec<(&str, PathBuf)> =
        [("--gaussians", args.gaussians.as_deref()), ("--config", args.config.as_deref()), ("--work-poses", args.work_poses.as_deref())]
            .into_iter()
            .filter_map(|(what, p)| Some((what, p?.canonicalize().ok()?)))
            .collect();
    let mut outputs = vec![("--out", args.out.as_path(), out)];
    outputs.extend(report.map(|(r, c)| ("--report", r, c)));
    for (what, given, canon) in &outputs {
        if let Some(ds) = &dataset
            && canon.starts_with(ds)
        {
            bail!("{}: {what} is inside the dataset folder {}; write outputs elsewhere", given.display(), args.dataset.display());
        }
        for (input, p) in &inputs {
            if canon == p {
                bail!("{}: {what} is the {input} input; it would be overwritten", given.display());
            }
        }
    }
    if let [(_, out_given, a), (_, _, b)] = outputs.as_slice()
        && a == b
    {
        bail!("{}: --report and --out are the same file; the report would replace the bundle", out_given.display());
    }
    Ok(())
}
