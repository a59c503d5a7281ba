//! Small traits the localisation stages program against, so extractors and matchers can be
//! swapped (and checked by one conformance suite, tests/conformance.rs).

use crate::aliked::{Aliked, Features};
use crate::error::Result;
use crate::image::RgbImage;
use crate::lightglue::{LightGlue, MatchInput, Matches};
use crate::nn::{NnOptions, match_nn};

/// Image -> keypoints + descriptors.
pub trait LocalFeatureExtractor {
    fn extract(&mut self, img: &RgbImage) -> Result<Features>;
}

/// Two keypoint sets -> matches (indices ascending in A, each index used at most once).
pub trait LocalMatcher {
    fn match_pair(&mut self, a: &MatchInput, b: &MatchInput) -> Result<Matches>;
}

impl LocalFeatureExtractor for Aliked {
    fn extract(&mut self, img: &RgbImage) -> Result<Features> {
        Aliked::extract(self, img)
    }
}

impl LocalMatcher for LightGlue {
    fn match_pair(&mut self, a: &MatchInput, b: &MatchInput) -> Result<Matches> {
        LightGlue::match_pair(self, a, b)
    }
}

/// The mutual nearest-neighbour matcher as a [`LocalMatcher`] (descriptor dimension from
/// the inputs: their descriptor length over their keypoint count).
#[derive(Debug, Clone, Copy, Default)]
pub struct NnMatcher(pub NnOptions);

impl LocalMatcher for NnMatcher {
    fn match_pair(&mut self, a: &MatchInput, b: &MatchInput) -> Result<Matches> {
        let dim = match (a.keypoints.len(), b.keypoints.len()) {
            (0, _) | (_, 0) => return Ok(Matches::default()),
            (n, _) => a.descriptors.len() / n,
        };
        if a.descriptors.len() != dim * a.keypoints.len() || b.descriptors.len() != dim * b.keypoints.len() {
            return Err(crate::FeaturesError::InvalidInput("descriptor count does not match keypoint count".into()));
        }
        match_nn(a.descriptors, b.descriptors, dim, &self.0)
    }
}
