//! Stage 1: the Gaussians, read from the PLY or initialised from the dataset's RGB-D.
//! Cached as a PLY keyed by the inputs and the initialisation settings.

use anyhow::Context;
use plumb_gaussians::{Gaussians, RgbdFrame, init_from_rgbd, read_ply, write_ply};

use super::cache::{Cache, Key, KeyBuilder};
use super::config::BuildConfig;
use super::input::Inputs;
use super::{Log, StageOutcome};

pub struct GaussianMap {
    pub gaussians: Gaussians,
    pub key: Key,
    /// "ply" or "rgbd-init".
    pub source: &'static str,
    pub outcome: StageOutcome,
}

pub fn run(inputs: &Inputs, cfg: &BuildConfig, cache: &Cache, log: &Log) -> anyhow::Result<GaussianMap> {
    let mut kb = KeyBuilder::new("gaussians", 1).key(inputs.key);
    if inputs.ply.is_none() {
        kb = kb.config(&cfg.init).config(&cfg.gaussians);
    }
    let key = kb.finish();
    let dir = cache.stage_dir("gaussians", key)?;
    let cached = dir.join("gaussians.ply");
    let source = if inputs.ply.is_some() { "ply" } else { "rgbd-init" };
    if cached.is_file() {
        let g = read_ply(&cached).with_context(|| format!("{}: damaged build-cache file (delete it)", cached.display()))?;
        log.line(format!("gaussians: {} from the cache ({})", g.len(), cached.display()));
        return Ok(GaussianMap { gaussians: g, key, source, outcome: StageOutcome::Cached });
    }
    let g = match &inputs.ply {
        Some(p) => read_ply(p).with_context(|| format!("{}", p.display()))?,
        None => init(inputs, cfg, log)?,
    };
    anyhow::ensure!(!g.is_empty(), "the Gaussian map is empty");
    let tmp = dir.join(format!("gaussians.ply.tmp-{}", std::process::id()));
    write_ply(&g, &tmp).context("writing the Gaussians to the build cache")?;
    std::fs::rename(&tmp, &cached).with_context(|| format!("{}", cached.display()))?;
    Ok(GaussianMap { gaussians: g, key, source, outcome: StageOutcome::Computed })
}

fn init(inputs: &Inputs, cfg: &BuildConfig, log: &Log) -> anyhow::Result<Gaussians> {
    let ds = &inputs.dataset;
    let frames = ds.frames();
    let m = cfg.gaussians.init_max_frames.min(frames.len());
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
    let (g, stats) = init_from_rgbd(&rgbd, &cfg.init)?;
    log.line(format!(
        "gaussians: {} initialised from {} RGB-D frames ({} points, voxel {:.3} m)",
        stats.gaussians, stats.frames, stats.points, stats.voxel_size
    ));
    Ok(g)
}
