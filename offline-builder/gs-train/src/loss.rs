//! Losses and their gradients with respect to the rendered image: L1, D-SSIM (3DGS's 11x11
//! Gaussian window, σ = 1.5, zero padding, C1 = 0.01², C2 = 0.03²) and masked depth L1.

use rayon::prelude::*;

/// Colour loss value and dL/dcolour.
#[derive(Debug, Clone)]
pub struct LossOut {
    pub value: f64,
    pub grad: Vec<[f32; 3]>,
}

/// Mean absolute error over pixels and channels, and its gradient.
pub fn l1(render: &[[f32; 3]], target: &[[f32; 3]]) -> LossOut {
    let n = (render.len() * 3).max(1) as f64;
    let mut value = 0.0;
    let grad = render
        .iter()
        .zip(target)
        .map(|(r, t)| {
            std::array::from_fn(|c| {
                let d = (r[c] - t[c]) as f64;
                value += d.abs();
                (d.signum() / n) as f32 * (d != 0.0) as u8 as f32
            })
        })
        .collect();
    LossOut { value: value / n, grad }
}

const WINDOW: usize = 11;
const C1: f64 = 0.01 * 0.01;
const C2: f64 = 0.03 * 0.03;

fn window() -> [f64; WINDOW] {
    let sigma = 1.5f64;
    let w: [f64; WINDOW] = std::array::from_fn(|i| {
        let x = i as f64 - (WINDOW / 2) as f64;
        (-x * x / (2.0 * sigma * sigma)).exp()
    });
    let s: f64 = w.iter().sum();
    w.map(|v| v / s)
}

/// Separable Gaussian blur with zero padding ("same" size). Symmetric, so it is its own adjoint.
/// Rows in parallel; the vertical pass accumulates whole rows so it runs along memory.
fn blur(x: &[f64], w: usize, h: usize) -> Vec<f64> {
    let k = window();
    let r = WINDOW / 2;
    let mut tmp = vec![0.0; w * h];
    tmp.par_chunks_mut(w.max(1)).zip(x.par_chunks(w.max(1))).for_each(|(out, row)| {
        for (xx, o) in out.iter_mut().enumerate() {
            // Taps i with 0 <= xx + i - r < w (zero padding outside).
            let (lo, hi) = (r.saturating_sub(xx), (w + r - xx).min(WINDOW));
            *o = (lo..hi).map(|i| k[i] * row[xx + i - r]).sum();
        }
    });
    let mut out = vec![0.0; w * h];
    out.par_chunks_mut(w.max(1)).enumerate().for_each(|(y, row)| {
        let (lo, hi) = (r.saturating_sub(y), (h + r - y).min(WINDOW));
        for i in lo..hi {
            let src = &tmp[(y + i - r) * w..(y + i - r + 1) * w];
            for (o, v) in row.iter_mut().zip(src) {
                *o += k[i] * v;
            }
        }
    });
    out
}

/// Mean SSIM over pixels and channels, and its gradient with respect to `render`.
pub fn ssim(render: &[[f32; 3]], target: &[[f32; 3]], w: usize, h: usize) -> LossOut {
    let n = w * h;
    let mut grad = vec![[0.0f32; 3]; n];
    let mut total = 0.0;
    let norm = 1.0 / (3 * n).max(1) as f64;
    for c in 0..3 {
        let x: Vec<f64> = render.iter().map(|p| p[c] as f64).collect();
        let y: Vec<f64> = target.iter().map(|p| p[c] as f64).collect();
        let mx = blur(&x, w, h);
        let my = blur(&y, w, h);
        let exx = blur(&x.iter().map(|v| v * v).collect::<Vec<_>>(), w, h);
        let eyy = blur(&y.iter().map(|v| v * v).collect::<Vec<_>>(), w, h);
        let exy = blur(&x.iter().zip(&y).map(|(a, b)| a * b).collect::<Vec<_>>(), w, h);
        // Per pixel: f and its partials in (μx, σx², σxy).
        let (mut f_mu, mut f_sxx, mut f_sxy) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for p in 0..n {
            let (ux, uy) = (mx[p], my[p]);
            let sxx = exx[p] - ux * ux;
            let syy = eyy[p] - uy * uy;
            let sxy = exy[p] - ux * uy;
            let (a1, a2) = (2.0 * ux * uy + C1, 2.0 * sxy + C2);
            let (b1, b2) = (ux * ux + uy * uy + C1, sxx + syy + C2);
            let f = a1 * a2 / (b1 * b2);
            total += f;
            f_mu[p] = norm * (2.0 * uy * a2 / (b1 * b2) - f * 2.0 * ux / b1);
            f_sxx[p] = norm * (-f / b2);
            f_sxy[p] = norm * (2.0 * a1 / (b1 * b2));
        }
        // dS/dx = G*f_μ + 2x G*f_σxx - 2 G*(f_σxx μx) + y G*f_σxy - G*(f_σxy μy).
        let g_mu = blur(&f_mu, w, h);
        let g_sxx = blur(&f_sxx, w, h);
        let g_sxx_mx = blur(&f_sxx.iter().zip(&mx).map(|(a, b)| a * b).collect::<Vec<_>>(), w, h);
        let g_sxy = blur(&f_sxy, w, h);
        let g_sxy_my = blur(&f_sxy.iter().zip(&my).map(|(a, b)| a * b).collect::<Vec<_>>(), w, h);
        for p in 0..n {
            grad[p][c] = (g_mu[p] + 2.0 * x[p] * g_sxx[p] - 2.0 * g_sxx_mx[p] + y[p] * g_sxy[p] - g_sxy_my[p]) as f32;
        }
    }
    LossOut { value: total * norm, grad }
}

