//! Stage 2b: multi-view depth fusion of the keyframes' keypoints.
//!
//! A keypoint lifted by one depth image carries that image's error, which for stereo-like
//! depth grows with the square of the distance (decimetres at 8 m) and is partly correlated
//! across the image, so every pose solved from those points inherits it. The same surface
//! point is measured again by every nearby keyframe that sees it, each with its own error.
//! Here each keypoint's depth along its ray is re-estimated from those measurements:
//!
//! 1. neighbours: keyframes within `max_distance_m` looking within `max_angle_deg` of the
//!    view's direction, the nearest `max_neighbours`;
//! 2. per neighbour, the depth at which the keypoint's ray meets the surface the neighbour
//!    measured (a ray cast into its depth image: secant iterations on
//!    `f(z) = D_n(π_n(X(z))) - z_n(X(z))`, exact on slanted surfaces), and its standard
//!    deviation (`σ_n / |f'(z)|`, so grazing views count little);
//! 3. the measurements that agree with the keypoint's own depth within `gate_sigmas`
//!    (occlusions and holes do not) are averaged with it by inverse variance.
//!
//! Keyframe views keep their keypoints, descriptors and order; only the 3D points move along
//! their rays.
//!
//! Renders (stage 3) go through the same ray casts ([`fuse_render_view`]): their keypoints were
//! lifted by the depth rendered from the Gaussians, which for RGB-D-initialised Gaussians is
//! decimetres off at keypoints (splats blend across edges). That depth only seeds the search;
//! the keypoint's depth becomes the consensus of the keyframes' sensor depth, and a keypoint no
//! keyframe confirms is dropped (by default): a render adds views, never unmeasured geometry.

use std::path::PathBuf;

use nalgebra::{Point3, Vector3};
use plumb_bundle::KeypointRecord;
use plumb_dataset::DepthImage;
use plumb_geometry::{Pinhole, Pose};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cache::{Key, KeyBuilder, read_usable, write_entry};
use super::config::LiftOptions;
use super::input::Inputs;
use super::lift::{Depth, depth_at};
use super::view_file::{ViewData, ViewSet, missing_views, view_path};
use super::{StageContext, StageOutcome};

/// `[depth_fusion]` in builder.toml.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthFusionOptions {
    pub enabled: bool,
    pub max_neighbours: usize,
    pub max_distance_m: f64,
    pub max_angle_deg: f64,
    /// Sensor depth noise at view depth z: `max(depth_sigma_at_1m * z², depth_sigma_min_m)`.
    pub depth_sigma_at_1m: f64,
    pub depth_sigma_min_m: f64,
    /// A keypoint lifted by rendered depth counts this many times noisier.
    pub rendered_depth_scale: f64,
    /// A neighbour's measurement further than this many standard deviations from the
    /// keypoint's own depth is another surface (occlusion) or a bad measurement.
    pub gate_sigmas: f64,
    /// Secant iterations of the ray cast.
    pub iterations: usize,
    /// Renders: re-estimate their keypoints' depth from the keyframes' sensor depth as well.
    pub renders: bool,
    /// Standard deviation of rendered depth at a keypoint: how far from it the ray casts of a
    /// render keypoint look for the surface the keyframes measured.
    pub render_depth_sigma_m: f64,
    /// Keyframes that must agree on a render keypoint's depth (one could be an occluder).
    pub render_min_agreeing: usize,
    /// Drop render keypoints the keyframes do not confirm (else they keep the rendered depth).
    pub drop_unconfirmed_renders: bool,
    /// With `drop_unconfirmed_renders`: a render keypoint's ray casts start from the rendered
    /// depth where alpha is at least this (instead of `lift.min_alpha`). Trained Gaussians are
    /// semi-transparent, so alpha 0.9 dropped most keypoints of their renders; the start only
    /// seeds the search, the keyframes' sensor depth decides.
    pub render_seed_min_alpha: f32,
}

