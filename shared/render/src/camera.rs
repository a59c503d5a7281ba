//! The camera a render is made for: pinhole intrinsics, image size and a world-to-camera
//! transform in f32.

use plumb_geometry::{Camera, Pinhole, Pose};

/// Why a camera cannot be rendered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// Zero width or height, or an image larger than the renderer supports.
    #[error("image size {0}x{1} is not renderable (1..=8192 per side)")]
    BadSize(u32, u32),
    /// Focal lengths must be positive, all intrinsics finite.
    #[error("intrinsics are not a valid pinhole (fx={fx}, fy={fy}, cx={cx}, cy={cy})")]
    BadIntrinsics { fx: f64, fy: f64, cx: f64, cy: f64 },
    /// The camera has lens distortion; renders are pinhole.
    #[error("camera has lens distortion; undistort the intrinsics first (renders are pinhole)")]
    Distorted,
    /// The pose has a non-finite value.
    #[error("pose is not finite")]
    BadPose,
}

/// A pinhole camera placed in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderCamera {
    pub width: u32,
    pub height: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    /// World-to-camera rotation, row-major.
    pub rotation: [[f32; 3]; 3],
    /// World-to-camera translation.
    pub translation: [f32; 3],
    /// Camera centre in the world.
    pub position: [f32; 3],
}

impl RenderCamera {
    /// From pinhole intrinsics, an image size and a camera-to-world pose.
    pub fn new(width: u32, height: u32, k: &Pinhole, pose_wc: &Pose) -> Result<Self, CameraError> {
        if width == 0 || height == 0 || width > 8192 || height > 8192 {
            return Err(CameraError::BadSize(width, height));
        }
        let ok = [k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) && k.fx > 0.0 && k.fy > 0.0;
        if !ok {
            return Err(CameraError::BadIntrinsics { fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy });
        }
        let m = pose_wc.to_homogeneous();
        if m.iter().any(|v| !v.is_finite()) {
            return Err(CameraError::BadPose);
        }
        let cw = pose_wc.inverse();
        let r = cw.rotation.to_rotation_matrix().into_inner();
        let t = cw.translation.vector;
        let c = pose_wc.translation.vector;
        Ok(Self {
            width,
            height,
            fx: k.fx as f32,
            fy: k.fy as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            rotation: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)] as f32)),
            translation: [t.x as f32, t.y as f32, t.z as f32],
            position: [c.x as f32, c.y as f32, c.z as f32],
        })
    }

    /// From a plumb camera (which must have no distortion) and a camera-to-world pose.
    pub fn from_camera(cam: &Camera, pose_wc: &Pose) -> Result<Self, CameraError> {
        if cam.distortion.is_some_and(|d| !d.is_zero()) {
            return Err(CameraError::Distorted);
        }
        Self::new(cam.width, cam.height, &cam.pinhole, pose_wc)
    }

    pub fn tiles(&self) -> (u32, u32) {
        (self.width.div_ceil(crate::TILE), self.height.div_ceil(crate::TILE))
    }

    /// World point to camera frame.
    pub fn to_camera(&self, p: [f32; 3]) -> [f32; 3] {
        let r = &self.rotation;
        let t = &self.translation;
        std::array::from_fn(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + t[i])
    }
}
