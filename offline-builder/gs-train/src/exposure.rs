//! Per-view exposure compensation: a 3x4 affine colour transform C' = A C + b per training
//! view, optimised jointly with the map (its own Adam moments) so that exposure and white
//! balance changes between photos are not baked into the Gaussians. Never applied to
//! held-out or novel views.
//!
//! The map's colours and the transforms share a gauge: an affine change of the map is undone
//! by the same change in every transform, so nothing in the loss pins what an untransformed
//! camera sees. [`ExposureGauge`] says what does.

use serde::{Deserialize, Serialize};

/// What fixes the map's colour gauge (`exposure_gauge`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExposureGauge {
    /// Nothing: the transforms and the map may drift together (in practice their mean moves
    /// by less than 0.01 in 2000 steps).
    #[default]
    Free,
    /// The first training view's transform stays the identity: the map shows what that
    /// camera saw (`exposure_anchor = true` is this).
    FirstView,
    /// The transforms' mean stays the identity ([`recentre`] after every step): the map shows
    /// what the average training camera saw, the best guess for a camera it has not seen.
    Mean,
}

/// The per-channel gains, diag A, in the row-major [A | b].
const GAINS: [usize; 3] = [0, 5, 10];

/// Weights of a prior that pulls each view's transform towards the identity. A camera's
/// exposure and white balance are per-channel gains; offsets and cross-channel terms are what
/// a transform uses to take over a surface's colour from the map where few views see it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ExposurePrior {
    /// On each gain's distance from 1.
    pub gain: f32,
    /// On each offset and cross-channel term's distance from 0.
    pub rest: f32,
}

/// One view's transform and its Adam state.
#[derive(Debug, Clone, PartialEq)]
pub struct Exposure {
    /// Row-major [A | b].
    pub affine: [f32; 12],
    m: [f32; 12],
    v: [f32; 12],
    step: i32,
}

impl Exposure {
    pub fn identity() -> Self {
        let mut affine = [0.0; 12];
        affine[0] = 1.0;
        affine[5] = 1.0;
        affine[10] = 1.0;
        Self { affine, m: [0.0; 12], v: [0.0; 12], step: 0 }
    }

    /// The Adam state (first, second moments, steps), for checkpoints.
    pub fn state(&self) -> (&[f32; 12], &[f32; 12], i32) {
        (&self.m, &self.v, self.step)
    }

    /// A transform with its Adam state, as [`Exposure::state`] gave it.
    pub fn from_state(affine: [f32; 12], m: [f32; 12], v: [f32; 12], step: i32) -> Self {
        Self { affine, m, v, step }
    }

    pub fn apply(&self, color: &[[f32; 3]]) -> Vec<[f32; 3]> {
        let a = &self.affine;
        color.iter().map(|c| std::array::from_fn(|r| a[r * 4] * c[0] + a[r * 4 + 1] * c[1] + a[r * 4 + 2] * c[2] + a[r * 4 + 3])).collect()
    }

    /// dL/dparameters of the transform from dL/dC' at each pixel.
    pub fn grad(&self, color: &[[f32; 3]], d_shown: &[[f32; 3]]) -> [f32; 12] {
        let mut g = [0.0f64; 12];
        for (c, d) in color.iter().zip(d_shown) {
            for r in 0..3 {
                for k in 0..3 {
                    g[r * 4 + k] += (d[r] * c[k]) as f64;
                }
                g[r * 4 + 3] += d[r] as f64;
            }
        }
        g.map(|v| v as f32)
    }

