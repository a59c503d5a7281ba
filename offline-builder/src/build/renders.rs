//! Stage 3: renders. N sampled poses per keyframe, rendered in batches, rejected by the view
//! check (inside geometry, low coverage) or given ALIKED features with 3D points from the
//! rendered depth, that depth then re-estimated from the keyframes' sensor depth (depth
//! fusion, when on). Each view's result (or its rejection) goes to its own cache file as soon
//! as it exists. Renders keeping fewer than `min_keypoints` keypoints with a point are rejected
//! after the cache: the files keep every view-checked render's keypoints, so a new threshold
//! (at site scale, to accept more of 51k candidates) re-reads the cache instead of rendering
//! again.

use std::path::PathBuf;

use nalgebra::Vector3;
use plumb_gaussians::{
    NovelViewOptions, Rejection, SampledAround, SampledPose, WorkPoseOptions, estimate_up, judge, sample_around_work_poses, sample_novel_poses,
};
use plumb_geometry::Pose;
use plumb_render::{RenderCamera, RenderOptions, view_check};
use serde::Serialize;

use super::cache::{Key, KeyBuilder, write_entry};
use super::config::{Extraction, LiftOptions};
use super::depth_fusion::{self, DepthFusionOptions, KeyframeDepths, fuse_render_view};
use super::input::Inputs;
use super::tools::Tools;
use super::view_file::{ACCEPTED, INSIDE_GEOMETRY, LOW_COVERAGE, ViewData, ViewSet, missing_views, view_from, view_path};
use super::{StageContext, StageOutcome};

/// Everything this stage reads from the build configuration (its cache key hashes all of it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Config {
    pub extraction: Extraction,
    pub lift: LiftOptions,
    pub render: RenderOptions,
    pub novel_views: NovelViewOptions,
    /// Reject a render keeping fewer keypoints with trustworthy 3D points than this.
    pub min_keypoints: usize,
    /// Render keypoints' depth from the keyframes' sensor depth; None: the rendered depth.
    pub fusion: Option<DepthFusionOptions>,
    /// The denser render set around the robot's planned working locations (`--work-poses`).
    pub work: WorkPoseOptions,
    pub work_poses: Vec<WorkPose>,
}

/// One planned working location of `--work-poses`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WorkPose {
    pub name: String,
    /// Camera-to-world.
    #[serde(serialize_with = "pose_as_tum")]
    pub pose: Pose,
}

fn pose_as_tum<S: serde::Serializer>(p: &Pose, s: S) -> Result<S::Ok, S::Error> {
    let (t, q) = (p.translation.vector, p.rotation.quaternion());
    serde::Serialize::serialize(&[t.x, t.y, t.z, q.i, q.j, q.k, q.w], s)
}

/// Every pose to render: `per_keyframe` around each keyframe, then `per_pose` around each
/// work pose.
pub fn samples(cfg: &Config, keyframes: &[Pose]) -> Vec<SampledPose> {
    let mut samples = sample_novel_poses(keyframes, &cfg.novel_views);
    if !cfg.work_poses.is_empty() && !keyframes.is_empty() {
        let up = cfg.novel_views.up.map(Vector3::from).unwrap_or_else(|| estimate_up(keyframes));
        let work: Vec<Pose> = cfg.work_poses.iter().map(|w| w.pose).collect();
        samples.extend(sample_around_work_poses(&work, up, &cfg.work));
    }
    samples
}

/// The cache file name of a sample (also what the write step names the view after).
fn file_stem(s: &SampledPose) -> String {
    match s.around {
        SampledAround::Keyframe(k) => format!("kf{k:06}-r{:03}", s.index),
        SampledAround::WorkPose(w) => format!("wp{w:06}-r{:03}", s.index),
    }
}

/// The stage's key (what the later stages hash): what was rendered and which renders are
/// accepted.
pub fn key(cfg: &Config, gaussians: Key, inputs: Key) -> Key {
    KeyBuilder::new("renders-accepted", 1).key(rendered_key(cfg, gaussians, inputs)).config(&cfg.min_keypoints).finish()
}

/// The key of what was rendered: the slice of the configuration the renders depend on, the
/// Gaussians and the inputs (the keyframe poses). Without work poses it is the keyframe
/// renders' key (and `[work_poses]` is read by nobody); with them, their folder's.
fn rendered_key(cfg: &Config, gaussians: Key, inputs: Key) -> Key {
    let keyframes = folder_key(cfg, gaussians, inputs);
    if cfg.work_poses.is_empty() {
        return keyframes;
    }
    KeyBuilder::new("renders-work-poses", 1).key(keyframes).config(&(cfg.work, &cfg.work_poses)).finish()
}

/// The key of the renders around keyframes: everything but the work poses, so a site's work
/// poses can change (every job has its own) without rendering the keyframe renders again, and
/// but `min_keypoints`, which is judged on the cached files. Version 4: the files keep the
/// keypoints of renders with too few (version 3 dropped them).
pub fn folder_key(cfg: &Config, gaussians: Key, inputs: Key) -> Key {
    let rendered = Config { work: WorkPoseOptions::default(), work_poses: Vec::new(), min_keypoints: 0, ..cfg.clone() };
    KeyBuilder::new("renders", 4).config(&rendered).key(gaussians).key(inputs).finish()
}

