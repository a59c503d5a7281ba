//! HGVL errors. Open time ([`HgvlError`]): a bundle that cannot serve HGVL, bad options, models
//! that do not start. Per frame ([`FrameError`]): input that cannot be localised at all. "No
//! pose for this frame" is neither: it is an outcome with a reason ([`crate::NoPose`]).

use std::path::PathBuf;

/// Why HGVL cannot start on a bundle.
#[derive(Debug, thiserror::Error)]
pub enum HgvlError {
    /// The bundle cannot be read (typed, with the file named).
    #[error(transparent)]
    Bundle(#[from] plumb_bundle::BundleError),
    /// The bundle lacks HGVL data or holds inconsistent HGVL data.
    #[error("{path}: {what}")]
    Map { path: PathBuf, what: String },
    /// A setting is out of range.
    #[error("options: {0}")]
    Options(String),
    /// An inconsistency inside a query that the open-time checks should have excluded.
    #[error("internal: {0}")]
    Internal(String),
    /// ONNX Runtime or a model failed to start.
    #[error(transparent)]
    Features(#[from] plumb_features::FeaturesError),
}

/// Why one frame cannot be localised at all: bad input only (the caller flags the frame).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    /// The image, camera or prior cannot be used.
    #[error("{0}")]
    Input(String),
}
