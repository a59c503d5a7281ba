//! DSAC*-style RANSAC on dense scene coordinates, with a fixed cost per frame, run by
//! plumb-geometry's RANSAC runner ([`plumb_geometry::ransac::Ransac`], mode `FixedModels`)
//! on the [`ScrEstimator`] below, so SCR and HGVL share one projection and cheirality rule
//! ([`PnpData::residual`]):
//!
//! 1. exactly `hypotheses` pose hypotheses, each from P3P (plumb-geometry) on three sampled
//!    cells, the P3P solution chosen by a fourth cell (as DSAC* samples four); a sample whose
//!    best solution misses the fourth cell by more than the threshold gives no hypothesis and
//!    is redrawn, at most `max_draws` draws in all;
//! 2. soft inlier scoring: `Σ sigmoid(beta (tau - e_i))` over all cells, e_i the reprojection
//!    error in input pixels, so nearly-inliers count a little and the score is smooth; the
//!    runner's cost is its negative, and scoring stops once the cells left cannot lift a
//!    hypothesis past the best (each adds at most 1);
//! 3. the best hypothesis is refined on its inliers (e < tau) with plumb-geometry's robust
//!    Levenberg-Marquardt, re-selecting the inliers after each refit until they stop changing.
//!
//! Every buffer is sized at construction: solving does not touch the heap.

use nalgebra::{Vector2, Vector3};
use plumb_geometry::p3p::p3p;
use plumb_geometry::pose::CamFromWorld;
use plumb_geometry::ransac::{Estimator, Ransac, RansacMode, Score};
use plumb_geometry::refine::{LmOptions, LossKind, PnpData, RobustLoss, refine_absolute_pose};
use plumb_geometry::{Camera, OptionError};
use serde::{Deserialize, Serialize};

use crate::error::{Result, ScrError};

/// RANSAC settings; defaults as DSAC* (64 hypotheses, 10 px, beta 0.5) at 480 x 270.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RansacOptions {
    /// Hypotheses scored per frame.
    pub hypotheses: usize,
    /// Most minimal samples drawn per frame (hypotheses whose fourth cell disagrees are redrawn).
    pub max_draws: usize,
    /// Inlier threshold tau, input pixels.
    pub inlier_threshold_px: f64,
    /// Sharpness of the soft inlier count, 1 / px.
    pub soft_beta: f64,
    /// Inlier re-selection rounds of the final refinement.
    pub refine_rounds: usize,
    /// LM iterations per refinement round.
    pub refine_iterations: usize,
    /// Fewer inliers than this is "no pose".
    pub min_inliers: usize,
    /// Nor is a pose whose inliers are fewer than this fraction of the cells (a wrong pose
    /// costs more than none): on kitchen50 (gap split) every pose had >= 52 % inliers; on the
    /// synthetic hall every wrong pose of a plain head < 10 %, and the 1-2 m near misses of a
    /// region-coded head 10-12 %.
    pub min_inlier_ratio: f64,
    /// Sampled world points closer than this (metres) are a degenerate sample.
    pub min_sample_spread_m: f64,
    pub seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self {
            hypotheses: 64,
            max_draws: 2048,
            inlier_threshold_px: 10.0,
            soft_beta: 0.5,
            refine_rounds: 8,
            refine_iterations: 10,
            min_inliers: 30,
            min_inlier_ratio: 0.25,
            min_sample_spread_m: 0.05,
            seed: 0x5c4_0001,
        }
    }
}

/// Most hypotheses per frame (DSAC* uses 64; each scores every cell, ~2000 at 480 x 270).
pub const MAX_HYPOTHESES: usize = 16_384;
/// Most minimal samples drawn per frame.
pub const MAX_DRAWS: usize = 262_144;

