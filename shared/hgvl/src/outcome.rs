//! What one HGVL query answers: a pose estimate, or no pose with a typed reason that prints
//! as one line (the same shape as plumb-geometry's `PoseOutcome` and plumb-scr's outcome).

use plumb_geometry::{NoPoseReason, PnpInputError, PoseEstimate};

/// Found (the estimate) or no pose (the reason).
#[derive(Debug, Clone, PartialEq)]
pub enum HgvlOutcome {
    Found(Box<PoseEstimate>),
    NoPose(NoPose),
}

/// Why a well-formed query gave no pose.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoPose {
    /// Too few keypoints to describe or match the frame.
    #[error("{found} keypoints in the query (texture-less, dark or blurred frame?)")]
    FewKeypoints { found: usize },
    /// Retrieval gave no candidate to match.
    #[error("no candidate views to match")]
    NoCandidates,
    /// The 2D-3D set gave no trustworthy pose.
    #[error("{reason} ({correspondences} 2D-3D correspondences from {candidates} candidates)")]
    Pnp { reason: PnpFailure, correspondences: usize, candidates: usize },
    /// A pose was solved but fails the acceptance rule (`[hgvl.acceptance]`): not published.
    #[error("pose not trusted: {0}")]
    Rejected(crate::acceptance::Rejection),
    /// ONNX Runtime or the map failed inside the query (never expected; flagged, not fatal).
    #[error("internal failure: {0}")]
    Engine(String),
}

/// The solver's side of [`NoPose::Pnp`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PnpFailure {
    /// RANSAC or the refinement found no trustworthy pose.
    #[error(transparent)]
    Solver(NoPoseReason),
    /// Too few or degenerate correspondences.
    #[error(transparent)]
    Input(PnpInputError),
}

impl HgvlOutcome {
    pub fn estimate(&self) -> Option<&PoseEstimate> {
        match self {
            Self::Found(e) => Some(e),
            Self::NoPose(_) => None,
        }
    }
    pub fn no_pose(&self) -> Option<&NoPose> {
        match self {
            Self::Found(_) => None,
            Self::NoPose(r) => Some(r),
        }
    }
}

impl NoPose {
    /// The frame showed too little to trust (too few inliers or keypoints, bunched, loose),
    /// as opposed to a frame that showed two places (ambiguous), moved further than a frame
    /// can, had nothing to match or failed inside: more evidence of the same place may settle it.
    pub fn is_thin_evidence(&self) -> bool {
        use crate::acceptance::Rejection as R;
        match self {
            Self::FewKeypoints { .. } | Self::Pnp { .. } => true,
            Self::Rejected(r) => matches!(
                r,
                R::FewInliers { .. }
                    | R::FewInlierKeypoints { .. }
                    | R::LowInlierRatio { .. }
                    | R::Bunched { .. }
                    | R::LoosePosition { .. }
                    | R::LooseRotation { .. }
                    | R::Unconfident { .. }
            ),
            Self::NoCandidates | Self::Engine(_) => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::acceptance::Rejection;

    #[test]
    fn thin_evidence_is_too_little_of_one_place_never_two_places() {
        let thin = [
            NoPose::FewKeypoints { found: 3 },
            NoPose::Rejected(Rejection::FewInliers { found: 20, required: 25 }),
            NoPose::Rejected(Rejection::Bunched { found: 4, required: 5 }),
            NoPose::Rejected(Rejection::LooseRotation { found_deg: 2.0, max_deg: 1.0 }),
        ];
        assert!(thin.iter().all(NoPose::is_thin_evidence));
        let settled = [
            NoPose::Rejected(Rejection::Ambiguous { inliers: 90, rival: 50, apart_m: 9.0, apart_deg: 180.0 }),
            NoPose::Rejected(Rejection::LooksAlike { winner_ncc: 0.63, rival_ncc: 0.85, apart_m: 11.4, apart_deg: 178.0 }),
            NoPose::Rejected(Rejection::FarFromPrior { apart_m: 2.0, apart_deg: 30.0, max_m: 0.5, max_deg: 10.0 }),
            NoPose::NoCandidates,
            NoPose::Engine("ort".into()),
        ];
        assert!(!settled.iter().any(NoPose::is_thin_evidence));
        let ambiguous = |n: &NoPose| matches!(n, NoPose::Rejected(r) if r.is_ambiguous());
        assert_eq!(settled.iter().filter(|n| ambiguous(n)).count(), 2, "two places, by inliers or by appearance");
    }
}
