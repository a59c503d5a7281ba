//! The HGVL query path: features -> retrieval -> re-rank -> matching -> 2D-3D -> PnP.

use std::borrow::Cow;
use std::sync::Arc;
use std::time::Instant;

use crate::appearance::{AppearanceCheck, AppearanceFrame};
use nalgebra::{Vector2, Vector3};
use plumb_bundle::{Bundle, view_kind};
use plumb_features::{Aliked, AlikedOptions, Features, LightGlue, LightGlueOptions, MatchInput, Matches, RgbImage, SessionOptions, SparseFallback, match_nn};
use plumb_geometry::pose::CamFromWorld;
use plumb_geometry::triangulation::{Observation, triangulate};
use plumb_geometry::{AbsolutePoseSolver, Camera, Pose, PoseEstimate, PoseOutcome};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::acceptance::{FixQuality, Rejection, Solved, apart, assess, judge};
use crate::error::{FrameError, HgvlError};
use crate::map::ReferenceMap;
use crate::options::{HgvlOptions, MatcherKind, ModelKind, PriorMode};
use crate::outcome::{HgvlOutcome, NoPose, PnpFailure};
use crate::refine::{Evidence, GuidedMatch, QueryGrid, RefinementReport, Refiner, guided_matches, views_seeing};
use crate::retrieve::{Candidate, frustum_overlap, probe_points, retrieve};

/// Wall time of each stage, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageTimes {
    pub features_ms: f64,
    pub retrieval_ms: f64,
    pub rerank_ms: f64,
    pub matching_ms: f64,
    /// Building the 2D-3D set (triangulation in that mode).
    pub model_ms: f64,
    pub pnp_ms: f64,
    /// Refinement of the accepted pose: guided matching, the second solve, the weighted fit.
    pub refine_ms: f64,
    /// The appearance check's renders (`[hgvl.acceptance.appearance]`; 0 where it did not run).
    pub appearance_ms: f64,
    pub total_ms: f64,
}

impl StageTimes {
    /// Each stage's time plus `other`'s (a frame localised more than once pays for every try).
    fn add(&mut self, other: &StageTimes) {
        self.features_ms += other.features_ms;
        self.retrieval_ms += other.retrieval_ms;
        self.rerank_ms += other.rerank_ms;
        self.matching_ms += other.matching_ms;
        self.model_ms += other.model_ms;
        self.pnp_ms += other.pnp_ms;
        self.refine_ms += other.refine_ms;
        self.appearance_ms += other.appearance_ms;
    }
}

/// One coarser try of a frame refused for thin evidence (`[hgvl.query] coarse_levels`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CoarseTry {
    /// The query image was shrunk by this factor (of the working resolution).
    pub scale: f64,
    pub keypoints: usize,
    /// Of the try's solved pose (0: it solved none).
    pub inliers: usize,
    /// Why this try gave no pose (None: it gave the published one).
    pub failure: Option<String>,
}

/// What happened to one retrieved candidate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateReport {
    pub view: usize,
    pub name: String,
    pub global_score: f32,
    pub overlap: Option<f32>,
    /// Mutual-nearest-neighbour matches (the re-rank score), when computed.
    pub nn_matches: Option<usize>,
    /// Matches of the expensive matcher, when it ran on this candidate.
    pub matches: Option<usize>,
    pub lightglue_layers: Option<usize>,
    /// The view is a render from the Gaussians (false: a keyframe).
    pub render: bool,
}

/// What an evaluation reads back from a serialised [`HgvlResult`] (a replay's per-frame
/// details): how much of the frame's evidence came from renders. Reading fails on a result
/// without these keys (one written before they existed) rather than counting zeros.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct RenderUse {
    pub inliers: usize,
    pub render_inliers: usize,
    pub candidates: Vec<CandidateUse>,
}

/// One candidate of [`RenderUse`].
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct CandidateUse {
    pub render: bool,
    pub matches: Option<usize>,
}

/// Query frames larger than this are refused (a 8K frame is 33 Mpx).
pub const MAX_QUERY_PIXELS: usize = 40_000_000;

/// A coarser try ([`CoarseTry`]) stops before either side of the image falls below this.
const MIN_COARSE_SIDE: usize = 64;

/// One frame's ALIKED features at the working resolution ([`Hgvl::guided_query`]), for guided
/// localisation at several poses on one extraction.
pub struct GuidedQuery {
    /// The features, or the engine's failure (the outcome of every try on this frame).
    features: Result<Features, NoPose>,
    /// The camera at the working resolution.
    camera: Camera,
    scale: f64,
    features_ms: f64,
}

/// The answer of one HGVL query: the outcome and what led to it.
#[derive(Debug, Clone, Serialize)]
pub struct HgvlResult {
    /// The pose estimate, or why there is none (serialised as the one-line reason, or null).
    #[serde(rename = "failure", serialize_with = "failure_line")]
    pub outcome: HgvlOutcome,
    pub inliers: usize,
    pub correspondences: usize,
    /// Inliers whose 3D point is a render's keypoint (a triangulated point counts as neither):
    /// how much the renders carried the pose.
    pub render_inliers: usize,
    /// What the solved pose shows about itself, whether or not it passed the acceptance rule
    /// (None when nothing was solved).
    pub quality: Option<FixQuality>,
    /// P(the published pose is within 1.5° / 5 cm), from `quality` through `[hgvl.confidence]`;
    /// 0 without a published pose.
    pub confidence: f64,
    pub query_keypoints: usize,
    /// The query had too few keypoints at the detection threshold and was detected again lower
    /// (`[hgvl.query] sparse_min_keypoints`).
    pub query_sparse_fallback: bool,
    /// The query was resized by this factor to the map's working resolution (1 = as taken).
    pub query_scale: f64,
    pub candidates: Vec<CandidateReport>,
    /// Candidates the expensive matcher ran on.
    pub matched_candidates: usize,
    /// The matching stopped early because the pose was already well constrained.
    pub stopped_early: bool,
    /// The view matched second because it shows another place than the best candidate
    /// (`[hgvl.rerank] second_place_share`); None when no such candidate was strong enough.
    pub second_place: Option<usize>,
    /// A prior was given but no reference view overlapped it; all views were searched.
    pub prior_ignored: bool,
    /// The coarser tries after a thin-evidence refusal at the working resolution, in order
    /// (empty: none were needed). When one published the pose, the result is that try's, and
    /// `query_scale` includes its shrink.
    pub coarse: Vec<CoarseTry>,
    /// What the refinement at the accepted estimate did (None: not run, no accepted pose).
    pub refinement: Option<RefinementReport>,
    pub timings: StageTimes,
    /// With a published pose: each query keypoint it explains and the map point it sees there
    /// (the one reprojecting best, within [`ANCHOR_MAX_REPROJ_PX`]), best first. What the
    /// runtime follows from frame to frame until the next fix (plumb-track).
    #[serde(skip)]
    pub anchors: Vec<Anchor>,
}

/// A query keypoint tied to the map point it sees, at a published pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    /// Pixel at the query's working resolution (`HgvlResult::query_scale` of the frame).
    pub pixel: [f32; 2],
    pub point: Vector3<f64>,
    /// Reprojection error at the published pose, pixels at the working resolution.
    pub error_px: f64,
}

/// Largest reprojection error of an anchor at the published pose (working-resolution pixels).
pub const ANCHOR_MAX_REPROJ_PX: f64 = 2.0;

