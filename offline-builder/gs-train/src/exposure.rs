//! Per-view exposure compensation: a 3x4 affine colour transform C' = A C + b per training
//! view, optimised jointly with the map (its own Adam moments) so that exposure and white
//! balance changes between photos are not baked into the Gaussians. Never applied to
//! held-out or novel views.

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

    /// Returns dL/dC = Aᵀ dL/dC' for the rasteriser's backward and takes one Adam step on A, b.
    pub fn backward(&mut self, color: &[[f32; 3]], d_shown: &[[f32; 3]], lr: f32) -> Vec<[f32; 3]> {
        let a = self.affine;
        let d_color = d_shown.iter().map(|d| std::array::from_fn(|k| a[k] * d[0] + a[4 + k] * d[1] + a[8 + k] * d[2])).collect();
        let g = self.grad(color, d_shown);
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

#[cfg(test)]
mod tests {
    use super::*;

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
        let d_color = e.clone().backward(&color, &w, 0.0);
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
