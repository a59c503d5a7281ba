//! Absolute pose from 2D-3D correspondences: P3P inside LO-RANSAC (MSAC), then a robust
//! Levenberg-Marquardt refinement on all inliers, with the pose covariance from the final
//! normal equations.
//!
//! Input errors (too few points, NaN, collinear 3D points, a bad camera) are `Err`; a
//! well-formed problem without a trustworthy answer is `Ok(PoseOutcome::NoPose { .. })` with
//! the reason. [`AbsolutePoseSolver`] owns every buffer: once it has seen a problem of a given
//! size, solving another of at most that size does not touch the heap.
//!
//! Covariance convention: `covariance` is the 6x6 covariance of δ = (ω, v) (rotation first,
//! radians and metres, camera frame) in `T_wc_true = T_wc · Exp(δ)`, i.e. a right perturbation
//! of the returned camera-to-world pose. It is σ² (Jᵀ W J)⁻¹ at the final pose, with σ²
//! estimated from the weighted inlier residuals.

use nalgebra::{Matrix3, Matrix6, SymmetricEigen, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::{Camera, CameraError};
use crate::options::{OptionError, Validated, count, in_range, positive};
use crate::p3p::p3p;
use crate::pose::{CamFromWorld, Pose};
use crate::ransac::{Estimator, Ransac, RansacMode, RansacOptions, RansacStats, Score, required_iterations};
use crate::refine::{LmOptions, LossKind, PnpData, RobustLoss, refine_absolute_pose};

/// Local optimisation inside RANSAC: least-squares refits on the current inliers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LocalOptimizationOptions {
    /// LM iterations per refit.
    pub iterations: usize,
    /// Inlier re-selections (refit, re-select, refit, ...) per local optimisation.
    pub rounds: usize,
}

impl Default for LocalOptimizationOptions {
    fn default() -> Self {
        Self { iterations: 10, rounds: 3 }
    }
}

/// The final refinement on all inliers of the RANSAC winner.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefinementOptions {
    /// Robust loss (Huber or Cauchy recommended).
    pub loss: LossKind,
    /// Loss scale in pixels when `adaptive_scale` is off.
    pub scale_px: f64,
    /// Set the scale to `scale_sigmas` times the noise estimated from the inlier residuals
    /// (median of a 2D Gaussian's residual norm = 1.1774 σ), within [0.1 px, threshold];
    /// with fewer than 30 inliers (no reliable estimate) to half the threshold.
    pub adaptive_scale: bool,
    pub scale_sigmas: f64,
    pub max_iterations: usize,
    /// Re-select inliers at the refined pose and refine again, at most this many times.
    pub reselect_rounds: usize,
    /// Re-selected inliers must be within this many estimated noise sigmas (and within the
    /// RANSAC threshold); 0 keeps the RANSAC threshold. 4 σ keeps 99.97 % of Gaussian inliers.
    pub inlier_sigmas: f64,
    /// Lower bound of that tightened threshold, pixels.
    pub min_inlier_threshold_px: f64,
}

impl Default for RefinementOptions {
    fn default() -> Self {
        Self {
            loss: LossKind::Huber,
            scale_px: 1.0,
            adaptive_scale: true,
            scale_sigmas: 3.0,
            max_iterations: 50,
            reselect_rounds: 3,
            inlier_sigmas: 4.0,
            min_inlier_threshold_px: 1.0,
        }
    }
}

/// Options of [`AbsolutePoseSolver::solve`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AbsolutePoseOptions {
    /// Inlier threshold on the reprojection error, pixels.
    pub max_reproj_px: f64,
    /// Fewer inliers than this is "no pose".
    pub min_inliers: usize,
    pub ransac: RansacOptions,
    pub local: LocalOptimizationOptions,
    pub refinement: RefinementOptions,
}

impl Default for AbsolutePoseOptions {
    fn default() -> Self {
        Self {
            max_reproj_px: 8.0,
            min_inliers: 5,
            ransac: RansacOptions::default(),
            local: LocalOptimizationOptions::default(),
            refinement: RefinementOptions::default(),
        }
    }
}

impl AbsolutePoseOptions {
    /// These options with adaptive RANSAC's draw budget cut to what sees an all-inlier sample
    /// of a pose with `useful_inliers` of `n` correspondences with `ransac.success_prob`. A
    /// caller that discards every pose below `useful_inliers` gains nothing from more draws:
    /// a pose it would keep is found as before, and on a frame with no such pose RANSAC stops
    /// after a few thousand draws instead of `max_iterations` (hundreds of milliseconds).
    /// Fixed modes, and a floor at or below P3P's sample, are returned unchanged.
    pub fn budgeted(&self, useful_inliers: usize, n: usize) -> Self {
        let mut o = *self;
        if o.ransac.mode == RansacMode::Adaptive && useful_inliers > P3P_SAMPLE_SIZE {
            let draws = required_iterations(useful_inliers.min(n), n, P3P_SAMPLE_SIZE, o.ransac.success_prob);
            if draws.is_finite() {
                o.ransac.max_iterations = o.ransac.max_iterations.min((draws.ceil() as usize).max(o.ransac.min_iterations).max(1));
            }
        }
        o
    }
}

