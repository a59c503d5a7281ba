//! SCR behind the [`Localiser`] interface: the continuous pose on every frame (plumb-scr:
//! fixed-size encoder + site head on ONNX Runtime, fixed-budget DSAC*-style RANSAC).

use plumb_hgvl::{GuidedQuery, Hgvl, HgvlOptions, HgvlOutcome, HgvlResult};
use plumb_scr::{Scr, ScrOptions, ScrOutcome, ScrOutput};
use plumb_track::{Recovery, TrackOptions};

use super::flow::{Flow, FlowAnswer};
use super::{Fix, FrameError, FrameInput, Localised, Localiser, NoPose, OpenError, Outcome, SharedMap, StageTimes};

pub struct ScrLocaliser {
    scr: Scr,
    /// SCR's output on the last frame; `None` when the frame was localised at its prior alone.
    last: Option<ScrOutput>,
    /// `[hgvl.guided] refine_scr`: HGVL's guided localisation at the prior or SCR's pose.
    guided: Option<Guided>,
    /// `[track] enabled`: map points followed between guided fixes.
    flow: Option<Flow>,
}

/// The guided refinement's state: HGVL, whether it tries the prior first, and the last result.
struct Guided {
    hgvl: Hgvl,
    at_prior: bool,
    last: Option<(Seed, HgvlResult)>,
    /// Why the try at the prior gave no pose, when SCR's pose was tried after it.
    prior_failure: Option<String>,
}

/// Where a guided localisation started from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Seed {
    /// The frame's prior (the last published pose).
    Prior,
    /// SCR's best pose of the frame.
    Scr,
}

impl Seed {
    fn name(self) -> &'static str {
        match self {
            Self::Prior => "prior",
            Self::Scr => "scr",
        }
    }
}

impl ScrLocaliser {
    /// Opens the map's SCR sections (`scr/encoder`, `scr/head`, `scr`) and allocates every
    /// per-frame buffer; fails with the bundle named when it was built without SCR. With
    /// `hgvl.guided.refine_scr` it opens HGVL too, for the guided refinement of SCR's poses,
    /// and with `track.enabled` (which needs it; the config's validation says so) the tracking
    /// between guided fixes and its worker thread.
    pub fn open(map: &SharedMap, opts: &ScrOptions, hgvl: &HgvlOptions, track: &TrackOptions) -> Result<Self, OpenError> {
        let scr = Scr::open(map, opts).map_err(|e| OpenError::Scr(Box::new(e)))?;
        let flow = if track.enabled && hgvl.guided.refine_scr { Some(Flow::open(map, hgvl, track)?) } else { None };
        // With recovery on the worker no frame takes the guided path here: its HGVL (models,
        // sessions) would only be opened.
        let worker_only = flow.is_some() && track.recovery == Recovery::Worker;
        let guided = if hgvl.guided.refine_scr && !worker_only {
            Some(Guided { hgvl: Hgvl::open(map, hgvl)?, at_prior: hgvl.guided.at_prior, last: None, prior_failure: None })
        } else {
            None
        };
        Ok(Self { scr, last: None, guided, flow })
    }

    /// A pose found beside the loop for the frame `frames_ago` frames before the last one this
    /// localiser saw (the service's HGVL re-localisation): the tracking (`[track]`) takes up its
    /// anchors from that frame on the next one. Without tracking: ignored.
    pub fn adopt_past(&mut self, frames_ago: usize, fix: &Fix, anchors: &[plumb_hgvl::Anchor], scale: f64) {
        if let Some(flow) = self.flow.as_mut() {
            flow.adopt_past(frames_ago, fix, anchors, scale);
        }
    }
}

/// SCR on the frame, its output kept for the replay's details.
fn run_scr(scr: &mut Scr, last: &mut Option<ScrOutput>, frame: &FrameInput) -> Result<ScrOutput, FrameError> {
    let r = scr.localise_near(frame.image.as_raw(), frame.camera, frame.prior.as_ref()).map_err(|e| FrameError::BadInput(e.to_string()))?;
    *last = Some(r);
    Ok(r)
}

