//! Rigid poses and their conversions (4x4 matrices, TUM quaternion order).

use nalgebra::{Isometry3, Matrix3, Matrix4, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A camera-to-world rigid transform (`T_wc`), metres.
pub type Pose = Isometry3<f64>;

/// Why a matrix is not a usable rigid pose.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// A matrix entry is NaN or infinite.
    #[error("pose contains a non-finite value")]
    NonFinite,
    /// The bottom row of a 4x4 transform is not (0, 0, 0, 1).
    #[error("bottom row is not 0 0 0 1")]
    BadBottomRow,
    /// The rotation block is not orthonormal with determinant +1 within tolerance.
    #[error("rotation block is not a rotation (max |R^T R - I| = {orthogonality:.2e}, det = {det:.4})")]
    NotARotation { orthogonality: f64, det: f64 },
}

/// Largest deviation of `R^T R` from the identity that is still accepted as a rotation.
/// 7-Scenes ground truth deviates by up to ~1e-2, so the check is loose and the matrix is
/// projected onto SO(3) afterwards.
pub const ROTATION_TOLERANCE: f64 = 5e-2;

/// Projects a nearly orthonormal 3x3 matrix onto SO(3) (closest rotation in Frobenius norm).
pub fn project_to_so3(m: &Matrix3<f64>) -> Rotation3<f64> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u.expect("svd u requested"), svd.v_t.expect("svd v_t requested"));
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    Rotation3::from_matrix_unchecked(u * d * v_t)
}

/// Converts a 4x4 homogeneous transform into a [`Pose`], checking that it is rigid and
/// projecting the rotation block onto SO(3).
pub fn pose_from_matrix(m: &Matrix4<f64>) -> Result<Pose, PoseError> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err(PoseError::NonFinite);
    }
    let bottom = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if bottom.iter().zip([0.0, 0.0, 0.0, 1.0]).any(|(a, b)| (a - b).abs() > 1e-6) {
        return Err(PoseError::BadBottomRow);
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let orthogonality = (r.transpose() * r - Matrix3::identity()).abs().max();
    let det = r.determinant();
    if orthogonality > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
        return Err(PoseError::NotARotation { orthogonality, det });
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&project_to_so3(&r));
    let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(Isometry3::from_parts(Translation3::from(t), rotation))
}

/// Pose as `[tx, ty, tz, qx, qy, qz, qw]` (TUM order), the order of every plumb text file.
pub fn pose_to_tum(p: &Pose) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    [t.x, t.y, t.z, q.i, q.j, q.k, q.w]
}

/// Inverse of [`pose_to_tum`]; the quaternion is normalised. `None` for a zero or
/// non-finite quaternion.
pub fn pose_from_tum(v: &[f64; 7]) -> Option<Pose> {
    if v.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let q = Quaternion::new(v[6], v[3], v[4], v[5]);
    if q.norm() < 1e-12 {
        return None;
    }
    Some(Isometry3::from_parts(Translation3::new(v[0], v[1], v[2]), UnitQuaternion::from_quaternion(q)))
}

/// World-to-camera transform `X_c = R X_w + t` as a plain matrix and vector: the form the
/// solvers work in (`T_cw`, the inverse of a [`Pose`]). `r` is a rotation up to rounding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CamFromWorld {
    pub r: Matrix3<f64>,
    pub t: Vector3<f64>,
}

impl CamFromWorld {
    /// The world-to-camera transform of a camera-to-world pose.
    pub fn from_pose(pose: &Pose) -> Self {
        let inv = pose.inverse();
        Self { r: inv.rotation.to_rotation_matrix().into_inner(), t: inv.translation.vector }
    }

    /// World point -> camera frame.
    #[inline]
    pub fn transform(&self, x_w: &Vector3<f64>) -> Vector3<f64> {
        self.r * x_w + self.t
    }

    /// The camera-to-world [`Pose`], with the rotation projected onto SO(3).
    pub fn to_pose(&self) -> Pose {
        let r = project_to_so3(&self.r);
        let q = UnitQuaternion::from_rotation_matrix(&r);
        Isometry3::from_parts(Translation3::from(-(r.transpose() * self.t)), q.inverse())
    }

    /// Same transform with the rotation projected onto SO(3) (after a minimal solver).
    pub fn orthonormalized(&self) -> Self {
        Self { r: project_to_so3(&self.r).into_inner(), t: self.t }
    }

    /// True when every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.r.iter().chain(self.t.iter()).all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cam_from_world_inverts_pose() {
        let p = Isometry3::new(Vector3::new(1.0, -2.0, 0.5), Vector3::new(0.1, 0.7, -0.3));
        let c = CamFromWorld::from_pose(&p);
        let x_w = Vector3::new(0.3, 0.2, 4.0);
        let x_c = c.transform(&x_w);
        assert!((p.transform_vector(&x_c) + p.translation.vector - x_w).norm() < 1e-12);
        assert!((c.to_pose().to_homogeneous() - p.to_homogeneous()).abs().max() < 1e-12);
    }

    #[test]
    fn tum_round_trip() {
        let p = Isometry3::new(Vector3::new(1.0, -2.0, 0.5), Vector3::new(0.1, 0.7, -0.3));
        let back = pose_from_tum(&pose_to_tum(&p)).unwrap();
        assert!((back.to_homogeneous() - p.to_homogeneous()).abs().max() < 1e-12);
    }

    #[test]
    fn rejects_non_rotation() {
        let mut m = Matrix4::identity();
        m[(0, 0)] = 2.0;
        assert!(matches!(pose_from_matrix(&m), Err(PoseError::NotARotation { .. })));
        m[(0, 0)] = f64::NAN;
        assert_eq!(pose_from_matrix(&m), Err(PoseError::NonFinite));
    }

    #[test]
    fn slightly_skewed_rotation_is_projected() {
        let mut m = Isometry3::new(Vector3::zeros(), Vector3::new(0.3, 0.2, 0.1)).to_homogeneous();
        m[(0, 1)] += 5e-3;
        let p = pose_from_matrix(&m).unwrap();
        let r = p.rotation.to_rotation_matrix().into_inner();
        assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-12);
    }
}