impl RansacOptions {
    /// Every value within what it can mean (keys relative to `[scr.ransac]`); the solver
    /// refuses options this refuses.
    pub fn validate(&self) -> std::result::Result<(), OptionError> {
        use plumb_geometry::absolute_pose::{MAX_LM_ITERATIONS, MAX_MIN_INLIERS, MAX_PIXELS, MAX_ROUNDS};
        use plumb_geometry::options::{count, in_range, positive};
        count("hypotheses", self.hypotheses, 1, MAX_HYPOTHESES)?;
        count("max_draws", self.max_draws, self.hypotheses, MAX_DRAWS)
            .map_err(|e| OptionError { allowed: format!("must be hypotheses ({})..={MAX_DRAWS}", self.hypotheses), ..e })?;
        positive("inlier_threshold_px", self.inlier_threshold_px, MAX_PIXELS)?;
        positive("soft_beta", self.soft_beta, 1e3)?;
        count("refine_rounds", self.refine_rounds, 0, MAX_ROUNDS)?;
        count("refine_iterations", self.refine_iterations, 0, MAX_LM_ITERATIONS)?;
        count("min_inliers", self.min_inliers, 4, MAX_MIN_INLIERS)?;
        in_range("min_inlier_ratio", self.min_inlier_ratio, 0.0, 1.0)?;
        in_range("min_sample_spread_m", self.min_sample_spread_m, 0.0, 1e3)
    }

    /// The runner's options: exactly `hypotheses` samples that give one, at most `max_draws`
    /// drawn, no local optimisation (the winner alone is refined).
    fn runner_options(&self) -> plumb_geometry::ransac::RansacOptions {
        plumb_geometry::ransac::RansacOptions {
            mode: RansacMode::FixedModels,
            fixed_iterations: self.hypotheses,
            max_iterations: self.max_draws,
            local_optimization: false,
            seed: self.seed,
            ..Default::default()
        }
    }

    /// [`RansacOptions::validate`] as this crate's error.
    pub fn check(&self) -> Result<()> {
        self.validate().map_err(|e| ScrError::BadOptions(format!("ransac.{e}")))
    }
}

/// Why a frame has no pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoPose {
    /// Fewer than 4 cells with a finite prediction.
    TooFewCells,
    /// No sample gave a P3P solution consistent with its fourth cell.
    NoHypothesis,
    /// The refined pose has too few inliers.
    TooFewInliers,
    /// Region codes of two look-alike places both explain the frame (poses more than 1 m or
    /// 10° apart, inlier counts within `[scr.regions] ambiguity_ratio`): no pose rather than one.
    Ambiguous,
    /// ONNX Runtime or a buffer failed inside the frame (never expected; flagged, not fatal).
    Engine(EngineStage),
}

/// Where inside a frame the engine failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EngineStage {
    Resample,
    Encoder,
    Head,
    Ransac,
}

impl std::fmt::Display for NoPose {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::TooFewCells => "fewer than 4 cells with a finite scene coordinate",
            Self::NoHypothesis => "no sample gave a consistent pose hypothesis",
            Self::TooFewInliers => "too few inliers",
            Self::Ambiguous => "two look-alike places explain the frame",
            Self::Engine(EngineStage::Resample) => "internal failure resampling the frame",
            Self::Engine(EngineStage::Encoder) => "internal failure: ONNX Runtime failed in the encoder",
            Self::Engine(EngineStage::Head) => "internal failure: ONNX Runtime failed in the head",
            Self::Engine(EngineStage::Ransac) => "internal failure in RANSAC",
        })
    }
}

/// One frame's RANSAC result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacResult {
    /// World-to-camera of the best refined hypothesis (also when `failure` is set, if any).
    pub pose: Option<CamFromWorld>,
    pub failure: Option<NoPose>,
    /// Cells within the threshold at the final pose.
    pub inliers: usize,
    /// Soft inlier count of the winning hypothesis before refinement.
    pub soft_inliers: f64,
    /// Cells that took part (finite predictions).
    pub cells: usize,
    /// Of them, the cells hypotheses were sampled from (all but those the prior gate left out).
    pub sampled: usize,
    /// Hypotheses scored and samples drawn.
    pub hypotheses: usize,
    pub draws: usize,
}

