//! plumb-scr-train: trains a site's SCR head for plumb-scr, in Rust (candle on the CPU).
//!
//! - [`buffer`]: frozen-encoder features of sampled cells of augmented training images
//!   (keyframes and 3DGS renders), with metric targets from sensor or rendered depth;
//! - [`train`]: the head on that buffer, depth + annealed reprojection loss (ACE-style);
//! - [`head`]: the head's layers and their ONNX export (1x1 convolutions);
//! - [`regions`]: the site's regions: their one-hot code as extra head input, or one expert
//!   head per region ([`train_experts`]).
//!
//! The build stage that calls this is `plumb-build build` (offline-builder/src/build/scr.rs).

pub mod buffer;
pub mod head;
pub mod regions;
pub mod train;

pub use buffer::{Augmentation, BufferBuilder, BufferOptions, DepthMap, FeatureBuffer, TrainingImage, normalisation};
pub use head::{HeadShape, Layer, TrainedHead, experts_to_onnx};
pub use regions::{RegionModel, Regions};
pub use train::{SampleRegions, TrainOptions, TrainStats, train, train_experts};

/// Why training could not run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("bad training input: {0}")]
    BadInput(String),
    #[error("bad option: {0}")]
    BadOptions(String),
    #[error("training diverged at step {step} (loss {loss})")]
    Diverged { step: usize, loss: f64 },
    #[error(transparent)]
    Scr(#[from] plumb_scr::ScrError),
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}
