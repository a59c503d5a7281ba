//! Pose accuracy metrics of the evaluation protocol: rotation / translation error, recall at
//! Ress et al.'s thresholds (plus the 7-Scenes 5°/5 cm), median errors, and ATE RMSE after a
//! Sim(3) alignment. Recall counts over ALL queries: a failed query is a miss.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Matrix4, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::align::{AlignError, align_sim3};
use crate::pose::{Pose, PoseError, project_to_so3};

/// One recall bin: a query counts if both errors are within the bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecallThreshold {
    /// Report key, e.g. "0.5deg_0.02m".
    pub key: &'static str,
    pub rot_deg: f64,
    pub trans_m: f64,
}

/// A published pose this far off (more than 10 deg or 1 m) is a wrong pose: the failure a
/// robot pays for. Reports count them next to recall.
pub const WRONG_POSE_ROT_DEG: f64 = 10.0;
pub const WRONG_POSE_TRANS_M: f64 = 1.0;

impl PoseErrors {
    /// Beyond 10 deg or 1 m (NaN errors count as wrong).
    pub fn is_wrong(&self) -> bool {
        !(self.rot_deg <= WRONG_POSE_ROT_DEG && self.trans_m <= WRONG_POSE_TRANS_M)
    }
}

/// The thresholds of every accuracy report, with their exact report keys.
pub const RECALL_THRESHOLDS: [RecallThreshold; 6] = [
    RecallThreshold { key: "0.5deg_0.02m", rot_deg: 0.5, trans_m: 0.02 },
    RecallThreshold { key: "1.5deg_0.05m", rot_deg: 1.5, trans_m: 0.05 },
    RecallThreshold { key: "3deg_0.1m", rot_deg: 3.0, trans_m: 0.1 },
    RecallThreshold { key: "5deg_0.5m", rot_deg: 5.0, trans_m: 0.5 },
    RecallThreshold { key: "10deg_1m", rot_deg: 10.0, trans_m: 1.0 },
    RecallThreshold { key: "5deg_0.05m", rot_deg: 5.0, trans_m: 0.05 },
];

/// Errors of one estimated camera-to-world pose against ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseErrors {
    /// Angle of R_est⁻¹ R_gt, degrees.
    pub rot_deg: f64,
    /// Distance between the camera centres, metres.
    pub trans_m: f64,
}

/// Angle between two rotations in degrees (atan2 form: accurate near 0 and 180).
pub fn rotation_error_deg(est: &UnitQuaternion<f64>, gt: &UnitQuaternion<f64>) -> f64 {
    let d = est.inverse() * gt;
    let q = d.quaternion();
    (2.0 * q.imag().norm().atan2(q.w.abs())).to_degrees()
}

/// Errors of `est` against a ground-truth pose.
pub fn pose_errors(est: &Pose, gt: &Pose) -> PoseErrors {
    PoseErrors { rot_deg: rotation_error_deg(&est.rotation, &gt.rotation), trans_m: (est.translation.vector - gt.translation.vector).norm() }
}

/// Errors of `est` against a ground-truth 4x4 camera-to-world matrix as datasets store it:
/// its rotation block is projected onto SO(3) first (7-Scenes poses are only nearly
/// orthonormal). Non-finite or non-rigid matrices are errors.
pub fn pose_errors_to_matrix(est: &Pose, gt: &Matrix4<f64>) -> Result<PoseErrors, PoseError> {
    let gt = crate::pose::pose_from_matrix(gt)?;
    Ok(pose_errors(est, &gt))
}

/// Rotation error against a raw ground-truth rotation matrix, projected onto SO(3) first.
pub fn rotation_error_to_matrix_deg(est: &UnitQuaternion<f64>, gt: &Matrix3<f64>) -> f64 {
    rotation_error_deg(est, &UnitQuaternion::from_rotation_matrix(&project_to_so3(gt)))
}

/// The accuracy summary of a set of queries (report keys as in [`RECALL_THRESHOLDS`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AccuracyReport {
    pub queries: usize,
    pub failures: usize,
    /// Percent of all queries within each threshold pair.
    pub recall: BTreeMap<String, f64>,
    /// Median over all queries, failures counted as infinitely wrong; `None` when half or
    /// more failed.
    pub median_rot_deg: Option<f64>,
    pub median_trans_m: Option<f64>,
}

/// Median with `None` entries as +∞; `None` when the median itself is +∞ or there is no data.
pub fn median_with_failures(values: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let mut v: Vec<f64> = values.map(|x| x.filter(|x| x.is_finite()).unwrap_or(f64::INFINITY)).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let m = if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) };
    m.is_finite().then_some(m)
}

/// Recall and medians of per-query errors (`None` = the query gave no pose).
pub fn accuracy_report(errors: &[Option<PoseErrors>]) -> AccuracyReport {
    let queries = errors.len();
    let failures = errors.iter().filter(|e| e.is_none()).count();
    let recall = RECALL_THRESHOLDS
        .iter()
        .map(|t| {
            let hits = errors.iter().flatten().filter(|e| e.rot_deg <= t.rot_deg && e.trans_m <= t.trans_m).count();
            let pct = if queries == 0 { 0.0 } else { 100.0 * hits as f64 / queries as f64 };
            (t.key.to_string(), pct)
        })
        .collect();
    AccuracyReport {
        queries,
        failures,
        recall,
        median_rot_deg: median_with_failures(errors.iter().map(|e| e.map(|e| e.rot_deg))),
        median_trans_m: median_with_failures(errors.iter().map(|e| e.map(|e| e.trans_m))),
    }
}

