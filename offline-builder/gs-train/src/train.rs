//! The training loop: RGB-D initialisation, then per step one training view (a shuffled pass
//! over the views, as 3DGS): forward, colour (+ depth) loss, backward, Adam, densification;
//! SH degree raised every `sh_interval` steps; held-out views (every K-th frame) are never
//! trained on and are what PSNR is reported on.
//!
//! [`Trainer`] holds a run between steps, so a caller can save a [`Checkpoint`] and continue
//! from it later bit for bit; [`train`] is the loop from start to end.

use std::time::Instant;

use plumb_dataset::{Dataset, Frame};
use plumb_gaussians::{Gaussians, InitOptions};
use plumb_geometry::options::{Validated, count, in_range, positive};
use plumb_render::{RenderOptions, RenderOutput, psnr, psnr_colours};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::TrainError;
use crate::adam::{Adam, LearningRates};
use crate::backward::{Grads, backward};
use crate::checkpoint::{Checkpoint, CheckpointError, InitMeasures};
use crate::data::{View, init_gaussians, load_views};
use crate::densify::{DensifyOptions, DensifyReport, DensifyStats, densify_and_prune, reset_opacity};
use crate::exposure::{Exposure, ExposureGauge, ExposurePrior, fit_affine, recentre};
use crate::filter3d;
use crate::forward::forward;
use crate::loss::{colour_loss, depth_l1, ssim};

/// Loss terms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossOptions {
    /// λ of (1 - λ) L1 + λ D-SSIM.
    pub ssim_lambda: f32,
    /// Weight of the depth L1 (metres) against sensor depth; 0 switches it off.
    pub depth_weight: f32,
    /// Depth pixels whose 4-neighbours differ by more than this fraction are not used.
    pub depth_edge: f32,
}

impl Default for LossOptions {
    fn default() -> Self {
        Self { ssim_lambda: 0.2, depth_weight: 0.1, depth_edge: 0.05 }
    }
}

/// Everything the loop reads: the builder's `[gaussians.train]` and the top level of
/// `train-gaussians --config FILE`. How the map starts and how the rasteriser draws are the
/// caller's ([`Setup`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainOptions {
    pub iterations: usize,
    /// Every K-th frame (0, K, 2K, ...) is held out; 0 holds nothing out.
    pub holdout: usize,
    /// Train and evaluate at 1/downscale of the colour resolution.
    pub downscale: u32,
    /// Highest SH degree, reached one degree per `sh_interval` steps.
    pub sh_degree: u8,
    pub sh_interval: usize,
    pub lr: LearningRates,
    pub densify: DensifyOptions,
    pub loss: LossOptions,
    /// Per-view 3x4 affine colour transform optimised with the map, not used on held-out views.
    pub exposure: bool,
    pub exposure_lr: f32,
    /// Weight of |diag A - 1|² per view in the loss: a prior on the per-channel gains, which
    /// are what exposure and white balance change (0: none).
    pub exposure_gain_weight: f32,
    /// Weight of |the offsets b and A's cross-channel terms|² per view in the loss (0: none).
    /// A surface seen by a few views only lets their transforms and its colour trade off;
    /// these are the terms that do it.
    pub exposure_identity_weight: f32,
    /// What pins the map's colours, which the transforms could otherwise shift at will
    /// ([`ExposureGauge`]; default: nothing).
    pub exposure_gauge: ExposureGauge,
    /// Older spelling of `exposure_gauge = "first_view"`: keep the first training view's
    /// transform at identity. True overrides `exposure_gauge`, so configs written before the
    /// gauge existed train as they did.
    pub exposure_anchor: bool,
    /// Mip-Splatting 3D filter: variance `filter3d_scale` x (z / f)² at the nearest training
    /// camera, baked into the written Gaussians.
    pub filter3d: bool,
    pub filter3d_scale: f32,
    pub seed: u64,
    /// A progress line every this many steps.
    pub log_every: usize,
    /// The caller saves a [`Checkpoint`] every this many steps (0: never). Neither this nor
    /// `log_every` changes what is trained.
    pub checkpoint_every: usize,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            iterations: 3000,
            holdout: 8,
            downscale: 2,
            sh_degree: 3,
            sh_interval: 1000,
            lr: LearningRates::default(),
            densify: DensifyOptions::default(),
            loss: LossOptions::default(),
            exposure: true,
            exposure_lr: 1e-3,
            exposure_gain_weight: 0.0,
            exposure_identity_weight: 0.0,
            exposure_gauge: ExposureGauge::default(),
            exposure_anchor: false,
            filter3d: true,
            filter3d_scale: 0.2,
            seed: 1,
            log_every: 50,
            checkpoint_every: 200,
        }
    }
}

