//! plumb-gs-train: plumb's own 3D Gaussian Splatting trainer, on the CPU.
//!
//! - [`forward`]: plumb-render's tile rasteriser with the records the backward needs (equal to
//!   `render_cpu` bit for bit).
//! - [`project_grad`], [`composite`], [`sh_grad`]: the stages in f64 with their analytic
//!   backward; [`backward`]: the per-view backward (rayon over tiles, then over Gaussians).
//! - [`loss`]: L1, D-SSIM, masked depth L1; [`exposure`]: per-view affine colour transform;
//!   [`filter3d`]: the Mip-Splatting 3D filter as a change of parameters.
//! - [`adam`], [`densify`]: the optimiser and adaptive density control with a hard cap.
//! - [`data`], [`train`]: views from a dataset folder, RGB-D initialisation, the loop
//!   ([`Trainer`]: a run between steps); [`checkpoint`]: its state as bytes, to resume from.
//!
//! Depends on plumb-gaussians, plumb-render, plumb-geometry, plumb-dataset.

// `!(x > 0.0)` is the NaN-refusing test on purpose; per-channel loops index several arrays.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::needless_range_loop)]

pub mod adam;
pub mod backward;
pub mod checkpoint;
pub mod composite;
pub mod data;
pub mod densify;
pub mod exposure;
pub mod filter3d;
pub mod forward;
pub mod loss;
pub mod project_grad;
pub mod sh_grad;
pub mod train;

pub use backward::{Grads, backward};
pub use checkpoint::{Checkpoint, CheckpointError};
pub use forward::{Forward, forward};
pub use train::{LossOptions, Progress, Setup, TrainOptions, TrainReport, Trainer, train};

/// Why training cannot start or go on.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Dataset(#[from] plumb_dataset::DatasetError),
    #[error("frame {0} has no pose (training needs every frame's pose)")]
    MissingPose(String),
    #[error(transparent)]
    Camera(#[from] plumb_render::CameraError),
    #[error("RGB-D initialisation: {0}")]
    Init(#[from] plumb_gaussians::InitError),
    #[error("no frame of the dataset has depth (the initialisation needs RGB-D)")]
    NoDepth,
    #[error("no training frames left after holding out")]
    NoFrames,
    #[error("downscale {0} leaves no pixels of a {1}x{2} image")]
    BadDownscale(u32, u32, u32),
    #[error(transparent)]
    Option(#[from] plumb_geometry::OptionError),
    #[error("Gaussians: {0}")]
    BadInit(String),
    #[error(transparent)]
    Checkpoint(#[from] crate::checkpoint::CheckpointError),
}
