//! LO-RANSAC, generic over an [`Estimator`], with MSAC scoring and an adaptive stopping rule.
//!
//! Per iteration: draw a minimal sample, generate the models it gives, score each (MSAC:
//! Σ min(e², τ²), lower is better; scoring stops early once a model cannot win). A minimal
//! model that beats every earlier minimal model (lower cost, or more inliers) is locally
//! optimised ([`Estimator::refine`], e.g. a non-linear refit on its inliers), and the refit is
//! kept if it beats the best so far. Adaptive mode stops once
//! `k >= log(1 - p) / log(1 - P(all-inlier sample))` iterations have run, with the exact
//! without-replacement probability from the best inlier count, clamped to [min, max]. Fixed
//! mode runs exactly `fixed_iterations` samples, for a known worst-case cost. The runner owns
//! its buffers: after the first run nothing allocates.

use serde::{Deserialize, Serialize};

use crate::options::{OptionError, Validated, count, open_unit};

/// Quality of one model on the data: MSAC cost (lower is better) and inlier count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    pub cost: f64,
    pub inliers: usize,
}

impl Score {
    pub const WORST: Self = Self { cost: f64::INFINITY, inliers: 0 };
}

/// A problem RANSAC can solve.
pub trait Estimator {
    type Model: Copy;
    /// Data points per minimal sample.
    const SAMPLE_SIZE: usize;
    /// Most models one minimal sample can give.
    const MAX_MODELS: usize;

    /// Number of data points.
    fn num_data(&self) -> usize;
    /// Pushes the models of the minimal sample `sample` (indices into the data) to `models`.
    fn generate(&mut self, sample: &[usize], models: &mut Vec<Self::Model>);
    /// MSAC score of `model`. May stop early and return any cost above `bound` once the
    /// partial sum exceeds it (the model cannot win then).
    fn score(&self, model: &Self::Model, bound: f64) -> Score;
    /// Local optimisation of a promising model; `None` if it has nothing better to offer.
    fn refine(&mut self, model: &Self::Model) -> Option<Self::Model>;
    /// How far past the best cost a model is still scored in full (so that one with more
    /// inliers is recognised): about the MSAC cost of two outliers. 0 disables that check.
    fn score_slack(&self) -> f64 {
        0.0
    }
}

/// How long to sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RansacMode {
    /// Stop when the adaptive bound is reached (between min and max iterations).
    Adaptive,
    /// Exactly `fixed_iterations` samples and at most `max_local_optimizations` refits:
    /// the runtime's fixed-cost mode.
    Fixed,
    /// Exactly `fixed_iterations` samples that gave a model, drawing at most `max_iterations`
    /// samples: fixed cost for estimators that reject samples in [`Estimator::generate`]
    /// (SCR's fourth-cell check, as DSAC* scores a fixed number of hypotheses).
    FixedModels,
}

/// Sampling and stopping options.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RansacOptions {
    pub mode: RansacMode,
    pub min_iterations: usize,
    pub max_iterations: usize,
    /// Probability of having drawn at least one all-inlier sample when stopping. Set high
    /// (1 - 1e-8, about twice the draws of 0.9999): with few inliers many all-inlier triples
    /// are too ill-conditioned to verify, so the textbook bound is optimistic.
    pub success_prob: f64,
    /// Number of samples in fixed mode.
    pub fixed_iterations: usize,
    /// Run local optimisation on each new best model.
    pub local_optimization: bool,
    /// Upper bound on local optimisations per run (keeps fixed mode's cost bounded).
    pub max_local_optimizations: usize,
    /// Seed of the sampler; equal seeds give equal results.
    pub seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self {
            mode: RansacMode::Adaptive,
            min_iterations: 50,
            max_iterations: 100_000,
            success_prob: 0.999_999_99,
            fixed_iterations: 300,
            local_optimization: true,
            max_local_optimizations: 50,
            seed: 0x005e_ed0f_91ab,
        }
    }
}

/// Most iterations (and local optimisations) a run may be given: about ten seconds of P3P and
/// scoring at a thousand correspondences, so no setting can spin for minutes per problem.
pub const MAX_ITERATIONS: usize = 1_000_000;