/// Steps, intervals and counts at most this (a million steps is weeks on the CPU).
const MAX_STEPS: usize = 1_000_000;

impl TrainOptions {
    /// The colour gauge in force (`exposure_anchor = true` is the first view's).
    pub fn gauge(&self) -> ExposureGauge {
        if self.exposure_anchor { ExposureGauge::FirstView } else { self.exposure_gauge }
    }

    /// Values training cannot use are refused before any work (dotted keys, as a config file names them).
    pub fn validate(&self) -> Validated {
        count("iterations", self.iterations, 1, MAX_STEPS)?;
        count("holdout", self.holdout, 0, MAX_STEPS)?;
        count("downscale", self.downscale as usize, 1, 16)?;
        count("sh_degree", self.sh_degree as usize, 0, 3)?;
        count("sh_interval", self.sh_interval, 1, MAX_STEPS)?;
        let lr = &self.lr;
        for (key, v, hi) in [
            ("position", lr.position, 1.0),
            ("position_final", lr.position_final, 1.0),
            ("sh_dc", lr.sh_dc, 1.0),
            ("sh_rest_divisor", lr.sh_rest_divisor, 1e4),
            ("opacity", lr.opacity, 1.0),
            ("scale", lr.scale, 1.0),
            ("rotation", lr.rotation, 1.0),
        ] {
            positive(key, v, hi).map_err(|e| e.under("lr"))?;
        }
        let d = &self.densify;
        let under = |e: plumb_geometry::OptionError| e.under("densify");
        count("start", d.start, 0, MAX_STEPS).map_err(under)?;
        count("stop", d.stop, 0, MAX_STEPS).map_err(under)?;
        count("interval", d.interval, 1, MAX_STEPS).map_err(under)?;
        positive("grad_threshold", d.grad_threshold, 1.0).map_err(under)?;
        positive("percent_dense", d.percent_dense, 1.0).map_err(under)?;
        // About 250 bytes per Gaussian, and as many again for the Adam moments.
        count("max_gaussians", d.max_gaussians, 1, 20_000_000).map_err(under)?;
        in_range("min_opacity", d.min_opacity, 0.0, 1.0).map_err(under)?;
        count("opacity_reset_interval", d.opacity_reset_interval, 0, MAX_STEPS).map_err(under)?;
        let l = &self.loss;
        in_range("ssim_lambda", l.ssim_lambda, 0.0, 1.0).map_err(|e| e.under("loss"))?;
        in_range("depth_weight", l.depth_weight, 0.0, 1000.0).map_err(|e| e.under("loss"))?;
        in_range("depth_edge", l.depth_edge, 0.0, 10.0).map_err(|e| e.under("loss"))?;
        positive("exposure_lr", self.exposure_lr, 1.0)?;
        in_range("exposure_gain_weight", self.exposure_gain_weight, 0.0, 1e6)?;
        in_range("exposure_identity_weight", self.exposure_identity_weight, 0.0, 1e6)?;
        positive("filter3d_scale", self.filter3d_scale, 100.0)?;
        count("log_every", self.log_every, 1, MAX_STEPS)?;
        count("checkpoint_every", self.checkpoint_every, 0, MAX_STEPS)
    }
}

