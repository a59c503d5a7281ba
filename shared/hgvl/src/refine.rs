//! Centimetres after the fix: guided matching at the accepted estimate ("search by projection").
//!
//! LightGlue sees one to four retrieved candidates, and the early stop often ends after the
//! first, so an accepted pose rests on the 3D points of few views. At the estimate, the views
//! that see what the query sees are known from their poses: their keypoints' 3D points project
//! into the query, each is compared by descriptor with the query keypoints within a few pixels
//! of where it lands, and the mutual best pairs join the correspondences. The pose is solved
//! again on the union. The new evidence is only used near the estimate: a refined pose further
//! from it than `max_shift_*` is not taken, and the frame keeps the estimate (reported).

use nalgebra::{Matrix3, Vector2, Vector3};
use plumb_features::Features;
use plumb_geometry::camera::MIN_DEPTH;
use plumb_geometry::metrics::pose_errors;
use plumb_geometry::refine::{LmOptions, LossKind, PnpData, PointUncertainty, RobustLoss, refine_absolute_pose_weighted};
use plumb_geometry::{AbsolutePoseOptions, AbsolutePoseSolver, CamFromWorld, Camera, OptionError, Pose, PoseEstimate, PoseOutcome};
use serde::{Deserialize, Serialize};

use crate::error::HgvlError;
use crate::localise::TrackObservation;
use crate::map::ReferenceMap;
use crate::retrieve::{frustum_overlap, probe_points};

/// Keyframe inliers the refinement needs to leave the renders' out (`render_points = false`).
pub const MIN_KEYFRAME_POINTS: usize = 20;

/// The fix's inliers (indices) the refinement starts from: all of them, or with
/// `render_points` off those not lifted from a render, while [`MIN_KEYFRAME_POINTS`] remain.
fn inliers_refined_on(inliers: &[bool], from_render: impl Fn(usize) -> bool, render_points: bool) -> Vec<usize> {
    let all: Vec<usize> = inliers.iter().enumerate().filter(|(_, m)| **m).map(|(i, _)| i).collect();
    if render_points {
        return all;
    }
    let keyframes: Vec<usize> = all.iter().copied().filter(|&i| !from_render(i)).collect();
    if keyframes.len() >= MIN_KEYFRAME_POINTS { keyframes } else { all }
}

/// `[hgvl.refine]`: guided matching at the accepted estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineOptions {
    pub enabled: bool,
    /// Keyframes searched: the ones whose frustum overlaps the estimate's most (0: no guided
    /// matching, only the weighted solve on the fix's own inliers).
    pub views: usize,
    /// Renders searched besides them, the same way. Apart from the keyframes because a render
    /// at the estimate overlaps it as much as a keyframe does but holds fewer, less precise
    /// points: in one list renders took the keyframes' places.
    pub render_views: usize,
    /// The fix's inliers lifted from renders join the refinement (false: only the keyframes'
    /// inliers and guided matches, while at least [`MIN_KEYFRAME_POINTS`] keyframe inliers
    /// remain). A render's keypoints come from a rendered image and its points from rendered
    /// depth: good enough to find the place, less precise than a keyframe's.
    pub render_points: bool,
    /// Keyframes and renders in one list of `views` (guided localisation at a given pose,
    /// [`GuidedOptions::search`], whose search was measured that way).
    #[serde(skip)]
    pub one_list: bool,
    /// Overlap (share of the estimate's probe points a view sees) a searched view needs.
    pub min_overlap: f32,
    /// A query keypoint is compared with a projected reference point within this radius
    /// (pixels at the working resolution).
    pub radius_px: f64,
    /// Descriptor dot product (unit rows: 1 = identical) a guided match needs.
    pub min_similarity: f32,
    /// Lowe's ratio inside the search radius: the best query keypoint's descriptor distance
    /// over the second best's must be at most this (1: no test). Repeated texture (stripes,
    /// grids) offers a neighbour one period away, which would pull a tracked pose along.
    pub max_distance_ratio: f32,
    /// Match and solve again at the refined pose this many times in all (1 or 2).
    pub rounds: usize,
    /// The refined pose replaces the estimate only within these bounds of it.
    pub max_shift_deg: f64,
    pub max_shift_m: f64,
    /// Depth noise of the reference points at 1 m from the view they were lifted from; at z it
    /// is this times z² (a structured-light or time-of-flight sensor). The last solve weighs
    /// each point by how far this error along its view's ray moves it in the query. 0: off.
    pub depth_sigma_at_1m: f64,
    /// Noise of a query keypoint, pixels (the weighting's other half).
    pub pixel_sigma_px: f64,
    /// A detector finds a surface point at a slightly different place when it is seen from
    /// another direction. The last solve counts a reference keypoint this many pixels less
    /// precise per degree between the reference view's ray to its point and the query's, as an
    /// error across the reference ray (0: off).
    pub view_angle_px_per_deg: f64,
    /// A render's keypoint is found in a rendered image, whose edges and texture the Gaussians
    /// reproduce only roughly: the last solve counts a point lifted from a render this many
    /// pixels (of the render, at its depth) less precise across its ray than a keyframe's
    /// (0: as precise). Renders still place the fix; the keyframes' points give its centimetres.
    pub render_pixel_sigma_px: f64,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            enabled: true,
            views: 6,
            render_views: 0,
            render_points: true,
            one_list: false,
            min_overlap: 0.3,
            radius_px: 6.0,
            min_similarity: 0.7,
            max_distance_ratio: 1.0,
            rounds: 1,
            max_shift_deg: 1.0,
            max_shift_m: 0.1,
            depth_sigma_at_1m: 0.0015,
            pixel_sigma_px: 1.0,
            view_angle_px_per_deg: 0.0,
            render_pixel_sigma_px: 0.0,
        }
    }
}

