//! Head training on a [`FeatureBuffer`] (candle, CPU).
//!
//! Loss per sample, ACE-style with depth supervision on top:
//!
//! - reprojection: the predicted world point projected into the sample's camera, error e in
//!   input pixels, robustly clamped `tau tanh(e / tau)`; tau anneals from `reproj_max_px` to
//!   `reproj_min_px` as `sqrt(1 - progress)` (ACE's schedule): first all cells pull, later
//!   only those already close. A prediction behind the camera (z < 0.1 m) or more than
//!   `reproj_valid_px` off instead pulls towards the pseudo target (the ray at 10 m);
//! - depth: where the sample has a metric target, `depth_weight_px_per_m` times the
//!   Euclidean distance to it (metres) — the 3DGS-rendered or sensor depth Ress et al.'s SCR lacked.
//!
//! AdamW with a one-cycle learning rate (linear warm-up over the first 10 %, cosine decay).

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use plumb_geometry::OptionError;
use plumb_geometry::options::{Validated, count, in_range, positive};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::TrainError;
use crate::buffer::FeatureBuffer;
use crate::head::{CandleHead, HeadShape, TrainedHead};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainOptions {
    pub head: HeadShape,
    /// Optimiser steps.
    pub iterations: usize,
    /// Wall-time budget, seconds (0 = none): the schedule's progress is the larger of
    /// step / iterations and elapsed / budget, so a slow machine anneals fully in time
    /// (with fewer steps; results are then not bit-reproducible).
    pub max_seconds: f64,
    /// Samples per step.
    pub batch: usize,
    pub learning_rate_min: f64,
    pub learning_rate_max: f64,
    pub weight_decay: f64,
    /// Weight of the metric (depth) term: pixels of reprojection loss per metre of error.
    pub depth_weight_px_per_m: f64,
    /// Reprojection clamp tau: start and end, input pixels.
    pub reproj_max_px: f64,
    pub reproj_min_px: f64,
    /// Reprojection errors above this (or depth below 0.1 m) use the pseudo target instead.
    pub reproj_valid_px: f64,
    pub seed: u64,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            head: HeadShape::default(),
            iterations: 2000,
            max_seconds: 240.0,
            batch: 2048,
            learning_rate_min: 5e-4,
            learning_rate_max: 3e-3,
            weight_decay: 1e-4,
            depth_weight_px_per_m: 100.0,
            reproj_max_px: 50.0,
            reproj_min_px: 1.0,
            reproj_valid_px: 1000.0,
            seed: 0,
        }
    }
}

impl TrainOptions {
    /// Every value in range; keys relative to `[scr.train]`.
    pub fn validate(&self) -> Validated {
        self.head.validate().map_err(|e| e.under("head"))?;
        count("iterations", self.iterations, 1, 1_000_000)?;
        in_range("max_seconds", self.max_seconds, 0.0, 7.0 * 86_400.0)?;
        count("batch", self.batch, 1, 1_000_000)?;
        positive("learning_rate_min", self.learning_rate_min, 1.0)?;
        positive("learning_rate_max", self.learning_rate_max, 1.0)?;
        if self.learning_rate_min > self.learning_rate_max {
            return Err(OptionError::new(
                "learning_rate_min",
                self.learning_rate_min,
                format!("must be at most learning_rate_max ({})", self.learning_rate_max),
            ));
        }
        in_range("weight_decay", self.weight_decay, 0.0, 1.0)?;
        in_range("depth_weight_px_per_m", self.depth_weight_px_per_m, 0.0, 1e6)?;
        positive("reproj_max_px", self.reproj_max_px, 1e4)?;
        positive("reproj_min_px", self.reproj_min_px, 1e4)?;
        if self.reproj_min_px > self.reproj_max_px {
            return Err(OptionError::new("reproj_min_px", self.reproj_min_px, format!("must be at most reproj_max_px ({})", self.reproj_max_px)));
        }
        positive("reproj_valid_px", self.reproj_valid_px, 1e6)
    }

