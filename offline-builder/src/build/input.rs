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
    // Files named like frames that are not regular files (a FIFO, a folder) are not keyframes.
    for skipped in dataset.skipped() {
        log.warn(format!("{skipped}"));
    }
    // Decoding every image costs seconds; finding a truncated one after the renders costs hours.
    let bar = log.bar(dataset.frames().len() as u64, "checking images");
    let mut depths = Vec::new();
    for f in dataset.frames() {
        let color = dataset.load_color(f)?;
        let spread = intensity_spread(&color);
        if spread < MIN_INTENSITY_SPREAD {
            bail!(
                "{}: blank image (intensity spread {spread:.2} grey levels, at least {MIN_INTENSITY_SPREAD} expected): a lens cap or a failed export; remove the frame",
                f.color_path.display()
            );
        }
        if let Some(d) = dataset.load_depth_m(f)? {
            depths.extend(d.metres.iter().step_by(97).copied().filter(|v| v.is_finite() && *v > 0.0));
        }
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
    let median_depth = (!depths.is_empty()).then(|| {
        depths.sort_by(f32::total_cmp);
        depths[depths.len() / 2] as f64
    });
    check_poses(&dataset, &poses, median_depth)?;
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
    // Version 2: depth is read registered to colour (plumb-dataset's `load_depth_in_colour`) and
    // poses are the colour camera's, so every stage computed from version-1 inputs is stale.
    let mut kb = KeyBuilder::new("inputs", 2);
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

/// Frames whose luma spread (standard deviation, grey levels of 255) is below this are blank.
const MIN_INTENSITY_SPREAD: f64 = 2.0;
/// Keyframe positions spanning more than this (metres) are not one site.
const MAX_EXTENT_M: f64 = 5_000.0;
/// Keyframes a median of more than this apart (metres) share no view.
const MAX_SPACING_M: f64 = 10.0;
/// ... nor do keyframes further apart than this many times the median sensor depth.
const MAX_SPACING_PER_DEPTH: f64 = 5.0;

/// Standard deviation of the luma over every 7th pixel.
fn intensity_spread(img: &image::RgbImage) -> f64 {
    let (mut n, mut sum, mut sq) = (0.0f64, 0.0f64, 0.0f64);
    for p in img.as_raw().chunks_exact(3).step_by(7) {
        let y = 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64;
        n += 1.0;
        sum += y;
        sq += y * y;
    }
    if n == 0.0 {
        return 0.0;
    }
    let mean = sum / n;
    (sq / n - mean * mean).max(0.0).sqrt()
}

/// Poses that cannot be a metric SLAM trajectory: two frames with the same pose (a copy or an
/// export bug), or translations in millimetres (implausible spacing or extent for metres).
fn check_poses(dataset: &Dataset, poses: &[Pose], median_depth: Option<f64>) -> anyhow::Result<()> {
    let frames = dataset.frames();
    let pose_file = |i: usize| dataset.root().join(format!("{}.pose.txt", frames[i].name));
    let centre = |i: usize| poses[i].translation.vector;
    // Same pose: sorted by x, compare neighbours within the tolerance.
    let mut order: Vec<usize> = (0..poses.len()).collect();
    order.sort_by(|&a, &b| centre(a).x.total_cmp(&centre(b).x));
    for (k, &i) in order.iter().enumerate() {
        for &j in &order[k + 1..] {
            if centre(j).x - centre(i).x > 1e-9 {
                break;
            }
            let same = (centre(i) - centre(j)).norm() <= 1e-9 && poses[i].rotation.angle_to(&poses[j].rotation) <= 1e-9;
            if same {
                let (a, b) = (i.min(j), i.max(j));
                bail!(
                    "{} and {}: the same pose for two different frames (a duplicated or mis-exported pose); every keyframe needs its own",
                    pose_file(a).display(),
                    pose_file(b).display()
                );
            }
        }
    }
    if poses.len() < 2 {
        return Ok(());
    }
    let (mut lo, mut hi) = (centre(0), centre(0));
    for i in 0..poses.len() {
        lo = lo.inf(&centre(i));
        hi = hi.sup(&centre(i));
    }
    let extent = (hi - lo).max();
    let unit = "pose.txt translations must be metres (millimetres?)";
    if extent > MAX_EXTENT_M {
        bail!("{}: keyframe positions span {extent:.0} m; {unit}", dataset.root().display());
    }
    // Median distance to the nearest other keyframe.
    let mut nearest: Vec<f64> =
        (0..poses.len()).map(|i| (0..poses.len()).filter(|&j| j != i).map(|j| (centre(i) - centre(j)).norm()).fold(f64::INFINITY, f64::min)).collect();
    nearest.sort_by(f64::total_cmp);
    let spacing = nearest[nearest.len() / 2];
    let limit = median_depth.map_or(MAX_SPACING_M, |d| MAX_SPACING_M.min(MAX_SPACING_PER_DEPTH * d.max(1.0)));
    if spacing > limit {
        let depth = median_depth.map(|d| format!(" with a median sensor depth of {d:.2} m")).unwrap_or_default();
        bail!(
            "{}: keyframes are a median {spacing:.2} m from their nearest neighbour{depth} (at most {limit:.1} m expected); {unit}",
            dataset.root().display()
        );
    }
    // With depth: the sensor's metres must carry over between neighbouring keyframes with the
    // poses as given; if they agree far better with the translations divided by 1000, the poses
    // are in millimetres (dense video, where spacing alone cannot tell).
    let mut pairs: Vec<(usize, usize)> = (0..poses.len())
        .filter_map(|i| {
            (0..poses.len()).filter(|&j| j != i).min_by(|&a, &b| (centre(i) - centre(a)).norm().total_cmp(&(centre(i) - centre(b)).norm())).map(|j| (i, j))
        })
        .collect();
    let step = pairs.len().div_ceil(MAX_DEPTH_PAIRS).max(1);
    pairs = pairs.into_iter().step_by(step).collect();
    let k = dataset.color_camera().pinhole;
    let (mut metres, mut millimetres, mut n) = (0.0, 0.0, 0usize);
    for (i, j) in pairs {
        let (Some(a), Some(b)) = (dataset.load_depth_in_colour(&frames[i])?, dataset.load_depth_in_colour(&frames[j])?) else { continue };
        metres += depth_agreement(&a, &b, &k, &poses[i], &poses[j], 1.0);
        millimetres += depth_agreement(&a, &b, &k, &poses[i], &poses[j], 1e-3);
        n += 1;
    }
    let (metres, millimetres) = (metres / n.max(1) as f64, millimetres / n.max(1) as f64);
    if millimetres > 0.3 && millimetres > 2.0 * metres {
        bail!(
            "{}: neighbouring keyframes' sensor depth agrees for {:.0} % of points with the translations divided by 1000, {:.0} % as given; {unit}",
            dataset.root().display(),
            100.0 * millimetres,
            100.0 * metres,
        );
    }
    Ok(())
}

/// Keyframe pairs whose depth is compared at most.
const MAX_DEPTH_PAIRS: usize = 8;

/// Fraction of A's depth pixels (a sparse grid) that land in B's image at B's depth (within
/// 10 %), with the poses' translations scaled by `scale`.
fn depth_agreement(a: &plumb_dataset::DepthImage, b: &plumb_dataset::DepthImage, k: &plumb_geometry::Pinhole, pa: &Pose, pb: &Pose, scale: f64) -> f64 {
    let scaled = |p: &Pose| Pose::from_parts(nalgebra::Translation3::from(p.translation.vector * scale), p.rotation);
    let b_from_a = scaled(pb).inverse() * scaled(pa);
    let (mut tried, mut agree) = (0usize, 0usize);
    for v in (0..a.height).step_by(8) {
        for u in (0..a.width).step_by(8) {
            let Some(d) = a.at(u, v) else { continue };
            let d = d as f64;
            let x = b_from_a * nalgebra::Point3::new((u as f64 - k.cx) / k.fx * d, (v as f64 - k.cy) / k.fy * d, d);
            tried += 1;
            if x.z <= 0.0 {
                continue;
            }
            let (ub, vb) = ((k.fx * x.x / x.z + k.cx).round(), (k.fy * x.y / x.z + k.cy).round());
            if ub < 0.0 || vb < 0.0 || ub >= b.width as f64 || vb >= b.height as f64 {
                continue;
            }
            if let Some(db) = b.at(ub as u32, vb as u32) {
                agree += ((db as f64 - x.z).abs() <= 0.1 * x.z) as usize;
            }
        }
    }
    if tried == 0 { 0.0 } else { agree as f64 / tried as f64 }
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
