//! Adam (β1 0.9, β2 0.999, ε 1e-15 as 3DGS) with one learning rate per parameter group; the
//! moments live in two [`Gaussians`]-shaped tables so densification edits them row by row with
//! the parameters.

use plumb_gaussians::Gaussians;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::backward::Grads;

/// Learning rates (3DGS's defaults; `position` is multiplied by the scene extent and decays
/// exponentially to `position_final` over the run).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearningRates {
    pub position: f32,
    pub position_final: f32,
    pub sh_dc: f32,
    /// Higher SH bands learn at `sh_dc / sh_rest_divisor`.
    pub sh_rest_divisor: f32,
    pub opacity: f32,
    pub scale: f32,
    pub rotation: f32,
}

impl Default for LearningRates {
    fn default() -> Self {
        Self { position: 1.6e-4, position_final: 1.6e-6, sh_dc: 2.5e-3, sh_rest_divisor: 20.0, opacity: 0.025, scale: 5e-3, rotation: 1e-3 }
    }
}

impl LearningRates {
    /// The position rate at `step` of `steps` (log-linear from `position` to `position_final`).
    pub fn position_at(&self, step: usize, steps: usize, extent: f32) -> f32 {
        let t = (step as f32 / steps.max(1) as f32).clamp(0.0, 1.0);
        extent * (self.position.ln() * (1.0 - t) + self.position_final.ln() * t).exp()
    }
}

/// First and second moments of every parameter and the step count.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    pub m: Gaussians,
    pub v: Gaussians,
    pub step: u64,
}

const B1: f32 = 0.9;
const B2: f32 = 0.999;
const EPS: f32 = 1e-15;

/// Parameters per parallel chunk (elementwise, so the result does not depend on it).
const CHUNK: usize = 1 << 14;

/// Bias corrections 1 - β^t of the first and second moments.
fn corrections(step: u64) -> (f32, f32) {
    (1.0 - B1.powi(step as i32), 1.0 - B2.powi(step as i32))
}

/// Adam on one run of parameters sharing a learning rate: a plain loop over slices, which the
/// compiler vectorises (the same operations per element as one at a time, so the same bits).
fn adam_run(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], lr: f32, (c1, c2): (f32, f32)) {
    for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        *m = B1 * *m + (1.0 - B1) * g;
        *v = B2 * *v + (1.0 - B2) * g * g;
        *p -= lr * (*m / c1) / ((*v / c2).sqrt() + EPS);
    }
}

fn update(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], lr: f32, step: u64) {
    let c = corrections(step);
    p.par_chunks_mut(CHUNK)
        .zip(g.par_chunks(CHUNK))
        .zip(m.par_chunks_mut(CHUNK))
        .zip(v.par_chunks_mut(CHUNK))
        .for_each(|(((p, g), m), v)| adam_run(p, g, m, v, lr, c));
}

/// The SH table, `row` values per Gaussian: its first 3 (the DC band) at `lr_dc`, the rest at
/// `lr_rest`.
fn update_sh(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], row: usize, (lr_dc, lr_rest): (f32, f32), step: u64) {
    let c = corrections(step);
    let chunk = row * (CHUNK / row).max(1);
    p.par_chunks_mut(chunk).zip(g.par_chunks(chunk)).zip(m.par_chunks_mut(chunk)).zip(v.par_chunks_mut(chunk)).for_each(|(((p, g), m), v)| {
        for (((p, g), m), v) in p.chunks_mut(row).zip(g.chunks(row)).zip(m.chunks_mut(row)).zip(v.chunks_mut(row)) {
            adam_run(&mut p[..3], &g[..3], &mut m[..3], &mut v[..3], lr_dc, c);
            adam_run(&mut p[3..], &g[3..], &mut m[3..], &mut v[3..], lr_rest, c);
        }
    });
}

/// A table of zeros shaped like `g`.
pub fn zeros_like(g: &Gaussians) -> Gaussians {
    let n = g.len();
    Gaussians {
        sh_degree: g.sh_degree,
        positions: vec![[0.0; 3]; n],
        rotations: vec![[0.0; 4]; n],
        log_scales: vec![[0.0; 3]; n],
        opacity_logits: vec![0.0; n],
        sh: vec![[0.0; 3]; g.sh.len()],
    }
}

impl Adam {
    pub fn new(g: &Gaussians) -> Self {
        Self { m: zeros_like(g), v: zeros_like(g), step: 0 }
    }

    /// One step on every parameter; quaternions are renormalised afterwards.
    pub fn step(&mut self, g: &mut Gaussians, d: &Grads, lr: &LearningRates, lr_position: f32) {
        self.step += 1;
        let t = self.step;
        let (m, v) = (&mut self.m, &mut self.v);
        update(g.positions.as_flattened_mut(), d.positions.as_flattened(), m.positions.as_flattened_mut(), v.positions.as_flattened_mut(), lr_position, t);
        update(g.rotations.as_flattened_mut(), d.rotations.as_flattened(), m.rotations.as_flattened_mut(), v.rotations.as_flattened_mut(), lr.rotation, t);
        update(g.log_scales.as_flattened_mut(), d.log_scales.as_flattened(), m.log_scales.as_flattened_mut(), v.log_scales.as_flattened_mut(), lr.scale, t);
        update(&mut g.opacity_logits, &d.opacity_logits, &mut m.opacity_logits, &mut v.opacity_logits, lr.opacity, t);
        let row = 3 * g.coeffs();
        let rest = lr.sh_dc / lr.sh_rest_divisor;
        update_sh(g.sh.as_flattened_mut(), d.sh.as_flattened(), m.sh.as_flattened_mut(), v.sh.as_flattened_mut(), row, (lr.sh_dc, rest), t);
        for q in &mut g.rotations {
            let n = q.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
            q.iter_mut().for_each(|x| *x /= n);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plumb_gaussians::Gaussian;

    /// Adam's first step moves every parameter by its learning rate against the gradient's
    /// sign; the SH rest bands by sh_dc / 20.
    #[test]
    fn first_step_moves_by_the_learning_rate() {
        let mut g = Gaussians::new(1).unwrap();
        g.push(Gaussian { position: [0.0; 3], rotation: [1.0, 0.0, 0.0, 0.0], log_scale: [0.0; 3], opacity_logit: 0.0 }, &[[0.0; 3]; 4]);
        let mut d = Grads::zeros(1, 4);
        d.positions[0] = [2.0, -3.0, 0.0];
        d.opacity_logits[0] = -0.5;
        d.sh[0] = [1.0; 3];
        d.sh[2] = [-1.0; 3];
        let lr = LearningRates::default();
        let mut adam = Adam::new(&g);
        adam.step(&mut g, &d, &lr, 0.01);
        assert!((g.positions[0][0] + 0.01).abs() < 1e-6 && (g.positions[0][1] - 0.01).abs() < 1e-6 && g.positions[0][2] == 0.0);
        assert!((g.opacity_logits[0] - lr.opacity).abs() < 1e-6);
        assert!((g.sh[0][0] + lr.sh_dc).abs() < 1e-7 && (g.sh[2][1] - lr.sh_dc / 20.0).abs() < 1e-7);
        assert!((lr.position_at(0, 100, 2.0) - 3.2e-4).abs() < 1e-9 && (lr.position_at(100, 100, 2.0) - 3.2e-6).abs() < 1e-9);
    }
}
