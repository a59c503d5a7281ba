//! SCR behind the [`Localiser`] interface: the continuous pose on every frame (plumb-scr:
//! fixed-size encoder + site head on ONNX Runtime, fixed-budget DSAC*-style RANSAC).

use plumb_scr::{Scr, ScrOptions, ScrOutcome, ScrOutput};

use super::{Fix, FrameError, FrameInput, Localised, Localiser, NoPose, OpenError, Outcome, SharedMap, StageTimes};

pub struct ScrLocaliser {
    scr: Scr,
    last: Option<ScrOutput>,
}

impl ScrLocaliser {
    /// Opens the map's SCR sections (`scr/encoder`, `scr/head`, `scr`) and allocates every
    /// per-frame buffer; fails with the bundle named when it was built without SCR.
    pub fn open(map: &SharedMap, opts: &ScrOptions) -> Result<Self, OpenError> {
        let scr = Scr::open(map, opts).map_err(|source| OpenError::Scr { path: map.path().to_path_buf(), source })?;
        Ok(Self { scr, last: None })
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
            return Err(FrameError::BadInput(format!(
                "frame is {}x{}, the camera {}x{}",
                img.width(),
                img.height(),
                frame.camera.width,
                frame.camera.height
            )));
        }
        let r = self.scr.localise(img.as_raw(), frame.camera).map_err(|e| FrameError::BadInput(e.to_string()))?;
        self.last = Some(r);
        let outcome = match r.outcome {
            ScrOutcome::Found(e) => Outcome::Found(Fix { pose: e.pose, covariance: None, confidence: e.confidence }),
            ScrOutcome::NoPose(reason) => Outcome::NoPose(NoPose::Scr(reason)),
        };
        Ok(Localised { outcome, inliers: r.inliers, stages: StageTimes::Scr(r.times) })
    }

    fn details(&self) -> serde_json::Value {
        match &self.last {
            Some(r) => serde_json::json!({ "cells": r.cells, "soft_inliers": r.soft_inliers }),
            None => serde_json::Value::Null,
        }
    }
}