impl RansacOptions {
    /// Every value within what it can mean (key names relative to this struct).
    pub fn validate(&self) -> Validated {
        count("max_iterations", self.max_iterations, 1, MAX_ITERATIONS)?;
        count("min_iterations", self.min_iterations, 0, self.max_iterations)
            .map_err(|e| OptionError { allowed: format!("must be 0..=max_iterations ({})", self.max_iterations), ..e })?;
        open_unit("success_prob", self.success_prob)?;
        count("fixed_iterations", self.fixed_iterations, 1, MAX_ITERATIONS)?;
        count("max_local_optimizations", self.max_local_optimizations, 0, MAX_ITERATIONS)?;
        Ok(())
    }
}

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RansacStats {
    /// Minimal samples drawn.
    pub iterations: usize,
    /// Of them, those that gave at least one model.
    pub productive_samples: usize,
    pub models_scored: usize,
    pub local_optimizations: usize,
    /// Inliers of the best model.
    pub inliers: usize,
    /// MSAC cost of the best model.
    pub cost: f64,
}

/// Iterations needed to see an all-inlier sample of size `s` with probability `p`, given
/// `inliers` of `n` data points. The chance of one all-inlier draw is the exact
/// without-replacement product Π_j (k - j) / (n - j): for few inliers it is well below the
/// textbook w^s (5 of 50, s = 3: 5.1e-4, not 1e-3), which would stop too early.
pub fn required_iterations(inliers: usize, n: usize, s: usize, p: f64) -> f64 {
    if inliers >= n {
        return 0.0;
    }
    let all_inliers: f64 = (0..s).map(|j| inliers.saturating_sub(j) as f64 / (n - j).max(1) as f64).product();
    if all_inliers <= 0.0 {
        return f64::INFINITY;
    }
    let denom = (-all_inliers).ln_1p();
    if denom >= 0.0 {
        return f64::INFINITY;
    }
    ((1.0 - p).max(1e-300).ln() / denom).max(0.0)
}

/// Small, fast deterministic generator for sampling (SplitMix64).
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in 0..n (multiply-shift; the bias is below 2^-32 for n < 2^32).
    #[inline]
    pub fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 32) * n as u64) >> 32) as usize
    }
}

/// Reusable LO-RANSAC runner: holds the sample and model buffers for models of type `M`
/// (they grow on the first run only).
pub struct Ransac<M> {
    sample: Vec<usize>,
    models: Vec<M>,
}

impl<M: Copy> Default for Ransac<M> {
    fn default() -> Self {
        Self::new()
    }
}

impl<M: Copy> Ransac<M> {
    pub fn new() -> Self {
        Self { sample: Vec::new(), models: Vec::new() }
    }

    /// Runners with buffers sized for `E`, so that not even the first run allocates.
    pub fn for_estimator<E: Estimator<Model = M>>() -> Self {
        Self { sample: Vec::with_capacity(E::SAMPLE_SIZE), models: Vec::with_capacity(E::MAX_MODELS) }
    }

