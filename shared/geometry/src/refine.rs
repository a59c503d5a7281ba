//! Non-linear absolute pose refinement: robust Levenberg-Marquardt on reprojection errors.
//!
//! Residual of point i, in pixels of the undistorted camera:
//!
//! ```text
//! P = R X_i + t,  r_i = (fx (P.x/P.z - u_i), fy (P.y/P.z - v_i))
//! ```
//!
//! with (u_i, v_i) the undistorted normalised observation. The pose is updated on the left,
//! `R <- exp(ω) R`, `t <- exp(ω) t + v`, so the normal matrix is the information of the
//! world-to-camera perturbation ξ = (ω, v); see [`crate::absolute_pose`] for the covariance.
//! Robust losses act on the squared residual norm s = |r|² through IRLS weights ρ'(s).
//! Nothing here allocates.

use nalgebra::{Matrix2, Matrix2x6, Matrix3, Matrix6, Rotation3, Vector2, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::pose::CamFromWorld;

/// Which robust loss ρ(s) of the squared residual norm s.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// ρ(s) = s (least squares).
    Trivial,
    /// ρ(s) = s for √s <= c, else 2c√s - c².
    Huber,
    /// ρ(s) = c² ln(1 + s/c²).
    Cauchy,
    /// ρ(s) = min(s, c²).
    Truncated,
}

/// A robust loss with its scale c in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobustLoss {
    pub kind: LossKind,
    pub scale_px: f64,
}

impl RobustLoss {
    pub const TRIVIAL: Self = Self { kind: LossKind::Trivial, scale_px: 1.0 };

    /// ρ(s).
    #[inline]
    pub fn cost(&self, s: f64) -> f64 {
        let c2 = self.scale_px * self.scale_px;
        match self.kind {
            LossKind::Trivial => s,
            LossKind::Huber => {
                if s <= c2 {
                    s
                } else {
                    2.0 * self.scale_px * s.sqrt() - c2
                }
            }
            LossKind::Cauchy => c2 * (s / c2).ln_1p(),
            LossKind::Truncated => s.min(c2),
        }
    }

    /// ρ'(s), the IRLS weight.
    #[inline]
    pub fn weight(&self, s: f64) -> f64 {
        let c2 = self.scale_px * self.scale_px;
        match self.kind {
            LossKind::Trivial => 1.0,
            LossKind::Huber => {
                if s <= c2 {
                    1.0
                } else {
                    self.scale_px / s.sqrt()
                }
            }
            LossKind::Cauchy => 1.0 / (1.0 + s / c2),
            LossKind::Truncated => {
                if s < c2 {
                    1.0
                } else {
                    0.0
                }
            }
        }
    }
}

/// 2D-3D correspondences as the refinement sees them.
#[derive(Debug, Clone, Copy)]
pub struct PnpData<'a> {
    /// Undistorted normalised observations.
    pub xn: &'a [Vector2<f64>],
    /// World points.
    pub xw: &'a [Vector3<f64>],
    pub fx: f64,
    pub fy: f64,
}

impl PnpData<'_> {
    /// Pixel residual of point `i`; `None` when the point is not in front of the camera.
    #[inline]
    pub fn residual(&self, pose: &CamFromWorld, i: usize) -> Option<Vector2<f64>> {
        let p = pose.transform(&self.xw[i]);
        if !(p.z > crate::camera::MIN_DEPTH) {
            return None;
        }
        let iz = 1.0 / p.z;
        Some(Vector2::new(self.fx * (p.x * iz - self.xn[i].x), self.fy * (p.y * iz - self.xn[i].y)))
    }

    /// Residual and its Jacobian with respect to the left perturbation ξ = (ω, v).
    #[inline]
    pub fn residual_jacobian(&self, pose: &CamFromWorld, i: usize) -> Option<(Vector2<f64>, Matrix2x6<f64>)> {
        let p = pose.transform(&self.xw[i]);
        if !(p.z > crate::camera::MIN_DEPTH) {
            return None;
        }
        let iz = 1.0 / p.z;
        let (u, v) = (p.x * iz, p.y * iz);
        let (fx, fy) = (self.fx, self.fy);
        let r = Vector2::new(fx * (u - self.xn[i].x), fy * (v - self.xn[i].y));
        #[rustfmt::skip]
        let j = Matrix2x6::new(
            -fx * u * v, fx * (1.0 + u * u), -fx * v, fx * iz, 0.0, -fx * u * iz,
            -fy * (1.0 + v * v), fy * u * v, fy * u, 0.0, fy * iz, -fy * v * iz,
        );
        Some((r, j))
    }
}

