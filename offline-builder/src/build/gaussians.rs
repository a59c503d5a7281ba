//! Stage 1: the Gaussians, read from the PLY, initialised from the dataset's RGB-D, or
//! initialised and trained (plumb-gs-train). Cached as a PLY keyed by the inputs and the
//! settings read; training also caches its report, and while it runs a checkpoint every
//! `checkpoint_every` steps, so a killed build continues from the last one.

use std::path::Path;

use anyhow::Context;
use plumb_dataset::Dataset;
use plumb_gaussians::{Gaussians, InitOptions, RgbdFrame, init_from_rgbd, read_ply_bytes, write_ply_bytes};
use plumb_gs_train::{Checkpoint, Setup, TrainError, TrainOptions, TrainReport, Trainer};
use plumb_render::RenderOptions;
use serde::Serialize;

use super::cache::{Key, KeyBuilder, read_usable, write_entry};
use super::config::GaussianSource;
use super::input::Inputs;
use super::{Log, StageContext, StageOutcome};

/// What this stage reads from the build configuration: the RGB-D initialisation settings
/// (none when a PLY is given) and the training settings (only when training); its cache key
/// hashes all of it but how often progress lines and checkpoints are written.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Config {
    pub init: Option<InitConfig>,
    /// Absent from the hashed form when not training, so keys of untrained maps stay as they were.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub train: Option<TrainConfig>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InitConfig {
    /// At most this many keyframes (evenly spread).
    pub max_frames: usize,
    pub options: InitOptions,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainConfig {
    pub options: TrainOptions,
    /// The builder's rasteriser settings: the map is trained through what renders it.
    pub render: RenderOptions,
}

pub struct GaussianMap {
    pub gaussians: Gaussians,
    pub key: Key,
    /// "ply", "rgbd-init" or "trained".
    pub source: &'static str,
    pub outcome: StageOutcome,
    /// What training measured (trained maps only).
    pub training: Option<TrainReport>,
}

/// The source a build uses. `--gaussians` means "ply" unless the config asks for training
/// (then it is an error: training starts from the dataset's RGB-D, and silently not training
/// would misreport the map); `source = "ply"` needs `--gaussians`.
pub fn resolve_source(configured: GaussianSource, ply_given: bool) -> anyhow::Result<GaussianSource> {
    match (configured, ply_given) {
        (GaussianSource::Ply, false) => anyhow::bail!("[gaussians] source = \"ply\" needs --gaussians PLY"),
        (GaussianSource::Train, true) => anyhow::bail!(
            "--gaussians with [gaussians] source = \"train\": training starts from the dataset's RGB-D; drop --gaussians, or set source = \"ply\" to use the PLY"
        ),
        (_, true) => Ok(GaussianSource::Ply),
        (s, false) => Ok(s),
    }
}

/// The stage's cache key: its slice and the inputs (the PLY, or the RGB-D frames).
pub fn key(cfg: &Config, inputs: Key) -> Key {
    // How often progress lines and checkpoints are written does not change the result (a
    // resumed run continues bit for bit).
    let mut hashed = cfg.clone();
    if let Some(t) = &mut hashed.train {
        (t.options.log_every, t.options.checkpoint_every) = (0, 0);
    }
    KeyBuilder::new("gaussians", 2).config(&hashed).key(inputs).finish()
}

/// The checkpoint file in a stage folder.
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";

pub fn run(cfg: &Config, inputs: &Inputs, ctx: &StageContext) -> anyhow::Result<GaussianMap> {
    let key = key(cfg, inputs.key);
    let dir = ctx.cache.stage_dir("gaussians", key)?;
    let cached = dir.join("gaussians.ply");
    let report_file = dir.join("training.json");
    let source = match (&inputs.ply, &cfg.train) {
        (Some(_), _) => "ply",
        (None, None) => "rgbd-init",
        (None, Some(_)) => "trained",
    };
    if let Some(g) = read_usable(&cached, ctx.log, |b| Ok(read_ply_bytes(b)?)) {
        // A trained map is usable with its report only: the bundle says what trained it.
        let training = match cfg.train {
            None => Some(None),
            Some(_) => match read_usable(&report_file, ctx.log, |b| Ok(serde_json::from_slice::<TrainReport>(b)?)) {
                Some(r) => Some(Some(r)),
                None => {
                    ctx.log.warn(format!("{}: no usable training report beside the cached map; training again", report_file.display()));
                    None
                }
            },
        };
        if let Some(training) = training {
            ctx.log.line(format!("gaussians: {} from the cache ({})", g.len(), cached.display()));
            return Ok(GaussianMap { gaussians: g, key, source, outcome: StageOutcome::Cached, training });
        }
    }
    let (g, training, outcome) = match (&inputs.ply, &cfg.init, &cfg.train) {
        (Some(p), _, _) => (plumb_gaussians::read_ply(p)?, None, StageOutcome::Computed),
        (None, Some(init_cfg), None) => (init(inputs, init_cfg, ctx.log)?, None, StageOutcome::Computed),
        (None, Some(init_cfg), Some(train_cfg)) => {
            let setup = Setup { init: init_cfg.options, init_max_frames: init_cfg.max_frames, render: train_cfg.render };
            let ck = dir.join(CHECKPOINT_FILE);
            let (g, report, outcome) = train_resumable(&inputs.dataset, &setup, &train_cfg.options, Some(&ck), ctx.log, "gaussians")?;
            (g, Some(report), outcome)
        }
        (None, None, _) => anyhow::bail!("no PLY and no initialisation settings"),
    };
    anyhow::ensure!(!g.is_empty(), "the Gaussian map is empty");
    if let Some(r) = &training {
        write_entry(&report_file, &serde_json::to_vec_pretty(r)?).context("writing the training report to the build cache")?;
    }
    write_entry(&cached, &write_ply_bytes(&g)).context("writing the Gaussians to the build cache")?;
    // The map is complete: its checkpoint is of no further use (and as large as it, twice over).
    let _ = std::fs::remove_file(dir.join(CHECKPOINT_FILE));
    Ok(GaussianMap { gaussians: g, key, source, outcome, training })
}