impl Default for DepthFusionOptions {
    fn default() -> Self {
        Self {
            enabled: true,
            max_neighbours: 8,
            max_distance_m: 6.0,
            max_angle_deg: 60.0,
            depth_sigma_at_1m: 0.0015,
            depth_sigma_min_m: 0.005,
            rendered_depth_scale: 2.0,
            gate_sigmas: 3.0,
            iterations: 4,
            renders: true,
            render_depth_sigma_m: 0.25,
            render_min_agreeing: 2,
            drop_unconfirmed_renders: true,
            render_seed_min_alpha: 0.5,
        }
    }
}

impl DepthFusionOptions {
    fn sigma(&self, z: f64) -> f64 {
        (self.depth_sigma_at_1m * z * z).max(self.depth_sigma_min_m)
    }
}

/// What the fusion did over all keyframes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct FusionStats {
    pub keypoints: u64,
    /// Keypoints whose depth at least one neighbour measured (and agreed with).
    pub fused: u64,
    /// Mean agreeing neighbours per fused keypoint.
    pub mean_measurements: f64,
    /// Median |change of depth| of the fused keypoints, metres.
    pub median_shift_m: f64,
}

/// Everything this stage reads from the build configuration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Config {
    pub fusion: DepthFusionOptions,
    /// Depth validity and edge rules (shared with lifting).
    pub lift: LiftOptions,
}

pub fn key(cfg: &Config, keyframes: Key, inputs: Key) -> Key {
    KeyBuilder::new("depth-fusion", 1).config(cfg).key(keyframes).key(inputs).finish()
}

/// One keyframe's camera and depth as the ray cast sees them.
struct DepthView {
    world_to_cam: Pose,
    depth: DepthImage,
}

/// Every keyframe's sensor depth (None for a frame without) and pose, for the ray casts.
pub struct KeyframeDepths {
    views: Vec<Option<DepthView>>,
    poses: Vec<Pose>,
    color_k: Pinhole,
    depth_k: Pinhole,
}

impl KeyframeDepths {
    /// Loads the dataset's depth images; None when it has none.
    pub fn load(inputs: &Inputs) -> anyhow::Result<Option<Self>> {
        let ds = &inputs.dataset;
        let depths: Vec<Option<DepthImage>> = ds.frames().iter().map(|f| ds.load_depth_in_colour(f)).collect::<Result<_, _>>()?;
        if depths.iter().all(Option::is_none) {
            return Ok(None);
        }
        let views = depths.into_iter().zip(&inputs.poses).map(|(d, p)| d.map(|depth| DepthView { world_to_cam: p.inverse(), depth })).collect();
        Ok(Some(Self { views, poses: inputs.poses.clone(), color_k: ds.color_camera().pinhole, depth_k: ds.color_camera().pinhole }))
    }
}