impl RefineOptions {
    pub fn validate(&self) -> Result<(), OptionError> {
        use plumb_geometry::options::{count, in_range};
        count("views", self.views, 0, 256)?;
        count("render_views", self.render_views, 0, 256)?;
        in_range("min_overlap", self.min_overlap, 0.0, 1.0)?;
        in_range("radius_px", self.radius_px, 0.5, 64.0)?;
        in_range("min_similarity", self.min_similarity, -1.0, 1.0)?;
        in_range("max_distance_ratio", self.max_distance_ratio, 0.1, 1.0)?;
        count("rounds", self.rounds, 1, 4)?;
        in_range("max_shift_deg", self.max_shift_deg, 0.0, 180.0)?;
        in_range("max_shift_m", self.max_shift_m, 0.0, 1000.0)?;
        in_range("depth_sigma_at_1m", self.depth_sigma_at_1m, 0.0, 1.0)?;
        in_range("pixel_sigma_px", self.pixel_sigma_px, 0.01, 100.0)?;
        in_range("view_angle_px_per_deg", self.view_angle_px_per_deg, 0.0, 10.0)?;
        in_range("render_pixel_sigma_px", self.render_pixel_sigma_px, 0.0, 100.0)
    }
}

/// `[hgvl.guided]`: localisation at a pose from elsewhere ([`crate::Hgvl::localise_at`]; the
/// SCR pose of the continuous loop): ALIKED on the frame, guided matching against the views
/// that see the pose, PnP and the fix's acceptance; no retrieval, no LightGlue. The pose may be
/// decimetres and degrees off, so the search radius is wide; the acceptance decides.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GuidedOptions {
    /// Refine every SCR pose of the continuous loop this way (also one SCR found too weak to
    /// publish); its cost is ALIKED on every frame.
    pub refine_scr: bool,
    /// With `refine_scr`, on a frame with a prior (the last published pose): guided
    /// localisation at the prior first, and SCR only when that gives no pose. Consecutive
    /// frames move centimetres, so in a hall the prior is a far better seed than SCR's pose;
    /// SCR (and HGVL after `lost_frames_to_escalate`) finds the pose again after a gap.
    pub at_prior: bool,
    /// A pose found at the prior further than this from it is rejected: consecutive frames
    /// are centimetres and a few degrees apart, so such a jump is a mismatch, not motion.
    pub max_shift_m: f64,
    pub max_shift_deg: f64,
    /// Reference views searched, the largest frustum overlap with the pose first.
    pub views: usize,
    pub min_overlap: f32,
    /// A query keypoint is compared with a projected reference point within this radius
    /// (working-resolution pixels): 0.4 m and 4 degrees off at 3 m move a point ~50 px.
    pub radius_px: f64,
    /// Descriptor dot product a guided match needs.
    pub min_similarity: f32,
    /// Lowe's ratio inside the radius (as `[hgvl.refine] max_distance_ratio`; 1: no test).
    pub max_distance_ratio: f32,
    /// ALIKED runs on the frame shrunk to this width when it is wider (0: the fix's working
    /// resolution); its time goes with the pixel count.
    pub max_width: usize,
}

