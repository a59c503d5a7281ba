//! `plumb-build eval`: Ress et al.'s protocol as one command (see `crate::eval`).

use std::collections::BTreeMap;
use std::path::PathBuf;

use plumb_report::{Method, PosesFormat};

use crate::build::{BuildConfig, Log};
use crate::eval::{EvalOptions, find_plumb_run};

/// Arguments of `plumb-build eval`.
#[derive(clap::Args)]
#[command(after_help = "Writes REPORT_DIR/report.md, report.json, cumulative-{rotation,translation}.png, map-<method>.png, \
latency-<method>.png, bundles/ (both bundles and their build reports) and replays/ (each replay's report and poses). \
Example: plumb-build eval --mapping hall/mapping --query hall/query --out hall-report --renders-per-keyframe 5")]
pub struct Args {
    /// The mapping run (dataset layout): the keyframes both bundles are built from.
    #[arg(long)]
    pub mapping: PathBuf,
    /// The query run (dataset layout, with frame-XXXXXX.pose.txt ground truth for scoring).
    #[arg(long)]
    pub query: PathBuf,
    /// The report folder (created; an earlier report there is replaced).
    #[arg(long)]
    pub out: PathBuf,
    /// Renders per keyframe of bundle (b) (default: the config's novel_views.per_keyframe, 25 as in Ress et al.).
    #[arg(long)]
    pub renders_per_keyframe: Option<usize>,
    /// Methods to replay, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "hgvl,scr")]
    pub methods: Vec<Method>,
    /// Build configuration (TOML, defaults in configs/builder.toml), for both bundles.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Runtime configuration of the replays (defaults in configs/runtime.toml).
    #[arg(long)]
    pub runtime_config: Option<PathBuf>,
    /// Replay every n-th query frame (all methods).
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// Replay every n-th query frame with HGVL (default: --every); HGVL costs about 10x SCR per frame.
    #[arg(long)]
    pub hgvl_every: Option<usize>,
    /// Replay at most this many frames per method and bundle.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Format of the estimated trajectories in replays/.
    #[arg(long, value_enum, default_value = "plumb")]
    pub poses_format: PosesFormat,
    /// The plumb-run binary (default: beside plumb-build, else on PATH).
    #[arg(long)]
    pub plumb_run: Option<PathBuf>,
    /// No progress output, only the summary.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.every >= 1 && args.hgvl_every != Some(0), "--every and --hgvl-every must be at least 1");
    anyhow::ensure!(args.limit != Some(0), "--limit must be at least 1");
    let mut methods = args.methods.clone();
    methods.sort();
    methods.dedup();
    anyhow::ensure!(!methods.is_empty(), "--methods: name at least one of hgvl, scr");
    let cfg = BuildConfig::from_command_line(args.config.as_deref(), args.renders_per_keyframe)?;
    anyhow::ensure!(cfg.novel_views.per_keyframe >= 1, "bundle (b) needs renders: --renders-per-keyframe must be at least 1");
    anyhow::ensure!(
        !methods.contains(&Method::Scr) || cfg.scr.enabled,
        "--methods scr, but the build config disables SCR ([scr] enabled = false): drop scr from --methods or enable it"
    );
    let plumb_run = find_plumb_run(args.plumb_run.as_deref())?;
    let every = methods.iter().map(|&m| (m, if m == Method::Hgvl { args.hgvl_every.unwrap_or(args.every) } else { args.every })).collect::<BTreeMap<_, _>>();
    let opts = EvalOptions {
        mapping: args.mapping,
        query: args.query,
        out: args.out,
        build_config: cfg,
        build_config_path: args.config,
        runtime_config: args.runtime_config,
        methods,
        every,
        limit: args.limit,
        poses_format: args.poses_format,
        plumb_run,
        quiet: args.quiet,
    };
    let log = Log::new(args.quiet);
    let report = crate::eval::run(&opts, &log)?;
    out!("{}", crate::eval::summary(&report, &opts.out))?;
    Ok(())
}