    /// Runs LO-RANSAC. `None` (with stats) when there is too little data or no sample gave a
    /// model.
    pub fn run<E: Estimator<Model = M>>(&mut self, est: &mut E, opts: &RansacOptions) -> (Option<M>, RansacStats) {
        self.sample.clear();
        self.models.clear();
        self.sample.reserve(E::SAMPLE_SIZE);
        self.models.reserve(E::MAX_MODELS);
        let mut stats = RansacStats { cost: f64::INFINITY, ..Default::default() };
        let n = est.num_data();
        let s = E::SAMPLE_SIZE;
        if n < s || s == 0 {
            return (None, stats);
        }
        let mut rng = SplitMix64::new(opts.seed);
        let (min_iter, max_iter) = match opts.mode {
            RansacMode::Adaptive => (opts.min_iterations.min(opts.max_iterations), opts.max_iterations),
            RansacMode::Fixed => (opts.fixed_iterations, opts.fixed_iterations),
            RansacMode::FixedModels => (opts.max_iterations, opts.max_iterations),
        };
        let productive_budget = if opts.mode == RansacMode::FixedModels { opts.fixed_iterations } else { usize::MAX };
        let mut needed = max_iter;
        let mut best: Option<M> = None;
        let mut best_score = Score::WORST;
        // Minimal-sample models are compared with each other, not with refined ones: a raw
        // model that beats every earlier raw model is refined even when an earlier refit
        // scores better than it, since its refit may be better still (few, noisy inliers).
        let mut best_raw_cost = f64::INFINITY;
        // ... or when it has more inliers than any earlier raw model: MSAC alone prefers a
        // perfectly fitted wrong triple over a noisy true one whose verifying inliers sit near
        // the threshold. Scoring runs `slack` past the bound to see such models in full.
        let mut best_raw_inliers = 0;
        let slack = est.score_slack();

        while stats.iterations < needed.max(min_iter).min(max_iter) && stats.productive_samples < productive_budget {
            stats.iterations += 1;
            self.draw_sample(&mut rng, n, s);
            self.models.clear();
            est.generate(&self.sample, &mut self.models);
            stats.productive_samples += usize::from(!self.models.is_empty());
            let mut candidate: Option<(M, Score)> = None;
            for k in 0..self.models.len() {
                let m = self.models[k];
                stats.models_scored += 1;
                let bound = best_raw_cost.max(best_score.cost) + slack;
                let sc = est.score(&m, bound);
                let better_raw = sc.cost < best_raw_cost;
                let more_inliers = sc.cost <= bound && sc.inliers > best_raw_inliers;
                // ... and only if it could still compete with the best refit (saves refits of
                // raw models that merely beat other raw models).
                let promising = sc.cost < best_score.cost || sc.inliers >= best_score.inliers;
                if (better_raw || more_inliers) && promising {
                    best_raw_cost = best_raw_cost.min(sc.cost);
                    best_raw_inliers = best_raw_inliers.max(sc.inliers);
                    candidate = Some((m, sc));
                }
                if sc.cost < best_score.cost {
                    best_score = sc;
                    best = Some(m);
                }
            }
            let Some((raw, _)) = candidate else { continue };
            if opts.local_optimization && stats.local_optimizations < opts.max_local_optimizations {
                stats.local_optimizations += 1;
                if let Some(refined) = est.refine(&raw) {
                    let sc = est.score(&refined, best_score.cost);
                    if sc.cost < best_score.cost {
                        best_score = sc;
                        best = Some(refined);
                    }
                }
            }
            if opts.mode == RansacMode::Adaptive {
                let k = required_iterations(best_score.inliers, n, s, opts.success_prob);
                needed = if k.is_finite() { (k.ceil() as usize).min(max_iter) } else { max_iter };
            }
        }
        stats.inliers = best_score.inliers;
        stats.cost = best_score.cost;
        (best, stats)
    }