impl Default for GuidedOptions {
    fn default() -> Self {
        Self {
            refine_scr: false,
            at_prior: true,
            max_shift_m: 0.5,
            max_shift_deg: 10.0,
            views: 16,
            min_overlap: 0.2,
            radius_px: 48.0,
            min_similarity: 0.5,
            max_distance_ratio: 0.9,
            max_width: 320,
        }
    }
}

impl GuidedOptions {
    pub fn validate(&self) -> Result<(), OptionError> {
        use plumb_geometry::options::{count, in_range};
        in_range("max_shift_m", self.max_shift_m, 0.0, 1000.0)?;
        in_range("max_shift_deg", self.max_shift_deg, 0.0, 180.0)?;
        count("views", self.views, 1, 256)?;
        in_range("min_overlap", self.min_overlap, 0.0, 1.0)?;
        in_range("radius_px", self.radius_px, 0.5, 256.0)?;
        in_range("min_similarity", self.min_similarity, -1.0, 1.0)?;
        in_range("max_distance_ratio", self.max_distance_ratio, 0.1, 1.0)?;
        if self.max_width != 0 {
            count("max_width", self.max_width, 64, 8192)?;
        }
        Ok(())
    }

    /// As refinement options (the search of `Refiner` with these views and radius).
    pub(crate) fn search(&self) -> RefineOptions {
        RefineOptions {
            views: self.views,
            one_list: true,
            min_overlap: self.min_overlap,
            radius_px: self.radius_px,
            min_similarity: self.min_similarity,
            max_distance_ratio: self.max_distance_ratio,
            ..Default::default()
        }
    }
}

/// What the refinement did to one frame (the replay's `details.refinement`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RefinementReport {
    /// Reference views searched.
    pub views: usize,
    /// Guided matches added (over every round, the last round's set).
    pub guided_matches: usize,
    /// Correspondences of the final solve, and its inliers.
    pub correspondences: usize,
    pub inliers: usize,
    /// How far the refined pose lies from the estimate.
    pub shift_deg: f64,
    pub shift_m: f64,
    /// The refined pose replaced the estimate.
    pub applied: bool,
    /// Why not, when it was not: "no solve", "shift".
    pub kept_estimate: Option<&'static str>,
    pub ms: f64,
}

/// The correspondences the fix was solved on: pixel, 3D point, and which query keypoint and
/// reference view each came from (so guided matches do not repeat a pair already there).
pub struct Evidence<'a> {
    /// The accepted pose, solved on these correspondences.
    pub estimate: &'a PoseEstimate,
    pub points2d: &'a [Vector2<f64>],
    pub points3d: &'a [Vector3<f64>],
    pub inliers: &'a [bool],
    /// Per correspondence, the view its 3D point was lifted from (None: triangulated).
    pub sources: &'a [Option<usize>],
    /// Per query keypoint, the reference keypoints it already matched (their views).
    pub tracks: &'a [Vec<TrackObservation>],
}

/// Reusable state of the refinement (a solver and the query keypoints' grid).
pub struct Refiner {
    solver: AbsolutePoseSolver,
    grid: QueryGrid,
    points2d: Vec<Vector2<f64>>,
    points3d: Vec<Vector3<f64>>,
    sources: Vec<Option<usize>>,
}

impl Default for Refiner {
    fn default() -> Self {
        Self { solver: AbsolutePoseSolver::with_capacity(8192), grid: QueryGrid::default(), points2d: Vec::new(), points3d: Vec::new(), sources: Vec::new() }
    }
}

