//! SCR behind the [`Localiser`] interface: the continuous pose on every frame (plumb-scr:
//! fixed-size encoder + site head on ONNX Runtime, fixed-budget DSAC*-style RANSAC).

use plumb_hgvl::{Hgvl, HgvlOptions, HgvlOutcome, HgvlResult};
use plumb_scr::{Scr, ScrOptions, ScrOutcome, ScrOutput};

use super::{Fix, FrameError, FrameInput, Localised, Localiser, NoPose, OpenError, Outcome, SharedMap, StageTimes};

pub struct ScrLocaliser {
    scr: Scr,
    last: Option<ScrOutput>,
    /// `[hgvl.guided] refine_scr`: HGVL's guided localisation at SCR's pose, and its last result.
    guided: Option<Hgvl>,
    last_guided: Option<HgvlResult>,
}

impl ScrLocaliser {
    /// Opens the map's SCR sections (`scr/encoder`, `scr/head`, `scr`) and allocates every
    /// per-frame buffer; fails with the bundle named when it was built without SCR. With
    /// `hgvl.guided.refine_scr` it opens HGVL too, for the guided refinement of SCR's poses.
    pub fn open(map: &SharedMap, opts: &ScrOptions, hgvl: &HgvlOptions) -> Result<Self, OpenError> {
        let scr = Scr::open(map, opts).map_err(|e| OpenError::Scr(Box::new(e)))?;
        let guided = if hgvl.guided.refine_scr { Some(Hgvl::open(map, hgvl)?) } else { None };
        Ok(Self { scr, last: None, guided, last_guided: None })
    }
}

impl Localiser for ScrLocaliser {
    fn name(&self) -> &'static str {
        "scr"
    }

    /// Does not allocate (tested): SCR's outcome and times are plain data.
    fn localise(&mut self, frame: &FrameInput) -> Result<Localised, FrameError> {
        let img = frame.image;
        if img.width() != frame.camera.width || img.height() != frame.camera.height {
            return Err(FrameError::BadInput(format!("frame is {}x{}, the camera {}x{}", img.width(), img.height(), frame.camera.width, frame.camera.height)));
        }
        let r = self.scr.localise_near(img.as_raw(), frame.camera, frame.prior.as_ref()).map_err(|e| FrameError::BadInput(e.to_string()))?;
        self.last = Some(r);
        self.last_guided = None;
        let outcome = match r.outcome {
            ScrOutcome::Found(e) => Outcome::Found(Fix { pose: e.pose, covariance: None, confidence: e.confidence }),
            ScrOutcome::NoPose(reason) => Outcome::NoPose(NoPose::Scr(reason)),
        };
        let (Some(hgvl), Some(seed)) = (&mut self.guided, r.candidate) else {
            return Ok(Localised { outcome, inliers: r.inliers, stages: StageTimes::Scr(r.times) });
        };
        // Guided matching at SCR's pose, also at one too weak to publish: a pose the fix's
        // acceptance passes replaces SCR's; otherwise SCR's own answer stands.
        let rgb =
            plumb_features::RgbImage::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw()).map_err(|e| FrameError::BadInput(e.to_string()))?;
        let g = hgvl.localise_at(&rgb, frame.camera, &seed).map_err(|e| FrameError::BadInput(e.to_string()))?;
        let stages = StageTimes::ScrGuided(r.times, g.timings);
        let refined = match &g.outcome {
            HgvlOutcome::Found(e) => Some(Fix { pose: e.pose, covariance: Some(e.covariance), confidence: g.confidence() }),
            HgvlOutcome::NoPose(_) => None,
        };
        let inliers = if refined.is_some() { g.inliers } else { r.inliers };
        self.last_guided = Some(g);
        Ok(Localised { outcome: refined.map_or(outcome, Outcome::Found), inliers, stages })
    }

    fn details(&self) -> serde_json::Value {
        let Some(r) = &self.last else { return serde_json::Value::Null };
        let mut d = serde_json::json!({ "cells": r.cells, "soft_inliers": r.soft_inliers, "sampled": r.sampled, "tracked": r.tracked, "region": r.region, "codes_tried": r.codes_tried });
        if let Some(g) = &self.last_guided {
            let failure = match &g.outcome {
                HgvlOutcome::NoPose(reason) => Some(reason.to_string()),
                HgvlOutcome::Found(_) => None,
            };
            d["guided"] = serde_json::json!({
                "found": failure.is_none(),
                "failure": failure,
                "inliers": g.inliers,
                "correspondences": g.correspondences,
                "views": g.matched_candidates,
                "confidence": g.confidence(),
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
        let mut localiser = ScrLocaliser::open(&map, &Default::default(), &Default::default()).unwrap();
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
