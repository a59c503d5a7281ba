//! `plumb-build train-gaussians`: plumb's own 3DGS training (plumb-gs-train) on a dataset
//! folder with RGB-D and poses: RGB-D initialisation, optimisation, INRIA PLY out. Every K-th
//! frame is held out and the PSNR on those frames is reported before and after training.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use plumb_dataset::Dataset;
use plumb_gs_train::{Setup, TrainOptions};

use crate::build::Log;
use crate::build::gaussians::{CHECKPOINT_FILE, train_resumable};

/// Arguments of `plumb-build train-gaussians`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset folder (colour, depth, poses, intrinsics).
    #[arg(long)]
    pub dataset: PathBuf,
    /// The PLY to write (INRIA layout).
    #[arg(long)]
    pub out: PathBuf,
    /// TOML file of training options: plumb-gs-train's `TrainOptions` at the top level (the
    /// builder's `[gaussians.train]`), `[init]` and `[render]` tables; unknown keys are errors.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Optimisation steps (overrides the config).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Hold out every K-th frame (0: none; overrides the config).
    #[arg(long)]
    pub holdout: Option<usize>,
    /// Train at 1/N of the colour resolution (overrides the config).
    #[arg(long)]
    pub downscale: Option<u32>,
    /// Keep a resumable checkpoint here every `checkpoint_every` steps (created if missing): run
    /// again with the same folder, dataset and settings and a killed run continues where it
    /// stopped; a damaged checkpoint is said and ignored. Removed when the PLY is written.
    #[arg(long)]
    pub checkpoint_dir: Option<PathBuf>,
    /// Write the run's numbers (PSNR before / after, times, counts) as JSON.
    #[arg(long)]
    pub report: Option<PathBuf>,
}

/// Reads `--config`: the top level is [`TrainOptions`], `[init]` and `[render]` are the
/// initialisation's and the rasteriser's settings ([`Setup`]); unknown keys are errors.
pub fn load_config(path: &Path) -> anyhow::Result<(Setup, TrainOptions)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let err = |what: &str, e: toml::de::Error| anyhow::anyhow!("{}: {what}{}", path.display(), e.message().trim().replace('\n', " "));
    let mut table: toml::Table = toml::from_str(&text).map_err(|e| err("", e))?;
    let mut setup = Setup::default();
    if let Some(v) = table.remove("init") {
        setup.init = v.try_into().map_err(|e| err("init: ", e))?;
    }
    if let Some(v) = table.remove("render") {
        setup.render = v.try_into().map_err(|e| err("render: ", e))?;
    }
    let opts = toml::Value::Table(table).try_into().map_err(|e| err("", e))?;
    Ok((setup, opts))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let (setup, mut opts) = match &args.config {
        Some(p) => load_config(p)?,
        None => (Setup::default(), TrainOptions::default()),
    };
    if let Some(n) = args.iterations {
        opts.iterations = n;
    }
    if let Some(k) = args.holdout {
        opts.holdout = k;
    }
    if let Some(s) = args.downscale {
        opts.downscale = s;
    }
    let where_ = args.config.as_ref().map(|p| format!("{}: ", p.display())).unwrap_or_default();
    opts.validate().map_err(|e| anyhow::anyhow!("{where_}{e}"))?;
    setup.validate().map_err(|e| anyhow::anyhow!("{where_}{e}"))?;
    if args.out.extension().and_then(|e| e.to_str()) != Some("ply") {
        bail!("--out {}: expected a .ply file", args.out.display());
    }
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty())
        && !parent.is_dir()
    {
        bail!("--out {}: folder {} does not exist", args.out.display(), parent.display());
    }
    let ds = Dataset::open(&args.dataset).with_context(|| format!("dataset {}", args.dataset.display()))?;
    ds.validate().with_context(|| format!("dataset {}", args.dataset.display()))?;
    if !ds.has_poses() || !ds.has_depth() {
        bail!("dataset {}: training needs a pose and a depth image for every frame", args.dataset.display());
    }
    let checkpoint = match &args.checkpoint_dir {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("--checkpoint-dir {}", d.display()))?;
            Some(d.join(CHECKPOINT_FILE))
        }
        None => None,
    };
    let log = Log::new(false);
    let (g, report, _) = train_resumable(&ds, &setup, &opts, checkpoint.as_deref(), &log, "train-gaussians")?;
    plumb_gaussians::write_ply(&g, &args.out).with_context(|| format!("writing {}", args.out.display()))?;
    if let Some(p) = &checkpoint {
        let _ = std::fs::remove_file(p);
    }
    eprintln!("train-gaussians: wrote {}", args.out.display());
    if let Some(path) = &args.report {
        let json = serde_json::json!({ "options": opts, "setup": setup, "report": report });
        std::fs::write(path, serde_json::to_string_pretty(&json)?).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
