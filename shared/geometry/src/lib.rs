//! plumb-geometry: the geometric core shared by the builder and the runtime.
//!
//! Depends on nothing else in plumb. Poses are camera-to-world (`T_wc`) as
//! [`nalgebra::Isometry3<f64>`], metres, OpenCV camera axes (x right, y down, z forward).
//! Pixel coordinates: the centre of the top-left pixel is (0, 0).

// `!(x > 0.0)` is deliberate throughout: it rejects NaN, which `x <= 0.0` would let through.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod absolute_pose;
pub mod align;
pub mod camera;
pub mod metrics;
pub mod options;
pub mod p3p;
pub mod pose;
pub mod ransac;
pub mod refine;
pub mod stats;
pub mod triangulation;

pub use absolute_pose::{AbsolutePoseOptions, AbsolutePoseSolver, NoPoseReason, PnpInputError, PoseEstimate, PoseOutcome, estimate_absolute_pose};
pub use camera::{Camera, CameraError, OpenCvDistortion, Pinhole};
pub use options::OptionError;
pub use pose::{CamFromWorld, Pose, PoseError};
