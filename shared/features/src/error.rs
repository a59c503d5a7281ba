use std::path::PathBuf;

/// Errors of plumb-features; each is one line naming what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum FeaturesError {
    /// The ONNX Runtime shared library is not where plumb provisions it.
    #[error("ONNX Runtime library not found at {0} (run scripts/setup.sh to provision it)")]
    LibraryMissing(PathBuf),
    /// The ONNX Runtime shared library exists but could not be loaded.
    #[error("cannot load ONNX Runtime from {path}: {reason}")]
    LibraryLoad { path: PathBuf, reason: String },
    /// A model file is not where plumb provisions it.
    #[error("model file not found: {0} (run scripts/setup.sh to export the models)")]
    ModelMissing(PathBuf),
    /// The provisioned models were exported by an incompatible exporter.
    #[error("models at {path} have format {found}, this build needs format {expected} (run scripts/setup.sh)")]
    ModelFormat { path: PathBuf, found: String, expected: u32 },
    /// Unknown ALIKED variant name.
    #[error("unknown model {0:?} (expected aliked-n16, aliked-t16, aliked-n32 or aliked-n16rot)")]
    UnknownModel(String),
    /// ONNX Runtime reported an error creating or running a session.
    #[error("ONNX Runtime: {what}: {reason}")]
    Ort { what: String, reason: String },
    /// An input image or feature set is unusable.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// An image file could not be read or decoded.
    #[error("cannot read image {path}: {reason}")]
    Image { path: PathBuf, reason: String },
    /// A setting is out of range.
    #[error("bad option: {0}")]
    BadOption(#[from] OptionError),
}

/// A setting whose value is outside what it can mean (plumb-options' one definition).
pub use plumb_options::OptionError;

pub type Result<T> = std::result::Result<T, FeaturesError>;

pub(crate) fn ort_err<E: std::fmt::Display>(what: impl Into<String>) -> impl FnOnce(E) -> FeaturesError {
    let what = what.into();
    move |e| FeaturesError::Ort { what, reason: e.to_string() }
}
