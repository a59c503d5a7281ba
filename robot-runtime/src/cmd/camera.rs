//! `plumb-run camera`: publishes a recorded dataset folder as the camera service, at its
//! recorded rate or a given one, with the stamps a real camera driver would give: `stamp_ns`
//! from the dataset's timestamps (or the schedule), `mono_ns` the scheduled capture time on
//! CLOCK_MONOTONIC (latency is measured against the schedule, so a late sender cannot hide
//! delay: no coordinated omission).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use iceoryx2::prelude::*;
use plumb_dataset::Dataset;
use plumb_messages::services::{self, monotonic_ns};
use plumb_messages::{FRAME_FLAG_INTRINSICS, FrameHeader, PixelFormat, VERSION};

use crate::config::RuntimeConfig;
use crate::live::options::prefix_of;

/// Arguments of `plumb-run camera`.
#[derive(clap::Args)]
pub struct Args {
    /// A dataset-layout folder (frame-XXXXXX.color.png|jpg, dataset.toml).
    #[arg(long)]
    pub sequence: PathBuf,
    /// Frames per second (default: the recorded rate when the dataset has timestamps or a
    /// frame_rate, else 10).
    #[arg(long, conflicts_with = "recorded_rate")]
    pub rate: Option<f64>,
    /// Send at the dataset's own timestamps (dataset.toml `timestamps` or `frame_rate`).
    #[arg(long)]
    pub recorded_rate: bool,
    /// Send at most this many frames (per pass with --loop: in all).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Start again at the first frame after the last (seq keeps counting).
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Begin at the dataset's N-th frame (0-based). `seq` starts at N, so `listen --sequence`
    /// scores these frames against their own ground truth (seq = frame index).
    #[arg(long, default_value_t = 0)]
    pub start: usize,
    /// Put the dataset camera's pinhole intrinsics in every frame header (else plumb uses the
    /// bundle's camera).
    #[arg(long)]
    pub send_intrinsics: bool,
    /// iceoryx2 prefix (default: `[serve] prefix` of the config).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Runtime settings (service names, camera id).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = RuntimeConfig::load(args.config.as_deref())?;
    let prefix = prefix_of(args.prefix.as_deref(), &cfg.serve)?;
    if let Some(r) = args.rate {
        crate::cmd::checks::positive("--rate", r, 1000.0)?;
    }
    if args.limit == Some(0) {
        anyhow::bail!("--limit 0: nothing to send");
    }
    let ds = Dataset::open(&args.sequence)?;
    anyhow::ensure!(!ds.frames().is_empty(), "{}: no frames", args.sequence.display());
    anyhow::ensure!(args.start < ds.frames().len(), "--start {}: {} has {} frames", args.start, args.sequence.display(), ds.frames().len());
    let frames = &ds.frames()[args.start..];
    let camera = *ds.color_camera();
    if args.send_intrinsics && camera.distortion.is_some() {
        anyhow::bail!("{}: --send-intrinsics: the camera has distortion, which a frame header cannot carry", args.sequence.display());
    }
    let stamps: Option<Vec<f64>> = frames.iter().map(|f| f.timestamp_s).collect();
    anyhow::ensure!(!args.recorded_rate || stamps.is_some(), "{}: --recorded-rate: the dataset has no timestamps or frame_rate", args.sequence.display());
    // Offsets from the first frame, seconds.
    let offsets: Vec<f64> = match (&stamps, args.rate) {
        (Some(s), None) => s.iter().map(|t| t - s[0]).collect(),
        (_, rate) => (0..frames.len()).map(|i| i as f64 / rate.unwrap_or(10.0)).collect(),
    };
    let period = if offsets.len() > 1 { offsets[offsets.len() - 1] / (offsets.len() - 1) as f64 } else { 0.1 };
    let pass = args.limit.unwrap_or(usize::MAX).min(frames.len());
    // Decode first: a camera sends at its rate, it does not decode PNGs in between.
    let mut images = Vec::with_capacity(pass);
    for f in &frames[..pass] {
        images.push(ds.load_color(f).with_context(|| f.color_path.display().to_string())?);
    }
    let total = if args.repeat { args.limit.unwrap_or(usize::MAX) } else { pass };
    let max_len = images.iter().map(|i| i.as_raw().len()).max().unwrap_or(0);

    let names = &cfg.serve.services;
    let node = services::node(&prefix, "plumb-camera")?;
    let publisher = services::frames(&node, &names.frames)?
        .publisher_builder()
        .initial_max_slice_len(max_len)
        .allocation_strategy(AllocationStrategy::Static)
        .max_loaned_samples(2)
        .create()
        .map_err(|e| anyhow::anyhow!("camera publisher of `{}`: {e:?}", names.frames))?;
    let notifier = services::notifier(&services::events(&node, &names.frames, None)?, &names.frames)?;
    let wall0 = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    let t0 = monotonic_ns() + 50_000_000;
    let (mut sent, mut late_ms) = (0usize, Vec::new());
    'send: for lap in 0.. {
        for (i, img) in images.iter().enumerate() {
            if sent >= total {
                break 'send;
            }
            let lap_offset = lap as f64 * (offsets[pass - 1] + period);
            let scheduled = t0 + ((offsets[i] + lap_offset) * 1e9) as u64;
            let now = monotonic_ns();
            if scheduled > now && node.wait(Duration::from_nanos(scheduled - now)).is_err() {
                break 'send; // SIGINT / SIGTERM
            }
            let stamp_ns = match &stamps {
                Some(s) if args.rate.is_none() => ((s[i] + lap_offset) * 1e9) as u64,
                _ => wall0 + (scheduled - t0),
            };
            let header = FrameHeader {
                version: VERSION,
                format: PixelFormat::Rgb8 as u32,
                camera_id: cfg.serve.camera_id as u32,
                flags: if args.send_intrinsics { FRAME_FLAG_INTRINSICS } else { 0 },
                seq: (args.start + sent) as u64,
                stamp_ns,
                mono_ns: scheduled,
                width: img.width(),
                height: img.height(),
                stride: img.width() * 3,
                exposure_us: 0.0,
                intrinsics: [camera.pinhole.fx, camera.pinhole.fy, camera.pinhole.cx, camera.pinhole.cy],
            };
            let mut sample = publisher.loan_slice_uninit(img.as_raw().len()).map_err(|e| anyhow::anyhow!("loaning a frame: {e:?}"))?;
            *sample.user_header_mut() = header;
            sample.write_from_slice(img.as_raw()).send().map_err(|e| anyhow::anyhow!("sending a frame: {e:?}"))?;
            let _ = notifier.notify();
            late_ms.push(monotonic_ns().saturating_sub(scheduled) as f64 / 1e6);
            sent += 1;
        }
        if !args.repeat {
            break;
        }
    }
    let late = plumb_geometry::stats::LatencySummary::from_samples(&late_ms);
    if args.json {
        outln!("{}", serde_json::json!({"type": "camera_summary", "sent": sent, "rate_hz": 1.0 / period.max(1e-9), "send_lateness_ms": late}))?;
    } else {
        eprintln!(
            "plumb-run camera: sent {sent} frames at {:.1} fps; send lateness p50 {:.2} / p99 {:.2} / max {:.2} ms",
            1.0 / period.max(1e-9),
            late.p50,
            late.p99,
            late.max
        );
    }
    Ok(())
}