/// Correspondences in one minimal sample of the solver (P3P).
pub const P3P_SAMPLE_SIZE: usize = 3;

/// Most LM iterations of one refit or refinement.
pub const MAX_LM_ITERATIONS: usize = 1000;
/// Most inlier re-selection rounds.
pub const MAX_ROUNDS: usize = 100;
/// Largest pixel threshold or scale (beyond it every correspondence is an inlier).
pub const MAX_PIXELS: f64 = 1e4;
/// Largest `min_inliers`: more correspondences than any query has keypoints.
pub const MAX_MIN_INLIERS: usize = 100_000;

impl LocalOptimizationOptions {
    pub fn validate(&self) -> Validated {
        count("iterations", self.iterations, 0, MAX_LM_ITERATIONS)?;
        count("rounds", self.rounds, 0, MAX_ROUNDS)
    }
}

impl RefinementOptions {
    pub fn validate(&self) -> Validated {
        positive("scale_px", self.scale_px, MAX_PIXELS)?;
        positive("scale_sigmas", self.scale_sigmas, 100.0)?;
        count("max_iterations", self.max_iterations, 0, MAX_LM_ITERATIONS)?;
        count("reselect_rounds", self.reselect_rounds, 0, MAX_ROUNDS)?;
        in_range("inlier_sigmas", self.inlier_sigmas, 0.0, 100.0)?;
        in_range("min_inlier_threshold_px", self.min_inlier_threshold_px, 0.0, MAX_PIXELS)
    }
}

impl AbsolutePoseOptions {
    /// Every value within what it can mean; [`AbsolutePoseSolver::solve`] refuses options this
    /// refuses (`PnpInputError::BadOptions`). Keys are relative to this struct (`ransac.seed`).
    pub fn validate(&self) -> Validated {
        positive("max_reproj_px", self.max_reproj_px, MAX_PIXELS)?;
        // Below 4 the solver asks for 4 anyway (P3P + one verifying point).
        count("min_inliers", self.min_inliers, 0, MAX_MIN_INLIERS)?;
        self.ransac.validate().map_err(|e| e.under("ransac"))?;
        self.local.validate().map_err(|e| e.under("local"))?;
        self.refinement.validate().map_err(|e| e.under("refinement"))
    }
}

/// Why the input cannot be solved at all.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PnpInputError {
    /// The 2D and 3D point lists differ in length.
    #[error("{points2d} image points but {points3d} world points")]
    LengthMismatch { points2d: usize, points3d: usize },
    /// Fewer than four correspondences.
    #[error("{0} correspondences, at least 4 are needed")]
    TooFewPoints(usize),
    /// A coordinate is NaN or infinite.
    #[error("correspondence {0} has a non-finite coordinate")]
    NonFinite(usize),
    /// World coordinates so large that their spread overflows.
    #[error("world coordinates are too large to process")]
    OutOfRange,
    /// All world points lie on one line (or coincide): the pose is not determined.
    #[error("world points are collinear or coincident")]
    Collinear,
    /// The camera cannot be used.
    #[error("bad camera: {0}")]
    Camera(#[from] CameraError),
    /// An option is out of range.
    #[error("bad option: {0}")]
    BadOptions(OptionError),
}

/// Why a well-formed problem gave no pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[serde(rename_all = "snake_case")]
pub enum NoPoseReason {
    /// No minimal sample produced a model.
    #[error("no minimal sample produced a pose")]
    NoModel,
    /// The best pose has too few inliers to be trusted.
    #[error("best pose has {found} inliers, {required} required")]
    TooFewInliers { found: usize, required: usize },
    /// The final normal equations are singular (pose not constrained by its inliers).
    #[error("pose is not constrained by its inliers")]
    IllConditioned,
}

/// A pose with its quality.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseEstimate {
    /// Camera-to-world.
    pub pose: Pose,
    /// See the module documentation for the convention.
    pub covariance: Matrix6<f64>,
    pub num_points: usize,
    pub num_inliers: usize,
    /// RMS reprojection error of the inliers, pixels.
    pub rms_reproj_px: f64,
    /// Loss scale the final refinement used, pixels.
    pub loss_scale_px: f64,
    pub refinement_iterations: usize,
    pub ransac: RansacStats,
}

impl PoseEstimate {
    pub fn inlier_ratio(&self) -> f64 {
        self.num_inliers as f64 / self.num_points.max(1) as f64
    }