impl Refiner {
    /// Refines the accepted estimate of `evidence` (of the query `query`, taken with `camera`)
    /// against the map near it. Returns the pose to publish and what was done.
    pub fn refine(
        &mut self,
        map: &ReferenceMap,
        query: &Features,
        camera: &Camera,
        evidence: &Evidence,
        pnp: &AbsolutePoseOptions,
        opts: &RefineOptions,
    ) -> Result<(PoseEstimate, RefinementReport), HgvlError> {
        let estimate = evidence.estimate;
        let mut report = RefinementReport::default();
        let views = views_seeing(map, &estimate.pose, camera, opts);
        report.views = views.len();
        self.grid.fill(&query.keypoints, camera, opts.radius_px);
        let mut current = *estimate;
        let from_render = |i: usize| evidence.sources.get(i).copied().flatten().is_some_and(|v| map.is_render(v));
        let kept = inliers_refined_on(evidence.inliers, from_render, opts.render_points);
        for _ in 0..opts.rounds {
            self.points2d.clear();
            self.points3d.clear();
            self.sources.clear();
            for &i in &kept {
                self.points2d.push(evidence.points2d[i]);
                self.points3d.push(evidence.points3d[i]);
                self.sources.push(evidence.sources.get(i).copied().flatten());
            }
            let mut guided = 0;
            let to_cam = CamFromWorld::from_pose(&current.pose);
            for &view in &views {
                let pairs = guided_matches(map, view, query, &self.grid, &to_cam, camera, opts)?;
                for GuidedMatch { query: q, point, .. } in pairs {
                    if evidence.tracks.get(q).is_some_and(|t| t.iter().any(|o| o.view == view)) {
                        continue;
                    }
                    let [x, y] = query.keypoints[q];
                    self.points2d.push(Vector2::new(x as f64, y as f64));
                    self.points3d.push(point);
                    self.sources.push(Some(view));
                    guided += 1;
                }
            }
            report.guided_matches = guided;
            match self.solver.solve(&self.points2d, &self.points3d, camera, pnp) {
                Ok(PoseOutcome::Found(e)) => {
                    report.correspondences = self.points2d.len();
                    report.inliers = e.num_inliers;
                    current = e;
                }
                _ => {
                    report.kept_estimate = Some("no solve");
                    return Ok((*estimate, report));
                }
            }
        }
        if opts.depth_sigma_at_1m > 0.0 {
            self.weigh_by_depth_noise(map, camera, &mut current, opts);
        }
        let shift = pose_errors(&current.pose, &estimate.pose);
        report.shift_deg = shift.rot_deg;
        report.shift_m = shift.trans_m;
        if shift.rot_deg > opts.max_shift_deg || shift.trans_m > opts.max_shift_m {
            report.kept_estimate = Some("shift");
            return Ok((*estimate, report));
        }
        report.applied = true;
        Ok((current, report))
    }

    /// Refines `e` (solved last by `self.solver` on `self.points*`) on its inliers, each
    /// residual weighted by its point's depth noise seen from the query
    /// ([`refine_absolute_pose_weighted`]); the covariance follows the weighted fit.
    fn weigh_by_depth_noise(&self, map: &ReferenceMap, camera: &Camera, e: &mut PoseEstimate, opts: &RefineOptions) {
        let indices: Vec<u32> = self.solver.inlier_mask().iter().enumerate().filter(|(_, m)| **m).map(|(i, _)| i as u32).collect();
        let query_centre = e.pose.translation.vector;
        let focal = map.camera().pinhole.fx;
        let covariance: Vec<Matrix3<f64>> = self
            .points3d
            .iter()
            .zip(&self.sources)
            .map(|(x, source)| match source {
                Some(v) => {
                    let z = map.world_to_cam(*v).transform(x).z;
                    let render_px = if map.is_render(*v) { opts.render_pixel_sigma_px } else { 0.0 };
                    reference_point_covariance(x, &map.pose(*v).translation.vector, z, &query_centre, focal, render_px, opts)
                }
                None => Matrix3::zeros(),
            })
            .collect();
        let xn: Vec<Vector2<f64>> = self.points2d.iter().map(|p| camera.pixel_to_normalized(p).unwrap_or(Vector2::new(f64::NAN, f64::NAN))).collect();
        let data = PnpData { xn: &xn, xw: &self.points3d, fx: camera.pinhole.fx, fy: camera.pinhole.fy };
        let mut pose = CamFromWorld::from_pose(&e.pose);
        let lm = LmOptions { loss: RobustLoss { kind: LossKind::Huber, scale_px: e.loss_scale_px.max(0.5) }, max_iterations: 30, ..Default::default() };
        let points = PointUncertainty { covariance: &covariance, pixel_sigma_px: opts.pixel_sigma_px };
        let s = refine_absolute_pose_weighted(&data, &mut pose, &indices, &points, &lm);
        let dof = (2 * s.points_used).saturating_sub(6).max(1) as f64;
        if let Some(info_inv) = s.normal_matrix.try_inverse().filter(|m| m.iter().all(|v| v.is_finite())) {
            e.pose = pose.to_pose();
            e.covariance = info_inv * (s.weighted_sq_sum / dof);
        }
    }
}