/// The anchors of a published pose from the query keypoints' matched map points.
fn anchors_of(outcome: &HgvlOutcome, keypoints: &[[f32; 2]], tracks: &[Vec<TrackObservation>], camera: &Camera) -> Vec<Anchor> {
    let Some(e) = outcome.estimate() else { return Vec::new() };
    let to_cam = CamFromWorld::from_pose(&e.pose);
    let mut anchors: Vec<Anchor> = keypoints
        .iter()
        .zip(tracks)
        .filter_map(|(kp, track)| {
            let at = Vector2::new(kp[0] as f64, kp[1] as f64);
            track
                .iter()
                .filter_map(|o| o.point)
                .filter_map(|p| camera.project(&to_cam.transform(&p)).map(|px| (p, (px - at).norm())))
                .filter(|(_, err)| *err <= ANCHOR_MAX_REPROJ_PX)
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(point, error_px)| Anchor { pixel: *kp, point, error_px })
        })
        .collect();
    anchors.sort_by(|a, b| a.error_px.total_cmp(&b.error_px));
    anchors
}

fn failure_line<S: serde::Serializer>(o: &HgvlOutcome, s: S) -> Result<S::Ok, S::Error> {
    match o {
        HgvlOutcome::Found(_) => s.serialize_none(),
        HgvlOutcome::NoPose(r) => s.serialize_str(&r.to_string()),
    }
}

impl HgvlResult {
    /// Camera-to-world, `None` when no trustworthy pose was found.
    pub fn pose(&self) -> Option<Pose> {
        self.outcome.estimate().map(|e| e.pose)
    }

    /// P(the published pose is within 1.5° / 5 cm of the truth), in [0, 1]; 0 without a pose.
    pub fn confidence(&self) -> f64 {
        self.confidence
    }

    fn failed(reason: NoPose, query_keypoints: usize, query_scale: f64, timings: StageTimes) -> Self {
        Self {
            outcome: HgvlOutcome::NoPose(reason),
            inliers: 0,
            correspondences: 0,
            render_inliers: 0,
            quality: None,
            confidence: 0.0,
            query_keypoints,
            query_sparse_fallback: false,
            query_scale,
            candidates: Vec::new(),
            matched_candidates: 0,
            stopped_early: false,
            second_place: None,
            prior_ignored: false,
            coarse: Vec::new(),
            refinement: None,
            timings,
            anchors: Vec::new(),
        }
    }
}

/// At most `cap` keypoints of one side, the best by detection score, in their original order
/// (LightGlue's cost grows with the product of both sides' counts).
struct Strongest<'a> {
    keypoints: Cow<'a, [[f32; 2]]>,
    descriptors: Cow<'a, [f32]>,
    /// Original index of each kept keypoint; empty when all are kept.
    index: Vec<usize>,
}

impl<'a> Strongest<'a> {
    fn of(keypoints: &'a [[f32; 2]], scores: &[f32], descriptors: &'a [f32], dim: usize, cap: usize) -> Self {
        if keypoints.len() <= cap {
            return Self { keypoints: Cow::Borrowed(keypoints), descriptors: Cow::Borrowed(descriptors), index: Vec::new() };
        }
        let index = plumb_features::dkd::strongest(scores, cap);
        Self {
            keypoints: index.iter().map(|&k| keypoints[k]).collect(),
            descriptors: index.iter().flat_map(|&k| descriptors[k * dim..(k + 1) * dim].iter().copied()).collect::<Vec<f32>>().into(),
            index,
        }
    }

    /// The index in the full set of kept keypoint `k`.
    fn original(&self, k: usize) -> usize {
        if self.index.is_empty() { k } else { self.index[k] }
    }
}

/// One candidate's side of a LightGlue pair, read from the map.
struct ReferenceSide {
    keypoints: Vec<plumb_bundle::KeypointRecord>,
    descriptors: Vec<f32>,
}

/// LightGlue on `references` against the query, each on its own matcher of `matchers` (one
/// thread each; a single reference runs on the calling thread), matches in full-set indices.
fn match_wave(
    matchers: &mut [LightGlue],
    query: &MatchInput,
    query_strongest: &Strongest,
    references: &[ReferenceSide],
    (width, height): (usize, usize),
    dim: usize,
    cap: usize,
) -> Result<Vec<Matches>, HgvlError> {
    let one = |lg: &mut LightGlue, r: &ReferenceSide| -> Result<Matches, HgvlError> {
        let pixels: Vec<[f32; 2]> = r.keypoints.iter().map(|k| [k.x, k.y]).collect();
        let scores: Vec<f32> = r.keypoints.iter().map(|k| k.score).collect();
        let strongest = Strongest::of(&pixels, &scores, &r.descriptors, dim, cap);
        let input = MatchInput { keypoints: &strongest.keypoints, descriptors: &strongest.descriptors, width, height };
        let mut m = lg.match_pair(query, &input)?;
        for pair in &mut m.matches {
            *pair = [query_strongest.original(pair[0]), strongest.original(pair[1])];
        }
        Ok(m)
    };
    if let ([lg, ..], [r]) = (&mut *matchers, references) {
        return Ok(vec![one(lg, r)?]);
    }
    std::thread::scope(|s| {
        let handles: Vec<_> = matchers.iter_mut().zip(references).map(|(lg, r)| s.spawn(move || one(lg, r))).collect();
        handles.into_iter().map(|h| h.join().map_err(|_| HgvlError::Internal("a LightGlue thread panicked".into()))?).collect()
    })
}

/// The HGVL localiser of one site: the map, the models and reusable buffers.
pub struct Hgvl {
    map: ReferenceMap,
    opts: HgvlOptions,
    aliked: Aliked,
    /// `lightglue.parallel_pairs` matchers (none with `matcher = "nn"`).
    lightglue: Vec<LightGlue>,
    solver: AbsolutePoseSolver,
    /// Scratch of the rival search (keeps `solver`'s inlier flags of the winner intact).
    rival_solver: AbsolutePoseSolver,
    refiner: Refiner,
}

