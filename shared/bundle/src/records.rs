//! Fixed-size records stored in the bundle's typed sections. All fields little-endian,
//! `repr(C)` without implicit padding (bytemuck's derive checks that).

use bytemuck::{Pod, Zeroable};
use nalgebra::{Quaternion, Translation3, UnitQuaternion};
use plumb_geometry::{Camera, OpenCvDistortion, Pinhole, Pose};

/// Marks "no value" in u32 index fields (a keyframe's `source_keyframe`).
pub const NONE_U32: u32 = u32::MAX;

/// Camera model codes in [`CameraRecord::model`].
pub mod camera_model {
    pub const PINHOLE: u32 = 0;
    pub const OPENCV: u32 = 1;
}

/// One camera: image size, pinhole intrinsics, OpenCV distortion (zeros for pinhole).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct CameraRecord {
    pub id: u32,
    pub model: u32,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// k1, k2, p1, p2, k3.
    pub distortion: [f64; 5],
}

impl CameraRecord {
    pub fn from_camera(id: u32, c: &Camera) -> Self {
        let d = c.distortion.unwrap_or_default();
        Self {
            id,
            model: if c.distortion.is_some() { camera_model::OPENCV } else { camera_model::PINHOLE },
            width: c.width,
            height: c.height,
            fx: c.pinhole.fx,
            fy: c.pinhole.fy,
            cx: c.pinhole.cx,
            cy: c.pinhole.cy,
            distortion: [d.k1, d.k2, d.p1, d.p2, d.k3],
        }
    }

    pub fn to_camera(&self) -> Camera {
        let [k1, k2, p1, p2, k3] = self.distortion;
        Camera {
            width: self.width,
            height: self.height,
            pinhole: Pinhole { fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy },
            distortion: (self.model == camera_model::OPENCV).then_some(OpenCvDistortion { k1, k2, p1, p2, k3 }),
        }
    }
}

/// Reference view kinds in [`ViewRecord::kind`].
pub mod view_kind {
    /// A real keyframe from the mapping run.
    pub const KEYFRAME: u32 = 0;
    /// A view rendered from the Gaussians at a sampled pose.
    pub const RENDER: u32 = 1;
}

/// One reference view (keyframe or render) and where its keypoints are.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct ViewRecord {
    pub id: u32,
    /// [`view_kind`].
    pub kind: u32,
    pub camera_id: u32,
    /// For renders: the id of the keyframe whose neighbourhood was sampled; [`NONE_U32`] for keyframes.
    pub source_keyframe: u32,
    /// Camera-to-world rotation, quaternion x y z w.
    pub rotation_xyzw: [f64; 4],
    /// Camera-to-world translation, metres.
    pub translation: [f64; 3],
    /// Index of the view's first keypoint in the keypoints section.
    pub first_keypoint: u64,
    pub keypoint_count: u32,
    pub reserved: u32,
    /// The source frame name (e.g. `frame-000150`), UTF-8, NUL-padded.
    pub name: [u8; 32],
}

impl ViewRecord {
    pub fn pose(&self) -> Pose {
        let [x, y, z, w] = self.rotation_xyzw;
        let [tx, ty, tz] = self.translation;
        Pose::from_parts(Translation3::new(tx, ty, tz), UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)))
    }

    pub fn set_pose(&mut self, pose: &Pose) {
        let q = pose.rotation.quaternion();
        self.rotation_xyzw = [q.i, q.j, q.k, q.w];
        self.translation = pose.translation.vector.into();
    }

    pub fn name_str(&self) -> &str {
        let end = self.name.iter().position(|&b| b == 0).unwrap_or(self.name.len());
        std::str::from_utf8(&self.name[..end]).unwrap_or("")
    }

    /// Sets the name, truncated to 32 bytes at a character boundary.
    pub fn set_name(&mut self, name: &str) {
        self.name = [0; 32];
        let mut end = name.len().min(32);
        while !name.is_char_boundary(end) {
            end -= 1;
        }
        self.name[..end].copy_from_slice(&name.as_bytes()[..end]);
    }
}

/// One keypoint of a reference view with its world point.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct KeypointRecord {
    /// Pixel position (centre of the top-left pixel = 0, 0).
    pub x: f32,
    pub y: f32,
    pub score: f32,
    /// Bit flags: [`KeypointRecord::FROM_SENSOR_DEPTH`].
    pub flags: u32,
    /// World point, metres.
    pub point: [f32; 3],
    pub reserved: u32,
}

impl KeypointRecord {
    /// The 3D point came from sensor depth (otherwise rendered depth): a keyframe's own, or
    /// for a render the keyframes' depth along its ray (the builder's depth fusion).
    pub const FROM_SENSOR_DEPTH: u32 = 1;
}

