//! Tracking between fixes (`[track] enabled`): the continuous pose on most frames without a
//! feature extractor in the frame's path.
//!
//! Once a frame has a guided pose (HGVL's guided matching at the prior or at SCR's pose), its
//! anchors (query keypoints tied to map points) are followed into each next frame by
//! plumb-track's Lucas-Kanade and the pose is solved from them. Meanwhile a worker thread runs
//! the guided localisation again, at the tracked pose of the frame it was started on; its
//! anchors are taken up exactly `anchor_lag_frames` frames later (carried across the frames in
//! between from that frame's stored pyramid), so the tracks keep being renewed from the map
//! while the frame loop only pays for the pyramid, the windows and one PnP. The fixed lag makes
//! a replay's poses the same whatever the machine's speed; only the wait for a late fix shows
//! in the frame's time.
//!
//! A frame the tracks cannot localise falls through to the localiser's own path, whose guided
//! pose seeds the tracks again.

use std::collections::VecDeque;
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Instant;

use plumb_geometry::{Camera, Pose};
use plumb_hgvl::{Anchor, Hgvl, HgvlOptions, HgvlOutcome, HgvlResult};
use plumb_track::{Followed, Pyramid, Track, TrackOptions, Tracker, predict};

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
    /// Why the tracks gave no pose (the frame then went to the localiser's own path).
    pub failure: Option<String>,
}

/// A tracked frame's answer.
pub struct Tracked {
    pub fix: Fix,
    pub inliers: usize,
    pub times: FlowTimes,
}

struct Job {
    image: plumb_features::RgbImage,
    camera: Camera,
    prior: Pose,
}

type Done = Result<HgvlResult, String>;

/// The guided localisation on its own thread, with its own HGVL on the shared map.
struct AnchorWorker {
    jobs: Option<mpsc::Sender<Job>>,
    done: mpsc::Receiver<Done>,
    thread: Option<JoinHandle<()>>,
}