    /// The standard deviations along the worst-constrained direction and about the
    /// worst-constrained axis: square roots of the largest eigenvalues of the covariance's
    /// translation and rotation blocks, in metres and degrees (NaN for a non-finite covariance).
    pub fn weakest_std(&self) -> (f64, f64) {
        if !self.covariance.iter().all(|v| v.is_finite()) {
            return (f64::NAN, f64::NAN);
        }
        let largest = |m: Matrix3<f64>| SymmetricEigen::new(m).eigenvalues.max().max(0.0).sqrt();
        let rot: Matrix3<f64> = self.covariance.fixed_view::<3, 3>(0, 0).into_owned();
        let pos: Matrix3<f64> = self.covariance.fixed_view::<3, 3>(3, 3).into_owned();
        (largest(pos), largest(rot).to_degrees())
    }

    /// Covariance of the camera position in world coordinates (m²).
    pub fn position_covariance_world(&self) -> Matrix3<f64> {
        let r = self.pose.rotation.to_rotation_matrix().into_inner();
        let c: Matrix3<f64> = self.covariance.fixed_view::<3, 3>(3, 3).into_owned();
        r * c * r.transpose()
    }
}

/// The answer of a solve: a pose, or no pose with its reason. Kept unboxed (and `Copy`) so the
/// real-time loop never allocates for it.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PoseOutcome {
    Found(PoseEstimate),
    NoPose { reason: NoPoseReason, ransac: RansacStats },
}

impl PoseOutcome {
    pub fn estimate(&self) -> Option<&PoseEstimate> {
        match self {
            PoseOutcome::Found(e) => Some(e),
            PoseOutcome::NoPose { .. } => None,
        }
    }
    pub fn pose(&self) -> Option<Pose> {
        self.estimate().map(|e| e.pose)
    }
}

/// Reusable absolute pose solver: all per-solve memory lives here.
pub struct AbsolutePoseSolver {
    xn: Vec<Vector2<f64>>,
    bearings: Vec<Vector3<f64>>,
    xw: Vec<Vector3<f64>>,
    indices: Vec<u32>,
    residuals: Vec<f64>,
    scratch: Vec<f64>,
    inlier_mask: Vec<bool>,
    ransac: Ransac<CamFromWorld>,
}

impl Default for AbsolutePoseSolver {
    fn default() -> Self {
        Self::with_capacity(0)
    }
}

impl AbsolutePoseSolver {
    /// A solver whose buffers hold `max_points` correspondences without reallocating.
    pub fn with_capacity(max_points: usize) -> Self {
        Self {
            xn: Vec::with_capacity(max_points),
            bearings: Vec::with_capacity(max_points),
            xw: Vec::with_capacity(max_points),
            indices: Vec::with_capacity(max_points),
            residuals: Vec::with_capacity(max_points),
            scratch: Vec::with_capacity(max_points),
            inlier_mask: Vec::with_capacity(max_points),
            ransac: Ransac::for_estimator::<PnpEstimator>(),
        }
    }

    /// Inlier flags of the last solve that found a pose (one per correspondence).
    pub fn inlier_mask(&self) -> &[bool] {
        &self.inlier_mask
    }

