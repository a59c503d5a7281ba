//! Pinhole projection: `u = fx * x / z + cx`, `v = fy * y / z + cy`.
//!
//! "Normalised" coordinates are the ideal image plane at z = 1 (no distortion).

use nalgebra::{Matrix2x3, Vector2, Vector3};

use super::Pinhole;

/// Points closer to the image plane than this (metres along z) do not project.
pub const MIN_DEPTH: f64 = 1e-9;

impl Pinhole {
    /// Normalised image-plane point -> pixel.
    #[inline]
    pub fn normalized_to_pixel(&self, xn: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(self.fx * xn.x + self.cx, self.fy * xn.y + self.cy)
    }

    /// Pixel -> normalised image-plane point (exact inverse of [`Self::normalized_to_pixel`]).
    #[inline]
    pub fn pixel_to_normalized(&self, px: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new((px.x - self.cx) / self.fx, (px.y - self.cy) / self.fy)
    }

    /// Camera-frame point -> pixel; `None` behind (or on) the camera plane.
    #[inline]
    pub fn project(&self, p_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        if !(p_cam.z > MIN_DEPTH) {
            return None;
        }
        Some(self.normalized_to_pixel(&Vector2::new(p_cam.x / p_cam.z, p_cam.y / p_cam.z)))
    }

    /// Jacobian of [`Self::project`] with respect to the camera-frame point (valid for z > 0).
    #[inline]
    pub fn project_jacobian(&self, p_cam: &Vector3<f64>) -> Matrix2x3<f64> {
        let iz = 1.0 / p_cam.z;
        Matrix2x3::new(self.fx * iz, 0.0, -self.fx * p_cam.x * iz * iz, 0.0, self.fy * iz, -self.fy * p_cam.y * iz * iz)
    }

    /// Pixel -> ray with z = 1 in the camera frame.
    #[inline]
    pub fn unproject(&self, px: &Vector2<f64>) -> Vector3<f64> {
        let xn = self.pixel_to_normalized(px);
        Vector3::new(xn.x, xn.y, 1.0)
    }

    /// True when all four values are finite and both focal lengths are positive.
    pub fn is_valid(&self) -> bool {
        [self.fx, self.fy, self.cx, self.cy].iter().all(|v| v.is_finite()) && self.fx > 0.0 && self.fy > 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> Pinhole {
        Pinhole { fx: 400.0, fy: 390.0, cx: 239.5, cy: 134.5 }
    }

    #[test]
    fn project_unproject_round_trip() {
        let k = k();
        for p in [Vector3::new(0.3, -0.2, 2.0), Vector3::new(-1.0, 0.5, 0.7), Vector3::new(0.0, 0.0, 9.0)] {
            let px = k.project(&p).unwrap();
            let ray = k.unproject(&px);
            assert!((ray * p.z - p).norm() < 1e-12);
        }
        // The principal point is the optical axis.
        assert_eq!(k.project(&Vector3::new(0.0, 0.0, 3.0)).unwrap(), Vector2::new(239.5, 134.5));
    }

    #[test]
    fn behind_camera_does_not_project() {
        assert!(k().project(&Vector3::new(0.1, 0.1, -1.0)).is_none());
        assert!(k().project(&Vector3::new(0.1, 0.1, 0.0)).is_none());
        assert!(k().project(&Vector3::new(0.1, 0.1, f64::NAN)).is_none());
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let k = k();
        let p = Vector3::new(0.4, -0.3, 1.7);
        let j = k.project_jacobian(&p);
        let h = 1e-6;
        for c in 0..3 {
            let mut dp = Vector3::zeros();
            dp[c] = h;
            let fd = (k.project(&(p + dp)).unwrap() - k.project(&(p - dp)).unwrap()) / (2.0 * h);
            assert!((fd - j.column(c)).norm() < 1e-5, "column {c}: {fd} vs {}", j.column(c));
        }
    }
}
