//! Tracking: what the prior (the last published pose) buys a frame.
//!
//! In continuous operation consecutive frames are centimetres and a few degrees apart, so the
//! last pose is a strong hint (the live loop passes its last published pose, `plumb-run
//! replay --prior track` the previous frame's own result):
//!
//! - **where to sample**: RANSAC draws its hypotheses only from the cells whose predicted
//!   coordinate projects near the cell under the prior ([`crate::ransac::PriorGate`]), so a
//!   head whose predictions are right on a tenth of the cells still gets all-inlier samples;
//! - **what to publish**: a pose close to the prior (`max_shift_m`, `max_shift_deg`) needs
//!   `min_inlier_ratio` of the cells as inliers, fewer than a pose without one
//!   (`[scr.ransac] min_inlier_ratio`): agreeing with the last pose is evidence too. A pose
//!   far from the prior is judged as one without a prior.
//!
//! A prior that gave no pose `[scr.regions] prior_patience` frames in a row is not used.

use plumb_geometry::{OptionError, Pose};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingOptions {
    /// Sample hypotheses from the cells within this many input pixels of their prediction's
    /// projection under the prior (0: from all cells).
    pub gate_px: f64,
    /// A pose at most this far from the prior is a tracked pose...
    pub max_shift_m: f64,
    pub max_shift_deg: f64,
    /// ...and is published with this fraction of the cells as inliers (0 < x <= 1; at least
    /// `[scr.ransac] min_inlier_ratio` is asked of every other pose).
    pub min_inlier_ratio: f64,
}

impl Default for TrackingOptions {
    fn default() -> Self {
        Self { gate_px: 40.0, max_shift_m: 0.3, max_shift_deg: 5.0, min_inlier_ratio: 0.10 }
    }
}

impl TrackingOptions {
    /// Every value in range; keys relative to `[scr.tracking]`.
    pub fn validate(&self) -> Result<(), OptionError> {
        use plumb_geometry::options::in_range;
        in_range("gate_px", self.gate_px, 0.0, plumb_geometry::absolute_pose::MAX_PIXELS)?;
        in_range("max_shift_m", self.max_shift_m, 0.0, 1e3)?;
        in_range("max_shift_deg", self.max_shift_deg, 0.0, 180.0)?;
        in_range("min_inlier_ratio", self.min_inlier_ratio, 0.0, 1.0)
    }

    /// Whether `pose` (camera-to-world) is close enough to `prior` to be judged as a tracked pose.
    pub fn is_tracked(&self, pose: &Pose, prior: &Pose) -> bool {
        (pose.translation.vector - prior.translation.vector).norm() <= self.max_shift_m
            && pose.rotation.angle_to(&prior.rotation).to_degrees() <= self.max_shift_deg
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    use super::*;

    #[test]
    fn a_pose_is_tracked_only_close_to_the_prior_and_options_out_of_range_are_refused() {
        let o = TrackingOptions::default();
        let prior = Pose::from_parts(Translation3::new(1.0, 2.0, 0.5), UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.3)));
        let mut near = prior;
        near.translation.vector.x += 0.2;
        assert!(o.is_tracked(&near, &prior));
        let mut far = prior;
        far.translation.vector.y -= 0.5;
        assert!(!o.is_tracked(&far, &prior));
        let mut turned = prior;
        turned.rotation = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.3 + 8f64.to_radians())) * UnitQuaternion::identity();
        assert!(!o.is_tracked(&turned, &prior));
        assert!(o.validate().is_ok());
        for (bad, key) in [
            (TrackingOptions { gate_px: -1.0, ..o }, "gate_px"),
            (TrackingOptions { max_shift_m: f64::NAN, ..o }, "max_shift_m"),
            (TrackingOptions { max_shift_deg: 181.0, ..o }, "max_shift_deg"),
            (TrackingOptions { min_inlier_ratio: 1.5, ..o }, "min_inlier_ratio"),
        ] {
            assert_eq!(bad.validate().unwrap_err().key, key);
        }
    }
}
