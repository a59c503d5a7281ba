//! Multi-view triangulation of one point from known camera poses: linear DLT, then
//! Gauss-Newton on the pixel reprojection errors, then acceptance checks (depth, largest
//! triangulation angle, per-view reprojection error). A point that fails a check is an `Err`
//! naming the check, so callers can count rejections per reason.

use nalgebra::{Matrix3, Matrix4, SymmetricEigen, Vector2, Vector3, Vector4};
use serde::{Deserialize, Serialize};

use crate::camera::Camera;
use crate::options::{OptionError, Validated, count, in_range, positive};
use crate::pose::{CamFromWorld, Pose};

/// One observation of the point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Camera-to-world pose of the view.
    pub pose: Pose,
    pub camera: Camera,
    /// Observed pixel.
    pub pixel: Vector2<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TriangulationOptions {
    /// The largest angle between two viewing rays must reach this (degrees).
    pub min_angle_deg: f64,
    /// Every view's reprojection error must stay below this (pixels).
    pub max_reproj_px: f64,
    /// Gauss-Newton iterations after the DLT.
    pub refine_iterations: usize,
}

impl Default for TriangulationOptions {
    fn default() -> Self {
        Self { min_angle_deg: 1.5, max_reproj_px: 4.0, refine_iterations: 10 }
    }
}

impl TriangulationOptions {
    /// Every value within what it can mean; [`triangulate`] refuses options this refuses.
    pub fn validate(&self) -> Validated {
        in_range("min_angle_deg", self.min_angle_deg, 0.0, 90.0)?;
        positive("max_reproj_px", self.max_reproj_px, crate::absolute_pose::MAX_PIXELS)?;
        count("refine_iterations", self.refine_iterations, 0, crate::absolute_pose::MAX_LM_ITERATIONS)
    }
}

/// A triangulated point and its quality.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriangulatedPoint {
    pub point: Vector3<f64>,
    /// Largest angle between two viewing rays, degrees.
    pub max_angle_deg: f64,
    pub max_reproj_px: f64,
    pub mean_reproj_px: f64,
}

/// Why no point was accepted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TriangulationError {
    #[error("bad option: {0}")]
    BadOptions(OptionError),
    #[error("{0} observations, at least 2 are needed")]
    TooFewViews(usize),
    #[error("observation {0} has a non-finite value or an unusable camera")]
    BadObservation(usize),
    #[error("the linear system is degenerate (point at infinity or identical rays)")]
    Degenerate,
    #[error("triangulation angle {angle_deg:.3} deg below the minimum")]
    SmallAngle { angle_deg: f64 },
    #[error("point is behind camera {0}")]
    BehindCamera(usize),
    #[error("reprojection error {error_px:.2} px in view {view} above the maximum")]
    Reprojection { view: usize, error_px: f64 },
}

