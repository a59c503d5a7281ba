//! Adaptive density control with a hard cap (3DGS's clone / split / prune): every `interval`
//! steps in [start, stop), Gaussians whose mean screen-space gradient exceeds the threshold are
//! cloned (small: max scale <= percent_dense x extent) or split in two (large, scale / 1.6,
//! positions sampled from the Gaussian); nearly transparent ones are pruned. When the
//! candidates would exceed `max_gaussians`, only the ones with the largest gradients are
//! densified, so the count never passes the cap.

use plumb_gaussians::{Gaussians, logit, sigmoid};
use rand::Rng;
use rand_distr_free::normal;
use serde::{Deserialize, Serialize};

use crate::adam::Adam;
use crate::backward::Grads;

/// Settings of densification (defaults: 3DGS's, with a cap).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DensifyOptions {
    pub enabled: bool,
    pub start: usize,
    pub stop: usize,
    pub interval: usize,
    /// Mean |dL/d(screen mean)| (normalised device units) above which a Gaussian is densified.
    pub grad_threshold: f32,
    /// Clone below, split above this fraction of the scene extent (largest scale).
    pub percent_dense: f32,
    /// Hard cap on the Gaussian count.
    pub max_gaussians: usize,
    pub min_opacity: f32,
    /// Opacities are reset to at most 0.01 every this many steps (0: never).
    pub opacity_reset_interval: usize,
}

impl Default for DensifyOptions {
    fn default() -> Self {
        Self {
            enabled: true,
            start: 500,
            stop: 15_000,
            interval: 100,
            grad_threshold: 2e-4,
            percent_dense: 0.01,
            max_gaussians: 300_000,
            min_opacity: 0.005,
            opacity_reset_interval: 3000,
        }
    }
}

/// Per-Gaussian gradient statistics between densification steps.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DensifyStats {
    pub accum: Vec<f32>,
    pub count: Vec<u32>,
}

impl DensifyStats {
    pub fn new(n: usize) -> Self {
        Self { accum: vec![0.0; n], count: vec![0; n] }
    }

    pub fn add(&mut self, d: &Grads) {
        for i in 0..self.accum.len() {
            if d.visible[i] {
                self.accum[i] += d.mean2d_norm[i];
                self.count[i] += 1;
            }
        }
    }
}

/// What one densification step did.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct DensifyReport {
    pub cloned: usize,
    pub split: usize,
    pub pruned: usize,
    /// Candidates left out because of the cap.
    pub capped: usize,
}

fn zero_rows_from(g: &mut Gaussians, from: usize) {
    let k = g.coeffs();
    g.positions[from..].fill([0.0; 3]);
    g.rotations[from..].fill([0.0; 4]);
    g.log_scales[from..].fill([0.0; 3]);
    g.opacity_logits[from..].fill(0.0);
    g.sh[from * k..].fill([0.0; 3]);
}

/// Clone, split and prune; the optimiser's moments follow (new rows start at zero).
pub fn densify_and_prune(g: &mut Gaussians, adam: &mut Adam, stats: &DensifyStats, extent: f32, opts: &DensifyOptions, rng: &mut impl Rng) -> DensifyReport {
    let n = g.len();
    let pruned: Vec<bool> = (0..n).map(|i| sigmoid(g.opacity_logits[i]) < opts.min_opacity).collect();
    let n_pruned = pruned.iter().filter(|p| **p).count();
    let mut cand: Vec<(f32, usize)> = (0..n)
        .filter(|&i| !pruned[i] && stats.count[i] > 0)
        .map(|i| (stats.accum[i] / stats.count[i] as f32, i))
        .filter(|(avg, _)| *avg >= opts.grad_threshold)
        .collect();
    cand.sort_by(|a, b| b.0.total_cmp(&a.0));
    let budget = opts.max_gaussians.saturating_sub(n - n_pruned);
    let capped = cand.len().saturating_sub(budget);
    cand.truncate(budget);

    let big = |i: usize| g.log_scales[i].iter().copied().fold(f32::MIN, f32::max).exp() > opts.percent_dense * extent;
    let mut split = vec![false; n];
    let (mut clones, mut splits) = (Vec::new(), Vec::new());
    for &(_, i) in &cand {
        if big(i) {
            split[i] = true;
            splits.push(i);
        } else {
            clones.push(i);
        }
    }
    let kept: Vec<usize> = (0..n).filter(|&i| !pruned[i] && !split[i]).collect();
    let mut idx = kept.clone();
    idx.extend(&clones);
    let first_split = idx.len();
    idx.extend(splits.iter().flat_map(|&i| [i, i]));

    let mut out = g.gather(&idx);
    for r in first_split..idx.len() {
        let s = out.log_scales[r].map(f32::exp);
        let [w, a, b, c] = out.rotations[r];
        let rot = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, a, b, c));
        let local = nalgebra::Vector3::new(s[0] * normal(rng), s[1] * normal(rng), s[2] * normal(rng));
        let off = rot * local;
        for a in 0..3 {
            out.positions[r][a] += off[a];
        }
        out.log_scales[r] = s.map(|v| (v / 1.6).ln());
    }
    let mut m = adam.m.gather(&idx);
    let mut v = adam.v.gather(&idx);
    zero_rows_from(&mut m, kept.len());
    zero_rows_from(&mut v, kept.len());
    *g = out;
    adam.m = m;
    adam.v = v;
    DensifyReport { cloned: clones.len(), split: splits.len(), pruned: n_pruned, capped }
}

