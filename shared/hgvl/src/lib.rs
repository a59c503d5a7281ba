//! plumb-hgvl: hierarchical geometry-based visual localisation against a plumb map bundle,
//! the precision fix the robot requests before a critical operation. See README.md.

pub mod acceptance;
pub mod appearance;
pub mod confidence;
pub mod error;
pub mod fuse;
pub mod localise;
pub mod map;
pub mod options;
pub mod outcome;
pub mod refine;
pub mod retrieve;

pub use acceptance::{AcceptanceOptions, FixQuality, PriorCheck, Rejection, Rival, RivalOptions, Solved};
pub use appearance::{AppearanceCheck, AppearanceOptions};
pub use confidence::ConfidenceModel;
pub use error::{FrameError, HgvlError};
pub use fuse::{FuseError, FuseOptions, FusedPose, fuse_stationary};
pub use localise::{ANCHOR_MAX_REPROJ_PX, Anchor, CandidateReport, CandidateUse, CoarseTry, GuidedQuery, Hgvl, HgvlResult, PnpModel, RenderUse, StageTimes};
pub use map::{BundleModels, ReferenceMap};
pub use options::{HgvlOptions, MatcherKind, ModelKind, PriorMode, QueryOptions, RansacBudgetOptions};
pub use outcome::{HgvlOutcome, NoPose, PnpFailure};
pub use refine::{GuidedOptions, RefineOptions, RefinementReport};
pub use retrieve::{Candidate, Retrieved, frustum_overlap, probe_points, retrieve};