    /// Estimates the camera-to-world pose from pixels `points2d` (of `camera`) and world
    /// points `points3d`.
    pub fn solve(
        &mut self,
        points2d: &[Vector2<f64>],
        points3d: &[Vector3<f64>],
        camera: &Camera,
        opts: &AbsolutePoseOptions,
    ) -> Result<PoseOutcome, PnpInputError> {
        validate(points2d, points3d, camera, opts)?;
        let n = points2d.len();
        self.inlier_mask.clear();
        self.inlier_mask.resize(n, false);
        self.xw.clear();
        self.xw.extend_from_slice(points3d);
        self.xn.clear();
        self.bearings.clear();
        for px in points2d {
            // A pixel the lens model cannot invert becomes NaN: never an inlier, never sampled
            // into a valid model.
            let xn = camera.pixel_to_normalized(px).unwrap_or(Vector2::new(f64::NAN, f64::NAN));
            self.xn.push(xn);
            self.bearings.push(Vector3::new(xn.x, xn.y, 1.0).normalize());
        }
        let k = &camera.pinhole;
        let data = PnpData { xn: &self.xn, xw: &self.xw, fx: k.fx, fy: k.fy };
        let th2 = opts.max_reproj_px * opts.max_reproj_px;

        let mut est = PnpEstimator {
            data,
            bearings: &self.bearings,
            th2,
            indices: &mut self.indices,
            lm: LmOptions { max_iterations: opts.local.iterations, ..Default::default() },
            rounds: opts.local.rounds,
        };
        let (best, ransac) = self.ransac.run(&mut est, &opts.ransac);
        let Some(best) = best else {
            return Ok(PoseOutcome::NoPose { reason: NoPoseReason::NoModel, ransac });
        };
        let required = opts.min_inliers.max(4);
        if ransac.inliers < required {
            let reason = NoPoseReason::TooFewInliers { found: ransac.inliers, required };
            return Ok(PoseOutcome::NoPose { reason, ransac });
        }

        // Final robust refinement on all inliers. After each refit the inliers are re-selected
        // at the refined pose, with the threshold tightened to `inlier_sigmas` times the noise
        // estimated from the residuals (a few px of slack lets near outliers in when the noise
        // is far below the RANSAC threshold).
        let mut pose = best.orthonormalized();
        let refine_opts = &opts.refinement;
        let mut summary = None;
        let mut loss_scale = refine_opts.scale_px;
        let mut iterations = 0;
        select_inliers(&data, &pose, th2, &mut self.indices, &mut self.residuals);
        for _ in 0..=refine_opts.reselect_rounds {
            if self.indices.len() < required {
                break;
            }
            // With few inliers the noise estimate is unreliable (and deflated by the fit):
            // keep the fixed scale and the RANSAC threshold then.
            let m = self.indices.len();
            let adaptive = m >= MIN_POINTS_FOR_NOISE_ESTIMATE;
            let sigma = robust_sigma(&self.residuals, &mut self.scratch) * ((2 * m) as f64 / (2 * m).saturating_sub(6).max(1) as f64).sqrt();
            if refine_opts.adaptive_scale {
                loss_scale = if adaptive { (sigma * refine_opts.scale_sigmas).clamp(0.1, opts.max_reproj_px) } else { 0.5 * opts.max_reproj_px };
            }
            let lm = LmOptions {
                loss: RobustLoss { kind: refine_opts.loss, scale_px: loss_scale },
                max_iterations: refine_opts.max_iterations,
                ..Default::default()
            };
            let s = refine_absolute_pose(&data, &mut pose, &self.indices, &lm);
            iterations += s.iterations;
            summary = Some(s);
            let th_select = if refine_opts.inlier_sigmas > 0.0 && adaptive {
                (refine_opts.inlier_sigmas * sigma).clamp(refine_opts.min_inlier_threshold_px.min(opts.max_reproj_px), opts.max_reproj_px)
            } else {
                opts.max_reproj_px
            };
            let changed = select_inliers(&data, &pose, th_select * th_select, &mut self.indices, &mut self.residuals);
            if !changed {
                break;
            }
        }
        // Guard: the refit must not lose the consensus RANSAC found. With very few inliers
        // the least-squares optimum can slide along a weakly constrained direction; if the
        // MSAC cost got worse by more than a fraction of one outlier, keep the RANSAC pose.
        if msac_cost(&data, &pose, th2) > ransac.cost + 0.25 * th2 {
            pose = best.orthonormalized();
            select_inliers(&data, &pose, th2, &mut self.indices, &mut self.residuals);
            let lm = LmOptions { loss: RobustLoss { kind: refine_opts.loss, scale_px: loss_scale }, max_iterations: 0, ..Default::default() };
            summary = Some(refine_absolute_pose(&data, &mut pose, &self.indices, &lm));
        }
        let num_inliers = self.indices.len();
        let Some(summary) = summary.filter(|_| num_inliers >= required) else {
            let reason = NoPoseReason::TooFewInliers { found: num_inliers, required };
            return Ok(PoseOutcome::NoPose { reason, ransac });
        };

        // σ² from the weighted residuals; 2 residuals per point, 6 pose parameters.
        let dof = (2 * summary.points_used).saturating_sub(6).max(1) as f64;
        let sigma2 = summary.weighted_sq_sum / dof;
        let Some(info_inv) = summary.normal_matrix.try_inverse().filter(|m| m.iter().all(|v| v.is_finite())) else {
            return Ok(PoseOutcome::NoPose { reason: NoPoseReason::IllConditioned, ransac });
        };
        let covariance = info_inv * sigma2;
        let rms = (self.residuals.iter().map(|r| r * r).sum::<f64>() / num_inliers.max(1) as f64).sqrt();
        for &i in &self.indices {
            self.inlier_mask[i as usize] = true;
        }
        Ok(PoseOutcome::Found(PoseEstimate {
            pose: pose.to_pose(),
            covariance,
            num_points: n,
            num_inliers,
            rms_reproj_px: rms,
            loss_scale_px: loss_scale,
            refinement_iterations: iterations,
            ransac,
        }))
    }
}

/// One-shot convenience: allocates a solver for this problem.
pub fn estimate_absolute_pose(
    points2d: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    camera: &Camera,
    opts: &AbsolutePoseOptions,
) -> Result<PoseOutcome, PnpInputError> {
    AbsolutePoseSolver::with_capacity(points2d.len()).solve(points2d, points3d, camera, opts)
}

