//! `plumb-run fix`: the precision fix before a critical operation. The robot stands still, K
//! frames are localised with HGVL and fused robustly; the fix is given only when enough frames
//! agree, with the spread the operation can be checked against.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use plumb_dataset::Dataset;
use plumb_geometry::pose::pose_to_tum;
use plumb_hgvl::{FuseOptions, Hgvl, fuse_stationary};

use crate::config::RuntimeConfig;

/// Arguments of `plumb-run fix`.
#[derive(clap::Args)]
pub struct Args {
    /// The site's map bundle.
    #[arg(long)]
    pub bundle: PathBuf,
    /// A dataset-layout folder holding the frames taken while standing still.
    #[arg(long)]
    pub sequence: PathBuf,
    /// Frame names to use (e.g. frame-000010,frame-000011); default: the first --count frames.
    #[arg(long, value_delimiter = ',')]
    pub frames: Vec<String>,
    /// Frames to fuse when --frames is not given.
    #[arg(long, default_value_t = 3)]
    pub count: usize,
    /// A frame agrees with the fix within this rotation (degrees)...
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub max_rot_deg: f64,
    /// ... and this translation (metres).
    #[arg(long, default_value_t = 0.03, allow_negative_numbers = true)]
    pub max_trans_m: f64,
    /// Runtime settings (configs/runtime.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Exit 0 with the fix, 1 when the frames give no fix (too few localised or they disagree),
/// 2 (from main) for bad input.
/// Fewest frames a fix fuses: one frame agrees with itself, so its "spread" would say nothing.
pub const MIN_FRAMES: usize = 2;
/// Most frames a fix fuses.
pub const MAX_FRAMES: usize = 1000;

/// Every command-line number, before any work.
fn check_args(args: &Args) -> anyhow::Result<()> {
    crate::cmd::checks::positive("--max-rot-deg", args.max_rot_deg, 180.0)?;
    crate::cmd::checks::positive("--max-trans-m", args.max_trans_m, 100.0)?;
    if args.frames.is_empty() {
        anyhow::ensure!((MIN_FRAMES..=MAX_FRAMES).contains(&args.count), "--count {}: must be {MIN_FRAMES}..={MAX_FRAMES} frames", args.count);
    } else {
        if let Some((i, n)) = args.frames.iter().enumerate().find(|(i, n)| args.frames[..*i].contains(n)) {
            anyhow::bail!("--frames: {n} is given twice (frame {} of the list); a fix needs distinct frames", i + 1);
        }
        anyhow::ensure!(
            (MIN_FRAMES..=MAX_FRAMES).contains(&args.frames.len()),
            "--frames: {} frame(s) given, a fix needs {MIN_FRAMES}..={MAX_FRAMES} distinct frames",
            args.frames.len()
        );
    }
    Ok(())
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    check_args(&args)?;
    let cfg = RuntimeConfig::load(args.config.as_deref())?;
    let ds = Dataset::open(&args.sequence)?;
    for s in ds.skipped() {
        eprintln!("plumb-run: warning: {s}");
    }
    let camera = *ds.color_camera();
    let frames: Vec<_> = if args.frames.is_empty() {
        anyhow::ensure!(
            ds.frames().len() >= args.count,
            "{}: --count {} but the sequence has {} frame(s)",
            args.sequence.display(),
            args.count,
            ds.frames().len()
        );
        ds.frames().iter().take(args.count).collect()
    } else {
        args.frames
            .iter()
            .map(|n| ds.frames().iter().find(|f| &f.name == n).ok_or_else(|| anyhow::anyhow!("{}: no frame {n}", args.sequence.display())))
            .collect::<anyhow::Result<_>>()?
    };
    let t = Instant::now();
    let map = crate::localiser::load_map(&args.bundle)?;
    let mut hgvl = Hgvl::open(&map, &cfg.hgvl)?;
    let mut poses = Vec::new();
    let mut per_frame = Vec::new();
    for f in &frames {
        let img = ds.load_color(f)?;
        anyhow::ensure!(
            img.width() == camera.width && img.height() == camera.height,
            "{}: frame is {}x{}, the camera {}x{}",
            f.color_path.display(),
            img.width(),
            img.height(),
            camera.width,
            camera.height
        );
        let rgb = plumb_features::RgbImage::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw())?;
        let r = hgvl.localise(&rgb, &camera, None).with_context(|| format!("{}", f.color_path.display()))?;
        let failure = r.outcome.no_pose().map(|reason| reason.to_string());
        per_frame.push(serde_json::json!({"name": f.name, "localized": r.pose().is_some(), "inliers": r.inliers, "failure": failure}));
        if let Some(p) = r.pose() {
            poses.push((f.name.clone(), p));
        }
    }
    let elapsed_ms = t.elapsed().as_secs_f64() * 1e3;
    let opts = FuseOptions { max_rot_deg: args.max_rot_deg, max_trans_m: args.max_trans_m, ..FuseOptions::default() };
    let only: Vec<_> = poses.iter().map(|p| p.1).collect();
    // Enough frames must be localised at all before they can agree.
    let enough = poses.len() * 2 > frames.len();
    let fused = if enough {
        fuse_stationary(&only, &opts).map_err(|e| e.to_string())
    } else {
        Err(format!("only {} of {} frames localised", poses.len(), frames.len()))
    };
    let out = match &fused {
        Ok(f) => serde_json::json!({
            "fix": true,
            "pose_tum": pose_to_tum(&f.pose),
            "spread_rot_deg": f.spread_rot_deg,
            "spread_trans_m": f.spread_trans_m,
            "used": f.used.iter().map(|&i| poses[i].0.clone()).collect::<Vec<_>>(),
            "rejected": f.rejected.iter().map(|&i| poses[i].0.clone()).collect::<Vec<_>>(),
            "frames": per_frame,
            "elapsed_ms": elapsed_ms,
        }),
        Err(reason) => serde_json::json!({"fix": false, "reason": reason, "frames": per_frame, "elapsed_ms": elapsed_ms}),
    };
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&out)?)?;
    } else {
        match &fused {
            Ok(f) => {
                let [tx, ty, tz, qx, qy, qz, qw] = pose_to_tum(&f.pose);
                outln!("fix         {tx:.4} {ty:.4} {tz:.4}  q {qx:.6} {qy:.6} {qz:.6} {qw:.6} (camera-to-world)")?;
                outln!(
                    "spread      {:.3} deg, {:.2} cm over {} frames ({} rejected)",
                    f.spread_rot_deg,
                    f.spread_trans_m * 100.0,
                    f.used.len(),
                    f.rejected.len()
                )?;
            }
            Err(reason) => outln!("no fix      {reason}")?,
        }
        outln!("time        {elapsed_ms:.0} ms for {} frames", frames.len())?;
    }
    Ok(if fused.is_ok() { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
