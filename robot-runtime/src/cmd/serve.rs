//! `plumb-run serve`: the on-robot service. Opens and checks the bundle, starts SCR and HGVL on
//! one shared map, and only then offers its services: camera frames in, a pose for every frame
//! out, precision fixes on request, status heartbeat. Runs until SIGINT or SIGTERM.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use iceoryx2::prelude::*;
use plumb_messages::services::{self, Ipc, limits, monotonic_ns};
use plumb_messages::{Reason, ServiceState, StatusMsg, VERSION};

use crate::config::RuntimeConfig;
use crate::live::frame_loop::{FrameLoop, LoopPorts};
use crate::live::options::prefix_of;
use crate::live::status::StatusBoard;
use crate::live::{Shared, worker};
use crate::localiser::hgvl::HgvlLocaliser;
use crate::localiser::scr::ScrLocaliser;

/// Arguments of `plumb-run serve`.
#[derive(clap::Args)]
pub struct Args {
    /// The site's map bundle.
    #[arg(long)]
    pub bundle: PathBuf,
    /// Runtime settings (configs/runtime.toml; `[serve]` for this command).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// iceoryx2 prefix of the shared-memory resources (default: `[serve] prefix`); instances
    /// with different prefixes never see each other.
    #[arg(long)]
    pub prefix: Option<String>,
    /// Stop by itself after this many seconds (tests, benchmarks); default: until a signal.
    #[arg(long)]
    pub duration: Option<f64>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = RuntimeConfig::load(args.config.as_deref())?;
    let prefix = prefix_of(args.prefix.as_deref(), &cfg.serve)?;
    if let Some(d) = args.duration {
        crate::cmd::checks::positive("--duration", d, 1e7)?;
    }
    let opts = &cfg.serve;
    // The map first: a bad bundle never offers a service.
    let map = if opts.verify_on_start { crate::localiser::load_map(&args.bundle)? } else { Arc::new(plumb_bundle::Bundle::open(&args.bundle)?) };
    let map_id = u64::from_str_radix(&map.map_id()?, 16).with_context(|| format!("{}: map id is not hex", args.bundle.display()))?;
    let bundle_camera = map.cameras()?.first().map(|c| c.to_camera()).with_context(|| format!("{}: the bundle has no camera", args.bundle.display()))?;
    bundle_camera.validate().with_context(|| format!("{}: bundle camera", args.bundle.display()))?;
    let scr = ScrLocaliser::open(&map, &cfg.scr, &cfg.hgvl, &cfg.track)?;
    let hgvl = HgvlLocaliser::open(&map, &cfg.hgvl)?;

    let shared = Arc::new(Shared::new());
    let stop = Arc::new(AtomicBool::new(false));
    let setup =
        worker::WorkerSetup { prefix: prefix.clone(), names: opts.services.clone(), camera_id: opts.camera_id, bundle_camera, map_id, fix: opts.fix.clone() };
    let worker = worker::spawn(setup, hgvl, shared.clone(), stop.clone()).map_err(anyhow::Error::msg)?;

    let names = &opts.services;
    let node = services::node(&prefix, "plumb-serve")?;
    let frames = services::frames(&node, &names.frames)?
        .subscriber_builder()
        .buffer_size(limits::FRAME_BUFFER)
        .create()
        .map_err(|e| anyhow::anyhow!("frame subscriber: {e:?}"))?;
    let frame_events = services::events(&node, &names.frames, None)?;
    let frame_listener = services::listener(&frame_events, &names.frames)?;
    let poses = services::pose(&node, &names.pose)?.publisher_builder().create().map_err(|e| anyhow::anyhow!("pose publisher: {e:?}"))?;
    let pose_events = services::notifier(&services::events(&node, &names.pose, None)?, &names.pose)?;
    let status_pub = services::status(&node, &names.status)?.publisher_builder().create().map_err(|e| anyhow::anyhow!("status publisher: {e:?}"))?;
    let status_deadline = Duration::from_secs_f64(opts.status_deadline_ms / 1e3);
    let status_events = services::notifier(&services::events(&node, &names.status, Some(status_deadline))?, &names.status)?;

