//! HGVL errors: input that cannot be localised at all, or a bundle that cannot serve HGVL.
//! "No pose for this frame" is not an error; it is a result with a reason.

#[derive(Debug, thiserror::Error)]
pub enum HgvlError {
    /// The bundle lacks or has inconsistent HGVL data.
    #[error("bundle: {0}")]
    Bundle(String),
    /// The query frame or camera cannot be used.
    #[error("query: {0}")]
    Input(String),
    /// A setting is out of range.
    #[error("options: {0}")]
    Options(String),
    /// ONNX Runtime or a model failed.
    #[error(transparent)]
    Features(#[from] plumb_features::FeaturesError),
}
