//! The fix worker: serves `plumb/fix` (ACCEPTED -> PROGRESS per frame -> exactly one RESULT),
//! and re-localises with HGVL when the frame loop reports SCR lost. It has its own iceoryx2
//! node, its own camera subscriber (the loop never copies a frame for it) and hands HGVL to a
//! compute thread, so it can answer BUSY, notice a client that went away and send TIMEOUT at
//! the deadline while HGVL is still running. Its poses reach the loop through [`Shared::poses`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam::channel::{Receiver, Sender, bounded};
use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use nalgebra::{Quaternion, Translation3, UnitQuaternion};
use plumb_geometry::{Camera, Pose};
use plumb_hgvl::{FuseOptions, fuse_stationary};
use plumb_messages::services::{self, Ipc, monotonic_ns};
use plumb_messages::*;

use super::frame::{check_header, frame_camera, to_rgb};
use super::options::{FixDefaults, ServiceNames};
use super::{Shared, WorkerPose, pose_distance, pose_parts, ros_covariance};
use crate::localiser::hgvl::HgvlLocaliser;
use crate::localiser::{FrameInput, Localiser, Outcome};

/// How often the worker looks at requests, clients and HGVL results.
const POLL: Duration = Duration::from_millis(5);
/// A frame older than this is not used for a fix or a re-localisation.
const MAX_FRAME_AGE_NS: u64 = 1_000_000_000;

pub struct WorkerSetup {
    pub prefix: String,
    pub names: ServiceNames,
    pub camera_id: u64,
    pub bundle_camera: Camera,
    pub map_id: u64,
    pub fix: FixDefaults,
}

/// Starts the worker thread; returns once its ports exist (or with why they could not).
pub fn spawn(setup: WorkerSetup, hgvl: HgvlLocaliser, shared: Arc<Shared>, stop: Arc<AtomicBool>) -> Result<JoinHandle<()>, String> {
    let (ready_tx, ready_rx) = bounded(1);
    let handle = std::thread::Builder::new()
        .name("plumb-fix".into())
        .spawn(move || {
            let worker = match Worker::open(&setup, hgvl, shared, stop) {
                Ok(w) => w,
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return;
                }
            };
            let _ = ready_tx.send(Ok(()));
            worker.run(&setup);
        })
        .map_err(|e| format!("starting the fix worker: {e}"))?;
    match ready_rx.recv() {
        Ok(Ok(())) => Ok(handle),
        Ok(Err(e)) => Err(e),
        Err(_) => Err("the fix worker stopped while starting".into()),
    }
}

struct Job {
    id: u64,
    image: image::RgbImage,
    camera: Camera,
    prior: Option<Pose>,
    frame: FrameMeta,
}

#[derive(Debug, Clone, Copy)]
struct FrameMeta {
    seq: u64,
    stamp_ns: u64,
    mono_ns: u64,
}

struct JobResult {
    id: u64,
    frame: FrameMeta,
    found: Option<(Pose, Option<[f64; 36]>, u32, f64)>,
    /// The found pose's anchors and their scale (empty without a pose).
    anchors: (Vec<plumb_hgvl::Anchor>, f64),
    compute_ms: f64,
}

/// HGVL on its own thread: one job at a time, results in order.
fn spawn_hgvl(mut hgvl: HgvlLocaliser) -> (Sender<Job>, Receiver<JobResult>) {
    let (jobs, job_rx) = bounded::<Job>(1);
    let (result_tx, results) = bounded::<JobResult>(2);
    let spawned = std::thread::Builder::new().name("plumb-hgvl".into()).spawn(move || {
        for job in job_rx {
            let t0 = monotonic_ns();
            let out = hgvl.localise(&FrameInput { image: &job.image, camera: &job.camera, prior: job.prior });
            let found = match out {
                Ok(l) => match l.outcome {
                    Outcome::Found(f) => Some((f.pose, f.covariance.map(|c| ros_covariance(&f.pose, &c)), l.inliers as u32, f.confidence)),
                    Outcome::NoPose(_) => None,
                },
                Err(_) => None,
            };
            let anchors = hgvl.anchors().filter(|_| found.is_some()).map_or((Vec::new(), 1.0), |(a, s)| (a.to_vec(), s));
            let r = JobResult { id: job.id, frame: job.frame, found, anchors, compute_ms: (monotonic_ns() - t0) as f64 / 1e6 };
            if result_tx.send(r).is_err() {
                break;
            }
        }
    });
    if let Err(e) = spawned {
        eprintln!("plumb-run: error: cannot start the HGVL thread: {e}");
    }
    (jobs, results)
}