    /// [`Self::validate`] as a training error.
    pub fn check(&self) -> Result<(), TrainError> {
        self.validate().map_err(|e| TrainError::BadOptions(format!("training options out of range: {e}")))
    }
}

/// What training did and how well the head fits its buffer.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainStats {
    pub samples: usize,
    pub samples_with_depth: usize,
    pub images: usize,
    pub iterations: usize,
    pub seconds: f64,
    /// Mean loss of the first and last 5 % of steps.
    pub loss_start: f64,
    pub loss_end: f64,
    /// On (up to 20 000) buffer samples with depth: median distance to the target, metres,
    /// and the fraction within 5 / 10 cm.
    pub median_error_m: f64,
    pub within_5cm: f64,
    pub within_10cm: f64,
    /// On (up to 20 000) buffer samples: fraction reprojecting within 10 px.
    pub reproj_within_10px: f64,
}

struct Columns {
    x: Tensor,
    target: Tensor,
    has_target: Tensor,
    ray: Tensor,
    rotation: Tensor,
    translation: Tensor,
    focal: Tensor,
    pseudo: Tensor,
}

fn flat<const N: usize>(v: &[[f32; N]]) -> Vec<f32> {
    v.iter().flat_map(|a| a.iter().copied()).collect()
}

/// Per-channel mean and standard deviation of the features.
fn moments(buf: &FeatureBuffer) -> (Vec<f32>, Vec<f32>) {
    let (n, d) = (buf.len(), buf.dim);
    let (mut s, mut s2) = (vec![0.0f64; d], vec![0.0f64; d]);
    for row in buf.features.chunks_exact(d) {
        for (c, &v) in row.iter().enumerate() {
            s[c] += v as f64;
            s2[c] += (v as f64) * (v as f64);
        }
    }
    let nf = n.max(1) as f64;
    let mean: Vec<f32> = s.iter().map(|v| (v / nf) as f32).collect();
    let std = s2.iter().zip(&s).map(|(q, m)| ((q / nf - (m / nf).powi(2)).max(0.0).sqrt().max(1e-4)) as f32).collect();
    (mean, std)
}

/// The region code of every buffer sample (see [`crate::regions`]): the head then takes
/// `count` one-hot channels after the encoder features.
#[derive(Debug, Clone, Copy)]
pub struct SampleRegions<'a> {
    pub of_sample: &'a [u16],
    pub count: usize,
}

impl SampleRegions<'_> {
    fn check(&self, n: usize) -> Result<(), TrainError> {
        if self.of_sample.len() != n || self.count == 0 || self.of_sample.iter().any(|r| *r as usize >= self.count) {
            return Err(TrainError::BadInput(format!("region codes: {} for {n} samples, each below {} expected", self.of_sample.len(), self.count)));
        }
        Ok(())
    }
}

/// Head input of sample `i`: standardised features, then the one-hot region code.
fn input_row(buf: &FeatureBuffer, i: usize, mean: &[f32], std: &[f32], regions: Option<SampleRegions>, out: &mut Vec<f32>) {
    let d = buf.dim;
    out.extend(buf.features[i * d..(i + 1) * d].iter().enumerate().map(|(c, v)| (v - mean[c]) / std[c]));
    if let Some(r) = regions {
        out.extend((0..r.count).map(|k| if k == r.of_sample[i] as usize { 1.0 } else { 0.0 }));
    }
}