    let config_hash = xxhash_rust::xxh3::xxh3_64(toml::to_string(&cfg).unwrap_or_default().as_bytes());
    let base = StatusMsg {
        version: VERSION,
        pid: std::process::id(),
        map_id,
        config_hash,
        budget_ms: opts.budget_ms,
        last_frame_age_ms: -1.0,
        ..StatusMsg::default()
    };
    let mut board = StatusBoard::new(status_pub, status_events, opts.status_rate_hz);
    let mut frame_loop = FrameLoop::new(scr, LoopPorts { frames, poses, pose_events }, shared.clone(), bundle_camera, opts, map_id);

    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let frame_guard =
        waitset.attach_deadline(&frame_listener, Duration::from_secs_f64(opts.frame_timeout_ms / 1e3)).map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let _tick = waitset.attach_interval(Duration::from_secs_f64(1.0 / opts.status_rate_hz)).map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let end = args.duration.map(|d| monotonic_ns() + (d * 1e9) as u64);
    eprintln!(
        "plumb-run serve: ready: map {map_id:016x} ({}), prefix `{prefix}`, frames `{}`, poses `{}`, fix `{}`, status `{}`",
        args.bundle.display(),
        names.frames,
        names.pose,
        names.fix,
        names.status
    );
    board.offer(ServiceState::Ready, true, || status(&frame_loop, &shared, &base, opts.frame_timeout_ms)).map_err(anyhow::Error::msg)?;

    let mut failure: Option<anyhow::Error> = None;
    let on_event = |id: WaitSetAttachmentId<Ipc>| {
        if id.has_event_from(&frame_guard) {
            // Clear the wake-ups; the subscriber holds the frames.
            let _ = frame_listener.try_wait(|_| {});
            if let Err(e) = frame_loop.on_frames() {
                failure = Some(e.into());
                return CallbackProgression::Stop;
            }
        }
        if let Err(e) = frame_loop.publish_worker_poses() {
            failure = Some(e.into());
            return CallbackProgression::Stop;
        }
        let state = state_of(&frame_loop, &shared, opts.frame_timeout_ms);
        let force = id.has_missed_deadline(&frame_guard);
        if let Err(e) = board.offer(state, force, || status(&frame_loop, &shared, &base, opts.frame_timeout_ms)) {
            eprintln!("plumb-run: warning: {e}");
        }
        if end.is_some_and(|end| monotonic_ns() >= end) { CallbackProgression::Stop } else { CallbackProgression::Continue }
    };
    let run = waitset.wait_and_process(on_event);
    stop.store(true, Ordering::Release);
    let _ = board.offer(ServiceState::Stopping, true, || status(&frame_loop, &shared, &base, opts.frame_timeout_ms));
    let _ = worker.join();
    if let Some(e) = failure {
        return Err(e);
    }
    run.map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let c = frame_loop.counters;
    eprintln!(
        "plumb-run serve: stopped: {} frames in, {} poses out ({} lost, {} invalid, {} overwritten, {} upstream gaps, {} deadline misses), fixes {} ok / {} failed",
        c.frames_in,
        c.poses_out,
        c.lost,
        c.invalid,
        c.overwritten,
        c.upstream_gaps,
        c.deadline_misses,
        Shared::count(&shared.fixes_ok),
        Shared::count(&shared.fixes_failed)
    );
    Ok(ExitCode::SUCCESS)
}

fn status(fl: &FrameLoop, shared: &Shared, base: &StatusMsg, frame_timeout_ms: f64) -> StatusMsg {
    let (p50, p99, max) = fl.latency.summary();
    let mut counters = fl.counters;
    counters.fixes_ok = Shared::count(&shared.fixes_ok);
    counters.fixes_failed = Shared::count(&shared.fixes_failed);
    counters.escalations = Shared::count(&shared.escalations);
    let age = fl.last_frame_mono_ns.map_or(-1.0, |t| monotonic_ns().saturating_sub(t) as f64 / 1e6);
    // A camera that went quiet is the news, whatever the last pose said.
    let last_reason = if age > frame_timeout_ms { Reason::NoFrames } else { fl.last_reason };
    StatusMsg { last_reason: last_reason as u32, counters, latency_p50_ms: p50, latency_p99_ms: p99, latency_max_ms: max, last_frame_age_ms: age, ..*base }
}

fn state_of(fl: &FrameLoop, shared: &Shared, frame_timeout_ms: f64) -> ServiceState {
    use plumb_messages::PoseStatus;
    if shared.fixing.load(Ordering::Acquire) {
        return ServiceState::Fixing;
    }
    match fl.last_frame_mono_ns {
        None => ServiceState::Ready,
        Some(t) if monotonic_ns().saturating_sub(t) as f64 > frame_timeout_ms * 1e6 => ServiceState::Degraded,
        Some(_) => match fl.last_status {
            PoseStatus::Ok => ServiceState::Tracking,
            PoseStatus::Degraded => ServiceState::Degraded,
            PoseStatus::NotReady => ServiceState::Ready,
            PoseStatus::Lost | PoseStatus::InvalidInput | PoseStatus::SkippedDeadline => ServiceState::Lost,
        },
    }
}