/// Covariance (m², world frame) of reference point `x`, lifted at depth `z` by the view centred
/// at `view_centre` (focal length `focal` px) and seen by a query centred at `query_centre`: the
/// depth noise along the view's ray, and with `view_angle_px_per_deg` the keypoint's error
/// across it, growing with the angle between the two rays; `extra_px` more pixels of keypoint
/// error across it (a render's keypoint).
fn reference_point_covariance(
    x: &Vector3<f64>,
    view_centre: &Vector3<f64>,
    z: f64,
    query_centre: &Vector3<f64>,
    focal: f64,
    extra_px: f64,
    opts: &RefineOptions,
) -> Matrix3<f64> {
    let ray = (x - view_centre).normalize();
    let along = ray * ray.transpose();
    let depth_sigma = opts.depth_sigma_at_1m * z * z;
    let mut c = along * (depth_sigma * depth_sigma);
    let angle_deg = if opts.view_angle_px_per_deg > 0.0 { ray.angle(&(x - query_centre)).to_degrees() } else { 0.0 };
    let across_px = opts.view_angle_px_per_deg * angle_deg + extra_px;
    if across_px > 0.0 {
        let across_m = z * across_px / focal;
        c += (Matrix3::identity() - along) * (across_m * across_m);
    }
    c
}

/// The `opts.views` keyframes (and `opts.render_views` renders, chosen apart; or `opts.views` views
/// of either kind with `opts.one_list`) with the largest frustum overlap with a camera at `pose`; among
/// equal overlaps, the nearest first. The probes lie 1-5 m in front of the camera, so in a
/// large hall every view looking the same way from up to tens of metres behind sees all of
/// them: on the 50 x 50 m preset 466 of 2046 views tie at full overlap, and taking them in
/// index order searched views 30 m away that see none of the frame's surfaces.
pub(crate) fn views_seeing(map: &ReferenceMap, pose: &Pose, camera: &Camera, opts: &RefineOptions) -> Vec<usize> {
    let probes = probe_points(pose, camera);
    let centre = pose.translation.vector;
    let score = |v: usize| ViewScore { view: v, overlap: frustum_overlap(map, v, &probes), distance_m: (map.pose(v).translation.vector - centre).norm() };
    if opts.one_list {
        return best_views((0..map.len()).map(score), opts.min_overlap, opts.views);
    }
    let of_kind = |renders: bool| (0..map.len()).filter(move |&v| map.is_render(v) == renders).map(score);
    let mut views = best_views(of_kind(false), opts.min_overlap, opts.views);
    if opts.render_views > 0 {
        views.extend(best_views(of_kind(true), opts.min_overlap, opts.render_views));
    }
    views
}

/// A view's frustum overlap with a camera, and how far its centre is from the camera's.
#[derive(Debug, Clone, Copy)]
struct ViewScore {
    view: usize,
    overlap: f32,
    distance_m: f64,
}

/// The `n` views of at least `min_overlap`: the largest overlap first, then the nearest, then
/// the lowest index (deterministic).
fn best_views(scored: impl Iterator<Item = ViewScore>, min_overlap: f32, n: usize) -> Vec<usize> {
    let mut kept: Vec<ViewScore> = scored.filter(|s| s.overlap >= min_overlap).collect();
    kept.sort_by(|a, b| b.overlap.total_cmp(&a.overlap).then(a.distance_m.total_cmp(&b.distance_m)).then(a.view.cmp(&b.view)));
    kept.truncate(n);
    kept.into_iter().map(|s| s.view).collect()
}

/// One guided match: the query keypoint, the view's keypoint and its 3D point.
#[derive(Debug, Clone, Copy)]
pub(crate) struct GuidedMatch {
    pub query: usize,
    pub reference: usize,
    pub point: Vector3<f64>,
}

