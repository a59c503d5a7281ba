//! The two localisers behind one interface, so `replay` (and later the live service) can drive
//! either: SCR for the continuous pose on every frame, HGVL for a precision fix on request.
//!
//! A localiser owns its preallocated state (ort sessions, buffers) and is called once per frame
//! with the camera's full-size image; it resizes to its own input size and scales the intrinsics.

use plumb_geometry::{Camera, Pose};

pub mod hgvl;
pub mod scr;

/// One camera frame as the localiser sees it. Ground truth is never part of it.
pub struct FrameInput<'a> {
    /// 8-bit RGB at the camera's resolution (`camera.width` x `camera.height`).
    pub image: &'a image::RgbImage,
    pub camera: &'a Camera,
    /// A pose prior (e.g. the last published pose), when one is known.
    pub prior: Option<Pose>,
}

/// What one localisation call produced.
#[derive(Debug, Clone, Default)]
pub struct Localised {
    /// Camera-to-world; `None` when no trustworthy pose was found (see `failure`).
    pub pose: Option<Pose>,
    pub inliers: usize,
    /// In [0, 1]: how much the localiser trusts the pose (method-specific, monotone in quality).
    pub confidence: f64,
    /// Why there is no pose (one line), or a warning flag on a pose.
    pub failure: Option<String>,
    /// Per-stage wall time in milliseconds, in the order the stages ran.
    pub stages_ms: Vec<(&'static str, f64)>,
    /// Method-specific detail for the replay report (candidates, hypotheses, ...); may be Null.
    pub details: serde_json::Value,
}

/// A per-frame localiser. Errors are for bad input or a broken bundle (the caller stops);
/// "could not localise this frame" is `Ok` with `pose: None`.
pub trait Localiser {
    fn name(&self) -> &'static str;
    fn localise(&mut self, frame: &FrameInput) -> anyhow::Result<Localised>;
}
