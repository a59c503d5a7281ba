//! plumb-scr-bench: the SCR per-frame cost and, where the sequence has poses, its accuracy.
//!
//! Opens a bundle's SCR sections, decodes the frames of a dataset-layout folder once, then
//! localises `--frames` frames (cycling through the sequence; the first `--warmup` frames are
//! not timed) and writes JSON: p50 / p99 / max of resample, encoder, head, RANSAC and total,
//! and the recall at Ress et al.'s thresholds over the first pass through the sequence.
//!
//!     plumb-scr-bench --bundle site.plumb --sequence query/ --frames 300 --out scr-bench.json

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use plumb_bundle::Bundle;
use plumb_dataset::Dataset;
use plumb_geometry::metrics::{accuracy_report, pose_errors};
use plumb_scr::{RansacOptions, Scr, ScrOptions};
use serde::Serialize;

#[derive(Parser)]
#[command(name = "plumb-scr-bench", version)]
struct Args {
    #[arg(long)]
    bundle: PathBuf,
    /// Dataset-layout folder of query frames (poses optional, for accuracy).
    #[arg(long)]
    sequence: PathBuf,
    /// Timed frames (the sequence repeats if shorter).
    #[arg(long, default_value_t = 300)]
    frames: usize,
    #[arg(long, default_value_t = 5)]
    warmup: usize,
    /// Use at most this many distinct frames of the sequence (every k-th so they spread).
    #[arg(long)]
    max_distinct: Option<usize>,
    #[arg(long, default_value_t = 2)]
    threads: usize,
    #[arg(long, default_value_t = 64)]
    hypotheses: usize,
    /// Let ONNX Runtime's idle threads spin (lower latency on cores reserved for SCR).
    #[arg(long)]
    spin: bool,
    /// Feed each frame the previous frame's own pose as the prior (what the live loop does);
    /// region-coded heads then try the codes near it.
    #[arg(long)]
    track: bool,
    #[arg(long)]
    out: Option<PathBuf>,
}

/// p50 / p95 / p99 / max / mean / count, nearest-rank as every plumb report computes them.
type Percentiles = plumb_geometry::stats::LatencySummary;

fn percentiles(v: Vec<f64>) -> Percentiles {
    Percentiles::from_samples(&v)
}

#[derive(Serialize)]
struct Report {
    bundle: PathBuf,
    sequence: PathBuf,
    camera: [u32; 2],
    input: [usize; 2],
    padded_input: [usize; 2],
    with_s32: bool,
    /// Region codes of the head (0: none) and whether frames got the previous pose as prior.
    regions: usize,
    track: bool,
    intra_threads: usize,
    spin_wait: bool,
    hypotheses: usize,
    timed_frames: usize,
    distinct_frames: usize,
    setup_ms: f64,
    ms: std::collections::BTreeMap<&'static str, Percentiles>,
    /// Over the first pass through the distinct frames (None without poses).
    accuracy: Option<plumb_geometry::metrics::AccuracyReport>,
    localised: usize,
    mean_inliers: f64,
    load_average: Option<String>,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("plumb-scr-bench: error: {e:#}");
        std::process::exit(2);
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let bundle = Bundle::open(&args.bundle)?;
    let opts = ScrOptions {
        session: plumb_features::SessionOptions { intra_threads: args.threads, spin_wait: args.spin, ..Default::default() },
        ransac: RansacOptions { hypotheses: args.hypotheses, ..Default::default() },
        ..Default::default()
    };
    let mut scr = Scr::open(&bundle, &opts)?;
    let setup_ms = t0.elapsed().as_secs_f64() * 1e3;
    let ds = Dataset::open(&args.sequence)?;
    let cam = *ds.color_camera();
    let all = ds.frames();
    anyhow::ensure!(!all.is_empty(), "{}: no frames", args.sequence.display());
    let step = args.max_distinct.map(|m| all.len().div_ceil(m.max(1))).unwrap_or(1).max(1);
    let mut frames = Vec::new();
    for f in all.iter().step_by(step) {
        let img = ds.load_color(f)?;
        let pose = ds.load_pose(f)?;
        frames.push((f.name.clone(), img, pose));
    }
    let (mut resample, mut encoder, mut head, mut ransac, mut total) = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut errors = Vec::new();
    let (mut localised, mut inliers) = (0usize, 0usize);
    let mut prior = None;
    for k in 0..(args.warmup + args.frames).max(frames.len()) {
        let (name, img, gt) = &frames[k % frames.len()];
        let t = Instant::now();
        let out = scr.localise_near(img.as_raw(), &cam, prior.as_ref()).with_context(|| name.clone())?;
        if args.track {
            prior = out.outcome.pose();
        }
        let ms = t.elapsed().as_secs_f64() * 1e3;
        if k < frames.len() {
            errors.push(match (out.outcome.pose(), gt) {
                (Some(p), Some(g)) => Some(pose_errors(&p, g)),
                _ => None,
            });
            localised += out.outcome.pose().is_some() as usize;
            inliers += out.inliers;
        }
        if k >= args.warmup && total.len() < args.frames {
            resample.push(out.times.resample_ms);
            encoder.push(out.times.encoder_ms);
            head.push(out.times.head_ms);
            ransac.push(out.times.ransac_ms);
            total.push(ms);
        }
    }
    let has_gt = frames.iter().all(|f| f.2.is_some());
    let g = scr.geometry();
    let report = Report {
        bundle: args.bundle.clone(),
        sequence: args.sequence.clone(),
        camera: [cam.width, cam.height],
        input: [g.width, g.height],
        padded_input: [g.padded_width, g.padded_height],
        with_s32: scr.uses_s32(),
        regions: scr.region_count(),
        track: args.track,
        intra_threads: args.threads,
        spin_wait: args.spin,
        hypotheses: args.hypotheses,
        timed_frames: total.len(),
        distinct_frames: frames.len(),
        setup_ms,
        ms: [("resample", resample), ("encoder", encoder), ("head", head), ("ransac", ransac), ("total", total)]
            .into_iter()
            .map(|(k, v)| (k, percentiles(v)))
            .collect(),
        accuracy: has_gt.then(|| accuracy_report(&errors)),
        localised,
        mean_inliers: inliers as f64 / frames.len() as f64,
        load_average: std::fs::read_to_string("/proc/loadavg").ok().map(|s| s.trim().to_string()),
    };
    let json = serde_json::to_string_pretty(&report)?;
    match &args.out {
        Some(p) => std::fs::write(p, &json).with_context(|| format!("{}", p.display()))?,
        None => println!("{json}"),
    }
    eprintln!(
        "plumb-scr-bench: {} frames, total p50 {:.1} ms p99 {:.1} ms (encoder p50 {:.1}, head {:.1}, ransac {:.1}); localised {}/{}{}",
        report.timed_frames,
        report.ms["total"].p50,
        report.ms["total"].p99,
        report.ms["encoder"].p50,
        report.ms["head"].p50,
        report.ms["ransac"].p50,
        localised,
        frames.len(),
        report.accuracy.as_ref().map(|a| format!("; recall {:?}", a.recall)).unwrap_or_default()
    );
    Ok(())
}
