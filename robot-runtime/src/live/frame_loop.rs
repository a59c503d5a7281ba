//! The frame loop: take the newest camera frame, check it, localise it with SCR and publish one
//! pose for it, always (a pose, or the status and reason why there is none). Frames that a
//! newer one superseded before plumb got to them are counted, never silently lost. After the
//! first frame of a size, one pass allocates nothing (tested with a counting allocator).

use std::sync::Arc;
use std::sync::atomic::Ordering;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use plumb_geometry::{Camera, Pose};
use plumb_messages::services::{Ipc, monotonic_ns};
use plumb_messages::*;

use super::frame::{check_header, frame_camera, to_rgb};
use super::options::ServeOptions;
use super::status::LatencyWindow;
use super::{Shared, WorkerPose, pose_distance, pose_parts};
use crate::localiser::flow::FlowNoPose;
use crate::localiser::scr::ScrLocaliser;
use crate::localiser::{Fix, FrameInput, Localiser, NoPose, Outcome};

/// Why the loop cannot go on (iceoryx2 failed under it); a bad frame is never one.
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    #[error("receiving a camera frame: {0}")]
    Receive(String),
    #[error("publishing a pose: {0}")]
    Publish(String),
}

/// The loop's ports. Created by `serve` on the loop's own node.
pub struct LoopPorts {
    pub frames: Subscriber<Ipc, [u8], FrameHeader>,
    pub poses: Publisher<Ipc, PoseMsg, ()>,
    pub pose_events: Notifier<Ipc>,
}

/// Where the source's seq stood: (publisher, last seq). A new publisher (a restarted camera)
/// starts a new sequence.
type SeqMark = Option<(iceoryx2::identifiers::UniquePublisherId, u64)>;

pub struct FrameLoop {
    scr: ScrLocaliser,
    ports: LoopPorts,
    shared: Arc<Shared>,
    bundle_camera: Camera,
    image: image::RgbImage,
    opts: ServeOptions,
    map_id: u64,
    /// Last seq received (any frame) and last seq processed, per publisher.
    received_mark: SeqMark,
    processed_mark: SeqMark,
    pose_seq: u64,
    reset_counter: u64,
    /// Frames in a row without an SCR pose.
    lost_in_row: u64,
    last_pose: Option<Pose>,
    /// Seqs of the last frames handed to the localiser, newest last (which frame a worker's
    /// re-localisation belongs to, for the tracking).
    localised_seqs: heapless::HistoryBuf<u64, 16>,
    /// The next pose flags a jump (process start, a fix, a re-localisation).
    jump_pending: bool,
    pub counters: Counters,
    pub latency: LatencyWindow,
    pub last_reason: Reason,
    pub last_status: PoseStatus,
    pub last_frame_mono_ns: Option<u64>,
}

impl FrameLoop {
    pub fn new(scr: ScrLocaliser, ports: LoopPorts, shared: Arc<Shared>, bundle_camera: Camera, opts: &ServeOptions, map_id: u64) -> Self {
        Self {
            scr,
            ports,
            shared,
            image: image::RgbImage::new(bundle_camera.width, bundle_camera.height),
            bundle_camera,
            opts: opts.clone(),
            map_id,
            received_mark: None,
            processed_mark: None,
            pose_seq: 0,
            // A new process is a reset: its first pose may jump from whatever came before.
            reset_counter: 1,
            lost_in_row: 0,
            last_pose: None,
            localised_seqs: heapless::HistoryBuf::new(),
            jump_pending: true,
            counters: Counters { reset_counter: 1, ..Counters::default() },
            latency: LatencyWindow::default(),
            last_reason: Reason::None,
            last_status: PoseStatus::NotReady,
            last_frame_mono_ns: None,
        }
    }

