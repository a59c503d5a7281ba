//! `plumb-build build`: keyframes (+ Gaussians) to one deployable bundle (see `crate::build`).

use std::path::PathBuf;

use anyhow::Context;

use crate::build::{BuildArgs, BuildConfig, Log};

/// Arguments of `plumb-build build`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset folder (7-Scenes layout) with the keyframes: colour, poses, optional depth.
    #[arg(long)]
    pub dataset: PathBuf,
    /// A trained 3DGS PLY (what `[gaussians] source = "ply"` reads). Without it the Gaussians
    /// come from `[gaussians] source`: "rgbd" (the default) initialises them from the dataset's
    /// RGB-D, "train" also trains them (plumb-gs-train, `[gaussians.train]`, resumable). Given
    /// with source "rgbd" (the default) or "ply" it means "ply"; with "train" it is an error.
    #[arg(long)]
    pub gaussians: Option<PathBuf>,
    /// Novel views sampled per keyframe (overrides novel_views.per_keyframe; 0 = keyframes only).
    #[arg(long)]
    pub renders_per_keyframe: Option<usize>,
    /// Planned working locations, one per line `name tx ty tz qx qy qz qw` (camera-to-world,
    /// TUM order; `#` comments): `[work_poses] per_pose` renders are sampled around each, so a
    /// precision fix there has reference views close by. Named `work-<name>-rNNN` in the bundle.
    #[arg(long)]
    pub work_poses: Option<PathBuf>,
    /// Build configuration (TOML, defaults in configs/builder.toml); only differences need be given.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The bundle to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the build summary as JSON here.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// No progress output, only the summary.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = BuildConfig::from_command_line(args.config.as_deref(), args.renders_per_keyframe)?;
    let log = Log::new(args.quiet);
    let build_args = BuildArgs {
        dataset: args.dataset,
        gaussians: args.gaussians,
        out: args.out,
        report: args.report.clone(),
        config: args.config.clone(),
        work_poses: args.work_poses,
    };
    let report = crate::build::run(&build_args, &cfg, &log)?;
    out!("{}", report.table())?;
    if let Some(p) = &args.report {
        std::fs::write(p, serde_json::to_string_pretty(&report)?).with_context(|| format!("{}: writing the report", p.display()))?;
    }
    Ok(())
}
