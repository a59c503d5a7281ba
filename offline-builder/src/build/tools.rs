//! The stages' shared tools: the rasteriser and the ALIKED extractor, opened on first use (a
//! rebuild that finds every view cached needs neither). How they run (`render.backend`,
//! `render.batch`, `features.threads`) is theirs; what they compute is set by each stage's slice.

use anyhow::Context;
use plumb_features::{Aliked, AlikedOptions, RgbImage, SessionOptions};
use plumb_gaussians::Gaussians;
use plumb_render::{GpuRenderer, RenderCamera, RenderOptions, RenderOutput, render_cpu};
use serde::Serialize;

use super::Log;
use super::config::{Backend, Extraction};

/// How the tools run: changes no result, so it is part of no cache key.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ToolSettings {
    pub backend: Backend,
    /// Views per GPU submission (and held in memory at once).
    pub batch: usize,
    /// ONNX Runtime intra-op threads.
    pub threads: usize,
}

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

/// Renderer and extractor, opened on first use.
pub struct Tools<'a> {
    g: &'a Gaussians,
    settings: ToolSettings,
    log: &'a Log,
    renderer: Option<Renderer>,
    aliked: Option<(Extraction, Aliked)>,
}

impl<'a> Tools<'a> {
    pub fn new(g: &'a Gaussians, settings: ToolSettings, log: &'a Log) -> Self {
        Self { g, settings, log, renderer: None, aliked: None }
    }
    pub fn settings(&self) -> &ToolSettings {
        &self.settings
    }
    pub fn renderer(&mut self) -> anyhow::Result<&Renderer> {
        if self.renderer.is_none() {
            let r = Renderer::open(self.settings.backend, self.g, self.settings.batch, self.log)?;
            self.log.line(format!("render: {}", r.describe()));
            self.renderer = Some(r);
        }
        Ok(self.renderer.as_ref().expect("just set"))
    }
    pub fn render(&mut self, cams: &[RenderCamera], opts: &RenderOptions) -> anyhow::Result<Vec<RenderOutput>> {
        let g = self.g;
        self.renderer()?.render(g, cams, opts)
    }
    /// The extractor for `extraction` (reopened only when a stage asks for other settings).
    pub fn aliked(&mut self, extraction: &Extraction) -> anyhow::Result<&mut Aliked> {
        if self.aliked.as_ref().is_none_or(|(e, _)| e != extraction) {
            self.aliked = Some((extraction.clone(), open_aliked(extraction, self.settings.threads)?));
        }
        Ok(&mut self.aliked.as_mut().expect("just set").1)
    }
    /// ALIKED on an RGB8 buffer.
    pub fn extract(&mut self, extraction: &Extraction, rgb: &[u8], w: u32, h: u32) -> anyhow::Result<plumb_features::Features> {
        let img = RgbImage::from_rgb8(w as usize, h as usize, rgb)?;
        Ok(self.aliked(extraction)?.extract(&img)?)
    }
    /// What rendered in this run, if anything did.
    pub fn renderer_used(&self) -> Option<String> {
        self.renderer.as_ref().map(Renderer::describe)
    }
}

pub fn open_aliked(f: &Extraction, threads: usize) -> anyhow::Result<Aliked> {
    let mut opts = AlikedOptions { model: f.model.clone(), session: SessionOptions { intra_threads: threads, ..Default::default() }, ..Default::default() }
        .with_limits(f.detection_threshold, Some(f.max_keypoints));
    opts.detection.radius = f.nms_radius;
    Ok(Aliked::new(opts)?)
}
