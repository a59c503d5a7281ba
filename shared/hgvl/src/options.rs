//! Every HGVL setting with its default (configs/runtime.toml's `[hgvl]` mirrors these).

use plumb_features::{NnOptions, SessionOptions};
use plumb_geometry::triangulation::TriangulationOptions;
use plumb_geometry::{AbsolutePoseOptions, OptionError};
use serde::{Deserialize, Serialize};

use crate::acceptance::AcceptanceOptions;
use crate::confidence::ConfidenceModel;
use crate::refine::{GuidedOptions, RefineOptions};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HgvlOptions {
    pub query: QueryOptions,
    pub retrieval: RetrievalOptions,
    pub rerank: RerankOptions,
    pub matcher: MatcherKind,
    pub lightglue: LightGlueSettings,
    pub nn: NnOptions,
    /// Where the 3D side of the 2D-3D correspondences comes from.
    pub model: ModelKind,
    pub triangulation: TriangulationOptions,
    pub early_stop: EarlyStopOptions,
    pub pnp: AbsolutePoseOptions,
    /// How long PnP's RANSAC samples: only until a pose that could be published would have
    /// been found.
    pub ransac_budget: RansacBudgetOptions,
    /// Whether a solved pose is published (below the line: no pose with the reason).
    pub acceptance: AcceptanceOptions,
    /// The published confidence: P(within 1.5° / 5 cm) from the estimate's quality.
    pub confidence: ConfidenceModel,
    /// Guided matching at the accepted estimate, and a second solve (centimetres).
    pub refine: RefineOptions,
    /// Localisation at a pose from elsewhere (SCR's): guided matching only.
    pub guided: GuidedOptions,
    pub session: SessionOptions,
}

impl Default for HgvlOptions {
    fn default() -> Self {
        // Below 15 inliers a fix is not trusted for drilling. The tight 3 px threshold keeps
        // slightly-off matches (neighbouring keypoints, noisy depth at range) out of the final
        // refinement: on the synthetic hall it doubled recall at 0.5 deg / 2 cm over 6 px.
        let pnp = AbsolutePoseOptions { min_inliers: 15, max_reproj_px: 3.0, ..AbsolutePoseOptions::default() };
        Self {
            query: QueryOptions::default(),
            retrieval: RetrievalOptions::default(),
            rerank: RerankOptions::default(),
            matcher: MatcherKind::LightGlue,
            lightglue: LightGlueSettings::default(),
            nn: NnOptions { ratio: 0.9, min_similarity: 0.0, mutual: true },
            model: ModelKind::Points,
            triangulation: TriangulationOptions::default(),
            early_stop: EarlyStopOptions::default(),
            pnp,
            ransac_budget: RansacBudgetOptions::default(),
            acceptance: AcceptanceOptions::default(),
            confidence: ConfidenceModel::default(),
            refine: RefineOptions::default(),
            guided: GuidedOptions::default(),
            session: SessionOptions::default(),
        }
    }
}

/// ALIKED on the query frame. Model, NMS radius and (by default) the detection threshold are
/// the bundle's, so query and reference keypoints are comparable.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QueryOptions {
    /// Keep at most this many keypoints (the best by score); LightGlue's cost grows with it.
    pub max_keypoints: usize,
    /// Override the bundle's detection threshold (None = the builder's).
    pub detection_threshold: Option<f32>,
    /// A query with fewer keypoints than this at the detection threshold (a bare wall, a
    /// floor) is detected again on the same score map at `sparse_detection_threshold`
    /// (0: never).
    pub sparse_min_keypoints: usize,
    pub sparse_detection_threshold: f32,
    /// A frame refused for thin evidence (too few inliers, bunched, loose; never an ambiguous
    /// one) is localised again on the image shrunk by `coarse_step`, then by its square, up to
    /// `coarse_levels` times (0: never). A camera much closer to a surface than the mapping run
    /// was sees its texture larger than ALIKED saw it in the views, and ALIKED is not scale
    /// invariant; shrinking the query brings it back to the views' scale.
    pub coarse_levels: usize,
    pub coarse_step: f64,
    /// A coarser try follows another coarser try only when that one solved a pose (and the
    /// acceptance refused it): on 22 ci halls, the kitchen and the hall preset, none of the
    /// 235 second tries after a first that solved nothing published a pose, and each cost a
    /// whole fix (shared/hgvl/README.md "The hall's latency tail"). false: always.
    pub coarse_needs_pose: bool,
}

