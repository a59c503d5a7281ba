//! Camera models. Intrinsics are plain data here; projection lives beside them.
//!
//! Pixel convention: the centre of the top-left pixel is (0, 0), so a pixel (u, v) covers
//! [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5] and the image spans [-0.5, w - 0.5].

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

mod pinhole;
mod radtan;

pub use pinhole::MIN_DEPTH;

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

/// Why a [`Camera`] cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// Width or height is zero.
    #[error("camera image size {width}x{height} is empty")]
    EmptyImage { width: u32, height: u32 },
    /// A focal length is not positive, or an intrinsic is NaN/infinite.
    #[error("camera intrinsics are not finite with positive focal lengths")]
    BadIntrinsics,
    /// A distortion coefficient is NaN or infinite.
    #[error("camera distortion has a non-finite coefficient")]
    BadDistortion,
    /// A distortion coefficient is beyond what a real lens of this model has.
    #[error("camera distortion coefficient {name} = {value} is outside [-{limit}, {limit}]")]
    DistortionOutOfRange { name: &'static str, value: f64, limit: f64 },
    /// The lens model folds or moves pixels absurdly far inside the image: poses through it
    /// would be confidently wrong.
    #[error("camera distortion is not invertible over the image (at pixel ({x:.0}, {y:.0}))")]
    DistortionNotInvertible { x: f64, y: f64 },
    /// The principal point or focal length do not fit the image: intrinsics of another camera
    /// or another resolution.
    #[error(
        "camera intrinsics do not fit a {width}x{height} image (principal point ({cx:.1}, {cy:.1}), focal {fx:.1} px): intrinsics of another camera or resolution?"
    )]
    IntrinsicsDoNotFitImage { width: u32, height: u32, fx: f64, cx: f64, cy: f64 },
}

/// Largest accepted |k1|, |k2|, |k3| and |p1|, |p2| of the OpenCV 5-coefficient model. Real
/// lenses that this model describes well stay far inside (wide-angle: |k1| ~ 0.3).
const MAX_RADIAL: f64 = 5.0;
const MAX_TANGENTIAL: f64 = 0.5;
/// The principal point may sit at most this fraction of the image size off its centre.
const MAX_PRINCIPAL_OFFSET: f64 = 0.25;
/// Horizontal field of view accepted for a pinhole-like camera, degrees.
const FOV_RANGE_DEG: (f64, f64) = (5.0, 170.0);
/// Pixels of the image grid whose undistortion must round-trip, per side.
const LENS_PROBES: usize = 9;

