//! `plumb-build synth`: generate the synthetic construction hall (mapping run, query run,
//! scene.toml) with exact ground truth.

use std::path::PathBuf;

use anyhow::Context;
use plumb_synth::{GenerateOptions, Preset, SynthConfig};

/// Arguments of `plumb-build synth`.
#[derive(clap::Args)]
pub struct Args {
    /// World preset: `ci` (about 12 x 8 m, generates in under a minute) or `hall` (50 x 50 m).
    #[arg(long, value_parser = ["ci", "hall"])]
    pub preset: String,
    /// Seed; the output depends only on preset, seed and config.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder: receives mapping/, query/ and scene.toml.
    #[arg(long)]
    pub out: PathBuf,
    /// TOML laid over the preset (any subset of its fields, e.g. `[camera] downscale = 2`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Image downscale factor from the 1920x1080 intrinsics (overrides the config).
    #[arg(long)]
    pub downscale: Option<u32>,
    /// Replace existing mapping/ and query/ folders.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let preset: Preset = args.preset.parse()?;
    let mut cfg = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
            SynthConfig::with_overrides(preset, &text).with_context(|| format!("{}", path.display()))?
        }
        None => SynthConfig::preset(preset),
    };
    if let Some(d) = args.downscale {
        cfg.camera.downscale = d;
    }
    let opts = GenerateOptions { preset, seed: args.seed, out: args.out.clone(), overwrite: args.force };
    let s = plumb_synth::generate(&cfg, &opts)?;
    outln!(
        "synth {} seed {}: {} mapping keyframes, {} queries at {}x{}, {} objects; query to nearest keyframe: median {:.2} m, {:.1} deg",
        preset.name(),
        args.seed,
        s.mapping_frames,
        s.query_frames,
        s.width,
        s.height,
        s.objects,
        s.median_query_distance_m,
        s.median_query_angle_deg
    )?;
    outln!("time: world {:.2} s, mapping {:.2} s, query {:.2} s; wrote {}", s.seconds_world, s.seconds_mapping, s.seconds_query, args.out.display())?;
    Ok(())
}
