//! `plumb-run replay`: localise every frame of a recorded sequence in order, as the robot would,
//! and score the poses when the sequence has ground truth.
//!
//! Ground truth is read only after a frame is localised, for scoring (and for `--prior gt-noise`,
//! which stands in for the motion model's prediction); the localiser never sees it otherwise.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{UnitQuaternion, Vector3};
use plumb_dataset::Dataset;
use plumb_geometry::Pose;
use plumb_geometry::metrics::{PoseErrors, accuracy_report, pose_errors};
use plumb_geometry::stats::LatencySummary;
use rand::{Rng, SeedableRng};

use crate::cmd::checks;
use crate::cmd::poses_format::PosesWriter;
use crate::config::RuntimeConfig;
use crate::localiser::{FrameInput, Localised, Localiser};

pub use plumb_report::{FrameReport, Method, PriorKind};

/// The report `--report` writes (the typed contract in plumb-report).
pub type Report = plumb_report::ReplayReport<RuntimeConfig>;

/// Arguments of `plumb-run replay`.
#[derive(clap::Args)]
pub struct Args {
    /// The site's map bundle.
    #[arg(long)]
    pub bundle: PathBuf,
    /// A dataset-layout folder (frame-XXXXXX.color.png, camera-intrinsics.txt, optional
    /// frame-XXXXXX.pose.txt for scoring).
    #[arg(long)]
    pub sequence: PathBuf,
    #[arg(long, value_enum)]
    pub method: Method,
    #[arg(long, value_enum, default_value = "none")]
    pub prior: PriorKind,
    /// Standard deviation of the prior's position noise per axis, metres (gt-noise).
    #[arg(long, default_value_t = 0.3, allow_negative_numbers = true)]
    pub prior_noise_m: f64,
    /// Standard deviation of the prior's rotation noise per axis, degrees (gt-noise).
    #[arg(long, default_value_t = 5.0, allow_negative_numbers = true)]
    pub prior_noise_deg: f64,
    /// Seed of the prior noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write the estimated pose of every localised frame (failed frames are left out), in
    /// --poses-format.
    #[arg(long)]
    pub poses_out: Option<PathBuf>,
    /// plumb: `name tx ty tz qx qy qz qw` (camera-to-world); tum: `timestamp tx ty tz qx qy qz
    /// qw` (the dataset's timestamps, else the frame index); colmap: images.txt lines
    /// (world-to-camera, camera 1, the colour file's name).
    #[arg(long, value_enum, default_value = "plumb")]
    pub poses_format: super::poses_format::PosesFormat,
    /// Write the report (accuracy, latency, per frame) as JSON.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Runtime settings (configs/runtime.toml lists every one with its default).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Localise only every n-th frame.
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// Stop after this many frames.
    #[arg(long)]
    pub limit: Option<usize>,
    /// With --method scr: after this many frames in a row without an SCR pose, HGVL localises
    /// the next one without a prior and its pose becomes SCR's prior, as `plumb-run serve`
    /// escalates (`[serve] lost_frames_to_escalate`), again on every frame while it finds none
    /// (the live worker runs HGVL beside the loop, here it takes the frame); such frames are
    /// marked `escalated` and their latency is HGVL's. 0: never.
    #[arg(long, default_value_t = 0)]
    pub escalate_after: usize,
    /// Hand the frames over at this rate, as a camera would (frames per second; 0: each as soon
    /// as the last is localised). With `[track] enabled` the guided fix runs beside the frames
    /// and is taken up a fixed number of frames later, so an unpaced replay waits for it and
    /// shows a frame time the robot does not see; the poses are the same either way.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub pace_fps: f64,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// The localisers of a replay, on one shared map.
struct Localisers {
    /// The method's.
    main: Box<dyn Localiser>,
    /// With `--escalate-after`: the HGVL that takes over when SCR is lost.
    escalation: Option<Box<dyn Localiser>>,
    /// How long reading and checking the bundle took, ms.
    bundle_open_ms: f64,
}

fn open_localisers(args: &Args, cfg: &RuntimeConfig) -> anyhow::Result<Localisers> {
    let t = Instant::now();
    let map = crate::localiser::load_map(&args.bundle)?;
    let bundle_open_ms = t.elapsed().as_secs_f64() * 1e3;
    let hgvl = |map| -> anyhow::Result<Box<dyn Localiser>> { Ok(Box::new(crate::localiser::hgvl::HgvlLocaliser::open(map, &cfg.hgvl)?)) };
    let localiser: Box<dyn Localiser> = match args.method {
        Method::Hgvl => hgvl(&map)?,
        Method::Scr => Box::new(crate::localiser::scr::ScrLocaliser::open(&map, &cfg.scr, &cfg.hgvl, &cfg.track)?),
    };
    let escalation = if args.escalate_after > 0 { Some(hgvl(&map)?) } else { None };
    Ok(Localisers { main: localiser, escalation, bundle_open_ms })
}

fn noisy(gt: &Pose, sigma_m: f64, sigma_deg: f64, rng: &mut impl Rng) -> Pose {
    let mut normal = || {
        // Box-Muller: rand's core crate has no normal distribution.
        let (u, v): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    };
    let dt = Vector3::new(normal(), normal(), normal()) * sigma_m;
    let dr = Vector3::new(normal(), normal(), normal()) * sigma_deg.to_radians();
    let mut p = *gt;
    p.translation.vector += dt;
    p.rotation = UnitQuaternion::from_scaled_axis(dr) * p.rotation;
    p
}

/// Every command-line value and output path, before any work.
fn check_args(args: &Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.every >= 1, "--every must be at least 1");
    anyhow::ensure!(args.limit != Some(0), "--limit must be at least 1");
    anyhow::ensure!(args.escalate_after == 0 || args.method == Method::Scr, "--escalate-after escalates SCR to HGVL: it needs --method scr");
    checks::number_in("--prior-noise-m", args.prior_noise_m, 0.0, 100.0)?;
    checks::number_in("--prior-noise-deg", args.prior_noise_deg, 0.0, 180.0)?;
    checks::number_in("--pace-fps", args.pace_fps, 0.0, 1000.0)?;
    let outputs: Vec<(&str, &std::path::Path)> =
        [("--poses-out", args.poses_out.as_deref()), ("--report", args.report.as_deref())].into_iter().filter_map(|(f, p)| Some((f, p?))).collect();
    checks::outputs(&outputs, &checks::Inputs { bundle: &args.bundle, config: args.config.as_deref(), sequence: &args.sequence })
}

