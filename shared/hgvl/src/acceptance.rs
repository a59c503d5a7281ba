//! Whether an HGVL pose may be published: what the estimate itself shows about it
//! ([`FixQuality`]), and the acceptance rule ([`AcceptanceOptions`], [`judge`]) that turns a
//! pose below the line into "no pose" with the reason ([`Rejection`]).
//!
//! A wrong HGVL pose is the most expensive failure plumb can make (the robot drills where it
//! says), so the rule errs towards "no pose". What it looks at, and why:
//! - inliers and inlier ratio: a wrong pose is a chance consensus of a few wrong matches;
//! - how the inliers cover the image (cells of a 4x4 grid): inliers bunched in one corner
//!   constrain the pose badly and are typical of one repeated object matched to its look-alike;
//! - the covariance: the worst-constrained direction of position and rotation;
//! - a rival: the best pose the *outliers* of the winner support. A look-alike place (repeated
//!   columns, shelving, signs) shows as a second consensus far from the first; when it is
//!   nearly as strong, the frame is ambiguous and no pose is given rather than one of the two.
//!
//! The default thresholds were calibrated on synthetic halls of seeds 2 and 4 (tools/
//! hgvl_acceptance_curve.py, README "Acceptance"), and reported on other seeds and kitchen50.

use std::collections::{BTreeMap, HashSet};

use nalgebra::{Vector2, Vector3};
use plumb_geometry::metrics::rotation_error_deg;
use plumb_geometry::options::{OptionError, count, in_range};
use plumb_geometry::ransac::RansacMode;
use plumb_geometry::{AbsolutePoseOptions, AbsolutePoseSolver, Camera, Pose, PoseEstimate, PoseOutcome};
use serde::{Deserialize, Serialize};

use crate::appearance::{AppearanceCheck, AppearanceOptions};

/// Cells per image side of the inlier coverage grid.
pub const GRID: usize = 4;

/// The acceptance rule: a pose is published only if every test passes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AcceptanceOptions {
    /// false: every pose the solver finds is published (calibration runs record the quality).
    pub enabled: bool,
    pub min_inliers: usize,
    /// Distinct query keypoints among the inliers: a keypoint matched in several views is one
    /// observation, however many correspondences it adds.
    pub min_inlier_keypoints: usize,
    /// Inliers over all 2D-3D correspondences.
    pub min_inlier_ratio: f64,
    /// Cells of a 4x4 image grid holding at least one inlier (0..=16).
    pub min_covered_cells: usize,
    /// Standard deviation of the position along its worst-constrained direction, metres.
    pub max_position_std_m: f64,
    /// Standard deviation of the rotation about its worst-constrained axis, degrees.
    pub max_rotation_std_deg: f64,
    /// The two std tests count at most this many inlier keypoints as independent
    /// observations (0: all of them). The solver's covariance treats every pixel error as
    /// independent, so it shrinks with the square root of the inliers; keypoints on one
    /// surface share their errors (ALIKED's keypoints of a surface seen at another scale and
    /// angle move together), and those do not average out. Ci hall 21 (a) frame 117 looked at
    /// one flat cabinet: 112 keypoints, rotation std 0.58 deg, and a pose 10.5 deg / 0.37 m off
    /// that fits its inliers at 1.05 px RMS against the truth's 2.4 px (README "Shared errors").
    /// The stds are scaled by sqrt(keypoints / this) above it.
    pub independent_keypoints: usize,
    pub rival: RivalOptions,
    pub appearance: AppearanceOptions,
    pub weak: WeakFixOptions,
}

/// `[hgvl.acceptance.weak]`: a fix of few inliers must also look precise. Replays of every
/// frame (not every 3rd) of 12 ci halls found 6 wrong poses past the other tests, all with
/// 35-64 inliers and confidence 0.50-0.84 (a look-alike wall 4 m along, a cabinet seen turned
/// round; shared/hgvl/README.md "Weak fixes"). Applied to the retrieval fix only: a pose
/// found at a prior has the motion gate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WeakFixOptions {
    /// A fix with fewer inliers than this is weak (0: none is).
    pub below_inliers: usize,
    /// A weak fix is published only with at least this confidence (`[hgvl.confidence]`'s
    /// P(within 1.5 deg / 5 cm); 0: the floor is off).
    pub min_confidence: f64,
    /// Only a weak fix the rival search found a rival for (from its floor of 10 inliers up)
    /// needs the confidence. Off by default: it halves the correct fixes refused, but ci 22's
    /// wall published frame 223 4 m off with no rival at all from a trained map.
    pub only_with_rival: bool,
    /// A weak fix under the floor is still published when the map rendered at it correlates
    /// with the frame at least this much (`[hgvl.acceptance.appearance]`'s comparison), and by
    /// `vouch_lead` more than its rival's render: the whole view confirms what few keypoints
    /// found. Every wrong weak fix of the every-frame replays rendered at 0.64 or less, the
    /// correct ones at a median 0.83 (shared/hgvl/README.md "Weak fixes"). Above 1: never.
    pub vouch_ncc: f64,
    /// See `vouch_ncc`; a rival whose render covers too little to compare does not hold it back.
    pub vouch_lead: f64,
    /// Render every weak fix and record its correlations, also those the floor does not refuse
    /// (calibration replays with `min_confidence = 0`: tools/hgvl_weak_fix_sweep.py vouch).
    /// One or two renders per weak fix, 12-35 ms, that decide nothing: never on a robot.
    pub record_renders: bool,
}

/// [`WeakFixOptions::vouch_ncc`] that vouches for nothing (correlations are at most 1).
pub const VOUCH_NEVER: f64 = 2.0;

impl Default for WeakFixOptions {
    fn default() -> Self {
        Self { below_inliers: 70, min_confidence: 0.9, only_with_rival: false, vouch_ncc: 0.75, vouch_lead: 0.1, record_renders: false }
    }
}

impl WeakFixOptions {
    /// Whether a fix of `inliers`, with or without a rival, at `confidence` is refused as weak.
    pub fn refuses(&self, inliers: usize, has_rival: bool, confidence: f64) -> bool {
        let confident = confidence >= self.min_confidence; // NaN is not
        inliers < self.below_inliers && (has_rival || !self.only_with_rival) && !confident
    }

    /// Renders may vouch for a weak fix (`vouch_ncc` of 1 or less).
    pub fn may_vouch(&self) -> bool {
        self.vouch_ncc <= 1.0
    }

    /// The map rendered at the weak fix resembles the frame enough, and more than at its rival,
    /// to publish it below the floor. Without the winner's correlation nothing is vouched for.
    pub fn vouched_by(&self, appearance: Option<&AppearanceCheck>) -> bool {
        let Some(a) = appearance.filter(|_| self.may_vouch()) else { return false };
        match (a.winner_ncc, a.rival_ncc) {
            (Some(w), Some(r)) => w >= self.vouch_ncc && w - r >= self.vouch_lead,
            (Some(w), None) => w >= self.vouch_ncc,
            (None, _) => false,
        }
    }
}

impl Default for AcceptanceOptions {
    /// Calibrated on synthetic halls of seeds 2 and 4, keyframes only and with renders
    /// (tools/hgvl_acceptance_curve.py calibrate, margin 7.5 deg / 0.75 m): the best rule there
    /// had 20 inliers, 0.15 ratio, 0.05 m position std and a rival at 20 inliers / 0.35; 15
    /// inliers already let a wrong pose through, so the shipped minimum is one step above, 25.
    /// Re-checked on the fused-depth poses (2026-12-17, seeds 1-5 and 7): every pose beyond
    /// 5 deg / 0.5 m had its inliers in at most 4 of the 16 cells (25-27 inliers in 3 cells on
    /// seed 4; 77-91 inliers in 4 cells matched to a look-alike place on seed 5), so 5 cells
    /// are required; `rival.min_lead` 0.3 settles the look-alike rivals (README "Acceptance").
    /// At site scale (the 50 x 50 m hall preset, 2026-12-23) a pose 11 m off passed with 26
    /// inliers at ratio 0.20; none of the 2231 correct poses accepted on 22 replays (ci halls,
    /// kitchen50, both hall-preset seeds) has a ratio below 0.229, so it is now 0.22 (README
    /// "Site scale"). With 50 retrieval candidates a pose 4 m off passed on 30 inliers that were
    /// only 12 query keypoints, each matched in 2-3 views; PnP's own floor of 15 now also holds
    /// for distinct keypoints (it turns away 20 of 4258 correct poses on the replays at hand).
    fn default() -> Self {
        Self {
            enabled: true,
            min_inliers: 25,
            min_inlier_keypoints: 15,
            min_inlier_ratio: 0.22,
            min_covered_cells: 5,
            max_position_std_m: 0.05,
            max_rotation_std_deg: 1.0,
            independent_keypoints: 30,
            rival: RivalOptions::default(),
            appearance: AppearanceOptions::default(),
            weak: WeakFixOptions::default(),
        }
    }
}