impl Guided {
    /// Tracking at the prior first; SCR (`run_scr`) only when that gives no pose, then guided
    /// matching at SCR's pose on the same extraction.
    fn localise(&mut self, frame: &FrameInput, run_scr: impl FnOnce() -> Result<ScrOutput, FrameError>) -> Result<Localised, FrameError> {
        self.last = None;
        self.prior_failure = None;
        let img = frame.image;
        let rgb =
            plumb_features::RgbImage::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw()).map_err(|e| FrameError::BadInput(e.to_string()))?;
        let hgvl_err = |e: plumb_hgvl::FrameError| FrameError::BadInput(e.to_string());
        // Tracking: guided matching at the last published pose; SCR is not needed when it holds.
        let mut query: Option<GuidedQuery> = None;
        let mut at_prior: Option<HgvlResult> = None;
        if let (true, Some(prior)) = (self.at_prior, frame.prior.as_ref()) {
            let q = self.hgvl.guided_query(&rgb, frame.camera).map_err(hgvl_err)?;
            let g = self.hgvl.localise_tracked(&q, prior).map_err(hgvl_err)?;
            if let Some(fix) = guided_fix(&g) {
                let localised = Localised { outcome: Outcome::Found(fix), inliers: g.inliers, stages: StageTimes::Guided(g.timings) };
                self.last = Some((Seed::Prior, g));
                return Ok(localised);
            }
            query = Some(q);
            at_prior = Some(g);
        }
        let r = run_scr()?;
        let Some(seed) = r.candidate else {
            let mut stages = StageTimes::Scr(r.times);
            if let Some(g) = at_prior {
                stages = StageTimes::ScrGuided(r.times, g.timings);
                self.last = Some((Seed::Prior, g));
            }
            return Ok(Localised { outcome: scr_outcome(&r), inliers: r.inliers, stages });
        };
        // Guided matching at SCR's pose, also at one too weak to publish: a pose the fix's
        // acceptance passes replaces SCR's; otherwise SCR's own answer stands.
        let q = match query {
            Some(q) => q,
            None => self.hgvl.guided_query(&rgb, frame.camera).map_err(hgvl_err)?,
        };
        let mut g = self.hgvl.localise_guided(&q, &seed).map_err(hgvl_err)?;
        if let Some(first) = &at_prior {
            self.prior_failure = Some(failure_of(first).unwrap_or_default());
            // Both tries share one extraction: its time once, both searches and solves.
            g.timings.matching_ms += first.timings.matching_ms;
            g.timings.pnp_ms += first.timings.pnp_ms;
            g.timings.refine_ms += first.timings.refine_ms;
            g.timings.total_ms += first.timings.total_ms - first.timings.features_ms;
        }
        let stages = StageTimes::ScrGuided(r.times, g.timings);
        let refined = guided_fix(&g);
        let inliers = if refined.is_some() { g.inliers } else { r.inliers };
        self.last = Some((Seed::Scr, g));
        Ok(Localised { outcome: refined.map_or(scr_outcome(&r), Outcome::Found), inliers, stages })
    }
}

fn scr_outcome(r: &ScrOutput) -> Outcome {
    match r.outcome {
        ScrOutcome::Found(e) => Outcome::Found(Fix { pose: e.pose, covariance: None, confidence: e.confidence }),
        ScrOutcome::NoPose(reason) => Outcome::NoPose(NoPose::Scr(reason)),
    }
}

fn guided_fix(g: &HgvlResult) -> Option<Fix> {
    match &g.outcome {
        HgvlOutcome::Found(e) => Some(Fix { pose: e.pose, covariance: Some(e.covariance), confidence: g.confidence() }),
        HgvlOutcome::NoPose(_) => None,
    }
}

fn failure_of(g: &HgvlResult) -> Option<String> {
    match &g.outcome {
        HgvlOutcome::NoPose(reason) => Some(reason.to_string()),
        HgvlOutcome::Found(_) => None,
    }
}

