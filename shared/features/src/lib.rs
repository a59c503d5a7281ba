//! plumb-features: learned local features on ONNX Runtime.
//!
//! - [`aliked`]: ALIKED keypoints, scores and 128-d descriptors (n16 default; t16, n32),
//!   plus the dense maps and the backbone alone.
//! - [`lightglue`]: LightGlue matching for ALIKED, with early stopping and pruning.
//! - [`nn`]: mutual nearest-neighbour matching with a ratio test.
//! - [`runtime`] / [`locate`]: ONNX Runtime loaded from the plumb cache (`load-dynamic`), the
//!   exported models found there; scripts/setup.sh provisions both.
//! - [`selu`]: a vectorised SELU kernel that replaces ONNX Runtime's own in every session.
//! - [`store`]: graphs from that cache or from memory (a map bundle's model sections).

pub mod aliked;
pub mod dkd;
pub mod error;
pub mod image;
pub mod lightglue;
pub mod locate;
pub mod nn;
pub mod runtime;
pub mod selu;
pub mod store;
pub mod traits;

pub use aliked::{Aliked, AlikedBackbone, AlikedOptions, DenseMaps, Features, SparseFallback};
pub use error::{FeaturesError, OptionError, Result};
pub use image::RgbImage;
pub use lightglue::{LightGlue, LightGlueOptions, MatchInput, Matches};
pub use nn::{NnOptions, match_nn};
pub use runtime::SessionOptions;
pub use store::{CacheStore, FolderStore, MemoryStore, ModelStore};
pub use traits::{LocalFeatureExtractor, LocalMatcher, NnMatcher};
