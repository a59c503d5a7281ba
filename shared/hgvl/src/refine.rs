//! Refinement of an accepted pose against the map's own geometry.
//!
//! The solver treats every lifted 3D point as exact, but a point lifted from stereo-like depth
//! is only as good as that depth: its error grows with the square of the distance and lies
//! along the reference camera's ray. At 8 m that is decimetres, and the pose inherits it. Here
//! every query keypoint's track (its matches in all reference views) becomes one map point
//! with a covariance, and the pose is solved again with each residual weighted by what its
//! point can really say:
//!
//! 1. per observation, the lifted point with an anisotropic covariance: `sigma_depth` along
//!    the ray (`max(depth_sigma_at_1m * z², depth_sigma_min_m)`, rendered depth scaled up) and
//!    the keypoint noise across it (`range * pixel_sigma_px / f`);
//! 2. a track's observations fused by their information (`Λ = Σ Λ_v`, `X = Λ⁻¹ Σ Λ_v P_v`);
//!    an observation inconsistent with the rest (a wrong match in one view) is left out;
//! 3. each point's pixel residual in the query whitened by `Σ = σ² I + J_X Λ⁻¹ J_Xᵀ`, so a
//!    far point seen by one view pulls on the rotation (where it is precise) and hardly on
//!    the position (where it is not), and a point seen by several views counts more;
//! 4. robust Levenberg-Marquardt on the whitened residuals (plumb-geometry), with the
//!    residuals re-selected at the refined pose, and a guard: a refined pose further from
//!    the solver's than `max_shift_*` is not trusted and the solver's pose is kept.
//!
//! The covariance of the refined pose comes from the whitened normal equations (residuals
//! in standard deviations), inflated by the observed residual spread when it exceeds one.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use plumb_geometry::metrics::rotation_error_deg;
use plumb_geometry::options::{OptionError, count, in_range};
use plumb_geometry::refine::{LmOptions, LossKind, PnpData, RobustLoss, refine_absolute_pose};
use plumb_geometry::{CamFromWorld, Camera, PoseEstimate};
use serde::{Deserialize, Serialize};

use crate::localise::TrackObservation;
use crate::map::ReferenceMap;

/// Settings of the refinement (`[hgvl.refine]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineOptions {
    pub enabled: bool,
    /// Keypoint position noise in query and reference images, pixels.
    pub pixel_sigma_px: f64,
    /// Depth noise of a lifted point at view depth z: `max(depth_sigma_at_1m * z², depth_sigma_min_m)`.
    pub depth_sigma_at_1m: f64,
    pub depth_sigma_min_m: f64,
    /// Depth rendered from the Gaussians (renders, keyframes without valid sensor depth) is
    /// taken as this many times noisier than sensor depth.
    pub rendered_depth_scale: f64,
    /// Fuse a track's observations into one point (false: each observation is its own point,
    /// as the solver's "points" model; for comparison).
    pub fuse_tracks: bool,
    /// An observation or residual further than this many standard deviations is left out.
    pub gate_sigmas: f64,
    /// Huber scale of the whitened residuals, standard deviations.
    pub loss_sigmas: f64,
    pub max_iterations: usize,
    /// Re-selections of the residuals at the refined pose.
    pub reselect_rounds: usize,
    /// Fewer usable map points: the solver's pose is kept.
    pub min_points: usize,
    /// A refined pose this far from the solver's is not trusted (the solver's is kept).
    pub max_shift_m: f64,
    pub max_shift_deg: f64,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            enabled: false,
            pixel_sigma_px: 1.0,
            depth_sigma_at_1m: 0.0015,
            depth_sigma_min_m: 0.005,
            rendered_depth_scale: 2.0,
            fuse_tracks: true,
            gate_sigmas: 3.0,
            loss_sigmas: 2.0,
            max_iterations: 25,
            reselect_rounds: 2,
            min_points: 12,
            max_shift_m: 0.5,
            max_shift_deg: 5.0,
        }
    }
}

