//! The compositing stage in f64: alpha of a splat at a pixel (plumb-render's `splat_alpha`
//! rules: radius box, power <= 0, cap 0.99, skip below 1/255), front-to-back compositing, and
//! the backward step that walks a pixel's splats back to front.
//!
//! With weights w_i = α_i T_i, T_i = Π_{j<i} (1 - α_j): colour C = Σ w_i c_i, raw depth
//! Dr = Σ w_i z_i, alpha A = 1 - T_final, normalised depth D = Dr / A. Walking back with the
//! suffix sums S = Σ_{j>i} w_j (c_j, z_j):
//! dC/dα_i = c_i T_i - S_c / (1 - α_i), dDr/dα_i = z_i T_i - S_z / (1 - α_i),
//! dA/dα_i = T_final / (1 - α_i); T_i is recovered as T_{i+1} / (1 - α_i) from T_final.

use plumb_render::project::MIN_TRANSMITTANCE;

use crate::project_grad::{Splat64, SplatGrad};

/// Alpha of a splat at a pixel centre with what its backward needs.
#[derive(Debug, Clone, Copy)]
pub struct Alpha {
    pub alpha: f64,
    /// exp(power)
    pub falloff: f64,
    pub dx: f64,
    pub dy: f64,
    /// At the 0.99 cap: no gradient.
    pub capped: bool,
}

/// The power below which a splat of this opacity stays under alpha 1/255 (with a margin for
/// rounding): [`alpha_at`] skips `exp` there, as plumb-render's `splat_alpha` does.
pub fn min_power(opacity: f64) -> f64 {
    (1.0 / (255.0 * opacity)).ln() - 1e-3
}

/// `None` when the splat contributes nothing at (px, py). `min_power` is [`min_power`] of the
/// splat's opacity (a lower value only costs time).
#[inline]
pub fn alpha_at(s: &Splat64, radius: f64, min_power: f64, px: f64, py: f64) -> Option<Alpha> {
    let dx = s.mean[0] - px;
    let dy = s.mean[1] - py;
    if dx.abs() > radius || dy.abs() > radius {
        return None;
    }
    let power = -0.5 * (s.conic[0] * dx * dx + s.conic[2] * dy * dy) - s.conic[1] * dx * dy;
    // The faint rim of the box: alpha < 1/255 without evaluating it.
    if power > 0.0 || power < min_power {
        return None;
    }
    let falloff = power.exp();
    let raw = s.opacity * falloff;
    let alpha = raw.min(0.99);
    (alpha >= 1.0 / 255.0).then_some(Alpha { alpha, falloff, dx, dy, capped: raw > 0.99 })
}

/// Colour, raw depth, final transmittance and one past the last contributing index of one
/// pixel over `(splat, radius)` in order (the f64 reference of the forward).
pub fn composite_pixel(splats: &[(Splat64, f64)], px: f64, py: f64) -> ([f64; 3], f64, f64, usize) {
    let (mut c, mut d, mut t, mut last) = ([0.0; 3], 0.0, 1.0, 0);
    for (k, (s, radius)) in splats.iter().enumerate() {
        let Some(a) = alpha_at(s, *radius, min_power(s.opacity), px, py) else { continue };
        let next_t = t * (1.0 - a.alpha);
        if next_t < MIN_TRANSMITTANCE as f64 {
            break;
        }
        let w = a.alpha * t;
        for ch in 0..3 {
            c[ch] += s.color[ch] * w;
        }
        d += s.depth * w;
        t = next_t;
        last = k + 1;
    }
    (c, d, t, last)
}

/// A pixel's state while its splats are walked back to front.
#[derive(Debug, Clone, Copy)]
pub struct PixelBack {
    /// Transmittance after the splat being visited (starts at T_final).
    t: f64,
    t_final: f64,
    /// Suffix sums of w c (0..3) and w z (3).
    suffix: [f64; 4],
    g_color: [f64; 3],
    g_raw_depth: f64,
    g_alpha: f64,
}

impl PixelBack {
    /// From the forward's records and dL/dcolour, dL/d(normalised depth) of the pixel.
    pub fn new(t_final: f64, raw_depth: f64, g_color: [f64; 3], g_depth: f64) -> Self {
        let a = 1.0 - t_final;
        let (g_raw_depth, g_alpha) = if a > 0.0 { (g_depth / a, -g_depth * raw_depth / (a * a)) } else { (0.0, 0.0) };
        Self { t: t_final, t_final, suffix: [0.0; 4], g_color, g_raw_depth, g_alpha }
    }