/// Applies the left update ξ = (ω, v): `R <- exp(ω) R`, `t <- exp(ω) t + v`.
#[inline]
pub fn apply_update(pose: &CamFromWorld, xi: &Vector6<f64>) -> CamFromWorld {
    let dr = Rotation3::new(Vector3::new(xi[0], xi[1], xi[2])).into_inner();
    CamFromWorld { r: dr * pose.r, t: dr * pose.t + Vector3::new(xi[3], xi[4], xi[5]) }
}

/// Options of one Levenberg-Marquardt run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmOptions {
    pub loss: RobustLoss,
    pub max_iterations: usize,
    /// Stop when the step norm falls below this (radians / metres).
    pub step_tolerance: f64,
    /// Stop when the relative cost decrease falls below this.
    pub cost_tolerance: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self { loss: RobustLoss::TRIVIAL, max_iterations: 25, step_tolerance: 1e-10, cost_tolerance: 1e-12 }
    }
}

/// What one refinement did, and the linearisation at its final pose.
#[derive(Debug, Clone, Copy)]
pub struct LmSummary {
    pub initial_cost: f64,
    /// Σ ρ(s_i) at the final pose.
    pub cost: f64,
    pub iterations: usize,
    /// Σ ρ'(s_i) J_iᵀ J_i at the final pose (information of ξ, up to σ²).
    pub normal_matrix: Matrix6<f64>,
    /// Σ ρ'(s_i) s_i at the final pose.
    pub weighted_sq_sum: f64,
    /// Points in front of the camera at the final pose.
    pub points_used: usize,
}

/// Penalty for a point that falls behind the camera during refinement: large, finite.
const BEHIND_CAMERA_SQ_PX: f64 = 1e8;

struct Linearisation {
    cost: f64,
    h: Matrix6<f64>,
    g: Vector6<f64>,
    wss: f64,
    used: usize,
}

fn linearise(data: &PnpData, pose: &CamFromWorld, indices: &[u32], loss: &RobustLoss) -> Linearisation {
    let mut lin = Linearisation { cost: 0.0, h: Matrix6::zeros(), g: Vector6::zeros(), wss: 0.0, used: 0 };
    for &i in indices {
        match data.residual_jacobian(pose, i as usize) {
            Some((r, j)) => {
                let s = r.norm_squared();
                let w = loss.weight(s);
                lin.cost += loss.cost(s);
                lin.wss += w * s;
                lin.used += 1;
                if w > 0.0 {
                    let jt = j.transpose();
                    lin.h += (jt * w) * j;
                    lin.g += jt * (r * w);
                }
            }
            None => lin.cost += loss.cost(BEHIND_CAMERA_SQ_PX),
        }
    }
    lin
}

/// Robust cost Σ ρ(s_i) of `pose` over `indices`.
pub fn pose_cost(data: &PnpData, pose: &CamFromWorld, indices: &[u32], loss: &RobustLoss) -> f64 {
    indices.iter().map(|&i| loss.cost(data.residual(pose, i as usize).map_or(BEHIND_CAMERA_SQ_PX, |r| r.norm_squared()))).sum()
}

/// Levenberg-Marquardt on the points `indices`, starting from (and updating) `pose`.
pub fn refine_absolute_pose(data: &PnpData, pose: &mut CamFromWorld, indices: &[u32], opts: &LmOptions) -> LmSummary {
    levenberg_marquardt(pose, opts, |p| linearise(data, p, indices, &opts.loss))
}

/// The world points' uncertainty, for [`refine_absolute_pose_weighted`].
#[derive(Debug, Clone, Copy)]
pub struct PointUncertainty<'a> {
    /// Covariance of each world point (m², world frame), indexed like `PnpData::xw`.
    pub covariance: &'a [Matrix3<f64>],
    /// Noise of an observed keypoint, pixels.
    pub pixel_sigma_px: f64,
}

