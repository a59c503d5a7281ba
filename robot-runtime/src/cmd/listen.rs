//! `plumb-run listen`: what a motion controller sees. Prints every pose and status message of a
//! running `serve` (with --json one object per line), notices a missed status heartbeat, and
//! ends with a summary: poses by method and status, capture-to-publish and capture-to-consumer
//! latency, and with --sequence the recall and wrong poses against the run's ground truth.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

use iceoryx2::prelude::*;
use plumb_dataset::Dataset;
use plumb_geometry::metrics::{PoseErrors, accuracy_report, pose_errors};
use plumb_geometry::stats::LatencySummary;
use plumb_messages::services::{self, Ipc, monotonic_ns};
use plumb_messages::{Method, POSE_FLAG_VALID, PoseMsg, PoseStatus};
use serde_json::json;

use crate::config::RuntimeConfig;
use crate::live::json;
use crate::live::options::prefix_of;

/// Arguments of `plumb-run listen`.
#[derive(clap::Args)]
pub struct Args {
    /// One JSON object per line: `{"type": "pose", ...}`, `{"type": "status", ...}`,
    /// `{"type": "heartbeat_missed", ...}`, and a final `{"type": "summary", ...}`.
    #[arg(long)]
    pub json: bool,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM or --count).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Stop after this many poses.
    #[arg(long)]
    pub count: Option<u64>,
    /// Score the poses against this dataset's ground truth (frame seq = frame index, modulo the
    /// frame count for a looping camera).
    #[arg(long)]
    pub sequence: Option<PathBuf>,
    /// Print only the summary (and heartbeat misses).
    #[arg(long)]
    pub quiet: bool,
    /// Leave the first N SCR poses out of the latency summary (warm-up).
    #[arg(long, default_value_t = 0)]
    pub warmup: u64,
    /// iceoryx2 prefix (default: `[serve] prefix`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Runtime settings (service names, status deadline).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

#[derive(Default)]
struct Tally {
    by_kind: BTreeMap<String, u64>,
    publish_ms: Vec<f64>,
    consumer_ms: Vec<f64>,
    poses: u64,
    missed_seq: u64,
    last_seq: Option<u64>,
    errors: BTreeMap<u64, Option<PoseErrors>>,
    wrong: u64,
    heartbeats_missed: u64,
    last_state: Option<String>,
    last_status: Option<serde_json::Value>,
    warmup: u64,
    scr_seen: u64,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = RuntimeConfig::load(args.config.as_deref())?;
    let prefix = prefix_of(args.prefix.as_deref(), &cfg.serve)?;
    if let Some(d) = args.duration {
        crate::cmd::checks::positive("--duration", d, 1e7)?;
    }
    let truth = match &args.sequence {
        Some(dir) => {
            let ds = Dataset::open(dir)?;
            let poses: Vec<Option<plumb_geometry::Pose>> = ds.frames().iter().map(|f| ds.load_pose(f)).collect::<Result<_, _>>()?;
            anyhow::ensure!(!poses.is_empty(), "{}: no frames", dir.display());
            Some(poses)
        }
        None => None,
    };
    let names = &cfg.serve.services;
    let node = services::node(&prefix, "plumb-listen")?;
    let poses = services::pose(&node, &names.pose)?.subscriber_builder().create().map_err(|e| anyhow::anyhow!("pose subscriber: {e:?}"))?;
    let pose_listener = services::listener(&services::events(&node, &names.pose, None)?, &names.pose)?;
    let status = services::status(&node, &names.status)?.subscriber_builder().create().map_err(|e| anyhow::anyhow!("status subscriber: {e:?}"))?;
    let deadline = Duration::from_secs_f64(cfg.serve.status_deadline_ms / 1e3);
    let status_listener = services::listener(&services::events(&node, &names.status, Some(deadline))?, &names.status)?;

    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let pose_guard = waitset.attach_notification(&pose_listener).map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let status_guard = waitset.attach_deadline(&status_listener, deadline).map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let _tick = waitset.attach_interval(Duration::from_millis(100)).map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let end = args.duration.map(|d| monotonic_ns() + (d * 1e9) as u64);
    let started = monotonic_ns();
    let mut tally = Tally { warmup: args.warmup, ..Tally::default() };
    // A reader that goes away (`| head`) ends the printing, not the tally: the summary goes
    // to stderr at the end as always.
    let stdout_open = std::cell::Cell::new(true);
    let print = |v: serde_json::Value, human: String| {
        if stdout_open.get() {
            let line = if args.json { outln!("{v}") } else { outln!("{human}") };
            stdout_open.set(line.is_ok());
        }
    };

