//! SCR behind the [`Localiser`] interface: the continuous pose on every frame (plumb-scr:
//! fixed-size encoder + site head on ONNX Runtime, fixed-budget DSAC*-style RANSAC).

use plumb_bundle::Bundle;
use plumb_scr::{Scr, ScrOptions};

use super::{FrameInput, Localised, Localiser};

pub struct ScrLocaliser {
    scr: Scr,
}

impl ScrLocaliser {
    /// Opens the bundle's SCR sections (`scr/encoder`, `scr/head`, `scr`) and allocates every
    /// per-frame buffer; fails with the bundle named when it was built without SCR.
    pub fn open(bundle: &Bundle, opts: &ScrOptions) -> anyhow::Result<Self> {
        let scr = Scr::from_bundle(bundle, *opts).map_err(|e| anyhow::anyhow!("{}: {e}", bundle.path().display()))?;
        Ok(Self { scr })
    }
}

impl Localiser for ScrLocaliser {
    fn name(&self) -> &'static str {
        "scr"
    }

    fn localise(&mut self, frame: &FrameInput) -> anyhow::Result<Localised> {
        let img = frame.image;
        anyhow::ensure!(
            img.width() == frame.camera.width && img.height() == frame.camera.height,
            "frame is {}x{}, the camera {}x{}",
            img.width(),
            img.height(),
            frame.camera.width,
            frame.camera.height
        );
        let r = self.scr.localise(img.as_raw(), frame.camera)?;
        let t = r.times;
        Ok(Localised {
            pose: r.pose,
            inliers: r.inliers,
            confidence: r.confidence,
            failure: r.failure.map(|f| f.to_string()),
            stages_ms: vec![("resample", t.resample_ms), ("encoder", t.encoder_ms), ("head", t.head_ms), ("ransac", t.ransac_ms)],
            details: serde_json::json!({ "cells": r.cells, "soft_inliers": r.soft_inliers }),
        })
    }
}