/// Fuses the keyframes in `kf` (one file per dataset frame); returns them unchanged (same key)
/// when the stage is off or the dataset has no depth.
pub fn run(cfg: &Config, inputs: &Inputs, kf: ViewSet, ctx: &StageContext) -> anyhow::Result<(ViewSet, Option<FusionStats>)> {
    if !cfg.fusion.enabled {
        return Ok((kf, None));
    }
    let ds = &inputs.dataset;
    let key = key(cfg, kf.key, inputs.key);
    let dir = ctx.cache.stage_dir("depth-fusion", key)?;
    let files: Vec<PathBuf> = ds.frames().iter().map(|f| view_path(&dir, &f.name)).collect();
    let stats_file = dir.join("fusion-stats");
    let todo = missing_views(&files, ctx.log);
    let cached_stats = read_usable(&stats_file, ctx.log, |b| Ok(serde_json::from_slice::<FusionStats>(b)?));
    if let (true, Some(stats)) = (todo.is_empty(), cached_stats) {
        return Ok((ViewSet { key, files, outcome: StageOutcome::Cached }, Some(stats)));
    }
    let Some(kd) = KeyframeDepths::load(inputs)? else {
        ctx.log.line("depth fusion: the dataset has no depth, keypoints kept as lifted");
        // Under this stage's key all the same, as `stage_keys` predicts it.
        return Ok((ViewSet { key, files: kf.files, outcome: kf.outcome }, None));
    };
    let bar = ctx.log.bar(ds.frames().len() as u64, "depth fusion: keypoints across keyframes");
    // All views, also those already fused, for the totals (a view is cheap to redo).
    let results: Vec<anyhow::Result<ViewFusion>> = (0..files.len())
        .into_par_iter()
        .map(|i| {
            let mut view = ViewData::read(&kf.files[i])?;
            let neighbours = neighbours_near(&inputs.poses[i], Some(i), &kd, &cfg.fusion);
            let mut shifts = Vec::new();
            let mut measurements = 0;
            for k in &mut view.keypoints {
                if let Some((shift, n)) = fuse_keypoint(k, &view.pose, &neighbours, &kd, cfg) {
                    shifts.push(shift);
                    measurements += n;
                }
            }
            write_entry(&files[i], &view.to_bytes())?;
            bar.inc(1);
            Ok(ViewFusion { keypoints: view.keypoints.len(), shifts, measurements })
        })
        .collect();
    bar.finish_and_clear();
    let mut stats = FusionStats::default();
    let mut all_shifts = Vec::new();
    let mut total_measurements = 0.0;
    for r in results {
        let v = r?;
        stats.keypoints += v.keypoints as u64;
        total_measurements += v.measurements as f64;
        all_shifts.extend(v.shifts);
    }
    stats.fused = all_shifts.len() as u64;
    stats.mean_measurements = if stats.fused > 0 { total_measurements / stats.fused as f64 } else { 0.0 };
    if !all_shifts.is_empty() {
        let mid = all_shifts.len() / 2;
        stats.median_shift_m = *all_shifts.select_nth_unstable_by(mid, f64::total_cmp).1;
    }
    write_entry(&stats_file, &serde_json::to_vec(&stats)?)?;
    let outcome = if todo.len() == files.len() { StageOutcome::Computed } else { StageOutcome::Resumed };
    Ok((ViewSet { key, files, outcome }, Some(stats)))
}

/// One view's part of the totals.
struct ViewFusion {
    keypoints: usize,
    /// |depth change| of each fused keypoint.
    shifts: Vec<f64>,
    measurements: usize,
}

/// The nearest keyframes (with depth, other than `exclude`) within range of a view at `pose`
/// that look roughly the same way.
fn neighbours_near(pose: &Pose, exclude: Option<usize>, kd: &KeyframeDepths, opts: &DepthFusionOptions) -> Vec<usize> {
    let c = pose.translation.vector;
    let dir = pose.rotation * Vector3::z();
    let cos_max = opts.max_angle_deg.to_radians().cos();
    let poses = &kd.poses;
    let mut near: Vec<(f64, usize)> = (0..poses.len())
        .filter(|&j| Some(j) != exclude && kd.views[j].is_some())
        .filter_map(|j| {
            let d = (poses[j].translation.vector - c).norm();
            let cos = (poses[j].rotation * Vector3::z()).dot(&dir);
            (d <= opts.max_distance_m && cos >= cos_max).then_some((d, j))
        })
        .collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0));
    near.into_iter().take(opts.max_neighbours).map(|(_, j)| j).collect()
}

/// Moves keypoint `k` (of a view at `pose`) along its ray to the fused depth; returns the
/// |depth change| and the number of agreeing measurements, or None when none agreed.
fn fuse_keypoint(k: &mut KeypointRecord, pose: &Pose, neighbours: &[usize], kd: &KeyframeDepths, cfg: &Config) -> Option<(f64, usize)> {
    let opts = &cfg.fusion;
    let (z0, at) = keypoint_ray(k, pose, &kd.color_k)?;
    let own_scale = if k.flags & KeypointRecord::FROM_SENSOR_DEPTH != 0 { 1.0 } else { opts.rendered_depth_scale };
    let own_sigma = opts.sigma(z0) * own_scale;
    let (mut wsum, mut zsum) = (1.0 / (own_sigma * own_sigma), z0 / (own_sigma * own_sigma));
    let mut agreeing = 0;
    let reach = 4.0 * opts.gate_sigmas * own_sigma;
    for &j in neighbours {
        let Some(v) = kd.views[j].as_ref() else { continue };
        let Some((z, sigma)) = ray_cast(&at, z0, own_sigma, reach, v, &kd.depth_k, cfg) else { continue };
        if (z - z0).abs() > opts.gate_sigmas * (sigma * sigma + own_sigma * own_sigma).sqrt() {
            continue;
        }
        wsum += 1.0 / (sigma * sigma);
        zsum += z / (sigma * sigma);
        agreeing += 1;
    }
    if agreeing == 0 {
        return None;
    }
    let z = zsum / wsum;
    let p = at(z);
    k.point = [p.x as f32, p.y as f32, p.z as f32];
    Some(((z - z0).abs(), agreeing))
}