    /// Visits the next splat towards the front; returns its gradient when it contributes here
    /// (`min_power` as for [`alpha_at`]).
    #[inline]
    pub fn step(&mut self, s: &Splat64, radius: f64, min_power: f64, px: f64, py: f64) -> Option<SplatGrad> {
        let a = alpha_at(s, radius, min_power, px, py)?;
        let one_m = 1.0 - a.alpha;
        let t_i = self.t / one_m;
        let w = a.alpha * t_i;
        let mut g = SplatGrad::default();
        let mut g_alpha = self.g_raw_depth * (s.depth * t_i - self.suffix[3] / one_m) + self.g_alpha * self.t_final / one_m;
        for ch in 0..3 {
            g.color[ch] = self.g_color[ch] * w;
            g_alpha += self.g_color[ch] * (s.color[ch] * t_i - self.suffix[ch] / one_m);
            self.suffix[ch] += s.color[ch] * w;
        }
        g.depth = self.g_raw_depth * w;
        self.suffix[3] += s.depth * w;
        self.t = t_i;
        if !a.capped {
            g.opacity = g_alpha * a.falloff;
            let g_power = g_alpha * a.alpha;
            let [ca, cb, cc] = s.conic;
            g.conic = [-0.5 * a.dx * a.dx * g_power, -a.dx * a.dy * g_power, -0.5 * a.dy * a.dy * g_power];
            g.mean = [-(ca * a.dx + cb * a.dy) * g_power, -(cc * a.dy + cb * a.dx) * g_power];
        }
        Some(g)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Compositing stage: gradients of L = wc . C + wd . (Dr / A) with respect to every splat
    /// value, against central differences of `composite_pixel`, on random overlapping splats
    /// (one of them capped at 0.99 to check that no gradient leaks through the cap).
    #[test]
    fn compositing_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (px, py) = (10.0, 7.0);
        for trial in 0..20 {
            let n = 8;
            let mut splats: Vec<(Splat64, f64)> = (0..n)
                .map(|_| {
                    let s = Splat64 {
                        mean: [px + rng.random_range(-2.0..2.0), py + rng.random_range(-2.0..2.0)],
                        conic: [rng.random_range(0.2..0.8), rng.random_range(-0.1..0.1), rng.random_range(0.2..0.8)],
                        opacity: rng.random_range(0.1..0.9),
                        color: std::array::from_fn(|_| rng.random_range(0.0..1.0)),
                        depth: rng.random_range(1.0..5.0),
                    };
                    (s, 10.0)
                })
                .collect();
            if trial == 0 {
                splats[2].0.opacity = 1.5; // capped
                splats[2].0.mean = [px, py];
            }
            let wc = [0.8, -0.3, 0.5];
            let wd = 0.7;
            let loss = |sp: &[(Splat64, f64)]| {
                let (c, d, t, _) = composite_pixel(sp, px, py);
                wc.iter().zip(c).map(|(w, c)| w * c).sum::<f64>() + wd * d / (1.0 - t)
            };
            let (_, raw, t_final, last) = composite_pixel(&splats, px, py);
            let mut state = PixelBack::new(t_final, raw, wc, wd);
            let mut grads = vec![SplatGrad::default(); n];
            // Back to front from the last contributing splat, as the tile backward walks.
            for k in (0..last).rev() {
                if let Some(g) = state.step(&splats[k].0, splats[k].1, min_power(splats[k].0.opacity), px, py) {
                    grads[k] = g;
                }
            }
            let h = 1e-6;
            let check = |name: &str, k: usize, fd: f64, a: f64| {
                assert!((fd - a).abs() <= 1e-6 * (1.0 + fd.abs()), "trial {trial} splat {k} {name}: fd {fd} analytic {a}");
            };
            for k in 0..n {
                let fd = |f: &dyn Fn(&mut Splat64, f64)| {
                    let (mut p, mut m) = (splats.clone(), splats.clone());
                    f(&mut p[k].0, h);
                    f(&mut m[k].0, -h);
                    (loss(&p) - loss(&m)) / (2.0 * h)
                };
                check("opacity", k, fd(&|s, h| s.opacity += h), grads[k].opacity);
                check("depth", k, fd(&|s, h| s.depth += h), grads[k].depth);
                for a in 0..2 {
                    check("mean", k, fd(&|s, h| s.mean[a] += h), grads[k].mean[a]);
                }
                for a in 0..3 {
                    check("conic", k, fd(&|s, h| s.conic[a] += h), grads[k].conic[a]);
                    check("color", k, fd(&|s, h| s.color[a] += h), grads[k].color[a]);
                }
            }
        }
    }
}
