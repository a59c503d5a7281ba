//! Stage 3: renders. N sampled poses per keyframe, rendered in batches, rejected by the view
//! check (inside geometry, low coverage) or given ALIKED features with 3D points from the
//! rendered depth, that depth then re-estimated from the keyframes' sensor depth (depth
//! fusion, when on), and rejected when fewer than `min_keypoints` of them keep a point. Each
//! view's result (or its rejection) goes to its own cache file as soon as it exists.

use std::path::PathBuf;

use plumb_gaussians::{NovelViewOptions, Rejection, SampledPose, judge, sample_novel_poses};
use plumb_render::{RenderCamera, RenderOptions, view_check};
use serde::Serialize;

use super::cache::{Key, KeyBuilder, write_entry};
use super::config::{Extraction, LiftOptions};
use super::depth_fusion::{self, DepthFusionOptions, KeyframeDepths, fuse_render_view};
use super::input::Inputs;
use super::tools::Tools;
use super::view_file::{ACCEPTED, FEW_KEYPOINTS, INSIDE_GEOMETRY, LOW_COVERAGE, ViewData, ViewSet, missing_views, view_from, view_path};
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
}

/// The stage's cache key: its slice, the Gaussians and the inputs (the keyframe poses).
pub fn key(cfg: &Config, gaussians: Key, inputs: Key) -> Key {
    KeyBuilder::new("renders", 3).config(cfg).key(gaussians).key(inputs).finish()
}

/// What happened to the sampled poses.
#[derive(Debug, Clone, Copy, Default)]
pub struct RenderReport {
    pub candidates: usize,
    pub accepted: usize,
    pub inside_geometry: usize,
    pub low_coverage: usize,
    pub few_keypoints: usize,
}

/// Sample, render in batches, check, ALIKED + rendered depth. Returns the accepted views,
/// their sampled poses and the rejection counts.
pub fn run(cfg: &Config, inputs: &Inputs, gaussians: Key, tools: &mut Tools, ctx: &StageContext) -> anyhow::Result<(ViewSet, Vec<SampledPose>, RenderReport)> {
    let key = key(cfg, gaussians, inputs.key);
    let dir = ctx.cache.stage_dir("renders", key)?;
    let cam = inputs.dataset.color_camera();
    let samples = sample_novel_poses(&inputs.poses, &cfg.novel_views);
    let files: Vec<PathBuf> = samples.iter().map(|s| view_path(&dir, &format!("kf{:06}-r{:03}", s.keyframe, s.index))).collect();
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
                        let mut view = view_from(&features, cam, &pose, &out, None, &cfg.lift);
                        if let Some((kd, fusion_cfg)) = &fusion {
                            fuse_render_view(&mut view, kd, fusion_cfg);
                        }
                        if view.keypoints.len() < cfg.min_keypoints {
                            ViewData { status: FEW_KEYPOINTS, keypoints: Vec::new(), descriptors: Vec::new(), ..view }
                        } else {
                            view
                        }
                    }
                };
                write_entry(&files[i], &view.to_bytes())?;
                bar.inc(1);
            }
        }
        bar.finish_and_clear();
    }
    // The rejection report from the files (also right after a resume).
    let mut report = RenderReport { candidates: samples.len(), ..Default::default() };
    let mut accepted = Vec::new();
    let mut accepted_files = Vec::new();
    for (s, f) in samples.iter().zip(&files) {
        match ViewData::read(f)?.status {
            ACCEPTED => {
                report.accepted += 1;
                accepted.push(*s);
                accepted_files.push(f.clone());
            }
            INSIDE_GEOMETRY => report.inside_geometry += 1,
            FEW_KEYPOINTS => report.few_keypoints += 1,
            LOW_COVERAGE => report.low_coverage += 1,
            other => anyhow::bail!("{}: damaged build-cache file (status {other})", f.display()),
        }
    }
    Ok((ViewSet { key, files: accepted_files, outcome }, accepted, report))
}