impl AcceptanceOptions {
    /// Fewest inliers a pose of `correspondences` can have and still be published (0 when the
    /// rule is off): the inlier, distinct-keypoint and ratio floors together.
    pub fn min_publishable_inliers(&self, correspondences: usize) -> usize {
        if !self.enabled {
            return 0;
        }
        let by_ratio = (self.min_inlier_ratio * correspondences as f64).ceil() as usize;
        self.min_inliers.max(self.min_inlier_keypoints).max(by_ratio)
    }
}

/// The search for a second pose among the winner's outliers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RivalOptions {
    pub enabled: bool,
    /// RANSAC samples per search (fixed: a known, small cost).
    pub iterations: usize,
    /// A rival needs at least this many inliers to make the frame ambiguous by `max_ratio` (the
    /// search itself reports rivals from [`RIVAL_SEARCH_MIN_INLIERS`] up, so recorded qualities
    /// can be re-judged; `max_keypoint_ratio` counts from there).
    pub min_inliers: usize,
    /// A rival this far from the winner is another place (a closer one is searched past).
    pub apart_m: f64,
    pub apart_deg: f64,
    /// The frame is ambiguous when a rival has at least this fraction of the winner's inliers...
    pub max_ratio: f64,
    /// ...or this fraction of the winner's distinct query keypoints. Higher than `max_ratio`:
    /// a winner of few keypoints (30-50) seen in several views meets a weak rival of 10-20
    /// keypoints near it on many correct hall-preset fixes.
    pub max_keypoint_ratio: f64,
    /// A rival that mostly re-explains the winner's own keypoints through other map points (a
    /// look-alike seen through the same pixels) is settled for the winner when the winner
    /// explains at least this fraction of its keypoints that the rival does not, and the rival
    /// explains fewer than `max_ratio` of them on its own. 1.0: never settled this way.
    pub min_lead: f64,
    /// Also search from each reference view's outliers (a rival matched a few keypoints at a
    /// time by several views; [`find_rival`]). Off: RANSAC over all outliers only.
    pub seeded: bool,
}

impl Default for RivalOptions {
    fn default() -> Self {
        Self {
            enabled: true,
            iterations: 1000,
            min_inliers: 20,
            apart_m: 1.0,
            apart_deg: 10.0,
            max_ratio: 0.35,
            max_keypoint_ratio: 0.6,
            min_lead: 0.3,
            seeded: true,
        }
    }
}

impl AcceptanceOptions {
    /// Keys relative to `[hgvl.acceptance]`.
    pub fn validate(&self) -> Result<(), OptionError> {
        count("min_inliers", self.min_inliers, 0, crate::options::MAX_COUNT)?;
        count("min_inlier_keypoints", self.min_inlier_keypoints, 0, crate::options::MAX_COUNT)?;
        in_range("min_inlier_ratio", self.min_inlier_ratio, 0.0, 1.0)?;
        count("min_covered_cells", self.min_covered_cells, 0, GRID * GRID)?;
        in_range("max_position_std_m", self.max_position_std_m, 0.0, 1000.0)?;
        in_range("max_rotation_std_deg", self.max_rotation_std_deg, 0.0, 180.0)?;
        count("independent_keypoints", self.independent_keypoints, 0, crate::options::MAX_COUNT)?;
        let r = &self.rival;
        let rival = |e: OptionError| e.under("rival");
        count("iterations", r.iterations, 1, 100_000).map_err(rival)?;
        count("min_inliers", r.min_inliers, 4, crate::options::MAX_COUNT).map_err(rival)?;
        in_range("apart_m", r.apart_m, 0.0, 1000.0).map_err(rival)?;
        in_range("apart_deg", r.apart_deg, 0.0, 180.0).map_err(rival)?;
        in_range("max_ratio", r.max_ratio, 0.0, 1.0).map_err(rival)?;
        in_range("max_keypoint_ratio", r.max_keypoint_ratio, 0.0, 1.0).map_err(rival)?;
        in_range("min_lead", r.min_lead, 0.0, 1.0).map_err(rival)?;
        let weak = |e: OptionError| e.under("weak");
        count("below_inliers", self.weak.below_inliers, 0, crate::options::MAX_COUNT).map_err(weak)?;
        in_range("min_confidence", self.weak.min_confidence, 0.0, 1.0).map_err(weak)?;
        in_range("vouch_ncc", self.weak.vouch_ncc, -1.0, VOUCH_NEVER).map_err(weak)?;
        in_range("vouch_lead", self.weak.vouch_lead, 0.0, 2.0).map_err(weak)?;
        self.appearance.validate().map_err(|e| e.under("appearance"))
    }
}

/// The best pose among the winner's outliers that is another place.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Rival {
    pub inliers: usize,
    /// Distinct query keypoints among the rival's inliers that no inlier of the winner
    /// explains (a keypoint matched in several candidates counts once): what the rival sees
    /// that the winner does not.
    pub exclusive_inliers: usize,
    /// Distinct query keypoints both explain (through different map points: the look-alike).
    pub shared_keypoints: usize,
    /// Distinct query keypoints among the winner's inliers.
    pub winner_keypoints: usize,
    /// Distance and rotation between the two camera poses.
    pub apart_m: f64,
    pub apart_deg: f64,
    /// Camera-to-world.
    #[serde(skip)]
    pub pose: Pose,
}

impl Rival {
    /// Distinct query keypoints among the rival's inliers.
    pub fn keypoints(&self) -> usize {
        self.exclusive_inliers + self.shared_keypoints
    }

    /// The rival is nearly as strong as a winner of `winner_inliers`: it has `max_ratio` of the
    /// winner's inliers (correspondences) or `max_keypoint_ratio` of its distinct query
    /// keypoints. A place seen in more reference views has more correspondences per keypoint
    /// (one per view), so correspondences alone favour the place the map happens to cover more
    /// densely: on the hall preset a look-alike aisle had 322 correspondences from 97 keypoints
    /// against the true place's 88 from 88 (shared/hgvl/README.md "A second place").
    ///
    /// `min_inliers` guards the correspondence ratio only. A winner of 17-20 distinct keypoints
    /// met by a rival of 14-16 is no safer because the rival has fewer than 20 inliers: on ci
    /// hall 14 such a winner was 40 deg off (frame 264, README "A second place"). The keypoint
    /// ratio counts from the search's own floor, [`RIVAL_SEARCH_MIN_INLIERS`].
    pub fn rivals(&self, winner_inliers: usize, o: &RivalOptions) -> bool {
        (self.inliers >= o.min_inliers && self.inliers as f64 >= o.max_ratio * winner_inliers as f64)
            || self.keypoints() as f64 >= o.max_keypoint_ratio * self.winner_keypoints as f64
    }

    /// The rival re-explains the winner's keypoints (it shares more of them than it explains on
    /// its own, fewer than `max_ratio` of the winner's) and the winner explains at least
    /// `min_lead` of its keypoints without the rival: the winner sees everything the rival
    /// does and more. When the two share all their keypoints, the winner has no lead and the
    /// frame stays ambiguous.
    pub fn winner_leads(&self, o: &RivalOptions) -> bool {
        let w = self.winner_keypoints as f64;
        let winner_only = self.winner_keypoints.saturating_sub(self.shared_keypoints) as f64;
        self.shared_keypoints >= self.exclusive_inliers
            && (self.exclusive_inliers as f64) < o.max_ratio * w
            && winner_only >= o.min_lead * w
            && o.min_lead < 1.0
    }
}