/// A keypoint's view depth (its point's offset from the camera along the optical axis, no
/// inverse per keypoint) and its ray in the view, `X(z) = pose * (ray * z)`.
fn keypoint_ray<'a>(k: &KeypointRecord, pose: &'a Pose, color_k: &Pinhole) -> Option<(f64, impl Fn(f64) -> Point3<f64> + 'a)> {
    let point = Point3::new(k.point[0] as f64, k.point[1] as f64, k.point[2] as f64);
    let z0 = (pose.rotation * Vector3::z()).dot(&(point.coords - pose.translation.vector));
    if z0.is_nan() || z0 <= 0.0 {
        return None;
    }
    let ray = Vector3::new((k.x as f64 - color_k.cx) / color_k.fx, (k.y as f64 - color_k.cy) / color_k.fy, 1.0);
    Some((z0, move |z: f64| pose * Point3::from(ray * z)))
}

/// Moves a render keypoint to the depth the keyframes measured along its ray: the rendered
/// depth only seeds the ray casts; the measurements that agree with their weighted median
/// (at least `render_min_agreeing` of them) are averaged by inverse variance. Returns the
/// number of agreeing keyframes, or None when too few agree.
fn fuse_render_keypoint(k: &mut KeypointRecord, pose: &Pose, neighbours: &[usize], kd: &KeyframeDepths, cfg: &Config) -> Option<usize> {
    let opts = &cfg.fusion;
    let (z0, at) = keypoint_ray(k, pose, &kd.color_k)?;
    let own_sigma = opts.render_depth_sigma_m;
    let reach = opts.gate_sigmas * own_sigma;
    let mut found: Vec<(f64, f64)> = neighbours
        .iter()
        .filter_map(|&j| kd.views[j].as_ref())
        .filter_map(|v| ray_cast(&at, z0, own_sigma, reach, v, &kd.depth_k, cfg))
        .filter(|(z, _)| (z - z0).abs() <= reach)
        .collect();
    if found.len() < opts.render_min_agreeing.max(1) {
        return None;
    }
    // Weighted median: the surface most of the weight sees (an occluder in one view is not it).
    found.sort_by(|a, b| a.0.total_cmp(&b.0));
    let weights: Vec<f64> = found.iter().map(|(_, s)| 1.0 / (s * s)).collect();
    let half = weights.iter().sum::<f64>() / 2.0;
    let mut acc = 0.0;
    let median = found.iter().zip(&weights).find(|(_, w)| {
        acc += **w;
        acc >= half
    })?;
    let (zm, sm) = *median.0;
    let agreeing: Vec<&(f64, f64)> = found.iter().filter(|(z, s)| (z - zm).abs() <= opts.gate_sigmas * (s * s + sm * sm).sqrt()).collect();
    if agreeing.len() < opts.render_min_agreeing.max(1) {
        return None;
    }
    let (wsum, zsum) = agreeing.iter().fold((0.0, 0.0), |(w, zs), (z, s)| (w + 1.0 / (s * s), zs + z / (s * s)));
    let p = at(zsum / wsum);
    k.point = [p.x as f32, p.y as f32, p.z as f32];
    k.flags |= KeypointRecord::FROM_SENSOR_DEPTH;
    Some(agreeing.len())
}