    /// Returns dL/dC = Aᵀ dL/dC' for the rasteriser's backward and takes one Adam step on A, b,
    /// with the prior `prior.gain` x |diag A - 1|² + `prior.rest` x |the other entries of
    /// [A | b] - [I | 0]|² added to the loss.
    pub fn backward(&mut self, color: &[[f32; 3]], d_shown: &[[f32; 3]], lr: f32, prior: ExposurePrior) -> Vec<[f32; 3]> {
        let a = self.affine;
        let d_color = d_shown.iter().map(|d| std::array::from_fn(|k| a[k] * d[0] + a[4 + k] * d[1] + a[8 + k] * d[2])).collect();
        let mut g = self.grad(color, d_shown);
        let identity = Self::identity().affine;
        for i in 0..12 {
            let weight = if GAINS.contains(&i) { prior.gain } else { prior.rest };
            g[i] += 2.0 * weight * (a[i] - identity[i]);
        }
        self.step += 1;
        let (c1, c2) = (1.0 - 0.9f32.powi(self.step), 1.0 - 0.999f32.powi(self.step));
        for i in 0..12 {
            self.m[i] = 0.9 * self.m[i] + 0.1 * g[i];
            self.v[i] = 0.999 * self.v[i] + 0.001 * g[i] * g[i];
            self.affine[i] -= lr * (self.m[i] / c1) / ((self.v[i] / c2).sqrt() + 1e-15);
        }
        d_color
    }
}

/// The least-squares affine transform from `render` to `photo` over the pixels `fit` selects
/// (per output channel, the 4x4 normal equations of [r g b 1]); the identity where they are
/// (near) singular.
pub fn fit_affine(render: &[[f32; 3]], photo: &[[f32; 3]], fit: impl Fn(usize) -> bool) -> Exposure {
    let mut ata = nalgebra::Matrix4::<f64>::zeros();
    let mut atb = nalgebra::Matrix4x3::<f64>::zeros();
    for (c, t) in render.iter().zip(photo).enumerate().filter(|(i, _)| fit(*i)).map(|(_, pair)| pair) {
        let x = nalgebra::Vector4::new(c[0] as f64, c[1] as f64, c[2] as f64, 1.0);
        ata += x * x.transpose();
        for r in 0..3 {
            atb.column_mut(r).axpy(t[r] as f64, &x, 1.0);
        }
    }
    let mut e = Exposure::identity();
    // Colours along a line or plane (a flat or grey render) leave the fit undetermined.
    let eig = ata.symmetric_eigenvalues();
    if eig.min() <= 1e-9 * eig.max() {
        return e;
    }
    if let Some(sol) = ata.cholesky().map(|ch| ch.solve(&atb)) {
        for r in 0..3 {
            for k in 0..4 {
                e.affine[r * 4 + k] = sol[(k, r)] as f32;
            }
        }
    }
    e
}