type Request = ActiveRequest<Ipc, FixRequest, (), FixResponse, ()>;

/// One localised frame of a fix.
struct FramePose {
    pose: Pose,
    /// ROS order, map frame.
    covariance: Option<[f64; 36]>,
    inliers: u32,
    confidence: f64,
}

/// One fix in progress.
struct FixRun {
    active: Request,
    req: FixRequest,
    accepted_mono: u64,
    deadline_mono: u64,
    job: Option<u64>,
    used_seqs: heapless::Vec<u64, { MAX_FIX_FRAMES as usize }>,
    poses: Vec<FramePose>,
    done: u32,
    newest_stamp: u64,
    last_seq: u64,
}

struct Worker {
    /// Owns the worker's ports; never waited on (see `run`).
    node: iceoryx2::node::Node<Ipc>,
    server: iceoryx2::port::server::Server<Ipc, FixRequest, (), FixResponse, ()>,
    frames: Subscriber<Ipc, [u8], FrameHeader>,
    jobs: Sender<Job>,
    results: Receiver<JobResult>,
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
    in_flight: Option<u64>,
    escalation: Option<u64>,
    next_id: u64,
    current: Option<FixRun>,
}

impl Worker {
    fn open(s: &WorkerSetup, hgvl: HgvlLocaliser, shared: Arc<Shared>, stop: Arc<AtomicBool>) -> Result<Self, String> {
        let e = |e: services::OpenError| e.to_string();
        let node = services::node(&s.prefix, "plumb-serve-fix").map_err(e)?;
        let server = services::fix(&node, &s.names.fix).map_err(e)?.server_builder().create().map_err(|e| format!("fix server of `{}`: {e:?}", s.names.fix))?;
        let frames = services::frames(&node, &s.names.frames)
            .map_err(e)?
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| format!("frame subscriber of `{}`: {e:?}", s.names.frames))?;
        let (jobs, results) = spawn_hgvl(hgvl);
        Ok(Self { node, server, frames, jobs, results, shared, stop, in_flight: None, escalation: None, next_id: 1, current: None })
    }

    fn run(mut self, s: &WorkerSetup) {
        // Not `node.wait(POLL)`: iceoryx2's termination flag is process-wide and read-and-clear
        // (SignalHandler::last_signal swaps it), so this thread would take SIGTERM away from the
        // frame loop's WaitSet, which then never returns. The loop sets `stop` when it ends.
        while !self.stop.load(Ordering::Acquire) {
            std::thread::sleep(POLL);
            while let Ok(r) = self.results.try_recv() {
                self.on_result(r, s);
            }
            self.take_requests(s);
            self.advance_fix(s);
            self.maybe_escalate(s);
        }
    }

    fn on_result(&mut self, r: JobResult, s: &WorkerSetup) {
        if self.in_flight == Some(r.id) {
            self.in_flight = None;
        }
        if self.escalation == Some(r.id) {
            self.escalation = None;
            if let Some((pose, covariance, inliers, confidence)) = r.found {
                let w = WorkerPose {
                    method: Method::Hgvl,
                    pose,
                    covariance,
                    inliers,
                    confidence,
                    frame_seq: r.frame.seq,
                    stamp_ns: r.frame.stamp_ns,
                    capture_mono_ns: r.frame.mono_ns,
                    compute_ms: r.compute_ms,
                    anchors: r.anchors.0,
                    anchor_scale: r.anchors.1,
                };
                self.shared.poses.force_push(w);
            }
            return;
        }
        let Some(run) = &mut self.current else { return };
        if run.job != Some(r.id) {
            return; // a job of a fix that ended already
        }
        run.job = None;
        run.done += 1;
        run.newest_stamp = run.newest_stamp.max(r.frame.stamp_ns);
        run.last_seq = r.frame.seq;
        if let Some((pose, covariance, inliers, confidence)) = r.found {
            run.poses.push(FramePose { pose, covariance, inliers, confidence });
        }
        let progress = response(run, FixResponseKind::Progress, FixCode::Succeeded, s.map_id);
        let _ = run.active.send_copy(progress);
        if run.done >= run.req.frames {
            self.finish(s);
        }
    }

    fn take_requests(&mut self, s: &WorkerSetup) {
        loop {
            let active = match self.server.receive() {
                Ok(Some(a)) => a,
                Ok(None) => return,
                Err(e) => {
                    eprintln!("plumb-run: warning: fix server: {e:?}");
                    return;
                }
            };
            let req = *active.payload();
            let reply = |code: FixCode| FixResponse {
                kind: FixResponseKind::Result as u32,
                request_id: req.request_id,
                code: code as u32,
                map_id: s.map_id,
                frames_wanted: req.frames,
                ..FixResponse::default()
            };
            // A run whose client went away is ended first, so a request that comes in before
            // the poll noticed is served, not refused. A killed client's port stays connected
            // until someone cleans its dead node: do it here rather than wait for its run.
            if self.current.is_some() {
                self.node.try_cleanup_dead_nodes();
                // The server's view of its clients changes only when it updates its connections.
                let _ = self.server.update_connections();
                self.end_run_if_client_gone();
            }
            if self.current.is_some() {
                let _ = active.send_copy(reply(FixCode::Busy));
                continue;
            }
            if let Err(why) = check_request(&req) {
                eprintln!("plumb-run: fix request {} refused: {why}", req.request_id);
                self.shared.fixes_failed.fetch_add(1, Ordering::Relaxed);
                let _ = active.send_copy(reply(FixCode::InvalidRequest));
                continue;
            }
            let now = monotonic_ns();
            let run = FixRun {
                active,
                req,
                accepted_mono: now,
                // Answer a little before the client's deadline, so the result is there by it.
                deadline_mono: now + req.deadline_ms as u64 * 1_000_000 - answer_margin_ns(req.deadline_ms),
                job: None,
                used_seqs: heapless::Vec::new(),
                poses: Vec::with_capacity(req.frames as usize),
                done: 0,
                newest_stamp: 0,
                last_seq: 0,
            };
            let _ = run.active.send_copy(response(&run, FixResponseKind::Accepted, FixCode::Succeeded, s.map_id));
            self.shared.fixing.store(true, Ordering::Release);
            self.current = Some(run);
        }
    }

    fn advance_fix(&mut self, s: &WorkerSetup) {
        if self.end_run_if_client_gone() {
            return;
        }
        let Some(run) = &self.current else { return };
        if monotonic_ns() >= run.deadline_mono {
            // A strict majority of the K frames already localised can be fused now: the
            // frames still missing could only be rejected by it, never overturn it.
            if run.poses.len() * 2 > run.req.frames as usize {
                self.finish(s);
                return;
            }
            let code = if run.done == 0 && run.job.is_none() { FixCode::NoFrames } else { FixCode::Timeout };
            self.fail(code, s);
            return;
        }
        if run.job.is_some() || self.in_flight.is_some() {
            return;
        }
        let earliest = run.req.earliest_stamp_ns;
        let used = run.used_seqs.clone();
        let Some((image, camera, frame)) = self.newest_frame(s, |h| h.stamp_ns >= earliest && !used.contains(&h.seq)) else { return };
        let prior = self.prior(&run.req);
        let id = self.dispatch(image, camera, prior, frame);
        if let Some(run) = &mut self.current {
            run.job = id;
            let _ = run.used_seqs.push(frame.seq);
        }
    }

    fn maybe_escalate(&mut self, s: &WorkerSetup) {
        if self.current.is_some() || self.in_flight.is_some() || !self.shared.escalate.load(Ordering::Acquire) {
            return;
        }
        let Some((image, camera, frame)) = self.newest_frame(s, |_| true) else { return };
        self.shared.escalate.store(false, Ordering::Release);
        self.shared.escalations.fetch_add(1, Ordering::Relaxed);
        self.escalation = self.dispatch(image, camera, None, frame);
    }

    fn dispatch(&mut self, image: image::RgbImage, camera: Camera, prior: Option<Pose>, frame: FrameMeta) -> Option<u64> {
        let id = self.next_id;
        self.next_id += 1;
        match self.jobs.try_send(Job { id, image, camera, prior, frame }) {
            Ok(()) => {
                self.in_flight = Some(id);
                Some(id)
            }
            Err(_) => None,
        }
    }

    /// The newest usable camera frame, converted (frames that fail a check are skipped here:
    /// the loop already answered them with INVALID_INPUT).
    fn newest_frame(&self, s: &WorkerSetup, wanted: impl Fn(&FrameHeader) -> bool) -> Option<(image::RgbImage, Camera, FrameMeta)> {
        let mut newest = None;
        while let Ok(Some(sample)) = self.frames.receive() {
            newest = Some(sample);
        }
        let sample = newest?;
        let h = *sample.user_header();
        let now = monotonic_ns();
        let format = check_header(&h, sample.payload().len(), s.camera_id, now).ok()?;
        if now.saturating_sub(h.mono_ns) > MAX_FRAME_AGE_NS || !wanted(&h) {
            return None;
        }
        let camera = frame_camera(&h, &s.bundle_camera).ok()?;
        let mut image = image::RgbImage::new(h.width, h.height);
        to_rgb(&h, format, sample.payload(), &mut image);
        Some((image, camera, FrameMeta { seq: h.seq, stamp_ns: h.stamp_ns, mono_ns: h.mono_ns }))
    }

    /// All K frames are done: fuse, check against the prior, answer, publish.
    fn finish(&mut self, s: &WorkerSetup) {
        let Some(run) = &self.current else { return };
        let wanted = run.req.frames as usize;
        if run.poses.len() * 2 <= wanted && !(wanted == 1 && run.poses.len() == 1) {
            return self.fail(FixCode::NoPose, s);
        }
        let max_rot_deg = if run.req.max_rot_deg > 0.0 { run.req.max_rot_deg } else { s.fix.max_rot_deg };
        let max_trans_m = if run.req.max_trans_m > 0.0 { run.req.max_trans_m } else { s.fix.max_trans_m };
        let poses: Vec<Pose> = run.poses.iter().map(|p| p.pose).collect();
        let fused = match fuse_stationary(&poses, &FuseOptions { max_rot_deg, max_trans_m, ..FuseOptions::default() }) {
            Ok(f) => f,
            Err(_) => return self.fail(FixCode::Disagree, s),
        };
        let prior = self.prior(&run.req);
        if let Some(prior) = prior {
            let (deg, m) = pose_distance(&prior, &fused.pose);
            let (r, a) = (run.req.search_radius_m, run.req.search_angle_deg);
            if (r > 0.0 && m > r) || (a > 0.0 && deg > a) {
                return self.fail(FixCode::PriorConflict, s);
            }
        }
        // The kept frame with the most inliers stands for the fix's covariance (conservative:
        // the mean of n agreeing frames is tighter).
        let best = fused.used.iter().copied().max_by_key(|&i| run.poses[i].inliers).unwrap_or(0);
        let covariance = run.poses[best].covariance;
        // The least confident kept frame stands for the fix's confidence (conservative, as the
        // covariance: agreeing frames of one standing camera share most of their errors).
        let confidence = fused.used.iter().map(|&i| run.poses[i].confidence).fold(1.0, f64::min);
        let mut out = response(run, FixResponseKind::Result, FixCode::Succeeded, s.map_id);
        (out.position, out.orientation_xyzw) = pose_parts(&fused.pose);
        out.covariance = covariance.unwrap_or([0.0; 36]);
        out.spread_rot_deg = fused.spread_rot_deg;
        out.spread_trans_m = fused.spread_trans_m;
        out.inliers_min = fused.used.iter().map(|&i| run.poses[i].inliers).min().unwrap_or(0);
        out.inliers_total = fused.used.iter().map(|&i| run.poses[i].inliers).sum();
        let _ = run.active.send_copy(out);
        let w = WorkerPose {
            method: Method::Fix,
            pose: fused.pose,
            covariance,
            inliers: out.inliers_total,
            confidence,
            frame_seq: run.last_seq,
            stamp_ns: run.newest_stamp,
            capture_mono_ns: monotonic_ns(),
            compute_ms: (monotonic_ns() - run.accepted_mono) as f64 / 1e6,
            anchors: Vec::new(),
            anchor_scale: 1.0,
        };
        self.shared.poses.force_push(w);
        self.shared.fixes_ok.fetch_add(1, Ordering::Relaxed);
        self.end_run();
    }

    /// The prior a request asks for (none when the service has published no pose yet).
    fn prior(&self, req: &FixRequest) -> Option<Pose> {
        match PriorMode::try_from(req.prior_mode) {
            Ok(PriorMode::LastPublished) => self.shared.last_pose(),
            Ok(PriorMode::Given) => Some(given_prior(req)),
            _ => None,
        }
    }

    fn fail(&mut self, code: FixCode, s: &WorkerSetup) {
        if let Some(run) = &self.current {
            let _ = run.active.send_copy(response(run, FixResponseKind::Result, code, s.map_id));
        }
        self.shared.fixes_failed.fetch_add(1, Ordering::Relaxed);
        self.end_run();
    }

    /// Ends the current run when its client is gone (killed, or gave up): nobody to answer;
    /// the next request is served. True when it ended one.
    fn end_run_if_client_gone(&mut self) -> bool {
        if self.current.as_ref().is_none_or(|run| run.active.is_connected()) {
            return false;
        }
        self.shared.fixes_failed.fetch_add(1, Ordering::Relaxed);
        self.end_run();
        true
    }

    fn end_run(&mut self) {
        // Dropping the active request tells the client no more responses come.
        self.current = None;
        self.shared.fixing.store(false, Ordering::Release);
    }
}