/// What [`fuse_render_view`] did to one render.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RenderFusion {
    /// Keypoints whose depth now comes from the keyframes' sensor depth.
    pub confirmed: usize,
    /// Keypoints no keyframe confirmed, dropped with their descriptors.
    pub dropped: usize,
}

/// Re-estimates a render's keypoint depths from the keyframes' sensor depth (see the module
/// doc). Confirmed keypoints count as sensor-lifted in the view's lifting totals; dropped ones
/// as having no trustworthy depth.
pub fn fuse_render_view(view: &mut ViewData, kd: &KeyframeDepths, cfg: &Config) -> RenderFusion {
    // The same neighbours as a keyframe's. (Keyframes of any direction that see the point
    // from within 60 deg of the render's ray confirmed 24 % more keypoints, and renders, but
    // their points were worse: 75 against 81 % of held-out hall queries within 0.5 deg / 2 cm.)
    let neighbours = neighbours_near(&view.pose, None, kd, &cfg.fusion);
    let pose = view.pose;
    let mut keep = Vec::with_capacity(view.keypoints.len());
    let mut out = RenderFusion::default();
    for k in &mut view.keypoints {
        let confirmed = fuse_render_keypoint(k, &pose, &neighbours, kd, cfg).is_some();
        out.confirmed += confirmed as usize;
        keep.push(confirmed || !cfg.fusion.drop_unconfirmed_renders);
    }
    if keep.iter().any(|k| !k) {
        let dim = view.dim;
        let mut i = 0;
        view.keypoints.retain(|_| {
            i += 1;
            keep[i - 1]
        });
        let descriptors = view.descriptors.chunks_exact(dim.max(1)).zip(&keep).filter(|(_, k)| **k).flat_map(|(d, _)| d.iter().copied()).collect();
        view.descriptors = descriptors;
        out.dropped = keep.iter().filter(|k| !**k).count();
    }
    let s = &mut view.stats;
    s.from_render = s.from_render.saturating_sub((out.confirmed + out.dropped) as u64);
    s.from_sensor += out.confirmed as u64;
    s.dropped_no_depth += out.dropped as u64;
    out
}