/// How the winner and its rival sit against the pose prior the query was given.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PriorCheck {
    /// The winner's distance and rotation from the prior.
    pub apart_m: f64,
    pub apart_deg: f64,
    /// Within the rival search's `apart_m` / `apart_deg` of the prior.
    pub winner_agrees: bool,
    /// None without a rival.
    pub rival_agrees: Option<bool>,
}

/// What the estimate shows about itself (computed for every pose, published or not).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FixQuality {
    pub inliers: usize,
    /// Distinct query keypoints among the inliers (a keypoint matched in several candidates is
    /// one correspondence per candidate). Reported, not judged: `min_inliers` = 25 counted this
    /// way turned away 9 correct poses (all < 0.7° / 3 cm) of seed 4 (a) and no wrong one
    /// (shared/hgvl/README.md); it would need its own calibration.
    pub inlier_keypoints: usize,
    pub correspondences: usize,
    pub inlier_ratio: f64,
    /// Cells of the 4x4 image grid holding an inlier.
    pub covered_cells: usize,
    /// RMS reprojection error of the inliers, pixels at the working resolution (a coarser
    /// try's, `HgvlResult::coarse`, converted to them).
    pub rms_reproj_px: f64,
    pub position_std_m: f64,
    pub rotation_std_deg: f64,
    /// The query image was shrunk by this factor for the solve (a coarser try,
    /// `HgvlResult::coarse`; 1 at the working resolution).
    pub query_shrink: f64,
    /// None: no rival searched, or none found.
    pub rival: Option<Rival>,
    /// None: no prior given.
    pub prior: Option<PriorCheck>,
    /// The map rendered at the winner and at the rival, compared with the frame (None: not
    /// checked, no rival of `appearance.min_rival_inliers`, or the map has no Gaussians).
    pub appearance: Option<AppearanceCheck>,
    /// A weak fix under the confidence floor that the renders vouched for
    /// (`[hgvl.acceptance.weak] vouch_ncc`), and so published.
    pub vouched_by_render: bool,
}

/// Why a pose was not published.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Rejection {
    #[error("{found} inliers, {required} required")]
    FewInliers { found: usize, required: usize },
    #[error("inliers are {found} distinct query keypoints, {required} required")]
    FewInlierKeypoints { found: usize, required: usize },
    #[error("inlier ratio {found:.2}, {required:.2} required")]
    LowInlierRatio { found: f64, required: f64 },
    #[error("inliers cover {found} of 16 image cells, {required} required")]
    Bunched { found: usize, required: usize },
    /// `found_m` includes the shared-error factor ([`FixQuality::shared_error_factor`]).
    #[error("position std {found_m:.3} m along its weakest direction, {max_m} m allowed")]
    LoosePosition { found_m: f64, max_m: f64 },
    /// `found_deg` includes the shared-error factor.
    #[error("rotation std {found_deg:.2} deg about its weakest axis, {max_deg} deg allowed")]
    LooseRotation { found_deg: f64, max_deg: f64 },
    /// Two places explain the frame: the winner and a rival nearly as strong.
    #[error("ambiguous: a second pose {apart_m:.1} m / {apart_deg:.0} deg away has {rival} inliers against {inliers}")]
    Ambiguous { inliers: usize, rival: usize, apart_m: f64, apart_deg: f64 },
    /// The map rendered at the rival's pose resembles the frame as much as at the winner's
    /// (`[hgvl.acceptance.appearance]`): the keypoints favour one place, the whole view does not.
    #[error(
        "ambiguous: the map rendered at a second pose {apart_m:.1} m / {apart_deg:.0} deg away looks as much like the frame (correlation {rival_ncc:.2} against {winner_ncc:.2})"
    )]
    LooksAlike { winner_ncc: f64, rival_ncc: f64, apart_m: f64, apart_deg: f64 },
    /// A fix of few inliers whose confidence is below `[hgvl.acceptance.weak]`'s floor.
    #[error("weak fix: {inliers} inliers at confidence {confidence:.2}, {required} required below {below} inliers{}", vouch_note(*render_ncc, *rival_render_ncc))]
    Unconfident { inliers: usize, confidence: f64, required: f64, below: usize, render_ncc: Option<f64>, rival_render_ncc: Option<f64> },
    /// A tracked pose that moved further from the previous frame's than a frame can.
    #[error("{apart_m:.2} m / {apart_deg:.1} deg from the prior it was tracked from, {max_m} m / {max_deg} deg allowed")]
    FarFromPrior { apart_m: f64, apart_deg: f64, max_m: f64, max_deg: f64 },
}

/// What the renders said of a weak fix they did not vouch for (nothing when none was compared).
fn vouch_note(render_ncc: Option<f64>, rival_render_ncc: Option<f64>) -> String {
    match (render_ncc, rival_render_ncc) {
        (Some(w), Some(r)) => format!("; the map rendered there correlates {w:.2} with the frame, at the rival {r:.2}"),
        (Some(w), None) => format!("; the map rendered there correlates {w:.2} with the frame"),
        (None, _) => String::new(),
    }
}

impl FixQuality {
    /// A prior agrees with the winner and not with the rival: neither the rival test nor the
    /// appearance check refuses the pose then.
    pub fn settled_by_prior(&self) -> bool {
        self.prior.is_some_and(|p| p.winner_agrees && p.rival_agrees == Some(false))
    }

    /// The renders tell the winner from its rival by `settle_margin`: the rival test does
    /// not refuse the pose then.
    pub fn settled_by_appearance(&self, o: &AppearanceOptions) -> bool {
        self.appearance.is_some_and(|a| a.settles_for_winner(o))
    }

    /// How much the solver's stds understate the pose's spread when only `independent` of
    /// the inlier keypoints err independently: sqrt(keypoints / independent), at least 1
    /// (`[hgvl.acceptance] independent_keypoints`; 0: 1).
    pub fn shared_error_factor(&self, independent: usize) -> f64 {
        if independent == 0 {
            return 1.0;
        }
        (self.inlier_keypoints as f64 / independent as f64).max(1.0).sqrt()
    }
}

impl Rejection {
    /// Two places explain the frame (by their inliers or by how the map looks at each): more
    /// evidence of one of them does not settle it, a prior or another frame may.
    pub fn is_ambiguous(&self) -> bool {
        matches!(self, Self::Ambiguous { .. } | Self::LooksAlike { .. })
    }
}

/// The acceptance rule: `Ok` publishes the pose, `Err` says which test failed first.
pub fn judge(q: &FixQuality, o: &AcceptanceOptions) -> Result<(), Rejection> {
    if q.inliers < o.min_inliers {
        return Err(Rejection::FewInliers { found: q.inliers, required: o.min_inliers });
    }
    if q.inlier_keypoints < o.min_inlier_keypoints {
        return Err(Rejection::FewInlierKeypoints { found: q.inlier_keypoints, required: o.min_inlier_keypoints });
    }
    if q.inlier_ratio < o.min_inlier_ratio {
        return Err(Rejection::LowInlierRatio { found: q.inlier_ratio, required: o.min_inlier_ratio });
    }
    if q.covered_cells < o.min_covered_cells {
        return Err(Rejection::Bunched { found: q.covered_cells, required: o.min_covered_cells });
    }
    // NaN (a degenerate covariance) fails these tests.
    let shared = q.shared_error_factor(o.independent_keypoints);
    let (position_std_m, rotation_std_deg) = (q.position_std_m * shared, q.rotation_std_deg * shared);
    if position_std_m.is_nan() || position_std_m > o.max_position_std_m {
        return Err(Rejection::LoosePosition { found_m: position_std_m, max_m: o.max_position_std_m });
    }
    if rotation_std_deg.is_nan() || rotation_std_deg > o.max_rotation_std_deg {
        return Err(Rejection::LooseRotation { found_deg: rotation_std_deg, max_deg: o.max_rotation_std_deg });
    }
    if let Some(r) = q.rival
        && o.rival.enabled
        && r.rivals(q.inliers, &o.rival)
        && !r.winner_leads(&o.rival)
        // A prior that agrees with the winner and not with the rival settles it, and so do
        // renders of the two places that tell them apart.
        && !q.settled_by_prior()
        && !q.settled_by_appearance(&o.appearance)
    {
        return Err(Rejection::Ambiguous { inliers: q.inliers, rival: r.inliers, apart_m: r.apart_m, apart_deg: r.apart_deg });
    }
    if let (Some(r), Some(a)) = (q.rival, q.appearance)
        && o.appearance.enabled
        && a.rival_looks_alike(&o.appearance)
        && !q.settled_by_prior()
        && let (Some(winner_ncc), Some(rival_ncc)) = (a.winner_ncc, a.rival_ncc)
    {
        return Err(Rejection::LooksAlike { winner_ncc, rival_ncc, apart_m: r.apart_m, apart_deg: r.apart_deg });
    }
    Ok(())
}