/// What a run takes besides [`TrainOptions`]: how the map starts and how the rasteriser draws
/// (the builder passes its `[init]`, `gaussians.init_max_frames` and `[render.options]`, so
/// the map is trained through the rasteriser the bundle is rendered with).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Setup {
    pub init: InitOptions,
    /// The initialisation reads at most this many training frames (evenly spread).
    pub init_max_frames: usize,
    pub render: RenderOptions,
}

impl Default for Setup {
    /// `train-gaussians`' starting point: 1 cm voxels, at most 100k Gaussians, every frame.
    fn default() -> Self {
        Self {
            init: InitOptions { voxel_size: 0.01, target_count: 100_000, ..Default::default() },
            init_max_frames: usize::MAX,
            render: RenderOptions::default(),
        }
    }
}

impl Setup {
    pub fn validate(&self) -> Validated {
        if self.render.mip_compensation {
            return Err(plumb_geometry::OptionError::new(
                "render.mip_compensation",
                true,
                "must be false for training (the trainer does not differentiate it)",
            ));
        }
        self.render.validate().map_err(|e| e.under("render"))?;
        self.init.validate().map_err(|e| e.under("init"))?;
        count("init_max_frames", self.init_max_frames, 1, usize::MAX)
    }
}

/// One progress line's numbers.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Progress {
    pub iteration: usize,
    /// Mean total loss over the steps since the last line.
    pub loss: f64,
    /// Mean PSNR of the training renders (exposure-corrected) since the last line.
    pub train_psnr: f64,
    pub gaussians: usize,
    pub sh_degree: u8,
    pub seconds: f64,
}

/// What a run measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainReport {
    pub train_views: usize,
    pub heldout_views: usize,
    pub width: u32,
    pub height: u32,
    pub iterations: usize,
    /// The step of the checkpoint the run last continued from (None: ran from the start).
    pub resumed_from_step: Option<usize>,
    pub initial_gaussians: usize,
    pub final_gaussians: usize,
    /// Mean PSNR over held-out views, before (RGB-D init) and after training, dB (None when
    /// nothing is held out).
    pub heldout_psnr_init: Option<f64>,
    pub heldout_psnr: Option<f64>,
    /// Mean |D - D_sensor| over held-out masked pixels (alpha > 0.5), metres.
    pub heldout_depth_l1_init: Option<f64>,
    pub heldout_depth_l1: Option<f64>,
    /// Mean SSIM over held-out views after training (3DGS's 11x11 Gaussian window), the
    /// paper's Table 2 measure next to PSNR.
    #[serde(default)]
    pub heldout_ssim: Option<f64>,
    /// Mean held-out PSNR up to the held-out camera's own exposure: a 3x4 affine colour
    /// transform fitted (least squares) on each frame's left half, PSNR on its right half (the
    /// evaluation of exposure-compensated maps in Hierarchical 3DGS and NeRF-W). Raw
    /// `heldout_psnr` also counts how far that frame's exposure is from the map's.
    #[serde(default)]
    pub heldout_psnr_fitted: Option<f64>,
    /// Each training view's colour transform at the end (`exposure = true`), row-major [A | b].
    #[serde(default)]
    pub exposure: Vec<(String, [f32; 12])>,
    pub init_seconds: f64,
    /// Seconds of optimisation, summed over a resumed run's parts.
    pub train_seconds: f64,
    pub densify: Vec<(usize, DensifyReport)>,
}

impl TrainReport {
    /// One line of the run's numbers.
    pub fn summary(&self) -> String {
        let r = self;
        let f = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |v| format!("{v:.p$}"));
        format!(
            "{} train / {} held-out views at {}x{}; held-out PSNR {} -> {} dB (exposure fitted {} dB), SSIM {}, depth L1 {} -> {} m; {} -> {} Gaussians; init {:.0} s, training {:.0} s{}",
            r.train_views,
            r.heldout_views,
            r.width,
            r.height,
            f(r.heldout_psnr_init, 2),
            f(r.heldout_psnr, 2),
            f(r.heldout_psnr_fitted, 2),
            f(r.heldout_ssim, 4),
            f(r.heldout_depth_l1_init, 3),
            f(r.heldout_depth_l1, 3),
            r.initial_gaussians,
            r.final_gaussians,
            r.init_seconds,
            r.train_seconds,
            r.resumed_from_step.map(|s| format!(" (resumed from step {s})")).unwrap_or_default()
        )
    }
}

