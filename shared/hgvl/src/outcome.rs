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