/// Mutual best pairs (query keypoint, reference keypoint) of one view at the pose `to_cam`:
/// each reference point picks the most similar query keypoint within the radius of its
/// projection, and each query keypoint keeps the most similar reference point that picked it.
pub(crate) fn guided_matches(
    map: &ReferenceMap,
    view: usize,
    query: &Features,
    grid: &QueryGrid,
    to_cam: &CamFromWorld,
    camera: &Camera,
    opts: &RefineOptions,
) -> Result<Vec<GuidedMatch>, HgvlError> {
    let keypoints = map.keypoints(view)?;
    let descriptors = map.local_descriptors(view)?;
    let dim = query.dim;
    if descriptors.len() != keypoints.len() * dim {
        return Err(HgvlError::Internal(format!("view {view}: {} descriptor values for {} keypoints", descriptors.len(), keypoints.len())));
    }
    let r2 = opts.radius_px * opts.radius_px;
    // Per query keypoint: (similarity, keypoint, point) of the best reference point that chose it.
    let mut best: Vec<Option<(f32, usize, Vector3<f64>)>> = vec![None; query.len()];
    for (k, kp) in keypoints.iter().enumerate() {
        let point = Vector3::new(kp.point[0] as f64, kp.point[1] as f64, kp.point[2] as f64);
        if !point.iter().all(|v| v.is_finite()) {
            continue;
        }
        let pc = to_cam.transform(&point);
        if pc.z < MIN_DEPTH {
            continue;
        }
        let Some(px) = camera.project(&pc) else { continue };
        let d = &descriptors[k * dim..(k + 1) * dim];
        // The most similar query keypoint in the radius, and the runner-up's similarity.
        let mut choice: Option<(usize, f32)> = None;
        let mut second = f32::NEG_INFINITY;
        grid.near(px, |q| {
            let [x, y] = query.keypoints[q];
            if (x as f64 - px.x).powi(2) + (y as f64 - px.y).powi(2) > r2 {
                return;
            }
            let s = dot(d, query.descriptor(q));
            match choice {
                Some((_, b)) if s <= b => second = second.max(s),
                _ => {
                    second = second.max(choice.map_or(f32::NEG_INFINITY, |(_, b)| b));
                    choice = Some((q, s));
                }
            }
        });
        if let Some((q, s)) = choice
            && s >= opts.min_similarity
            && distinct(s, second, opts.max_distance_ratio)
            && best[q].is_none_or(|(b, _, _)| s > b)
        {
            best[q] = Some((s, k, point));
        }
    }
    Ok(best.into_iter().enumerate().filter_map(|(q, b)| b.map(|(_, reference, point)| GuidedMatch { query: q, reference, point })).collect())
}

