//! plumb-retrieval: global retrieval descriptors (VLAD over local descriptors, PCA-whitened)
//! and exact top-k search over contiguous rows.
//!
//! Builder side: [`kmeans::train`] a vocabulary on a sample of the site's local descriptors,
//! [`vlad::aggregate`] every view, [`pca::Pca::fit`] on the VLAD vectors, bundle the two as a
//! [`VladModel`]. Runtime side: [`VladModel::from_bytes`] from the bundle, [`VladModel::describe`]
//! the query's local descriptors, [`encoding::top_k`] over the stored rows.

pub mod encoding;
pub mod kmeans;
pub mod model;
pub mod pca;
pub mod pq;
pub mod vlad;

pub use encoding::{Encoding, Hit, decode_rows, encode_rows, top_k, top_k_per_class, top_k_where};
pub use kmeans::{KmeansOptions, Vocabulary};
pub use model::VladModel;
pub use pca::{Pca, PcaOptions};
pub use pq::{LocalEncoding, PqOptions, ProductQuantiser};

/// A setting whose value is outside what it can mean (plumb-options' one definition).
pub use plumb_options::OptionError;
pub(crate) use plumb_options::count;

/// Why a retrieval step cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RetrievalError {
    /// A buffer's length is not a whole number of rows of the expected dimension.
    #[error("{what}: {len} values is not a multiple of the dimension {dim}")]
    BadLength { what: &'static str, len: usize, dim: usize },
    /// Too little data to learn from.
    #[error("{what}: need at least {need}, got {got}")]
    TooFew { what: &'static str, need: usize, got: usize },
    /// An option is out of range.
    #[error("invalid option: {0}")]
    BadOption(#[from] OptionError),
    /// A serialised model is damaged or of another version.
    #[error("retrieval model bytes: {0}")]
    BadModel(String),
    /// A value is NaN or infinite.
    #[error("{0} has a non-finite value")]
    NonFinite(&'static str),
}

pub type Result<T> = std::result::Result<T, RetrievalError>;

pub(crate) fn check_rows(what: &'static str, data: &[f32], dim: usize) -> Result<usize> {
    if dim == 0 || !data.len().is_multiple_of(dim) {
        return Err(RetrievalError::BadLength { what, len: data.len(), dim });
    }
    if data.iter().any(|v| !v.is_finite()) {
        return Err(RetrievalError::NonFinite(what));
    }
    Ok(data.len() / dim)
}

pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    // Four accumulators: lets the compiler vectorise without fast-math.
    let mut acc = [0.0f32; 4];
    let (ca, ra) = a.as_chunks::<4>();
    let (cb, rb) = b.as_chunks::<4>();
    for (x, y) in ca.iter().zip(cb) {
        for i in 0..4 {
            acc[i] += x[i] * y[i];
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc[0] + acc[1] + acc[2] + acc[3] + tail
}

pub(crate) fn normalise(v: &mut [f32]) {
    let n = dot(v, v).sqrt();
    if n > 1e-12 {
        v.iter_mut().for_each(|x| *x /= n);
    }
}