impl RefineOptions {
    /// Every value within what it can mean (keys relative to `[hgvl.refine]`).
    pub fn validate(&self) -> Result<(), OptionError> {
        in_range("pixel_sigma_px", self.pixel_sigma_px, 1e-3, 100.0)?;
        in_range("depth_sigma_at_1m", self.depth_sigma_at_1m, 0.0, 1.0)?;
        in_range("depth_sigma_min_m", self.depth_sigma_min_m, 1e-4, 10.0)?;
        in_range("rendered_depth_scale", self.rendered_depth_scale, 1.0, 100.0)?;
        in_range("gate_sigmas", self.gate_sigmas, 0.5, 100.0)?;
        in_range("loss_sigmas", self.loss_sigmas, 0.1, 100.0)?;
        count("max_iterations", self.max_iterations, 1, 1000)?;
        count("reselect_rounds", self.reselect_rounds, 0, 100)?;
        count("min_points", self.min_points, 4, 100_000)?;
        in_range("max_shift_m", self.max_shift_m, 0.0, 100.0)?;
        in_range("max_shift_deg", self.max_shift_deg, 0.0, 180.0)
    }
}

/// What the refinement did with one pose.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RefineReport {
    /// The refined pose replaced the solver's.
    pub applied: bool,
    /// Why not, when not applied.
    pub kept_because: Option<String>,
    /// Map points (fused tracks) in the final solve, and how many of them more than one view saw.
    pub points: usize,
    pub multi_view_points: usize,
    /// Distance of the refined pose from the solver's.
    pub shift_m: f64,
    pub shift_deg: f64,
    /// RMS of the whitened residuals at the refined pose (about 1 when the noise model fits).
    pub rms_sigmas: f64,
}

/// A track's observations fused into one map point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapPoint {
    pub position: Vector3<f64>,
    pub covariance: Matrix3<f64>,
    pub views: usize,
}

/// One observation as the fusion weighs it: its point and information matrix.
struct Weighed {
    point: Vector3<f64>,
    information: Matrix3<f64>,
}

fn weigh(map: &ReferenceMap, o: &TrackObservation, opts: &RefineOptions) -> Option<Weighed> {
    let point = o.point?;
    let cam = map.camera();
    let xn = cam.pixel_to_normalized(&o.pixel)?;
    let to_cam = map.world_to_cam(o.view);
    let z = to_cam.transform(&point).z;
    if !(z > 1e-3) {
        return None;
    }
    let ray_cam = Vector3::new(xn.x, xn.y, 1.0);
    let u = to_cam.r.transpose() * ray_cam.normalize();
    let range = z * ray_cam.norm();
    let f = 0.5 * (cam.pinhole.fx + cam.pinhole.fy);
    let across = range * opts.pixel_sigma_px / f;
    let scale = if o.sensor_depth { 1.0 } else { opts.rendered_depth_scale };
    let along = (opts.depth_sigma_at_1m * z * z).max(opts.depth_sigma_min_m) * scale * (range / z);
    let uu = u * u.transpose();
    let information = (Matrix3::identity() - uu) / (across * across) + uu / (along * along);
    Some(Weighed { point, information })
}

/// Fuses one track (observations of one query keypoint, at most one per view) into a map
/// point; an observation more than `gate_sigmas` from the others' fused point is dropped.
pub fn fuse_track(map: &ReferenceMap, track: &[TrackObservation], opts: &RefineOptions) -> Option<MapPoint> {
    let mut seen: Vec<usize> = Vec::with_capacity(track.len());
    let mut obs: Vec<Weighed> = Vec::with_capacity(track.len());
    for o in track {
        if seen.contains(&o.view) {
            continue;
        }
        seen.push(o.view);
        obs.extend(weigh(map, o, opts));
    }
    let gate2 = opts.gate_sigmas * opts.gate_sigmas;
    loop {
        let (position, covariance) = fuse(&obs)?;
        if obs.len() < 2 {
            return Some(MapPoint { position, covariance, views: obs.len() });
        }
        // The observation that disagrees most with the fused point of all the others.
        let worst = (0..obs.len())
            .filter_map(|i| {
                let rest: Vec<&Weighed> = obs.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, w)| w).collect();
                let (x, c) = fuse_refs(&rest)?;
                let d = obs[i].point - x;
                let s = (c + obs[i].information.try_inverse()?).try_inverse()?;
                Some((i, (d.transpose() * s * d)[0]))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match worst {
            Some((i, d2)) if d2 > gate2 * 3.0 => {
                obs.swap_remove(i);
            }
            _ => return Some(MapPoint { position, covariance, views: obs.len() }),
        }
    }
}