    let on_event = |id: WaitSetAttachmentId<Ipc>| {
        if id.has_event_from(&pose_guard) {
            let _ = pose_listener.try_wait(|_| {});
        }
        if id.has_event_from(&status_guard) {
            let _ = status_listener.try_wait(|_| {});
        }
        if id.has_missed_deadline(&status_guard) && tally.last_state.is_some() {
            tally.heartbeats_missed += 1;
            print(
                json!({"type": "heartbeat_missed", "deadline_ms": cfg.serve.status_deadline_ms}),
                format!("!! no status for {} ms: plumb stalled or gone", cfg.serve.status_deadline_ms),
            );
        }
        while let Ok(Some(s)) = poses.receive() {
            let now = monotonic_ns();
            let p: PoseMsg = *s.payload();
            tally.record(&p, now, truth.as_deref());
            if !args.quiet {
                print(json::pose(&p, now), human_pose(&p));
            }
            if args.count.is_some_and(|c| tally.poses >= c) {
                return CallbackProgression::Stop;
            }
        }
        while let Ok(Some(s)) = status.receive() {
            let st = *s.payload();
            let v = json::status(&st);
            let state = v["state"].as_str().unwrap_or("?").to_string();
            if !args.quiet && (args.json || tally.last_state.as_deref() != Some(&state)) {
                let c = &st.counters;
                print(
                    v.clone(),
                    format!(
                        "status {state}  frames in {}  poses out {}  lost {}  p50 {:.1} ms  p99 {:.1} ms",
                        c.frames_in, c.poses_out, c.lost, st.latency_p50_ms, st.latency_p99_ms
                    ),
                );
            }
            tally.last_state = Some(state);
            tally.last_status = Some(v);
        }
        if end.is_some_and(|e| monotonic_ns() >= e) { CallbackProgression::Stop } else { CallbackProgression::Continue }
    };
    waitset.wait_and_process(on_event).map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let summary = tally.summary((monotonic_ns() - started) as f64 / 1e9, truth.as_ref().map(|t| t.len()));
    if args.json {
        outln!("{summary}")?;
    } else {
        eprintln!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(())
}

fn human_pose(p: &PoseMsg) -> String {
    let method = Method::try_from(p.method).map_or("?".into(), |m| m.to_string());
    let status = PoseStatus::try_from(p.status).map_or("?".into(), |s| s.to_string());
    if p.flags & POSE_FLAG_VALID != 0 {
        let [x, y, z] = p.position;
        format!("frame {:6}  {method:4} {status:8} {x:8.3} {y:8.3} {z:8.3}  inliers {:4}  {:6.1} ms", p.frame_seq, p.inliers, p.latency_ms)
    } else {
        let reason = plumb_messages::Reason::try_from(p.reason).map_or("?".into(), |r| r.to_string());
        format!("frame {:6}  {method:4} {status:8} {reason}  {:6.1} ms", p.frame_seq, p.latency_ms)
    }
}

impl Tally {
    fn record(&mut self, p: &PoseMsg, now: u64, truth: Option<&[Option<plumb_geometry::Pose>]>) {
        self.poses += 1;
        if let Some(last) = self.last_seq
            && p.seq > last + 1
        {
            self.missed_seq += p.seq - last - 1;
        }
        self.last_seq = Some(p.seq);
        let method = Method::try_from(p.method).map_or("?".into(), |m| m.to_string());
        let status = PoseStatus::try_from(p.status).map_or("?".into(), |s| s.to_string());
        *self.by_kind.entry(format!("{method}/{status}")).or_default() += 1;
        if p.method == Method::Scr as u32 {
            self.scr_seen += 1;
        }
        if p.method == Method::Scr as u32 && self.scr_seen > self.warmup {
            self.publish_ms.push(p.latency_ms);
            self.consumer_ms.push(now.saturating_sub(p.capture_mono_ns) as f64 / 1e6);
        }
        let Some(truth) = truth else { return };
        if p.method == Method::Fix as u32 {
            return; // a fix fuses frames: scored by request-fix, not per frame
        }
        let gt = truth[(p.frame_seq % truth.len() as u64) as usize];
        let entry = self.errors.entry(p.frame_seq).or_insert(None);
        if p.flags & POSE_FLAG_VALID != 0
            && let Some(gt) = gt
        {
            let [x, y, z] = p.position;
            let [qx, qy, qz, qw] = p.orientation_xyzw;
            let est = plumb_geometry::Pose::from_parts(
                nalgebra::Translation3::new(x, y, z),
                nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, qx, qy, qz)),
            );
            let e = pose_errors(&est, &gt);
            if e.is_wrong() {
                self.wrong += 1;
            }
            // A frame may get an SCR pose and later an HGVL one: keep the better.
            if entry.is_none_or(|old| e.trans_m < old.trans_m) {
                *entry = Some(e);
            }
        }
    }

    fn summary(&self, seconds: f64, frames: Option<usize>) -> serde_json::Value {
        let errors: Vec<Option<PoseErrors>> = self.errors.values().copied().collect();
        let accuracy = frames.map(|_| accuracy_report(&errors));
        json!({
            "type": "summary",
            "seconds": seconds,
            "poses": self.poses,
            "poses_missed": self.missed_seq,
            "by_method_status": self.by_kind,
            "publish_latency_ms": LatencySummary::from_samples(&self.publish_ms),
            "consumer_latency_ms": LatencySummary::from_samples(&self.consumer_ms),
            "frames_scored": frames.map(|_| errors.len()),
            "accuracy": accuracy,
            "wrong_poses": frames.map(|_| self.wrong),
            "heartbeats_missed": self.heartbeats_missed,
            "last_state": self.last_state,
            "last_status": self.last_status,
        })
    }
}