/// Trains a head on `buf`; the head predicts `(world - centre) / scale`. With `regions` it
/// also takes each sample's region code. `progress` gets (step, loss) every 25 steps.
pub fn train(
    buf: &FeatureBuffer,
    centre: [f32; 3],
    scale: f32,
    opts: &TrainOptions,
    regions: Option<SampleRegions>,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<(TrainedHead, TrainStats), TrainError> {
    opts.check()?;
    let n = buf.len();
    if n < 16 {
        return Err(TrainError::BadInput(format!("{n} training samples; at least 16 are needed")));
    }
    if buf.features.iter().any(|v| !v.is_finite()) {
        return Err(TrainError::BadInput("the feature buffer holds non-finite values".into()));
    }
    if let Some(r) = regions {
        r.check(n)?;
    }
    let t0 = Instant::now();
    let dev = Device::Cpu;
    let (mut mean, mut std) = moments(buf);
    let mut xs = Vec::with_capacity(n * (buf.dim + regions.map_or(0, |r| r.count)));
    for i in 0..n {
        input_row(buf, i, &mean, &std, regions, &mut xs);
    }
    // The code channels are not standardised: zero shift, unit scale when folded on export.
    let codes = regions.map_or(0, |r| r.count);
    mean.extend(std::iter::repeat_n(0.0, codes));
    std.extend(std::iter::repeat_n(1.0, codes));
    let d = buf.dim + codes;
    let has: Vec<f32> = buf.target.iter().map(|t| if t[0].is_finite() { 1.0 } else { 0.0 }).collect();
    let targets: Vec<f32> = buf.target.iter().flat_map(|t| if t[0].is_finite() { *t } else { [0.0; 3] }).collect();
    let cols = Columns {
        x: Tensor::from_vec(xs, (n, d), &dev)?,
        target: Tensor::from_vec(targets, (n, 3), &dev)?,
        has_target: Tensor::from_vec(has, (n, 1), &dev)?,
        ray: Tensor::from_vec(flat(&buf.ray), (n, 2), &dev)?,
        rotation: Tensor::from_vec(flat(&buf.rotation), (n, 9), &dev)?,
        translation: Tensor::from_vec(flat(&buf.translation), (n, 3), &dev)?,
        focal: Tensor::from_vec(buf.focal_px.clone(), (n, 1), &dev)?,
        pseudo: Tensor::from_vec(flat(&buf.pseudo), (n, 3), &dev)?,
    };
    let centre_t = Tensor::from_vec(centre.to_vec(), (1, 3), &dev)?;
    let head = CandleHead::new(d, opts.head, opts.seed, &dev)?;
    let mut opt = AdamW::new(head.vars(), ParamsAdamW { lr: opts.learning_rate_min, weight_decay: opts.weight_decay, ..Default::default() })?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.seed ^ 0x7a11);
    let batch = opts.batch.min(n);
    let mut losses = Vec::with_capacity(opts.iterations);
    let mut step = 0;
    loop {
        let by_time = if opts.max_seconds > 0.0 { t0.elapsed().as_secs_f64() / opts.max_seconds } else { 0.0 };
        let progress_f = (step as f64 / opts.iterations as f64).max(by_time);
        if progress_f >= 1.0 {
            break;
        }
        let warm = 0.1;
        let phase = if progress_f < warm { progress_f / warm } else { 0.5 * (1.0 + (std::f64::consts::PI * (progress_f - warm) / (1.0 - warm)).cos()) };
        opt.set_learning_rate(opts.learning_rate_min + (opts.learning_rate_max - opts.learning_rate_min) * phase);
        let tau = opts.reproj_min_px + (opts.reproj_max_px - opts.reproj_min_px) * (1.0 - progress_f).sqrt();
        let idx: Vec<u32> = (0..batch).map(|_| rng.random_range(0..n as u32)).collect();
        let idx = Tensor::from_vec(idx, batch, &dev)?;
        let loss = batch_loss(&head, &cols, &idx, &centre_t, scale as f64, tau, opts)?;
        opt.backward_step(&loss)?;
        let l = loss.to_scalar::<f32>()? as f64;
        if !l.is_finite() {
            return Err(TrainError::Diverged { step, loss: l });
        }
        losses.push(l);
        if step % 25 == 0 || step + 1 == opts.iterations {
            progress(step, l);
        }
        step += 1;
    }
    let k = (losses.len() / 20).max(1);
    let trained = head.export(&mean, &std)?;
    let mut stats = TrainStats {
        samples: n,
        samples_with_depth: buf.with_target(),
        images: buf.images,
        iterations: step,
        seconds: t0.elapsed().as_secs_f64(),
        loss_start: losses[..k].iter().sum::<f64>() / k as f64,
        loss_end: losses[losses.len() - k..].iter().sum::<f64>() / k as f64,
        ..Default::default()
    };
    evaluate(&trained, buf, regions, centre, scale, &mut stats);
    Ok((trained, stats))
}

