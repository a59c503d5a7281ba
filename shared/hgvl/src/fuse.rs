//! Multi-frame fix: K poses of a stationary robot fused into one, robustly, with their spread.
//!
//! The medoid (the pose closest to all others in a combined rotation/translation distance)
//! anchors the fix; poses farther from it than the agreement bounds are rejected as outliers;
//! the rest are averaged (translation mean, sign-aligned quaternion mean, which is the chordal
//! L2 mean for rotations this close). The spread is the largest deviation of a kept pose from
//! the fused one: a tight spread is what "the robot may drill" rests on.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use plumb_geometry::Pose;
use plumb_geometry::metrics::rotation_error_deg;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FuseOptions {
    /// A pose agrees with the medoid within these bounds.
    pub max_rot_deg: f64,
    pub max_trans_m: f64,
    /// More than this fraction of the given poses must agree (else no fix): 0.5 = a majority.
    pub min_agreeing_fraction: f64,
}

impl Default for FuseOptions {
    fn default() -> Self {
        Self { max_rot_deg: 1.0, max_trans_m: 0.03, min_agreeing_fraction: 0.5 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FusedPose {
    #[serde(skip)]
    pub pose: Pose,
    /// Indices of the poses that were averaged.
    pub used: Vec<usize>,
    /// Indices rejected as disagreeing with the majority.
    pub rejected: Vec<usize>,
    /// Largest deviation of a used pose from the fused pose.
    pub spread_rot_deg: f64,
    pub spread_trans_m: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FuseError {
    #[error("no poses to fuse")]
    Empty,
    #[error("pose {0} is not finite")]
    NonFinite(usize),
    #[error("only {agreeing} of {total} poses agree within {rot_deg} deg / {trans_m} m; no fix")]
    Disagree { agreeing: usize, total: usize, rot_deg: f64, trans_m: f64 },
}

fn distance(a: &Pose, b: &Pose, opts: &FuseOptions) -> f64 {
    let r = rotation_error_deg(&a.rotation, &b.rotation) / opts.max_rot_deg.max(1e-9);
    let t = (a.translation.vector - b.translation.vector).norm() / opts.max_trans_m.max(1e-12);
    r.max(t)
}

/// Fuses the poses of frames taken while the robot stood still.
pub fn fuse_stationary(poses: &[Pose], opts: &FuseOptions) -> Result<FusedPose, FuseError> {
    if poses.is_empty() {
        return Err(FuseError::Empty);
    }
    for (i, p) in poses.iter().enumerate() {
        let q = p.rotation.quaternion();
        if !p.translation.vector.iter().chain(q.coords.iter()).all(|v| v.is_finite()) {
            return Err(FuseError::NonFinite(i));
        }
    }
    let medoid = (0..poses.len())
        .min_by(|&a, &b| {
            let sa: f64 = poses.iter().map(|p| distance(&poses[a], p, opts).min(10.0)).sum();
            let sb: f64 = poses.iter().map(|p| distance(&poses[b], p, opts).min(10.0)).sum();
            sa.total_cmp(&sb)
        })
        .unwrap_or(0);
    let (used, rejected): (Vec<usize>, Vec<usize>) = (0..poses.len()).partition(|&i| distance(&poses[medoid], &poses[i], opts) <= 1.0);
    if (used.len() as f64) <= opts.min_agreeing_fraction * poses.len() as f64 {
        return Err(FuseError::Disagree { agreeing: used.len(), total: poses.len(), rot_deg: opts.max_rot_deg, trans_m: opts.max_trans_m });
    }
    let anchor = poses[medoid].rotation.quaternion().coords;
    let mut t = Vector3::zeros();
    let mut q = nalgebra::Vector4::zeros();
    for &i in &used {
        t += poses[i].translation.vector;
        let c = poses[i].rotation.quaternion().coords;
        q += if c.dot(&anchor) < 0.0 { -c } else { c };
    }
    t /= used.len() as f64;
    let rotation = UnitQuaternion::from_quaternion(Quaternion::from(q));
    let pose = Pose::from_parts(t.into(), rotation);
    let spread_rot_deg = used.iter().map(|&i| rotation_error_deg(&poses[i].rotation, &rotation)).fold(0.0, f64::max);
    let spread_trans_m = used.iter().map(|&i| (poses[i].translation.vector - t).norm()).fold(0.0, f64::max);
    Ok(FusedPose { pose, used, rejected, spread_rot_deg, spread_trans_m })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    fn pose(t: [f64; 3], axis_angle: [f64; 3]) -> Pose {
        Pose::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_scaled_axis(Vector3::from(axis_angle)))
    }

    #[test]
    fn fuses_agreeing_poses_and_rejects_an_outlier() {
        let base = [1.0, 2.0, 0.5];
        let poses = vec![
            pose([1.005, 2.0, 0.5], [0.0, 0.002, 0.0]),
            pose([0.995, 2.0, 0.5], [0.0, -0.002, 0.0]),
            pose([1.0, 2.003, 0.5], [0.001, 0.0, 0.0]),
            pose([1.4, 2.0, 0.5], [0.0, 0.3, 0.0]),
        ];
        let f = fuse_stationary(&poses, &FuseOptions::default()).unwrap();
        assert_eq!(f.rejected, vec![3]);
        assert_eq!(f.used, vec![0, 1, 2]);
        assert!((f.pose.translation.vector - Vector3::from(base)).norm() < 0.003);
        assert!(f.spread_trans_m > 0.004 && f.spread_trans_m < 0.01, "{}", f.spread_trans_m);
        assert!(f.spread_rot_deg < 0.2);
    }

    #[test]
    fn identical_poses_have_zero_spread_and_quaternion_sign_does_not_matter() {
        let p = pose([0.0, 0.0, 1.0], [0.3, -0.2, 1.0]);
        let mut flipped = p;
        flipped.rotation = UnitQuaternion::new_unchecked(-p.rotation.into_inner());
        let f = fuse_stationary(&[p, flipped, p], &FuseOptions::default()).unwrap();
        assert!(f.spread_rot_deg < 1e-6 && f.spread_trans_m < 1e-12);
        assert!(rotation_error_deg(&f.pose.rotation, &p.rotation) < 1e-6);
    }

    #[test]
    fn disagreement_and_bad_input_are_errors() {
        let opts = FuseOptions::default();
        assert_eq!(fuse_stationary(&[], &opts), Err(FuseError::Empty));
        let spread = [pose([0.0; 3], [0.0; 3]), pose([1.0, 0.0, 0.0], [0.0; 3]), pose([2.0, 0.0, 0.0], [0.0; 3])];
        assert!(matches!(fuse_stationary(&spread, &opts), Err(FuseError::Disagree { agreeing: 1, total: 3, .. })));
        // Two poses that disagree have no majority.
        assert!(matches!(fuse_stationary(&spread[..2], &opts), Err(FuseError::Disagree { agreeing: 1, total: 2, .. })));
        let nan = pose([f64::NAN, 0.0, 0.0], [0.0; 3]);
        assert_eq!(fuse_stationary(&[nan], &opts), Err(FuseError::NonFinite(0)));
    }
}