fn validate(points2d: &[Vector2<f64>], points3d: &[Vector3<f64>], camera: &Camera, opts: &AbsolutePoseOptions) -> Result<(), PnpInputError> {
    if points2d.len() != points3d.len() {
        return Err(PnpInputError::LengthMismatch { points2d: points2d.len(), points3d: points3d.len() });
    }
    if points2d.len() < 4 {
        return Err(PnpInputError::TooFewPoints(points2d.len()));
    }
    camera.validate()?;
    opts.validate().map_err(PnpInputError::BadOptions)?;
    if let Some(i) = points2d.iter().zip(points3d).position(|(p, x)| !(p.iter().all(|v| v.is_finite()) && x.iter().all(|v| v.is_finite()))) {
        return Err(PnpInputError::NonFinite(i));
    }
    // Collinear (or coincident) world points: the scatter has rank < 2.
    let n = points3d.len() as f64;
    let mean = points3d.iter().sum::<Vector3<f64>>() / n;
    let scatter = points3d.iter().fold(Matrix3::zeros(), |acc, x| {
        let d = x - mean;
        acc + d * d.transpose()
    });
    // Finite inputs can still overflow here (|x| ~ 1e160); the eigen solver must never see
    // that.
    if !scatter.iter().all(|v| v.is_finite()) {
        return Err(PnpInputError::OutOfRange);
    }
    let eig = SymmetricEigen::new(scatter).eigenvalues;
    let mut ev = [eig[0], eig[1], eig[2]];
    ev.sort_by(f64::total_cmp);
    if !(ev[1] > 1e-12 * ev[2]) || !(ev[2] > 0.0) {
        return Err(PnpInputError::Collinear);
    }
    Ok(())
}

/// Inliers needed before the final refinement adapts its loss scale and inlier threshold to
/// the estimated noise.
const MIN_POINTS_FOR_NOISE_ESTIMATE: usize = 30;

/// Noise sigma of 2D Gaussian residuals from their norms: median / sqrt(2 ln 2).
fn robust_sigma(residual_norms: &[f64], scratch: &mut Vec<f64>) -> f64 {
    if residual_norms.is_empty() {
        return 0.0;
    }
    scratch.clear();
    scratch.extend_from_slice(residual_norms);
    let mid = scratch.len() / 2;
    let (_, median, _) = scratch.select_nth_unstable_by(mid, f64::total_cmp);
    *median / 1.1774
}

/// MSAC cost Σ min(e², τ²) of a pose over all points.
fn msac_cost(data: &PnpData, pose: &CamFromWorld, th2: f64) -> f64 {
    (0..data.xw.len()).map(|i| data.residual(pose, i).map_or(th2, |r| r.norm_squared().min(th2))).sum()
}

/// Collects inliers (squared error below `th2`) and their residual norms; returns whether the
/// inlier set differs from what `indices` held before.
fn select_inliers(data: &PnpData, pose: &CamFromWorld, th2: f64, indices: &mut Vec<u32>, residuals: &mut Vec<f64>) -> bool {
    let mut pos = 0;
    let mut changed = false;
    let old_len = indices.len();
    residuals.clear();
    for i in 0..data.xw.len() {
        let Some(r) = data.residual(pose, i) else {
            continue;
        };
        let s = r.norm_squared();
        if s < th2 {
            if pos < old_len {
                changed |= indices[pos] != i as u32;
                indices[pos] = i as u32;
            } else {
                changed = true;
                indices.push(i as u32);
            }
            residuals.push(s.sqrt());
            pos += 1;
        }
    }
    changed |= pos != old_len;
    indices.truncate(pos);
    changed
}

/// The PnP problem as RANSAC sees it: P3P on minimal samples, MSAC on reprojection errors,
/// least-squares refits on inliers as local optimisation.
struct PnpEstimator<'a> {
    data: PnpData<'a>,
    bearings: &'a [Vector3<f64>],
    th2: f64,
    indices: &'a mut Vec<u32>,
    lm: LmOptions,
    rounds: usize,
}