/// Levenberg-Marquardt like [`refine_absolute_pose`], with each residual whitened by its
/// covariance: the pixel noise plus the world point's covariance projected into the image,
/// `C = σ² I + A Σ Aᵀ` with `A = ∂r/∂X` (re-linearised at every step). A point whose error
/// (say depth noise along the ray of the view it was lifted from) moves its projection far
/// counts for less; with zero point covariance this is [`refine_absolute_pose`]. Residuals are
/// scaled by σ so that the loss scale stays in pixels.
pub fn refine_absolute_pose_weighted(data: &PnpData, pose: &mut CamFromWorld, indices: &[u32], points: &PointUncertainty, opts: &LmOptions) -> LmSummary {
    levenberg_marquardt(pose, opts, |p| linearise_weighted(data, p, indices, points, &opts.loss))
}

fn linearise_weighted(data: &PnpData, pose: &CamFromWorld, indices: &[u32], points: &PointUncertainty, loss: &RobustLoss) -> Linearisation {
    let mut lin = Linearisation { cost: 0.0, h: Matrix6::zeros(), g: Vector6::zeros(), wss: 0.0, used: 0 };
    let s2 = points.pixel_sigma_px * points.pixel_sigma_px;
    for &i in indices {
        let Some((r, j)) = data.residual_jacobian(pose, i as usize) else {
            lin.cost += loss.cost(BEHIND_CAMERA_SQ_PX);
            continue;
        };
        // ∂r/∂X = ∂r/∂P R, and ∂r/∂P is the translational block of the pose Jacobian.
        let a = j.fixed_view::<2, 3>(0, 3) * pose.r;
        let c = Matrix2::identity() * s2 + a * points.covariance.get(i as usize).copied().unwrap_or_else(Matrix3::zeros) * a.transpose();
        let Some(w) = c.try_inverse().filter(|w| w.iter().all(|v| v.is_finite())) else { continue };
        // Whitened, in units of the pixel noise: C = σ² I gives the plain residual.
        let w = w * s2;
        let s = (r.transpose() * w * r)[0];
        let rho = loss.weight(s);
        lin.cost += loss.cost(s);
        lin.wss += rho * s;
        lin.used += 1;
        if rho > 0.0 {
            let jtw = j.transpose() * w;
            lin.h += (jtw * j) * rho;
            lin.g += (jtw * r) * rho;
        }
    }
    lin
}