/// How SCR outputs map to world coordinates: `world = centre + scale * output`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct ScrNormalisation {
    pub centre: [f32; 3],
    pub scale: f32,
    /// Input size the SCR graph was exported for.
    pub input_width: u32,
    pub input_height: u32,
    /// Output stride of the SCR graph (pixels per output cell).
    pub stride: u32,
    pub reserved: u32,
}

/// One site region of a region-coded SCR head: the mean position of the training cameras in
/// it (world, metres). Region k's code is the head's k-th input channel after the encoder's.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct ScrRegion {
    pub centre: [f32; 3],
    pub reserved: u32,
}

/// (format 1.1) One keypoint of a reference view in 8 bytes: pixel in 1/16 px fixed point,
/// depth along the view's optical axis as f16, score in 1/255 steps, flags. The world point is
/// rebuilt from the view's pose and its camera's pinhole: `T_wc * d * ((x - cx) / fx, (y - cy) / fy, 1)`,
/// which is how the builder lifted it, so only the quantisation is lost (pixel <= 1/32 px,
/// depth <= 2^-11 relative: 2.4 mm at 5 m, well under what one pixel spans at that depth).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable)]
pub struct CompactKeypoint {
    /// `round((x + 0.5) * 16)`: pixels from the image's left edge in 1/16 px.
    pub x: u16,
    pub y: u16,
    /// IEEE half-precision bits of the depth (metres, > 0).
    pub depth_f16: u16,
    /// `round(score * 255)`, clamped.
    pub score: u8,
    /// [`KeypointRecord::flags`] (bit 0: sensor depth).
    pub flags: u8,
}

impl CompactKeypoint {
    /// Fixed-point steps per pixel.
    pub const PIXEL_STEPS: f32 = 16.0;
    /// The widest image whose pixels fit the 16-bit fixed point.
    pub const MAX_IMAGE_SIDE: u32 = 4095;

    /// Encodes a lifted keypoint of a view at `pose` (camera-to-world) with pinhole `k`. Returns
    /// the record and how far (metres) its rebuilt world point lies from the original, or a
    /// one-line reason when it cannot be encoded (pixel outside the fixed-point range, point
    /// behind the camera or too far for f16, flags above 8 bits).
    pub fn encode(k: &KeypointRecord, pose: &Pose, pinhole: &Pinhole) -> Result<(Self, f64), String> {
        let q = |v: f32| -> Option<u16> {
            let s = ((v + 0.5) * Self::PIXEL_STEPS).round();
            (s.is_finite() && (0.0..=u16::MAX as f32).contains(&s)).then_some(s as u16)
        };
        let (Some(x), Some(y)) = (q(k.x), q(k.y)) else {
            return Err(format!("keypoint pixel ({}, {}) is outside 0..{} px", k.x, k.y, Self::MAX_IMAGE_SIDE));
        };
        let world = nalgebra::Point3::new(k.point[0] as f64, k.point[1] as f64, k.point[2] as f64);
        let depth = (pose.inverse() * world).z;
        let d16 = half::f16::from_f64(depth);
        if !(depth > 0.0 && d16.is_finite() && d16.to_f64() > 0.0) {
            return Err(format!("keypoint depth {depth} m is not a positive f16"));
        }
        let flags = u8::try_from(k.flags).map_err(|_| format!("keypoint flags {:#x} do not fit 8 bits", k.flags))?;
        let score = (k.score * 255.0).round().clamp(0.0, 255.0) as u8;
        let c = Self { x, y, depth_f16: d16.to_bits(), score, flags };
        let back = c.decode(pose, pinhole).point;
        let err = ((back[0] as f64 - world.x).powi(2) + (back[1] as f64 - world.y).powi(2) + (back[2] as f64 - world.z).powi(2)).sqrt();
        Ok((c, err))
    }

    /// Pixel x, y (centre of the top-left pixel = 0, 0).
    pub fn pixel(&self) -> [f32; 2] {
        [self.x as f32 / Self::PIXEL_STEPS - 0.5, self.y as f32 / Self::PIXEL_STEPS - 0.5]
    }

    pub fn depth(&self) -> f32 {
        half::f16::from_bits(self.depth_f16).to_f32()
    }

    /// The full record of this keypoint of a view at `pose` (camera-to-world) with pinhole `k`.
    pub fn decode(&self, pose: &Pose, k: &Pinhole) -> KeypointRecord {
        let [x, y] = self.pixel();
        let d = self.depth() as f64;
        let pc = nalgebra::Point3::new((x as f64 - k.cx) / k.fx * d, (y as f64 - k.cy) / k.fy * d, d);
        let pw = pose * pc;
        KeypointRecord { x, y, score: self.score as f32 / 255.0, flags: self.flags as u32, point: [pw.x as f32, pw.y as f32, pw.z as f32], reserved: 0 }
    }
}