/// A solved pose with the problem it was solved from.
#[derive(Debug, Clone, Copy)]
pub struct Solved<'a> {
    pub estimate: &'a PoseEstimate,
    pub points2d: &'a [Vector2<f64>],
    pub points3d: &'a [Vector3<f64>],
    /// The solver's inlier flags, one per correspondence.
    pub inliers: &'a [bool],
    /// The reference view each correspondence's 3D point was lifted from (None: triangulated
    /// across views), one per correspondence; empty when unknown (no seeded rival search).
    pub sources: &'a [Option<usize>],
    pub camera: &'a Camera,
}

/// The quality of a solved pose, given the query's pose `prior` if any; `pnp` are the options
/// it was solved with, `solver` is scratch for the rival search (its state is overwritten).
pub fn assess(s: &Solved, prior: Option<&Pose>, pnp: &AbsolutePoseOptions, o: &AcceptanceOptions, solver: &mut AbsolutePoseSolver) -> FixQuality {
    let e = s.estimate;
    let (position_std_m, rotation_std_deg) = e.weakest_std();
    let explained = inlier_keypoints(s.points2d, s.inliers);
    let rival = if o.rival.enabled { find_rival(s, &explained, pnp, &o.rival, solver) } else { None };
    FixQuality {
        inliers: e.num_inliers,
        inlier_keypoints: explained.len(),
        correspondences: e.num_points,
        inlier_ratio: e.inlier_ratio(),
        covered_cells: covered_cells(s.points2d, s.inliers, s.camera),
        rms_reproj_px: e.rms_reproj_px,
        position_std_m,
        rotation_std_deg,
        query_shrink: 1.0,
        rival,
        appearance: None,
        prior: prior.map(|p| check_prior(p, &e.pose, rival.as_ref(), &o.rival)),
        vouched_by_render: false,
    }
}

/// Distance and rotation between two camera poses.
pub(crate) fn apart(a: &Pose, b: &Pose) -> (f64, f64) {
    ((a.translation.vector - b.translation.vector).norm(), rotation_error_deg(&a.rotation, &b.rotation))
}

fn check_prior(prior: &Pose, winner: &Pose, rival: Option<&Rival>, o: &RivalOptions) -> PriorCheck {
    let agrees = |p: &Pose| {
        let (m, deg) = apart(prior, p);
        m <= o.apart_m && deg <= o.apart_deg
    };
    let (apart_m, apart_deg) = apart(prior, winner);
    PriorCheck { apart_m, apart_deg, winner_agrees: agrees(winner), rival_agrees: rival.map(|r| agrees(&r.pose)) }
}

/// A query keypoint's identity across correspondences: its exact pixel (every match of one
/// keypoint carries the same coordinates).
fn keypoint_key(p: &Vector2<f64>) -> (u64, u64) {
    (p.x.to_bits(), p.y.to_bits())
}

/// The distinct query keypoints among the inlier correspondences.
pub fn inlier_keypoints(p2: &[Vector2<f64>], inliers: &[bool]) -> HashSet<(u64, u64)> {
    p2.iter().zip(inliers).filter(|(_, i)| **i).map(|(p, _)| keypoint_key(p)).collect()
}

/// Cells of a GRID x GRID split of the image that hold at least one inlier pixel.
fn covered_cells(p2: &[Vector2<f64>], inliers: &[bool], camera: &Camera) -> usize {
    let (w, h) = (camera.width.max(1) as f64, camera.height.max(1) as f64);
    let mut cells = [false; GRID * GRID];
    for (p, _) in p2.iter().zip(inliers).filter(|(_, i)| **i) {
        let cx = ((p.x / w * GRID as f64).floor() as isize).clamp(0, GRID as isize - 1) as usize;
        let cy = ((p.y / h * GRID as f64).floor() as isize).clamp(0, GRID as isize - 1) as usize;
        cells[cy * GRID + cx] = true;
    }
    cells.iter().filter(|c| **c).count()
}

/// The weakest rival the search reports (below it, consensus is chance).
pub const RIVAL_SEARCH_MIN_INLIERS: usize = 10;

/// Rounds of the rival search: a consensus close to the winner (the same place seen through
/// noisier points) is removed and the search goes on once more.
const RIVAL_ROUNDS: usize = 2;

/// A reference view seeds a rival hypothesis from this many of its outlier correspondences
/// that agree on one pose (the hypothesis then gathers support from every view).
const SEED_MIN_INLIERS: usize = 6;

/// RANSAC samples of one seed (a single view's outliers are few, and often half of them
/// agree), and of the solve on the support it gathered (mostly inliers).
const SEED_ITERATIONS: usize = 200;

/// The strongest pose the winner's outliers support that is `apart` from the winner.
///
/// Two searches, and the rival with more inliers is kept:
/// - RANSAC over all outliers;
/// - seeded per reference view: each view's outliers are solved alone, and a pose apart from
///   the winner gathers every outlier it explains (from any view) and is solved again on them.
///
/// The seeded search finds what the first misses when the true place is a small share of the
/// outliers, matched a few keypoints at a time by several views: on ci hall 22 at 960x540
/// (frame 216, a wall of repeated panels), two keyframes at the true place held 14 and 11
/// consistent outliers among 240. RANSAC over all of them found a 20-inlier pose 172 deg
/// off instead, and the appearance check settled that rival for the winner, 4 m off.
///
/// `explained` are the winner's distinct inlier keypoints ([`inlier_keypoints`]).
fn find_rival(s: &Solved, explained: &HashSet<(u64, u64)>, pnp: &AbsolutePoseOptions, o: &RivalOptions, solver: &mut AbsolutePoseSolver) -> Option<Rival> {
    let rest: Vec<usize> = (0..s.points2d.len()).filter(|&i| !s.inliers.get(i).copied().unwrap_or(false)).collect();
    let global = search_all_outliers(s, explained, rest.clone(), pnp, o, solver);
    let seeded = if o.seeded { search_seeded(s, explained, &rest, pnp, o, solver) } else { None };
    match (global, seeded) {
        (Some(g), Some(d)) => Some(if d.inliers > g.inliers { d } else { g }),
        (g, d) => g.or(d),
    }
}

/// Options of one rival solve: fixed `iterations`, reporting from `min_inliers` up.
fn rival_solve_options(pnp: &AbsolutePoseOptions, iterations: usize, min_inliers: usize) -> AbsolutePoseOptions {
    let mut opts = *pnp;
    opts.min_inliers = min_inliers;
    opts.ransac.mode = RansacMode::Fixed;
    opts.ransac.fixed_iterations = iterations;
    opts
}

/// A pose solved on the correspondences `subset`; None when degenerate or too weak.
fn solve_subset(s: &Solved, subset: &[usize], opts: &AbsolutePoseOptions, solver: &mut AbsolutePoseSolver) -> Option<PoseEstimate> {
    let q2: Vec<Vector2<f64>> = subset.iter().map(|&i| s.points2d[i]).collect();
    let q3: Vec<Vector3<f64>> = subset.iter().map(|&i| s.points3d[i]).collect();
    // Degenerate leftovers (collinear, too few) have no rival.
    match solver.solve(&q2, &q3, s.camera, opts) {
        Ok(PoseOutcome::Found(r)) => Some(r),
        _ => None,
    }
}

fn is_apart(a: &Pose, b: &Pose, o: &RivalOptions) -> bool {
    let (m, deg) = apart(a, b);
    m > o.apart_m || deg > o.apart_deg
}

