//! Every HGVL setting with its default (configs/runtime.toml's `[hgvl]` mirrors these).

use plumb_features::{NnOptions, SessionOptions};
use plumb_geometry::AbsolutePoseOptions;
use plumb_geometry::triangulation::TriangulationOptions;
use serde::{Deserialize, Serialize};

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
            model: ModelKind::Hybrid,
            triangulation: TriangulationOptions::default(),
            early_stop: EarlyStopOptions::default(),
            pnp,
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
}

impl Default for QueryOptions {
    fn default() -> Self {
        Self { max_keypoints: 1024, detection_threshold: None }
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
}

impl Default for RetrievalOptions {
    fn default() -> Self {
        Self { k: 10, prior_mode: PriorMode::Restrict, min_overlap: 0.25 }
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
}

impl Default for RerankOptions {
    fn default() -> Self {
        Self { enabled: true, keep: 4, min_matches: 8, nn_matches_of_the_rest: true }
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
    /// keypoint, with the candidates' known poses (the seed's local model; no depth used).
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
}

impl Default for LightGlueSettings {
    fn default() -> Self {
        Self { n_layers: 9, depth_confidence: 0.95, width_confidence: 0.99, filter_threshold: 0.1 }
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

impl HgvlOptions {
    /// One-line reason when a setting cannot work.
    pub fn check(&self) -> Result<(), String> {
        if self.retrieval.k == 0 {
            return Err("retrieval.k must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.retrieval.min_overlap) {
            return Err("retrieval.min_overlap must be in [0, 1]".into());
        }
        if self.rerank.enabled && self.rerank.keep == 0 {
            return Err("rerank.keep must be at least 1".into());
        }
        if !(1..=9).contains(&self.lightglue.n_layers) {
            return Err("lightglue.n_layers must be 1..=9".into());
        }
        if self.query.max_keypoints < 8 {
            return Err("query.max_keypoints must be at least 8".into());
        }
        Ok(())
    }
}