impl Localiser for ScrLocaliser {
    fn name(&self) -> &'static str {
        "scr"
    }

    /// Without the guided refinement it does not allocate (tested): SCR's outcome and times
    /// are plain data.
    fn localise(&mut self, frame: &FrameInput) -> Result<Localised, FrameError> {
        let img = frame.image;
        if img.width() != frame.camera.width || img.height() != frame.camera.height {
            return Err(FrameError::BadInput(format!("frame is {}x{}, the camera {}x{}", img.width(), img.height(), frame.camera.width, frame.camera.height)));
        }
        self.last = None;
        let Self { scr, last, guided, flow } = self;
        if let Some(g) = guided.as_mut() {
            g.last = None;
            g.prior_failure = None;
        }
        if let Some(flow) = flow.as_mut() {
            match flow.localise(frame)? {
                FlowAnswer::Tracked(t) => return Ok(Localised { outcome: Outcome::Found(t.fix), inliers: t.inliers, stages: StageTimes::Flow(t.times) }),
                FlowAnswer::NoPose(reason, times) => {
                    return Ok(Localised { outcome: Outcome::NoPose(NoPose::Track(reason)), inliers: 0, stages: StageTimes::Flow(times) });
                }
                FlowAnswer::Untracked => {}
            }
        }
        let out = match guided.as_mut() {
            Some(guided) => guided.localise(frame, || run_scr(scr, last, frame))?,
            None => {
                let r = run_scr(scr, last, frame)?;
                Localised { outcome: scr_outcome(&r), inliers: r.inliers, stages: StageTimes::Scr(r.times) }
            }
        };
        if let Some(flow) = flow.as_mut() {
            flow.seed(out.fix(), guided.as_ref().and_then(|g| g.last.as_ref()).map(|(_, r)| r));
        }
        Ok(out)
    }

    fn adopt(&mut self, frame: &FrameInput, fix: &Fix, anchors: &[plumb_hgvl::Anchor], scale: f64) {
        if let Some(flow) = self.flow.as_mut() {
            flow.adopt(frame, fix, anchors, scale);
        }
    }

    fn details(&self) -> serde_json::Value {
        let guided = self.guided.as_ref().and_then(|g| g.last.as_ref());
        let flow = self.flow.as_ref().map(|f| &f.report);
        if self.last.is_none() && guided.is_none() && flow.is_none() {
            return serde_json::Value::Null;
        }
        let mut d = match &self.last {
            Some(r) => {
                serde_json::json!({ "cells": r.cells, "soft_inliers": r.soft_inliers, "sampled": r.sampled, "tracked": r.tracked, "region": r.region, "codes_tried": r.codes_tried })
            }
            None => serde_json::json!({}),
        };
        if let Some((seed, g)) = guided {
            let failure = failure_of(g);
            d["guided"] = serde_json::json!({
                "prior_failure": self.guided.as_ref().and_then(|g| g.prior_failure.as_ref()),
                "seed": seed.name(),
                "found": failure.is_none(),
                "failure": failure,
                "inliers": g.inliers,
                "correspondences": g.correspondences,
                "views": g.matched_candidates,
                "confidence": g.confidence(),
            });
        }
        if let Some(f) = flow {
            d["flow"] = serde_json::json!({
                "tried": f.followed.tried,
                "tracked": f.followed.tracked,
                "inliers": f.inliers,
                "anchors_taken": f.anchors_taken,
                "recovered": f.recovered,
                "failure": f.failure,
                "position_std_m": f.std.map(|(m, _)| m),
                "rotation_std_deg": f.std.map(|(_, deg)| deg),
            });
        }
        d
    }
}

#[cfg(test)]
mod tests {
    //! The runtime's SCR call adds no heap allocation to plumb-scr's own (a counting allocator
    //! in this test binary; ort's few per-run allocations are the same in both).
    use plumb_alloc_count::allocations;
    use plumb_geometry::Camera;

    use super::*;
    use crate::localiser::test_support::scr_map;

    #[global_allocator]
    static GLOBAL: plumb_alloc_count::Counting = plumb_alloc_count::Counting;

    #[test]
    fn the_runtime_scr_call_allocates_nothing_beyond_plumb_scr() {
        let dir = tempfile::tempdir().unwrap();
        let map = scr_map(dir.path());
        let cam = Camera::pinhole(640, 360, 500.0, 500.0, 319.5, 179.5);
        let frames: Vec<image::RgbImage> = (0..4u32)
            .map(|s| image::RgbImage::from_fn(640, 360, |x, y| image::Rgb([(x * 3 + y * 5 + s * 11) as u8, (x + 2 * y) as u8, (x * y + s) as u8])))
            .collect();
        let mut direct = plumb_scr::Scr::open(&map, &Default::default()).unwrap();
        let mut localiser = ScrLocaliser::open(&map, &Default::default(), &Default::default(), &Default::default()).unwrap();
        direct.localise(frames[0].as_raw(), &cam).unwrap();
        localiser.localise(&FrameInput { image: &frames[0], camera: &cam, prior: None }).unwrap();
        let (mut by_scr, mut by_runtime) = (Vec::new(), Vec::new());
        for f in &frames {
            let before = allocations();
            direct.localise(f.as_raw(), &cam).unwrap();
            by_scr.push(allocations() - before);
            let before = allocations();
            let out = localiser.localise(&FrameInput { image: f, camera: &cam, prior: None }).unwrap();
            by_runtime.push(allocations() - before);
            assert!(matches!(out.stages, StageTimes::Scr(_)));
        }
        assert!(by_runtime.iter().max() <= by_scr.iter().max(), "runtime {by_runtime:?} vs plumb-scr {by_scr:?} allocations per frame");
        // A bad frame is a typed per-frame error, not a panic.
        let small = image::RgbImage::new(64, 48);
        let e = localiser.localise(&FrameInput { image: &small, camera: &cam, prior: None }).unwrap_err();
        assert!(e.to_string().contains("64x48"), "{e}");
    }
}