/// The solver's answer, or why the correspondences could not be solved at all.
type PoseOutcomeOrInput = Result<PoseOutcome, plumb_geometry::PnpInputError>;

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The re-rank of the retrieved candidates by their mutual-NN match counts (indices into
/// `nn_counts`, which is in global-retrieval order): the candidates for the expensive
/// matcher, best first, and the others whose mutual-NN matches still count, in global order.
/// Both skip candidates under `min_matches` (never the best one); ties keep the global order.
fn rerank(nn_counts: &[usize], opts: &crate::options::RerankOptions) -> (Vec<usize>, Vec<usize>) {
    let mut by_count: Vec<usize> = (0..nn_counts.len()).collect();
    by_count.sort_by_key(|&i| std::cmp::Reverse(nn_counts[i]));
    let mut kept = Vec::new();
    let mut rest = Vec::new();
    for (rank, &i) in by_count.iter().enumerate() {
        let enough = nn_counts[i] >= opts.min_matches;
        if kept.len() < opts.keep && (rank == 0 || enough) {
            kept.push(i);
        } else if opts.nn_matches_of_the_rest && enough && rest.len() < opts.max_rest {
            rest.push(i);
        }
    }
    // Global order, as before the cap existed: the order of the correspondences steers RANSAC's draws.
    rest.sort_unstable();
    (kept, rest)
}

/// The re-rank's choice with a second place made sure of (`[hgvl.rerank] second_place_share`):
/// the candidate with the most mutual-NN matches among those that do not show the top
/// candidate's place (`same_place`), if it has at least `share` of the top's matches and
/// `second_place_min_matches`, is matched second. Without a LightGlue slot of its own it takes
/// the last one (with `keep = 1`, a second one), and the candidate it displaces adds its
/// mutual-NN matches to the rest. Returns the kept and rest lists and the second place's
/// candidate, which the early stop must wait for (it is `kept[1]`).
fn with_second_place(
    (mut kept, mut rest): (Vec<usize>, Vec<usize>),
    nn_counts: &[usize],
    opts: &crate::options::RerankOptions,
    same_place: impl Fn(usize, usize) -> bool,
) -> (Vec<usize>, Vec<usize>, Option<usize>) {
    let Some(&top) = kept.first() else { return (kept, rest, None) };
    if opts.second_place_share <= 0.0 {
        return (kept, rest, None);
    }
    let floor = (opts.second_place_share * nn_counts[top] as f64).max(opts.min_matches.max(opts.second_place_min_matches) as f64);
    let mut by_count: Vec<usize> = (0..nn_counts.len()).filter(|&i| i != top && nn_counts[i] as f64 >= floor).collect();
    by_count.sort_by_key(|&i| std::cmp::Reverse(nn_counts[i]));
    let Some(second) = by_count.into_iter().find(|&i| !same_place(top, i)) else { return (kept, rest, None) };
    match kept.iter().position(|&i| i == second) {
        Some(at) => {
            kept.remove(at);
        }
        None => {
            rest.retain(|&i| i != second);
            if kept.len() >= opts.keep.max(2)
                && let Some(dropped) = kept.pop()
                && opts.nn_matches_of_the_rest
            {
                // It has more matches than any of the rest, so it takes the weakest one's place.
                if rest.len() >= opts.max_rest
                    && let Some(weakest) = rest.iter().enumerate().min_by_key(|&(_, &i)| (nn_counts[i], std::cmp::Reverse(i))).map(|(at, _)| at)
                {
                    rest.remove(weakest);
                }
                if opts.max_rest > 0 {
                    rest.push(dropped);
                }
                rest.sort_unstable();
            }
        }
    }
    kept.insert(1, second);
    (kept, rest, Some(second))
}

/// Whether views `a` and `b` of the map show one place: either sees at least `min_overlap` of
/// the other's probe points.
fn same_place(map: &ReferenceMap, a: usize, b: usize, min_overlap: f32) -> bool {
    let sees = |from: usize, to: usize| frustum_overlap(map, to, &probe_points(map.pose(from), map.camera())) >= min_overlap;
    sees(a, b) || sees(b, a)
}

/// One match of a query keypoint: the reference view, its keypoint's pixel and 3D point.
#[derive(Debug, Clone, Copy)]
pub struct TrackObservation {
    pub view: usize,
    pub pixel: Vector2<f64>,
    /// The keypoint's lifted 3D point (None when not finite).
    pub point: Option<Vector3<f64>>,
}

/// The 2D-3D set and what it is built from.
#[derive(Default)]
struct Correspondences {
    points2d: Vec<Vector2<f64>>,
    points3d: Vec<Vector3<f64>>,
    /// Per correspondence: the view its lifted point comes from (None: triangulated).
    sources: Vec<Option<usize>>,
    /// Per query keypoint: every reference keypoint it matched.
    tracks: Vec<Vec<TrackObservation>>,
}

impl Hgvl {
    /// Opens HGVL on the shared `bundle`: checks its contents and starts the ONNX sessions
    /// from the bundle's own graphs (nothing is read from elsewhere).
    pub fn open(bundle: &Arc<Bundle>, opts: &HgvlOptions) -> Result<Self, HgvlError> {
        let mut opts = opts.clone();
        opts.check().map_err(HgvlError::Options)?;
        let map = ReferenceMap::new(bundle)?;
        // Decoded now, not at the first look-alike: 0.1-0.2 s once, rather than in some fix's
        // latency (and a damaged Gaussians section is an error here, not mid-operation).
        if opts.acceptance.enabled && opts.acceptance.appearance.enabled {
            map.gaussians()?;
        }
        // More candidates than views cannot mean anything: the effective k is the map's.
        opts.retrieval.k = opts.retrieval.k.min(map.len());
        let f = map.features().clone();
        let mut aopts = AlikedOptions { model: f.model.clone(), session: opts.session, ..AlikedOptions::default() }
            .with_limits(opts.query.detection_threshold.unwrap_or(f.detection_threshold), Some(opts.query.max_keypoints));
        aopts.detection.radius = f.nms_radius;
        aopts.sparse = (opts.query.sparse_min_keypoints > 0)
            .then_some(SparseFallback { min_keypoints: opts.query.sparse_min_keypoints, threshold: opts.query.sparse_detection_threshold });
        let aliked = Aliked::from_store(aopts, &map.models())?;
        let lightglue = match opts.matcher {
            MatcherKind::LightGlue => {
                let l = opts.lightglue;
                // The session's threads shared out: one pair per thread when pairs run in parallel.
                let threads = (opts.session.intra_threads / l.parallel_pairs).max(1);
                let lo = LightGlueOptions {
                    depth_confidence: l.depth_confidence,
                    width_confidence: l.width_confidence,
                    filter_threshold: l.filter_threshold,
                    n_layers: l.n_layers,
                    session: SessionOptions { intra_threads: threads, ..opts.session },
                };
                (0..l.parallel_pairs)
                    .map(|_| {
                        LightGlue::from_store(lo, &map.models()).map_err(|e| match e {
                            plumb_features::FeaturesError::ModelMissing(_) => HgvlError::Map {
                                path: map.bundle().path().to_path_buf(),
                                what: "LightGlue graphs missing (rebuild with encoding.include_lightglue = true, or set matcher = \"nn\")".into(),
                            },
                            other => other.into(),
                        })
                    })
                    .collect::<Result<Vec<_>, _>>()?
            }
            MatcherKind::Nn => Vec::new(),
        };
        Ok(Self {
            map,
            opts,
            aliked,
            lightglue,
            solver: AbsolutePoseSolver::with_capacity(4096),
            rival_solver: AbsolutePoseSolver::with_capacity(4096),
            refiner: Refiner::default(),
        })
    }

    pub fn map(&self) -> &ReferenceMap {
        &self.map
    }
    pub fn options(&self) -> &HgvlOptions {
        &self.opts
    }

    /// Localises one frame taken with `camera` (the image must be `camera`'s size). A frame
    /// larger than the map's views is resized to the map's working resolution first (ALIKED's
    /// cost and memory grow with the pixels; the references were described at that size).
    /// Errors are for bad input only; everything else is an outcome.
    pub fn localise(&mut self, image: &RgbImage, camera: &Camera, prior: Option<&Pose>) -> Result<HgvlResult, FrameError> {
        let t_all = Instant::now();
        Self::check_frame(image, camera, prior)?;
        let (resized, camera, scale) = self.to_working_resolution(image, camera, None).map_err(|e| FrameError::Input(format!("resize: {e}")))?;
        let image = resized.as_ref().unwrap_or(image);
        let mut result = self.localise_flagged(image, &camera, prior, scale);
        if result.outcome.no_pose().is_some_and(NoPose::is_thin_evidence) && self.opts.query.coarse_levels > 0 {
            result = self.localise_coarser(image, &camera, prior, scale, result);
        }
        result.timings.total_ms = ms(t_all);
        Ok(result)
    }

    /// [`Self::localise_checked`], with an engine failure as the frame's flagged outcome: past
    /// the input checks nothing should fail, and if it does the caller goes on.
    fn localise_flagged(&mut self, image: &RgbImage, camera: &Camera, prior: Option<&Pose>, scale: f64) -> HgvlResult {
        self.localise_checked(image, camera, prior, scale)
            .unwrap_or_else(|e| HgvlResult::failed(NoPose::Engine(e.to_string()), 0, scale, StageTimes::default()))
    }

    /// The frame `refused` for thin evidence, localised again on the image shrunk by
    /// `[hgvl.query] coarse_step` per level: the first try that publishes gives the result, a
    /// try that finds the frame ambiguous ends the search with that answer (two places seen at
    /// any scale are two places), a try that solves no pose ends it with the refusal
    /// (`coarse_needs_pose`), and otherwise the refusal stands. Every try's time counts.
    fn localise_coarser(&mut self, image: &RgbImage, camera: &Camera, prior: Option<&Pose>, scale: f64, refused: HgvlResult) -> HgvlResult {
        let mut tries = Vec::new();
        let mut times = refused.timings;
        let mut nominal = 1.0;
        for _ in 0..self.opts.query.coarse_levels {
            nominal *= self.opts.query.coarse_step;
            let (width, height) = ((image.width as f64 * nominal).round() as usize, (image.height as f64 * nominal).round() as usize);
            // The whole pixels' ratio, which the anchors' pixels follow.
            let shrink = width as f64 / image.width as f64;
            // Below this ALIKED's stride-32 features cover the frame with a handful of cells.
            if width < MIN_COARSE_SIDE || height < MIN_COARSE_SIDE {
                break;
            }
            let t = Instant::now();
            let Ok(small) = image.resized(width, height) else { break };
            let resize_ms = ms(t);
            let mut r = self.localise_flagged(&small, &camera.resized(width as u32, height as u32), prior, scale * shrink);
            r.timings.features_ms += resize_ms;
            // The residuals in the working resolution's pixels, the confidence model's unit
            // (a pixel of the shrunk frame is 1 / shrink of them), and the shrink itself, which
            // the model weighs.
            if let Some(q) = r.quality.as_mut() {
                q.rms_reproj_px /= shrink;
                q.query_shrink = shrink;
                r.confidence = self.confidence_of(&r.outcome, Some(&*q));
            }
            times.add(&r.timings);
            tries.push(CoarseTry { scale: shrink, keypoints: r.query_keypoints, inliers: r.inliers, failure: r.outcome.no_pose().map(ToString::to_string) });
            let settled = match r.outcome.no_pose() {
                None => true,
                Some(NoPose::Rejected(rejection)) if rejection.is_ambiguous() => true,
                Some(reason) if reason.is_thin_evidence() => false,
                Some(_) => break,
            };
            if settled {
                r.coarse = tries;
                r.timings = times;
                return r;
            }
            // Matches too few to solve at this scale are fewer still at the next.
            if self.opts.query.coarse_needs_pose && r.quality.is_none() {
                break;
            }
        }
        HgvlResult { coarse: tries, timings: times, ..refused }
    }

    /// Localises one frame at `pose` (camera-to-world; SCR's pose of the frame, which may be
    /// decimetres and degrees off): ALIKED, guided matching against the `[hgvl.guided]` views
    /// that see `pose` (no retrieval, no LightGlue), PnP, the fix's acceptance (without a prior:
    /// `pose` is the frame's own estimate, not evidence) and the refinement. The result has the
    /// shape of [`Self::localise`]'s; its candidates are empty.
    pub fn localise_at(&mut self, image: &RgbImage, camera: &Camera, pose: &Pose) -> Result<HgvlResult, FrameError> {
        Self::check_pose(pose)?;
        let query = self.guided_query(image, camera)?;
        self.localise_guided(&query, pose)
    }

    /// The frame's ALIKED features at the working resolution, for one or more
    /// [`Self::localise_guided`] calls at different poses (the continuous loop tries the prior,
    /// then SCR's pose, on one extraction).
    pub fn guided_query(&mut self, image: &RgbImage, camera: &Camera) -> Result<GuidedQuery, FrameError> {
        let t = Instant::now();
        Self::check_frame(image, camera, None)?;
        // Tracking may run coarser than the fix (`max_width`): ALIKED's cost goes with the
        // pixel count. One resize either way.
        let max_width = Some(self.opts.guided.max_width).filter(|&w| w > 0);
        let (resized, camera, scale) = self.to_working_resolution(image, camera, max_width).map_err(|e| FrameError::Input(format!("resize: {e}")))?;
        let image = resized.as_ref().unwrap_or(image);
        // An engine failure past the input checks is the frame's flagged outcome, not an error.
        let features = self.aliked.extract(image).map_err(|e| NoPose::Engine(e.to_string()));
        Ok(GuidedQuery { features, camera, scale, features_ms: ms(t) })
    }

    /// [`Self::localise_at`] on features from [`Self::guided_query`]; its `features_ms` is the
    /// extraction's, so each try reports the whole cost of a single one.
    pub fn localise_guided(&mut self, query: &GuidedQuery, pose: &Pose) -> Result<HgvlResult, FrameError> {
        let t_all = Instant::now();
        Self::check_pose(pose)?;
        let times = StageTimes { features_ms: query.features_ms, ..Default::default() };
        let mut result = match &query.features {
            Err(reason) => HgvlResult::failed(reason.clone(), 0, query.scale, times),
            Ok(features) => match self.localise_at_checked(features, &query.camera, pose, query.scale, times) {
                Ok(r) => r,
                Err(e) => HgvlResult::failed(NoPose::Engine(e.to_string()), 0, query.scale, times),
            },
        };
        result.timings.total_ms = query.features_ms + ms(t_all);
        Ok(result)
    }

    /// [`Self::localise_guided`] at the frame's prior (tracking from the previous frame's
    /// pose): a pose further than `[hgvl.guided] max_shift_m` / `max_shift_deg` from the prior
    /// is rejected ([`Rejection::FarFromPrior`]).
    pub fn localise_tracked(&mut self, query: &GuidedQuery, prior: &Pose) -> Result<HgvlResult, FrameError> {
        let mut result = self.localise_guided(query, prior)?;
        if let HgvlOutcome::Found(e) = &result.outcome {
            let (apart_m, apart_deg) = apart(prior, &e.pose);
            let (max_m, max_deg) = (self.opts.guided.max_shift_m, self.opts.guided.max_shift_deg);
            if !(apart_m <= max_m && apart_deg <= max_deg) {
                result.outcome = HgvlOutcome::NoPose(NoPose::Rejected(Rejection::FarFromPrior { apart_m, apart_deg, max_m, max_deg }));
                result.confidence = 0.0;
                result.anchors.clear();
            }
        }
        Ok(result)
    }

    fn check_pose(pose: &Pose) -> Result<(), FrameError> {
        if !pose.translation.vector.iter().chain(pose.rotation.coords.iter()).all(|v| v.is_finite()) {
            return Err(FrameError::Input("pose prior is not finite".into()));
        }
        Ok(())
    }

    /// The input checks of every frame (the camera, the image, a finite pose).
    fn check_frame(image: &RgbImage, camera: &Camera, prior: Option<&Pose>) -> Result<(), FrameError> {
        camera.validate().map_err(|e| FrameError::Input(format!("camera: {e}")))?;
        if image.width != camera.width as usize || image.height != camera.height as usize {
            return Err(FrameError::Input(format!("image is {}x{}, the camera {}x{}", image.width, image.height, camera.width, camera.height)));
        }
        if image.width * image.height > MAX_QUERY_PIXELS {
            return Err(FrameError::Input(format!("image of {}x{} pixels exceeds {MAX_QUERY_PIXELS}", image.width, image.height)));
        }
        if image.data.len() != 3 * image.width * image.height || image.data.iter().any(|v| !v.is_finite()) {
            return Err(FrameError::Input("image data has the wrong length or non-finite values".into()));
        }
        prior.map_or(Ok(()), Self::check_pose)
    }

    fn localise_at_checked(&mut self, query: &Features, camera: &Camera, pose: &Pose, scale: f64, mut times: StageTimes) -> Result<HgvlResult, HgvlError> {
        let nq = query.len();
        if nq < 8 {
            return Ok(HgvlResult::failed(NoPose::FewKeypoints { found: nq }, nq, scale, times));
        }
        let t = Instant::now();
        let search = self.opts.guided.search();
        let views = views_seeing(&self.map, pose, camera, &search);
        let mut grid = QueryGrid::default();
        grid.fill(&query.keypoints, camera, search.radius_px);
        let to_cam = CamFromWorld::from_pose(pose);
        let mut corr = Correspondences { tracks: vec![Vec::new(); nq], ..Default::default() };
        for &view in &views {
            let kps = self.map.keypoints(view)?;
            for GuidedMatch { query: q, reference, point } in guided_matches(&self.map, view, query, &grid, &to_cam, camera, &search)? {
                let [x, y] = query.keypoints[q];
                corr.points2d.push(Vector2::new(x as f64, y as f64));
                corr.points3d.push(point);
                corr.sources.push(Some(view));
                let k = &kps[reference];
                corr.tracks[q].push(TrackObservation { view, pixel: Vector2::new(k.x as f64, k.y as f64), point: Some(point) });
            }
        }
        times.matching_ms = ms(t);
        let t = Instant::now();
        let solved = self.solve(&corr.points2d, &corr.points3d, camera, SolveUse::Publish);
        times.pnp_ms = ms(t);
        let correspondences = corr.points2d.len();
        let no_pose = |reason| HgvlOutcome::NoPose(NoPose::Pnp { reason, correspondences, candidates: views.len() });
        let mut render_inliers = 0;
        let (outcome, inliers, quality) = match solved {
            Ok(PoseOutcome::Found(e)) => {
                render_inliers = self.render_inliers(&corr.sources);
                let (outcome, quality) = self.accept(e, &corr, camera, None, None, &mut times)?;
                (outcome, e.num_inliers, Some(quality))
            }
            Ok(PoseOutcome::NoPose { reason, .. }) => (no_pose(PnpFailure::Solver(reason)), 0, None),
            Err(e) => (no_pose(PnpFailure::Input(e)), 0, None),
        };
        let (outcome, refinement) = self.refine_accepted(outcome, query, camera, &corr, &mut times)?;
        let confidence = self.confidence_of(&outcome, quality.as_ref());
        let anchors = anchors_of(&outcome, &query.keypoints, &corr.tracks, camera);
        Ok(HgvlResult {
            outcome,
            inliers,
            correspondences,
            render_inliers,
            quality,
            confidence,
            query_keypoints: nq,
            query_sparse_fallback: query.sparse_fallback,
            query_scale: scale,
            candidates: Vec::new(),
            matched_candidates: views.len(),
            stopped_early: false,
            second_place: None,
            prior_ignored: false,
            coarse: Vec::new(),
            refinement,
            timings: times,
            anchors,
        })
    }

    /// The frame at the map's working resolution: frames wider than the reference views by
    /// more than 25 % are shrunk to the views' width (aspect kept), and any frame to
    /// `max_width` when given and narrower; the camera is scaled with it.
    fn to_working_resolution(&self, image: &RgbImage, camera: &Camera, max_width: Option<usize>) -> plumb_features::Result<(Option<RgbImage>, Camera, f64)> {
        let map_width = self.map.camera().width as usize;
        let working = if image.width * 4 <= map_width * 5 { image.width } else { map_width };
        let width = max_width.map_or(working, |w| working.min(w));
        if width >= image.width {
            return Ok((None, *camera, 1.0));
        }
        let scale = width as f64 / image.width as f64;
        let height = ((image.height as f64 * scale).round() as usize).max(1);
        let small = image.resized(width, height)?;
        Ok((Some(small), camera.resized(width as u32, height as u32), scale))
    }

    fn localise_checked(&mut self, image: &RgbImage, camera: &Camera, prior: Option<&Pose>, scale: f64) -> Result<HgvlResult, HgvlError> {
        let mut times = StageTimes::default();
        let t = Instant::now();
        let query = self.aliked.extract(image)?;
        times.features_ms = ms(t);
        let nq = query.len();
        if nq < 8 {
            return Ok(HgvlResult::failed(NoPose::FewKeypoints { found: nq }, nq, scale, times));
        }

        let t = Instant::now();
        let global = self.map.vlad().describe(&query.descriptors).map_err(|e| HgvlError::Internal(format!("global descriptor: {e}")))?;
        let retrieved = retrieve(&self.map, &global, prior.map(|p| (p, camera)), &self.opts.retrieval)?;
        times.retrieval_ms = ms(t);

        let t = Instant::now();
        let mut reports: Vec<CandidateReport> = retrieved.candidates.iter().map(|c| self.report(c)).collect::<Result<_, _>>()?;
        let need_nn = self.opts.rerank.enabled || self.opts.matcher == MatcherKind::Nn;
        let mut nn: Vec<Option<Matches>> = vec![None; reports.len()];
        // Decoded once here and kept for LightGlue, which runs on some of the same candidates.
        let mut decoded: Vec<Option<Vec<f32>>> = vec![None; reports.len()];
        if need_nn {
            // Candidates are independent, and with tens of them the re-rank is a real share of
            // the fix: they are decoded and matched in parallel (results in candidate order).
            let (map, nn_opts) = (&self.map, &self.opts.nn);
            let looked: Vec<(Vec<f32>, Matches)> = retrieved
                .candidates
                .par_iter()
                .map(|c| -> Result<_, HgvlError> {
                    let d = map.local_descriptors(c.view)?;
                    let m = match_nn(&query.descriptors, &d, query.dim, nn_opts)?;
                    Ok((d, m))
                })
                .collect::<Result<_, _>>()?;
            for (i, (d, m)) in looked.into_iter().enumerate() {
                reports[i].nn_matches = Some(m.matches.len());
                nn[i] = Some(m);
                decoded[i] = Some(d);
            }
        }
        let (order, rest, second_place) = if self.opts.rerank.enabled {
            let nn_counts: Vec<usize> = reports.iter().map(|r| r.nn_matches.unwrap_or(0)).collect();
            let view = |i: usize| retrieved.candidates[i].view;
            let overlap = self.opts.rerank.place_overlap;
            with_second_place(rerank(&nn_counts, &self.opts.rerank), &nn_counts, &self.opts.rerank, |a, b| same_place(&self.map, view(a), view(b), overlap))
        } else {
            ((0..reports.len()).collect(), Vec::new(), None)
        };
        times.rerank_ms = if self.opts.rerank.enabled { ms(t) } else { 0.0 };

        let mut corr = Correspondences { tracks: vec![Vec::new(); nq], ..Default::default() };
        // The candidates LightGlue will not see still add their mutual-NN matches: few but
        // precise, and free (computed for the re-rank).
        for &i in &rest {
            if let Some(m) = nn[i].as_ref() {
                self.add_matches(&query, retrieved.candidates[i].view, m, &mut corr)?;
            }
        }
        let mut outcome: Option<PoseOutcomeOrInput> = None;
        let mut matched = 0;
        let mut stopped_early = false;
        let min_candidates = match self.opts.model {
            ModelKind::Points => self.opts.early_stop.min_candidates.max(1),
            ModelKind::Triangulate | ModelKind::Hybrid => self.opts.early_stop.min_candidates.max(2),
        }
        .max(if second_place.is_some() { 2 } else { 0 });
        // Only LightGlue is capped (the nearest-neighbour matcher sees every keypoint, uncopied).
        let cap = if self.lightglue.is_empty() { usize::MAX } else { self.opts.lightglue.max_keypoints };
        let query_strongest = Strongest::of(&query.keypoints, &query.scores, &query.descriptors, query.dim, cap);
        let query_input =
            MatchInput { keypoints: &query_strongest.keypoints, descriptors: &query_strongest.descriptors, width: query.width, height: query.height };
        // Candidates are matched `parallel_pairs` at a time; those after an early stop within a
        // wave are dropped unused, so the outcome is the one-at-a-time outcome.
        let wave_len = self.lightglue.len().max(1);
        let mut step = 0;
        'waves: for wave in order.chunks(wave_len) {
            let t = Instant::now();
            let wave_matches: Vec<Matches> = if self.lightglue.is_empty() {
                // need_nn holds whenever there is no LightGlue, so every candidate has its matches.
                wave.iter().map(|&i| nn[i].take().ok_or_else(|| HgvlError::Internal("nearest-neighbour matches missing".into()))).collect::<Result<_, _>>()?
            } else {
                let references = wave
                    .iter()
                    .map(|&i| {
                        let descriptors = match decoded[i].take() {
                            Some(d) => d,
                            None => self.map.local_descriptors(retrieved.candidates[i].view)?,
                        };
                        Ok(ReferenceSide { keypoints: self.map.keypoints(retrieved.candidates[i].view)?, descriptors })
                    })
                    .collect::<Result<Vec<_>, HgvlError>>()?;
                let cam = self.map.camera();
                match_wave(&mut self.lightglue, &query_input, &query_strongest, &references, (cam.width as usize, cam.height as usize), query.dim, cap)?
            };
            times.matching_ms += ms(t);
            for (&i, matches) in wave.iter().zip(wave_matches) {
                let view = retrieved.candidates[i].view;
                if !self.lightglue.is_empty() {
                    reports[i].lightglue_layers = Some(matches.layers_run);
                }
                reports[i].matches = Some(matches.matches.len());
                matched += 1;

                let t = Instant::now();
                self.add_matches(&query, view, &matches, &mut corr)?;
                times.model_ms += ms(t);
                step += 1;
                let last = step == order.len();
                let may_stop = self.opts.early_stop.enabled && step >= min_candidates;
                if last || may_stop {
                    let t = Instant::now();
                    let model = model_from_tracks(&self.map, &query.keypoints, &corr.tracks, self.opts.model, &self.opts.triangulation);
                    corr.points2d = model.points2d;
                    corr.points3d = model.points3d;
                    corr.sources = model.sources;
                    times.model_ms += ms(t);
                    let t = Instant::now();
                    // A solve before the last matters only if it ends the matching.
                    let use_of = if last { SolveUse::Publish } else { SolveUse::EarlyStop };
                    let o = self.solve(&corr.points2d, &corr.points3d, camera, use_of);
                    times.pnp_ms += ms(t);
                    let good = matches!(&o, Ok(PoseOutcome::Found(e)) if e.num_inliers >= self.opts.early_stop.min_inliers);
                    outcome = Some(o);
                    if good && may_stop && !last {
                        stopped_early = true;
                        break 'waves;
                    }
                }
            }
        }
        let correspondences = corr.points2d.len();
        let no_pose = |reason| HgvlOutcome::NoPose(NoPose::Pnp { reason, correspondences, candidates: matched });
        let mut render_inliers = 0;
        let (outcome, inliers, quality) = match outcome {
            Some(Ok(PoseOutcome::Found(e))) => {
                // Before `accept`: the rival search reuses a solver, not this one's inlier flags.
                render_inliers = self.render_inliers(&corr.sources);
                let (outcome, mut quality) = self.accept(e, &corr, camera, prior, Some(image), &mut times)?;
                (self.refuse_weak(outcome, &mut quality, image, camera, &mut times)?, e.num_inliers, Some(quality))
            }
            Some(Ok(PoseOutcome::NoPose { reason, .. })) => (no_pose(PnpFailure::Solver(reason)), 0, None),
            // Too few or degenerate correspondences: a property of this frame, not an error.
            Some(Err(e)) => (no_pose(PnpFailure::Input(e)), 0, None),
            None => (HgvlOutcome::NoPose(NoPose::NoCandidates), 0, None),
        };
        let (outcome, refinement) = self.refine_accepted(outcome, &query, camera, &corr, &mut times)?;
        let confidence = self.confidence_of(&outcome, quality.as_ref());
        let anchors = anchors_of(&outcome, &query.keypoints, &corr.tracks, camera);
        Ok(HgvlResult {
            outcome,
            inliers,
            correspondences,
            render_inliers,
            quality,
            confidence,
            query_keypoints: nq,
            query_sparse_fallback: query.sparse_fallback,
            query_scale: scale,
            candidates: reports,
            matched_candidates: matched,
            stopped_early,
            second_place: second_place.map(|i| retrieved.candidates[i].view),
            prior_ignored: retrieved.prior_ignored,
            coarse: Vec::new(),
            refinement,
            timings: times,
            anchors,
        })
    }

    /// An accepted pose refined against the views that see it (`[hgvl.refine]`); any other
    /// outcome as it is. Call right after [`Self::accept`]: the solver's inlier flags must
    /// still be the winner's (`accept` solves rivals on its own solver).
    fn refine_accepted(
        &mut self,
        outcome: HgvlOutcome,
        query: &Features,
        camera: &Camera,
        corr: &Correspondences,
        times: &mut StageTimes,
    ) -> Result<(HgvlOutcome, Option<RefinementReport>), HgvlError> {
        match outcome {
            HgvlOutcome::Found(e) if self.opts.refine.enabled => {
                let t = Instant::now();
                let evidence = Evidence {
                    estimate: &e,
                    points2d: &corr.points2d,
                    points3d: &corr.points3d,
                    inliers: self.solver.inlier_mask(),
                    sources: &corr.sources,
                    tracks: &corr.tracks,
                };
                let (refined, mut report) = self.refiner.refine(&self.map, query, camera, &evidence, &self.opts.pnp, &self.opts.refine)?;
                report.ms = ms(t);
                times.refine_ms = report.ms;
                Ok((HgvlOutcome::Found(Box::new(refined)), Some(report)))
            }
            other => Ok((other, None)),
        }
    }

    /// The published confidence: P(within 1.5° / 5 cm) of a found pose from its quality.
    fn confidence_of(&self, outcome: &HgvlOutcome, quality: Option<&FixQuality>) -> f64 {
        match (outcome, quality) {
            (HgvlOutcome::Found(_), Some(q)) => self.opts.confidence.probability(q),
            _ => 0.0,
        }
    }

    /// The quality of the winner `e` (solved last, from `corr`), and whether it is published:
    /// below the acceptance line the outcome is no pose with the failed test as the reason.
    /// With the frame's `image`, a strong enough rival is weighed by the appearance check.
    /// Its time counts as PnP's in `times`, the renders' as the appearance check's.
    fn accept(
        &mut self,
        e: PoseEstimate,
        corr: &Correspondences,
        camera: &Camera,
        prior: Option<&Pose>,
        image: Option<&RgbImage>,
        times: &mut StageTimes,
    ) -> Result<(HgvlOutcome, FixQuality), HgvlError> {
        let t_accept = Instant::now();
        let acceptance = &self.opts.acceptance;
        let solved =
            Solved { estimate: &e, points2d: &corr.points2d, points3d: &corr.points3d, inliers: self.solver.inlier_mask(), sources: &corr.sources, camera };
        // A prior the retrieval ignores is no evidence for the pose either.
        let prior = prior.filter(|_| self.opts.retrieval.prior_mode != PriorMode::Ignore);
        let mut q = assess(&solved, prior, &self.opts.pnp, acceptance, &mut self.rival_solver);
        times.pnp_ms += ms(t_accept);
        // The renders weigh a pose the other tests would publish, or one only its rival refuses
        // when renders can settle that: a frame refused otherwise (often one of up to three
        // coarser tries) or a rival the prior settles gains nothing from them. With the rule
        // off (calibration runs) every rival is rendered and recorded.
        let worth_rendering = !acceptance.enabled
            || (!q.settled_by_prior()
                && match judge(&q, acceptance) {
                    Ok(()) => true,
                    Err(Rejection::Ambiguous { .. }) => acceptance.appearance.may_settle(),
                    Err(_) => false,
                });
        let strong_rival = q.rival.as_ref().filter(|r| r.inliers >= acceptance.appearance.min_rival_inliers);
        if let (Some(image), Some(rival)) = (image.filter(|_| worth_rendering), strong_rival) {
            let t = Instant::now();
            q.appearance = self.appearance_of(image, camera, &e.pose, Some(&rival.pose))?;
            times.appearance_ms += ms(t);
        }
        let outcome = match judge(&q, &self.opts.acceptance) {
            Err(r) if self.opts.acceptance.enabled => HgvlOutcome::NoPose(NoPose::Rejected(r)),
            _ => HgvlOutcome::Found(Box::new(e)),
        };
        Ok((outcome, q))
    }

    /// A found fix of few inliers refused below `[hgvl.acceptance.weak]`'s confidence floor
    /// unless the query's prior agrees with it or the map rendered at it vouches for it; any
    /// other outcome as it is. Renders the winner (and its rival) when `accept` did not, and
    /// records them in `q`.
    fn refuse_weak(
        &self,
        outcome: HgvlOutcome,
        q: &mut FixQuality,
        image: &RgbImage,
        camera: &Camera,
        times: &mut StageTimes,
    ) -> Result<HgvlOutcome, HgvlError> {
        let HgvlOutcome::Found(e) = &outcome else { return Ok(outcome) };
        let (acceptance, weak) = (&self.opts.acceptance, &self.opts.acceptance.weak);
        let corroborated = q.prior.is_some_and(|p| p.winner_agrees);
        let confidence = self.opts.confidence.probability(q);
        let refused = acceptance.enabled && !corroborated && weak.refuses(q.inliers, q.rival.is_some(), confidence);
        // Calibration runs (the rule off, or `record_renders`: tools/hgvl_weak_fix_sweep.py)
        // record every weak fix's render, as every rival's is; a robot renders only to decide.
        let calibrating = (!acceptance.enabled || weak.record_renders) && q.inliers < weak.below_inliers;
        if (refused || calibrating) && weak.may_vouch() && q.appearance.is_none() {
            let t = Instant::now();
            q.appearance = self.appearance_of(image, camera, &e.pose, q.rival.as_ref().map(|r| &r.pose))?;
            times.appearance_ms += ms(t);
        }
        if !refused {
            return Ok(outcome);
        }
        if weak.vouched_by(q.appearance.as_ref()) {
            q.vouched_by_render = true;
            return Ok(outcome);
        }
        Ok(HgvlOutcome::NoPose(NoPose::Rejected(Rejection::Unconfident {
            inliers: q.inliers,
            confidence,
            required: weak.min_confidence,
            below: weak.below_inliers,
            render_ncc: q.appearance.and_then(|a| a.winner_ncc),
            rival_render_ncc: q.appearance.and_then(|a| a.rival_ncc),
        })))
    }

    /// The map rendered at the winner's pose, and at the rival's when given, compared with
    /// the frame ([`crate::appearance`]); None when the check is off or the map holds no
    /// Gaussians.
    fn appearance_of(&self, image: &RgbImage, camera: &Camera, winner: &Pose, rival: Option<&Pose>) -> Result<Option<AppearanceCheck>, HgvlError> {
        let o = &self.opts.acceptance.appearance;
        if !o.enabled {
            return Ok(None);
        }
        let Some(gaussians) = self.map.gaussians()? else { return Ok(None) };
        let t = Instant::now();
        let frame = AppearanceFrame::new(image, camera, o.width);
        let (winner_ncc, rival_ncc) = match &frame {
            Some(f) => (f.resemblance(gaussians, winner, o), rival.and_then(|r| f.resemblance(gaussians, r, o))),
            None => (None, None),
        };
        Ok(Some(AppearanceCheck { winner_ncc, rival_ncc, ms: ms(t) }))
    }

    /// Inliers of the last solve whose lifted point is a render's keypoint.
    fn render_inliers(&self, sources: &[Option<usize>]) -> usize {
        let is_render = |v: usize| self.map.view(v).is_ok_and(|r| r.kind == view_kind::RENDER);
        sources.iter().zip(self.solver.inlier_mask()).filter(|(s, inlier)| **inlier && s.is_some_and(is_render)).count()
    }

    fn report(&self, c: &Candidate) -> Result<CandidateReport, HgvlError> {
        let view = self.map.view(c.view)?;
        Ok(CandidateReport {
            view: c.view,
            name: view.name_str().to_string(),
            render: view.kind == view_kind::RENDER,
            global_score: c.global_score,
            overlap: c.overlap,
            nn_matches: None,
            matches: None,
            lightglue_layers: None,
        })
    }

    /// Records each match on its query keypoint's track.
    fn add_matches(&self, query: &Features, view: usize, matches: &Matches, corr: &mut Correspondences) -> Result<(), HgvlError> {
        let kps = self.map.keypoints(view)?;
        for &[qi, ri] in &matches.matches {
            let (Some(_), Some(k)) = (query.keypoints.get(qi), kps.get(ri)) else {
                return Err(HgvlError::Internal(format!("matcher returned an index outside view {view}'s keypoints")));
            };
            let p = Vector3::new(k.point[0] as f64, k.point[1] as f64, k.point[2] as f64);
            let point = p.iter().all(|v| v.is_finite()).then_some(p);
            corr.tracks[qi].push(TrackObservation { view, pixel: Vector2::new(k.x as f64, k.y as f64), point });
        }
        Ok(())
    }

    fn solve(&mut self, p2: &[Vector2<f64>], p3: &[Vector3<f64>], camera: &Camera, use_of: SolveUse) -> PoseOutcomeOrInput {
        let budget = &self.opts.ransac_budget;
        if !budget.enabled {
            return self.solver.solve(p2, p3, camera, &self.opts.pnp);
        }
        let n = p2.len();
        let mut floor = self.opts.pnp.min_inliers.max(self.opts.acceptance.min_publishable_inliers(n));
        if use_of == SolveUse::EarlyStop {
            floor = floor.max(self.opts.early_stop.min_inliers);
        }
        let useful = (floor as f64 * budget.floor_share).ceil() as usize;
        self.solver.solve(p2, p3, camera, &self.opts.pnp.budgeted(useful, n))
    }
}

