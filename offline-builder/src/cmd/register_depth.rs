//! `plumb-build register-depth`: estimate a dataset's depth-to-colour extrinsic
//! (`depth.colour_from_depth`) by aligning the depth images' object outlines with the colour
//! images' edges, and optionally write it into the dataset's dataset.toml.

use std::path::PathBuf;

use anyhow::{Context, bail};
use plumb_dataset::{Dataset, PoseCamera, pose_to_rows};
use plumb_geometry::Pose;
use serde_json::json;

use crate::build::Log;
use crate::depth_registration::{EdgeFrame, Registration, RegistrationOptions, alignment_cost, colour_edge_distance, estimate};

/// Whose poses a dataset's pose files hold.
#[derive(clap::ValueEnum, Clone, Copy, PartialEq, Eq)]
pub enum PosesOf {
    Colour,
    Depth,
}

/// Arguments of `plumb-build register-depth`.
///
/// Warps each sampled frame's depth into the colour camera under a candidate extrinsic and
/// scores how far the depth jumps (object outlines) land from the colour image's edges; a
/// pattern search finds the extrinsic with the lowest score. The evidence is within each frame,
/// so errors of the poses do not enter. Prints the score of co-located cameras, of the fit and
/// of dataset.toml's current value, the fit on the even and the odd frames alone
/// (repeatability), and the dataset.toml lines.
#[derive(clap::Args)]
pub struct Args {
    /// Dataset folder with colour, depth, camera-intrinsics.txt (and depth-intrinsics.txt when
    /// the depth camera has its own).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Frames to use, spread over the run.
    #[arg(long, default_value_t = 24)]
    pub frames: usize,
    /// Fit the rotation between the cameras too (6 parameters); by default only the offset (3),
    /// since a small rotation trades off against an error of the colour camera's principal point.
    #[arg(long)]
    pub with_rotation: bool,
    /// Start from dataset.toml's `depth.colour_from_depth` instead of co-located cameras (the
    /// rotation then stays at its value unless --with-rotation).
    #[arg(long)]
    pub from_current: bool,
    /// Only score co-located cameras and dataset.toml's extrinsic; fit nothing.
    #[arg(long, conflicts_with_all = ["write", "with_rotation", "from_current"])]
    pub score_only: bool,
    /// With --write: whose poses the pose files hold, written as `[poses] camera` (default:
    /// dataset.toml's, colour when absent). 7-Scenes and kitchen50: depth (KinectFusion tracked
    /// the depth camera).
    #[arg(long, value_enum)]
    pub poses_of: Option<PosesOf>,
    /// Write the fitted extrinsic (and `[poses] camera`) into DATASET/dataset.toml.
    #[arg(long)]
    pub write: bool,
    /// Write the numbers as JSON here.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let log = Log::new(args.quiet);
    let ds = Dataset::open(&args.dataset)?;
    ds.validate()?;
    if !ds.has_depth() {
        bail!("{}: every frame needs a depth image to register depth to colour", args.dataset.display());
    }
    anyhow::ensure!(args.frames >= 1, "--frames {}: expected at least 1", args.frames);
    let opts = RegistrationOptions { fit_rotation: args.with_rotation, ..Default::default() };
    let all = ds.frames();
    let picked: Vec<usize> = (0..args.frames.min(all.len())).map(|k| k * all.len() / args.frames.min(all.len())).collect();
    let bar = log.bar(picked.len() as u64, "register-depth: colour edges");
    let mut frames = Vec::with_capacity(picked.len());
    for &i in &picked {
        let f = &all[i];
        let depth = ds.load_depth_m(f)?.with_context(|| format!("{}: no depth", f.name))?;
        let rgb = ds.load_color(f)?;
        frames.push(EdgeFrame { depth, edge_distance: colour_edge_distance(&rgb, opts.edge_share, opts.cap_px) });
        bar.inc(1);
    }
    bar.finish_and_clear();

