//! EWA projection of one Gaussian, shared by the CPU path and mirrored line by line in
//! shaders/project.wgsl.
//!
//! Conventions both paths keep:
//! - a Gaussian whose centre is not beyond `near` (view z) is culled; one straddling the near
//!   plane is kept and splatted with the Jacobian at its centre;
//! - the Jacobian's x/z and y/z are clamped to 1.3x the image extent (as 3DGS), so Gaussians
//!   far outside the view do not blow up;
//! - screen covariance + `low_pass` px² on the diagonal; optional Mip-Splatting compensation
//!   scales opacity by sqrt(det(Σ) / det(Σ + low_pass I));
//! - radius = ceil(min(3, sqrt(2 ln(255 opacity))) sqrt(largest eigenvalue)): 3σ, tighter for
//!   faint splats (nothing composites beyond it either way); a splat covers the pixel centres within its
//!   radius box, and the tiles holding them; order within a tile is (view depth bits, index).

use plumb_gaussians::{Gaussians, sh::eval_sh, sigmoid};
use serde::{Deserialize, Serialize};

use crate::RenderCamera;

/// Tile edge in pixels (the GPU workgroup is TILE x TILE).
pub const TILE: u32 = 16;

/// Rasteriser settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderOptions {
    /// Screen-space low-pass added to the covariance diagonal, px².
    pub low_pass: f32,
    /// Mip-Splatting style opacity compensation for the low-pass.
    pub mip_compensation: bool,
    /// Near plane (view z, metres): Gaussians with centres closer are culled.
    pub near: f32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { low_pass: 0.3, mip_compensation: false, near: 0.05 }
    }
}

impl RenderOptions {
    /// Every value in range; keys relative to the options' table (`[render.options]`).
    pub fn validate(&self) -> plumb_geometry::options::Validated {
        plumb_geometry::options::in_range("low_pass", self.low_pass, 0.0, 100.0)?;
        plumb_geometry::options::positive("near", self.near, 10.0)
    }
}

/// One projected Gaussian.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Splat {
    pub mean: [f32; 2],
    /// Inverse screen covariance (a, b, c): power = -0.5 (a dx² + c dy²) - b dx dy.
    pub conic: [f32; 3],
    pub opacity: f32,
    pub color: [f32; 3],
    /// View z of the centre.
    pub depth: f32,
    pub radius: f32,
    /// Exponents below this give alpha < 1/255 for certain: `ln(1 / (255 opacity))` less a
    /// margin of 1e-3 that f32 rounding of ln and exp cannot cross, so [`splat_alpha`] skips
    /// the `exp` there and still returns exactly what the full test would.
    pub min_power: f32,
}