/// What a PnP solve's pose is for, which sets how long RANSAC samples
/// ([`crate::options::RansacBudgetOptions`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SolveUse {
    /// It may be published.
    Publish,
    /// It only decides whether matching stops early: below the stop's inlier count it is
    /// replaced by the next candidate's solve.
    EarlyStop,
}

/// A 2D-3D set for the solver.
#[derive(Debug, Default)]
pub struct PnpModel {
    pub points2d: Vec<Vector2<f64>>,
    pub points3d: Vec<Vector3<f64>>,
    /// Per correspondence: the view its lifted point comes from (None: triangulated).
    pub sources: Vec<Option<usize>>,
}

/// The 2D-3D set of `mode` from the tracks:
/// - points: every matched reference keypoint's lifted 3D point;
/// - triangulate: a point triangulated from the track's views (two or more distinct views)
///   with their known poses, no depth used; tracks that do not triangulate are dropped;
/// - hybrid: the triangulated point where the track triangulates, else its lifted points.
pub fn model_from_tracks(
    map: &ReferenceMap,
    query_keypoints: &[[f32; 2]],
    tracks: &[Vec<TrackObservation>],
    mode: ModelKind,
    opts: &plumb_geometry::triangulation::TriangulationOptions,
) -> PnpModel {
    let mut m = PnpModel::default();
    let mut obs: Vec<(usize, Observation)> = Vec::new();
    for (qi, track) in tracks.iter().enumerate() {
        if track.is_empty() {
            continue;
        }
        let q = Vector2::new(query_keypoints[qi][0] as f64, query_keypoints[qi][1] as f64);
        if mode != ModelKind::Points {
            obs.clear();
            for o in track {
                // One observation per view: a keypoint matched twice in one view is ambiguous.
                if !obs.iter().any(|(v, _)| *v == o.view) {
                    obs.push((o.view, Observation { pose: *map.pose(o.view), camera: *map.camera(), pixel: o.pixel }));
                }
            }
            if obs.len() >= 2 {
                let views: Vec<Observation> = obs.iter().map(|o| o.1).collect();
                if let Ok(t) = triangulate(&views, opts) {
                    m.points2d.push(q);
                    m.points3d.push(t.point);
                    m.sources.push(None);
                    continue;
                }
            }
            if mode == ModelKind::Triangulate {
                continue;
            }
        }
        for o in track {
            if let Some(p) = o.point {
                m.points2d.push(q);
                m.points3d.push(p);
                m.sources.push(Some(o.view));
            }
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_serialised_result_reads_back_as_render_use() {
        let mut r = HgvlResult::failed(NoPose::NoCandidates, 120, 1.0, StageTimes::default());
        r.inliers = 64;
        r.render_inliers = 12;
        let candidate = |view, render, matches| CandidateReport {
            view,
            name: format!("v{view}"),
            global_score: 0.5,
            overlap: None,
            nn_matches: Some(10),
            matches,
            lightglue_layers: None,
            render,
        };
        r.candidates = vec![candidate(3, false, Some(80)), candidate(7, true, None)];
        let back: RenderUse = serde_json::from_value(serde_json::to_value(&r).unwrap()).unwrap();
        let want = RenderUse {
            inliers: 64,
            render_inliers: 12,
            candidates: vec![CandidateUse { render: false, matches: Some(80) }, CandidateUse { render: true, matches: None }],
        };
        assert_eq!(back, want);
    }

    #[test]
    fn lightglue_sees_the_strongest_keypoints_in_their_order_and_matches_map_back() {
        let keypoints: Vec<[f32; 2]> = (0..5).map(|i| [i as f32, 10.0 * i as f32]).collect();
        let scores = [0.3, 0.9, 0.1, 0.9, 0.5];
        let descriptors: Vec<f32> = (0..10).map(|v| v as f32).collect(); // dim 2
        let all = Strongest::of(&keypoints, &scores, &descriptors, 2, 5);
        assert!(matches!(all.keypoints, Cow::Borrowed(_)), "under the cap nothing is copied");
        assert_eq!(all.original(4), 4);
        // The three best (a tie at 0.9 kept whole), in their original order.
        let best = Strongest::of(&keypoints, &scores, &descriptors, 2, 3);
        assert_eq!(best.keypoints.as_ref(), &[[1.0, 10.0], [3.0, 30.0], [4.0, 40.0]]);
        assert_eq!(best.descriptors.as_ref(), &[2.0, 3.0, 6.0, 7.0, 8.0, 9.0]);
        assert_eq!((0..3).map(|k| best.original(k)).collect::<Vec<_>>(), vec![1, 3, 4]);
    }

    #[test]
    fn the_rerank_keeps_the_best_for_lightglue_and_caps_the_rest() {
        use crate::options::RerankOptions;
        let opts = RerankOptions { keep: 2, min_matches: 8, max_rest: 2, ..Default::default() };
        // Global order 0..6; mutual-NN counts decide.
        let counts = [10, 40, 3, 25, 9, 30, 12];
        let (kept, rest) = rerank(&counts, &opts);
        assert_eq!(kept, vec![1, 5], "the two best counts, best first");
        assert_eq!(rest, vec![3, 6], "the next two by count (25, 12), in global order; 10 and 9 are over the cap");
        // No cap that bites: every other candidate with enough matches, as before the cap.
        let (_, rest) = rerank(&counts, &RerankOptions { max_rest: 100, ..opts });
        assert_eq!(rest, vec![0, 3, 4, 6]);
        // The best is always tried, however few its matches; the rest never below min_matches.
        let (kept, rest) = rerank(&[2, 1, 0], &opts);
        assert_eq!((kept, rest), (vec![0], vec![]));
        let (_, rest) = rerank(&counts, &RerankOptions { nn_matches_of_the_rest: false, ..opts });
        assert!(rest.is_empty());
    }

    #[test]
    fn a_second_place_with_half_the_matches_is_matched_second_and_waited_for() {
        use crate::options::RerankOptions;
        let opts = RerankOptions { keep: 3, min_matches: 8, max_rest: 2, second_place_min_matches: 20, ..Default::default() };
        // Candidates 0-3 show place A (a look-alike aisle), 4-5 place B (the true place), with
        // fewer mutual-NN matches: without the rule LightGlue sees only place A.
        let counts = [91, 87, 83, 77, 53, 45];
        let place = |i: usize| if i < 4 { 'A' } else { 'B' };
        let same = |a: usize, b: usize| place(a) == place(b);
        let plain = rerank(&counts, &opts);
        assert_eq!(plain, (vec![0, 1, 2], vec![3, 4]));
        let (kept, rest, second) = with_second_place(plain.clone(), &counts, &opts, same);
        assert_eq!(second, Some(4), "place B's best");
        assert_eq!(kept, vec![0, 4, 1], "matched second; place A's third candidate gives up its slot...");
        assert_eq!(rest, vec![2, 3], "...and adds its mutual-NN matches instead");
        // Below the share, or off: the re-rank as it was.
        let weak = [91, 87, 83, 77, 40, 30];
        assert_eq!(with_second_place(rerank(&weak, &opts), &weak, &opts, same), (vec![0, 1, 2], vec![3, 4], None));
        let off = RerankOptions { second_place_share: 0.0, ..opts };
        assert_eq!(with_second_place(plain.clone(), &counts, &off, same), (plain.0.clone(), plain.1.clone(), None));
        // One place only: nothing changes.
        assert_eq!(with_second_place(plain.clone(), &counts, &opts, |_, _| true), (plain.0, plain.1, None));
        // Thin evidence: half of the top's 16 matches is not enough.
        let thin = [16, 15, 14, 13, 12, 9];
        assert_eq!(with_second_place(rerank(&thin, &opts), &thin, &opts, same).2, None);
        // A second place already kept third is moved up, so the early stop cannot skip it.
        let mixed = [91, 87, 60, 77, 10, 9];
        let mixed_place = |i: usize| i == 2;
        let (kept, _, second) = with_second_place(rerank(&mixed, &opts), &mixed, &opts, |a, b| mixed_place(a) == mixed_place(b));
        assert_eq!((kept, second), (vec![0, 2, 1], Some(2)));
        // The rest stays within its cap: the displaced candidate replaces the weakest of them.
        let full = RerankOptions { max_rest: 1, ..opts };
        let (kept, rest, _) = with_second_place(rerank(&counts, &full), &counts, &full, same);
        assert_eq!((kept, rest), (vec![0, 4, 1], vec![2]));
    }
}