/// RANSAC over all of `rest`, searching past a consensus at the winner's place once.
fn search_all_outliers(
    s: &Solved,
    explained: &HashSet<(u64, u64)>,
    mut rest: Vec<usize>,
    pnp: &AbsolutePoseOptions,
    o: &RivalOptions,
    solver: &mut AbsolutePoseSolver,
) -> Option<Rival> {
    let opts = rival_solve_options(pnp, o.iterations, RIVAL_SEARCH_MIN_INLIERS);
    for _ in 0..RIVAL_ROUNDS {
        if rest.len() < RIVAL_SEARCH_MIN_INLIERS {
            return None;
        }
        let r = solve_subset(s, &rest, &opts, solver)?;
        if is_apart(&r.pose, &s.estimate.pose, o) {
            return Some(rival_of(s, explained, &r, &rest, solver.inlier_mask()));
        }
        rest = rest.iter().zip(solver.inlier_mask()).filter(|(_, m)| !**m).map(|(i, _)| *i).collect();
    }
    None
}

/// Each reference view's outliers solved alone; a pose apart from the winner gathers the
/// outliers of `rest` it explains within the inlier threshold and is solved again on them.
fn search_seeded(
    s: &Solved,
    explained: &HashSet<(u64, u64)>,
    rest: &[usize],
    pnp: &AbsolutePoseOptions,
    o: &RivalOptions,
    solver: &mut AbsolutePoseSolver,
) -> Option<Rival> {
    let mut by_view: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for &i in rest {
        if let Some(Some(view)) = s.sources.get(i) {
            by_view.entry(*view).or_default().push(i);
        }
    }
    // Seeds from every view find chance consensus near the winner more often than one search
    // over all outliers does: the seeded search reports rivals of half the winner's inliers,
    // at most `min_inliers`, and up only. The rivals of 10-19 it added against winners of
    // 55-180 inliers on the ci halls were correct fixes refused as ambiguous; against a winner
    // of 31 (ci 22 frame 225, the repeated wall, trained Gaussians) a rival of 16 was the true
    // place.
    let floor = (s.estimate.num_inliers / 2).clamp(RIVAL_SEARCH_MIN_INLIERS, o.min_inliers.max(RIVAL_SEARCH_MIN_INLIERS));
    let seed_opts = rival_solve_options(pnp, SEED_ITERATIONS, SEED_MIN_INLIERS);
    let gather_opts = rival_solve_options(pnp, SEED_ITERATIONS, floor);
    let mut best: Option<Rival> = None;
    for subset in by_view.values().filter(|v| v.len() >= SEED_MIN_INLIERS) {
        let Some(seed) = solve_subset(s, subset, &seed_opts, solver) else { continue };
        // A seed at the winner's place, or at a place already gathered, adds nothing.
        if !is_apart(&seed.pose, &s.estimate.pose, o) || best.as_ref().is_some_and(|b| !is_apart(&seed.pose, &b.pose, o)) {
            continue;
        }
        let gathered = explained_by(s, rest, &seed.pose, pnp.max_reproj_px);
        if gathered.len() < floor {
            continue;
        }
        let Some(r) = solve_subset(s, &gathered, &gather_opts, solver) else { continue };
        if is_apart(&r.pose, &s.estimate.pose, o) && best.as_ref().is_none_or(|b| r.num_inliers > b.inliers) {
            best = Some(rival_of(s, explained, &r, &gathered, solver.inlier_mask()));
        }
    }
    best
}

/// The correspondences of `rest` that `pose` projects within `max_px` of their keypoint.
fn explained_by(s: &Solved, rest: &[usize], pose: &Pose, max_px: f64) -> Vec<usize> {
    rest.iter()
        .copied()
        .filter(|&i| {
            let p_cam = pose.inverse_transform_point(&s.points3d[i].into()).coords;
            s.camera.project(&p_cam).is_some_and(|px| (px - s.points2d[i]).norm() <= max_px)
        })
        .collect()
}

