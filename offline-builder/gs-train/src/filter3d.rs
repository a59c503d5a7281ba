//! The Mip-Splatting 3D filter: each Gaussian is convolved with an isotropic 3D Gaussian of
//! variance σ_f² = scale (z / f)², z / f the finest footprint of one pixel at the Gaussian over
//! the training cameras that see it, so no Gaussian becomes thinner than the training images
//! can resolve. Σ + σ_f² I = R diag(s² + σ_f²) Rᵀ, and the opacity is scaled by
//! sqrt(det Σ / det(Σ + σ_f² I)) = Π_k s_k / sqrt(s_k² + σ_f²).
//!
//! It is applied as a change of parameters: [`apply`] gives the effective Gaussians that the
//! (unchanged) rasteriser draws, [`backward`] maps their gradients back; the written PLY holds
//! the effective Gaussians, so every renderer shows what was trained.

use plumb_gaussians::{Gaussians, logit, sigmoid};
use plumb_render::RenderCamera;
use rayon::prelude::*;

use crate::backward::Grads;

/// Per-Gaussian σ_f² from the cameras: `scale` (z / f)² at the nearest camera whose (1.15x
/// enlarged) frustum holds the centre in front of `near`; Gaussians no camera sees get the
/// largest value found (3DGS-mip does the same).
pub fn filter_variance(g: &Gaussians, cams: &[RenderCamera], scale: f32, near: f32) -> Vec<f32> {
    let mut v: Vec<Option<f32>> = g
        .positions
        .par_iter()
        .map(|&p| {
            let mut best: Option<f32> = None;
            for cam in cams {
                let [x, y, z] = cam.to_camera(p);
                if z <= near {
                    continue;
                }
                let (u, w) = (cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy);
                let (mx, my) = (0.15 * cam.width as f32, 0.15 * cam.height as f32);
                if u < -mx || u > cam.width as f32 + mx || w < -my || w > cam.height as f32 + my {
                    continue;
                }
                let footprint = z / cam.fx.max(cam.fy);
                best = Some(best.map_or(footprint, |b: f32| b.min(footprint)));
            }
            best.map(|f| scale * f * f)
        })
        .collect();
    let max = v.iter().flatten().copied().fold(0.0f32, f32::max);
    v.iter_mut().map(|x| x.unwrap_or(max)).collect()
}

/// The effective Gaussians: scales sqrt(s² + σ_f²), opacity x Π s_k / sqrt(s_k² + σ_f²).
pub fn apply(g: &Gaussians, var: &[f32]) -> Gaussians {
    let mut e = g.clone();
    e.log_scales.par_iter_mut().zip(e.opacity_logits.par_iter_mut()).enumerate().for_each(|(i, (ls, ol))| {
        let s2 = g.log_scales[i].map(|l| (2.0 * l).exp());
        let coef: f32 = (0..3).map(|k| (s2[k] / (s2[k] + var[i])).sqrt()).product();
        *ls = std::array::from_fn(|k| 0.5 * (s2[k] + var[i]).ln());
        *ol = logit(sigmoid(g.opacity_logits[i]) * coef);
    });
    e
}

/// Gradients with respect to the raw parameters from those of the effective ones (in place:
/// only log-scales and opacity logits change).
pub fn backward(g: &Gaussians, var: &[f32], d: &mut Grads) {
    d.opacity_logits.par_iter_mut().zip(d.log_scales.par_iter_mut()).enumerate().for_each(|(i, (d_ol, d_ls))| {
        let s2 = g.log_scales[i].map(|l| (2.0 * l as f64).exp());
        let f = var[i] as f64;
        let p = sigmoid(g.opacity_logits[i]) as f64;
        let coef: f64 = (0..3).map(|k| (s2[k] / (s2[k] + f)).sqrt()).product();
        let p_eff = (p * coef).clamp(1e-6, 1.0 - 1e-6);
        let g_ol = *d_ol as f64;
        // logit(p c): d/do = (1 - p) / (1 - p c); d/dlog s_k = σ_f² / ((s_k² + σ_f²) (1 - p c)).
        *d_ol = (g_ol * (1.0 - p) / (1.0 - p_eff)) as f32;
        for k in 0..3 {
            let g_ls = d_ls[k] as f64;
            d_ls[k] = (g_ls * s2[k] / (s2[k] + f) + g_ol * f / ((s2[k] + f) * (1.0 - p_eff))) as f32;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use plumb_gaussians::Gaussian;

    /// The change of parameters' gradient against central differences of a linear function of
    /// the effective log-scales and opacity logit; the filter widens thin Gaussians and lowers
    /// their opacity.
    #[test]
    fn filter_gradients_match_finite_differences() {
        let mut g = Gaussians::new(0).unwrap();
        g.push(Gaussian { position: [0.0; 3], rotation: [1.0, 0.0, 0.0, 0.0], log_scale: [-4.0, -2.5, -5.0], opacity_logit: 1.2 }, &[[0.0; 3]]);
        let var = vec![2e-4f32];
        let e = apply(&g, &var);
        assert!(e.log_scales[0][2] > -5.0 + 0.5 && e.opacity_logits[0] < 1.2);
        let w = ([0.7f64, -0.4, 1.1], -0.9f64);
        let loss = |g: &Gaussians| {
            let e = apply(g, &var);
            (0..3).map(|k| w.0[k] * e.log_scales[0][k] as f64).sum::<f64>() + w.1 * e.opacity_logits[0] as f64
        };
        let mut d = Grads::zeros(1, 1);
        d.log_scales[0] = w.0.map(|v| v as f32);
        d.opacity_logits[0] = w.1 as f32;
        backward(&g, &var, &mut d);
        let h = 1e-3f32;
        for k in 0..4 {
            let (mut p, mut m) = (g.clone(), g.clone());
            if k < 3 {
                p.log_scales[0][k] += h;
                m.log_scales[0][k] -= h;
            } else {
                p.opacity_logits[0] += h;
                m.opacity_logits[0] -= h;
            }
            let fd = (loss(&p) - loss(&m)) / (2.0 * h as f64);
            let an = if k < 3 { d.log_scales[0][k] } else { d.opacity_logits[0] } as f64;
            assert!((fd - an).abs() < 2e-3 * (1.0 + fd.abs()), "param {k}: fd {fd} analytic {an}");
        }
    }
}
