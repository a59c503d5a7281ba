//! HGVL behind the [`Localiser`] interface: the precision fix.

use plumb_bundle::Bundle;
use plumb_hgvl::{Hgvl, HgvlOptions};

use super::{FrameInput, Localised, Localiser};

pub struct HgvlLocaliser {
    hgvl: Hgvl,
}

impl HgvlLocaliser {
    pub fn open(bundle: Bundle, opts: &HgvlOptions) -> anyhow::Result<Self> {
        let path = bundle.path().display().to_string();
        let hgvl = Hgvl::open(bundle, opts.clone()).map_err(|e| anyhow::anyhow!("{path}: {e}"))?;
        Ok(Self { hgvl })
    }
}

impl Localiser for HgvlLocaliser {
    fn name(&self) -> &'static str {
        "hgvl"
    }

    fn localise(&mut self, frame: &FrameInput) -> anyhow::Result<Localised> {
        let img = frame.image;
        let rgb = plumb_features::RgbImage::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw())?;
        let r = self.hgvl.localise(&rgb, frame.camera, frame.prior.as_ref())?;
        let t = r.timings;
        Ok(Localised {
            pose: r.pose,
            inliers: r.inliers,
            confidence: r.confidence(),
            failure: r.failure.clone(),
            stages_ms: vec![
                ("features", t.features_ms),
                ("retrieval", t.retrieval_ms),
                ("rerank", t.rerank_ms),
                ("matching", t.matching_ms),
                ("model", t.model_ms),
                ("pnp", t.pnp_ms),
            ],
            details: serde_json::to_value(&r)?,
        })
    }
}
