//! plumb-gs-train: plumb's own 3D Gaussian Splatting trainer, on the CPU.
//!
//! - [`forward`]: plumb-render's tile rasteriser with the records the backward needs (equal to
//!   `render_cpu` bit for bit).
//! - [`project_grad`], [`composite`], [`sh_grad`]: the stages in f64 with their analytic
//!   backward; [`backward`]: the per-view backward (rayon over tiles, then over Gaussians).
//!
//! Depends on plumb-gaussians, plumb-render, plumb-geometry, plumb-dataset.

pub mod backward;
pub mod composite;
pub mod forward;
pub mod project_grad;
pub mod sh_grad;

pub use backward::{Grads, backward};
pub use forward::{Forward, forward};
