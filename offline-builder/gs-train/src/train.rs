//! The training loop: RGB-D initialisation, then per step one training view (a shuffled pass
//! over the views, as 3DGS): forward, colour (+ depth) loss, backward, Adam, densification;
//! SH degree raised every `sh_interval` steps; held-out views (every K-th frame) are never
//! trained on and are what PSNR is reported on.

use std::time::Instant;

use plumb_dataset::{Dataset, Frame};
use plumb_gaussians::{Gaussians, InitOptions};
use plumb_render::{RenderOptions, RenderOutput, psnr};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::TrainError;
use crate::adam::{Adam, LearningRates};
use crate::backward::{Grads, backward};
use crate::data::{View, init_gaussians, load_views};
use crate::densify::{DensifyOptions, DensifyReport, DensifyStats, densify_and_prune, reset_opacity};
use crate::exposure::Exposure;
use crate::filter3d;
use crate::forward::forward;
use crate::loss::{colour_loss, depth_l1};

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

/// Everything training reads (`[gaussians.train]`-style table; the CLI reads it from a TOML file).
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
    /// Mip-Splatting 3D filter: variance `filter3d_scale` x (z / f)² at the nearest training
    /// camera, baked into the written Gaussians.
    pub filter3d: bool,
    pub filter3d_scale: f32,
    pub init: InitOptions,
    pub render: RenderOptions,
    pub seed: u64,
    /// A progress line every this many steps.
    pub log_every: usize,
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
            filter3d: true,
            filter3d_scale: 0.2,
            init: InitOptions { voxel_size: 0.01, target_count: 100_000, ..Default::default() },
            render: RenderOptions::default(),
            seed: 1,
            log_every: 50,
        }
    }
}

impl TrainOptions {
    /// Values training cannot use are refused before any work.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |key: &str, why: &str| Err(TrainError::BadOption(format!("{key}: {why}")));
        if self.iterations == 0 || self.iterations > 1_000_000 {
            return bad("iterations", "must be in 1..=1000000");
        }
        if self.downscale == 0 || self.downscale > 16 {
            return bad("downscale", "must be in 1..=16");
        }
        if self.sh_degree > 3 || self.sh_interval == 0 {
            return bad("sh_degree / sh_interval", "degree 0..=3, interval >= 1");
        }
        if self.render.mip_compensation {
            return bad("render.mip_compensation", "the trainer does not differentiate it; use false");
        }
        if !(0.0..=1.0).contains(&self.loss.ssim_lambda) || !(self.loss.depth_weight >= 0.0) {
            return bad("loss", "ssim_lambda in [0, 1], depth_weight >= 0");
        }
        if self.densify.max_gaussians == 0 || self.densify.interval == 0 {
            return bad("densify", "max_gaussians and interval must be >= 1");
        }
        let lr = &self.lr;
        if ![lr.position, lr.position_final, lr.sh_dc, lr.sh_rest_divisor, lr.opacity, lr.scale, lr.rotation, self.exposure_lr, self.filter3d_scale]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
        {
            return bad("lr", "every learning rate must be positive and finite");
        }
        self.render.validate().map_err(|e| TrainError::BadOption(format!("render.{e}")))?;
        self.init.validate().map_err(|e| TrainError::BadOption(format!("init.{e}")))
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
#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    pub train_views: usize,
    pub heldout_views: usize,
    pub width: u32,
    pub height: u32,
    pub iterations: usize,
    pub initial_gaussians: usize,
    pub final_gaussians: usize,
    /// Mean PSNR over held-out views, before (RGB-D init) and after training, dB.
    pub heldout_psnr_init: f64,
    pub heldout_psnr: f64,
    /// Mean |D - D_sensor| over held-out masked pixels (alpha > 0.5), metres.
    pub heldout_depth_l1_init: f64,
    pub heldout_depth_l1: f64,
    pub init_seconds: f64,
    pub train_seconds: f64,
    pub densify: Vec<(usize, DensifyReport)>,
}