/// Projects Gaussian `i`; `None` when culled (behind near, degenerate, or off-screen).
pub fn project_gaussian(g: &Gaussians, i: usize, cam: &RenderCamera, opts: &RenderOptions) -> Option<Splat> {
    let p = g.positions[i];
    let [x, y, z] = cam.to_camera(p);
    if z.is_nan() || z <= opts.near {
        return None;
    }
    // 3D covariance Σ = M Mᵀ, M = R(q) diag(s).
    let [qw, qx, qy, qz] = g.rotations[i];
    let qn = (qw * qw + qx * qx + qy * qy + qz * qz).sqrt();
    let (w, a, b, c) = (qw / qn, qx / qn, qy / qn, qz / qn);
    let rq = [
        [1.0 - 2.0 * (b * b + c * c), 2.0 * (a * b - w * c), 2.0 * (a * c + w * b)],
        [2.0 * (a * b + w * c), 1.0 - 2.0 * (a * a + c * c), 2.0 * (b * c - w * a)],
        [2.0 * (a * c - w * b), 2.0 * (b * c + w * a), 1.0 - 2.0 * (a * a + b * b)],
    ];
    let s = g.log_scales[i].map(f32::exp);
    let m: [[f32; 3]; 3] = std::array::from_fn(|r| std::array::from_fn(|k| rq[r][k] * s[k]));
    let sigma: [[f32; 3]; 3] = std::array::from_fn(|r| std::array::from_fn(|k| m[r][0] * m[k][0] + m[r][1] * m[k][1] + m[r][2] * m[k][2]));

    // Jacobian of the perspective projection at the (clamped) centre.
    let (w_img, h_img) = (cam.width as f32, cam.height as f32);
    let lo_x = (-0.5 - 0.15 * w_img - cam.cx) / cam.fx;
    let hi_x = (w_img - 0.5 + 0.15 * w_img - cam.cx) / cam.fx;
    let lo_y = (-0.5 - 0.15 * h_img - cam.cy) / cam.fy;
    let hi_y = (h_img - 0.5 + 0.15 * h_img - cam.cy) / cam.fy;
    let tx = (x / z).clamp(lo_x, hi_x);
    let ty = (y / z).clamp(lo_y, hi_y);
    let j = [[cam.fx / z, 0.0, -cam.fx * tx / z], [0.0, cam.fy / z, -cam.fy * ty / z]];
    // T = J W (2x3), W = world-to-camera rotation.
    let r = &cam.rotation;
    let t: [[f32; 3]; 2] = std::array::from_fn(|row| std::array::from_fn(|k| j[row][0] * r[0][k] + j[row][1] * r[1][k] + j[row][2] * r[2][k]));
    // Σ2 = T Σ Tᵀ.
    let ts: [[f32; 3]; 2] = std::array::from_fn(|row| std::array::from_fn(|k| t[row][0] * sigma[0][k] + t[row][1] * sigma[1][k] + t[row][2] * sigma[2][k]));
    let a0 = ts[0][0] * t[0][0] + ts[0][1] * t[0][1] + ts[0][2] * t[0][2];
    let b0 = ts[0][0] * t[1][0] + ts[0][1] * t[1][1] + ts[0][2] * t[1][2];
    let c0 = ts[1][0] * t[1][0] + ts[1][1] * t[1][1] + ts[1][2] * t[1][2];
    let (ca, cb, cc) = (a0 + opts.low_pass, b0, c0 + opts.low_pass);
    let det = ca * cc - cb * cb;
    if det.is_nan() || det <= 0.0 {
        return None;
    }
    let mut opacity = sigmoid(g.opacity_logits[i]);
    if opts.mip_compensation {
        let det0 = (a0 * c0 - b0 * b0).max(0.0);
        opacity *= (det0 / det).sqrt();
    }
    let mid = 0.5 * (ca + cc);
    let lambda = mid + (mid * mid - det).max(0.1).sqrt();
    let three_sigma = (3.0 * lambda.sqrt()).ceil();
    let mean = [cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy];
    if !(mean[0].is_finite() && mean[1].is_finite() && three_sigma.is_finite()) {
        return None;
    }
    // Visible (Some) as in 3DGS: the 3σ box is on screen; it composites within `radius`.
    let (x0, y0, x1, y1) = tile_rect(mean, three_sigma, cam);
    if x0 >= x1 || y0 >= y1 {
        return None;
    }
    let min_power = min_power(opacity);
    let radius = splat_radius(lambda, min_power);
    let d = [p[0] - cam.position[0], p[1] - cam.position[1], p[2] - cam.position[2]];
    let dn = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-12);
    let color = eval_sh(g.sh_of(i), d.map(|v| v / dn)).map(|v| v.max(0.0));
    Some(Splat { mean, conic: [cc / det, -cb / det, ca / det], opacity, color, depth: z, radius, min_power })
}

/// The half-width of a splat's pixel box: 3σ along the largest eigenvalue `lambda` of its
/// screen covariance (3DGS), or less where the splat is faint. Its alpha reaches 1/255 only
/// where `power >= min_power`, i.e. within sqrt(-2 min_power lambda) of the mean, so a tighter
/// box composites exactly the same pixels: a trained map's Gaussians (median opacity ~0.1,
/// 2.5σ) then visit fewer tiles and pixels. 0 for a splat that can never reach 1/255.
pub fn splat_radius(lambda: f32, min_power: f32) -> f32 {
    // NaN opacity gives a NaN power floor: nothing composites either.
    if min_power.is_nan() || min_power >= 0.0 {
        return 0.0;
    }
    (3.0 * lambda.sqrt()).min((-2.0 * min_power * lambda).sqrt()).ceil()
}