    /// Drains the camera subscriber to its newest frame, localises that one and publishes its
    /// pose; the frames it superseded are counted as overwritten. Returns whether a frame was
    /// processed.
    pub fn on_frames(&mut self) -> Result<bool, LoopError> {
        let mut newest = None;
        // The gap before the first frame of this batch: when the subscriber's buffer was full,
        // its safe overflow dropped the oldest frames, which are plumb's loss (overwritten);
        // any other seq jump is a gap at the source.
        let (mut batch, mut first_gap) = (0usize, 0u64);
        loop {
            let sample = match self.ports.frames.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => return Err(LoopError::Receive(format!("{e:?}"))),
            };
            batch += 1;
            self.counters.frames_in += 1;
            let (origin, seq) = (sample.origin(), sample.user_header().seq);
            if let Some((o, last)) = self.received_mark
                && o == origin
                && seq > last + 1
            {
                if batch == 1 {
                    first_gap = seq - last - 1;
                } else {
                    self.counters.upstream_gaps += seq - last - 1;
                }
            }
            self.received_mark = Some((origin, seq));
            if newest.replace(sample).is_some() {
                self.counters.overwritten += 1;
            }
        }
        if batch >= self.ports.frames.buffer_size() {
            self.counters.frames_in += first_gap;
            self.counters.overwritten += first_gap;
        } else {
            self.counters.upstream_gaps += first_gap;
        }
        let Some(sample) = newest else { return Ok(false) };
        let received = monotonic_ns();
        let header = *sample.user_header();
        self.last_frame_mono_ns = Some(received);
        let mut msg = PoseMsg {
            frame_seq: header.seq,
            stamp_ns: header.stamp_ns,
            capture_mono_ns: header.mono_ns,
            received_mono_ns: received,
            method: Method::Scr as u32,
            ..PoseMsg::default()
        };
        match self.check(&header, sample.payload().len(), sample.origin(), received) {
            Err(reason) => {
                self.counters.invalid += 1;
                msg.status = PoseStatus::InvalidInput as u32;
                msg.reason = reason as u32;
            }
            Ok(format) if received.saturating_sub(header.mono_ns) as f64 > self.opts.budget_ms * 1e6 => {
                let _ = format;
                self.counters.deadline_misses += 1;
                msg.status = PoseStatus::SkippedDeadline as u32;
                msg.reason = Reason::FrameTooOld as u32;
                msg.flags |= POSE_FLAG_DEADLINE_MISSED;
            }
            Ok(format) => {
                let camera = frame_camera(&header, &self.bundle_camera);
                match camera {
                    Err(reason) => {
                        self.counters.invalid += 1;
                        msg.status = PoseStatus::InvalidInput as u32;
                        msg.reason = reason as u32;
                    }
                    Ok(camera) => {
                        to_rgb(&header, format, sample.payload(), &mut self.image);
                        drop(sample);
                        self.localise(&camera, &mut msg);
                    }
                }
            }
        }
        self.publish(msg)?;
        Ok(true)
    }

    /// Header checks that need the loop's state: seq must increase within one source.
    fn check(&mut self, h: &FrameHeader, len: usize, origin: iceoryx2::identifiers::UniquePublisherId, now: u64) -> Result<PixelFormat, Reason> {
        let format = check_header(h, len, self.opts.camera_id, now)?;
        if let Some((o, last)) = self.processed_mark
            && o == origin
            && h.seq <= last
        {
            return Err(Reason::SeqNotIncreasing);
        }
        self.processed_mark = Some((origin, h.seq));
        Ok(format)
    }

    fn localise(&mut self, camera: &Camera, msg: &mut PoseMsg) {
        self.localised_seqs.write(msg.frame_seq);
        let t0 = monotonic_ns();
        let input = FrameInput { image: &self.image, camera, prior: self.last_pose };
        let result = self.scr.localise(&input);
        msg.compute_ms = (monotonic_ns() - t0) as f64 / 1e6;
        match result {
            Err(_) => {
                self.counters.invalid += 1;
                msg.status = PoseStatus::InvalidInput as u32;
                msg.reason = Reason::BadFrame as u32;
            }
            Ok(l) => {
                msg.inliers = l.inliers.min(u32::MAX as usize) as u32;
                match l.outcome {
                    Outcome::Found(fix) => {
                        self.lost_in_row = 0;
                        self.shared.escalate.store(false, Ordering::Release);
                        msg.status = PoseStatus::Ok as u32;
                        msg.flags |= POSE_FLAG_VALID | if self.last_pose.is_some() { POSE_FLAG_PRIOR_USED } else { 0 };
                        msg.confidence = fix.confidence;
                        (msg.position, msg.orientation_xyzw) = pose_parts(&fix.pose);
                        self.accept_pose(fix.pose, msg);
                    }
                    Outcome::NoPose(reason) => {
                        msg.status = PoseStatus::Lost as u32;
                        msg.reason = reason_code(&reason) as u32;
                        self.lost_in_row += 1;
                        // Lost for long enough: ask the worker to re-localise with HGVL (again
                        // after each attempt, for as long as SCR stays lost).
                        let n = self.opts.lost_frames_to_escalate;
                        if n > 0 && self.lost_in_row >= n {
                            self.shared.escalate.store(true, Ordering::Release);
                        }
                    }
                }
            }
        }
        if self.lost_in_row > 0 && self.shared.escalate.load(Ordering::Acquire) {
            msg.flags |= POSE_FLAG_ESCALATING;
        }
    }

    /// A valid pose becomes the loop's prior; a large move from the previous one is a jump.
    fn accept_pose(&mut self, pose: Pose, msg: &mut PoseMsg) {
        let jumped = self.last_pose.is_some_and(|last| {
            let (deg, m) = pose_distance(&last, &pose);
            deg > self.opts.jump_deg || m > self.opts.jump_m
        });
        if jumped || self.jump_pending {
            msg.flags |= POSE_FLAG_JUMP;
            self.jump_pending = false;
        }
        self.last_pose = Some(pose);
        self.shared.set_last_pose(pose);
    }

    /// Publishes the poses the fix worker found (a fix or a re-localisation): each resets the
    /// loop (new prior, jump flag, reset counter + 1).
    pub fn publish_worker_poses(&mut self) -> Result<(), LoopError> {
        while let Some(w) = self.shared.poses.pop() {
            // HGVL's re-localisation of a frame the loop localised some frames back: the
            // tracking takes up its anchors from that frame.
            if !w.anchors.is_empty()
                && let Some(at) = self.localised_seqs.oldest_ordered().position(|&s| s == w.frame_seq)
            {
                let frames_ago = self.localised_seqs.len() - 1 - at;
                let fix = Fix { pose: w.pose, covariance: None, confidence: w.confidence };
                self.scr.adopt_past(frames_ago, &fix, &w.anchors, w.anchor_scale);
            }
            let msg = self.worker_msg(&w);
            self.publish(msg)?;
        }
        Ok(())
    }

    fn worker_msg(&mut self, w: &WorkerPose) -> PoseMsg {
        self.reset_counter += 1;
        self.counters.reset_counter = self.reset_counter;
        self.lost_in_row = 0;
        self.jump_pending = false;
        self.last_pose = Some(w.pose);
        self.shared.set_last_pose(w.pose);
        let (position, orientation_xyzw) = pose_parts(&w.pose);
        let mut flags = POSE_FLAG_VALID | POSE_FLAG_JUMP;
        if w.covariance.is_some() {
            flags |= POSE_FLAG_COVARIANCE;
        }
        PoseMsg {
            method: w.method as u32,
            status: PoseStatus::Ok as u32,
            flags,
            inliers: w.inliers,
            frame_seq: w.frame_seq,
            stamp_ns: w.stamp_ns,
            capture_mono_ns: w.capture_mono_ns,
            received_mono_ns: w.capture_mono_ns,
            position,
            orientation_xyzw,
            covariance: w.covariance.unwrap_or([0.0; 36]),
            confidence: w.confidence,
            compute_ms: w.compute_ms,
            ..PoseMsg::default()
        }
    }

    fn publish(&mut self, mut msg: PoseMsg) -> Result<(), LoopError> {
        self.pose_seq += 1;
        msg.seq = self.pose_seq;
        msg.map_id = self.map_id;
        msg.reset_counter = self.reset_counter;
        msg.published_mono_ns = monotonic_ns();
        msg.latency_ms = msg.published_mono_ns.saturating_sub(msg.capture_mono_ns) as f64 / 1e6;
        let status = PoseStatus::try_from(msg.status).unwrap_or(PoseStatus::InvalidInput);
        // A frame localised (with or without a pose) later than the budget after capture.
        if matches!(status, PoseStatus::Ok | PoseStatus::Lost) && msg.method == Method::Scr as u32 && msg.latency_ms > self.opts.budget_ms {
            if status == PoseStatus::Ok {
                msg.status = PoseStatus::Degraded as u32;
            }
            msg.flags |= POSE_FLAG_DEADLINE_MISSED;
            self.counters.deadline_misses += 1;
        }
        let sample = self.ports.poses.loan_uninit().map_err(|e| LoopError::Publish(format!("{e:?}")))?;
        sample.write_payload(msg).send().map_err(|e| LoopError::Publish(format!("{e:?}")))?;
        // A listener that is gone is not the loop's problem.
        let _ = self.ports.pose_events.notify();
        self.counters.poses_out += 1;
        if status == PoseStatus::Lost {
            self.counters.lost += 1;
        }
        if msg.reason != Reason::None as u32 {
            self.last_reason = Reason::try_from(msg.reason).unwrap_or(Reason::None);
        }
        if msg.method == Method::Scr as u32 || msg.flags & POSE_FLAG_VALID != 0 {
            self.last_status = PoseStatus::try_from(msg.status).unwrap_or(PoseStatus::InvalidInput);
        }
        if matches!(status, PoseStatus::Ok | PoseStatus::Lost | PoseStatus::Degraded) && msg.method == Method::Scr as u32 {
            self.latency.push(msg.latency_ms);
        }
        Ok(())
    }
}

