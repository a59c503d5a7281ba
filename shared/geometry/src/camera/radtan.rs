//! OpenCV radial-tangential ("plumb bob") distortion on normalised coordinates:
//!
//! ```text
//! r² = x² + y²,  radial = 1 + k1 r² + k2 r⁴ + k3 r⁶
//! xd = x radial + 2 p1 x y + p2 (r² + 2 x²)
//! yd = y radial + p1 (r² + 2 y²) + 2 p2 x y
//! ```
//!
//! Undistortion inverts this with damped Newton steps and reports failure (`None`) instead of
//! returning a point that does not map back, e.g. beyond the fold of a strongly barrel lens.

use nalgebra::{Matrix2, Vector2};

use super::OpenCvDistortion;

/// Largest accepted |distort(undistort(xd)) - xd| in normalised units (~1e-7 px at f = 1000).
const UNDISTORT_TOLERANCE: f64 = 1e-10;
const UNDISTORT_MAX_ITERATIONS: usize = 30;

impl OpenCvDistortion {
    /// Undistorted normalised point -> distorted normalised point.
    #[inline]
    pub fn distort(&self, xn: &Vector2<f64>) -> Vector2<f64> {
        let (x, y) = (xn.x, xn.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        Vector2::new(x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x), y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y)
    }

    /// Jacobian d distort / d xn.
    #[inline]
    pub fn distort_jacobian(&self, xn: &Vector2<f64>) -> Matrix2<f64> {
        let (x, y) = (xn.x, xn.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // d radial / d(r²), times 2 for d/dx = 2x d/d(r²).
        let dr = 2.0 * (self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3));
        let off = dr * x * y + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        Matrix2::new(radial + dr * x * x + 2.0 * self.p1 * y + 6.0 * self.p2 * x, off, off, radial + dr * y * y + 6.0 * self.p1 * y + 2.0 * self.p2 * x)
    }

    /// Distorted normalised point -> undistorted normalised point; `None` when the iteration
    /// does not converge to a point that distorts back to `xd` with a non-folding Jacobian.
    pub fn undistort(&self, xd: &Vector2<f64>) -> Option<Vector2<f64>> {
        if !(xd.x.is_finite() && xd.y.is_finite()) {
            return None;
        }
        if self.is_zero() {
            return Some(*xd);
        }
        let mut x = *xd;
        for _ in 0..UNDISTORT_MAX_ITERATIONS {
            let r = self.distort(&x) - xd;
            if r.norm() < UNDISTORT_TOLERANCE {
                break;
            }
            let j = self.distort_jacobian(&x);
            let step = j.try_inverse()? * r;
            // Damp huge steps: the model is only meaningful for moderate radii.
            let scale = (0.5 * (1.0 + x.norm()) / step.norm()).min(1.0);
            x -= step * scale;
            if !(x.x.is_finite() && x.y.is_finite()) {
                return None;
            }
        }
        // A preimage past the fold (where the lens maps backwards) is not the physical one:
        // require a Jacobian with positive determinant and trace (locally orientation- and
        // direction-preserving).
        let j = self.distort_jacobian(&x);
        let ok = (self.distort(&x) - xd).norm() < UNDISTORT_TOLERANCE * 10.0 && j.determinant() > 0.0 && j.trace() > 0.0;
        ok.then_some(x)
    }

    /// True when all coefficients are finite.
    pub fn is_valid(&self) -> bool {
        [self.k1, self.k2, self.p1, self.p2, self.k3].iter().all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // A typical wide-ish webcam calibration (values of the size OpenCV reports).
    fn d() -> OpenCvDistortion {
        OpenCvDistortion { k1: -0.28, k2: 0.09, p1: 1.2e-3, p2: -8e-4, k3: -0.012 }
    }

    #[test]
    fn undistort_inverts_distort_over_the_image() {
        let d = d();
        for i in -10..=10 {
            for j in -6..=6 {
                let xn = Vector2::new(i as f64 * 0.06, j as f64 * 0.06);
                let xd = d.distort(&xn);
                let back = d.undistort(&xd).expect("converges inside the image");
                assert!((back - xn).norm() < 1e-9, "{xn} -> {xd} -> {back}");
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let d = d();
        let x = Vector2::new(0.31, -0.22);
        let j = d.distort_jacobian(&x);
        let h = 1e-7;
        for c in 0..2 {
            let mut dx = Vector2::zeros();
            dx[c] = h;
            let fd = (d.distort(&(x + dx)) - d.distort(&(x - dx))) / (2.0 * h);
            assert!((fd - j.column(c)).norm() < 1e-7);
        }
    }

    #[test]
    fn beyond_the_fold_is_reported_not_invented() {
        // Strong barrel distortion folds back at r ~ 1.29; distorted radii past the
        // maximum (~0.86) have no preimage.
        let d = OpenCvDistortion { k1: -0.2, ..Default::default() };
        assert!(d.undistort(&Vector2::new(1.5, 0.0)).is_none());
        assert!(d.undistort(&Vector2::new(f64::NAN, 0.0)).is_none());
    }
}