/// Held-out measures of some Gaussians (means over the views).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeldOut {
    pub psnr: f64,
    /// Up to the frame's exposure: [`TrainReport::heldout_psnr_fitted`].
    pub psnr_fitted: f64,
    pub ssim: f64,
    /// Metres, over depth-valid pixels the render covers (alpha > 0.5).
    pub depth_l1: f64,
}

/// Held-out PSNR, SSIM and depth error of `g` (no exposure transform).
pub fn evaluate(g: &Gaussians, views: &[View], opts: &RenderOptions) -> HeldOut {
    if views.is_empty() {
        return HeldOut { psnr: f64::NAN, psnr_fitted: f64::NAN, ssim: f64::NAN, depth_l1: f64::NAN };
    }
    let (mut p, mut pf, mut ss, mut d, mut nd) = (0.0, 0.0, 0.0, 0.0, 0usize);
    for v in views {
        let out = forward(g, &v.cam, opts).out;
        p += psnr(&out, &target_output(v));
        pf += psnr_exposure_fitted(&out.color, &v.color, v.cam.width as usize);
        ss += ssim(&out.color, &v.color, v.cam.width as usize, v.cam.height as usize).value;
        for i in 0..v.depth.len() {
            if v.depth_valid[i] && out.alpha[i] > 0.5 {
                d += (out.depth[i] - v.depth[i]).abs() as f64;
                nd += 1;
            }
        }
    }
    let n = views.len() as f64;
    HeldOut { psnr: p / n, psnr_fitted: pf / n, ssim: ss / n, depth_l1: d / nd.max(1) as f64 }
}

/// PSNR on the right half of a frame after the affine colour transform fitted on its left half.
fn psnr_exposure_fitted(render: &[[f32; 3]], photo: &[[f32; 3]], width: usize) -> f64 {
    let left = |i: usize| i % width < width / 2;
    let fitted = fit_affine(render, photo, left).apply(render);
    let (shown, seen): (Vec<[f32; 3]>, Vec<[f32; 3]>) = fitted.iter().zip(photo).enumerate().filter(|(i, _)| !left(*i)).map(|(_, (x, y))| (*x, *y)).unzip();
    psnr_colours(&shown, &seen)
}

fn target_output(v: &View) -> RenderOutput {
    let mut t = RenderOutput::new(v.cam.width, v.cam.height);
    t.color.clone_from(&v.color);
    t
}

/// Splits a dataset's frames into (train, held out): frame i is held out when i % K == 0.
pub fn split_frames(frames: &[Frame], holdout: usize) -> (Vec<&Frame>, Vec<&Frame>) {
    let held = |i: usize| holdout > 0 && i.is_multiple_of(holdout);
    let train = frames.iter().enumerate().filter(|(i, _)| !held(*i)).map(|(_, f)| f).collect();
    let test = frames.iter().enumerate().filter(|(i, _)| held(*i)).map(|(_, f)| f).collect();
    (train, test)
}

/// 3DGS's scene extent: 1.1 x the largest distance of a camera centre from their mean.
pub fn scene_extent(views: &[View]) -> f32 {
    let n = views.len().max(1) as f32;
    let mean: [f32; 3] = std::array::from_fn(|a| views.iter().map(|v| v.cam.position[a]).sum::<f32>() / n);
    let r = views.iter().map(|v| (0..3).map(|a| (v.cam.position[a] - mean[a]).powi(2)).sum::<f32>().sqrt()).fold(0.0, f32::max);
    1.1 * r.max(0.1)
}