/// Caps every opacity at 0.01 (3DGS's periodic reset) and clears its moments.
pub fn reset_opacity(g: &mut Gaussians, adam: &mut Adam) {
    let cap = logit(0.01);
    g.opacity_logits.iter_mut().for_each(|o| *o = o.min(cap));
    adam.m.opacity_logits.fill(0.0);
    adam.v.opacity_logits.fill(0.0);
}

/// A standard normal sample (Box-Muller), without another dependency.
mod rand_distr_free {
    use rand::Rng;
    pub fn normal(rng: &mut impl Rng) -> f32 {
        let u1: f32 = rng.random_range(f32::EPSILON..1.0);
        let u2: f32 = rng.random_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plumb_gaussians::Gaussian;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// One transparent Gaussian is pruned, a small one with a large gradient cloned, a large one
    /// split (scale / 1.6), a quiet one kept; with a cap of 4, only the stronger candidate of
    /// two is densified. Moments of new rows are zero.
    #[test]
    fn clone_split_prune_and_cap() {
        let mut g = Gaussians::new(0).unwrap();
        let mk = |x: f32, ls: f32, op: f32| Gaussian { position: [x, 0.0, 0.0], rotation: [1.0, 0.0, 0.0, 0.0], log_scale: [ls; 3], opacity_logit: logit(op) };
        g.push(mk(0.0, -6.0, 0.001), &[[0.0; 3]]); // pruned
        g.push(mk(1.0, -6.0, 0.5), &[[0.1; 3]]); // small, strong: clone
        g.push(mk(2.0, -1.0, 0.5), &[[0.2; 3]]); // large, stronger: split
        g.push(mk(3.0, -6.0, 0.5), &[[0.3; 3]]); // quiet
        let mut adam = Adam::new(&g);
        adam.m.positions.fill([1.0; 3]);
        let stats = DensifyStats { accum: vec![1.0, 3e-4, 5e-4, 1e-5], count: vec![1; 4] };
        let opts = DensifyOptions::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut g1 = g.clone();
        let mut a1 = adam.clone();
        let r = densify_and_prune(&mut g1, &mut a1, &stats, 1.0, &opts, &mut rng);
        assert_eq!(r, DensifyReport { cloned: 1, split: 1, pruned: 1, capped: 0 });
        assert_eq!(g1.len(), 5);
        assert_eq!(g1.sh.len(), 5);
        assert_eq!(g1.positions[0][0], 1.0);
        assert_eq!(g1.positions[2], [1.0, 0.0, 0.0]); // the clone
        assert!((g1.log_scales[3][0] - (-1.0 - 1.6f32.ln())).abs() < 1e-6);
        assert!(a1.m.positions[..2].iter().all(|p| *p == [1.0; 3]) && a1.m.positions[2..].iter().all(|p| *p == [0.0; 3]));
        // Cap 4: three remain after pruning, budget 1: only the split (the larger gradient).
        let capped = DensifyOptions { max_gaussians: 4, ..opts };
        let r = densify_and_prune(&mut g.clone(), &mut adam.clone(), &stats, 1.0, &capped, &mut rng);
        assert_eq!(r, DensifyReport { cloned: 0, split: 1, pruned: 1, capped: 1 });
    }
}