/// The wire reason of a localiser's "no pose".
pub fn reason_code(reason: &NoPose) -> Reason {
    match reason {
        NoPose::Scr(r) => match r {
            plumb_scr::NoPose::TooFewCells => Reason::ScrTooFewCells,
            plumb_scr::NoPose::NoHypothesis => Reason::ScrNoHypothesis,
            plumb_scr::NoPose::TooFewInliers => Reason::ScrTooFewInliers,
            plumb_scr::NoPose::Ambiguous => Reason::ScrAmbiguous,
            plumb_scr::NoPose::Engine(_) => Reason::ScrEngine,
        },
        NoPose::Hgvl(r) => match r {
            plumb_hgvl::NoPose::FewKeypoints { .. } => Reason::HgvlFewKeypoints,
            plumb_hgvl::NoPose::NoCandidates => Reason::HgvlNoCandidates,
            plumb_hgvl::NoPose::Pnp { .. } => Reason::HgvlPnp,
            plumb_hgvl::NoPose::Engine(_) => Reason::HgvlEngine,
            plumb_hgvl::NoPose::Rejected(r) if r.is_ambiguous() => Reason::HgvlAmbiguous,
            plumb_hgvl::NoPose::Rejected(_) => Reason::HgvlUntrusted,
        },
        NoPose::Track(r) => match r {
            FlowNoPose::Recovering { .. } => Reason::TrackRecovering,
            FlowNoPose::Lost(_) | FlowNoPose::RecoveryFailed(_) | FlowNoPose::NoTracks => Reason::TrackLost,
        },
    }
}