/// Pixel box `[x0, x1) x [y0, y1)` a splat visits inside the tile whose pixels span `tile`
/// (`(x0, y0, x1, y1)`): its radius box, clipped. The CPU rasteriser and the trainer's
/// differentiable forward both composite exactly these pixels.
pub fn splat_box(s: &Splat, tile: (u32, u32, u32, u32)) -> (u32, u32, u32, u32) {
    let (x0, y0, x1, y1) = tile;
    let r = s.radius;
    let bx0 = ((s.mean[0] - r).floor().max(x0 as f32) as u32).max(x0);
    let by0 = ((s.mean[1] - r).floor().max(y0 as f32) as u32).max(y0);
    let bx1 = ((s.mean[0] + r).ceil() + 1.0).clamp(x0 as f32, x1 as f32) as u32;
    let by1 = ((s.mean[1] + r).ceil() + 1.0).clamp(y0 as f32, y1 as f32) as u32;
    (bx0, by0, bx1, by1)
}

/// Tiles `[x0, x1) x [y0, y1)` holding a pixel centre within `radius` of `mean` (box test).
pub fn tile_rect(mean: [f32; 2], radius: f32, cam: &RenderCamera) -> (u32, u32, u32, u32) {
    let (tw, th) = cam.tiles();
    let span = |m: f32, size: u32, tiles: u32| -> (u32, u32) {
        let lo = (m - radius).ceil().max(0.0);
        let hi = (m + radius).floor().min(size as f32 - 1.0);
        if lo > hi {
            return (0, 0);
        }
        let t0 = (lo / TILE as f32).floor() as u32;
        let t1 = ((hi / TILE as f32).floor() as u32 + 1).min(tiles);
        (t0, t1)
    };
    let (x0, x1) = span(mean[0], cam.width, tw);
    let (y0, y1) = span(mean[1], cam.height, th);
    (x0, y0, x1, y1)
}

/// [`Splat::min_power`] of a splat of this opacity.
fn min_power(opacity: f32) -> f32 {
    (1.0 / (255.0 * opacity)).ln() - 1e-3
}

/// Alpha of a splat at a pixel centre, `None` when it contributes nothing (outside the radius
/// box or below 1/255).
#[inline]
pub fn splat_alpha(s: &Splat, px: f32, py: f32) -> Option<f32> {
    let dx = s.mean[0] - px;
    let dy = s.mean[1] - py;
    if dx.abs() > s.radius || dy.abs() > s.radius {
        return None;
    }
    let power = -0.5 * (s.conic[0] * dx * dx + s.conic[2] * dy * dy) - s.conic[1] * dx * dy;
    // Most pixels of a splat's box are in its faint rim: no exp for them (10 % of a render).
    if power > 0.0 || power < s.min_power {
        return None;
    }
    let alpha = (s.opacity * power.exp()).min(0.99);
    (alpha >= 1.0 / 255.0).then_some(alpha)
}

