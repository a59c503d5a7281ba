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
        let scr = Scr::open(map, opts).map_err(|e| OpenError::Scr(Box::new(e)))?;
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
            return Err(FrameError::BadInput(format!("frame is {}x{}, the camera {}x{}", img.width(), img.height(), frame.camera.width, frame.camera.height)));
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

#[cfg(test)]
mod tests {
    //! The runtime's SCR call adds no heap allocation to plumb-scr's own (a counting allocator
    //! in this test binary; ort's few per-run allocations are the same in both).
    use std::sync::Arc;

    use plumb_alloc_count::allocations;
    use plumb_bundle::{BundleWriter, Metadata, ScrNormalisation, SectionKind, contract};
    use plumb_geometry::Camera;
    use plumb_model_export::onnx::{Attr, Dim, Elem, Graph};

    use super::*;

    #[global_allocator]
    static GLOBAL: plumb_alloc_count::Counting = plumb_alloc_count::Counting;

    /// A random 1x1-conv head `192 -> 16 -> 3` (RANSAC needs something, not a good pose).
    fn head_bytes() -> Vec<u8> {
        let dim = 192;
        let mut g = Graph::new();
        let x = g.input("features", Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(dim), Dim::Named("h"), Dim::Named("w")]);
        let w1: Vec<f32> = (0..16 * dim as usize).map(|i| ((i * 7919 % 1000) as f32 / 1000.0 - 0.5) * 0.2).collect();
        let w1 = g.f32s("w1", &[16, dim as usize, 1, 1], &w1);
        let b1 = g.f32s("b1", &[16], &[0.01; 16]);
        let h = g.op("Conv", &[&x, &w1, &b1], vec![("kernel_shape", Attr::Ints(vec![1, 1]))]);
        let h = g.op("Relu", &[&h], vec![]);
        let w2: Vec<f32> = (0..3 * 16).map(|i| ((i * 104729 % 1000) as f32 / 1000.0 - 0.5) * 0.1).collect();
        let w2 = g.f32s("w2", &[3, 16, 1, 1], &w2);
        let b2 = g.f32s("b2", &[3], &[0.0, 0.0, 3.0]);
        let y = g.op("Conv", &[&h, &w2, &b2], vec![("kernel_shape", Attr::Ints(vec![1, 1]))]);
        g.output("coords", &y, Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(3), Dim::Named("h"), Dim::Named("w")]);
        g.to_model_bytes("test-head", "")
    }

    fn scr_map(dir: &std::path::Path) -> SharedMap {
        let encoder = std::fs::read(plumb_features::locate::model_file("aliked-n16.backbone.onnx").expect("make setup provisions the backbone")).unwrap();
        let head = head_bytes();
        let norm = ScrNormalisation { centre: [0.0; 3], scale: 1.0, input_width: 480, input_height: 270, stride: 8, reserved: 0 };
        let path = dir.join("scr.plumb");
        let mut w = BundleWriter::create(&path).unwrap();
        w.add_section(SectionKind::NeuralModel, contract::SCR_ENCODER, 1, encoder.len() as u64, &encoder).unwrap();
        w.add_section(SectionKind::ScrHead, contract::SCR_HEAD, 1, head.len() as u64, &head).unwrap();
        w.add_records(SectionKind::ScrNormalisation, contract::SCR_NORMALISATION, &[norm]).unwrap();
        w.add_metadata(&Metadata::new("test", "0")).unwrap();
        w.finish().unwrap();
        Arc::new(plumb_bundle::Bundle::load(&path).unwrap())
    }

    #[test]
    fn the_runtime_scr_call_allocates_nothing_beyond_plumb_scr() {
        let dir = tempfile::tempdir().unwrap();
        let map = scr_map(dir.path());
        let cam = Camera::pinhole(640, 360, 500.0, 500.0, 319.5, 179.5);
        let frames: Vec<image::RgbImage> = (0..4u32)
            .map(|s| image::RgbImage::from_fn(640, 360, |x, y| image::Rgb([(x * 3 + y * 5 + s * 11) as u8, (x + 2 * y) as u8, (x * y + s) as u8])))
            .collect();
        let mut direct = plumb_scr::Scr::open(&map, &Default::default()).unwrap();
        let mut localiser = ScrLocaliser::open(&map, &Default::default()).unwrap();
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