impl AnchorWorker {
    fn start(map: &SharedMap, opts: &HgvlOptions) -> Result<Self, OpenError> {
        let mut hgvl = Hgvl::open(map, opts)?;
        let (jobs, inbox) = mpsc::channel::<Job>();
        let (outbox, done) = mpsc::channel::<Done>();
        let thread = std::thread::Builder::new()
            .name("plumb-anchor".into())
            .spawn(move || {
                for job in inbox {
                    let r = hgvl.guided_query(&job.image, &job.camera).and_then(|q| hgvl.localise_tracked(&q, &job.prior)).map_err(|e| e.to_string());
                    if outbox.send(r).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| OpenError::Thread(e.to_string()))?;
        Ok(Self { jobs: Some(jobs), done, thread: Some(thread) })
    }

    fn send(&self, job: Job) -> bool {
        self.jobs.as_ref().is_some_and(|j| j.send(job).is_ok())
    }

    fn wait(&self) -> Done {
        self.done.recv().unwrap_or_else(|_| Err("the anchor worker stopped".into()))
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

/// A fix the worker is running: started on `frame`; `stale` when the tracks it belongs to
/// ended before it came back (its anchors are then dropped).
struct Pending {
    frame: u64,
    stale: bool,
}

pub struct Flow {
    opts: TrackOptions,
    tracker: Tracker,
    /// The last `anchor_lag_frames + 1` frames' pyramids, oldest first.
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
    pending: Option<Pending>,
    pub report: FlowReport,
}

impl Flow {
    pub fn open(map: &SharedMap, hgvl: &HgvlOptions, opts: &TrackOptions) -> Result<Self, OpenError> {
        Ok(Self {
            opts: *opts,
            tracker: Tracker::default(),
            ring: VecDeque::with_capacity(opts.anchor_lag_frames + 2),
            tracks: Vec::new(),
            carried: Vec::new(),
            frame: 0,
            last: None,
            before: None,
            anchor_confidence: 0.0,
            worker: AnchorWorker::start(map, hgvl)?,
            pending: None,
            report: FlowReport::default(),
        })
    }

    /// The frame's pose from the tracks, or `None` (the caller's own path takes the frame and
    /// hands its result to [`Self::seed`]).
    pub fn localise(&mut self, frame: &FrameInput) -> Result<Option<Tracked>, FrameError> {
        self.report = FlowReport::default();
        let mut times = FlowTimes::default();
        let t = Instant::now();
        self.frame += 1;
        self.push_pyramid(frame);
        times.pyramid_ms = ms(t);
        let continuing = self.last.is_some() && frame.prior == self.last && !self.tracks.is_empty();
        let Some(prior) = frame.prior.filter(|_| continuing) else {
            self.end_tracks();
            return Ok(None);
        };
        let predicted = self.before.map_or(prior, |b| predict(&b, &prior));
        let t = Instant::now();
        let carried = self.take_up_due_fix(frame.camera, &predicted);
        times.anchor_wait_ms = carried.as_ref().map_or(0.0, |c| c.wait_ms);
        let (prev, next) = last_two(&self.ring);
        self.report.followed = self.tracker.follow(prev, next, &mut self.tracks, frame.camera, &predicted, &self.opts.lk);
        if let Some(c) = carried {
            // The fix's anchors join the surviving tracks; an old track on the same pixel as an
            // anchor is the same map point seen again and gives way to it.
            self.report.anchors_taken = Some(c.count);
            let carried = &self.carried;
            self.tracks.retain(|t| !carried.iter().any(|a| (a.pixel[0] - t.pixel[0]).hypot(a.pixel[1] - t.pixel[1]) < SAME_POINT_PX));
            // The fresh anchors first: they are kept when the cap cuts.
            self.carried.append(&mut self.tracks);
            self.carried.truncate(self.opts.max_tracks);
            std::mem::swap(&mut self.tracks, &mut self.carried);
        }
        times.follow_ms = ms(t) - times.anchor_wait_ms;
        let t = Instant::now();
        let solved = self.tracker.solve(&mut self.tracks, frame.camera, &prior, &self.opts);
        times.pnp_ms = ms(t);
        match solved {
            Ok(e) => {
                self.report.inliers = e.num_inliers;
                self.before = self.last;
                self.last = Some(e.pose);
                self.start_fix(frame, e.pose);
                Ok(Some(Tracked {
                    fix: Fix { pose: e.pose, covariance: Some(e.covariance), confidence: self.anchor_confidence },
                    inliers: e.num_inliers,
                    times,
                }))
            }
            Err(failure) => {
                self.report.failure = Some(failure.to_string());
                self.end_tracks();
                Ok(None)
            }
        }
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

    fn end_tracks(&mut self) {
        self.tracks.clear();
        self.last = None;
        self.before = None;
        if let Some(p) = &mut self.pending {
            p.stale = true;
        }
    }

    fn push_pyramid(&mut self, frame: &FrameInput) {
        let keep = self.opts.anchor_lag_frames + 1;
        let mut pyramid = if self.ring.len() >= keep { self.ring.pop_front().map(|(_, p)| p).unwrap_or_default() } else { Pyramid::default() };
        let img = frame.image;
        pyramid.build_from_rgb(img.as_raw(), img.width() as usize, img.height() as usize, self.opts.lk.levels);
        self.ring.push_back((self.frame, pyramid));
    }

    /// The worker's fix when it is due on this frame: its anchors followed from its frame into
    /// this one, in `self.carried`.
    fn take_up_due_fix(&mut self, camera: &Camera, predicted: &Pose) -> Option<Carried> {
        let due = self.pending.as_ref().is_some_and(|p| self.frame >= p.frame + self.opts.anchor_lag_frames as u64);
        if !due {
            return None;
        }
        let pending = self.pending.take()?;
        self.carried.clear();
        let t = Instant::now();
        let done = self.worker.wait();
        let wait_ms = ms(t);
        let result = done.ok().filter(|_| !pending.stale)?;
        if !matches!(result.outcome, HgvlOutcome::Found(_)) {
            return Some(Carried { count: 0, wait_ms });
        }
        let from = pyramid_of(&self.ring, pending.frame)?;
        let next = &self.ring.back()?.1;
        self.carried = to_tracks(&result.anchors, result.query_scale, self.opts.max_tracks);
        self.tracker.follow(from, next, &mut self.carried, camera, predicted, &self.opts.lk);
        self.anchor_confidence = result.confidence();
        Some(Carried { count: self.carried.len(), wait_ms })
    }

    /// Starts the worker's guided localisation of this frame at `pose`, unless one is running.
    fn start_fix(&mut self, frame: &FrameInput, pose: Pose) {
        if self.pending.is_some() {
            return;
        }
        let img = frame.image;
        let Ok(image) = plumb_features::RgbImage::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw()) else { return };
        if self.worker.send(Job { image, camera: *frame.camera, prior: pose }) {
            self.pending = Some(Pending { frame: self.frame, stale: false });
        }
    }
}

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

struct Carried {
    count: usize,
    wait_ms: f64,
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