/// Absolute trajectory error: RMSE of camera positions after the Sim(3) alignment of the
/// estimates onto the ground truth.
pub fn ate_rmse_sim3(est: &[Vector3<f64>], gt: &[Vector3<f64>]) -> Result<f64, AlignError> {
    let s = align_sim3(est, gt)?;
    let sq: f64 = est.iter().zip(gt).map(|(e, g)| (s * nalgebra::Point3::from(*e) - nalgebra::Point3::from(*g)).norm_squared()).sum();
    Ok((sq / est.len() as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrong_poses_are_beyond_10_deg_or_1_m() {
        assert!(!PoseErrors { rot_deg: 10.0, trans_m: 1.0 }.is_wrong());
        assert!(PoseErrors { rot_deg: 10.5, trans_m: 0.0 }.is_wrong());
        assert!(PoseErrors { rot_deg: 0.0, trans_m: 1.01 }.is_wrong());
        assert!(PoseErrors { rot_deg: f64::NAN, trans_m: 0.0 }.is_wrong());
    }
    use nalgebra::{Isometry3, Similarity3, Translation3};

    #[test]
    fn errors_of_known_offsets() {
        let gt = Isometry3::new(Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.2, 0.1, -0.3));
        let turn = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 2.0f64.to_radians(), 0.0));
        let est = Isometry3::from_parts(Translation3::new(1.03, 2.0, 3.04), gt.rotation * turn);
        let e = pose_errors(&est, &gt);
        assert!((e.rot_deg - 2.0).abs() < 1e-9 && (e.trans_m - 0.05).abs() < 1e-12);
        // Near 180 degrees the atan2 form stays exact.
        let flip = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 179.9f64.to_radians()));
        assert!((rotation_error_deg(&flip, &UnitQuaternion::identity()) - 179.9).abs() < 1e-9);
    }

    #[test]
    fn ground_truth_matrices_are_projected() {
        let gt = Isometry3::new(Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.2, 0.1, -0.3));
        let mut m = gt.to_homogeneous();
        m[(0, 1)] += 4e-3; // a 7-Scenes-sized skew
        let e = pose_errors_to_matrix(&gt, &m).unwrap();
        assert!(e.rot_deg < 0.2 && e.trans_m == 0.0);
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        assert!((rotation_error_to_matrix_deg(&gt.rotation, &r) - e.rot_deg).abs() < 1e-9);
        m[(1, 1)] = f64::NAN;
        assert!(pose_errors_to_matrix(&gt, &m).is_err());
    }

    #[test]
    fn recall_counts_failures_as_misses_and_uses_the_report_keys() {
        let e = |r, t| Some(PoseErrors { rot_deg: r, trans_m: t });
        let errors = [e(0.4, 0.01), e(1.0, 0.04), e(4.0, 0.3), e(4.0, 0.04), None];
        let rep = accuracy_report(&errors);
        let keys: Vec<_> = rep.recall.keys().cloned().collect();
        let mut expected = ["0.5deg_0.02m", "1.5deg_0.05m", "3deg_0.1m", "5deg_0.5m", "10deg_1m", "5deg_0.05m"];
        expected.sort();
        assert_eq!(keys, expected);
        assert_eq!(rep.recall["0.5deg_0.02m"], 20.0);
        assert_eq!(rep.recall["1.5deg_0.05m"], 40.0);
        assert_eq!(rep.recall["5deg_0.5m"], 80.0);
        assert_eq!(rep.recall["5deg_0.05m"], 60.0);
        assert_eq!(rep.failures, 1);
        assert_eq!(rep.median_rot_deg, Some(4.0));
        assert_eq!(rep.median_trans_m, Some(0.04));
        assert_eq!(accuracy_report(&[None, None, e(1.0, 1.0)]).median_rot_deg, None);
        let json = serde_json::to_value(&rep).unwrap();
        assert_eq!(json["recall"]["10deg_1m"], 80.0);
    }

    #[test]
    fn ate_is_zero_for_a_similar_trajectory_and_measures_noise() {
        let gt: Vec<_> = (0..20).map(|i| Vector3::new(i as f64 * 0.3, (i as f64).sin(), 0.1 * i as f64)).collect();
        let s = Similarity3::from_parts(Translation3::new(5.0, 1.0, -2.0), UnitQuaternion::from_scaled_axis(Vector3::new(0.3, 0.2, 1.0)), 0.3);
        let est: Vec<_> = gt.iter().map(|p| (s * nalgebra::Point3::from(*p)).coords).collect();
        assert!(ate_rmse_sim3(&est, &gt).unwrap() < 1e-9);
        let noisy: Vec<_> = gt.iter().enumerate().map(|(i, p)| p + Vector3::new(0.0, 0.0, if i % 2 == 0 { 0.01 } else { -0.01 })).collect();
        let ate = ate_rmse_sim3(&noisy, &gt).unwrap();
        assert!(ate > 0.005 && ate <= 0.0101, "{ate}");
    }
}