fn batch_loss(head: &CandleHead, c: &Columns, idx: &Tensor, centre: &Tensor, scale: f64, tau: f64, o: &TrainOptions) -> Result<Tensor, TrainError> {
    let pick = |t: &Tensor| t.index_select(idx, 0);
    let (x, target, has, ray, rot, tr, focal, pseudo) =
        (pick(&c.x)?, pick(&c.target)?, pick(&c.has_target)?, pick(&c.ray)?, pick(&c.rotation)?, pick(&c.translation)?, pick(&c.focal)?, pick(&c.pseudo)?);
    let world = (head.forward(&x)? * scale)?.broadcast_add(centre)?;
    let cam = |r: usize| -> Result<Tensor, TrainError> { Ok(((rot.narrow(1, 3 * r, 3)? * &world)?.sum_keepdim(1)? + tr.narrow(1, r, 1)?)?) };
    let (xc, yc, zc) = (cam(0)?, cam(1)?, cam(2)?);
    let z_ok = zc.ge(0.1)?.to_dtype(DType::F32)?;
    let zs = zc.clamp(0.1f32, 1e6f32)?;
    let du = ((xc / &zs)? - ray.narrow(1, 0, 1)?)?;
    let dv = ((yc / &zs)? - ray.narrow(1, 1, 1)?)?;
    let err = ((du.sqr()? + dv.sqr()?)? + 1e-12)?.sqrt()?.mul(&focal)?;
    let valid = (z_ok * err.lt(o.reproj_valid_px)?.to_dtype(DType::F32)?)?;
    let reproj = ((err / tau)?.tanh()? * tau)?;
    let dist = |a: &Tensor| -> Result<Tensor, TrainError> { Ok(((&world - a)?.sqr()?.sum_keepdim(1)? + 1e-12)?.sqrt()?) };
    let to_pseudo = dist(&pseudo)?;
    let to_target = dist(&target)?;
    let invalid = (1.0 - &valid)?;
    let per = ((valid * reproj)? + (invalid * to_pseudo)?)?;
    let per = (per + ((has * to_target)? * o.depth_weight_px_per_m)?)?;
    Ok(per.mean_all()?)
}

/// Region experts (ESAC's route to large sites): one head per region, each trained on the
/// cells of its region's cameras only, so look-alike places in different regions never share
/// a head and each head spends its capacity on one part of the site. Every expert runs
/// `iterations` steps at 1/K of the batch (at least 64) within 1/K of the time budget: the
/// samples of one plain head in all. A region with fewer than 16 cells gets an expert
/// trained on the whole buffer. `progress` gets (step over all experts, loss).
pub fn train_experts(
    buf: &FeatureBuffer,
    centre: [f32; 3],
    scale: f32,
    opts: &TrainOptions,
    regions: SampleRegions,
    progress: &mut dyn FnMut(usize, f64),
) -> Result<(Vec<TrainedHead>, TrainStats), TrainError> {
    opts.check()?;
    regions.check(buf.len())?;
    let t0 = Instant::now();
    let k = regions.count;
    let expert_opts = TrainOptions { batch: (opts.batch / k).max(64).min(opts.batch), max_seconds: opts.max_seconds / k as f64, ..*opts };
    let mut experts = Vec::with_capacity(k);
    let mut stats = TrainStats { samples: buf.len(), samples_with_depth: buf.with_target(), images: buf.images, ..Default::default() };
    for e in 0..k {
        let rows: Vec<usize> = (0..buf.len()).filter(|&i| regions.of_sample[i] as usize == e).collect();
        let own = if rows.len() >= 16 { buf.subset(&rows) } else { buf.subset(&(0..buf.len()).collect::<Vec<_>>()) };
        let o = TrainOptions { seed: opts.seed.wrapping_add(e as u64), ..expert_opts };
        let offset = e * opts.iterations;
        let (head, s) = train(&own, centre, scale, &o, None, &mut |step, loss| progress(offset + step, loss))?;
        stats.iterations += s.iterations;
        stats.loss_start += s.loss_start / k as f64;
        stats.loss_end += s.loss_end / k as f64;
        experts.push(head);
    }
    stats.seconds = t0.elapsed().as_secs_f64();
    evaluate_with(buf, None, centre, scale, &mut stats, |i| &experts[regions.of_sample[i] as usize]);
    Ok((experts, stats))
}

