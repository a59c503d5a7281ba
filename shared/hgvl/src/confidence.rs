//! The confidence HGVL publishes with a pose: the probability that it lies within 1.5° and
//! 5 cm of the truth, from what the estimate itself shows (a logistic model over the fields of
//! [`FixQuality`]). Fitted on synthetic halls with ground truth by
//! `tools/hgvl_confidence_fit.py fit` and checked on other halls and kitchen50 by its `check`
//! (shared/hgvl/README.md, "Confidence").

use plumb_geometry::options::{OptionError, in_range};
use serde::{Deserialize, Serialize};

use crate::acceptance::FixQuality;

/// Coefficients of the logistic model, one per input (0: the input is not used).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ConfidenceModel {
    pub intercept: f64,
    /// ln(inliers).
    pub ln_inliers: f64,
    pub inlier_ratio: f64,
    /// Cells of the 4x4 image grid holding an inlier.
    pub covered_cells: f64,
    /// ln(position std along the weakest direction, m).
    pub ln_position_std_m: f64,
    /// ln(rotation std about the weakest axis, deg).
    pub ln_rotation_std_deg: f64,
    pub rms_reproj_px: f64,
    /// A rival pose's inliers over the winner's (0 without a rival).
    pub rival_ratio: f64,
    /// ln(`FixQuality::query_shrink`): 0 at the working resolution, negative for a coarser
    /// try, whose poses are less often within 1.5° / 5 cm than their covariance says.
    pub ln_query_shrink: f64,
}

impl Default for ConfidenceModel {
    fn default() -> Self {
        // `tools/hgvl_confidence_fit.py fit --drop ln_inliers,inlier_ratio,ln_rotation_std_deg,rival_ratio`
        // on 2179 published poses of halls 2, 4, 5, 8-14 (a) + (b) and the hall preset seed 1.
        // The four inputs left out bought nothing on held-out halls (README, "Confidence").
        Self {
            intercept: -7.75592,
            ln_inliers: 0.0,
            inlier_ratio: 0.0,
            covered_cells: 0.40873,
            ln_position_std_m: -1.584604,
            ln_rotation_std_deg: 0.0,
            rms_reproj_px: -0.606703,
            rival_ratio: 0.0,
            ln_query_shrink: LN_QUERY_SHRINK,
        }
    }
}

/// Fitted alone, the other coefficients fixed, on the 36 poses coarser tries published on ci
/// halls 1, 3-5, 11, 12 and 15 (`tools/hgvl_confidence_fit.py fit --only ln_query_shrink`;
/// README, "Coarser tries"): at 0.71 a pose's odds fall by 1.6x, at 0.5 by 2.6x.
const LN_QUERY_SHRINK: f64 = 1.356817;

/// A coefficient beyond this saturates the logistic for any real input: a typo, not a model.
const MAX_COEFFICIENT: f64 = 1000.0;

impl ConfidenceModel {
    pub fn validate(&self) -> Result<(), OptionError> {
        for (name, v) in [
            ("intercept", self.intercept),
            ("ln_inliers", self.ln_inliers),
            ("inlier_ratio", self.inlier_ratio),
            ("covered_cells", self.covered_cells),
            ("ln_position_std_m", self.ln_position_std_m),
            ("ln_rotation_std_deg", self.ln_rotation_std_deg),
            ("rms_reproj_px", self.rms_reproj_px),
            ("rival_ratio", self.rival_ratio),
            ("ln_query_shrink", self.ln_query_shrink),
        ] {
            in_range(name, v, -MAX_COEFFICIENT, MAX_COEFFICIENT)?;
        }
        Ok(())
    }

    /// P(within 1.5° / 5 cm) of a published pose with this quality, in [0, 1]; 0 for a quality
    /// with a non-finite field (`max` would hide a NaN), which no published pose has.
    pub fn probability(&self, q: &FixQuality) -> f64 {
        if ![q.inlier_ratio, q.position_std_m, q.rotation_std_deg, q.rms_reproj_px, q.query_shrink].iter().all(|v| v.is_finite()) {
            return 0.0;
        }
        let rival_ratio = q.rival.map_or(0.0, |r| r.inliers as f64 / q.inliers.max(1) as f64);
        let z = self.intercept
            + self.ln_inliers * (q.inliers.max(1) as f64).ln()
            + self.inlier_ratio * q.inlier_ratio
            + self.covered_cells * q.covered_cells as f64
            + self.ln_position_std_m * q.position_std_m.max(1e-6).ln()
            + self.ln_rotation_std_deg * q.rotation_std_deg.max(1e-6).ln()
            + self.rms_reproj_px * q.rms_reproj_px
            + self.rival_ratio * rival_ratio
            + self.ln_query_shrink * q.query_shrink.max(1e-6).ln();
        if z.is_finite() { 1.0 / (1.0 + (-z).exp()) } else { 0.0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quality(position_std_m: f64, covered_cells: usize, rms_reproj_px: f64) -> FixQuality {
        FixQuality {
            inliers: 120,
            inlier_keypoints: 100,
            correspondences: 200,
            inlier_ratio: 0.6,
            covered_cells,
            rms_reproj_px,
            position_std_m,
            rotation_std_deg: 0.05,
            query_shrink: 1.0,
            rival: None,
            prior: None,
            appearance: None,
            vouched_by_render: false,
        }
    }

    #[test]
    fn a_pose_from_a_shrunk_query_is_less_certain_than_the_same_evidence_at_full_size() {
        let m = ConfidenceModel::default();
        let full = quality(0.01, 10, 1.0);
        let coarse = |shrink| m.probability(&FixQuality { query_shrink: shrink, ..full });
        assert!(m.probability(&full) > coarse(0.71) && coarse(0.71) > coarse(0.5) && coarse(0.5) > 0.0);
        assert_eq!(coarse(1.0), m.probability(&full));
        assert_eq!(coarse(f64::NAN), 0.0);
    }

    #[test]
    fn a_tight_well_spread_pose_is_near_certain_and_a_loose_bunched_one_is_not() {
        let m = ConfidenceModel::default();
        let tight = m.probability(&quality(0.003, 14, 1.0));
        let loose = m.probability(&quality(0.08, 4, 2.0));
        assert!(tight > 0.99, "{tight}");
        assert!(loose < 0.5, "{loose}");
        // Monotone in each used input, the way the fit found them.
        assert!(m.probability(&quality(0.01, 10, 1.0)) > m.probability(&quality(0.02, 10, 1.0)));
        assert!(m.probability(&quality(0.01, 12, 1.0)) > m.probability(&quality(0.01, 8, 1.0)));
        assert!(m.probability(&quality(0.01, 10, 0.8)) > m.probability(&quality(0.01, 10, 1.6)));
    }

    #[test]
    fn a_quality_with_nan_gets_zero_not_nan() {
        let m = ConfidenceModel::default();
        assert_eq!(m.probability(&quality(f64::NAN, 10, 1.0)), 0.0);
        assert_eq!(m.probability(&quality(0.01, 10, f64::NAN)), 0.0);
    }
}
