//! Stages 2-3: reference views. Keyframes: ALIKED on the photo, points from sensor or rendered
//! depth. Renders: sampled poses rendered in batches, rejected by the view check or given
//! ALIKED features with points from the rendered depth. Each view's result goes to its own
//! cache file as soon as it exists, so images are never all held and an interrupted build
//! resumes at the first missing view.

use std::path::{Path, PathBuf};

use anyhow::Context;
use plumb_features::{Aliked, AlikedOptions, RgbImage, SessionOptions};
use plumb_gaussians::{Gaussians, Rejection, SampledPose, judge, sample_novel_poses};
use plumb_geometry::{Camera, Pose};
use plumb_render::{GpuRenderer, RenderCamera, RenderOptions, RenderOutput, render_cpu, view_check};

use super::cache::{Cache, Key, KeyBuilder, write_atomic};
use super::config::{Backend, BuildConfig, FeatureStage};
use super::input::Inputs;
use super::lift::{LiftStats, SensorDepth, lift};
use super::view_file::{ACCEPTED, FEW_KEYPOINTS, INSIDE_GEOMETRY, LOW_COVERAGE, ViewData};
use super::{Log, StageOutcome};

/// The rasteriser in use.
pub enum Renderer {
    /// Boxed: a scene is tied to its renderer's address, which must not move after upload.
    Gpu {
        gpu: Box<GpuRenderer>,
        scene: plumb_render::gpu::GpuScene,
    },
    Cpu,
}

impl Renderer {
    pub fn open(backend: Backend, g: &Gaussians, batch: usize, log: &Log) -> anyhow::Result<Self> {
        let gpu = match backend {
            Backend::Cpu => None,
            Backend::Gpu => Some(Box::new(GpuRenderer::new().context("render.backend = \"gpu\"")?)),
            Backend::Auto => match GpuRenderer::new() {
                // A software adapter (Mesa lavapipe) renders 2-4x slower than the CPU reference
                // (shared/render/README.md), so auto only takes real GPUs.
                Ok(r) if r.is_software() => {
                    log.line(format!("render: only a software adapter ({}); using the CPU rasteriser", r.adapter_name()));
                    None
                }
                Ok(r) => Some(Box::new(r)),
                Err(e) => {
                    log.line(format!("render: no wgpu adapter ({e}); using the CPU rasteriser"));
                    None
                }
            },
        };
        Ok(match gpu {
            Some(mut gpu) => {
                gpu.max_batch = batch.max(1);
                let scene = gpu.upload(g)?;
                Self::Gpu { gpu, scene }
            }
            None => Self::Cpu,
        })
    }

    /// "wgpu: <adapter>" or "cpu".
    pub fn describe(&self) -> String {
        match self {
            Self::Gpu { gpu, .. } => format!("wgpu: {}", gpu.adapter_name()),
            Self::Cpu => "cpu reference rasteriser".into(),
        }
    }

    pub fn render(&self, g: &Gaussians, cams: &[RenderCamera], opts: &RenderOptions) -> anyhow::Result<Vec<RenderOutput>> {
        Ok(match self {
            Self::Gpu { gpu, scene } => gpu.render_batch(scene, cams, opts)?,
            Self::Cpu => cams.iter().map(|c| render_cpu(g, c, opts)).collect(),
        })
    }
}

/// Renderer and extractor, opened on first use: a rebuild that finds every view cached needs neither.
pub struct Tools<'a> {
    g: &'a Gaussians,
    cfg: &'a BuildConfig,
    log: &'a Log,
    renderer: Option<Renderer>,
    aliked: Option<Aliked>,
}

