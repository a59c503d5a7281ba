//! Tracking between fixes (`[track] enabled`): the continuous pose on most frames without a
//! feature extractor in the frame's path.
//!
//! Once a frame has a guided pose (HGVL's guided matching at the prior or at SCR's pose, or an
//! HGVL re-localisation), its anchors (query keypoints tied to map points) are followed into
//! each next frame by plumb-track's Lucas-Kanade and the pose is solved from them. Meanwhile a
//! worker thread runs the guided localisation again, at the tracked pose of the frame it was
//! started on; its anchors are taken up `anchor_lag_frames` frames later (carried across the
//! frames in between from that frame's stored pyramid), so the tracks keep being renewed from
//! the map while the frame loop only pays for the pyramid, the windows and one PnP. The lag is
//! counted in frames, so a replay's poses do not depend on the machine's speed as long as the
//! fixes come back within `max_anchor_wait_ms`; a later one is taken up on a later frame.
//!
//! A frame the tracks cannot localise either falls through to the localiser's own path, whose
//! guided pose seeds the tracks again (`recovery = "inline"`), or has no pose at once while the
//! worker's recovery fix resumes the tracks (`recovery = "worker"`).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use plumb_geometry::{Camera, Pose};
use plumb_hgvl::{Anchor, Hgvl, HgvlOptions, HgvlOutcome, HgvlResult};
use plumb_track::{Followed, Pyramid, Recovery, Track, TrackFailure, TrackOptions, Tracker, predict};

use super::{Fix, FrameError, FrameInput, OpenError, SharedMap};

/// Wall time of a tracked frame's stages, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FlowTimes {
    pub pyramid_ms: f64,
    /// Waiting for the worker's fix that was due on this frame (0 when it was ready).
    pub anchor_wait_ms: f64,
    pub follow_ms: f64,
    pub pnp_ms: f64,
}

/// What the last frame's tracking did, for the replay's details.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FlowReport {
    pub followed: Followed,
    pub inliers: usize,
    /// A worker fix was taken up on this frame, with this many anchors carried into it.
    pub anchors_taken: Option<usize>,
    /// Why the tracks gave no pose.
    pub failure: Option<String>,
    /// The pose came from a recovery fix (`recovery = "worker"`).
    pub recovered: bool,
    /// The tracked pose's standard deviations along its weakest direction and axis (m, deg).
    pub std: Option<(f64, f64)>,
}

/// A tracked frame's answer.
pub struct Tracked {
    pub fix: Fix,
    pub inliers: usize,
    pub times: FlowTimes,
}

/// Why the tracking gave a frame no pose (`recovery = "worker"`: the frame loop then answers
/// at once instead of running the localiser's own path).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlowNoPose {
    #[error("tracks: {0}")]
    Lost(TrackFailure),
    #[error("tracks lost; a guided fix runs beside the loop and takes them up {due_in} frame(s) on")]
    Recovering { due_in: u64 },
    #[error("the recovery fix found no pose: {0}")]
    RecoveryFailed(String),
    #[error("no tracks and no pose to take them up from (a pose from elsewhere, e.g. HGVL, restarts them)")]
    NoTracks,
}

/// The tracking's answer on one frame.
// Returned by value once per frame, as `Outcome`: boxing the fix would allocate per frame.
#[allow(clippy::large_enum_variant)]
pub enum FlowAnswer {
    Tracked(Tracked),
    /// No pose, answered at once (`recovery = "worker"`).
    NoPose(FlowNoPose, FlowTimes),
    /// The localiser's own path takes the frame (`recovery = "inline"`), then [`Flow::seed`].
    Untracked,
}

struct Job {
    /// The frame as the camera gave it; the worker converts it for ALIKED, not the loop.
    image: image::RgbImage,
    camera: Camera,
    prior: Pose,
    kind: JobKind,
    generation: u64,
}

type Done = Result<HgvlResult, String>;