#[cfg(test)]
mod tests {
    //! One pass of the loop (receive -> check -> convert -> SCR -> publish) on real iceoryx2
    //! ports in this process allocates nothing of its own: only what plumb-scr's call does
    //! (ONNX Runtime's few per-run allocations) and the one allocation iceoryx2 0.10 makes per
    //! loaned sample (an `Arc` of the chunk's shared state, iceoryx2
    //! src/port/details/chunk_mut_shared_state.rs, `ChunkMutSharedState::new`; `send_copy`
    //! loans too), both measured here beside it. The counting allocator is the test binary's
    //! global one (localiser/scr.rs).
    use iceoryx2::prelude::AllocationStrategy;
    use plumb_alloc_count::allocations;
    use plumb_messages::services;

    use super::*;
    use crate::localiser::test_support::scr_map;

    #[test]
    fn a_pass_of_the_frame_loop_allocates_nothing_beyond_scr() {
        let dir = tempfile::tempdir().unwrap();
        let map = scr_map(dir.path());
        let prefix = format!("plumb_u{}_", std::process::id());
        let names = plumb_messages::services::ServiceNames::default();
        let node = services::node(&prefix, "loop-test").unwrap();
        let camera = Camera::pinhole(640, 360, 500.0, 500.0, 319.5, 179.5);
        let frames_svc = services::frames(&node, &names.frames).unwrap();
        let publisher = frames_svc.publisher_builder().initial_max_slice_len(640 * 360 * 3).allocation_strategy(AllocationStrategy::Static).create().unwrap();
        let frames = frames_svc.subscriber_builder().buffer_size(4).create().unwrap();
        let pose_svc = services::pose(&node, &names.pose).unwrap();
        let poses = pose_svc.publisher_builder().create().unwrap();
        let reader = pose_svc.subscriber_builder().create().unwrap();
        let pose_events = services::notifier(&services::events(&node, &names.pose, None).unwrap(), &names.pose).unwrap();
        let scr = ScrLocaliser::open(&map, &Default::default(), &Default::default(), &Default::default()).unwrap();
        // Frames made here are "captured" now; a generous budget keeps them all on the SCR path.
        let opts = ServeOptions { budget_ms: 10_000.0, lost_frames_to_escalate: 0, ..ServeOptions::default() };
        let mut fl = FrameLoop::new(scr, LoopPorts { frames, poses, pose_events }, Arc::new(Shared::new()), camera, &opts, 7);
        let images: Vec<image::RgbImage> = (0..5u32)
            .map(|s| image::RgbImage::from_fn(640, 360, |x, y| image::Rgb([(x * 3 + y * 5 + s * 11) as u8, (x + 2 * y) as u8, (x * y + s) as u8])))
            .collect();
        let send = |seq: u64, img: &image::RgbImage| {
            let mut s = publisher.loan_slice_uninit(img.as_raw().len()).unwrap();
            let now = monotonic_ns();
            *s.user_header_mut() = FrameHeader {
                version: VERSION,
                format: PixelFormat::Rgb8 as u32,
                seq,
                stamp_ns: 1000 + seq,
                mono_ns: now,
                width: 640,
                height: 360,
                stride: 640 * 3,
                ..FrameHeader::default()
            };
            s.write_from_slice(img.as_raw()).send().unwrap();
        };
        let mut direct = plumb_scr::Scr::open(&map, &Default::default()).unwrap();
        let loan_allocations = {
            let probe_svc = services::pose(&node, "plumb/test/probe").unwrap();
            let probe = probe_svc.publisher_builder().create().unwrap();
            probe.loan_uninit().unwrap().write_payload(PoseMsg::default()).send().unwrap();
            let before = allocations();
            probe.loan_uninit().unwrap().write_payload(PoseMsg::default()).send().unwrap();
            allocations() - before
        };
        assert!(loan_allocations <= 1, "iceoryx2 loan + send: {loan_allocations} allocations");
        // Warm-up: the first pass of a frame size sizes the buffers.
        send(0, &images[0]);
        assert!(fl.on_frames().unwrap());
        direct.localise(images[0].as_raw(), &camera).unwrap();
        let (mut by_loop, mut by_scr) = (Vec::new(), Vec::new());
        for (i, img) in images.iter().enumerate().skip(1) {
            let before = allocations();
            direct.localise(img.as_raw(), &camera).unwrap();
            by_scr.push(allocations() - before);
            send(i as u64, img);
            let before = allocations();
            assert!(fl.on_frames().unwrap());
            by_loop.push(allocations() - before);
        }
        let allowed = by_scr.iter().max().unwrap() + loan_allocations;
        assert!(by_loop.iter().all(|&n| n <= allowed), "loop {by_loop:?} vs plumb-scr {by_scr:?} + iceoryx2 loan {loan_allocations} allocations per frame");
        // Every frame got its pose, stamps echoed.
        let mut got = Vec::new();
        while let Some(p) = reader.receive().unwrap() {
            got.push((p.frame_seq, p.stamp_ns, p.map_id, p.status));
        }
        assert_eq!(got.len(), images.len());
        for (i, (seq, stamp, map_id, status)) in got.iter().enumerate() {
            assert_eq!((*seq, *stamp, *map_id), (i as u64, 1000 + i as u64, 7));
            assert_ne!(*status, PoseStatus::InvalidInput as u32);
        }
        assert_eq!(fl.counters.frames_in, images.len() as u64);
        // Two frames before one pass: the older is counted as overwritten, the newer answered.
        send(10, &images[1]);
        send(11, &images[2]);
        assert!(fl.on_frames().unwrap());
        assert_eq!((fl.counters.overwritten, fl.counters.upstream_gaps), (1, 10 - 4 - 1));
        let p = reader.receive().unwrap().unwrap();
        assert_eq!(p.frame_seq, 11);
        // A repeated seq is refused with its reason.
        send(11, &images[3]);
        assert!(fl.on_frames().unwrap());
        let p = reader.receive().unwrap().unwrap();
        assert_eq!((p.status, p.reason), (PoseStatus::InvalidInput as u32, Reason::SeqNotIncreasing as u32));
        drop((fl, publisher, reader, frames_svc, pose_svc, node));
        services::forget_prefix(&prefix);
    }
}