/// A run between two steps.
pub struct Trainer {
    opts: TrainOptions,
    render: RenderOptions,
    fingerprint: u64,
    views: Vec<View>,
    heldout: Vec<View>,
    extent: f32,
    step: usize,
    g: Gaussians,
    adam: Adam,
    exposure: Vec<Exposure>,
    stats: DensifyStats,
    filter_var: Vec<f32>,
    order: Vec<usize>,
    rng: ChaCha8Rng,
    densify_log: Vec<(usize, DensifyReport)>,
    acc: (f64, f64, usize),
    init: InitMeasures,
    /// Optimisation seconds of earlier parts of a resumed run.
    seconds_before: f64,
    started: Instant,
    resumed_from_step: Option<usize>,
}

/// (training views, held-out views, training frames).
type Loaded<'d> = (Vec<View>, Vec<View>, Vec<&'d Frame>);

/// FNV-1a of the settings that change what is trained and of the views' names.
fn fingerprint(opts: &TrainOptions, setup: &Setup, views: &[View], heldout: &[View]) -> u64 {
    let mut o = *opts;
    (o.log_every, o.checkpoint_every) = (0, 0);
    let names: Vec<&str> = views.iter().chain(heldout).map(|v| v.name.as_str()).collect();
    let text = format!("{o:?}|{setup:?}|{}|{names:?}", views.len());
    text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

impl Trainer {
    /// Validates, loads the views, initialises from the training frames' RGB-D and measures
    /// the held-out views before any step.
    pub fn start(ds: &Dataset, setup: &Setup, opts: &TrainOptions) -> Result<Self, TrainError> {
        let t0 = Instant::now();
        let (views, heldout, train_frames) = Self::load(ds, setup, opts)?;
        let m = setup.init_max_frames.min(train_frames.len());
        let picked: Vec<&Frame> = (0..m).map(|j| train_frames[j * train_frames.len() / m]).collect();
        let (g, _) = init_gaussians(ds, &picked, &setup.init)?;
        let mut g = g;
        g.validate().map_err(|e| TrainError::BadInit(e.to_string()))?;
        let h = evaluate(&g, &heldout, &setup.render);
        let init = InitMeasures { heldout_psnr: h.psnr, heldout_depth_l1: h.depth_l1, gaussians: g.len(), seconds: t0.elapsed().as_secs_f64() };
        let fingerprint = fingerprint(opts, setup, &views, &heldout);
        let mut t = Self {
            opts: *opts,
            render: setup.render,
            fingerprint,
            extent: scene_extent(&views),
            exposure: views.iter().map(|_| Exposure::identity()).collect(),
            views,
            heldout,
            step: 0,
            adam: Adam::new(&g),
            stats: DensifyStats::new(g.len()),
            filter_var: Vec::new(),
            g,
            order: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(opts.seed),
            densify_log: Vec::new(),
            acc: (0.0, 0.0, 0),
            init,
            seconds_before: 0.0,
            started: Instant::now(),
            resumed_from_step: None,
        };
        t.filter_var = t.compute_filter_var();
        Ok(t)
    }

    /// Continues the run `ck` was saved from: the same dataset, setup and options (checked by
    /// the checkpoint's fingerprint; a mismatch is [`TrainError::Checkpoint`]).
    pub fn resume(ds: &Dataset, setup: &Setup, opts: &TrainOptions, ck: Checkpoint) -> Result<Self, TrainError> {
        let (views, heldout, _) = Self::load(ds, setup, opts)?;
        if ck.fingerprint != fingerprint(opts, setup, &views, &heldout) {
            return Err(CheckpointError::OtherRun.into());
        }
        let bad = |why: &str| Err(TrainError::Checkpoint(CheckpointError::Inconsistent(why.to_string())));
        if ck.exposure.len() != views.len() {
            return bad("exposure transforms and training views differ in count");
        }
        if ck.step > opts.iterations || ck.gaussians.sh_degree > opts.sh_degree {
            return bad("step or SH degree beyond the run's");
        }
        if opts.filter3d == ck.filter_var.is_empty() {
            return bad("3D filter variances present without the filter or missing with it");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        rng.set_word_pos(ck.rng_word_pos);
        Ok(Self {
            opts: *opts,
            render: setup.render,
            fingerprint: ck.fingerprint,
            extent: scene_extent(&views),
            views,
            heldout,
            step: ck.step,
            g: ck.gaussians,
            adam: ck.adam,
            exposure: ck.exposure,
            stats: ck.stats,
            filter_var: ck.filter_var,
            order: ck.order,
            rng,
            densify_log: ck.densify_log,
            acc: ck.acc,
            init: ck.init,
            seconds_before: ck.train_seconds,
            started: Instant::now(),
            resumed_from_step: Some(ck.step),
        })
    }

    /// The views (and the training frames), after validating the options.
    fn load<'d>(ds: &'d Dataset, setup: &Setup, opts: &TrainOptions) -> Result<Loaded<'d>, TrainError> {
        opts.validate()?;
        setup.validate()?;
        let (train_frames, test_frames) = split_frames(ds.frames(), opts.holdout);
        if train_frames.is_empty() {
            return Err(TrainError::NoFrames);
        }
        let views = load_views(ds, &train_frames, opts.downscale, opts.loss.depth_edge)?;
        let heldout = load_views(ds, &test_frames, opts.downscale, opts.loss.depth_edge)?;
        Ok((views, heldout, train_frames))
    }

    /// Steps done so far.
    pub fn step_count(&self) -> usize {
        self.step
    }

    pub fn is_done(&self) -> bool {
        self.step >= self.opts.iterations
    }

    /// The step of the checkpoint this run continued from.
    pub fn resumed_from_step(&self) -> Option<usize> {
        self.resumed_from_step
    }

    pub fn gaussian_count(&self) -> usize {
        self.g.len()
    }

    fn seconds(&self) -> f64 {
        self.seconds_before + self.started.elapsed().as_secs_f64()
    }

    fn compute_filter_var(&self) -> Vec<f32> {
        if !self.opts.filter3d {
            return Vec::new();
        }
        let cams: Vec<_> = self.views.iter().map(|v| v.cam).collect();
        filter3d::filter_variance(&self.g, &cams, self.opts.filter3d_scale, self.render.near)
    }

    /// The Gaussians the rasteriser draws: the 3D filter applied.
    fn effective(&self) -> Gaussians {
        if self.opts.filter3d { filter3d::apply(&self.g, &self.filter_var) } else { self.g.clone() }
    }

    /// One optimisation step; a progress line's numbers every `log_every` steps and at the last.
    pub fn step(&mut self) -> Result<Option<Progress>, TrainError> {
        if self.is_done() {
            return Ok(None);
        }
        self.step += 1;
        let it = self.step;
        let opts = self.opts;
        if it.is_multiple_of(opts.sh_interval) && self.g.sh_degree < opts.sh_degree {
            raise_sh_degree(&mut self.g, &mut self.adam)?;
        }
        if self.order.is_empty() {
            self.order = (0..self.views.len()).collect();
            self.order.shuffle(&mut self.rng);
        }
        let vi = self.order.pop().ok_or(TrainError::NoFrames)?;
        let drawn = self.effective();
        let view = &self.views[vi];
        let (w, h) = (view.cam.width as usize, view.cam.height as usize);
        let f = forward(&drawn, &view.cam, &self.render);
        let shown = if opts.exposure { self.exposure[vi].apply(&f.out.color) } else { f.out.color.clone() };
        let colour = colour_loss(&shown, &view.color, w, h, opts.loss.ssim_lambda as f64);
        let mut loss = colour.value;
        let mut d_color = colour.grad;
        // The anchor view's transform stays the identity: its colour gradient passes through.
        if opts.exposure && !(opts.gauge() == ExposureGauge::FirstView && vi == 0) {
            let prior = ExposurePrior { gain: opts.exposure_gain_weight, rest: opts.exposure_identity_weight };
            d_color = self.exposure[vi].backward(&f.out.color, &d_color, opts.exposure_lr, prior);
            if opts.gauge() == ExposureGauge::Mean {
                recentre(&mut self.exposure);
            }
        }
        let d_depth = if opts.loss.depth_weight > 0.0 {
            // Only where the render is mostly opaque: D = Dr / A amplifies gradients by 1 / A.
            let mask: Vec<bool> = view.depth_valid.iter().zip(&f.out.alpha).map(|(v, a)| *v && *a > 0.5).collect();
            let (v, mut gd) = depth_l1(&f.out.depth, &view.depth, &mask);
            loss += opts.loss.depth_weight as f64 * v;
            gd.iter_mut().for_each(|x| *x *= opts.loss.depth_weight);
            gd
        } else {
            vec![0.0; w * h]
        };
        let mut grads = Grads::zeros(self.g.len(), self.g.coeffs());
        backward(&drawn, &f, &self.render, &d_color, &d_depth, &mut grads);
        if opts.filter3d {
            filter3d::backward(&self.g, &self.filter_var, &mut grads);
        }
        self.adam.step(&mut self.g, &grads, &opts.lr, opts.lr.position_at(it, opts.iterations, self.extent));
        self.stats.add(&grads);

        let dn = &opts.densify;
        if dn.enabled && it >= dn.start && it < dn.stop && it.is_multiple_of(dn.interval) {
            let r = densify_and_prune(&mut self.g, &mut self.adam, &self.stats, self.extent, dn, &mut self.rng);
            self.densify_log.push((it, r));
            self.stats = DensifyStats::new(self.g.len());
            self.filter_var = self.compute_filter_var();
        }
        if dn.enabled && dn.opacity_reset_interval > 0 && it.is_multiple_of(dn.opacity_reset_interval) && it < dn.stop {
            reset_opacity(&mut self.g, &mut self.adam);
        }

        let mut shown_out = f.out;
        shown_out.color = shown;
        self.acc.0 += loss;
        self.acc.1 += psnr(&shown_out, &target_output(&self.views[vi]));
        self.acc.2 += 1;
        if !(it.is_multiple_of(opts.log_every.max(1)) || it == opts.iterations) {
            return Ok(None);
        }
        let (l, p, n) = std::mem::replace(&mut self.acc, (0.0, 0.0, 0));
        Ok(Some(Progress {
            iteration: it,
            loss: l / n.max(1) as f64,
            train_psnr: p / n.max(1) as f64,
            gaussians: self.g.len(),
            sh_degree: self.g.sh_degree,
            seconds: self.seconds(),
        }))
    }

    /// The state after the steps done, to continue from with [`Trainer::resume`].
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            fingerprint: self.fingerprint,
            step: self.step,
            gaussians: self.g.clone(),
            adam: self.adam.clone(),
            exposure: self.exposure.clone(),
            stats: self.stats.clone(),
            filter_var: self.filter_var.clone(),
            order: self.order.clone(),
            rng_word_pos: self.rng.get_word_pos(),
            densify_log: self.densify_log.clone(),
            acc: self.acc,
            init: self.init,
            train_seconds: self.seconds(),
        }
    }

    /// The trained Gaussians (the 3D filter baked in: what was trained is what is written and
    /// evaluated) and the run's report.
    pub fn finish(self) -> (Gaussians, TrainReport) {
        let train_seconds = self.seconds();
        let g = self.effective();
        let h = evaluate(&g, &self.heldout, &self.render);
        let held = !self.heldout.is_empty();
        let report = TrainReport {
            train_views: self.views.len(),
            heldout_views: self.heldout.len(),
            width: self.views[0].cam.width,
            height: self.views[0].cam.height,
            iterations: self.step,
            resumed_from_step: self.resumed_from_step,
            initial_gaussians: self.init.gaussians,
            final_gaussians: g.len(),
            heldout_psnr_init: held.then_some(self.init.heldout_psnr),
            heldout_psnr: held.then_some(h.psnr),
            heldout_depth_l1_init: held.then_some(self.init.heldout_depth_l1),
            heldout_depth_l1: held.then_some(h.depth_l1),
            heldout_ssim: held.then_some(h.ssim),
            heldout_psnr_fitted: held.then_some(h.psnr_fitted),
            exposure: if self.opts.exposure { self.views.iter().zip(&self.exposure).map(|(v, e)| (v.name.clone(), e.affine)).collect() } else { Vec::new() },
            init_seconds: self.init.seconds,
            train_seconds,
            densify: self.densify_log,
        };
        (g, report)
    }
}