/// Triangulates one point seen in `obs` (at least two views).
pub fn triangulate(obs: &[Observation], opts: &TriangulationOptions) -> Result<TriangulatedPoint, TriangulationError> {
    opts.validate().map_err(TriangulationError::BadOptions)?;
    if obs.len() < 2 {
        return Err(TriangulationError::TooFewViews(obs.len()));
    }
    // Normalised observations and world-to-camera transforms.
    let mut a = Matrix4::zeros();
    for (k, o) in obs.iter().enumerate() {
        let xn = (o.camera.validate().is_ok() && o.pose.to_homogeneous().iter().all(|v| v.is_finite()))
            .then(|| o.camera.pixel_to_normalized(&o.pixel))
            .flatten()
            .ok_or(TriangulationError::BadObservation(k))?;
        let m = CamFromWorld::from_pose(&o.pose);
        let p = m.r.insert_column(3, 0.0);
        let mut p = p;
        p.set_column(3, &m.t);
        // Rows x·P3 - P1 and y·P3 - P2, each normalised so every view weighs the same.
        for row in [p.row(2) * xn.x - p.row(0), p.row(2) * xn.y - p.row(1)] {
            let r = row / row.norm().max(1e-300);
            a += r.transpose() * r;
        }
    }
    if !a.iter().all(|v| v.is_finite()) {
        return Err(TriangulationError::Degenerate);
    }
    let eig = SymmetricEigen::new(a);
    let k = eig.eigenvalues.imin();
    let hom: Vector4<f64> = eig.eigenvectors.column(k).into_owned();
    if !(hom[3].abs() > 1e-12 * hom.norm()) {
        return Err(TriangulationError::Degenerate);
    }
    let mut x = Vector3::new(hom[0], hom[1], hom[2]) / hom[3];
    if !x.iter().all(|v| v.is_finite()) {
        return Err(TriangulationError::Degenerate);
    }

    // Gauss-Newton on pixel residuals (undistorted pixels, as in the PnP refinement).
    for _ in 0..opts.refine_iterations {
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        for o in obs {
            let m = CamFromWorld::from_pose(&o.pose);
            let pc = m.transform(&x);
            if pc.z <= 0.0 {
                continue;
            }
            let Some(xn) = o.camera.pixel_to_normalized(&o.pixel) else {
                continue;
            };
            let k = &o.camera.pinhole;
            let iz = 1.0 / pc.z;
            let r = Vector2::new(k.fx * (pc.x * iz - xn.x), k.fy * (pc.y * iz - xn.y));
            let jp = k.project_jacobian(&pc) * m.r;
            h += jp.transpose() * jp;
            g += jp.transpose() * r;
        }
        let Some(step) = h.cholesky().map(|c| -c.solve(&g)) else {
            break;
        };
        x += step;
        if step.norm() < 1e-12 * (1.0 + x.norm()) {
            break;
        }
    }

    // Checks: in front of every camera, enough parallax, small reprojection errors.
    let mut rays = Vec::with_capacity(obs.len());
    let (mut max_err, mut sum_err) = (0.0f64, 0.0);
    for (k, o) in obs.iter().enumerate() {
        let m = CamFromWorld::from_pose(&o.pose);
        let pc = m.transform(&x);
        let Some(px) = o.camera.project(&pc) else {
            return Err(TriangulationError::BehindCamera(k));
        };
        let err = (px - o.pixel).norm();
        if !(err <= opts.max_reproj_px) {
            return Err(TriangulationError::Reprojection { view: k, error_px: err });
        }
        max_err = max_err.max(err);
        sum_err += err;
        rays.push((x - o.pose.translation.vector).normalize());
    }
    let mut min_cos: f64 = 1.0;
    for i in 0..rays.len() {
        for j in i + 1..rays.len() {
            min_cos = min_cos.min(rays[i].dot(&rays[j]));
        }
    }
    let angle_deg = min_cos.clamp(-1.0, 1.0).acos().to_degrees();
    if angle_deg < opts.min_angle_deg {
        return Err(TriangulationError::SmallAngle { angle_deg });
    }
    Ok(TriangulatedPoint { point: x, max_angle_deg: angle_deg, max_reproj_px: max_err, mean_reproj_px: sum_err / obs.len() as f64 })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};

    fn cam() -> Camera {
        Camera::pinhole(640, 480, 500.0, 500.0, 319.5, 239.5)
    }

    /// Cameras on an arc looking at the origin region.
    fn view(angle: f64) -> Pose {
        let c = Vector3::new(4.0 * angle.sin(), 0.2, -4.0 * angle.cos());
        let q = UnitQuaternion::face_towards(&(-c), &Vector3::new(0.0, -1.0, 0.0));
        // face_towards makes +z look along the direction: exactly the OpenCV forward axis.
        Isometry3::from_parts(Translation3::from(c), q)
    }

    fn observe(pose: &Pose, x: &Vector3<f64>, noise: Vector2<f64>) -> Observation {
        let pc = pose.inverse() * Point3::from(*x);
        Observation { pose: *pose, camera: cam(), pixel: cam().project(&pc.coords).unwrap() + noise }
    }

    #[test]
    fn options_out_of_range_are_refused_by_the_solver_with_their_key() {
        let obs = [Observation { pose: Pose::identity(), camera: Camera::pinhole(640, 480, 500.0, 500.0, 319.5, 239.5), pixel: Vector2::new(1.0, 2.0) }; 2];
        let bad = TriangulationOptions { max_reproj_px: f64::NAN, ..Default::default() };
        match triangulate(&obs, &bad) {
            Err(TriangulationError::BadOptions(e)) => assert_eq!(e.key, "max_reproj_px"),
            other => panic!("{other:?}"),
        }
        assert!(TriangulationOptions::default().validate().is_ok());
        assert_eq!(TriangulationOptions { refine_iterations: 1 << 40, ..Default::default() }.validate().unwrap_err().key, "refine_iterations");
    }

    #[test]
    fn recovers_a_point_from_noisy_views() {
        let x = Vector3::new(0.3, -0.2, 0.5);
        let noises = [Vector2::new(0.5, -0.3), Vector2::new(-0.4, 0.2), Vector2::new(0.1, 0.6)];
        let obs: Vec<_> = [-0.3, 0.0, 0.35].iter().zip(noises).map(|(a, n)| observe(&view(*a), &x, n)).collect();
        let t = triangulate(&obs, &TriangulationOptions::default()).unwrap();
        assert!((t.point - x).norm() < 0.01, "{}", t.point);
        assert!(t.max_angle_deg > 30.0 && t.max_reproj_px < 1.0);
        // Exact data: exact point.
        let exact: Vec<_> = [-0.2, 0.3].iter().map(|a| observe(&view(*a), &x, Vector2::zeros())).collect();
        assert!((triangulate(&exact, &TriangulationOptions::default()).unwrap().point - x).norm() < 1e-9);
    }

    #[test]
    fn rejects_what_it_should() {
        let x = Vector3::new(0.3, -0.2, 0.5);
        let o = TriangulationOptions::default();
        let narrow: Vec<_> = [0.0, 0.01].iter().map(|a| observe(&view(*a), &x, Vector2::zeros())).collect();
        assert!(matches!(triangulate(&narrow, &o), Err(TriangulationError::SmallAngle { .. })));
        let mut bad: Vec<_> = [-0.3, 0.0, 0.3].iter().map(|a| observe(&view(*a), &x, Vector2::zeros())).collect();
        bad[1].pixel.x += 40.0;
        assert!(matches!(triangulate(&bad, &o), Err(TriangulationError::Reprojection { .. })));
        assert_eq!(triangulate(&bad[..1], &o), Err(TriangulationError::TooFewViews(1)));
        bad[2].pixel.y = f64::NAN;
        assert_eq!(triangulate(&bad, &o), Err(TriangulationError::BadObservation(2)));
    }
}