impl<'a> Tools<'a> {
    pub fn new(g: &'a Gaussians, cfg: &'a BuildConfig, log: &'a Log) -> Self {
        Self { g, cfg, log, renderer: None, aliked: None }
    }
    pub fn renderer(&mut self) -> anyhow::Result<&Renderer> {
        if self.renderer.is_none() {
            let r = Renderer::open(self.cfg.render.backend, self.g, self.cfg.render.batch, self.log)?;
            self.log.line(format!("render: {}", r.describe()));
            self.renderer = Some(r);
        }
        Ok(self.renderer.as_ref().expect("just set"))
    }
    pub fn render(&mut self, cams: &[RenderCamera]) -> anyhow::Result<Vec<RenderOutput>> {
        let (g, opts) = (self.g, self.cfg.render.options);
        self.renderer()?.render(g, cams, &opts)
    }
    pub fn aliked(&mut self) -> anyhow::Result<&mut Aliked> {
        if self.aliked.is_none() {
            self.aliked = Some(open_aliked(&self.cfg.features)?);
        }
        Ok(self.aliked.as_mut().expect("just set"))
    }
    /// What rendered in this run, if anything did.
    pub fn renderer_used(&self) -> Option<String> {
        self.renderer.as_ref().map(Renderer::describe)
    }
}

pub fn open_aliked(f: &FeatureStage) -> anyhow::Result<Aliked> {
    let mut opts = AlikedOptions { model: f.model.clone(), session: SessionOptions { intra_threads: f.threads, ..Default::default() }, ..Default::default() }
        .with_limits(f.detection_threshold, Some(f.max_keypoints));
    opts.detection.radius = f.nms_radius;
    Ok(Aliked::new(opts)?)
}

/// One stage's views, in order, and where their files are.
pub struct ViewSet {
    pub key: Key,
    pub files: Vec<PathBuf>,
    pub outcome: StageOutcome,
}

fn view_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.view"))
}

fn features_key(cfg: &BuildConfig) -> KeyBuilder {
    KeyBuilder::new("features", 1).config(&cfg.features).config(&cfg.lift).config(&cfg.render.options)
}

fn extract(aliked: &mut Aliked, rgb: &[u8], w: u32, h: u32) -> anyhow::Result<plumb_features::Features> {
    let img = RgbImage::from_rgb8(w as usize, h as usize, rgb)?;
    Ok(aliked.extract(&img)?)
}

fn view_from(
    features: &plumb_features::Features,
    cam: &Camera,
    pose: &Pose,
    rendered: &RenderOutput,
    sensor: Option<&SensorDepth>,
    cfg: &BuildConfig,
) -> ViewData {
    let (keypoints, kept, stats) = lift(&features.keypoints, &features.scores, &cam.pinhole, pose, rendered, sensor, &cfg.lift);
    let mut descriptors = Vec::with_capacity(kept.len() * features.dim);
    for &i in &kept {
        descriptors.extend_from_slice(features.descriptor(i));
    }
    ViewData { status: ACCEPTED, pose: *pose, keypoints, descriptors, dim: features.dim, stats }
}

