//! Stage 1: the Gaussians, read from the PLY or initialised from the dataset's RGB-D.
//! Cached as a PLY keyed by the inputs and the initialisation settings.

use anyhow::Context;
use plumb_gaussians::{Gaussians, InitOptions, RgbdFrame, init_from_rgbd, read_ply_bytes, write_ply_bytes};
use serde::Serialize;

use super::cache::{Key, KeyBuilder, read_usable, write_entry};
use super::input::Inputs;
use super::{Log, StageContext, StageOutcome};

/// What this stage reads from the build configuration: the RGB-D initialisation settings, or
/// nothing when a PLY is given (its cache key hashes all of it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Config {
    pub init: Option<InitConfig>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InitConfig {
    /// At most this many keyframes (evenly spread).
    pub max_frames: usize,
    pub options: InitOptions,
}

pub struct GaussianMap {
    pub gaussians: Gaussians,
    pub key: Key,
    /// "ply" or "rgbd-init".
    pub source: &'static str,
    pub outcome: StageOutcome,
}

/// The stage's cache key: its slice and the inputs (the PLY, or the RGB-D frames).
pub fn key(cfg: &Config, inputs: Key) -> Key {
    KeyBuilder::new("gaussians", 2).config(cfg).key(inputs).finish()
}

pub fn run(cfg: &Config, inputs: &Inputs, ctx: &StageContext) -> anyhow::Result<GaussianMap> {
    let key = key(cfg, inputs.key);
    let dir = ctx.cache.stage_dir("gaussians", key)?;
    let cached = dir.join("gaussians.ply");
    let source = if inputs.ply.is_some() { "ply" } else { "rgbd-init" };
    if let Some(g) = read_usable(&cached, ctx.log, |b| Ok(read_ply_bytes(b)?)) {
        ctx.log.line(format!("gaussians: {} from the cache ({})", g.len(), cached.display()));
        return Ok(GaussianMap { gaussians: g, key, source, outcome: StageOutcome::Cached });
    }
    let g = match (&inputs.ply, &cfg.init) {
        (Some(p), _) => plumb_gaussians::read_ply(p)?,
        (None, Some(init_cfg)) => init(inputs, init_cfg, ctx.log)?,
        (None, None) => anyhow::bail!("no PLY and no initialisation settings"),
    };
    anyhow::ensure!(!g.is_empty(), "the Gaussian map is empty");
    write_entry(&cached, &write_ply_bytes(&g)).context("writing the Gaussians to the build cache")?;
    Ok(GaussianMap { gaussians: g, key, source, outcome: StageOutcome::Computed })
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
        let depth = ds.load_depth_m(f)?.with_context(|| format!("{}: no depth", f.name))?;
        loaded.push((color, depth, inputs.poses[i]));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let ck = ds.color_camera();
    let dk = ds.depth_camera().map(|c| c.pinhole).unwrap_or(ck.pinhole);
    let rgbd: Vec<RgbdFrame> = loaded
        .iter()
        .map(|(c, d, pose)| RgbdFrame {
            color: c.as_raw(),
            color_size: c.dimensions(),
            color_k: ck.pinhole,
            depth: &d.metres,
            depth_size: (d.width, d.height),
            depth_k: dk,
            pose: *pose,
        })
        .collect();
    let (g, stats) = init_from_rgbd(&rgbd, &cfg.options)?;
    log.line(format!(
        "gaussians: {} initialised from {} RGB-D frames ({} points, voxel {:.3} m)",
        stats.gaussians, stats.frames, stats.points, stats.voxel_size
    ));
    Ok(g)
}