/// The LM loop around a linearisation of the cost at a pose.
fn levenberg_marquardt(pose: &mut CamFromWorld, opts: &LmOptions, linearise_at: impl Fn(&CamFromWorld) -> Linearisation) -> LmSummary {
    let mut lin = linearise_at(pose);
    let initial_cost = lin.cost;
    let mut lambda = 1e-4;
    let mut iterations = 0;
    while iterations < opts.max_iterations {
        iterations += 1;
        let mut a = lin.h;
        for k in 0..6 {
            a[(k, k)] += lambda * a[(k, k)].max(1e-9);
        }
        let Some(chol) = a.cholesky() else {
            lambda *= 10.0;
            if lambda > 1e8 {
                break;
            }
            continue;
        };
        let step = -chol.solve(&lin.g);
        let candidate = apply_update(pose, &step);
        let next = linearise_at(&candidate);
        if next.cost < lin.cost {
            let decrease = (lin.cost - next.cost) / lin.cost.max(1e-300);
            *pose = candidate;
            lin = next;
            lambda = (lambda * 0.1).max(1e-10);
            if step.norm() < opts.step_tolerance || decrease < opts.cost_tolerance {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e8 || step.norm() < opts.step_tolerance {
                break;
            }
        }
    }
    LmSummary { initial_cost, cost: lin.cost, iterations, normal_matrix: lin.h, weighted_sq_sum: lin.wss, points_used: lin.used }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> (CamFromWorld, Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
        let gt = CamFromWorld { r: Rotation3::new(Vector3::new(0.2, -0.4, 0.1)).into_inner(), t: Vector3::new(0.3, -0.1, 0.5) };
        let mut xn = Vec::new();
        let mut xw = Vec::new();
        for k in 0..40 {
            let f = k as f64;
            let xc = Vector3::new((f * 0.37).sin(), (f * 0.61).cos() * 0.6, 2.0 + (f * 0.13).sin().abs() * 4.0);
            xw.push(gt.r.transpose() * (xc - gt.t));
            // Small deterministic "noise" so the optimum is not exactly the ground truth.
            xn.push(Vector2::new(xc.x / xc.z + 1e-4 * (f * 1.7).sin(), xc.y / xc.z + 1e-4 * (f * 2.3).cos()));
        }
        (gt, xn, xw)
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let (gt, xn, xw) = scene();
        let data = PnpData { xn: &xn, xw: &xw, fx: 500.0, fy: 480.0 };
        let h = 1e-7;
        for i in [0, 7, 23] {
            let (_, j) = data.residual_jacobian(&gt, i).unwrap();
            for c in 0..6 {
                let mut d = Vector6::zeros();
                d[c] = h;
                let plus = data.residual(&apply_update(&gt, &d), i).unwrap();
                let minus = data.residual(&apply_update(&gt, &(-d)), i).unwrap();
                let fd = (plus - minus) / (2.0 * h);
                let err = (fd - j.column(c)).norm();
                assert!(err < 1e-4 * (1.0 + fd.norm()), "point {i} param {c}: fd {fd} vs {}", j.column(c));
            }
        }
    }

    #[test]
    fn robust_weights_are_loss_derivatives() {
        for kind in [LossKind::Trivial, LossKind::Huber, LossKind::Cauchy] {
            let loss = RobustLoss { kind, scale_px: 2.0 };
            for s in [0.5, 3.9, 4.1, 30.0] {
                let h = 1e-6;
                let fd = (loss.cost(s + h) - loss.cost(s - h)) / (2.0 * h);
                assert!((fd - loss.weight(s)).abs() < 1e-6, "{kind:?} at {s}");
            }
        }
    }

    #[test]
    fn converges_from_a_perturbed_pose() {
        let (gt, xn, xw) = scene();
        let data = PnpData { xn: &xn, xw: &xw, fx: 500.0, fy: 500.0 };
        let idx: Vec<u32> = (0..xn.len() as u32).collect();
        let mut pose = apply_update(&gt, &Vector6::new(0.05, -0.03, 0.02, 0.1, -0.05, 0.2));
        let opts = LmOptions { loss: RobustLoss { kind: LossKind::Huber, scale_px: 1.0 }, ..Default::default() };
        let s = refine_absolute_pose(&data, &mut pose, &idx, &opts);
        assert!(s.cost < s.initial_cost * 1e-3, "{} -> {}", s.initial_cost, s.cost);
        assert!((pose.r - gt.r).abs().max() < 1e-3 && (pose.t - gt.t).norm() < 1e-3);
        // At the optimum one more run does not move.
        let before = pose;
        refine_absolute_pose(&data, &mut pose, &idx, &opts);
        assert!((pose.t - before.t).norm() < 1e-9);
    }

    #[test]
    fn weighting_by_point_covariance_discounts_points_moved_along_their_uncertain_direction() {
        let (gt, xn, mut xw) = scene();
        // A reference camera far to the side lifted every third point; its depth error moves
        // those points along its rays by 15 cm, which the query sees across.
        let reference = Vector3::new(-3.0, 0.0, 0.0);
        let mut cov = vec![Matrix3::zeros(); xw.len()];
        for i in (0..xw.len()).step_by(3) {
            let ray = (xw[i] - reference).normalize();
            xw[i] += ray * 0.15 * if i % 2 == 0 { 1.0 } else { 0.6 };
            cov[i] = ray * ray.transpose() * (0.15 * 0.15);
        }
        let data = PnpData { xn: &xn, xw: &xw, fx: 500.0, fy: 500.0 };
        let idx: Vec<u32> = (0..xn.len() as u32).collect();
        let opts = LmOptions::default();
        let mut plain = gt;
        refine_absolute_pose(&data, &mut plain, &idx, &opts);
        let points = PointUncertainty { covariance: &cov, pixel_sigma_px: 0.5 };
        let mut weighted = gt;
        refine_absolute_pose_weighted(&data, &mut weighted, &idx, &points, &opts);
        let err = |p: &CamFromWorld| (p.r.transpose() * p.t - gt.r.transpose() * gt.t).norm();
        assert!(err(&weighted) < 0.3 * err(&plain), "weighted {:.4} m vs plain {:.4} m", err(&weighted), err(&plain));

        // Without point covariance both refinements are one and the same.
        let zero = vec![Matrix3::zeros(); xw.len()];
        let mut a = gt;
        refine_absolute_pose_weighted(&data, &mut a, &idx, &PointUncertainty { covariance: &zero, pixel_sigma_px: 0.5 }, &opts);
        assert!((a.t - plain.t).norm() < 1e-9 && (a.r - plain.r).abs().max() < 1e-9);
    }
}