fn fuse(obs: &[Weighed]) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    fuse_refs(&obs.iter().collect::<Vec<_>>())
}

fn fuse_refs(obs: &[&Weighed]) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    if obs.is_empty() {
        return None;
    }
    let mut info = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for w in obs {
        info += w.information;
        b += w.information * w.point;
    }
    let cov = info.try_inverse()?;
    let x = cov * b;
    (x.iter().all(|v| v.is_finite())).then_some((x, cov))
}

/// `W` with `WᵀW = Σ⁻¹` for a 2x2 covariance: the inverse of its Cholesky factor.
fn whitening(s: &Matrix2<f64>) -> Option<Matrix2<f64>> {
    let a = s[(0, 0)].sqrt();
    let b = s[(1, 0)] / a;
    let c2 = s[(1, 1)] - b * b;
    if !(a > 0.0 && c2 > 0.0) {
        return None;
    }
    let c = c2.sqrt();
    Some(Matrix2::new(1.0 / a, 0.0, -b / (a * c), 1.0 / c))
}

/// The query residual's whitening of `point` at `pose`: `σ² I + J_X Λ⁻¹ J_Xᵀ`, inverted.
fn residual_whitening(pose: &CamFromWorld, point: &MapPoint, camera: &Camera, sigma_px: f64) -> Option<Matrix2<f64>> {
    let p = pose.transform(&point.position);
    if !(p.z > 1e-3) {
        return None;
    }
    let (fx, fy, iz) = (camera.pinhole.fx, camera.pinhole.fy, 1.0 / p.z);
    let jp = nalgebra::Matrix2x3::new(fx * iz, 0.0, -fx * p.x * iz * iz, 0.0, fy * iz, -fy * p.y * iz * iz);
    let jx = jp * pose.r;
    let s = Matrix2::identity() * (sigma_px * sigma_px) + jx * point.covariance * jx.transpose();
    whitening(&s)
}

/// Reusable buffers of the refinement (kept by the localiser between frames).
#[derive(Default)]
pub struct Refiner {
    points: Vec<MapPoint>,
    xn: Vec<Vector2<f64>>,
    xw: Vec<Vector3<f64>>,
    whiten: Vec<Matrix2<f64>>,
    /// Squared whitened residual per point at the last selection.
    residuals: Vec<f64>,
    scratch: Vec<f64>,
    indices: Vec<u32>,
}