/// The guided localisation on its own thread, with its own HGVL on the shared map.
struct AnchorWorker {
    jobs: Option<mpsc::Sender<Job>>,
    done: mpsc::Receiver<Done>,
    /// Jobs of an older generation are skipped (their tracks ended before they ran).
    generation: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl AnchorWorker {
    fn start(map: &SharedMap, opts: &HgvlOptions) -> Result<Self, OpenError> {
        let mut hgvl = Hgvl::open(map, opts)?;
        let (jobs, inbox) = mpsc::channel::<Job>();
        let (outbox, done) = mpsc::channel::<Done>();
        let generation = Arc::new(AtomicU64::new(0));
        let current = Arc::clone(&generation);
        let thread = std::thread::Builder::new()
            .name("plumb-anchor".into())
            .spawn(move || {
                for job in inbox {
                    let r = if job.generation < current.load(Ordering::Acquire) {
                        Err("skipped: its tracks ended".to_string())
                    } else {
                        // Renewing tracks that hold: a pose far from theirs is refused. A
                        // recovery may start from an older pose (the service's HGVL fix of a
                        // frame some time back): the fix's acceptance alone judges it.
                        let (w, h) = (job.image.width() as usize, job.image.height() as usize);
                        plumb_features::RgbImage::from_rgb8(w, h, job.image.as_raw())
                            .map_err(|e| plumb_hgvl::FrameError::Input(e.to_string()))
                            .and_then(|rgb| hgvl.guided_query(&rgb, &job.camera))
                            .and_then(|q| match job.kind {
                                JobKind::Renew => hgvl.localise_tracked(&q, &job.prior),
                                JobKind::Recover => hgvl.localise_guided(&q, &job.prior),
                            })
                            .map_err(|e| e.to_string())
                    };
                    if outbox.send(r).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| OpenError::Thread(e.to_string()))?;
        Ok(Self { jobs: Some(jobs), done, generation, thread: Some(thread) })
    }

    fn send(&self, job: Job) -> bool {
        self.jobs.as_ref().is_some_and(|j| j.send(job).is_ok())
    }

    /// The next result, if it comes back before `deadline`.
    fn wait_until(&self, deadline: Instant) -> Option<Done> {
        match self.done.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
            Ok(done) => Some(done),
            Err(mpsc::RecvTimeoutError::Timeout) => None,
            Err(mpsc::RecvTimeoutError::Disconnected) => Some(Err("the anchor worker stopped".into())),
        }
    }

    /// Jobs sent so far belong to tracks that ended.
    fn new_generation(&self) -> u64 {
        self.generation.fetch_add(1, Ordering::AcqRel) + 1
    }
}

impl Drop for AnchorWorker {
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Why a fix was sent to the worker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum JobKind {
    /// Fresh anchors for tracks that still hold.
    Renew,
    /// The tracks were lost on this frame: a pose to resume them from.
    Recover,
}

/// A fix the worker is running, started on `frame`.
struct Pending {
    frame: u64,
    kind: JobKind,
    generation: u64,
}

/// A fix taken up on this frame: the worker's, or one from elsewhere ([`Flow::adopt_past`]).
struct DueFix {
    /// The frame it localised.
    frame: u64,
    kind: JobKind,
    /// Its pose and anchors, or why it has none.
    found: Result<FoundFix, String>,
}

struct FoundFix {
    pose: Pose,
    anchors: Vec<Anchor>,
    /// The anchors' resolution relative to the frame's.
    scale: f64,
    confidence: f64,
}

impl FoundFix {
    fn of(result: HgvlResult) -> Result<Self, String> {
        match result.pose() {
            Some(pose) => Ok(Self { pose, confidence: result.confidence(), scale: result.query_scale, anchors: result.anchors }),
            None => Err(result.outcome.no_pose().map_or_else(String::new, |r| r.to_string())),
        }
    }
}

pub struct Flow {
    opts: TrackOptions,
    tracker: Tracker,
    /// The last `anchor_lag_frames + 1 + LATE_FRAMES` frames' pyramids, oldest first.
    ring: VecDeque<(u64, Pyramid)>,
    tracks: Vec<Track>,
    carried: Vec<Track>,
    frame: u64,
    /// Poses this tracker stands behind on the last two frames: the tracks continue only from
    /// a frame whose prior is the pose published on the frame before.
    last: Option<Pose>,
    before: Option<Pose>,
    /// The confidence of the fix the tracks came from (not calibrated on tracked poses).
    anchor_confidence: f64,
    worker: AnchorWorker,
    generation: u64,
    /// Fixes sent to the worker, in the order they come back.
    pending: VecDeque<Pending>,
    /// A fix from elsewhere for a past frame, taken up on the next one.
    adopted: Option<DueFix>,
    /// The last prior a recovery started from (tried once).
    recovered_from: Option<Pose>,
    pub report: FlowReport,
}

impl Flow {
    pub fn open(map: &SharedMap, hgvl: &HgvlOptions, opts: &TrackOptions) -> Result<Self, OpenError> {
        Ok(Self {
            opts: *opts,
            tracker: Tracker::default(),
            ring: VecDeque::with_capacity(opts.anchor_lag_frames + 2 + LATE_FRAMES),
            tracks: Vec::new(),
            carried: Vec::new(),
            frame: 0,
            last: None,
            before: None,
            anchor_confidence: 0.0,
            worker: AnchorWorker::start(map, hgvl)?,
            generation: 0,
            pending: VecDeque::new(),
            adopted: None,
            recovered_from: None,
            report: FlowReport::default(),
        })
    }

    /// The frame's pose from the tracks, a "no pose" answered at once, or the caller's own
    /// path (which then hands its result to [`Self::seed`]).
    pub fn localise(&mut self, frame: &FrameInput) -> Result<FlowAnswer, FrameError> {
        self.report = FlowReport::default();
        let mut times = FlowTimes::default();
        let t = Instant::now();
        self.frame += 1;
        self.push_pyramid(frame);
        times.pyramid_ms = ms(t);
        let t = Instant::now();
        let due = self.take_up_due_fix();
        times.anchor_wait_ms = ms(t);
        let continuing = self.last.is_some() && frame.prior == self.last && !self.tracks.is_empty();
        match frame.prior.filter(|_| continuing) {
            Some(prior) => self.continue_tracks(frame, prior, due, times),
            None => self.restart_tracks(frame, due, times),
        }
    }

    /// Tracks that held on the last frame: followed into this one, with a due fix's anchors.
    fn continue_tracks(&mut self, frame: &FrameInput, prior: Pose, due: Option<DueFix>, mut times: FlowTimes) -> Result<FlowAnswer, FrameError> {
        let predicted = self.before.map_or(prior, |b| predict(&b, &prior));
        let t = Instant::now();
        let (prev, next) = last_two(&self.ring);
        self.report.followed = self.tracker.follow(prev, next, &mut self.tracks, frame.camera, &predicted, &self.opts.lk);
        if let Some(due) = due {
            let count = self.carry(&due, frame.camera, &predicted);
            self.report.anchors_taken = Some(count);
            // The fix's anchors join the surviving tracks; an old track on the same pixel as an
            // anchor is the same map point seen again and gives way to it.
            let carried = &self.carried;
            self.tracks.retain(|t| !carried.iter().any(|a| (a.pixel[0] - t.pixel[0]).hypot(a.pixel[1] - t.pixel[1]) < SAME_POINT_PX));
            // The fresh anchors first: they are kept when the cap cuts.
            self.carried.append(&mut self.tracks);
            self.carried.truncate(self.opts.max_tracks);
            std::mem::swap(&mut self.tracks, &mut self.carried);
        }
        times.follow_ms = ms(t);
        match self.solve(frame, &prior, &mut times) {
            Ok(tracked) => Ok(FlowAnswer::Tracked(tracked)),
            Err(failure) => {
                self.report.failure = Some(failure.to_string());
                self.end_tracks();
                match self.opts.recovery {
                    Recovery::Inline => Ok(FlowAnswer::Untracked),
                    Recovery::Worker => {
                        self.send_fix(frame, predicted, JobKind::Recover);
                        Ok(FlowAnswer::NoPose(FlowNoPose::Lost(failure), times))
                    }
                }
            }
        }
    }

    /// No tracks to follow: inline, the caller's path; on the worker, a due recovery fix's
    /// anchors, or a recovery fix started at a pose from elsewhere.
    fn restart_tracks(&mut self, frame: &FrameInput, due: Option<DueFix>, mut times: FlowTimes) -> Result<FlowAnswer, FrameError> {
        self.end_tracks();
        let inline = self.opts.recovery == Recovery::Inline;
        // A pose from elsewhere tied to map points comes first (both modes), then the worker's
        // recovery.
        let due = self.adopted.take().or(due.filter(|d| d.kind == JobKind::Recover && !inline));
        if let Some(due) = due {
            let at = match &due.found {
                Ok(found) => found.pose,
                Err(why) => return Ok(FlowAnswer::NoPose(FlowNoPose::RecoveryFailed(why.clone()), times)),
            };
            let t = Instant::now();
            let count = self.carry(&due, frame.camera, &at);
            self.report.anchors_taken = Some(count);
            std::mem::swap(&mut self.tracks, &mut self.carried);
            times.follow_ms = ms(t);
            // The gate is the fix's pose, some frames back: it widens with them.
            let frames = (self.frame - due.frame).max(1) as f64;
            let widen = (frames / self.opts.anchor_lag_frames as f64).max(1.0);
            return match self.solve_gated(frame, &at, widen, &mut times) {
                Ok(tracked) => {
                    self.report.recovered = true;
                    Ok(FlowAnswer::Tracked(tracked))
                }
                Err(failure) => {
                    self.report.failure = Some(failure.to_string());
                    self.end_tracks();
                    if inline { Ok(FlowAnswer::Untracked) } else { Ok(FlowAnswer::NoPose(FlowNoPose::Lost(failure), times)) }
                }
            };
        }
        if inline {
            return Ok(FlowAnswer::Untracked);
        }
        if let Some(p) = self.pending.iter().find(|p| p.kind == JobKind::Recover && p.generation == self.generation) {
            let due_in = (p.frame + self.opts.anchor_lag_frames as u64).saturating_sub(self.frame);
            return Ok(FlowAnswer::NoPose(FlowNoPose::Recovering { due_in }, times));
        }
        // A pose from elsewhere (the service's HGVL fix, the replay's escalation), once: resume
        // there. (The live loop keeps its last pose as the prior while lost.)
        if let Some(prior) = frame.prior.filter(|p| self.recovered_from != Some(*p)) {
            self.recovered_from = Some(prior);
            self.send_fix(frame, prior, JobKind::Recover);
            return Ok(FlowAnswer::NoPose(FlowNoPose::Recovering { due_in: self.opts.anchor_lag_frames as u64 }, times));
        }
        Ok(FlowAnswer::NoPose(FlowNoPose::NoTracks, times))
    }

    /// The pose from the tracks, gated at `prior`; on success a renewing fix is started.
    fn solve(&mut self, frame: &FrameInput, prior: &Pose, times: &mut FlowTimes) -> Result<Tracked, TrackFailure> {
        self.solve_gated(frame, prior, 1.0, times)
    }

    /// [`Self::solve`] with the motion gate `widen` times the configured one.
    fn solve_gated(&mut self, frame: &FrameInput, prior: &Pose, widen: f64, times: &mut FlowTimes) -> Result<Tracked, TrackFailure> {
        let opts = TrackOptions { max_shift_m: self.opts.max_shift_m * widen, max_shift_deg: (self.opts.max_shift_deg * widen).min(180.0), ..self.opts };
        let t = Instant::now();
        let solved = self.tracker.solve(&mut self.tracks, frame.camera, prior, &opts);
        times.pnp_ms = ms(t);
        let e = solved?;
        self.report.inliers = e.num_inliers;
        self.report.std = Some(e.weakest_std());
        self.before = self.last;
        self.last = Some(e.pose);
        if self.pending.is_empty() {
            self.send_fix(frame, e.pose, JobKind::Renew);
        }
        Ok(Tracked { fix: Fix { pose: e.pose, covariance: Some(e.covariance), confidence: self.anchor_confidence }, inliers: e.num_inliers, times: *times })
    }

    /// The localiser's own answer on this frame: its guided pose's anchors become the tracks;
    /// anything else leaves the frame without tracks.
    pub fn seed(&mut self, published: Option<&Fix>, guided: Option<&HgvlResult>) {
        self.end_tracks();
        let (Some(fix), Some(g)) = (published, guided) else { return };
        if !matches!(g.outcome, HgvlOutcome::Found(_)) || g.pose() != Some(fix.pose) || g.anchors.is_empty() {
            return;
        }
        self.tracks = to_tracks(&g.anchors, g.query_scale, self.opts.max_tracks);
        self.anchor_confidence = g.confidence();
        self.last = Some(fix.pose);
    }

    /// A pose another localiser published on `frame` (which this one did not see): its anchors
    /// become the tracks, from this frame on.
    pub fn adopt(&mut self, frame: &FrameInput, fix: &Fix, anchors: &[Anchor], scale: f64) {
        self.frame += 1;
        self.push_pyramid(frame);
        self.end_tracks();
        self.tracks = to_tracks(anchors, scale, self.opts.max_tracks);
        self.anchor_confidence = fix.confidence;
        self.last = Some(fix.pose);
    }

    /// A pose another localiser published for the frame `frames_ago` frames before the last
    /// one this tracker saw (the service's HGVL re-localisation, which ran beside the loop):
    /// the next frame carries its anchors from that frame, if its pyramid is still kept.
    pub fn adopt_past(&mut self, frames_ago: usize, fix: &Fix, anchors: &[Anchor], scale: f64) {
        let frame = self.frame.saturating_sub(frames_ago as u64);
        if pyramid_of(&self.ring, frame).is_none() || anchors.is_empty() {
            return;
        }
        let found = FoundFix { pose: fix.pose, anchors: anchors.to_vec(), scale, confidence: fix.confidence };
        self.adopted = Some(DueFix { frame, kind: JobKind::Recover, found: Ok(found) });
    }

    /// The tracks are over: fixes sent for them are skipped or dropped when they come back.
    fn end_tracks(&mut self) {
        if !self.tracks.is_empty() || self.last.is_some() {
            self.generation = self.worker.new_generation();
        }
        self.tracks.clear();
        self.last = None;
        self.before = None;
    }

    fn push_pyramid(&mut self, frame: &FrameInput) {
        let keep = self.opts.anchor_lag_frames + 1 + LATE_FRAMES;
        let mut pyramid = if self.ring.len() >= keep { self.ring.pop_front().map(|(_, p)| p).unwrap_or_default() } else { Pyramid::default() };
        let img = frame.image;
        pyramid.build_from_rgb(img.as_raw(), img.width() as usize, img.height() as usize, self.opts.lk.levels);
        self.ring.push_back((self.frame, pyramid));
    }

    /// The fixes due on this frame, in the order sent; the last one of the current generation
    /// with a pose is returned (older generations' are dropped).
    fn take_up_due_fix(&mut self) -> Option<DueFix> {
        let mut taken = None;
        let deadline = Instant::now() + Duration::from_secs_f64(self.opts.max_anchor_wait_ms / 1e3);
        while let Some(p) = self.pending.front() {
            if self.frame < p.frame + self.opts.anchor_lag_frames as u64 {
                break;
            }
            // Not back by the deadline: it stays pending for a later frame.
            let Some(done) = self.worker.wait_until(deadline) else { break };
            let p = self.pending.pop_front()?;
            if p.generation != self.generation {
                continue;
            }
            match done.map(FoundFix::of) {
                Ok(Ok(found)) => {
                    self.anchor_confidence = found.confidence;
                    taken = Some(DueFix { frame: p.frame, kind: p.kind, found: Ok(found) });
                }
                Ok(Err(why)) if p.kind == JobKind::Recover => taken = Some(DueFix { frame: p.frame, kind: p.kind, found: Err(why) }),
                _ => {}
            }
        }
        taken
    }

    /// A due fix's anchors followed from its frame into this one, in `self.carried`; how many.
    fn carry(&mut self, due: &DueFix, camera: &Camera, predicted: &Pose) -> usize {
        self.carried.clear();
        let (Some(from), Some((_, next)), Ok(found)) = (pyramid_of(&self.ring, due.frame), self.ring.back(), &due.found) else { return 0 };
        self.carried = to_tracks(&found.anchors, found.scale, self.opts.max_tracks);
        self.tracker.follow(from, next, &mut self.carried, camera, predicted, &self.opts.lk);
        self.carried.len()
    }

    /// Sends the worker the guided localisation of this frame at `pose`.
    fn send_fix(&mut self, frame: &FrameInput, pose: Pose, kind: JobKind) {
        let job = Job { image: frame.image.clone(), camera: *frame.camera, prior: pose, kind, generation: self.generation };
        if self.worker.send(job) {
            self.pending.push_back(Pending { frame: self.frame, kind, generation: self.generation });
        }
    }
}

/// A fix that comes back up to this many frames after it was due (or an HGVL re-localisation
/// this many frames old) can still be carried from its frame: the ring of pyramids keeps them.
const LATE_FRAMES: usize = 8;

/// Two tracks this close (pixels) follow the same map point.
const SAME_POINT_PX: f32 = 1.5;

/// The newest frame's pyramid and the one before (the same when there is one).
fn last_two(ring: &VecDeque<(u64, Pyramid)>) -> (&Pyramid, &Pyramid) {
    let n = ring.len();
    (&ring[n.saturating_sub(2)].1, &ring[n - 1].1)
}

fn pyramid_of(ring: &VecDeque<(u64, Pyramid)>, frame: u64) -> Option<&Pyramid> {
    ring.iter().find(|(f, _)| *f == frame).map(|(_, p)| p)
}

/// Anchors at the working resolution as tracks at the camera's (plumb's pixel-centre
/// convention: x -> (x + 0.5) / s - 0.5), best first.
fn to_tracks(anchors: &[Anchor], scale: f64, max: usize) -> Vec<Track> {
    let s = scale as f32;
    anchors.iter().take(max).map(|a| Track { pixel: [(a.pixel[0] + 0.5) / s - 0.5, (a.pixel[1] + 0.5) / s - 0.5], point: a.point }).collect()
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}