/// The solver and its buffers.
pub struct ScrRansac {
    opts: RansacOptions,
    xn: Vec<Vector2<f64>>,
    xw: Vec<Vector3<f64>>,
    indices: Vec<u32>,
    /// Per cell: inside the prior gate (scratch of [`gate_first`]).
    near: Vec<bool>,
    runner: Ransac<CamFromWorld>,
}

impl ScrRansac {
    /// A solver for frames of at most `max_cells` correspondences.
    pub fn new(opts: RansacOptions, max_cells: usize) -> Result<Self> {
        opts.check()?;
        Ok(Self {
            opts,
            xn: Vec::with_capacity(max_cells),
            xw: Vec::with_capacity(max_cells),
            indices: Vec::with_capacity(max_cells),
            near: Vec::with_capacity(max_cells),
            runner: Ransac::for_estimator::<ScrEstimator>(),
        })
    }

    pub fn options(&self) -> &RansacOptions {
        &self.opts
    }

    /// Pose from `pixels` (of `camera`) and their predicted world points. Pairs with a
    /// non-finite value are skipped; more pairs than the capacity is an error. With `gate`,
    /// hypotheses come from the cells near their prediction's projection under the prior
    /// (all cells when fewer than [`MIN_GATED_CELLS`] are); every cell scores them.
    pub fn solve(&mut self, pixels: &[Vector2<f64>], points: &[Vector3<f64>], camera: &Camera, gate: Option<&PriorGate>) -> Result<RansacResult> {
        if pixels.len() != points.len() || pixels.len() > self.xn.capacity() {
            return Err(ScrError::BadInput(format!("{} pixels and {} points for a solver of {} cells", pixels.len(), points.len(), self.xn.capacity())));
        }
        camera.validate().map_err(|e| ScrError::BadInput(format!("camera: {e}")))?;
        self.xn.clear();
        self.xw.clear();
        for (p, x) in pixels.iter().zip(points) {
            if !(x.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite())) {
                continue;
            }
            if let Some(n) = camera.pixel_to_normalized(p) {
                self.xn.push(n);
                self.xw.push(*x);
            }
        }
        let o = self.opts;
        let n = self.xn.len();
        let mut result = RansacResult { pose: None, failure: None, inliers: 0, soft_inliers: 0.0, cells: n, sampled: 0, hypotheses: 0, draws: 0 };
        if n < 4 {
            result.failure = Some(NoPose::TooFewCells);
            return Ok(result);
        }
        let (fx, fy) = (camera.pinhole.fx, camera.pinhole.fy);
        let sampled = match gate {
            Some(g) if g.radius_px > 0.0 => {
                let gated = gate_first(&mut self.xn, &mut self.xw, &mut self.near, g, fx, fy);
                if gated >= MIN_GATED_CELLS { gated } else { n }
            }
            _ => n,
        };
        result.sampled = sampled;
        let data = PnpData { xn: &self.xn, xw: &self.xw, fx, fy };
        let tau2 = o.inlier_threshold_px * o.inlier_threshold_px;
        let mut estimator =
            ScrEstimator { data, sampled, tau2, tau: o.inlier_threshold_px, beta: o.soft_beta, spread2: o.min_sample_spread_m * o.min_sample_spread_m };
        let (best, stats) = self.runner.run(&mut estimator, &o.runner_options());
        result.hypotheses = stats.productive_samples;
        result.draws = stats.iterations;
        let Some(mut pose) = best else {
            result.failure = Some(NoPose::NoHypothesis);
            return Ok(result);
        };
        let soft = -stats.cost;
        result.soft_inliers = soft;
        let lm = LmOptions {
            loss: RobustLoss { kind: LossKind::Huber, scale_px: 0.5 * o.inlier_threshold_px },
            max_iterations: o.refine_iterations,
            ..Default::default()
        };
        select(&data, &pose, tau2, &mut self.indices);
        for _ in 0..o.refine_rounds {
            if self.indices.len() < 4 {
                break;
            }
            let mut candidate = pose;
            refine_absolute_pose(&data, &mut candidate, &self.indices, &lm);
            if !candidate.is_finite() {
                break;
            }
            let before = self.indices.len();
            let changed = select(&data, &candidate, tau2, &mut self.indices);
            if self.indices.len() + 2 < before {
                // The refit lost consensus: keep the previous pose and its inliers.
                select(&data, &pose, tau2, &mut self.indices);
                break;
            }
            pose = candidate;
            if !changed {
                break;
            }
        }
        result.inliers = self.indices.len();
        result.pose = Some(pose);
        if result.inliers < o.min_inliers || (result.inliers as f64) < o.min_inlier_ratio * n as f64 {
            result.failure = Some(NoPose::TooFewInliers);
        }
        Ok(result)
    }
}

