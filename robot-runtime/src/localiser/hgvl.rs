//! HGVL behind the [`Localiser`] interface: the precision fix.

use plumb_hgvl::{Hgvl, HgvlOptions, HgvlOutcome, HgvlResult};

use super::{FrameError, FrameInput, Localised, Localiser, NoPose, OpenError, Outcome, SharedMap, StageTimes};

pub struct HgvlLocaliser {
    hgvl: Hgvl,
    last: Option<HgvlResult>,
}

impl HgvlLocaliser {
    pub fn open(map: &SharedMap, opts: &HgvlOptions) -> Result<Self, OpenError> {
        Ok(Self { hgvl: Hgvl::open(map, opts)?, last: None })
    }
}

impl Localiser for HgvlLocaliser {
    fn name(&self) -> &'static str {
        "hgvl"
    }

    fn localise(&mut self, frame: &FrameInput) -> Result<Localised, FrameError> {
        let img = frame.image;
        let rgb =
            plumb_features::RgbImage::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw()).map_err(|e| FrameError::BadInput(e.to_string()))?;
        let r = self.hgvl.localise(&rgb, frame.camera, frame.prior.as_ref()).map_err(|e| FrameError::BadInput(e.to_string()))?;
        let outcome = match &r.outcome {
            HgvlOutcome::Found(e) => Outcome::Found(super::Fix { pose: e.pose, covariance: Some(e.covariance), confidence: r.confidence() }),
            HgvlOutcome::NoPose(reason) => Outcome::NoPose(NoPose::Hgvl(reason.clone())),
        };
        let out = Localised { outcome, inliers: r.inliers, stages: StageTimes::Hgvl(r.timings) };
        self.last = Some(r);
        Ok(out)
    }

    fn details(&self) -> serde_json::Value {
        self.last.as_ref().and_then(|r| serde_json::to_value(r).ok()).unwrap_or(serde_json::Value::Null)
    }

    fn anchors(&self) -> Option<(&[plumb_hgvl::Anchor], f64)> {
        self.last.as_ref().filter(|r| r.pose().is_some() && !r.anchors.is_empty()).map(|r| (r.anchors.as_slice(), r.query_scale))
    }
}