/// The rival `r`, solved on `subset` with inlier flags `mask`, set against the winner, whose
/// distinct inlier keypoints are `explained`.
fn rival_of(s: &Solved, explained: &HashSet<(u64, u64)>, r: &PoseEstimate, subset: &[usize], mask: &[bool]) -> Rival {
    let seen: HashSet<(u64, u64)> = subset.iter().zip(mask).filter(|(_, m)| **m).map(|(&i, _)| keypoint_key(&s.points2d[i])).collect();
    let exclusive_inliers = seen.difference(explained).count();
    let (apart_m, apart_deg) = apart(&r.pose, &s.estimate.pose);
    Rival {
        inliers: r.num_inliers,
        exclusive_inliers,
        shared_keypoints: seen.len() - exclusive_inliers,
        winner_keypoints: explained.len(),
        apart_m,
        apart_deg,
        pose: r.pose,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_weak_fix_needs_the_confidence_floor_and_a_strong_one_does_not() {
        let weak = WeakFixOptions::default();
        assert!(weak.refuses(43, true, 0.84), "ci 22 frame 223: 43 inliers, a rival of 24, at 0.84");
        assert!(weak.refuses(38, false, 0.82), "the same frame from a trained map: no rival at all");
        let with_rival = WeakFixOptions { only_with_rival: true, ..weak };
        assert!(!with_rival.refuses(38, false, 0.82) && with_rival.refuses(43, true, 0.84));
        assert!(!weak.refuses(43, true, 0.9), "at the floor");
        assert!(!weak.refuses(70, true, 0.5), "70 inliers is not weak");
        assert!(weak.refuses(25, true, f64::NAN), "a confidence that is not a number never vouches");
        assert!(!WeakFixOptions { below_inliers: 0, ..weak }.refuses(25, true, 0.1), "below_inliers 0: off");
        assert!(!WeakFixOptions { min_confidence: 0.0, ..weak }.refuses(25, true, 0.0), "min_confidence 0: off");
        let bad = AcceptanceOptions { weak: WeakFixOptions { min_confidence: 1.5, ..weak }, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("weak.min_confidence"));
    }

    #[test]
    fn a_render_that_looks_like_the_frame_vouches_for_a_weak_fix_and_a_look_alike_does_not() {
        let weak = WeakFixOptions::default();
        let seen = |winner, rival| Some(AppearanceCheck { winner_ncc: winner, rival_ncc: rival, ms: 1.0 });
        assert!(weak.vouched_by(seen(Some(0.83), None).as_ref()), "the median correct weak fix, no rival rendered");
        assert!(weak.vouched_by(seen(Some(0.83), Some(0.40)).as_ref()), "clearly more like the frame than its rival");
        assert!(!weak.vouched_by(seen(Some(0.64), None).as_ref()), "ci 5 frame 136, 10.7 deg off, rendered at 0.64");
        assert!(!weak.vouched_by(seen(Some(0.80), Some(0.75)).as_ref()), "a rival that looks nearly as alike holds it back");
        assert!(!weak.vouched_by(seen(None, Some(0.1)).as_ref()), "no winner render, nothing vouched for");
        assert!(!weak.vouched_by(None), "nothing rendered");
        let never = WeakFixOptions { vouch_ncc: VOUCH_NEVER, ..weak };
        assert!(!never.may_vouch() && !never.vouched_by(seen(Some(1.0), None).as_ref()));
        let bad = AcceptanceOptions { weak: WeakFixOptions { vouch_ncc: 2.5, ..weak }, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("weak.vouch_ncc"));
        let why = Rejection::Unconfident { inliers: 43, confidence: 0.84, required: 0.9, below: 70, render_ncc: Some(0.53), rival_render_ncc: Some(0.52) };
        assert_eq!(
            why.to_string(),
            "weak fix: 43 inliers at confidence 0.84, 0.9 required below 70 inliers; the map rendered there correlates 0.53 with the frame, at the rival 0.52"
        );
    }

    fn quality() -> FixQuality {
        FixQuality {
            inliers: 120,
            inlier_keypoints: 120,
            correspondences: 300,
            inlier_ratio: 0.4,
            covered_cells: 10,
            rms_reproj_px: 0.8,
            position_std_m: 0.01,
            rotation_std_deg: 0.1,
            query_shrink: 1.0,
            rival: None,
            prior: None,
            appearance: None,
            vouched_by_render: false,
        }
    }

    fn strict() -> AcceptanceOptions {
        AcceptanceOptions {
            min_inliers: 40,
            min_inlier_ratio: 0.2,
            min_covered_cells: 5,
            max_position_std_m: 0.05,
            max_rotation_std_deg: 0.5,
            rival: RivalOptions { max_ratio: 0.5, ..RivalOptions::default() },
            ..AcceptanceOptions::default()
        }
    }

    #[test]
    fn each_test_rejects_with_its_own_reason() {
        let o = strict();
        assert_eq!(judge(&quality(), &o), Ok(()));
        let q = quality;
        assert!(matches!(judge(&FixQuality { inliers: 39, ..q() }, &o), Err(Rejection::FewInliers { found: 39, required: 40 })));
        assert!(matches!(judge(&FixQuality { inlier_ratio: 0.1, ..q() }, &o), Err(Rejection::LowInlierRatio { .. })));
        // 30 inliers from 12 keypoints seen in 2-3 views each (the site-scale wrong pose): enough
        // correspondences, too few distinct observations.
        let few_keypoints = FixQuality { inliers: 45, inlier_keypoints: 14, ..q() };
        assert!(matches!(judge(&few_keypoints, &o), Err(Rejection::FewInlierKeypoints { found: 14, required: 15 })));
        assert_eq!(judge(&FixQuality { inlier_keypoints: 15, ..few_keypoints }, &o), Ok(()));
        assert!(matches!(judge(&FixQuality { covered_cells: 4, ..q() }, &o), Err(Rejection::Bunched { found: 4, required: 5 })));
        assert!(matches!(judge(&FixQuality { position_std_m: 0.2, ..q() }, &o), Err(Rejection::LoosePosition { .. })));
        assert!(matches!(judge(&FixQuality { position_std_m: f64::NAN, ..q() }, &o), Err(Rejection::LoosePosition { .. })));
        assert!(matches!(judge(&FixQuality { rotation_std_deg: 2.0, ..q() }, &o), Err(Rejection::LooseRotation { .. })));
    }

    #[test]
    fn many_keypoints_of_one_surface_do_not_tighten_the_pose_beyond_their_shared_error() {
        // Ci hall 21 (a) frame 117: one flat cabinet, 150 inliers from 112 keypoints, a
        // covariance of 0.58 deg / 2 cm, and a pose 10.5 deg / 0.37 m off.
        let cabinet = FixQuality { inliers: 150, inlier_keypoints: 112, rotation_std_deg: 0.58, position_std_m: 0.0199, ..quality() };
        let o = AcceptanceOptions::default();
        assert!((cabinet.shared_error_factor(30) - (112.0f64 / 30.0).sqrt()).abs() < 1e-12);
        assert!(matches!(judge(&cabinet, &o), Err(Rejection::LooseRotation { found_deg, .. }) if (found_deg - 1.12).abs() < 0.01));
        assert_eq!(judge(&cabinet, &AcceptanceOptions { independent_keypoints: 0, ..o }), Ok(()), "0: the covariance as solved");
        // Up to `independent_keypoints` keypoints the stds are the solver's.
        assert_eq!(FixQuality { inlier_keypoints: 25, ..cabinet }.shared_error_factor(30), 1.0);
        assert_eq!(judge(&FixQuality { inlier_keypoints: 30, ..cabinet }, &o), Ok(()));
    }

    #[test]
    fn a_rival_nearly_as_strong_makes_the_frame_ambiguous() {
        let o = strict();
        let rival = |inliers| FixQuality {
            rival: Some(Rival {
                inliers,
                exclusive_inliers: inliers,
                shared_keypoints: 0,
                winner_keypoints: 200,
                apart_m: 4.0,
                apart_deg: 20.0,
                pose: Pose::identity(),
            }),
            ..quality()
        };
        // 0.5 of the winner's 120 inliers.
        assert!(matches!(judge(&rival(60), &o), Err(Rejection::Ambiguous { inliers: 120, rival: 60, .. })));
        assert_eq!(judge(&rival(59), &o), Ok(()), "a clearly weaker rival leaves the winner");
        let off = AcceptanceOptions { rival: RivalOptions { enabled: false, ..o.rival }, ..o };
        assert_eq!(judge(&rival(100), &off), Ok(()));
    }

    /// A winner of `inliers` correspondences from `keypoints` distinct query keypoints, against
    /// a rival far away with `rival_inliers`, of whose keypoints `own` only it explains and
    /// `shared` both do.
    fn winner_and_rival((inliers, keypoints): (usize, usize), (rival_inliers, own, shared): (usize, usize, usize)) -> FixQuality {
        FixQuality {
            inliers,
            inlier_keypoints: keypoints,
            rival: Some(Rival {
                inliers: rival_inliers,
                exclusive_inliers: own,
                shared_keypoints: shared,
                winner_keypoints: keypoints,
                apart_m: 18.5,
                apart_deg: 90.0,
                pose: Pose::identity(),
            }),
            ..quality()
        }
    }

    #[test]
    fn a_rival_is_weighed_by_distinct_keypoints_too() {
        let o = AcceptanceOptions::default();
        // The hall preset's look-alike aisle: the wrong place is covered by more reference
        // views, so its 97 keypoints make 322 correspondences; the true place has 88 keypoints
        // in one view. By correspondences the rival is 0.27 of the winner, by keypoints 0.91.
        let aisle = winner_and_rival((322, 97), (88, 37, 51));
        assert!(matches!(judge(&aisle, &o), Err(Rejection::Ambiguous { inliers: 322, rival: 88, .. })));
        // The same rival against a winner of as many keypoints as correspondences is weak.
        assert_eq!(judge(&winner_and_rival((322, 322), (88, 37, 51)), &o), Ok(()));
        // A correct hall-preset fix: 107 inliers from 31 keypoints, a rival with 21 inliers
        // from 13 keypoints (0.42 of them): weak, the pose stands.
        assert_eq!(judge(&winner_and_rival((107, 31), (21, 11, 2)), &o), Ok(()));
        // A weak winner (29 inliers from 17 keypoints) against a rival of 15 inliers from 14
        // keypoints: under `min_inliers`, but as strong as the winner. Ambiguous.
        assert!(matches!(judge(&winner_and_rival((29, 17), (15, 11, 3)), &o), Err(Rejection::Ambiguous { rival: 15, .. })));
    }

    #[test]
    fn disabled_acceptance_still_validates_and_bounds_hold() {
        assert!(AcceptanceOptions::default().validate().is_ok());
        let bad = AcceptanceOptions { min_covered_cells: 17, ..AcceptanceOptions::default() };
        assert_eq!(bad.validate().unwrap_err().key, "min_covered_cells");
        let bad = AcceptanceOptions { rival: RivalOptions { max_ratio: 1.5, ..RivalOptions::default() }, ..AcceptanceOptions::default() };
        assert_eq!(bad.validate().unwrap_err().key, "rival.max_ratio");
    }

    /// Pixels seen from `pose` with their world points at 2-8 m, then the same place again
    /// `offset` away (its first `look_alike` points: a repeated structure), then random outliers.
    fn two_places(look_alike: usize, offset: Vector3<f64>) -> (Camera, Pose, Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
        use rand::{Rng, SeedableRng};
        let mut g = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let cam = Camera::pinhole(640, 480, 500.0, 500.0, 319.5, 239.5);
        let pose = Pose::from_parts(nalgebra::Translation3::new(1.0, 0.5, -2.0), nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(0.1, 0.8, -0.05)));
        let (mut p2, mut p3) = (Vec::new(), Vec::new());
        for _ in 0..120 {
            let u = Vector2::new(g.random_range(0.0..639.0), g.random_range(0.0..479.0));
            let xc = cam.unproject(&u).unwrap() * g.random_range(2.0..8.0);
            p2.push(u);
            p3.push((pose * nalgebra::Point3::from(xc)).coords);
        }
        for i in 0..look_alike {
            p2.push(p2[i]);
            p3.push(p3[i] + offset);
        }
        for _ in 0..60 {
            p2.push(Vector2::new(g.random_range(0.0..639.0), g.random_range(0.0..479.0)));
            p3.push(Vector3::new(g.random_range(-5.0..5.0), g.random_range(-5.0..5.0), g.random_range(-5.0..5.0)));
        }
        (cam, pose, p2, p3)
    }

    fn solve_and_assess(look_alike: usize, offset: Vector3<f64>) -> (Pose, PoseEstimate, FixQuality) {
        solve_and_assess_with(look_alike, offset, None)
    }

    fn solve_and_assess_with(look_alike: usize, offset: Vector3<f64>, prior: Option<Pose>) -> (Pose, PoseEstimate, FixQuality) {
        let (cam, pose, p2, p3) = two_places(look_alike, offset);
        let pnp = crate::HgvlOptions::default().pnp;
        let mut solver = AbsolutePoseSolver::default();
        let Ok(PoseOutcome::Found(e)) = solver.solve(&p2, &p3, &cam, &pnp) else { panic!("the 120-point place solves") };
        let solved = Solved { estimate: &e, points2d: &p2, points3d: &p3, inliers: solver.inlier_mask(), sources: &[], camera: &cam };
        let q = assess(&solved, prior.as_ref(), &pnp, &AcceptanceOptions::default(), &mut AbsolutePoseSolver::default());
        (pose, e, q)
    }

    #[test]
    fn a_look_alike_place_among_the_outliers_is_found_as_the_rival() {
        let offset = Vector3::new(4.0, 0.0, 0.0);
        let (truth, e, q) = solve_and_assess(90, offset);
        assert!((e.pose.translation.vector - truth.translation.vector).norm() < 0.01, "the stronger place wins");
        let r = q.rival.expect("the 90 shifted points support a second pose");
        assert!(r.inliers >= 85 && r.inliers <= 90, "{r:?}");
        assert!((r.apart_m - 4.0).abs() < 0.05 && r.apart_deg < 0.5, "{r:?}");
        assert!(matches!(judge(&q, &AcceptanceOptions::default()), Err(Rejection::Ambiguous { rival: 85..=90, .. })));
        // A weak look-alike is reported but leaves the pose.
        let (_, _, q) = solve_and_assess(25, offset);
        assert!(q.rival.is_some_and(|r| r.inliers <= 25));
        assert_eq!(judge(&q, &AcceptanceOptions::default()), Ok(()));
    }

    /// `n` random correspondences, 20 per view from view `first_view` on.
    fn add_outliers_from_views(
        p2: &mut Vec<Vector2<f64>>,
        p3: &mut Vec<Vector3<f64>>,
        sources: &mut Vec<Option<usize>>,
        n: usize,
        first_view: usize,
        seed: u64,
    ) {
        use rand::{Rng, SeedableRng};
        let mut g = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        for i in 0..n {
            p2.push(Vector2::new(g.random_range(0.0..639.0), g.random_range(0.0..479.0)));
            p3.push(Vector3::new(g.random_range(-5.0..5.0), g.random_range(-5.0..5.0), g.random_range(-5.0..5.0)));
            sources.push(Some(first_view + i / 20));
        }
    }

    #[test]
    fn a_place_matched_a_few_keypoints_per_view_is_gathered_into_one_rival() {
        // The winner's 120 points from view 0; a look-alike 4 m away whose 28 points four views
        // match 7 at a time; 800 random outliers from 40 more views (ci hall 22, 960x540,
        // frame 216: two keyframes at the true place held 14 and 11 consistent outliers).
        let (cam, truth, mut p2, mut p3) = two_places(28, Vector3::new(4.0, 0.0, 0.0));
        p2.truncate(148);
        p3.truncate(148);
        let mut sources: Vec<Option<usize>> = (0..148).map(|i| Some(if i < 120 { 0 } else { 1 + (i - 120) / 7 })).collect();
        add_outliers_from_views(&mut p2, &mut p3, &mut sources, 800, 5, 11);
        let pnp = crate::HgvlOptions::default().pnp;
        let mut solver = AbsolutePoseSolver::default();
        let Ok(PoseOutcome::Found(e)) = solver.solve(&p2, &p3, &cam, &pnp) else { panic!("the 120-point place solves") };
        assert!((e.pose.translation.vector - truth.translation.vector).norm() < 0.01);
        let solved = Solved { estimate: &e, points2d: &p2, points3d: &p3, inliers: solver.inlier_mask(), sources: &sources, camera: &cam };
        let few_draws = RivalOptions { iterations: 100, ..RivalOptions::default() };
        let explained = inlier_keypoints(&p2, solved.inliers);
        let rival = |seeded| find_rival(&solved, &explained, &pnp, &RivalOptions { seeded, ..few_draws }, &mut AbsolutePoseSolver::default());
        let r = rival(true).expect("the look-alike's views seed it");
        assert!((r.apart_m - 4.0).abs() < 0.05 && r.apart_deg < 0.5, "{r:?}");
        assert!(r.inliers >= 26, "gathered from all four views, not one view's 7: {r:?}");
        assert!(rival(false).is_none_or(|r| (r.apart_m - 4.0).abs() > 0.5), "3 % of the outliers: a hundred draws over all of them miss it");
    }

    #[test]
    fn against_a_weak_winner_a_seeded_rival_of_half_its_inliers_counts() {
        // Ci 22 frame 225 with trained Gaussians: a winner of 31 inliers 4 m off, the true
        // place's seeds gathering 16. Here: 32 winner points, 16 look-alike points from two
        // views, 100 random outliers from five more.
        let (cam, _, mut p2, mut p3) = two_places(0, Vector3::zeros());
        p2.truncate(32);
        p3.truncate(32);
        for i in 0..16 {
            p2.push(p2[i]);
            p3.push(p3[i] + Vector3::new(4.0, 0.0, 0.0));
        }
        let mut sources: Vec<Option<usize>> = (0..48).map(|i| Some(if i < 32 { 0 } else { 1 + (i - 32) / 8 })).collect();
        add_outliers_from_views(&mut p2, &mut p3, &mut sources, 100, 3, 5);
        let pnp = crate::HgvlOptions::default().pnp;
        let mut solver = AbsolutePoseSolver::default();
        let Ok(PoseOutcome::Found(e)) = solver.solve(&p2, &p3, &cam, &pnp) else { panic!("the 32-point place solves") };
        assert!(e.num_inliers >= 30 && e.num_inliers <= 34, "{}", e.num_inliers);
        let solved = Solved { estimate: &e, points2d: &p2, points3d: &p3, inliers: solver.inlier_mask(), sources: &sources, camera: &cam };
        let explained = inlier_keypoints(&p2, solved.inliers);
        let outliers: Vec<usize> = (0..p2.len()).filter(|&i| !solved.inliers[i]).collect();
        let seeded_only = |min_inliers| {
            let o = RivalOptions { min_inliers, ..RivalOptions::default() };
            search_seeded(&solved, &explained, &outliers, &pnp, &o, &mut AbsolutePoseSolver::default())
        };
        let r = seeded_only(20).expect("16 >= half of the winner's inliers");
        assert!((r.apart_m - 4.0).abs() < 0.05 && (15..=16).contains(&r.inliers), "{r:?}");
        // The floor never rises above `min_inliers`, nor falls below the search's own floor.
        assert!(seeded_only(10).is_some());
    }

    #[test]
    fn a_weak_rival_whose_render_resembles_the_frame_as_much_refuses_the_pose() {
        let offset = Vector3::new(4.0, 0.0, 0.0);
        // 25 look-alike points: reported, too weak for the rival test.
        let (_, _, q) = solve_and_assess(25, offset);
        let o = AcceptanceOptions::default();
        assert_eq!(judge(&q, &o), Ok(()));
        let seen = |winner, rival| FixQuality { appearance: Some(AppearanceCheck { winner_ncc: Some(winner), rival_ncc: Some(rival), ms: 1.0 }), ..q };
        assert!(matches!(judge(&seen(0.63, 0.85), &o), Err(Rejection::LooksAlike { .. })), "the rival's view is the frame's");
        assert!(matches!(judge(&seen(0.70, 0.70), &o), Err(Rejection::LooksAlike { .. })), "a tie: two places");
        assert_eq!(judge(&seen(0.70, 0.65), &o), Ok(()));
        assert_eq!(judge(&seen(0.85, 0.63), &o), Ok(()), "the winner's view is the frame's");
        let off = AcceptanceOptions { appearance: AppearanceOptions { enabled: false, ..o.appearance }, ..o };
        assert_eq!(judge(&seen(0.63, 0.85), &off), Ok(()));
        // A prior that agrees with the winner and not with the rival settles it, as for the rival test.
        let prior = PriorCheck { apart_m: 0.1, apart_deg: 1.0, winner_agrees: true, rival_agrees: Some(false) };
        assert_eq!(judge(&FixQuality { prior: Some(prior), ..seen(0.63, 0.85) }, &o), Ok(()));
        let no_render = FixQuality { appearance: Some(AppearanceCheck { winner_ncc: None, rival_ncc: Some(0.9), ms: 1.0 }), ..q };
        assert_eq!(judge(&no_render, &o), Ok(()), "a winner the map cannot render is not weighed");
    }

    #[test]
    fn a_strong_rival_the_renders_tell_apart_is_settled_for_the_winner() {
        let offset = Vector3::new(4.0, 0.0, 0.0);
        // 90 look-alike points: the rival test refuses.
        let (_, _, q) = solve_and_assess(90, offset);
        let o = AcceptanceOptions { appearance: AppearanceOptions { settle_margin: 0.3, ..AppearanceOptions::default() }, ..AcceptanceOptions::default() };
        assert!(matches!(judge(&q, &o), Err(Rejection::Ambiguous { .. })), "no renders: two places");
        let seen = |winner, rival| FixQuality { appearance: Some(AppearanceCheck { winner_ncc: Some(winner), rival_ncc: Some(rival), ms: 1.0 }), ..q };
        assert_eq!(judge(&seen(0.89, 0.31), &o), Ok(()), "the whole view is the winner's");
        assert!(matches!(judge(&seen(0.80, 0.60), &o), Err(Rejection::Ambiguous { .. })), "within the margin: two places");
        assert!(matches!(judge(&seen(0.31, 0.89), &o), Err(Rejection::Ambiguous { .. })));
        let never = AcceptanceOptions { appearance: AppearanceOptions { settle_margin: crate::appearance::SETTLE_NEVER, ..o.appearance }, ..o };
        assert!(matches!(judge(&seen(0.99, -0.99), &never), Err(Rejection::Ambiguous { .. })), "the default settles nothing");
        let off = AcceptanceOptions { appearance: AppearanceOptions { enabled: false, ..o.appearance }, ..o };
        assert!(matches!(judge(&seen(0.89, 0.31), &off), Err(Rejection::Ambiguous { .. })), "the check off settles nothing");
        let no_render = FixQuality { appearance: Some(AppearanceCheck { winner_ncc: Some(0.9), rival_ncc: None, ms: 1.0 }), ..q };
        assert!(matches!(judge(&no_render, &o), Err(Rejection::Ambiguous { .. })), "a rival the map cannot render is not settled");
    }

    #[test]
    fn a_rival_seen_through_the_winners_own_pixels_is_settled_only_by_a_lead() {
        let offset = Vector3::new(4.0, 0.0, 0.0);
        let lead = |min_lead| AcceptanceOptions { rival: RivalOptions { min_lead, ..RivalOptions::default() }, ..AcceptanceOptions::default() };
        // 90 of the winner's 120 pixels also fit the place 4 m away: a lead of 30 / 120.
        let (_, _, q) = solve_and_assess(90, offset);
        let r = q.rival.unwrap();
        assert!(r.exclusive_inliers == 0 && r.shared_keypoints >= 85 && r.winner_keypoints >= 115, "{r:?}");
        assert_eq!(judge(&q, &lead(0.2)), Ok(()));
        assert!(matches!(judge(&q, &lead(0.3)), Err(Rejection::Ambiguous { .. })));
        assert!(matches!(judge(&q, &lead(1.0)), Err(Rejection::Ambiguous { .. })), "1.0: the plain ratio test");
        // Every pixel fits both places: no lead, ambiguous.
        let (_, _, q) = solve_and_assess(120, offset);
        assert!(matches!(judge(&q, &lead(0.05)), Err(Rejection::Ambiguous { .. })), "{:?}", q.rival);
        // A rival on pixels of its own is never settled by a lead.
        let own = FixQuality {
            rival: Some(Rival {
                inliers: 60,
                exclusive_inliers: 60,
                shared_keypoints: 0,
                winner_keypoints: 120,
                apart_m: 4.0,
                apart_deg: 20.0,
                pose: Pose::identity(),
            }),
            ..quality()
        };
        assert!(matches!(judge(&own, &lead(0.0)), Err(Rejection::Ambiguous { .. })));
    }

    #[test]
    fn a_prior_settles_an_ambiguity_only_when_it_agrees_with_the_winner() {
        let offset = Vector3::new(4.0, 0.0, 0.0);
        let o = AcceptanceOptions::default();
        let (truth, _, _) = solve_and_assess(90, offset);
        // Near the winner (0.3 m off, as the last published pose would be): the winner stands.
        let near = Pose::from_parts((truth.translation.vector + Vector3::new(0.3, 0.0, 0.0)).into(), truth.rotation);
        let (_, _, q) = solve_and_assess_with(90, offset, Some(near));
        let p = q.prior.unwrap();
        assert!(p.winner_agrees && p.rival_agrees == Some(false), "{p:?}");
        assert_eq!(judge(&q, &o), Ok(()));
        // Near the rival: the evidence and the prior disagree, the frame stays ambiguous.
        let at_rival = Pose::from_parts((truth.translation.vector + offset).into(), truth.rotation);
        let (_, _, q) = solve_and_assess_with(90, offset, Some(at_rival));
        let p = q.prior.unwrap();
        assert!(!p.winner_agrees && p.rival_agrees == Some(true) && (p.apart_m - 4.0).abs() < 0.05, "{p:?}");
        assert!(matches!(judge(&q, &o), Err(Rejection::Ambiguous { .. })));
    }

    #[test]
    fn one_place_has_no_rival_and_full_coverage() {
        let (_, e, q) = solve_and_assess(0, Vector3::zeros());
        assert_eq!(q.rival, None, "random outliers support no second pose");
        assert_eq!(q.inliers, e.num_inliers);
        assert!(q.covered_cells >= 14, "{q:?}");
        assert!(q.position_std_m < 0.01 && q.rotation_std_deg < 0.1, "{q:?}");
        // The same structure 30 cm away is the same place, not a rival.
        let (_, _, q) = solve_and_assess(90, Vector3::new(0.3, 0.0, 0.0));
        assert_eq!(q.rival, None, "{q:?}");
    }

    #[test]
    fn the_publishable_floor_is_the_strictest_of_the_count_keypoint_and_ratio_floors() {
        let o = AcceptanceOptions::default();
        assert_eq!(o.min_publishable_inliers(40), 25, "25 inliers beat 0.22 x 40 = 8.8");
        assert_eq!(o.min_publishable_inliers(200), 44, "0.22 x 200");
        assert_eq!(AcceptanceOptions { min_inlier_keypoints: 60, ..o }.min_publishable_inliers(40), 60);
        assert_eq!(AcceptanceOptions { enabled: false, ..o }.min_publishable_inliers(200), 0, "off: every pose is published");
    }

    #[test]
    fn coverage_counts_cells_of_inliers_only() {
        let cam = Camera::pinhole(400, 200, 300.0, 300.0, 200.0, 100.0);
        let p2 = [Vector2::new(10.0, 10.0), Vector2::new(390.0, 190.0), Vector2::new(395.0, 195.0), Vector2::new(200.0, 100.0)];
        assert_eq!(covered_cells(&p2, &[true, true, true, false], &cam), 2);
        assert_eq!(covered_cells(&p2, &[true, true, true, true], &cam), 3);
        // Pixels just outside the image (lens models allow them) count in the border cells.
        assert_eq!(covered_cells(&[Vector2::new(-1.0, 500.0)], &[true], &cam), 1);
    }
}
