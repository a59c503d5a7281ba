//! Camera models. Intrinsics are plain data here; projection lives beside them.
//!
//! Pixel convention: the centre of the top-left pixel is (0, 0), so a pixel (u, v) covers
//! [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5] and the image spans [-0.5, w - 0.5].

use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pinhole {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// OpenCV radial-tangential distortion (k1, k2, p1, p2, k3).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct OpenCvDistortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl OpenCvDistortion {
    pub fn is_zero(&self) -> bool {
        [self.k1, self.k2, self.p1, self.p2, self.k3].iter().all(|c| *c == 0.0)
    }
}

/// A camera: image size, pinhole intrinsics and optional lens distortion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub pinhole: Pinhole,
    pub distortion: Option<OpenCvDistortion>,
}

impl Pinhole {
    /// The 3x3 calibration matrix K.
    pub fn matrix(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }
}