impl Camera {
    /// A camera without lens distortion.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self { width, height, pinhole: Pinhole { fx, fy, cx, cy }, distortion: None }
    }

    /// The same camera at another image size: intrinsics scaled with plumb's pixel-centre
    /// convention (c -> (c + 0.5) s - 0.5); the lens model (normalised coordinates) is unchanged.
    pub fn resized(&self, width: u32, height: u32) -> Self {
        let (sx, sy) = (width as f64 / self.width as f64, height as f64 / self.height as f64);
        let k = &self.pinhole;
        Self {
            width,
            height,
            pinhole: Pinhole { fx: k.fx * sx, fy: k.fy * sy, cx: (k.cx + 0.5) * sx - 0.5, cy: (k.cy + 0.5) * sy - 0.5 },
            distortion: self.distortion,
        }
    }

    /// Checks that the intrinsics can be used for projection.
    pub fn validate(&self) -> Result<(), CameraError> {
        if self.width == 0 || self.height == 0 {
            return Err(CameraError::EmptyImage { width: self.width, height: self.height });
        }
        if !self.pinhole.is_valid() {
            return Err(CameraError::BadIntrinsics);
        }
        if self.distortion.is_some_and(|d| !d.is_valid()) {
            return Err(CameraError::BadDistortion);
        }
        self.check_fits_image()?;
        if let Some(d) = self.active_distortion() {
            self.check_lens(d)?;
        }
        Ok(())
    }

    /// Principal point near the image centre and a plausible field of view: catches the
    /// intrinsics of another camera or another resolution (the kitchen's K on hall frames).
    fn check_fits_image(&self) -> Result<(), CameraError> {
        let (w, h) = (self.width as f64, self.height as f64);
        let p = &self.pinhole;
        let off_x = (p.cx - (w - 1.0) / 2.0).abs() / w;
        let off_y = (p.cy - (h - 1.0) / 2.0).abs() / h;
        let fov_deg = 2.0 * (w / (2.0 * p.fx)).atan().to_degrees();
        let aspect = p.fx / p.fy;
        if off_x > MAX_PRINCIPAL_OFFSET
            || off_y > MAX_PRINCIPAL_OFFSET
            || !(FOV_RANGE_DEG.0..=FOV_RANGE_DEG.1).contains(&fov_deg)
            || !(0.5..=2.0).contains(&aspect)
        {
            return Err(CameraError::IntrinsicsDoNotFitImage { width: self.width, height: self.height, fx: p.fx, cx: p.cx, cy: p.cy });
        }
        Ok(())
    }

    /// Coefficients within real-lens bounds, and over a grid of the image every pixel
    /// undistorts to a point that distorts back onto it, moved less than the image diagonal.
    fn check_lens(&self, d: &OpenCvDistortion) -> Result<(), CameraError> {
        for (name, value, limit) in
            [("k1", d.k1, MAX_RADIAL), ("k2", d.k2, MAX_RADIAL), ("k3", d.k3, MAX_RADIAL), ("p1", d.p1, MAX_TANGENTIAL), ("p2", d.p2, MAX_TANGENTIAL)]
        {
            if value.abs() > limit {
                return Err(CameraError::DistortionOutOfRange { name, value, limit });
            }
        }
        let (w, h) = (self.width as f64, self.height as f64);
        let diagonal = w.hypot(h);
        for j in 0..LENS_PROBES {
            for i in 0..LENS_PROBES {
                let px = Vector2::new(-0.5 + w * i as f64 / (LENS_PROBES - 1) as f64, -0.5 + h * j as f64 / (LENS_PROBES - 1) as f64);
                let xd = self.pinhole.pixel_to_normalized(&px);
                let ok = d.undistort(&xd).is_some_and(|xn| {
                    let undistorted_px = self.pinhole.normalized_to_pixel(&xn);
                    let back = self.pinhole.normalized_to_pixel(&d.distort(&xn));
                    (back - px).norm() < 0.01 && (undistorted_px - px).norm() < diagonal && d.distort_jacobian(&xn).determinant() > 0.0
                });
                if !ok {
                    return Err(CameraError::DistortionNotInvertible { x: px.x, y: px.y });
                }
            }
        }
        Ok(())
    }

    /// The distortion, if any and not all zero.
    #[inline]
    fn active_distortion(&self) -> Option<&OpenCvDistortion> {
        self.distortion.as_ref().filter(|d| !d.is_zero())
    }

    /// Undistorted normalised point (z = 1 plane) -> pixel, through the lens model.
    #[inline]
    pub fn normalized_to_pixel(&self, xn: &Vector2<f64>) -> Vector2<f64> {
        match self.active_distortion() {
            Some(d) => self.pinhole.normalized_to_pixel(&d.distort(xn)),
            None => self.pinhole.normalized_to_pixel(xn),
        }
    }

    /// Pixel -> undistorted normalised point; `None` if the lens model cannot be inverted there.
    #[inline]
    pub fn pixel_to_normalized(&self, px: &Vector2<f64>) -> Option<Vector2<f64>> {
        let xd = self.pinhole.pixel_to_normalized(px);
        match self.active_distortion() {
            Some(d) => d.undistort(&xd),
            None => (xd.x.is_finite() && xd.y.is_finite()).then_some(xd),
        }
    }

    /// Camera-frame point -> pixel; `None` behind the camera or for non-finite input.
    pub fn project(&self, p_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        if !(p_cam.z > MIN_DEPTH) || !p_cam.x.is_finite() || !p_cam.y.is_finite() {
            return None;
        }
        Some(self.normalized_to_pixel(&Vector2::new(p_cam.x / p_cam.z, p_cam.y / p_cam.z)))
    }

    /// Pixel -> viewing ray in the camera frame, scaled to z = 1.
    pub fn unproject(&self, px: &Vector2<f64>) -> Option<Vector3<f64>> {
        self.pixel_to_normalized(px).map(|xn| Vector3::new(xn.x, xn.y, 1.0))
    }

    /// Pixel -> pixel of the ideal (distortion-free) camera with the same pinhole intrinsics,
    /// as OpenCV's `undistortPoints(.., P = K)`.
    pub fn undistort_point(&self, px: &Vector2<f64>) -> Option<Vector2<f64>> {
        self.pixel_to_normalized(px).map(|xn| self.pinhole.normalized_to_pixel(&xn))
    }

    /// [`Self::undistort_point`] for many points; failures are `None` in place.
    pub fn undistort_points(&self, px: &[Vector2<f64>]) -> Vec<Option<Vector2<f64>>> {
        px.iter().map(|p| self.undistort_point(p)).collect()
    }

    /// Whether a pixel lies inside the image (pixel centres at integers, edges at -0.5).
    pub fn contains(&self, px: &Vector2<f64>) -> bool {
        px.x >= -0.5 && px.y >= -0.5 && px.x < self.width as f64 - 0.5 && px.y < self.height as f64 - 0.5
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn distorted_camera() -> Camera {
        Camera {
            width: 640,
            height: 480,
            pinhole: Pinhole { fx: 520.0, fy: 518.0, cx: 319.5, cy: 239.5 },
            distortion: Some(OpenCvDistortion { k1: -0.25, k2: 0.08, p1: 7e-4, p2: -3e-4, k3: -0.01 }),
        }
    }

    #[test]
    fn project_unproject_round_trip_with_distortion() {
        let cam = distorted_camera();
        for v in (0..480).step_by(40) {
            for u in (0..640).step_by(40) {
                let px = Vector2::new(u as f64, v as f64);
                let ray = cam.unproject(&px).expect("inside the image");
                let depth = 0.5 + (u + v) as f64 / 200.0;
                let back = cam.project(&(ray * depth)).unwrap();
                assert!((back - px).norm() < 1e-6, "{px} -> {back}");
            }
        }
    }

    #[test]
    fn undistort_points_moves_barrel_points_outwards() {
        let cam = distorted_camera();
        // With barrel distortion (k1 < 0) a corner pixel comes from a ray further out.
        let corner = Vector2::new(0.0, 0.0);
        let und = cam.undistort_points(&[corner, Vector2::new(319.5, 239.5)]);
        let c = und[0].unwrap();
        assert!(c.x < 0.0 && c.y < 0.0, "{c}");
        // The principal point is fixed up to the tangential terms (zero at the centre).
        assert!((und[1].unwrap() - Vector2::new(319.5, 239.5)).norm() < 1e-9);
        // Re-distorting the ideal pixel gives the original one.
        let xn = cam.pinhole.pixel_to_normalized(&c);
        assert!((cam.normalized_to_pixel(&xn) - corner).norm() < 1e-6);
    }

    #[test]
    fn bad_cameras_are_rejected() {
        let mut cam = distorted_camera();
        assert!(cam.validate().is_ok());
        cam.pinhole.fx = 0.0;
        assert_eq!(cam.validate(), Err(CameraError::BadIntrinsics));
        cam.pinhole.fx = 500.0;
        cam.distortion.as_mut().unwrap().k2 = f64::NAN;
        assert_eq!(cam.validate(), Err(CameraError::BadDistortion));
        cam.width = 0;
        assert!(matches!(cam.validate(), Err(CameraError::EmptyImage { .. })));
        assert!(distorted_camera().unproject(&Vector2::new(f64::NAN, 1.0)).is_none());
    }

    #[test]
    fn pixel_centre_convention() {
        let cam = Camera::pinhole(4, 2, 1.0, 1.0, 1.5, 0.5);
        assert!(cam.contains(&Vector2::new(-0.5, -0.5)));
        assert!(cam.contains(&Vector2::new(3.49, 1.49)));
        assert!(!cam.contains(&Vector2::new(3.5, 0.0)));
    }
}