/// Lowe's test on unit descriptors: distance = sqrt(2 - 2 similarity).
fn distinct(best: f32, second: f32, max_ratio: f32) -> bool {
    if max_ratio >= 1.0 || second == f32::NEG_INFINITY {
        return true;
    }
    let distance = |s: f32| (2.0 - 2.0 * s).max(0.0).sqrt();
    distance(best) <= max_ratio * distance(second)
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Query keypoints bucketed by pixel, cells as large as the search radius.
#[derive(Default)]
pub(crate) struct QueryGrid {
    cell: f64,
    cols: usize,
    rows: usize,
    /// Keypoint indices sorted by cell, and where each cell's run starts (CSR layout).
    order: Vec<usize>,
    starts: Vec<usize>,
}

impl QueryGrid {
    pub(crate) fn fill(&mut self, keypoints: &[[f32; 2]], camera: &Camera, radius: f64) {
        self.cell = radius.max(1.0);
        self.cols = (camera.width as f64 / self.cell).ceil() as usize + 1;
        self.rows = (camera.height as f64 / self.cell).ceil() as usize + 1;
        let cell_of = |p: &[f32; 2]| -> Option<usize> {
            let (cx, cy) = ((p[0] as f64 / self.cell).floor(), (p[1] as f64 / self.cell).floor());
            (cx >= 0.0 && cy >= 0.0 && (cx as usize) < self.cols && (cy as usize) < self.rows).then(|| cy as usize * self.cols + cx as usize)
        };
        let mut counts = vec![0usize; self.cols * self.rows + 1];
        for p in keypoints {
            if let Some(c) = cell_of(p) {
                counts[c + 1] += 1;
            }
        }
        for c in 1..counts.len() {
            counts[c] += counts[c - 1];
        }
        self.starts = counts.clone();
        self.order = vec![usize::MAX; *counts.last().unwrap_or(&0)];
        for (i, p) in keypoints.iter().enumerate() {
            if let Some(c) = cell_of(p) {
                self.order[counts[c]] = i;
                counts[c] += 1;
            }
        }
    }

    /// Calls `f` on every keypoint in the 3x3 cells around `px` (a superset of the radius).
    fn near(&self, px: Vector2<f64>, mut f: impl FnMut(usize)) {
        let (cx, cy) = ((px.x / self.cell).floor() as i64, (px.y / self.cell).floor() as i64);
        for y in cy - 1..=cy + 1 {
            for x in cx - 1..=cx + 1 {
                if x < 0 || y < 0 || x as usize >= self.cols || y as usize >= self.rows {
                    continue;
                }
                let c = y as usize * self.cols + x as usize;
                for &i in &self.order[self.starts[c]..self.starts[c + 1]] {
                    f(i);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_finds_every_keypoint_within_the_radius_and_only_nearby_ones() {
        let cam = Camera::pinhole(64, 48, 50.0, 50.0, 31.5, 23.5);
        let kps: Vec<[f32; 2]> = (0..200).map(|i| [((i * 37) % 64) as f32 + 0.3, ((i * 11) % 48) as f32 + 0.6]).collect();
        let mut grid = QueryGrid::default();
        grid.fill(&kps, &cam, 5.0);
        for probe in [Vector2::new(10.0, 10.0), Vector2::new(0.0, 0.0), Vector2::new(63.5, 47.5), Vector2::new(-3.0, 20.0)] {
            let mut seen = Vec::new();
            grid.near(probe, |i| seen.push(i));
            for (i, k) in kps.iter().enumerate() {
                let d = ((k[0] as f64 - probe.x).powi(2) + (k[1] as f64 - probe.y).powi(2)).sqrt();
                if d <= 5.0 {
                    assert!(seen.contains(&i), "keypoint {i} at {d:.2} px from {probe:?} missed");
                }
            }
            let in_block = |i: usize| (kps[i][0] as f64 - probe.x).abs() <= 10.0 + 1e-9 && (kps[i][1] as f64 - probe.y).abs() <= 10.0 + 1e-9;
            assert!(seen.iter().all(|&i| in_block(i)), "only the 3x3 cells are visited");
        }
    }

    #[test]
    fn a_reference_point_is_uncertain_along_its_ray_and_across_it_as_the_viewpoints_part() {
        // A point 4 m in front of its view; the query sees it from the view's centre, then from
        // 2 m aside (26.6 degrees between the rays).
        let (x, view) = (Vector3::new(0.0, 0.0, 4.0), Vector3::zeros());
        let (along, across) = (Vector3::z(), Vector3::x());
        let variance = |c: &Matrix3<f64>, d: &Vector3<f64>| (d.transpose() * c * d)[0];
        let opts = RefineOptions { view_angle_px_per_deg: 0.03, ..Default::default() };
        let same_ray = reference_point_covariance(&x, &view, 4.0, &Vector3::new(0.0, 0.0, -1.0), 275.0, 0.0, &opts);
        assert!((variance(&same_ray, &along).sqrt() - 0.0015 * 16.0).abs() < 1e-12, "depth noise k z^2 along the ray");
        assert!(variance(&same_ray, &across) < 1e-18, "seen along the same ray: no viewpoint error");
        let aside = reference_point_covariance(&x, &view, 4.0, &Vector3::new(2.0, 0.0, 0.0), 275.0, 0.0, &opts);
        let expected_m = 4.0 * 0.03 * (0.5f64).atan().to_degrees() / 275.0;
        assert!((variance(&aside, &across).sqrt() - expected_m).abs() < 1e-9, "{} vs {expected_m}", variance(&aside, &across).sqrt());
        assert!((variance(&aside, &along) - variance(&same_ray, &along)).abs() < 1e-15, "the viewpoint adds nothing along the ray");
        let off = reference_point_covariance(&x, &view, 4.0, &Vector3::new(2.0, 0.0, 0.0), 275.0, 0.0, &RefineOptions::default());
        assert!(variance(&off, &across) < 1e-18, "off by default");
    }

    #[test]
    fn a_render_point_is_less_precise_across_its_ray_by_its_extra_pixels() {
        let (x, view, query) = (Vector3::new(0.0, 0.0, 4.0), Vector3::zeros(), Vector3::new(0.0, 0.0, -1.0));
        let variance = |c: &Matrix3<f64>, d: &Vector3<f64>| (d.transpose() * c * d)[0];
        let opts = RefineOptions::default();
        let keyframe = reference_point_covariance(&x, &view, 4.0, &query, 275.0, 0.0, &opts);
        let render = reference_point_covariance(&x, &view, 4.0, &query, 275.0, 2.0, &opts);
        assert!((variance(&render, &Vector3::x()).sqrt() - 4.0 * 2.0 / 275.0).abs() < 1e-12, "2 px at 4 m, f = 275 px");
        assert!((variance(&render, &Vector3::y()) - variance(&render, &Vector3::x())).abs() < 1e-15, "across the ray in every direction");
        assert!((variance(&render, &Vector3::z()) - variance(&keyframe, &Vector3::z())).abs() < 1e-15, "nothing added along the ray");
        // With the viewpoint term the two add up as pixels across the ray.
        let both = RefineOptions { view_angle_px_per_deg: 0.1, ..Default::default() };
        let aside = Vector3::new(4.0, 0.0, 0.0); // 45 degrees between the rays
        let c = reference_point_covariance(&x, &view, 4.0, &aside, 275.0, 2.0, &both);
        assert!((variance(&c, &Vector3::x()).sqrt() - 4.0 * (0.1 * 45.0 + 2.0) / 275.0).abs() < 1e-9);
    }

    #[test]
    fn among_views_of_equal_overlap_the_nearest_are_searched() {
        // A hall: views 0-3 see all probes from 30 m back, views 7 and 5 from beside the
        // camera; view 6 overlaps less and view 4 too little.
        let s = |view, overlap, distance_m| ViewScore { view, overlap, distance_m };
        let scored = [s(0, 1.0, 30.0), s(1, 1.0, 28.0), s(2, 1.0, 31.0), s(3, 1.0, 29.0), s(4, 0.2, 0.5), s(5, 1.0, 1.5), s(6, 0.9, 0.3), s(7, 1.0, 0.8)];
        assert_eq!(best_views(scored.into_iter(), 0.3, 3), vec![7, 5, 1]);
        assert_eq!(best_views(scored.into_iter(), 0.3, 8), vec![7, 5, 1, 3, 0, 2, 6]);
        assert!(best_views(scored.into_iter(), 1.1, 8).is_empty());
    }

    #[test]
    fn without_render_points_the_refinement_starts_from_keyframe_inliers_while_enough_remain() {
        // 30 inliers of 40 correspondences; every third is a render's.
        let inliers: Vec<bool> = (0..40).map(|i| i % 4 != 3).collect();
        let render = |i: usize| i.is_multiple_of(3);
        let all = inliers_refined_on(&inliers, render, true);
        assert_eq!(all.len(), 30);
        let keyframes = inliers_refined_on(&inliers, render, false);
        assert_eq!(keyframes.len(), 20, "30 inliers, 10 of them renders'");
        assert!(keyframes.iter().all(|&i| inliers[i] && !render(i)));
        // Below MIN_KEYFRAME_POINTS keyframe inliers the renders' stay in.
        let mostly_renders = |i: usize| !i.is_multiple_of(3);
        assert_eq!(inliers_refined_on(&inliers, mostly_renders, false), all);
    }

    #[test]
    fn lowes_ratio_turns_away_a_match_with_a_look_alike_in_the_radius() {
        // Unit descriptors: similarity 0.9 is distance 0.447, 0.85 is 0.548, 0.5 is 1.0.
        assert!(!distinct(0.9, 0.85, 0.8), "a period of repeated texture one stripe away");
        assert!(distinct(0.9, 0.5, 0.8), "the runner-up is a different thing");
        assert!(distinct(0.9, 0.9, 1.0), "ratio 1 is no test");
        assert!(distinct(0.6, f32::NEG_INFINITY, 0.5), "alone in the radius");
        assert!(!distinct(0.9, 0.9, 0.99), "a tie is never distinct");
    }
}
