//! 7-Scenes style folders (plumb's own layout): validated, then copied with their frame names.
//!
//! Microsoft's 7-Scenes sequences have no `camera-intrinsics.txt`; give `--intrinsics`
//! (585,585,320,240 for 7-Scenes) and it is written. A folder that has one is opened and
//! validated before anything is written; the copy is validated again.

use std::path::Path;

use anyhow::Context;
use indicatif::ProgressBar;
use plumb_dataset::{COLOR_INTRINSICS_FILE, DATASET_TOML_FILE, DEPTH_INTRINSICS_FILE, Dataset, DatasetToml};
use plumb_geometry::{Camera, OpenCvDistortion, Pinhole};

use super::Summary;

/// Copies the dataset at `src` to `out` (only the frames in `frames`, when given);
/// `intrinsics` replace (or supply) camera-intrinsics.txt and, with distortion, dataset.toml's
/// `camera.distortion`.
pub fn import(
    src: &Path,
    out: &Path,
    intrinsics: Option<(Pinhole, Option<[f64; 5]>)>,
    frames: Option<&super::FrameRanges>,
    force: bool,
    bar: &ProgressBar,
) -> anyhow::Result<Summary> {
    let has_k = src.join(COLOR_INTRINSICS_FILE).is_file();
    if has_k {
        let ds = Dataset::open(src)?;
        ds.validate()?;
    } else if intrinsics.is_none() {
        anyhow::bail!(
            "{}: missing; 7-Scenes sequences do not include it: pass --intrinsics fx,fy,cx,cy (585,585,320,240 for 7-Scenes)",
            src.join(COLOR_INTRINSICS_FILE).display()
        );
    }
    let mut names = Vec::new();
    for entry in std::fs::read_dir(src).with_context(|| format!("{}", src.display()))? {
        let entry = entry.with_context(|| format!("{}", src.display()))?;
        let Some(name) = entry.file_name().to_str().map(str::to_string) else { continue };
        let frame_file = name.starts_with("frame-") && [".color.png", ".color.jpg", ".color.jpeg", ".depth.png", ".pose.txt"].iter().any(|s| name.ends_with(s));
        let selected = || frames.is_none_or(|r| name.get(6..12).and_then(|d| d.parse::<u64>().ok()).is_some_and(|n| r.contains(n)));
        let frame_file = frame_file && selected();
        // Regular files only (links followed): a FIFO of a frame's name would block the copy.
        let wanted = frame_file || [COLOR_INTRINSICS_FILE, DEPTH_INTRINSICS_FILE, DATASET_TOML_FILE].contains(&name.as_str());
        if wanted && std::fs::metadata(entry.path()).is_ok_and(|m| m.is_file()) {
            names.push(name);
        }
    }
    names.sort();
    let meta_path = src.join(DATASET_TOML_FILE);
    let mut meta: DatasetToml = if meta_path.is_file() {
        toml::from_str(&std::fs::read_to_string(&meta_path).with_context(|| format!("{}", meta_path.display()))?)
            .with_context(|| format!("{}", meta_path.display()))?
    } else {
        DatasetToml::default()
    };
    if let Some(t) = &meta.timestamps {
        // A timestamps file lists every frame: a subset would misalign it.
        anyhow::ensure!(frames.is_none(), "--frames: {} has a timestamps file ({t}), which a frame subset would misalign", meta_path.display());
        names.push(t.clone());
    }
    if frames.is_some() && !names.iter().any(|n| n.contains(".color.")) {
        anyhow::bail!("--frames: no frame of {} is in the given ranges", src.display());
    }
    if let Some((k, d)) = intrinsics {
        // Intrinsics that do not fit the frames are refused before anything is written.
        let first = names.iter().find(|n| n.contains(".color.")).ok_or_else(|| anyhow::anyhow!("{}: no frame-XXXXXX.color.png|jpg files", src.display()))?;
        let (width, height) = super::image_size(&src.join(first))?;
        let distortion = d.map(|d| OpenCvDistortion { k1: d[0], k2: d[1], p1: d[2], p2: d[3], k3: d[4] }).filter(|d| !d.is_zero());
        Camera { width, height, pinhole: k, distortion }.validate().with_context(|| format!("--intrinsics do not fit {first} ({width}x{height})"))?;
    }
    super::prepare_out(out, src, force)?;
    bar.set_length(names.len() as u64);
    for name in &names {
        let (from, to) = (src.join(name), out.join(name));
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent).with_context(|| format!("{}", parent.display()))?;
        }
        std::fs::copy(&from, &to).with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    if let Some((k, d)) = intrinsics {
        plumb_dataset::write_intrinsics_txt(&out.join(COLOR_INTRINSICS_FILE), &k)?;
        meta.camera.distortion = d.filter(|d| d.iter().any(|v| *v != 0.0));
        meta.write(out)?;
    }
    let ds = Dataset::open(out).with_context(|| format!("the imported dataset {} does not open", out.display()))?;
    ds.validate().with_context(|| format!("the imported dataset {} does not validate", out.display()))?;
    let c = ds.color_camera();
    Ok(Summary {
        frames: ds.frames().len(),
        with_depth: ds.frames().iter().filter(|f| f.depth_path.is_some()).count(),
        with_pose: ds.frames().iter().filter(|f| f.pose_path.is_some()).count(),
        width: c.width,
        height: c.height,
    })
}