/// SCR's RANSAC problem on plumb-geometry's estimator layer: P3P on three cells checked by
/// a fourth, the soft inlier count as (negated) cost, no local optimisation (the winner is
/// refined once, after sampling).
struct ScrEstimator<'a> {
    data: PnpData<'a>,
    /// Samples come from the first `sampled` cells; every cell scores.
    sampled: usize,
    tau: f64,
    tau2: f64,
    beta: f64,
    /// Sampled world points closer than this (squared metres) are a degenerate sample.
    spread2: f64,
}

impl Estimator for ScrEstimator<'_> {
    type Model = CamFromWorld;
    const SAMPLE_SIZE: usize = 4;
    /// P3P gives at most 4 solutions; the fourth cell keeps one.
    const MAX_MODELS: usize = 4;

    fn num_data(&self) -> usize {
        self.sampled
    }

    fn generate(&mut self, sample: &[usize], models: &mut Vec<CamFromWorld>) {
        let x = [self.data.xw[sample[0]], self.data.xw[sample[1]], self.data.xw[sample[2]]];
        if (x[0] - x[1]).norm_squared() < self.spread2 || (x[0] - x[2]).norm_squared() < self.spread2 || (x[1] - x[2]).norm_squared() < self.spread2 {
            return;
        }
        let b = [sample[0], sample[1], sample[2]].map(|i| Vector3::new(self.data.xn[i].x, self.data.xn[i].y, 1.0));
        p3p(&b, &x, models);
        // Keep the solution the fourth cell agrees with most, if it agrees within tau.
        let error4 = |m: &CamFromWorld| self.data.residual(m, sample[3]).map_or(f64::INFINITY, |r| r.norm_squared());
        let chosen = models.iter().copied().map(|m| (m, error4(&m))).filter(|(_, e)| *e < self.tau2).min_by(|a, b| a.1.total_cmp(&b.1));
        models.clear();
        models.extend(chosen.map(|(m, _)| m));
    }

    /// Cost `-Σ sigmoid(beta (tau - e_i))`; cells behind the camera count 0. Stops once even
    /// a full count on the cells left could not bring the cost down to `bound`.
    fn score(&self, m: &CamFromWorld, bound: f64) -> Score {
        let n = self.data.xw.len();
        let mut sc = Score { cost: 0.0, inliers: 0 };
        for i in 0..n {
            if let Some(e2) = self.data.residual(m, i).map(|r| r.norm_squared()) {
                sc.cost -= 1.0 / (1.0 + (-self.beta * (self.tau - e2.sqrt())).exp());
                sc.inliers += usize::from(e2 < self.tau2);
            }
            if i % 64 == 63 && sc.cost - (n - 1 - i) as f64 > bound {
                return sc;
            }
        }
        sc
    }

    fn refine(&mut self, _: &CamFromWorld) -> Option<CamFromWorld> {
        None
    }
}

/// Where hypotheses are sampled when there is a prior: the cells whose predicted scene
/// coordinate projects within `radius_px` (input pixels) of the cell under `prior`. Between
/// two frames the camera moves centimetres and a few degrees, so a cell's correct coordinate
/// stays near its cell while most wrong ones (metres off) fall outside.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PriorGate {
    /// World-to-camera.
    pub prior: CamFromWorld,
    pub radius_px: f64,
}

/// Fewer cells than this inside the prior gate: the prior does not help, sample from all.
pub const MIN_GATED_CELLS: usize = 16;

