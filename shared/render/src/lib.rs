//! plumb-render: Gaussian splatting rasterisers producing colour, expected depth and alpha.
//!
//! - [`cpu`]: the reference rasteriser (tile-based, EWA with a low-pass, front-to-back
//!   compositing with early termination, parallel over tiles). The oracle for the GPU path and
//!   the fallback where no adapter exists.
//! - [`gpu`]: the wgpu compute rasteriser (WGSL in the repository's shaders/ folder): projection
//!   and SH evaluation, GPU radix sort, tile ranges, rasterisation; views are batched.
//!
//! Both share [`project`]'s conventions exactly: the same culling, the same tile sets, the same
//! ordering (tile, then view depth, then Gaussian index), so their images agree to float rounding.
//! Depends on plumb-gaussians and plumb-geometry.

pub mod camera;
pub mod cpu;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod image;
pub mod project;
pub mod synthetic;

pub use camera::{CameraError, RenderCamera};
pub use cpu::render_cpu;
#[cfg(feature = "gpu")]
pub use gpu::{GpuError, GpuRenderer};
pub use image::{RenderOutput, psnr, psnr_colours, view_check};
pub use project::{RenderOptions, Splat, TILE};