/// What happened to the sampled poses.
#[derive(Debug, Clone, Copy, Default)]
pub struct RenderReport {
    pub candidates: usize,
    pub accepted: usize,
    pub inside_geometry: usize,
    pub low_coverage: usize,
    pub few_keypoints: usize,
    /// Of `candidates` and `accepted`: those around work poses.
    pub work_candidates: usize,
    pub work_accepted: usize,
}

/// What the stage hands on.
pub struct Renders {
    /// The accepted views (reference views of the bundle).
    pub views: ViewSet,
    /// Their sampled poses, in the same order.
    pub accepted: Vec<SampledPose>,
    /// Every sample that passed the view check (inside geometry, coverage), accepted or
    /// not: training images for SCR, which needs colour and depth, not keypoints.
    pub view_checked: Vec<SampledPose>,
    pub report: RenderReport,
}

/// Sample, render in batches, check, ALIKED + rendered depth. Returns the accepted views,
/// the sampled poses that passed the view check and the rejection counts.
pub fn run(cfg: &Config, inputs: &Inputs, gaussians: Key, tools: &mut Tools, ctx: &StageContext) -> anyhow::Result<Renders> {
    let key = key(cfg, gaussians, inputs.key);
    let keyframe_dir = ctx.cache.stage_dir("renders", folder_key(cfg, gaussians, inputs.key))?;
    let work_dir = if cfg.work_poses.is_empty() { None } else { Some(ctx.cache.stage_dir("renders", rendered_key(cfg, gaussians, inputs.key))?) };
    let cam = inputs.dataset.color_camera();
    let samples = samples(cfg, &inputs.poses);
    let files: Vec<PathBuf> = samples
        .iter()
        .map(|s| match (s.around, &work_dir) {
            (SampledAround::WorkPose(_), Some(dir)) => view_path(dir, &file_stem(s)),
            _ => view_path(&keyframe_dir, &file_stem(s)),
        })
        .collect();
    let todo = missing_views(&files, ctx.log);
    let outcome = if todo.is_empty() {
        StageOutcome::Cached
    } else if todo.len() == samples.len() {
        StageOutcome::Computed
    } else {
        StageOutcome::Resumed
    };
    if !todo.is_empty() {
        let fusion = match cfg.fusion {
            Some(fusion) => KeyframeDepths::load(inputs)?.map(|kd| (kd, depth_fusion::Config { fusion, lift: cfg.lift })),
            None => None,
        };
        // Where the keyframes decide every render keypoint's depth, rendered depth only seeds them.
        let render_lift = match &fusion {
            Some((_, f)) if f.fusion.drop_unconfirmed_renders => LiftOptions { min_alpha: f.fusion.render_seed_min_alpha, ..cfg.lift },
            _ => cfg.lift,
        };
        let bar = ctx.log.bar(samples.len() as u64, "renders: render + check + ALIKED");
        bar.inc((samples.len() - todo.len()) as u64);
        for chunk in todo.chunks(tools.settings().batch.max(1)) {
            let cams: Vec<RenderCamera> = chunk.iter().map(|&i| RenderCamera::from_camera(cam, &samples[i].pose)).collect::<Result<_, _>>()?;
            let outs = tools.render(&cams, &cfg.render)?;
            for (&i, out) in chunk.iter().zip(outs) {
                let pose = samples[i].pose;
                let view = match judge(&view_check(&out), &cfg.novel_views) {
                    Some(Rejection::InsideGeometry) => ViewData::rejected(INSIDE_GEOMETRY, pose),
                    Some(Rejection::LowCoverage) => ViewData::rejected(LOW_COVERAGE, pose),
                    None => {
                        let features = tools.extract(&cfg.extraction, &out.color_rgb8(), out.width, out.height)?;
                        let mut view = view_from(&features, cam, &pose, &out, None, &render_lift);
                        if let Some((kd, fusion_cfg)) = &fusion {
                            fuse_render_view(&mut view, kd, fusion_cfg);
                        }
                        view
                    }
                };
                write_entry(&files[i], &view.to_bytes())?;
                bar.inc(1);
            }
        }
        bar.finish_and_clear();
    }
    // The rejection report from the files (also right after a resume), and `min_keypoints`.
    let mut report = RenderReport { candidates: samples.len(), ..Default::default() };
    let mut accepted = Vec::new();
    let mut view_checked = Vec::new();
    let mut accepted_files = Vec::new();
    for (s, f) in samples.iter().zip(&files) {
        let work = matches!(s.around, SampledAround::WorkPose(_));
        report.work_candidates += usize::from(work);
        let view = ViewData::read(f)?;
        match view.status {
            ACCEPTED if view.keypoints.len() < cfg.min_keypoints => {
                report.few_keypoints += 1;
                view_checked.push(*s);
            }
            ACCEPTED => {
                report.accepted += 1;
                report.work_accepted += usize::from(work);
                accepted.push(*s);
                view_checked.push(*s);
                accepted_files.push(f.clone());
            }
            INSIDE_GEOMETRY => report.inside_geometry += 1,
            LOW_COVERAGE => report.low_coverage += 1,
            other => anyhow::bail!("{}: damaged build-cache file (status {other})", f.display()),
        }
    }
    Ok(Renders { views: ViewSet { key, files: accepted_files, outcome }, accepted, view_checked, report })
}