impl Estimator for PnpEstimator<'_> {
    type Model = CamFromWorld;
    const SAMPLE_SIZE: usize = P3P_SAMPLE_SIZE;
    const MAX_MODELS: usize = 4;

    fn num_data(&self) -> usize {
        self.data.xw.len()
    }

    fn generate(&mut self, sample: &[usize], models: &mut Vec<CamFromWorld>) {
        let b = [self.bearings[sample[0]], self.bearings[sample[1]], self.bearings[sample[2]]];
        let x = [self.data.xw[sample[0]], self.data.xw[sample[1]], self.data.xw[sample[2]]];
        p3p(&b, &x, models);
    }

    fn score(&self, m: &CamFromWorld, bound: f64) -> Score {
        let th2 = self.th2;
        let mut sc = Score { cost: 0.0, inliers: 0 };
        for i in 0..self.data.xw.len() {
            let mut e = th2;
            // Behind the camera, or NaN (an observation that could not be undistorted): outlier.
            if let Some(s) = self.data.residual(m, i).map(|r| r.norm_squared())
                && s < th2
            {
                e = s;
                sc.inliers += 1;
            }
            sc.cost += e;
            if sc.cost > bound {
                return sc;
            }
        }
        sc
    }

    fn score_slack(&self) -> f64 {
        2.0 * self.th2
    }

    fn refine(&mut self, m: &CamFromWorld) -> Option<CamFromWorld> {
        let mut pose = m.orthonormalized();
        if !pose.is_finite() {
            return None;
        }
        self.indices.clear();
        let mut scratch_len = 0;
        for _ in 0..self.rounds.max(1) {
            // Inliers at the current pose (no residual buffer needed here).
            self.indices.clear();
            for i in 0..self.data.xw.len() {
                if self.data.residual(&pose, i).is_some_and(|r| r.norm_squared() < self.th2) {
                    self.indices.push(i as u32);
                }
            }
            if self.indices.len() < 4 || self.indices.len() <= scratch_len {
                break;
            }
            scratch_len = self.indices.len();
            refine_absolute_pose(&self.data, &mut pose, self.indices, &self.lm);
        }
        pose.is_finite().then_some(pose)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ransac::{RansacMode, SplitMix64};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    struct Gen(SplitMix64);
    impl Gen {
        fn uniform(&mut self) -> f64 {
            (self.0.next_u64() >> 11) as f64 / (1u64 << 53) as f64
        }
        fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.uniform()
        }
        fn gauss(&mut self) -> f64 {
            let (u1, u2) = (self.uniform().max(1e-300), self.uniform());
            (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        }
    }

    fn camera() -> Camera {
        Camera::pinhole(640, 480, 500.0, 500.0, 319.5, 239.5)
    }

    /// n correspondences, a fraction of them outliers, Gaussian pixel noise.
    fn problem(seed: u64, n: usize, outliers: f64, noise: f64) -> (Pose, Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
        let mut g = Gen(SplitMix64::new(seed));
        let cam = camera();
        let pose = Isometry3::from_parts(
            Translation3::new(g.range(-2.0, 2.0), g.range(-2.0, 2.0), g.range(-2.0, 2.0)),
            UnitQuaternion::from_scaled_axis(Vector3::new(g.range(-2.0, 2.0), g.range(-2.0, 2.0), g.range(-2.0, 2.0))),
        );
        let (mut px, mut xw) = (Vec::new(), Vec::new());
        for i in 0..n {
            let u = Vector2::new(g.range(0.0, 639.0), g.range(0.0, 479.0));
            let xc = cam.unproject(&u).unwrap() * g.range(1.0, 8.0);
            xw.push((pose * nalgebra::Point3::from(xc)).coords);
            if (i as f64) < outliers * n as f64 {
                px.push(Vector2::new(g.range(0.0, 639.0), g.range(0.0, 479.0)));
            } else {
                px.push(u + Vector2::new(g.gauss(), g.gauss()) * noise);
            }
        }
        (pose, px, xw)
    }

    fn errors(a: &Pose, b: &Pose) -> (f64, f64) {
        (a.rotation.angle_to(&b.rotation).to_degrees(), (a.translation.vector - b.translation.vector).norm())
    }

    #[test]
    fn finds_the_pose_through_outliers() {
        let mut solver = AbsolutePoseSolver::default();
        for (seed, outliers) in [(1, 0.0), (2, 0.5), (3, 0.8)] {
            let (gt, px, xw) = problem(seed, 300, outliers, 1.0);
            let out = solver.solve(&px, &xw, &camera(), &AbsolutePoseOptions::default()).unwrap();
            let est = out.estimate().expect("pose");
            let (r, t) = errors(&est.pose, &gt);
            assert!(r < 0.3 && t < 0.03, "outliers {outliers}: {r} deg {t} m");
            let true_inliers = 300 - (outliers * 300.0) as usize;
            assert!(est.num_inliers >= true_inliers * 95 / 100 && est.num_inliers <= true_inliers + 3);
            // Outliers are flagged.
            let flagged_outliers = solver.inlier_mask()[..(outliers * 300.0) as usize].iter().filter(|f| **f).count();
            assert!(flagged_outliers <= 3);
            assert!((est.rms_reproj_px - 1.41).abs() < 0.3, "rms {}", est.rms_reproj_px);
        }
    }

    #[test]
    fn a_budget_from_the_useful_floor_keeps_useful_poses_and_ends_hopeless_searches() {
        let cam = camera();
        let o = AbsolutePoseOptions { min_inliers: 15, max_reproj_px: 3.0, ..Default::default() };
        let mut solver = AbsolutePoseSolver::default();
        // 30 % inliers: a pose a caller flooring at 22 % keeps. Adaptive RANSAC stops long
        // before the budget, so the run and its answer are the same draw for draw.
        let (gt, px, xw) = problem(11, 200, 0.7, 1.0);
        let budgeted = o.budgeted(44, px.len());
        assert!(budgeted.ransac.max_iterations < o.ransac.max_iterations);
        let full = solver.solve(&px, &xw, &cam, &o).unwrap();
        let cut = solver.solve(&px, &xw, &cam, &budgeted).unwrap();
        assert_eq!(full, cut);
        let (r, t) = errors(&cut.pose().unwrap(), &gt);
        assert!(r < 0.5 && t < 0.05, "{r} deg {t} m");
        // Nothing but outliers: the full search runs to the cap, the budgeted one stops at the
        // budget, and both answer "no pose".
        let (_, px, xw) = problem(12, 140, 1.0, 1.0);
        let budgeted = o.budgeted(31, px.len());
        let full = solver.solve(&px, &xw, &cam, &o).unwrap();
        let cut = solver.solve(&px, &xw, &cam, &budgeted).unwrap();
        let stats = |out: &PoseOutcome| match out {
            PoseOutcome::NoPose { ransac, .. } => *ransac,
            PoseOutcome::Found(e) => panic!("outliers only gave a pose with {} inliers", e.num_inliers),
        };
        assert!(stats(&full).iterations > 20 * stats(&cut).iterations, "{:?} vs {:?}", stats(&full), stats(&cut));
        assert!(stats(&cut).iterations <= budgeted.ransac.max_iterations && budgeted.ransac.max_iterations < 5000);
        // Fixed modes and floors no sample can undercut are left as they are.
        let fixed = AbsolutePoseOptions { ransac: RansacOptions { mode: RansacMode::Fixed, ..o.ransac }, ..o };
        assert_eq!(fixed.budgeted(31, 140), fixed);
        assert_eq!(o.budgeted(3, 140), o);
        assert_eq!(o.budgeted(200, 140).ransac.max_iterations, o.ransac.min_iterations, "a floor above n: nothing to find");
    }

    #[test]
    fn noise_free_problem_is_solved_exactly() {
        let (gt, px, xw) = problem(9, 30, 0.0, 0.0);
        let est = estimate_absolute_pose(&px, &xw, &camera(), &AbsolutePoseOptions::default()).unwrap();
        let (r, t) = errors(&est.pose().unwrap(), &gt);
        assert!(r < 1e-7 && t < 1e-8, "{r} {t}");
    }

    #[test]
    fn works_with_lens_distortion() {
        let (gt, px, xw) = problem(4, 200, 0.3, 0.5);
        let mut cam = camera();
        cam.distortion = Some(crate::OpenCvDistortion { k1: -0.2, k2: 0.05, p1: 1e-3, p2: -5e-4, k3: 0.0 });
        // Re-render the observations through the distorted camera.
        let pinhole = camera();
        let px: Vec<_> = px.iter().map(|p| cam.normalized_to_pixel(&pinhole.pixel_to_normalized(p).unwrap())).collect();
        let est = estimate_absolute_pose(&px, &xw, &cam, &AbsolutePoseOptions::default()).unwrap();
        let (r, t) = errors(&est.pose().unwrap(), &gt);
        assert!(r < 0.3 && t < 0.03, "{r} {t}");
    }

    #[test]
    fn degenerate_inputs_are_errors_not_panics() {
        let cam = camera();
        let o = AbsolutePoseOptions::default();
        let (_, px, xw) = problem(5, 20, 0.0, 0.5);
        assert_eq!(estimate_absolute_pose(&px[..3], &xw[..3], &cam, &o), Err(PnpInputError::TooFewPoints(3)));
        assert!(matches!(estimate_absolute_pose(&px, &xw[..10], &cam, &o), Err(PnpInputError::LengthMismatch { .. })));
        let mut bad = px.clone();
        bad[7].y = f64::NAN;
        assert_eq!(estimate_absolute_pose(&bad, &xw, &cam, &o), Err(PnpInputError::NonFinite(7)));
        let mut badw = xw.clone();
        badw[2].z = f64::INFINITY;
        assert_eq!(estimate_absolute_pose(&px, &badw, &cam, &o), Err(PnpInputError::NonFinite(2)));
        let line: Vec<_> = (0..20).map(|i| Vector3::new(i as f64 * 0.1, 0.0, 5.0)).collect();
        assert_eq!(estimate_absolute_pose(&px, &line, &cam, &o), Err(PnpInputError::Collinear));
        let same = vec![Vector3::new(1.0, 2.0, 3.0); 20];
        assert_eq!(estimate_absolute_pose(&px, &same, &cam, &o), Err(PnpInputError::Collinear));
        let huge: Vec<_> = xw.iter().map(|x| x * 1e200).collect();
        assert_eq!(estimate_absolute_pose(&px, &huge, &cam, &o), Err(PnpInputError::OutOfRange));
        let mut badcam = cam;
        badcam.pinhole.fy = -1.0;
        assert!(matches!(estimate_absolute_pose(&px, &xw, &badcam, &o), Err(PnpInputError::Camera(_))));
        let bad_opts = AbsolutePoseOptions { max_reproj_px: f64::NAN, ..o };
        assert!(matches!(estimate_absolute_pose(&px, &xw, &cam, &bad_opts), Err(PnpInputError::BadOptions(_))));
        // The solver refuses exactly what `validate` refuses, with the same dotted key.
        let spin = AbsolutePoseOptions { ransac: RansacOptions { mode: crate::ransac::RansacMode::Fixed, fixed_iterations: 100_000_000_000, ..o.ransac }, ..o };
        let want = spin.validate().unwrap_err();
        assert_eq!(want.key, "ransac.fixed_iterations");
        assert_eq!(estimate_absolute_pose(&px, &xw, &cam, &spin), Err(PnpInputError::BadOptions(want)));
        let swapped = AbsolutePoseOptions { ransac: RansacOptions { min_iterations: 10, max_iterations: 5, ..o.ransac }, ..o };
        assert_eq!(swapped.validate().unwrap_err().key, "ransac.min_iterations");
        assert!(AbsolutePoseOptions::default().validate().is_ok());
    }

    #[test]
    fn options_load_from_partial_config() {
        // A config file names only what it changes; nested sections keep their defaults.
        let o: AbsolutePoseOptions = serde_json::from_str(
            r#"{"max_reproj_px": 10.0, "ransac": {"mode": "fixed", "fixed_iterations": 64},
                "refinement": {"loss": "cauchy"}}"#,
        )
        .unwrap();
        assert_eq!(o.max_reproj_px, 10.0);
        assert_eq!(o.ransac.mode, RansacMode::Fixed);
        assert_eq!(o.ransac.fixed_iterations, 64);
        assert_eq!(o.ransac.success_prob, RansacOptions::default().success_prob);
        assert_eq!(o.refinement.loss, LossKind::Cauchy);
        assert_eq!(o.refinement.max_iterations, RefinementOptions::default().max_iterations);
        assert_eq!(o.local, LocalOptimizationOptions::default());
        let back: AbsolutePoseOptions = serde_json::from_value(serde_json::to_value(o).unwrap()).unwrap();
        assert_eq!(back, o);
    }

    #[test]
    fn pure_outliers_give_no_pose_with_a_reason() {
        let (_, _, xw) = problem(6, 100, 0.0, 0.0);
        let mut g = Gen(SplitMix64::new(77));
        let px: Vec<_> = (0..100).map(|_| Vector2::new(g.range(0.0, 639.0), g.range(0.0, 479.0))).collect();
        let o = AbsolutePoseOptions { max_reproj_px: 2.0, min_inliers: 12, ..Default::default() };
        match estimate_absolute_pose(&px, &xw, &camera(), &o).unwrap() {
            PoseOutcome::NoPose { reason: NoPoseReason::TooFewInliers { found, required }, .. } => {
                assert!(found < required && required == 12);
            }
            other => panic!("expected no pose, got {other:?}"),
        }
    }

    #[test]
    fn fixed_budget_mode_is_deterministic_and_accurate() {
        let (gt, px, xw) = problem(8, 500, 0.6, 1.0);
        let o = AbsolutePoseOptions { ransac: RansacOptions { mode: RansacMode::Fixed, fixed_iterations: 200, ..Default::default() }, ..Default::default() };
        let mut solver = AbsolutePoseSolver::with_capacity(500);
        let a = solver.solve(&px, &xw, &camera(), &o).unwrap();
        let b = solver.solve(&px, &xw, &camera(), &o).unwrap();
        assert_eq!(a, b);
        let est = a.estimate().unwrap();
        assert_eq!(est.ransac.iterations, 200);
        let (r, t) = errors(&est.pose, &gt);
        assert!(r < 0.3 && t < 0.03, "{r} {t}");
    }

    #[test]
    fn covariance_matches_the_spread_of_estimates() {
        // Same geometry, fresh noise each trial: the predicted position standard deviation
        // must match the empirical one within sampling error.
        let (gt, px_clean, xw) = problem(10, 80, 0.0, 0.0);
        let cam = camera();
        let mut g = Gen(SplitMix64::new(99));
        let noise = 1.5;
        let mut solver = AbsolutePoseSolver::with_capacity(80);
        let trials = 150;
        let (mut sq_err, mut predicted) = (0.0, 0.0);
        let mut rot_sq = 0.0;
        let mut rot_pred = 0.0;
        for _ in 0..trials {
            let px: Vec<_> = px_clean.iter().map(|p| p + Vector2::new(g.gauss(), g.gauss()) * noise).collect();
            let est = *solver.solve(&px, &xw, &cam, &AbsolutePoseOptions::default()).unwrap().estimate().unwrap();
            sq_err += (est.pose.translation.vector - gt.translation.vector).norm_squared();
            predicted += est.position_covariance_world().trace();
            rot_sq += est.pose.rotation.angle_to(&gt.rotation).powi(2);
            rot_pred += est.covariance.fixed_view::<3, 3>(0, 0).trace();
        }
        let ratio = (sq_err / predicted).sqrt();
        let rot_ratio = (rot_sq / rot_pred).sqrt();
        assert!((0.75..1.33).contains(&ratio), "position: empirical / predicted std = {ratio}");
        assert!((0.75..1.33).contains(&rot_ratio), "rotation: empirical / predicted std = {rot_ratio}");
    }
}