/// Trains from the RGB-D initialisation, or from the checkpoint at `checkpoint` when one is
/// there and usable (a damaged one, or one of other settings, is said and ignored); writes it
/// every `checkpoint_every` steps (the caller removes it once the result is stored, so a kill
/// before that still resumes). Progress lines start with `label`.
/// Also `plumb-build train-gaussians --checkpoint-dir`.
pub fn train_resumable(
    ds: &Dataset,
    setup: &Setup,
    opts: &TrainOptions,
    checkpoint: Option<&Path>,
    log: &Log,
    label: &str,
) -> anyhow::Result<(Gaussians, TrainReport, StageOutcome)> {
    let resumed = match checkpoint.and_then(|p| Some((p, read_usable(p, log, |b| Ok(Checkpoint::from_bytes(b)?))?))) {
        Some((path, ck)) => match Trainer::resume(ds, setup, opts, ck) {
            Ok(t) => {
                log.line(format!("{label}: training resumed at step {} of {} ({})", t.step_count(), opts.iterations, path.display()));
                Some(t)
            }
            Err(TrainError::Checkpoint(e)) => {
                log.warn(format!("{}: damaged build-cache entry ({e}); training from the start", path.display()));
                let _ = std::fs::remove_file(path);
                None
            }
            Err(e) => return Err(e.into()),
        },
        None => None,
    };
    let outcome = if resumed.is_some() { StageOutcome::Resumed } else { StageOutcome::Computed };
    let mut trainer = match resumed {
        Some(t) => t,
        None => {
            let t = Trainer::start(ds, setup, opts)?;
            log.line(format!("{label}: {} Gaussians initialised from RGB-D; training {} steps", t.gaussian_count(), opts.iterations));
            t
        }
    };
    let bar = log.bar(opts.iterations as u64, "training Gaussians");
    bar.set_position(trainer.step_count() as u64);
    while !trainer.is_done() {
        let progress = trainer.step()?;
        bar.inc(1);
        if let Some(p) = progress {
            let line = format!(
                "step {}/{}  loss {:.4}  train PSNR {:.2} dB  {} Gaussians  SH {}  {:.0} s",
                p.iteration, opts.iterations, p.loss, p.train_psnr, p.gaussians, p.sh_degree, p.seconds
            );
            bar.suspend(|| log.line(format!("{label}: {line}")));
        }
        if let Some(path) = checkpoint
            && opts.checkpoint_every > 0
            && trainer.step_count().is_multiple_of(opts.checkpoint_every)
            && !trainer.is_done()
        {
            write_entry(path, &trainer.checkpoint().to_bytes()).with_context(|| format!("{}: writing a training checkpoint", path.display()))?;
        }
    }
    bar.finish_and_clear();
    let (g, report) = trainer.finish();
    log.line(format!("{label}: trained: {}", report.summary()));
    Ok((g, report, outcome))
}

fn init(inputs: &Inputs, cfg: &InitConfig, log: &Log) -> anyhow::Result<Gaussians> {
    let ds = &inputs.dataset;
    let frames = ds.frames();
    let m = cfg.max_frames.min(frames.len());
    let pick: Vec<usize> = (0..m).map(|j| j * frames.len() / m).collect();
    let bar = log.bar(pick.len() as u64, "loading RGB-D for initialisation");
    let mut loaded = Vec::with_capacity(pick.len());
    for &i in &pick {
        let f = &frames[i];
        let color = ds.load_color(f)?;
        let depth = ds.load_depth_in_colour(f)?.with_context(|| format!("{}: no depth", f.name))?;
        loaded.push((color, depth, inputs.poses[i]));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let ck = ds.color_camera();
    let rgbd: Vec<RgbdFrame> = loaded
        .iter()
        .map(|(c, d, pose)| RgbdFrame {
            color: c.as_raw(),
            color_size: c.dimensions(),
            color_k: ck.pinhole,
            depth: &d.metres,
            depth_size: (d.width, d.height),
            depth_k: ck.pinhole,
            pose: *pose,
        })
        .collect();
    let (g, stats) = init_from_rgbd(&rgbd, &cfg.options)?;
    log.line(format!(
        "gaussians: {} initialised from {} RGB-D frames ({} points, voxel {:.3} m; {} floaters carved)",
        stats.gaussians, stats.frames, stats.points, stats.voxel_size, stats.carved
    ));
    Ok(g)
}