/// Transmittance below which a pixel stops compositing.
pub const MIN_TRANSMITTANCE: f32 = 1e-4;

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// `splat_alpha` without the `min_power` shortcut: the definition it must reproduce.
    fn alpha_by_definition(s: &Splat, px: f32, py: f32) -> Option<f32> {
        let (dx, dy) = (s.mean[0] - px, s.mean[1] - py);
        if dx.abs() > s.radius || dy.abs() > s.radius {
            return None;
        }
        let power = -0.5 * (s.conic[0] * dx * dx + s.conic[2] * dy * dy) - s.conic[1] * dx * dy;
        if power > 0.0 {
            return None;
        }
        let alpha = (s.opacity * power.exp()).min(0.99);
        (alpha >= 1.0 / 255.0).then_some(alpha)
    }

    /// A splat of random opacity (down to below 1/255 and up to 1) and ellipse (0.5-20 px, any
    /// orientation) with the 3σ box, and its orientation angle.
    fn random_splat(rng: &mut rand_chacha::ChaCha8Rng) -> (Splat, f32) {
        let opacity = if rng.random_bool(0.1) { rng.random_range(0.0..0.005) } else { rng.random_range(0.004..1.0f32) };
        let (sx, sy, th) = (rng.random_range(0.5..20.0f32), rng.random_range(0.5..20.0f32), rng.random_range(0.0..std::f32::consts::PI));
        let (c, s) = (th.cos(), th.sin());
        let (a, b, cc) = (c * c / (sx * sx) + s * s / (sy * sy), c * s * (1.0 / (sx * sx) - 1.0 / (sy * sy)), s * s / (sx * sx) + c * c / (sy * sy));
        let splat = Splat {
            mean: [rng.random_range(0.0..64.0), rng.random_range(0.0..64.0)],
            conic: [a, b, cc],
            opacity,
            color: [0.5; 3],
            depth: 1.0,
            radius: (3.0 * sx.max(sy)).ceil(),
            min_power: min_power(opacity),
        };
        (splat, th)
    }

    /// The opacity-aware box drops only pixels the 3σ box would have drawn nothing at.
    #[test]
    fn the_faint_splats_tighter_box_changes_no_pixel() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let mut tighter = 0;
        for _ in 0..2000 {
            let (old, _) = random_splat(&mut rng);
            let three_sigma = old.radius;
            // The largest eigenvalue of the screen covariance: (3σ / 3)² up to the ceil.
            let [a, b, c] = old.conic;
            let lambda = 1.0 / (0.5 * (a + c) - (0.25 * (a - c) * (a - c) + b * b).sqrt());
            let radius = splat_radius(lambda, old.min_power);
            assert!(radius <= three_sigma + 1.0 && (radius > 0.0 || old.opacity < 1.0 / 255.0), "opacity {}: radius {radius}", old.opacity);
            tighter += (radius < three_sigma) as usize;
            let new = Splat { radius, ..old };
            for _ in 0..60 {
                let (px, py) = (old.mean[0] + rng.random_range(-three_sigma..=three_sigma), old.mean[1] + rng.random_range(-three_sigma..=three_sigma));
                assert_eq!(splat_alpha(&new, px, py), splat_alpha(&old, px, py), "splat {old:?}, radius {radius}, at ({px}, {py})");
            }
        }
        assert!(tighter > 500, "only {tighter} boxes got tighter");
    }

    #[test]
    fn the_exp_shortcut_changes_no_pixel() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut skipped = 0;
        let mut kept = 0;
        for _ in 0..2000 {
            let (splat, th) = random_splat(&mut rng);
            let ([a, b, cc], opacity, radius) = (splat.conic, splat.opacity, splat.radius);
            // Points on both sides of the alpha = 1/255 contour along a random direction, and
            // anywhere in the box.
            let (ux, uy) = (th.sin(), th.cos());
            let q = a * ux * ux + 2.0 * b * ux * uy + cc * uy * uy;
            let contour = (2.0 * (255.0 * opacity).ln() / q).max(0.0).sqrt();
            let near_contour = [0.999, 0.9999, 1.0, 1.0001, 1.001].map(|f| (splat.mean[0] + f * contour * ux, splat.mean[1] + f * contour * uy));
            let anywhere: Vec<(f32, f32)> =
                (0..45).map(|_| (splat.mean[0] + rng.random_range(-radius..=radius), splat.mean[1] + rng.random_range(-radius..=radius))).collect();
            for (px, py) in near_contour.into_iter().chain(anywhere) {
                let expected = alpha_by_definition(&splat, px, py);
                assert_eq!(splat_alpha(&splat, px, py), expected, "splat {splat:?} at ({px}, {py})");
                if expected.is_some() {
                    kept += 1;
                } else {
                    skipped += 1;
                }
            }
        }
        // Both sides of the 1/255 contour were exercised.
        assert!(kept > 10_000 && skipped > 10_000, "kept {kept}, skipped {skipped}");
    }
}