impl Refiner {
    /// Refines `estimate` (accepted, solved from these tracks) with the tracks fused into map
    /// points. Returns the estimate to publish and what was done.
    pub fn refine(
        &mut self,
        map: &ReferenceMap,
        query_keypoints: &[[f32; 2]],
        tracks: &[Vec<TrackObservation>],
        estimate: &PoseEstimate,
        camera: &Camera,
        opts: &RefineOptions,
    ) -> (PoseEstimate, RefineReport) {
        self.points.clear();
        self.xn.clear();
        for (qi, track) in tracks.iter().enumerate() {
            if track.is_empty() {
                continue;
            }
            let q = Vector2::new(query_keypoints[qi][0] as f64, query_keypoints[qi][1] as f64);
            let Some(xn) = camera.pixel_to_normalized(&q) else { continue };
            if opts.fuse_tracks {
                if let Some(p) = fuse_track(map, track, opts) {
                    self.xn.push(xn);
                    self.points.push(p);
                }
            } else {
                for o in track {
                    if let Some(p) = fuse_track(map, std::slice::from_ref(o), opts) {
                        self.xn.push(xn);
                        self.points.push(p);
                    }
                }
            }
        }
        let start = CamFromWorld::from_pose(&estimate.pose);
        let mut pose = start;
        let kept = |why: String, points: usize| {
            (
                *estimate,
                RefineReport { applied: false, kept_because: Some(why), points, multi_view_points: 0, shift_m: 0.0, shift_deg: 0.0, rms_sigmas: f64::NAN },
            )
        };
        let mut summary = None;
        for _ in 0..=opts.reselect_rounds {
            let scale = self.select(&pose, camera, opts);
            if self.indices.len() < opts.min_points {
                return kept(format!("{} map points agree with the pose, {} required", self.indices.len(), opts.min_points), self.indices.len());
            }
            let loss = RobustLoss { kind: LossKind::Huber, scale_px: opts.loss_sigmas * scale };
            let lm = LmOptions { loss, max_iterations: opts.max_iterations, ..Default::default() };
            let data = PnpData { xn: &self.xn, xw: &self.xw, fx: camera.pinhole.fx, fy: camera.pinhole.fy, whiten: Some(&self.whiten) };
            summary = Some(refine_absolute_pose(&data, &mut pose, &self.indices, &lm));
        }
        let Some(summary) = summary else { return kept("no refinement ran".into(), 0) };
        self.select(&pose, camera, opts);
        let refined = pose.to_pose();
        let shift_m = (refined.translation.vector - estimate.pose.translation.vector).norm();
        let shift_deg = rotation_error_deg(&refined.rotation, &estimate.pose.rotation);
        if !(shift_m <= opts.max_shift_m && shift_deg <= opts.max_shift_deg) {
            return kept(format!("refined pose moved {shift_m:.3} m / {shift_deg:.2} deg from the solver's"), self.indices.len());
        }
        let dof = (2 * summary.points_used).saturating_sub(6).max(1) as f64;
        let spread = summary.weighted_sq_sum / dof;
        let Some(info_inv) = summary.normal_matrix.try_inverse().filter(|m| m.iter().all(|v| v.is_finite())) else {
            return kept("refined pose is not constrained".into(), self.indices.len());
        };
        let multi_view_points = self.indices.iter().filter(|&&i| self.points[i as usize].views > 1).count();
        let mut out = *estimate;
        out.pose = refined;
        out.covariance = info_inv * spread.max(1.0);
        let report =
            RefineReport { applied: true, kept_because: None, points: self.indices.len(), multi_view_points, shift_m, shift_deg, rms_sigmas: spread.sqrt() };
        (out, report)
    }

    /// Selects the map points whose whitened residual at `pose` is within the gate, with their
    /// whitening refreshed at `pose`, and returns the noise scale the gate was applied at: the
    /// model's sigmas are a prior, the residuals' robust spread (median of |r|², of the points
    /// within a loose gate) says how far off it is for this frame, within [1/4, 4].
    fn select(&mut self, pose: &CamFromWorld, camera: &Camera, opts: &RefineOptions) -> f64 {
        const LOOSE_GATE_SIGMAS: f64 = 10.0;
        self.xw.clear();
        self.whiten.clear();
        self.residuals.clear();
        for p in &self.points {
            self.xw.push(p.position);
            let w = residual_whitening(pose, p, camera, opts.pixel_sigma_px);
            self.whiten.push(w.unwrap_or_else(Matrix2::zeros));
        }
        let data = PnpData { xn: &self.xn, xw: &self.xw, fx: camera.pinhole.fx, fy: camera.pinhole.fy, whiten: Some(&self.whiten) };
        for i in 0..self.points.len() {
            let valid = self.whiten[i] != Matrix2::zeros();
            self.residuals.push(if valid { data.residual(pose, i).map_or(f64::INFINITY, |r| r.norm_squared()) } else { f64::INFINITY });
        }
        self.scratch.clear();
        self.scratch.extend(self.residuals.iter().copied().filter(|s| *s <= LOOSE_GATE_SIGMAS * LOOSE_GATE_SIGMAS));
        // Median of a chi-square with 2 degrees of freedom: 2 ln 2.
        let scale = if self.scratch.len() >= opts.min_points {
            let mid = self.scratch.len() / 2;
            let median = *self.scratch.select_nth_unstable_by(mid, f64::total_cmp).1;
            (median / (2.0 * std::f64::consts::LN_2)).sqrt().clamp(0.25, 4.0)
        } else {
            1.0
        };
        let gate2 = (opts.gate_sigmas * scale).powi(2);
        self.indices.clear();
        self.indices.extend((0..self.points.len() as u32).filter(|&i| self.residuals[i as usize] <= gate2));
        scale
    }
}