/// Where the ray `at(z)` meets the surface neighbour `v` measured, as the view depth z of the
/// keypoint's own view, with its standard deviation; None when the neighbour has no valid
/// depth there or the ray runs along its surface.
/// `step` is the secant's first step, `reach` how far from z0 it may go (further is another surface).
fn ray_cast(at: &impl Fn(f64) -> Point3<f64>, z0: f64, step: f64, reach: f64, v: &DepthView, k: &Pinhole, cfg: &Config) -> Option<(f64, f64)> {
    let opts = &cfg.fusion;
    // f(z) = measured - predicted depth in the neighbour at the ray's point.
    let f = |z: f64| -> Option<(f64, f64)> {
        let pc = v.world_to_cam * at(z);
        if pc.z.is_nan() || pc.z <= 1e-3 {
            return None;
        }
        let (u, w) = (k.fx * pc.x / pc.z + k.cx, k.fy * pc.y / pc.z + k.cy);
        match depth_at(u as f32, w as f32, v.depth.width, v.depth.height, &cfg.lift, |x, y| v.depth.at(x, y)) {
            Depth::Ok(d) => Some((d as f64 - pc.z, d as f64)),
            _ => None,
        }
    };
    let (mut za, mut zb) = (z0, z0 + step.max(1e-3));
    let (mut fa, measured) = f(za)?;
    let (mut fb, _) = f(zb)?;
    let mut slope = (fb - fa) / (zb - za);
    for _ in 0..opts.iterations {
        if slope.is_nan() || slope.abs() <= 1e-6 {
            return None;
        }
        let zn = zb - fb / slope;
        // Never further than the gate would accept anyway: a step that far is another surface.
        if zn.is_nan() || (zn - z0).abs() > reach {
            return None;
        }
        (za, fa) = (zb, fb);
        zb = zn;
        fb = f(zb)?.0;
        if (zb - za).abs() < 1e-5 {
            break;
        }
        slope = (fb - fa) / (zb - za);
    }
    let sigma = opts.sigma(measured) / slope.abs().max(1e-6);
    Some((zb, sigma))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::build::lift::LiftStats;
    use crate::build::view_file::ACCEPTED;
    use rand::{Rng, SeedableRng};

    /// A wall at world z = 5 seen by cameras along x, each depth image with its own noise.
    fn wall_depth(pose: &Pose, k: &Pinhole, w: u32, h: u32, sigma: f64, rng: &mut rand_chacha::ChaCha8Rng) -> DepthImage {
        let mut metres = vec![0f32; (w * h) as usize];
        let inv = pose.inverse();
        let c = pose.translation.vector;
        for y in 0..h {
            for x in 0..w {
                let dir = pose.rotation * Vector3::new((x as f64 - k.cx) / k.fx, (y as f64 - k.cy) / k.fy, 1.0);
                let t = (5.0 - c.z) / dir.z;
                let z = (inv * Point3::from(c + dir * t)).z;
                let n: f64 = rng.random_range(-1.0..1.0) * sigma * 3f64.sqrt();
                metres[(y * w + x) as usize] = (z + n) as f32;
            }
        }
        DepthImage { width: w, height: h, metres }
    }

    fn keyframe_depths(poses: &[Pose], depths: Vec<DepthImage>, k: Pinhole) -> KeyframeDepths {
        let views = depths.into_iter().zip(poses).map(|(depth, p)| Some(DepthView { world_to_cam: p.inverse(), depth })).collect();
        KeyframeDepths { views, poses: poses.to_vec(), color_k: k, depth_k: k }
    }

    #[test]
    fn neighbours_average_the_depth_noise_of_one_view() {
        let k = Pinhole { fx: 100.0, fy: 100.0, cx: 31.5, cy: 23.5 };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let sigma = 0.05;
        let poses: Vec<Pose> = (0..9).map(|i| Pose::translation(-1.0 + 0.25 * i as f64, 0.0, 0.0)).collect();
        let depths: Vec<DepthImage> = poses.iter().map(|p| wall_depth(p, &k, 64, 48, sigma, &mut rng)).collect();
        let kd = keyframe_depths(&poses, depths.clone(), k);
        let opts = DepthFusionOptions { depth_sigma_at_1m: sigma / 25.0, depth_sigma_min_m: 0.001, ..Default::default() };
        let cfg = Config { fusion: opts, lift: LiftOptions { max_edge_ratio: 1.0, ..LiftOptions::default() } };
        let neighbours = neighbours_near(&poses[4], Some(4), &kd, &opts);
        assert_eq!(neighbours.len(), 8);
        let (mut err_before, mut err_after, mut n) = (0.0, 0.0, 0.0);
        for y in (6..42).step_by(3) {
            for x in (6..58).step_by(3) {
                let (xf, yf) = (x as f32 + 0.3, y as f32 + 0.6);
                let d = depths[4].at(x, y).unwrap() as f64;
                let ray = Vector3::new((xf as f64 - k.cx) / k.fx, (yf as f64 - k.cy) / k.fy, 1.0);
                let p = poses[4] * Point3::from(ray * d);
                let mut kp = KeypointRecord {
                    x: xf,
                    y: yf,
                    score: 1.0,
                    flags: KeypointRecord::FROM_SENSOR_DEPTH,
                    point: [p.x as f32, p.y as f32, p.z as f32],
                    reserved: 0,
                };
                err_before += (p.z - 5.0).powi(2);
                let fused = fuse_keypoint(&mut kp, &poses[4], &neighbours, &kd, &cfg);
                assert!(fused.is_some_and(|(_, m)| m >= 4), "{fused:?}");
                err_after += (kp.point[2] as f64 - 5.0).powi(2);
                n += 1.0;
            }
        }
        let (rms_before, rms_after) = ((err_before / n).sqrt(), (err_after / n).sqrt());
        assert!(rms_before > 0.8 * sigma, "{rms_before}");
        // Nine independent measurements: about a third of the noise.
        assert!(rms_after < 0.5 * rms_before, "{rms_before} -> {rms_after}");
    }

    #[test]
    fn an_occluding_neighbour_does_not_pull_the_depth() {
        let k = Pinhole { fx: 100.0, fy: 100.0, cx: 31.5, cy: 23.5 };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let poses = [Pose::identity(), Pose::translation(0.3, 0.0, 0.0)];
        let own = wall_depth(&poses[0], &k, 64, 48, 0.0, &mut rng);
        // The neighbour sees an obstacle at 2 m everywhere.
        let occluded = DepthImage { width: 64, height: 48, metres: vec![2.0; 64 * 48] };
        let kd = keyframe_depths(&poses, vec![own, occluded], k);
        let cfg = Config { fusion: DepthFusionOptions::default(), lift: LiftOptions::default() };
        let mut kp = KeypointRecord { x: 30.0, y: 20.0, score: 1.0, flags: KeypointRecord::FROM_SENSOR_DEPTH, point: [0.0, 0.0, 0.0], reserved: 0 };
        let p = Point3::new((30.0 - k.cx) / k.fx * 5.0, (20.0 - k.cy) / k.fy * 5.0, 5.0);
        kp.point = [p.x as f32, p.y as f32, p.z as f32];
        assert_eq!(fuse_keypoint(&mut kp, &poses[0], &[1], &kd, &cfg), None);
        assert_eq!(kp.point[2], 5.0);
    }

    #[test]
    fn a_render_keypoint_takes_the_keyframes_depth_and_an_unconfirmed_one_is_dropped() {
        let k = Pinhole { fx: 100.0, fy: 100.0, cx: 31.5, cy: 23.5 };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let poses: Vec<Pose> = (0..4).map(|i| Pose::translation(-0.6 + 0.4 * i as f64, 0.0, 0.0)).collect();
        let depths = poses.iter().map(|p| wall_depth(p, &k, 64, 48, 0.0, &mut rng)).collect();
        let kd = keyframe_depths(&poses, depths, k);
        let cfg = Config { fusion: DepthFusionOptions::default(), lift: LiftOptions { max_edge_ratio: 1.0, ..LiftOptions::default() } };
        // A render 0.3 m in front of the keyframes; the wall (world z = 5) is 4.7 m deep in it.
        let pose = Pose::translation(0.1, 0.05, 0.3);
        let lifted = |x: f32, y: f32, z: f64| {
            let p = pose * Point3::new((x as f64 - k.cx) / k.fx * z, (y as f64 - k.cy) / k.fy * z, z);
            KeypointRecord { x, y, score: 1.0, flags: 0, point: [p.x as f32, p.y as f32, p.z as f32], reserved: 0 }
        };
        // Rendered depth 18 cm too far (typical of RGB-D-initialised Gaussians), and 1.5 m off
        // (no keyframe measures a surface there).
        let keypoints = vec![lifted(30.2, 20.7, 4.88), lifted(12.6, 30.1, 6.2)];
        let stats = LiftStats { detected: 2, from_render: 2, ..LiftStats::default() };
        let mut view = ViewData { status: ACCEPTED, pose, keypoints, descriptors: vec![1.0, 2.0, 3.0, 4.0], dim: 2, stats };
        let fusion = fuse_render_view(&mut view, &kd, &cfg);
        assert_eq!(fusion, RenderFusion { confirmed: 1, dropped: 1 });
        assert_eq!(view.keypoints.len(), 1);
        assert_eq!(view.descriptors, vec![1.0, 2.0], "the dropped keypoint's descriptor goes with it");
        assert!((view.keypoints[0].point[2] as f64 - 5.0).abs() < 2e-3, "{:?}", view.keypoints[0].point);
        assert_eq!(view.keypoints[0].flags, KeypointRecord::FROM_SENSOR_DEPTH);
        assert_eq!((view.stats.from_sensor, view.stats.from_render, view.stats.dropped_no_depth), (1, 0, 1));
    }
}