/// (1 - λ) L1 + λ (1 - SSIM), 3DGS's colour loss.
pub fn colour_loss(render: &[[f32; 3]], target: &[[f32; 3]], w: usize, h: usize, lambda: f64) -> LossOut {
    let l = l1(render, target);
    if lambda == 0.0 {
        return l;
    }
    let s = ssim(render, target, w, h);
    let grad = l.grad.iter().zip(&s.grad).map(|(a, b)| std::array::from_fn(|c| ((1.0 - lambda) * a[c] as f64 - lambda * b[c] as f64) as f32)).collect();
    LossOut { value: (1.0 - lambda) * l.value + lambda * (1.0 - s.value), grad }
}

/// Pixels whose sensor depth is trusted: measured (> 0, finite), and not at a depth edge (every
/// 4-neighbour measured and within `edge` relative difference), since a pixel's depth across
/// an edge mixes surfaces and the depth and colour cameras disagree there.
pub fn depth_mask(depth: &[f32], w: usize, h: usize, edge: f32) -> Vec<bool> {
    let ok = |d: f32| d > 0.0 && d.is_finite();
    (0..w * h)
        .map(|p| {
            let (x, y) = (p % w, p / w);
            let d = depth[p];
            if !ok(d) || x == 0 || y == 0 || x + 1 == w || y + 1 == h {
                return false;
            }
            [p - 1, p + 1, p - w, p + w].iter().all(|&q| ok(depth[q]) && (depth[q] - d).abs() <= edge * d)
        })
        .collect()
}

/// Mean |D - D_sensor| over the masked pixels, and dL/dD.
pub fn depth_l1(render: &[f32], sensor: &[f32], mask: &[bool]) -> (f64, Vec<f32>) {
    let n = mask.iter().filter(|m| **m).count().max(1) as f64;
    let mut value = 0.0;
    let grad = render
        .iter()
        .zip(sensor)
        .zip(mask)
        .map(|((r, s), m)| {
            if !*m {
                return 0.0;
            }
            let d = (r - s) as f64;
            value += d.abs();
            (d.signum() / n) as f32
        })
        .collect();
    (value / n, grad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn image(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f32; 3]> {
        (0..n).map(|_| std::array::from_fn(|_| rng.random_range(0.0f32..1.0))).collect()
    }

    /// SSIM is 1 on equal images; its gradient matches central differences (f32 pixels with a
    /// step of 1e-3 in f64 sums: well within the bound a wrong term would break).
    #[test]
    fn ssim_gradient_matches_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let (w, h) = (14, 12);
        let a = image(&mut rng, w * h);
        let b: Vec<[f32; 3]> = a.iter().map(|p| p.map(|v| (v * 0.7 + rng.random_range(0.0..0.3)).min(1.0))).collect();
        assert!((ssim(&a, &a, w, h).value - 1.0).abs() < 1e-9);
        let s = ssim(&b, &a, w, h);
        assert!(s.value < 0.95);
        let eps = 1e-3f32;
        for p in [0, 5, w + 3, w * h / 2 + 4, w * h - 1] {
            for c in 0..3 {
                let (mut bp, mut bm) = (b.clone(), b.clone());
                bp[p][c] += eps;
                bm[p][c] -= eps;
                let fd = (ssim(&bp, &a, w, h).value - ssim(&bm, &a, w, h).value) / (2.0 * eps as f64);
                let an = s.grad[p][c] as f64;
                assert!((fd - an).abs() <= 1e-3 * fd.abs().max(an.abs()) + 1e-7, "pixel {p} ch {c}: fd {fd} analytic {an}");
            }
        }
    }

    /// Depth: holes and edges are masked; the gradient is the sign over the valid count.
    #[test]
    fn depth_mask_and_l1() {
        let (w, h) = (6, 5);
        let mut d = vec![2.0f32; w * h];
        d[2 * w + 2] = 0.0; // a hole
        d[3 * w + 4] = 3.0; // an edge
        let m = depth_mask(&d, w, h, 0.05);
        assert!(m[w + 1] && !m[2 * w + 2] && !m[2 * w + 1] && !m[3 * w + 4] && !m[2 * w + 4] && !m[0]);
        let r = vec![2.5f32; w * h];
        let (v, g) = depth_l1(&r, &d, &m);
        assert!((v - 0.5).abs() < 1e-9);
        let valid = m.iter().filter(|x| **x).count() as f32;
        assert!(g.iter().zip(&m).all(|(g, m)| if *m { (*g - 1.0 / valid).abs() < 1e-9 } else { *g == 0.0 }));
    }
}
