//! `plumb-build train-gaussians`: plumb's own 3DGS training (plumb-gs-train) on a dataset
//! folder with RGB-D and poses: RGB-D initialisation, optimisation, INRIA PLY out. Every K-th
//! frame is held out and the PSNR on those frames is reported before and after training.

use std::path::PathBuf;

use anyhow::{Context, bail};
use plumb_dataset::Dataset;
use plumb_gs_train::{TrainOptions, train};

/// Arguments of `plumb-build train-gaussians`.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset folder (colour, depth, poses, intrinsics).
    #[arg(long)]
    pub dataset: PathBuf,
    /// The PLY to write (INRIA layout).
    #[arg(long)]
    pub out: PathBuf,
    /// TOML file of training options (plumb-gs-train's `TrainOptions`; unknown keys are errors).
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
    /// Write the run's numbers (PSNR before / after, times, counts) as JSON.
    #[arg(long)]
    pub report: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut opts = match &args.config {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str::<TrainOptions>(&text).map_err(|e| anyhow::anyhow!("{}: {}", p.display(), e.message()))?
        }
        None => TrainOptions::default(),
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
    opts.validate()?;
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
    let iterations = opts.iterations;
    let (g, report) = train(&ds, &opts, |p| {
        eprintln!(
            "train-gaussians: step {}/{iterations}  loss {:.4}  train PSNR {:.2} dB  {} Gaussians  SH {}  {:.0} s",
            p.iteration, p.loss, p.train_psnr, p.gaussians, p.sh_degree, p.seconds
        )
    })?;
    plumb_gaussians::write_ply(&g, &args.out).with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!(
        "train-gaussians: {} train / {} held-out views at {}x{}; held-out PSNR {:.2} -> {:.2} dB, depth L1 {:.3} -> {:.3} m; {} -> {} Gaussians; init {:.0} s, training {:.0} s; wrote {}",
        report.train_views,
        report.heldout_views,
        report.width,
        report.height,
        report.heldout_psnr_init,
        report.heldout_psnr,
        report.heldout_depth_l1_init,
        report.heldout_depth_l1,
        report.initial_gaussians,
        report.final_gaussians,
        report.init_seconds,
        report.train_seconds,
        args.out.display()
    );
    if let Some(path) = &args.report {
        let json = serde_json::json!({ "options": opts, "report": report });
        std::fs::write(path, serde_json::to_string_pretty(&json)?).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
