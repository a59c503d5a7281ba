//! Errors of the SCR runtime: bad input, a bundle without (or with broken) SCR sections,
//! ONNX Runtime failures. "No pose for this frame" is not an error (see `ScrOutput`).

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ScrError {
    /// The bundle lacks a section SCR needs (it was built without SCR training).
    #[error("{path}: no {what} section (the bundle was built without SCR; rebuild with [scr] enabled = true)")]
    MissingSection { path: PathBuf, what: &'static str },
    /// A section exists but cannot be used.
    #[error("{path}: {what}")]
    BadSection { path: PathBuf, what: String },
    /// The frame or camera given to a call is unusable.
    #[error("bad input: {0}")]
    BadInput(String),
    /// An option is out of range.
    #[error("bad option: {0}")]
    BadOptions(String),
    /// A graph does not have the inputs / outputs SCR expects.
    #[error("SCR graph {graph}: {what}")]
    Graph { graph: &'static str, what: String },
    /// ONNX Runtime start-up or a model failed.
    #[error(transparent)]
    Features(#[from] plumb_features::FeaturesError),
    #[error(transparent)]
    Bundle(#[from] plumb_bundle::BundleError),
    /// ONNX Runtime failed while running.
    #[error("ONNX Runtime, {what}: {reason}")]
    Ort { what: &'static str, reason: String },
}

/// Why one frame cannot be localised at all: bad input only.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("{0}")]
    Input(String),
}

pub type Result<T> = std::result::Result<T, ScrError>;

/// Maps an ort error into [`ScrError::Ort`] with what was being done.
pub(crate) fn ort_err(what: &'static str) -> impl FnOnce(ort::Error) -> ScrError {
    move |e| ScrError::Ort { what, reason: e.to_string() }
}
