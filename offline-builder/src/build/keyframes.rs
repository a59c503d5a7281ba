//! Stage 2: keyframes. ALIKED on the photos; each keypoint's 3D point from the sensor depth
//! where it agrees with the depth rendered at the keyframe pose, else the rendered depth. Each
//! view's result goes to its own cache file as soon as it exists, so an interrupted build
//! resumes at the first missing view.

use std::path::PathBuf;

use anyhow::Context;
use plumb_render::{RenderCamera, RenderOptions};
use serde::Serialize;

use super::cache::{Key, KeyBuilder, write_entry};
use super::config::{Extraction, LiftOptions};
use super::input::Inputs;
use super::lift::SensorDepth;
use super::tools::Tools;
use super::view_file::{ViewSet, missing_views, view_from, view_path};
use super::{StageContext, StageOutcome};

/// Everything this stage reads from the build configuration (its cache key hashes all of it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Config {
    pub extraction: Extraction,
    pub lift: LiftOptions,
    /// Renders at the keyframe poses give the rendered depth.
    pub render: RenderOptions,
}

/// The stage's cache key: its slice, the Gaussians and the inputs (images, poses, depth).
pub fn key(cfg: &Config, gaussians: Key, inputs: Key) -> Key {
    KeyBuilder::new("keyframes", 2).config(cfg).key(gaussians).key(inputs).finish()
}

pub fn run(cfg: &Config, inputs: &Inputs, gaussians: Key, tools: &mut Tools, ctx: &StageContext) -> anyhow::Result<ViewSet> {
    let key = key(cfg, gaussians, inputs.key);
    let dir = ctx.cache.stage_dir("keyframes", key)?;
    let ds = &inputs.dataset;
    let cam = ds.color_camera();
    let files: Vec<PathBuf> = ds.frames().iter().map(|f| view_path(&dir, &f.name)).collect();
    let todo = missing_views(&files, ctx.log);
    if todo.is_empty() {
        return Ok(ViewSet { key, files, outcome: StageOutcome::Cached });
    }
    let bar = ctx.log.bar(ds.frames().len() as u64, "keyframes: ALIKED + depth");
    bar.inc((files.len() - todo.len()) as u64);
    for &i in &todo {
        let f = &ds.frames()[i];
        let pose = inputs.poses[i];
        let color = ds.load_color(f)?;
        let depth = ds.load_depth_in_colour(f)?;
        let rc = RenderCamera::from_camera(cam, &pose).with_context(|| f.name.clone())?;
        let rendered = tools.render(&[rc], &cfg.render)?.remove(0);
        let features = tools.extract(&cfg.extraction, color.as_raw(), color.width(), color.height()).with_context(|| format!("{}", f.color_path.display()))?;
        let sensor = depth.as_ref().map(|d| SensorDepth { depth: d, k: cam.pinhole });
        let view = view_from(&features, cam, &pose, &rendered, sensor.as_ref(), &cfg.lift);
        write_entry(&files[i], &view.to_bytes())?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    let outcome = if todo.len() == files.len() { StageOutcome::Computed } else { StageOutcome::Resumed };
    Ok(ViewSet { key, files, outcome })
}