impl Default for QueryOptions {
    fn default() -> Self {
        Self {
            max_keypoints: 1024,
            detection_threshold: None,
            sparse_min_keypoints: 64,
            sparse_detection_threshold: 0.05,
            coarse_levels: 2,
            coarse_step: std::f64::consts::FRAC_1_SQRT_2,
            coarse_needs_pose: true,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PriorMode {
    /// Ignore a given prior.
    Ignore,
    /// Only views whose frustum overlaps the prior's by `min_overlap` are candidates (all views
    /// when none does; the result says so).
    Restrict,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RetrievalOptions {
    /// Candidates taken from the global index.
    pub k: usize,
    pub prior_mode: PriorMode,
    /// Fraction of the prior's probe points (a 3x3 pixel grid at 1, 2.5 and 5 m) that must
    /// project into a view for it to count as overlapping.
    pub min_overlap: f32,
    /// Renders are retrieved apart from keyframes: the `k` best keyframes plus the `render_k`
    /// best renders. Renders of RGB-D-initialised Gaussians are smooth, and their global
    /// descriptors score high against every query: in one list they pushed the true place's
    /// keyframes out of the candidates (shared/hgvl/README.md "Renders add candidates").
    pub renders_apart: bool,
    /// With `renders_apart`: renders retrieved (0: none).
    pub render_k: usize,
}

impl Default for RetrievalOptions {
    /// 50, not Ress et al.'s 10: at site scale the true place's views can rank 12-94 by
    /// global score behind a look-alike aisle, while the mutual-NN re-rank still puts them
    /// first (shared/hgvl/README.md "Site scale"); `rerank.max_rest` keeps PnP's input as
    /// small as with 10.
    fn default() -> Self {
        Self { k: 50, prior_mode: PriorMode::Restrict, min_overlap: 0.25, renders_apart: true, render_k: 10 }
    }
}

/// The cheap first look at every retrieved candidate: mutual nearest neighbours between the
/// query's and the candidate's descriptors, counted; LightGlue then runs on the best first.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RerankOptions {
    pub enabled: bool,
    /// Candidates kept for the expensive matcher after re-ranking (at most `retrieval.k`).
    pub keep: usize,
    /// Candidates with fewer mutual-NN matches than this are dropped (never the best one).
    pub min_matches: usize,
    /// Candidates not passed to LightGlue still contribute their mutual-NN matches.
    pub nn_matches_of_the_rest: bool,
    /// Most of those other candidates, best re-rank score first: with many retrieved
    /// candidates, their matches would flood PnP with wrong correspondences (each adds
    /// RANSAC iterations and lowers the inlier ratio), so only the best few count.
    pub max_rest: usize,
    /// A second place among the candidates is matched too: the best candidate that does not
    /// see the top candidate's place (neither view sees `place_overlap` of the other's probe
    /// points) goes to LightGlue second, and the matching does not stop before it, when it has
    /// at least this fraction of the top candidate's mutual-NN matches. Otherwise a look-alike
    /// place with more matches takes every LightGlue slot, and the true place offers only its
    /// mutual-NN matches, too few to show as a rival (shared/hgvl/README.md "A second place").
    /// 0: off.
    pub second_place_share: f64,
    /// ...and at least this many mutual-NN matches: on a frame of thin evidence (12-16 matches
    /// per candidate) a second place only reshuffles the few matches there are, and on ci
    /// hall 14 that let a pose 40 deg off through the acceptance at its edges.
    pub second_place_min_matches: usize,
    /// Fraction of one view's probe points (a 3x3 pixel grid at 1, 2.5 and 5 m) another view
    /// must see for the two to show the same place.
    pub place_overlap: f32,
}

impl Default for RerankOptions {
    fn default() -> Self {
        Self {
            enabled: true,
            keep: 4,
            min_matches: 8,
            nn_matches_of_the_rest: true,
            max_rest: 6,
            second_place_share: 0.5,
            second_place_min_matches: 20,
            place_overlap: 0.2,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MatcherKind {
    /// LightGlue (ALIKED weights) on ONNX Runtime.
    #[serde(rename = "lightglue")]
    LightGlue,
    /// Mutual nearest neighbours with a ratio test only: fast, less complete.
    Nn,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// The candidates' keypoint 3D points (lifted by rendered or sensor depth at build time).
    Points,
    /// Points triangulated from the candidates' 2D keypoints that match the same query
    /// keypoint, with the candidates' known poses (the local model of Ress et al.; no depth used).
    Triangulate,
    /// Triangulated where a query keypoint matched two or more views and the point
    /// triangulates, the lifted 3D points otherwise: the precision of multi-view geometry
    /// (lifted depth is noisy at range), the coverage of depth.
    Hybrid,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LightGlueSettings {
    pub n_layers: usize,
    /// Early stopping (<= 0 runs every layer).
    pub depth_confidence: f32,
    /// Point pruning (<= 0 never prunes).
    pub width_confidence: f32,
    pub filter_threshold: f32,
    /// Keypoints per side passed to LightGlue at most, the best by detection score (its cost
    /// grows with the product of both sides). The re-rank, the 2D-3D model and the refinement
    /// still use every keypoint. 256 halves LightGlue's time on 640x480 frames (~410 keypoints)
    /// at equal recall; 480x270 hall frames (median ~170) rarely reach it (shared/hgvl/README.md).
    pub max_keypoints: usize,
    /// Candidates matched at the same time, each on its own thread with its own copy of the
    /// graphs (`session.intra_threads` shared out among them). Those after an early stop are
    /// dropped unused: the outcome is the sequential one, in less wall time when several
    /// candidates are needed and a little more when the first suffices.
    pub parallel_pairs: usize,
}

impl Default for LightGlueSettings {
    fn default() -> Self {
        Self { n_layers: 9, depth_confidence: 0.95, width_confidence: 0.99, filter_threshold: 0.1, max_keypoints: 256, parallel_pairs: 1 }
    }
}

/// Stop matching further candidates once the pose is well constrained.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EarlyStopOptions {
    pub enabled: bool,
    /// A pose with at least this many inliers ends the matching.
    pub min_inliers: usize,
    /// Candidates matched at least (triangulation needs two).
    pub min_candidates: usize,
}

impl Default for EarlyStopOptions {
    fn default() -> Self {
        Self { enabled: true, min_inliers: 120, min_candidates: 1 }
    }
}

/// PnP's draw budget from what the fix can use. A pose below the acceptance floor (inliers,
/// distinct keypoints, inlier ratio; and, for a solve whose only use is the early stop, the
/// stop's inlier count) is never published, so adaptive RANSAC stops once a pose with
/// `floor_share` of that floor would have been seen with `pnp.ransac.success_prob`. A frame
/// without such a pose stops after a few thousand draws instead of `max_iterations` (up to
/// 1.2 s on the hall preset's hardest frames, shared/hgvl/README.md "Fix latency").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RansacBudgetOptions {
    pub enabled: bool,
    /// Share of the floor the budget is computed for (below 1: the final refinement may add
    /// inliers to a RANSAC pose just under the floor).
    pub floor_share: f64,
}

impl Default for RansacBudgetOptions {
    fn default() -> Self {
        Self { enabled: true, floor_share: 0.75 }
    }
}

/// Most candidates from the global index (`retrieval.k`, `rerank.keep`, `early_stop.min_candidates`):
/// each costs a re-rank; HGVL uses at most the map's view count whatever is asked.
pub const MAX_CANDIDATES: usize = 10_000;
/// Most query keypoints (LightGlue's cost grows with their square).
pub const MAX_KEYPOINTS: usize = 32_768;
/// Largest match or inlier count a setting may ask for.
pub const MAX_COUNT: usize = 100_000;
/// Most coarser tries of a refused frame (`query.coarse_levels`): each is a fix of its own.
pub const MAX_COARSE_LEVELS: usize = 4;

impl HgvlOptions {
    /// Every value within what it can mean (keys relative to `[hgvl]`, e.g. `pnp.ransac.success_prob`);
    /// `Hgvl::open` refuses options this refuses, and the runtime config loader calls it when the file loads.
    pub fn validate(&self) -> Result<(), OptionError> {
        use plumb_geometry::options::{count, in_range};
        count("query.max_keypoints", self.query.max_keypoints, 8, MAX_KEYPOINTS)?;
        if let Some(t) = self.query.detection_threshold {
            in_range("query.detection_threshold", t, 0.0, 1.0)?;
        }
        count("query.sparse_min_keypoints", self.query.sparse_min_keypoints, 0, MAX_KEYPOINTS)?;
        in_range("query.sparse_detection_threshold", self.query.sparse_detection_threshold, 0.0, 1.0)?;
        count("query.coarse_levels", self.query.coarse_levels, 0, MAX_COARSE_LEVELS)?;
        in_range("query.coarse_step", self.query.coarse_step, 0.25, 0.95)?;
        count("retrieval.k", self.retrieval.k, 1, MAX_CANDIDATES)?;
        in_range("retrieval.min_overlap", self.retrieval.min_overlap, 0.0, 1.0)?;
        count("retrieval.render_k", self.retrieval.render_k, 0, MAX_CANDIDATES)?;
        if self.rerank.enabled {
            count("rerank.keep", self.rerank.keep, 1, MAX_CANDIDATES)?;
        }
        count("rerank.min_matches", self.rerank.min_matches, 0, MAX_COUNT)?;
        count("rerank.max_rest", self.rerank.max_rest, 0, MAX_CANDIDATES)?;
        in_range("rerank.second_place_share", self.rerank.second_place_share, 0.0, 1.0)?;
        count("rerank.second_place_min_matches", self.rerank.second_place_min_matches, 0, MAX_COUNT)?;
        in_range("rerank.place_overlap", self.rerank.place_overlap as f64, 0.0, 1.0)?;
        count("lightglue.n_layers", self.lightglue.n_layers, 1, 9)?;
        in_range("lightglue.depth_confidence", self.lightglue.depth_confidence, -1.0, 1.0)?;
        in_range("lightglue.width_confidence", self.lightglue.width_confidence, -1.0, 1.0)?;
        in_range("lightglue.filter_threshold", self.lightglue.filter_threshold, 0.0, 1.0)?;
        count("lightglue.max_keypoints", self.lightglue.max_keypoints, 8, MAX_KEYPOINTS)?;
        count("lightglue.parallel_pairs", self.lightglue.parallel_pairs, 1, 8)?;
        let features = |e: plumb_features::OptionError, table: &str| OptionError { key: e.key, value: e.value, allowed: e.allowed }.under(table);
        self.nn.validate().map_err(|e| features(e, "nn"))?;
        self.triangulation.validate().map_err(|e| e.under("triangulation"))?;
        count("early_stop.min_inliers", self.early_stop.min_inliers, 0, MAX_COUNT)?;
        count("early_stop.min_candidates", self.early_stop.min_candidates, 0, MAX_CANDIDATES)?;
        self.pnp.validate().map_err(|e| e.under("pnp"))?;
        in_range("ransac_budget.floor_share", self.ransac_budget.floor_share, 0.0, 1.0)?;
        self.acceptance.validate().map_err(|e| e.under("acceptance"))?;
        self.confidence.validate().map_err(|e| e.under("confidence"))?;
        self.refine.validate().map_err(|e| e.under("refine"))?;
        self.guided.validate().map_err(|e| e.under("guided"))?;
        self.session.validate().map_err(|e| features(e, "session"))
    }

    /// One-line reason when a setting cannot work ([`HgvlOptions::validate`] as text).
    pub fn check(&self) -> Result<(), String> {
        self.validate().map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_names_the_dotted_key_of_every_nested_struct() {
        assert!(HgvlOptions::default().validate().is_ok());
        let d = HgvlOptions::default;
        let cases: Vec<(HgvlOptions, &str)> = vec![
            (HgvlOptions { retrieval: RetrievalOptions { k: 1_000_000_000_000, ..Default::default() }, ..d() }, "retrieval.k"),
            (HgvlOptions { retrieval: RetrievalOptions { min_overlap: f32::NAN, ..Default::default() }, ..d() }, "retrieval.min_overlap"),
            (HgvlOptions { query: QueryOptions { detection_threshold: Some(2.0), ..Default::default() }, ..d() }, "query.detection_threshold"),
            (HgvlOptions { query: QueryOptions { coarse_levels: 5, ..Default::default() }, ..d() }, "query.coarse_levels"),
            (HgvlOptions { query: QueryOptions { coarse_step: 1.0, ..Default::default() }, ..d() }, "query.coarse_step"),
            (HgvlOptions { query: QueryOptions { coarse_step: f64::NAN, ..Default::default() }, ..d() }, "query.coarse_step"),
            (HgvlOptions { nn: NnOptions { ratio: 0.0, ..d().nn }, ..d() }, "nn.ratio"),
            (HgvlOptions { pnp: AbsolutePoseOptions { max_reproj_px: 0.0, ..d().pnp }, ..d() }, "pnp.max_reproj_px"),
            (HgvlOptions { triangulation: TriangulationOptions { min_angle_deg: -1.0, ..d().triangulation }, ..d() }, "triangulation.min_angle_deg"),
            (HgvlOptions { session: SessionOptions { intra_threads: 512, ..Default::default() }, ..d() }, "session.intra_threads"),
        ];
        for (o, key) in cases {
            let e = o.validate().unwrap_err();
            assert_eq!(e.key, key);
            assert_eq!(o.check().unwrap_err(), e.to_string(), "check() is validate() as text");
        }
        // A disabled re-rank's keep is not used.
        assert!(HgvlOptions { rerank: RerankOptions { enabled: false, keep: 0, ..Default::default() }, ..d() }.validate().is_ok());
    }
}