/// Keyframes: ALIKED on the photos; depth from the sensor where it agrees with the render.
pub fn keyframes(inputs: &Inputs, gaussians_key: Key, tools: &mut Tools, cfg: &BuildConfig, cache: &Cache, log: &Log) -> anyhow::Result<ViewSet> {
    let key = features_key(cfg).key(gaussians_key).key(inputs.key).finish();
    let dir = cache.stage_dir("keyframes", key)?;
    let ds = &inputs.dataset;
    let cam = ds.color_camera();
    let depth_k = ds.depth_camera().map(|c| c.pinhole).unwrap_or(cam.pinhole);
    let files: Vec<PathBuf> = ds.frames().iter().map(|f| view_path(&dir, &f.name)).collect();
    let todo = files.iter().filter(|p| !p.is_file()).count();
    if todo == 0 {
        return Ok(ViewSet { key, files, outcome: StageOutcome::Cached });
    }
    let bar = log.bar(ds.frames().len() as u64, "keyframes: ALIKED + depth");
    for (i, f) in ds.frames().iter().enumerate() {
        bar.inc(1);
        if files[i].is_file() {
            continue;
        }
        let pose = inputs.poses[i];
        let color = ds.load_color(f)?;
        let depth = ds.load_depth_m(f)?;
        let rc = RenderCamera::from_camera(cam, &pose).with_context(|| f.name.clone())?;
        let rendered = tools.render(&[rc])?.remove(0);
        let features = extract(tools.aliked()?, color.as_raw(), color.width(), color.height()).with_context(|| format!("{}", f.color_path.display()))?;
        let sensor = depth.as_ref().map(|d| SensorDepth { depth: d, k: depth_k });
        let view = view_from(&features, cam, &pose, &rendered, sensor.as_ref(), cfg);
        write_atomic(&files[i], &view.to_bytes())?;
    }
    bar.finish_and_clear();
    let outcome = if todo == files.len() { StageOutcome::Computed } else { StageOutcome::Resumed };
    Ok(ViewSet { key, files, outcome })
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

/// Renders: sample, render in batches, check, ALIKED + rendered depth.
pub fn renders(
    inputs: &Inputs,
    gaussians_key: Key,
    tools: &mut Tools,
    cfg: &BuildConfig,
    cache: &Cache,
    log: &Log,
) -> anyhow::Result<(ViewSet, Vec<SampledPose>, RenderReport)> {
    let key = features_key(cfg).key(gaussians_key).config(&cfg.novel_views).finish();
    let dir = cache.stage_dir("renders", key)?;
    let cam = inputs.dataset.color_camera();
    let samples = sample_novel_poses(&inputs.poses, &cfg.novel_views);
    let files: Vec<PathBuf> = samples.iter().map(|s| view_path(&dir, &format!("kf{:06}-r{:03}", s.keyframe, s.index))).collect();
    let todo: Vec<usize> = (0..samples.len()).filter(|&i| !files[i].is_file()).collect();
    let outcome = if todo.is_empty() {
        StageOutcome::Cached
    } else if todo.len() == samples.len() {
        StageOutcome::Computed
    } else {
        StageOutcome::Resumed
    };
    if !todo.is_empty() {
        let bar = log.bar(samples.len() as u64, "renders: render + check + ALIKED");
        bar.inc((samples.len() - todo.len()) as u64);
        for chunk in todo.chunks(cfg.render.batch) {
            let cams: Vec<RenderCamera> = chunk.iter().map(|&i| RenderCamera::from_camera(cam, &samples[i].pose)).collect::<Result<_, _>>()?;
            let outs = tools.render(&cams)?;
            for (&i, out) in chunk.iter().zip(outs) {
                let pose = samples[i].pose;
                let view = match judge(&view_check(&out), &cfg.novel_views) {
                    Some(Rejection::InsideGeometry) => ViewData::rejected(INSIDE_GEOMETRY, pose),
                    Some(Rejection::LowCoverage) => ViewData::rejected(LOW_COVERAGE, pose),
                    None => {
                        let features = extract(tools.aliked()?, &out.color_rgb8(), out.width, out.height)?;
                        let view = view_from(&features, cam, &pose, &out, None, cfg);
                        if view.keypoints.len() < cfg.render.min_keypoints {
                            ViewData { status: FEW_KEYPOINTS, keypoints: Vec::new(), descriptors: Vec::new(), ..view }
                        } else {
                            view
                        }
                    }
                };
                write_atomic(&files[i], &view.to_bytes())?;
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
        match read_status(f)? {
            ACCEPTED => {
                report.accepted += 1;
                accepted.push(*s);
                accepted_files.push(f.clone());
            }
            INSIDE_GEOMETRY => report.inside_geometry += 1,
            FEW_KEYPOINTS => report.few_keypoints += 1,
            _ => report.low_coverage += 1,
        }
    }
    Ok((ViewSet { key, files: accepted_files, outcome }, accepted, report))
}

fn read_status(path: &Path) -> anyhow::Result<u32> {
    use std::io::Read;
    let mut b = [0u8; 8];
    std::fs::File::open(path).and_then(|mut f| f.read_exact(&mut b)).with_context(|| format!("{}", path.display()))?;
    Ok(u32::from_le_bytes([b[4], b[5], b[6], b[7]]))
}

/// Lifting totals over view files.
pub fn total_stats(files: &[PathBuf]) -> anyhow::Result<(LiftStats, u64)> {
    let mut s = LiftStats::default();
    for f in files {
        s.add(&ViewData::read(f)?.stats);
    }
    let kept = s.kept();
    Ok((s, kept))
}