/// Held-out PSNR and depth error of `g` (no exposure transform).
pub fn evaluate(g: &Gaussians, views: &[View], opts: &RenderOptions) -> (f64, f64) {
    if views.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let (mut p, mut d, mut nd) = (0.0, 0.0, 0usize);
    for v in views {
        let out = forward(g, &v.cam, opts).out;
        p += psnr(&out, &target_output(v));
        for i in 0..v.depth.len() {
            if v.depth_valid[i] && out.alpha[i] > 0.5 {
                d += (out.depth[i] - v.depth[i]).abs() as f64;
                nd += 1;
            }
        }
    }
    (p / views.len() as f64, d / nd.max(1) as f64)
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

/// Trains Gaussians on `ds`; `progress` receives a line every `log_every` steps.
pub fn train(ds: &Dataset, opts: &TrainOptions, mut progress: impl FnMut(&Progress)) -> Result<(Gaussians, TrainReport), TrainError> {
    opts.validate()?;
    let t0 = Instant::now();
    let (train_frames, test_frames) = split_frames(ds.frames(), opts.holdout);
    if train_frames.is_empty() {
        return Err(TrainError::NoFrames);
    }
    let (mut g, _) = init_gaussians(ds, &train_frames, &opts.init)?;
    g.validate().map_err(|e| TrainError::BadOption(format!("initial Gaussians: {e}")))?;
    let views = load_views(ds, &train_frames, opts.downscale, opts.loss.depth_edge)?;
    let heldout = load_views(ds, &test_frames, opts.downscale, opts.loss.depth_edge)?;
    let extent = scene_extent(&views);
    let (heldout_psnr_init, heldout_depth_l1_init) = evaluate(&g, &heldout, &opts.render);
    let init_seconds = t0.elapsed().as_secs_f64();
    let initial_gaussians = g.len();

    let t1 = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut adam = Adam::new(&g);
    let mut exposure: Vec<Exposure> = views.iter().map(|_| Exposure::identity()).collect();
    let mut stats = DensifyStats::new(g.len());
    let cams: Vec<_> = views.iter().map(|v| v.cam).collect();
    let filter_var = |g: &Gaussians| if opts.filter3d { filter3d::filter_variance(g, &cams, opts.filter3d_scale, opts.render.near) } else { Vec::new() };
    let mut var = filter_var(&g);
    let effective = |g: &Gaussians, var: &[f32]| if opts.filter3d { filter3d::apply(g, var) } else { g.clone() };
    let mut order: Vec<usize> = Vec::new();
    let mut densify_log = Vec::new();
    let (mut loss_acc, mut psnr_acc, mut n_acc) = (0.0, 0.0, 0usize);
    let (w, h) = (views[0].cam.width as usize, views[0].cam.height as usize);
    for it in 1..=opts.iterations {
        if it.is_multiple_of(opts.sh_interval) && g.sh_degree < opts.sh_degree {
            raise_sh_degree(&mut g, &mut adam)?;
        }
        if order.is_empty() {
            order = (0..views.len()).collect();
            order.shuffle(&mut rng);
        }
        let vi = order.pop().expect("refilled above");
        let view = &views[vi];
        let drawn = effective(&g, &var);
        let f = forward(&drawn, &view.cam, &opts.render);
        let shown = if opts.exposure { exposure[vi].apply(&f.out.color) } else { f.out.color.clone() };
        let colour = colour_loss(&shown, &view.color, w, h, opts.loss.ssim_lambda as f64);
        let mut loss = colour.value;
        let mut d_color = colour.grad;
        if opts.exposure {
            d_color = exposure[vi].backward(&f.out.color, &d_color, opts.exposure_lr);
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
        let mut grads = Grads::zeros(g.len(), g.coeffs());
        backward(&drawn, &f, &opts.render, &d_color, &d_depth, &mut grads);
        if opts.filter3d {
            filter3d::backward(&g, &var, &mut grads);
        }
        adam.step(&mut g, &grads, &opts.lr, opts.lr.position_at(it, opts.iterations, extent));
        stats.add(&grads);

        let dn = &opts.densify;
        if dn.enabled && it >= dn.start && it < dn.stop && it.is_multiple_of(dn.interval) {
            let r = densify_and_prune(&mut g, &mut adam, &stats, extent, dn, &mut rng);
            densify_log.push((it, r));
            stats = DensifyStats::new(g.len());
            var = filter_var(&g);
        }
        if dn.enabled && dn.opacity_reset_interval > 0 && it.is_multiple_of(dn.opacity_reset_interval) && it < dn.stop {
            reset_opacity(&mut g, &mut adam);
        }

        let mut shown_out = f.out;
        shown_out.color = shown;
        loss_acc += loss;
        psnr_acc += psnr(&shown_out, &target_output(view));
        n_acc += 1;
        if it.is_multiple_of(opts.log_every.max(1)) || it == opts.iterations {
            progress(&Progress {
                iteration: it,
                loss: loss_acc / n_acc as f64,
                train_psnr: psnr_acc / n_acc as f64,
                gaussians: g.len(),
                sh_degree: g.sh_degree,
                seconds: t1.elapsed().as_secs_f64(),
            });
            (loss_acc, psnr_acc, n_acc) = (0.0, 0.0, 0);
        }
    }
    let train_seconds = t1.elapsed().as_secs_f64();
    // What was trained is what is written and evaluated: the filter baked in.
    let g = effective(&g, &var);
    let (heldout_psnr, heldout_depth_l1) = evaluate(&g, &heldout, &opts.render);
    let report = TrainReport {
        train_views: views.len(),
        heldout_views: heldout.len(),
        width: w as u32,
        height: h as u32,
        iterations: opts.iterations,
        initial_gaussians,
        final_gaussians: g.len(),
        heldout_psnr_init,
        heldout_psnr,
        heldout_depth_l1_init,
        heldout_depth_l1,
        init_seconds,
        train_seconds,
        densify: densify_log,
    };
    Ok((g, report))
}

/// One SH degree up: the new bands start at zero, as do their moments.
fn raise_sh_degree(g: &mut Gaussians, adam: &mut Adam) -> Result<(), TrainError> {
    let d = g.sh_degree + 1;
    let up = |x: &Gaussians| x.with_sh_degree(d).map_err(|e| TrainError::BadOption(e.to_string()));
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