pub fn run(args: Args) -> anyhow::Result<()> {
    check_args(&args)?;
    let cfg = RuntimeConfig::load(args.config.as_deref())?;
    let ds = Dataset::open(&args.sequence)?;
    for s in ds.skipped() {
        eprintln!("plumb-run: warning: {s}");
    }
    let camera = *ds.color_camera();
    let frames: Vec<_> = ds.frames().iter().step_by(args.every).take(args.limit.unwrap_or(usize::MAX)).collect();
    anyhow::ensure!(!frames.is_empty(), "{}: no frames to replay", args.sequence.display());
    if args.prior == PriorKind::GtNoise && !frames.iter().any(|f| f.pose_path.is_some()) {
        anyhow::bail!("{}: --prior gt-noise needs frame-XXXXXX.pose.txt files", args.sequence.display());
    }

    let t = Instant::now();
    let Localisers { main: mut localiser, mut escalation, bundle_open_ms } = open_localisers(&args, &cfg)?;
    let setup_ms = t.elapsed().as_secs_f64() * 1e3;
    let setup_rss_mib = plumb_report::memory::rss_mib();

    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new(frames.len() as u64) };
    bar.set_style(ProgressStyle::with_template("{msg:12} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta}").expect("valid template").progress_chars("=> "));
    bar.set_message(localiser.name());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let mut reports = Vec::with_capacity(frames.len());
    let mut errors: Vec<Option<PoseErrors>> = Vec::with_capacity(frames.len());
    let mut poses_out = String::from(args.poses_format.header());
    let mut previous_pose = None;
    let mut lost_in_row = 0;
    let started = Instant::now();
    for (index, f) in frames.iter().enumerate() {
        // Ground truth is only for scoring (and the gt-noise prior): a frame without a readable
        // pose.txt is localised as any other and counted as unscored, never the end of the replay.
        let (gt, unscored) = match ds.load_pose(f) {
            Ok(Some(g)) => (Some(g), None),
            Ok(None) => (None, Some("no pose.txt".to_string())),
            Err(e) => (None, Some(format!("ground truth unreadable: {e}"))),
        };
        let prior = match args.prior {
            PriorKind::None => None,
            PriorKind::GtNoise => gt.map(|g| noisy(&g, args.prior_noise_m, args.prior_noise_deg, &mut rng)),
            PriorKind::Track => previous_pose,
        };
        let escalate = escalation.is_some() && lost_in_row >= args.escalate_after;
        // A frame that cannot be read or has the wrong size is a failed frame, not the end of
        // the replay: the robot's camera can deliver garbage too.
        let (out, latency_ms): (Result<Localised, String>, f64) = match ds.load_color(f) {
            Err(e) => (Err(format!("frame unreadable: {e}")), 0.0),
            Ok(img) if img.width() != camera.width || img.height() != camera.height => {
                (Err(format!("frame is {}x{}, the camera {}x{}", img.width(), img.height(), camera.width, camera.height)), 0.0)
            }
            Ok(img) => {
                // Lost long enough: HGVL takes the frame, without a prior (as the live worker's escalation).
                let (by, prior) = match &mut escalation {
                    Some(hgvl) if escalate => (hgvl, None),
                    _ => (&mut localiser, prior),
                };
                if args.pace_fps > 0.0 {
                    let due = started + std::time::Duration::from_secs_f64(index as f64 / args.pace_fps);
                    std::thread::sleep(due.saturating_duration_since(Instant::now()));
                }
                let t = Instant::now();
                let input = FrameInput { image: &img, camera: &camera, prior };
                let out = by.localise(&input).map_err(|e| format!("bad frame: {e}"));
                let latency_ms = t.elapsed().as_secs_f64() * 1e3;
                // The escalation's fix, tied to map points, is handed to the method's localiser,
                // as the live service hands HGVL's pose to the loop.
                if let (true, Some(hgvl), Ok(Some(fix))) = (escalate, &escalation, out.as_ref().map(Localised::fix))
                    && let Some((anchors, scale)) = hgvl.anchors()
                {
                    localiser.adopt(&input, fix, anchors, scale);
                }
                (out, latency_ms)
            }
        };
        // A frame that could not be read ran nothing (latency 0).
        let escalated = escalate && latency_ms > 0.0;
        let pose = out.as_ref().ok().and_then(Localised::pose);
        // As the live loop: escalate again after each failed attempt while SCR stays lost.
        lost_in_row = if pose.is_some() { 0 } else { lost_in_row + 1 };
        previous_pose = pose;
        let err = match (&pose, &gt) {
            (Some(p), Some(g)) => Some(pose_errors(p, g)),
            _ => None,
        };
        if gt.is_some() {
            errors.push(err);
        }
        if let Some(p) = &pose {
            poses_out.push_str(&args.poses_format.record(index, f, p));
        }
        reports.push(FrameReport {
            name: f.name.clone(),
            localized: pose.is_some(),
            latency_ms,
            inliers: out.as_ref().map_or(0, |o| o.inliers),
            confidence: out.as_ref().map_or(0.0, Localised::confidence),
            failure: match &out {
                Err(flag) => Some(flag.clone()),
                Ok(o) => o.no_pose().map(|r| r.to_string()),
            },
            rot_err_deg: err.map(|e| e.rot_deg),
            trans_err_m: err.map(|e| e.trans_m),
            unscored,
            stages_ms: out.as_ref().map(|o| o.stages.named().map(|(k, v)| (k.to_string(), v)).collect()).unwrap_or_default(),
            details: match (&out, &escalation) {
                (Err(_), _) => serde_json::Value::Null,
                (Ok(_), Some(hgvl)) if escalated => hgvl.details(),
                (Ok(_), _) => localiser.details(),
            },
            escalated,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();

    let latencies: Vec<f64> = reports.iter().filter(|r| r.latency_ms > 0.0).map(|r| r.latency_ms).collect();
    let mut stage_names: Vec<String> = Vec::new();
    for r in &reports {
        for (k, _) in &r.stages_ms {
            if !stage_names.contains(k) {
                stage_names.push(k.clone());
            }
        }
    }
    let stages_ms = stage_names
        .iter()
        .map(|s| {
            let v: Vec<f64> = reports.iter().flat_map(|r| r.stages_ms.iter().filter(|(k, _)| k == s).map(|(_, v)| *v)).collect();
            (s.clone(), LatencySummary::from_samples(&v))
        })
        .collect();
    let acc = (!errors.is_empty()).then(|| accuracy_report(&errors));
    let scored = errors.len();
    let report = Report {
        method: args.method,
        bundle: args.bundle.clone(),
        sequence: args.sequence.clone(),
        prior: args.prior,
        queries: reports.len(),
        localized: reports.iter().filter(|r| r.localized).count(),
        wrong_poses: errors.iter().flatten().filter(|e| e.is_wrong()).count(),
        escalations: reports.iter().filter(|r| r.escalated).count(),
        scored,
        unscored: reports.len() - scored,
        skipped: ds.skipped().iter().map(|s| s.path.display().to_string()).collect(),
        recall: acc.as_ref().map(|a| a.recall.clone()),
        median_rot_deg: acc.as_ref().map(|a| a.median_rot_deg),
        median_trans_m: acc.as_ref().map(|a| a.median_trans_m),
        latency_ms: LatencySummary::from_samples(&latencies),
        stages_ms,
        setup_ms,
        bundle_open_ms: Some(bundle_open_ms),
        setup_rss_mib,
        peak_rss_mib: plumb_report::memory::peak_rss_mib(),
        config: cfg.clone(),
        frames: reports,
    };
    if let Some(path) = &args.poses_out {
        std::fs::write(path, &poses_out).with_context(|| format!("{}", path.display()))?;
    }
    if let Some(path) = &args.report {
        let mut f = std::fs::File::create(path).with_context(|| format!("{}", path.display()))?;
        f.write_all(serde_json::to_string_pretty(&report)?.as_bytes()).with_context(|| format!("{}", path.display()))?;
    }
    out!("{}", table(&report))?;
    Ok(())
}

fn table(r: &Report) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "replay {:?} on {} ({} frames, prior {:?})", r.method, r.sequence.display(), r.queries, r.prior);
    let _ = writeln!(s, "localized   {} of {} ({:.1} %)", r.localized, r.queries, 100.0 * r.localized as f64 / r.queries.max(1) as f64);
    if r.escalations > 0 {
        let by_hgvl = r.frames.iter().filter(|f| f.escalated && f.localized).count();
        let _ = writeln!(s, "escalated   {} frames to HGVL ({by_hgvl} localised by it, {} by SCR)", r.escalations, r.localized - by_hgvl);
    }
    if let Some(recall) = &r.recall {
        if r.unscored == 0 {
            let _ = writeln!(s, "recall (% of all queries, failures count as misses)");
        } else {
            let _ = writeln!(s, "recall (% of the {} scored queries, failures count as misses; {} unscored: no readable pose.txt)", r.scored, r.unscored);
        }
        for t in plumb_geometry::metrics::RECALL_THRESHOLDS {
            let _ = writeln!(s, "  {:14} {:6.1}", t.key, recall.get(t.key).copied().unwrap_or(0.0));
        }
        let f = |v: Option<Option<f64>>, unit: &str, scale: f64| match v.flatten() {
            Some(x) => format!("{:.3} {unit}", x * scale),
            None => "- (half or more failed)".into(),
        };
        let _ = writeln!(s, "median      {} / {}", f(r.median_rot_deg, "deg", 1.0), f(r.median_trans_m, "cm", 100.0));
        let _ = writeln!(s, "wrong poses {} (published, > 10 deg or > 1 m off)", r.wrong_poses);
    } else {
        let _ = writeln!(s, "accuracy    - (no frame has a readable pose.txt; {} unscored)", r.unscored);
    }
    let l = &r.latency_ms;
    let _ = writeln!(s, "latency ms  p50 {:.1}  p95 {:.1}  p99 {:.1}  max {:.1}  (set-up {:.0} ms)", l.p50, l.p95, l.p99, l.max, r.setup_ms);
    if let (Some(open), Some(peak)) = (r.bundle_open_ms, r.peak_rss_mib) {
        let after_setup = r.setup_rss_mib.map(|m| format!(", {m:.0} MiB after set-up")).unwrap_or_default();
        let _ = writeln!(s, "memory      peak {peak:.0} MiB resident{after_setup}; bundle read and checked in {open:.0} ms");
    }
    for (name, l) in &r.stages_ms {
        let _ = writeln!(s, "  {:12} p50 {:8.2}  p95 {:8.2}  max {:8.2}", name, l.p50, l.p95, l.max);
    }
    s
}