/// Moves every transform by the same amount so that their mean is the identity again. The
/// differences between views, which are what exposure compensation is for, are kept; only the
/// shared part, which the map can equally well absorb, is removed.
pub fn recentre(transforms: &mut [Exposure]) {
    if transforms.is_empty() {
        return;
    }
    let n = transforms.len() as f64;
    let identity = Exposure::identity().affine;
    let drift: [f32; 12] = std::array::from_fn(|i| (transforms.iter().map(|t| t.affine[i] as f64).sum::<f64>() / n - identity[i] as f64) as f32);
    for t in transforms {
        for (a, d) in t.affine.iter_mut().zip(&drift) {
            *a -= d;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A known transform is recovered from the pixels it was fitted on.
    #[test]
    fn fit_affine_recovers_a_known_transform() {
        let mut known = Exposure::identity();
        known.affine = [1.2, 0.05, 0.0, -0.03, 0.0, 0.8, 0.1, 0.02, 0.02, 0.0, 1.1, 0.05];
        let render: Vec<[f32; 3]> = (0..200).map(|i| [(i % 7) as f32 / 7.0, (i % 11) as f32 / 11.0, (i % 13) as f32 / 13.0]).collect();
        let photo = known.apply(&render);
        let fitted = fit_affine(&render, &photo, |i| i % 2 == 0);
        for i in 0..12 {
            assert!((fitted.affine[i] - known.affine[i]).abs() < 1e-4, "entry {i}: {} vs {}", fitted.affine[i], known.affine[i]);
        }
        assert_eq!(fit_affine(&[[0.5; 3]; 10], &[[0.2; 3]; 10], |_| true).affine, Exposure::identity().affine);
    }

    /// With no colour gradient, the prior alone moves each weighted entry towards the identity
    /// (Adam's first step: the learning rate, against the sign of the distance) and leaves the
    /// unweighted ones where they are.
    #[test]
    fn the_prior_pulls_towards_the_identity_by_its_weights() {
        let mut e = Exposure::identity();
        e.affine = [1.1, 0.05, -0.02, 0.03, 0.0, 0.9, 0.1, -0.01, 0.02, 0.0, 1.2, 0.05];
        let start = e.affine;
        let (color, zero) = (vec![[0.5f32; 3]; 4], vec![[0.0f32; 3]; 4]);
        e.backward(&color, &zero, 0.01, ExposurePrior { gain: 0.0, rest: 1.0 });
        let identity = Exposure::identity().affine;
        for i in 0..12 {
            let moved = e.affine[i] - start[i];
            if GAINS.contains(&i) || start[i] == identity[i] {
                assert_eq!(moved, 0.0, "entry {i} moved by {moved}");
            } else {
                assert!((moved + 0.01 * (start[i] - identity[i]).signum()).abs() < 1e-6, "entry {i} moved by {moved}");
            }
        }
    }

    /// After recentring the mean transform is the identity and every pair of views differs
    /// by what it did before.
    #[test]
    fn recentre_removes_the_shared_drift_only() {
        let mut ts: Vec<Exposure> = (0..3).map(|_| Exposure::identity()).collect();
        for (k, t) in ts.iter_mut().enumerate() {
            for (i, a) in t.affine.iter_mut().enumerate() {
                *a += 0.05 + 0.01 * (k * 12 + i) as f32;
            }
        }
        let before: Vec<[f32; 12]> = ts.iter().map(|t| t.affine).collect();
        recentre(&mut ts);
        let identity = Exposure::identity().affine;
        for i in 0..12 {
            let mean = ts.iter().map(|t| t.affine[i]).sum::<f32>() / 3.0;
            assert!((mean - identity[i]).abs() < 1e-6, "entry {i}: mean {mean}");
            let (d_before, d_after) = (before[2][i] - before[0][i], ts[2].affine[i] - ts[0].affine[i]);
            assert!((d_before - d_after).abs() < 1e-6, "entry {i}: {d_before} vs {d_after}");
        }
        recentre(&mut []);
    }

    /// The transform's gradients (parameters and input colour) against central differences of
    /// L = Σ w . (A c + b).
    #[test]
    fn exposure_gradients_match_finite_differences() {
        let mut e = Exposure::identity();
        e.affine = [1.1, 0.05, -0.02, 0.03, 0.0, 0.9, 0.1, -0.01, 0.02, 0.0, 1.2, 0.05];
        let color = vec![[0.2f32, 0.5, 0.7], [0.9, 0.1, 0.4]];
        let w = vec![[0.3f32, -0.6, 0.8], [-0.2, 0.5, 0.1]];
        let loss = |e: &Exposure, c: &[[f32; 3]]| -> f64 { e.apply(c).iter().zip(&w).map(|(s, w)| (0..3).map(|r| (s[r] * w[r]) as f64).sum::<f64>()).sum() };
        let g = e.grad(&color, &w);
        let h = 1e-2f32; // L is linear in each parameter: any step is exact up to rounding
        for i in 0..12 {
            let (mut p, mut m) = (e.clone(), e.clone());
            p.affine[i] += h;
            m.affine[i] -= h;
            let fd = (loss(&p, &color) - loss(&m, &color)) / (2.0 * h as f64);
            assert!((fd - g[i] as f64).abs() < 1e-4, "param {i}: fd {fd} analytic {}", g[i]);
        }
        let d_color = e.clone().backward(&color, &w, 0.0, ExposurePrior { gain: 1.0, rest: 1.0 });
        for px in 0..2 {
            for k in 0..3 {
                let (mut p, mut m) = (color.clone(), color.clone());
                p[px][k] += h;
                m[px][k] -= h;
                let fd = (loss(&e, &p) - loss(&e, &m)) / (2.0 * h as f64);
                assert!((fd - d_color[px][k] as f64).abs() < 1e-4, "colour {px}/{k}: fd {fd} analytic {}", d_color[px][k]);
            }
        }
    }
}