/// How much before the deadline the worker answers: two polls, at most a tenth of the deadline.
fn answer_margin_ns(deadline_ms: u32) -> u64 {
    (2 * POLL.as_nanos() as u64).min(deadline_ms as u64 * 100_000)
}

fn response(run: &FixRun, kind: FixResponseKind, code: FixCode, map_id: u64) -> FixResponse {
    FixResponse {
        kind: kind as u32,
        request_id: run.req.request_id,
        code: code as u32,
        frames_done: run.done,
        frames_wanted: run.req.frames,
        frames_localised: run.poses.len() as u32,
        map_id,
        stamp_ns: run.newest_stamp,
        elapsed_ms: (monotonic_ns() - run.accepted_mono) as f64 / 1e6,
        ..FixResponse::default()
    }
}

fn given_prior(req: &FixRequest) -> Pose {
    let [x, y, z] = req.prior_position;
    let [qx, qy, qz, qw] = req.prior_orientation_xyzw;
    Pose::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz)))
}

/// What makes a request invalid, in one line.
pub fn check_request(r: &FixRequest) -> Result<(), String> {
    if r.version != VERSION {
        return Err(format!("version {} (this plumb speaks {VERSION})", r.version));
    }
    if !(1..=MAX_FIX_FRAMES).contains(&r.frames) {
        return Err(format!("frames {} not in 1..={MAX_FIX_FRAMES}", r.frames));
    }
    if !(1..=MAX_FIX_DEADLINE_MS).contains(&r.deadline_ms) {
        return Err(format!("deadline_ms {} not in 1..={MAX_FIX_DEADLINE_MS}", r.deadline_ms));
    }
    let mode = PriorMode::try_from(r.prior_mode).map_err(|e| e.to_string())?;
    if mode == PriorMode::Given {
        let q = r.prior_orientation_xyzw;
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !r.prior_position.iter().chain(&q).all(|v| v.is_finite()) || (norm - 1.0).abs() > 1e-3 {
            return Err("the given prior is not a finite pose with a unit quaternion".into());
        }
    }
    for (name, v, hi) in [
        ("search_radius_m", r.search_radius_m, 1e4),
        ("search_angle_deg", r.search_angle_deg, 180.0),
        ("max_rot_deg", r.max_rot_deg, 180.0),
        ("max_trans_m", r.max_trans_m, 100.0),
    ] {
        if !(v.is_finite() && (0.0..=hi).contains(&v)) {
            return Err(format!("{name} {v} not in [0, {hi}]"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_requests_say_what_is_wrong() {
        assert!(check_request(&FixRequest::default()).is_ok());
        for (bad, want) in [
            (FixRequest { frames: 0, ..Default::default() }, "frames 0"),
            (FixRequest { frames: 9, ..Default::default() }, "frames 9"),
            (FixRequest { deadline_ms: 0, ..Default::default() }, "deadline_ms 0"),
            (FixRequest { version: 7, ..Default::default() }, "version 7"),
            (FixRequest { prior_mode: 5, ..Default::default() }, "unknown PriorMode code 5"),
            (FixRequest { prior_mode: PriorMode::Given as u32, prior_orientation_xyzw: [0.0; 4], ..Default::default() }, "unit quaternion"),
            (FixRequest { search_radius_m: f64::NAN, ..Default::default() }, "search_radius_m NaN"),
            (FixRequest { max_trans_m: -1.0, ..Default::default() }, "max_trans_m -1"),
        ] {
            let e = check_request(&bad).unwrap_err();
            assert!(e.contains(want), "{e}");
        }
    }
}