/// Trains Gaussians on `ds` from start to end; `progress` receives a line every `log_every` steps.
pub fn train(ds: &Dataset, setup: &Setup, opts: &TrainOptions, mut progress: impl FnMut(&Progress)) -> Result<(Gaussians, TrainReport), TrainError> {
    let mut t = Trainer::start(ds, setup, opts)?;
    while !t.is_done() {
        if let Some(p) = t.step()? {
            progress(&p);
        }
    }
    Ok(t.finish())
}

/// One SH degree up: the new bands start at zero, as do their moments.
fn raise_sh_degree(g: &mut Gaussians, adam: &mut Adam) -> Result<(), TrainError> {
    let d = g.sh_degree + 1;
    let up = |x: &Gaussians| x.with_sh_degree(d).map_err(|e| TrainError::BadInit(e.to_string()));
    *g = up(g)?;
    adam.m = up(&adam.m)?;
    adam.v = up(&adam.v)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use plumb_geometry::Pinhole;
    use plumb_render::RenderCamera;
    use plumb_render::synthetic::random_cloud;

    /// The pieces together: starting from a perturbed copy of a random cloud, 80 Adam steps on
    /// L1 + D-SSIM + depth against renders of the original (three views) raise the PSNR by
    /// several dB.
    #[test]
    fn optimisation_recovers_a_perturbed_scene() {
        let truth = random_cloud(150, 31, 0.8, (2.5, 3.5), (0.05, 0.15), 1);
        let k = Pinhole { fx: 48.0, fy: 48.0, cx: 24.0, cy: 18.0 };
        let cams: Vec<RenderCamera> = [-0.2f64, 0.0, 0.2]
            .iter()
            .map(|&x| {
                RenderCamera::new(48, 36, &k, &Isometry3::from_parts(Translation3::new(x, 0.0, 0.0), UnitQuaternion::from_euler_angles(0.0, -x * 0.3, 0.0)))
                    .unwrap()
            })
            .collect();
        let opts = RenderOptions::default();
        let targets: Vec<RenderOutput> = cams.iter().map(|c| forward(&truth, c, &opts).out).collect();
        let mut g = truth.clone();
        for (i, p) in g.positions.iter_mut().enumerate() {
            p[0] += 0.03 * ((i % 7) as f32 - 3.0) / 3.0;
        }
        g.sh.iter_mut().for_each(|c| c[1] += 0.3);
        let score = |g: &Gaussians| cams.iter().zip(&targets).map(|(c, t)| psnr(&forward(g, c, &opts).out, t)).sum::<f64>() / 3.0;
        let before = score(&g);
        let mut adam = Adam::new(&g);
        let lr = LearningRates { position: 1e-3, position_final: 1e-4, ..Default::default() };
        for it in 0..80 {
            let v = it % 3;
            let f = forward(&g, &cams[v], &opts);
            let c = colour_loss(&f.out.color, &targets[v].color, 48, 36, 0.2);
            let (_, d_depth) = depth_l1(&f.out.depth, &targets[v].depth, &targets[v].alpha.iter().map(|a| *a > 0.5).collect::<Vec<_>>());
            let mut grads = Grads::zeros(g.len(), g.coeffs());
            backward(&g, &f, &opts, &c.grad, &d_depth, &mut grads);
            adam.step(&mut g, &grads, &lr, lr.position_at(it, 80, 1.0));
        }
        let after = score(&g);
        eprintln!("PSNR {before:.2} -> {after:.2}");
        assert!(after > before + 5.0, "PSNR {before:.2} -> {after:.2} dB");
    }
}