    let depth_k = ds.depth_camera().map(|c| c.pinhole).unwrap_or(ds.color_camera().pinhole);
    let colour = *ds.color_camera();
    let start = match ds.colour_from_depth() {
        Some(t) if args.from_current => *t,
        None if args.from_current => bail!("--from-current: {} has no depth.colour_from_depth", args.dataset.join(plumb_dataset::DATASET_TOML_FILE).display()),
        _ => Pose::identity(),
    };
    let colocated = alignment_cost(&frames, &depth_k, &colour, &Pose::identity(), &opts).0;
    let current = ds.colour_from_depth().map(|t| alignment_cost(&frames, &depth_k, &colour, t, &opts).0);
    if args.score_only {
        outln!(
            "register-depth: mean distance of depth outlines to colour edges over {} frames: co-located {colocated:.2} px{}",
            frames.len(),
            current.map(|c| format!(", dataset.toml {c:.2} px")).unwrap_or_default()
        )?;
        return Ok(());
    }
    log.line(format!("register-depth: {} frames, pattern search over {} parameters", frames.len(), if opts.fit_rotation { 6 } else { 3 }));
    let fit = estimate(&frames, &depth_k, &colour, &start, &opts)?;
    // The same fit on the even and on the odd frames alone: how repeatable it is.
    let halves: Vec<Option<Registration>> = (0..2)
        .map(|h| {
            let half: Vec<EdgeFrame> = frames
                .iter()
                .enumerate()
                .filter(|(i, _)| i % 2 == h)
                .map(|(_, f)| EdgeFrame { depth: f.depth.clone(), edge_distance: f.edge_distance.clone() })
                .collect();
            estimate(&half, &depth_k, &colour, &start, &opts).ok()
        })
        .collect();

    outln!(
        "register-depth: mean distance of depth outlines to colour edges: co-located {colocated:.2} px{}, fitted {:.2} px ({} outline pixels, {} evaluations)",
        current.map(|c| format!(", dataset.toml {c:.2} px")).unwrap_or_default(),
        fit.cost_fit_px,
        fit.edge_pixels,
        fit.evaluations
    )?;
    outln!("  fit:        {}", describe(&fit.colour_from_depth))?;
    for (h, half) in halves.iter().enumerate() {
        let name = if h == 0 { "even frames" } else { "odd frames " };
        match half {
            Some(f) => outln!("  {name}: {} ({:.2} px)", describe(&f.colour_from_depth), f.cost_fit_px)?,
            None => outln!("  {name}: too few outlines for a fit")?,
        }
    }
    let rows = pose_to_rows(&fit.colour_from_depth);
    let poses_of = match args.poses_of {
        Some(PosesOf::Colour) => PoseCamera::Colour,
        Some(PosesOf::Depth) => PoseCamera::Depth,
        None => ds.meta().poses.camera,
    };
    let snippet = toml::to_string(&json!({"depth": {"colour_from_depth": rows}, "poses": {"camera": poses_of}}))?;
    outln!("dataset.toml:\n{snippet}")?;
    if args.write {
        let mut meta = ds.meta().clone();
        meta.depth.colour_from_depth = Some(rows);
        meta.poses.camera = poses_of;
        meta.write(&args.dataset)?;
        outln!("wrote {}", args.dataset.join(plumb_dataset::DATASET_TOML_FILE).display())?;
    }
    if let Some(path) = &args.report {
        let half_json =
            |f: &Option<Registration>| f.as_ref().map(|f| json!({"colour_from_depth": pose_to_rows(&f.colour_from_depth), "cost_px": f.cost_fit_px}));
        let out = json!({
            "dataset": args.dataset, "frames": frames.len(), "fit_rotation": opts.fit_rotation,
            "cost_colocated_px": colocated, "cost_dataset_toml_px": current, "cost_start_px": fit.cost_start_px, "cost_fit_px": fit.cost_fit_px,
            "edge_pixels": fit.edge_pixels, "colour_from_depth": rows,
            "even_frames": half_json(&halves[0]), "odd_frames": half_json(&halves[1]),
        });
        std::fs::write(path, serde_json::to_string_pretty(&out)?).with_context(|| format!("{}", path.display()))?;
    }
    Ok(())
}

/// "translation (x, y, z) cm, rotation (x, y, z) deg" of an extrinsic.
fn describe(t: &Pose) -> String {
    let (v, r) = (t.translation.vector * 100.0, t.rotation.scaled_axis().map(f64::to_degrees));
    format!("translation ({:+.2}, {:+.2}, {:+.2}) cm, rotation ({:+.3}, {:+.3}, {:+.3}) deg", v.x, v.y, v.z, r.x, r.y, r.z)
}