/// Reorders the cells so that those whose world point projects within the gate's radius of
/// the cell under its prior (`PnpData::residual`: the projection and cheirality rule of the
/// scoring) come first; returns how many they are. Order within each part is not kept.
fn gate_first(xn: &mut [Vector2<f64>], xw: &mut [Vector3<f64>], near: &mut Vec<bool>, gate: &PriorGate, fx: f64, fy: f64) -> usize {
    let r2 = gate.radius_px * gate.radius_px;
    let data = PnpData { xn, xw, fx, fy };
    near.clear();
    near.extend((0..xn.len()).map(|i| data.residual(&gate.prior, i).is_some_and(|r| r.norm_squared() < r2)));
    let mut k = 0;
    for (i, &inside) in near.iter().enumerate() {
        if inside {
            xn.swap(i, k);
            xw.swap(i, k);
            k += 1;
        }
    }
    k
}

/// Inliers (squared error below `tau2`) into `indices`; whether the set changed.
fn select(data: &PnpData, pose: &CamFromWorld, tau2: f64, indices: &mut Vec<u32>) -> bool {
    let old = indices.len();
    let mut changed = false;
    let mut k = 0;
    for i in 0..data.xw.len() {
        if data.residual(pose, i).is_some_and(|r| r.norm_squared() < tau2) {
            if k < old {
                changed |= indices[k] != i as u32;
                indices[k] = i as u32;
            } else {
                changed = true;
                indices.push(i as u32);
            }
            k += 1;
        }
    }
    changed |= k != old;
    indices.truncate(k);
    changed
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
    use plumb_geometry::Pose;
    use plumb_geometry::ransac::SplitMix64;

    /// A 60 x 34 grid of cells seeing a box room, `outliers` of them with random coordinates.
    pub(crate) fn problem(outliers: f64, noise_m: f64, seed: u64) -> (Camera, Pose, Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
        let cam = Camera::pinhole(480, 270, 275.0, 275.0, 239.5, 134.5);
        let pose = Isometry3::from_parts(Translation3::new(1.0, -0.5, 0.3), UnitQuaternion::from_scaled_axis(Vector3::new(0.1, 0.8, -0.05)));
        let mut rng = SplitMix64::new(seed);
        let mut u = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let (mut px, mut xw) = (Vec::new(), Vec::new());
        for r in 0..34 {
            for c in 0..60 {
                let p = Vector2::new(8.0 * c as f64 + 3.5, 8.0 * r as f64 + 2.5);
                let depth = 2.0 + 4.0 * u();
                let xc = cam.unproject(&p).unwrap() * depth;
                let mut w = (pose * Point3::from(xc)).coords;
                if u() < outliers {
                    w = Vector3::new(10.0 * u() - 5.0, 10.0 * u() - 5.0, 10.0 * u() - 5.0);
                } else {
                    w += Vector3::new(u() - 0.5, u() - 0.5, u() - 0.5) * (2.0 * noise_m);
                }
                px.push(p);
                xw.push(w);
            }
        }
        (cam, pose, px, xw)
    }

    #[test]
    fn options_out_of_range_are_refused_with_their_key_by_validate_and_the_solver() {
        assert!(RansacOptions::default().validate().is_ok());
        for (o, key) in [
            (RansacOptions { hypotheses: 100_000_000_000, max_draws: usize::MAX, ..Default::default() }, "hypotheses"),
            (RansacOptions { max_draws: 10, ..Default::default() }, "max_draws"),
            (RansacOptions { max_draws: 1 << 40, ..Default::default() }, "max_draws"),
            (RansacOptions { inlier_threshold_px: f64::NAN, ..Default::default() }, "inlier_threshold_px"),
            (RansacOptions { min_sample_spread_m: f64::INFINITY, ..Default::default() }, "min_sample_spread_m"),
        ] {
            assert_eq!(o.validate().unwrap_err().key, key);
            let e = ScrRansac::new(o, 16).err().unwrap().to_string();
            assert!(e.contains(&format!("ransac.{key} = ")), "{e}");
        }
    }

    #[test]
    fn recovers_a_known_pose_through_outliers() {
        for (outliers, seed) in [(0.3, 1), (0.5, 2), (0.7, 3)] {
            let (cam, truth, px, xw) = problem(outliers, 0.01, seed);
            let mut r = ScrRansac::new(RansacOptions::default(), px.len()).unwrap();
            let out = r.solve(&px, &xw, &cam, None).unwrap();
            assert_eq!(out.failure, None, "outliers {outliers}");
            // All-inlier samples of four are rare at 80 % outliers: the draw budget may end first.
            assert!(out.hypotheses == 64 || (outliers > 0.5 && out.hypotheses >= 16 && out.draws == 2048), "{out:?}");
            let est = out.pose.unwrap().to_pose();
            let dt = (est.translation.vector - truth.translation.vector).norm();
            let dr = est.rotation.angle_to(&truth.rotation).to_degrees();
            assert!(dt < 0.02 && dr < 0.3, "outliers {outliers}: {dt} m, {dr} deg");
            let expect = (1.0 - outliers) * px.len() as f64;
            assert!((out.inliers as f64) > 0.8 * expect, "{} inliers, about {expect} expected", out.inliers);
        }
    }

    #[test]
    fn a_prior_gate_finds_the_pose_where_sampling_from_all_cells_does_not() {
        // 92 % outliers: all-inlier samples of four are about 4e-5 of the draws, so the budget
        // ends first; near a prior a few centimetres and a degree off, most outliers fall
        // outside the gate and the inliers inside it make the samples.
        let (cam, truth, px, xw) = problem(0.92, 0.01, 5);
        let mut r = ScrRansac::new(RansacOptions { min_inlier_ratio: 0.0, ..Default::default() }, px.len()).unwrap();
        let error = |out: &RansacResult| {
            let est = out.pose.map(|p| p.to_pose());
            est.map_or(f64::INFINITY, |e| (e.translation.vector - truth.translation.vector).norm())
        };
        let blind = r.solve(&px, &xw, &cam, None).unwrap();
        assert!(blind.failure.is_some() || error(&blind) > 0.1, "{blind:?}");
        let mut prior = truth;
        prior.translation.vector += Vector3::new(0.03, -0.02, 0.02);
        prior.rotation = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 1f64.to_radians(), 0.0)) * prior.rotation;
        let gate = PriorGate { prior: CamFromWorld::from_pose(&prior), radius_px: 40.0 };
        let gated = r.solve(&px, &xw, &cam, Some(&gate)).unwrap();
        assert_eq!(gated.failure, None, "{gated:?}");
        assert!(gated.sampled < px.len() / 4 && gated.sampled >= MIN_GATED_CELLS, "{gated:?}");
        assert!(error(&gated) < 0.02, "{} m", error(&gated));
        // A prior 3 m off gates in only outliers: no pose, never a confident wrong one.
        let mut lost = truth;
        lost.translation.vector += Vector3::new(3.0, 0.0, 0.0);
        let gate = PriorGate { prior: CamFromWorld::from_pose(&lost), radius_px: 40.0 };
        let far = r.solve(&px, &xw, &cam, Some(&gate)).unwrap();
        assert!(far.failure.is_some() || error(&far) < 0.02, "{far:?}");
    }

    #[test]
    fn garbage_gives_no_pose_with_a_reason() {
        let (cam, _, px, xw) = problem(1.0, 0.0, 4);
        let mut r = ScrRansac::new(RansacOptions::default(), px.len()).unwrap();
        let out = r.solve(&px, &xw, &cam, None).unwrap();
        assert!(out.failure.is_some(), "{out:?}");
        let nan = vec![Vector3::new(f64::NAN, 0.0, 0.0); px.len()];
        let out = r.solve(&px, &nan, &cam, None).unwrap();
        assert_eq!(out.failure, Some(NoPose::TooFewCells));
        assert!(r.solve(&px[1..], &xw, &cam, None).is_err());
        assert!(ScrRansac::new(RansacOptions { hypotheses: 0, ..Default::default() }, 10).is_err());
    }
}
