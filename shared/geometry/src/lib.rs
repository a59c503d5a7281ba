//! plumb-geometry: the geometric core shared by the builder and the runtime.
//!
//! Depends on nothing else in plumb. Poses are camera-to-world (`T_wc`) as
//! [`nalgebra::Isometry3<f64>`], metres, OpenCV camera axes (x right, y down, z forward).
//! Pixel coordinates: the centre of the top-left pixel is (0, 0).

pub mod absolute_pose;
pub mod camera;
pub mod p3p;
pub mod pose;
pub mod ransac;
pub mod refine;

pub use camera::{Camera, CameraError, OpenCvDistortion, Pinhole};
pub use pose::{CamFromWorld, Pose, PoseError};
pub use absolute_pose::{
    AbsolutePoseOptions, AbsolutePoseSolver, NoPoseReason, PnpInputError, PoseEstimate, PoseOutcome,
    estimate_absolute_pose,
};
