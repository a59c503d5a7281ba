//! Region codes of a region-coded head: which codes a frame tries.
//!
//! A hall repeats itself (columns, shelving, signs), so a head that sees only local features
//! cannot tell look-alike places apart. A region-coded head also takes the one-hot code of the
//! site region the camera is in (plumb-scr-train's k-means of the keyframe positions); at run
//! time the region is not known, so each frame tries a fixed number of codes and keeps the one
//! whose pose has the most inliers:
//!
//! - with a prior (the last published pose): the `with_prior` regions nearest its position;
//! - without one (first frame, after being lost): `without_prior` codes per frame, taking turns
//!   through all regions over consecutive frames, so the cost per frame stays fixed and every
//!   region is tried within `regions / without_prior` frames;
//! - a prior that gave no pose `prior_patience` frames in a row is ignored (it may be stale or
//!   wrong) until a frame is localised again.

use nalgebra::Vector3;
use plumb_geometry::OptionError;
use serde::{Deserialize, Serialize};

/// Most regions a head may have.
pub const MAX_REGIONS: usize = 256;
/// Most codes one frame may try.
pub const MAX_CANDIDATES: usize = 64;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RegionOptions {
    /// Codes tried per frame with a prior: the regions nearest the prior's position.
    pub with_prior: usize,
    /// Codes tried per frame without a prior, in turns through all regions.
    pub without_prior: usize,
    /// Two codes whose poses differ by more than 1 m or 10° and whose inlier counts are within
    /// this ratio are an ambiguous frame (no pose): the hall has two places that fit.
    pub ambiguity_ratio: f64,
    /// Frames in a row a prior may give no pose before it is ignored.
    pub prior_patience: usize,
}

impl Default for RegionOptions {
    fn default() -> Self {
        Self { with_prior: 2, without_prior: 4, ambiguity_ratio: 0.7, prior_patience: 3 }
    }
}

impl RegionOptions {
    /// Every value in range; keys relative to `[scr.regions]`.
    pub fn validate(&self) -> Result<(), OptionError> {
        use plumb_geometry::options::{count, in_range};
        count("with_prior", self.with_prior, 1, MAX_CANDIDATES)?;
        count("without_prior", self.without_prior, 1, MAX_CANDIDATES)?;
        in_range("ambiguity_ratio", self.ambiguity_ratio, 0.0, 1.0)?;
        count("prior_patience", self.prior_patience, 1, 1_000_000)
    }
}

/// The site's regions and the turn of the next frame without a prior.
#[derive(Debug, Clone)]
pub struct RegionCodes {
    centres: Vec<Vector3<f64>>,
    opts: RegionOptions,
    next_turn: usize,
    /// Frames in a row with a prior and no pose.
    lost_with_prior: usize,
    /// Scratch of `nearest` (sized at construction).
    order: Vec<(f64, u16)>,
}

impl RegionCodes {
    pub fn new(centres: Vec<Vector3<f64>>, opts: RegionOptions) -> Self {
        let order = Vec::with_capacity(centres.len());
        Self { centres, opts, next_turn: 0, lost_with_prior: 0, order }
    }

    /// Regions of the head (0: the head takes no code).
    pub fn len(&self) -> usize {
        self.centres.len()
    }

    pub fn is_empty(&self) -> bool {
        self.centres.is_empty()
    }

    pub fn options(&self) -> &RegionOptions {
        &self.opts
    }

    pub fn centres(&self) -> &[Vector3<f64>] {
        &self.centres
    }

    /// The codes this frame tries, written into `out` (cleared first; no allocation when its
    /// capacity is [`MAX_CANDIDATES`]). `prior` is the camera position of the prior pose.
    pub fn candidates(&mut self, prior: Option<Vector3<f64>>, out: &mut Vec<u16>) {
        out.clear();
        let k = self.centres.len();
        if k == 0 {
            return;
        }
        match prior.filter(|_| self.trusts_prior()) {
            Some(p) => {
                self.order.clear();
                self.order.extend(self.centres.iter().enumerate().map(|(i, c)| ((c - p).norm_squared(), i as u16)));
                self.order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
                out.extend(self.order.iter().take(self.opts.with_prior.min(k)).map(|(_, i)| *i));
            }
            None => {
                let n = self.opts.without_prior.min(k);
                out.extend((0..n).map(|j| ((self.next_turn + j) % k) as u16));
                self.next_turn = (self.next_turn + n) % k;
            }
        }
    }
}

impl RegionCodes {
    /// Whether a prior is still worth using: it has not given "no pose" `prior_patience`
    /// frames in a row.
    pub fn trusts_prior(&self) -> bool {
        self.lost_with_prior < self.opts.prior_patience
    }

    /// What the frame gave: a pose resets the prior's patience; no pose with a prior uses it up.
    pub fn record(&mut self, had_prior: bool, found: bool) {
        if found {
            self.lost_with_prior = 0;
        } else if had_prior {
            self.lost_with_prior += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn codes() -> RegionCodes {
        let centres = (0..6).map(|i| Vector3::new(i as f64 * 2.0, 0.0, 0.0)).collect();
        RegionCodes::new(centres, RegionOptions { with_prior: 2, without_prior: 4, ambiguity_ratio: 0.7, prior_patience: 2 })
    }

    #[test]
    fn a_prior_picks_the_nearest_regions() {
        let mut c = codes();
        let mut out = Vec::with_capacity(MAX_CANDIDATES);
        c.candidates(Some(Vector3::new(6.7, 0.0, 0.0)), &mut out);
        assert_eq!(out, [3, 4]);
    }

    #[test]
    fn a_prior_that_keeps_failing_is_ignored_until_a_pose_is_found() {
        let mut c = codes();
        let mut out = Vec::with_capacity(MAX_CANDIDATES);
        let prior = Some(Vector3::new(0.0, 0.0, 0.0));
        for _ in 0..2 {
            c.candidates(prior, &mut out);
            assert_eq!(out, [0, 1]);
            c.record(true, false);
        }
        c.candidates(prior, &mut out);
        assert_eq!(out, [0, 1, 2, 3], "after 2 lost frames the prior is ignored");
        c.record(true, true);
        c.candidates(prior, &mut out);
        assert_eq!(out, [0, 1]);
    }

    #[test]
    fn without_a_prior_every_region_is_tried_in_turns() {
        let mut c = codes();
        let mut out = Vec::with_capacity(MAX_CANDIDATES);
        c.candidates(None, &mut out);
        assert_eq!(out, [0, 1, 2, 3]);
        c.candidates(None, &mut out);
        assert_eq!(out, [4, 5, 0, 1]);
        // A head without regions tries nothing extra.
        let mut none = RegionCodes::new(Vec::new(), RegionOptions::default());
        none.candidates(None, &mut out);
        assert!(out.is_empty());
    }
}