/// Fit of the exported head on (up to 20 000) samples of `buf` (its own f64 forward pass):
/// the training buffer, or a held-out one.
pub fn evaluate(head: &TrainedHead, buf: &FeatureBuffer, regions: Option<SampleRegions>, centre: [f32; 3], scale: f32, stats: &mut TrainStats) {
    evaluate_with(buf, regions, centre, scale, stats, |_| head);
}

/// Fit of region experts: each sample goes to the expert of `regions` (its camera's region).
pub fn evaluate_experts(experts: &[TrainedHead], buf: &FeatureBuffer, regions: SampleRegions, centre: [f32; 3], scale: f32, stats: &mut TrainStats) {
    evaluate_with(buf, None, centre, scale, stats, |i| &experts[regions.of_sample[i] as usize]);
}

/// [`evaluate`] with the head of each sample chosen by `head_of`; `regions` (one-hot code
/// channels) only for a region-coded head.
fn evaluate_with<'h>(
    buf: &FeatureBuffer,
    regions: Option<SampleRegions>,
    centre: [f32; 3],
    scale: f32,
    stats: &mut TrainStats,
    head_of: impl Fn(usize) -> &'h TrainedHead,
) {
    let n = buf.len();
    let step = (n / 20_000).max(1);
    let (mut errs, mut reproj_ok, mut count) = (Vec::new(), 0usize, 0usize);
    let raw = vec![0.0f32; buf.dim];
    let unit = vec![1.0f32; buf.dim];
    let mut row = Vec::new();
    for i in (0..n).step_by(step) {
        row.clear();
        input_row(buf, i, &raw, &unit, regions, &mut row);
        let o = head_of(i).forward(&row);
        let w: [f32; 3] = std::array::from_fn(|k| centre[k] + scale * o[k]);
        let t = buf.target[i];
        if t[0].is_finite() {
            errs.push(((w[0] - t[0]).powi(2) + (w[1] - t[1]).powi(2) + (w[2] - t[2]).powi(2)).sqrt() as f64);
        }
        let (r, tr) = (&buf.rotation[i], &buf.translation[i]);
        let p: [f32; 3] = std::array::from_fn(|k| r[3 * k] * w[0] + r[3 * k + 1] * w[1] + r[3 * k + 2] * w[2] + tr[k]);
        if p[2] > 0.1 {
            let e = buf.focal_px[i] * ((p[0] / p[2] - buf.ray[i][0]).powi(2) + (p[1] / p[2] - buf.ray[i][1]).powi(2)).sqrt();
            reproj_ok += (e < 10.0) as usize;
        }
        count += 1;
    }
    if !errs.is_empty() {
        errs.sort_by(f64::total_cmp);
        stats.median_error_m = errs[errs.len() / 2];
        stats.within_5cm = errs.iter().filter(|e| **e < 0.05).count() as f64 / errs.len() as f64;
        stats.within_10cm = errs.iter().filter(|e| **e < 0.10).count() as f64 / errs.len() as f64;
    }
    stats.reproj_within_10px = reproj_ok as f64 / count.max(1) as f64;
}