    /// `s` distinct indices in 0..n (rejection of repeats; s is tiny).
    fn draw_sample(&mut self, rng: &mut SplitMix64, n: usize, s: usize) {
        self.sample.clear();
        while self.sample.len() < s {
            let i = rng.below(n);
            if !self.sample.contains(&i) {
                self.sample.push(i);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 1D location with outliers: the model is a value, a sample is one point.
    struct Mean {
        data: Vec<f64>,
        threshold: f64,
        refits: usize,
    }

    impl Estimator for Mean {
        type Model = f64;
        const SAMPLE_SIZE: usize = 1;
        const MAX_MODELS: usize = 1;
        fn num_data(&self) -> usize {
            self.data.len()
        }
        fn generate(&mut self, sample: &[usize], models: &mut Vec<f64>) {
            models.push(self.data[sample[0]]);
        }
        fn score(&self, m: &f64, _bound: f64) -> Score {
            let t2 = self.threshold * self.threshold;
            let mut sc = Score { cost: 0.0, inliers: 0 };
            for x in &self.data {
                let e = (x - m) * (x - m);
                if e < t2 {
                    sc.inliers += 1;
                }
                sc.cost += e.min(t2);
            }
            sc
        }
        fn refine(&mut self, m: &f64) -> Option<f64> {
            self.refits += 1;
            let t = self.threshold;
            let (sum, cnt) = self.data.iter().filter(|x| (*x - m).abs() < t).fold((0.0, 0), |(s, c), x| (s + x, c + 1));
            (cnt > 0).then(|| sum / cnt as f64)
        }
    }

    fn problem(inlier_ratio: f64, n: usize) -> Mean {
        let mut rng = SplitMix64::new(3);
        let data = (0..n)
            .map(|i| {
                let u = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
                if (i as f64) < inlier_ratio * n as f64 { 5.0 + (u - 0.5) * 0.1 } else { 100.0 + u * 1000.0 }
            })
            .collect();
        Mean { data, threshold: 0.2, refits: 0 }
    }

    #[test]
    fn adaptive_stopping_follows_the_bound() {
        let opts = RansacOptions { min_iterations: 1, ..Default::default() };
        for ratio in [0.3, 0.5, 0.8] {
            let mut est = problem(ratio, 400);
            let (model, stats) = Ransac::new().run(&mut est, &opts);
            assert!((model.unwrap() - 5.0).abs() < 0.02);
            // Once the true inlier set is found the run stops at the bound for its ratio.
            let bound = required_iterations(stats.inliers, 400, 1, opts.success_prob).ceil() as usize;
            assert!(stats.iterations <= bound.max(1) + 1, "ratio {ratio}: {} > {bound}", stats.iterations);
            assert!(stats.iterations >= bound, "stopped before the bound");
            assert_eq!(stats.inliers, (ratio * 400.0) as usize);
        }
        // The closed form: half inliers, s = 1, p = 0.9999 -> log(1e-4)/log(0.5) = 13.29.
        assert_eq!(required_iterations(200, 400, 1, 0.9999).ceil(), 14.0);
        // Without replacement: 5 of 50, s = 3 -> 1 - 60/117600 per draw -> 18048 draws.
        assert_eq!(required_iterations(5, 50, 3, 0.9999).ceil(), 18048.0);
        assert!(required_iterations(2, 50, 3, 0.99).is_infinite());
        assert_eq!(required_iterations(50, 50, 3, 0.99), 0.0);
    }

    #[test]
    fn min_and_max_iterations_bound_the_run() {
        let mut est = problem(0.9, 100);
        let opts = RansacOptions { min_iterations: 40, ..Default::default() };
        assert_eq!(Ransac::new().run(&mut est, &opts).1.iterations, 40);
        let mut hopeless = problem(0.0, 100);
        let opts = RansacOptions { min_iterations: 1, max_iterations: 77, ..Default::default() };
        assert_eq!(Ransac::new().run(&mut hopeless, &opts).1.iterations, 77);
    }

    #[test]
    fn fixed_mode_runs_exactly_its_budget() {
        let mut est = problem(0.9, 100);
        let opts = RansacOptions { mode: RansacMode::Fixed, fixed_iterations: 123, max_local_optimizations: 2, ..Default::default() };
        let (model, stats) = Ransac::new().run(&mut est, &opts);
        assert!(model.is_some());
        assert_eq!(stats.iterations, 123);
        assert!(stats.local_optimizations <= 2 && est.refits <= 2);
    }

    /// [`Mean`] that rejects samples far from the inliers, as SCR's fourth-cell check does.
    struct Picky(Mean);

    impl Estimator for Picky {
        type Model = f64;
        const SAMPLE_SIZE: usize = 1;
        const MAX_MODELS: usize = 1;
        fn num_data(&self) -> usize {
            self.0.num_data()
        }
        fn generate(&mut self, sample: &[usize], models: &mut Vec<f64>) {
            if self.0.data[sample[0]] < 50.0 {
                self.0.generate(sample, models);
            }
        }
        fn score(&self, m: &f64, bound: f64) -> Score {
            self.0.score(m, bound)
        }
        fn refine(&mut self, m: &f64) -> Option<f64> {
            self.0.refine(m)
        }
    }

    #[test]
    fn fixed_models_mode_counts_only_samples_that_gave_a_model() {
        let opts = RansacOptions { mode: RansacMode::FixedModels, fixed_iterations: 30, max_iterations: 1000, ..Default::default() };
        let (model, stats) = Ransac::new().run(&mut Picky(problem(0.3, 200)), &opts);
        assert!((model.unwrap() - 5.0).abs() < 0.1);
        assert_eq!(stats.productive_samples, 30);
        assert!(stats.iterations > 60, "about 100 draws give 30 inlier samples at 30 %: {stats:?}");
        // Too few usable samples: the draw cap ends the run.
        let (_, stats) = Ransac::new().run(&mut Picky(problem(0.01, 200)), &opts);
        assert_eq!(stats.iterations, 1000);
        assert!(stats.productive_samples < 30);
    }

    #[test]
    fn too_little_data_is_no_model() {
        let mut est = Mean { data: vec![], threshold: 1.0, refits: 0 };
        let (m, stats) = Ransac::new().run(&mut est, &RansacOptions::default());
        assert!(m.is_none() && stats.iterations == 0);
    }
}
