//! The two localisers behind one interface, so `replay`, `fix` and the live service drive
//! either: SCR for the continuous pose on every frame, HGVL for a precision fix on request.
//!
//! A localiser owns its preallocated state (ort sessions, buffers) and is called once per frame
//! with the camera's full-size image; it resizes to its own input size and scales the
//! intrinsics. Both open from one shared, verified map ([`SharedMap`]) with the same grammar:
//! `XLocaliser::open(&map, &options)`.
//!
//! Errors are split by when they happen: [`OpenError`] when a localiser starts (bundle,
//! options, models), [`FrameError`] for a frame that cannot be used at all (bad input only).
//! Everything else, including "no trustworthy pose", is an [`Outcome`].

use std::path::Path;
use std::sync::Arc;

use nalgebra::Matrix6;
use plumb_bundle::Bundle;
use plumb_geometry::{Camera, Pose};

pub mod flow;
pub mod hgvl;
pub mod scr;
#[cfg(test)]
pub mod test_support;

/// The site map, read once per process (private verified copy, see `Bundle::load`) and
/// shared by every localiser.
pub type SharedMap = Arc<Bundle>;

/// Reads and verifies the bundle at `path` for this process's localisers.
pub fn load_map(path: &Path) -> Result<SharedMap, OpenError> {
    Ok(Arc::new(Bundle::load(path)?))
}

/// One camera frame as the localiser sees it. Ground truth is never part of it.
pub struct FrameInput<'a> {
    /// 8-bit RGB at the camera's resolution (`camera.width` x `camera.height`).
    pub image: &'a image::RgbImage,
    pub camera: &'a Camera,
    /// A pose prior (e.g. the last published pose), when one is known.
    pub prior: Option<Pose>,
}

/// A pose a localiser stands behind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fix {
    /// Camera-to-world.
    pub pose: Pose,
    /// 6x6 covariance of the right perturbation (rotation first, camera frame; plumb-geometry's
    /// convention), when the method estimates one.
    pub covariance: Option<Matrix6<f64>>,
    /// In [0, 1]: how much the localiser trusts the pose (method-specific, monotone in quality).
    pub confidence: f64,
}

/// Why a frame has no pose: the method's own typed reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoPose {
    #[error("{0}")]
    Scr(plumb_scr::NoPose),
    #[error("{0}")]
    Hgvl(plumb_hgvl::NoPose),
    /// The tracking between fixes answered at once (`[track] recovery = "worker"`).
    #[error("{0}")]
    Track(flow::FlowNoPose),
}

/// Found (the fix) or no pose (the reason): one shape from the solvers to the runtime.
// Returned by value once per frame; boxing the fix would put a heap allocation on the SCR path.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Found(Fix),
    NoPose(NoPose),
}

/// Wall time of each stage of one frame, milliseconds, typed per method.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StageTimes {
    Scr(plumb_scr::StageTimes),
    Hgvl(plumb_hgvl::StageTimes),
    /// SCR, then HGVL's guided localisation at SCR's pose (`[hgvl.guided] refine_scr`; the
    /// guided times include a failed try at the prior).
    ScrGuided(plumb_scr::StageTimes, plumb_hgvl::StageTimes),
    /// HGVL's guided localisation at the prior alone (`[hgvl.guided] at_prior`; SCR not run).
    Guided(plumb_hgvl::StageTimes),
    /// Map points tracked from the last frame (`[track] enabled`; neither SCR nor ALIKED run).
    Flow(flow::FlowTimes),
}

impl StageTimes {
    /// `(stage, ms)` in the order the stages ran (a fixed array: no allocation).
    pub fn named(&self) -> impl Iterator<Item = (&'static str, f64)> {
        let (names, values): (&[&'static str], [f64; 8]) = match self {
            Self::Scr(t) => (&["resample", "encoder", "head", "ransac"], [t.resample_ms, t.encoder_ms, t.head_ms, t.ransac_ms, 0.0, 0.0, 0.0, 0.0]),
            Self::Hgvl(t) => (
                &["features", "retrieval", "rerank", "matching", "model", "pnp", "refine", "appearance"],
                [t.features_ms, t.retrieval_ms, t.rerank_ms, t.matching_ms, t.model_ms, t.pnp_ms, t.refine_ms, t.appearance_ms],
            ),
            Self::Flow(f) => (&["pyramid", "anchor_wait", "follow", "pnp"], [f.pyramid_ms, f.anchor_wait_ms, f.follow_ms, f.pnp_ms, 0.0, 0.0, 0.0, 0.0]),
            Self::Guided(h) => (&["features", "matching", "pnp", "refine"], [h.features_ms, h.matching_ms, h.pnp_ms, h.refine_ms, 0.0, 0.0, 0.0, 0.0]),
            Self::ScrGuided(s, h) => (
                &["resample", "encoder", "head", "ransac", "features", "matching", "pnp", "refine"],
                [s.resample_ms, s.encoder_ms, s.head_ms, s.ransac_ms, h.features_ms, h.matching_ms, h.pnp_ms, h.refine_ms],
            ),
        };
        names.iter().copied().zip(values)
    }
}

/// What one localisation call produced. Plain data: building it does not allocate for SCR.
#[derive(Debug, Clone, PartialEq)]
pub struct Localised {
    pub outcome: Outcome,
    /// Inliers of the best pose (also of one that was not trusted).
    pub inliers: usize,
    pub stages: StageTimes,
}

impl Localised {
    pub fn pose(&self) -> Option<Pose> {
        match &self.outcome {
            Outcome::Found(f) => Some(f.pose),
            Outcome::NoPose(_) => None,
        }
    }
    pub fn fix(&self) -> Option<&Fix> {
        match &self.outcome {
            Outcome::Found(f) => Some(f),
            Outcome::NoPose(_) => None,
        }
    }
    pub fn confidence(&self) -> f64 {
        self.fix().map_or(0.0, |f| f.confidence)
    }
    pub fn no_pose(&self) -> Option<&NoPose> {
        match &self.outcome {
            Outcome::Found(_) => None,
            Outcome::NoPose(r) => Some(r),
        }
    }
}

/// Why a localiser cannot start.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    #[error(transparent)]
    Bundle(#[from] plumb_bundle::BundleError),
    #[error(transparent)]
    Hgvl(#[from] plumb_hgvl::HgvlError),
    /// SCR's open errors name the bundle themselves.
    #[error(transparent)]
    Scr(Box<plumb_scr::ScrError>),
    /// A worker thread could not be started.
    #[error("cannot start the anchor worker: {0}")]
    Thread(String),
}

/// Why one frame cannot be localised at all (the caller flags it and goes on).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("{0}")]
    BadInput(String),
}

/// A per-frame localiser.
pub trait Localiser {
    fn name(&self) -> &'static str;
    fn localise(&mut self, frame: &FrameInput) -> Result<Localised, FrameError>;
    /// Method detail of the last frame for reports (candidates, hypotheses, ...), produced on
    /// request only: the per-frame path stays free of it.
    fn details(&self) -> serde_json::Value;
    /// The last frame's published pose tied to map points (query keypoints at the working
    /// resolution, which is `scale` times the frame's), when the method has them.
    fn anchors(&self) -> Option<(&[plumb_hgvl::Anchor], f64)> {
        None
    }
    /// Another localiser published `fix` on `frame` (the replay's HGVL escalation), with these
    /// anchors: a localiser that tracks between frames may take them up. Default: ignored.
    fn adopt(&mut self, _frame: &FrameInput, _fix: &Fix, _anchors: &[plumb_hgvl::Anchor], _scale: f64) {}
}
