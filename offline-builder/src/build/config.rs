//! The build configuration: typed, nested per stage, every field defaulted (configs/builder.toml
//! mirrors these defaults). A config file only names what differs; unknown keys and values out
//! of range are errors naming the file and the dotted key (`retrieval.pca.dimension`).

use std::path::{Path, PathBuf};

use anyhow::Context;
use plumb_gaussians::{InitOptions, NovelViewOptions, WorkPoseOptions};
use plumb_geometry::OptionError;
use plumb_geometry::options::{Validated, count, in_range, positive};
use plumb_render::RenderOptions;
use plumb_retrieval::{Encoding, KmeansOptions, LocalEncoding, PcaOptions};

pub use super::depth_fusion::DepthFusionOptions;
use serde::{Deserialize, Serialize};

/// Everything `plumb-build build` does, by stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct BuildConfig {
    /// Site name stored in the bundle; empty = the output file's stem.
    pub site: String,
    pub gaussians: GaussiansStage,
    /// RGB-D initialisation (used when no PLY is given).
    pub init: InitOptions,
    pub novel_views: NovelViewOptions,
    /// Renders around the planned working locations of `--work-poses` (none without it).
    pub work_poses: WorkPoseOptions,
    pub render: RenderStage,
    pub features: FeatureStage,
    pub lift: LiftOptions,
    /// Keyframe keypoints' depth re-estimated from the neighbouring keyframes' depth.
    pub depth_fusion: DepthFusionOptions,
    pub retrieval: RetrievalStage,
    pub encoding: EncodingStage,
    pub cache: CacheStage,
    pub scr: ScrStage,
}

/// Stage 1: where the Gaussians come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GaussiansStage {
    /// `rgbd`: initialised from the dataset's RGB-D; `train`: initialised, then trained with
    /// plumb-gs-train (`train`); `ply`: read from `--gaussians` (also what `--gaussians` means
    /// with `rgbd`, so `--gaussians PLY` alone works as it always has).
    pub source: GaussianSource,
    /// RGB-D initialisation uses at most this many keyframes (evenly spread), bounding memory.
    pub init_max_frames: usize,
    /// plumb-gs-train's options (`source = "train"`), as `train-gaussians --config` reads them;
    /// the initialisation is `[init]`, the rasteriser `[render.options]`.
    pub train: plumb_gs_train::TrainOptions,
}

impl Default for GaussiansStage {
    fn default() -> Self {
        Self { source: GaussianSource::Rgbd, init_max_frames: 300, train: plumb_gs_train::TrainOptions::default() }
    }
}

/// `[gaussians] source`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GaussianSource {
    Rgbd,
    Train,
    Ply,
}

/// Which rasteriser renders.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// wgpu on a hardware GPU; the CPU reference otherwise (also when the only adapter is a
    /// software one such as lavapipe, which is slower than the CPU path). `gpu` forces wgpu.
    Auto,
    Gpu,
    Cpu,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderStage {
    pub backend: Backend,
    /// Views rendered per GPU submission (and held in memory at once).
    pub batch: usize,
    /// Reject a render that keeps fewer keypoints with trustworthy 3D points than this.
    pub min_keypoints: usize,
    pub options: RenderOptions,
}

impl Default for RenderStage {
    fn default() -> Self {
        Self { backend: Backend::Auto, batch: 4, min_keypoints: 50, options: RenderOptions::default() }
    }
}

/// ALIKED extraction on keyframes and renders.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FeatureStage {
    /// ALIKED variant (aliked-n16, aliked-t16, aliked-n32, aliked-n16rot).
    pub model: String,
    /// Keep detections with a score above this.
    pub detection_threshold: f32,
    /// At most this many keypoints per view (the best by score).
    pub max_keypoints: usize,
    /// NMS radius in pixels.
    pub nms_radius: usize,
    /// ONNX Runtime intra-op threads.
    pub threads: usize,
}

/// What ALIKED computes: the bundle's typed feature settings (metadata `features`), which
/// every view stage's slice holds, so the runtime describes queries as the references were.
pub type Extraction = plumb_bundle::contract::FeatureSettings;

impl FeatureStage {
    /// The settings that change the features (not `threads`, which only changes how fast).
    pub fn extraction(&self) -> Extraction {
        Extraction { model: self.model.clone(), detection_threshold: self.detection_threshold, max_keypoints: self.max_keypoints, nms_radius: self.nms_radius }
    }
}

impl Default for FeatureStage {
    fn default() -> Self {
        Self { model: "aliked-n16".into(), detection_threshold: 0.2, max_keypoints: 2048, nms_radius: 2, threads: 2 }
    }
}

/// Giving keypoints 3D points.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiftOptions {
    /// Rendered depth counts only where the render's alpha is at least this.
    pub min_alpha: f32,
    /// Depth is untrustworthy at a keypoint whose 3x3 neighbourhood spans more than this
    /// fraction of its depth (an occlusion edge).
    pub max_edge_ratio: f32,
    /// Use sensor depth on keyframes where it agrees with the rendered depth.
    pub use_sensor_depth: bool,
    /// Sensor and rendered depth agree within max(abs, rel * depth).
    pub sensor_tolerance_abs_m: f32,
    pub sensor_tolerance_rel: f32,
    /// Where the sensor's depth is valid but disagrees with the rendered depth (or there is
    /// none), keep the sensor's (false: the rendered depth, or drop). Depth rendered from
    /// Gaussians initialised from RGB-D is the worse of the two on the synthetic hall (median
    /// error 15-20 cm against 0.6-3 cm); the neighbouring keyframes check the sensor instead
    /// ([`crate::build::depth_fusion`]).
    pub sensor_over_render: bool,
    /// Depth outside (min, max) is dropped.
    pub min_depth_m: f32,
    pub max_depth_m: f32,
    /// Depth at the keypoint's sub-pixel position, interpolated (in inverse depth, exact on a
    /// plane) between the four pixels around it; false: the nearest pixel's depth. On a floor
    /// seen at a grazing angle the nearest pixel is centimetres off along the ray.
    pub interpolate: bool,
}

impl Default for LiftOptions {
    fn default() -> Self {
        Self {
            min_alpha: 0.9,
            max_edge_ratio: 0.05,
            use_sensor_depth: true,
            sensor_tolerance_abs_m: 0.03,
            sensor_tolerance_rel: 0.03,
            sensor_over_render: true,
            min_depth_m: 0.1,
            max_depth_m: 50.0,
            interpolate: true,
        }
    }
}

/// How global descriptors are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GlobalMethod {
    /// VLAD over the ALIKED descriptors with a vocabulary learned from the site, PCA-whitened.
    Vlad,
    /// An ONNX global-descriptor model (`onnx_model`), e.g. a user's EigenPlaces export.
    Onnx,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RetrievalStage {
    pub method: GlobalMethod,
    /// The ONNX model file when `method = "onnx"`.
    pub onnx_model: Option<PathBuf>,
    pub vocabulary: KmeansOptions,
    pub pca: PcaOptions,
}

impl Default for RetrievalStage {
    fn default() -> Self {
        Self { method: GlobalMethod::Vlad, onnx_model: None, vocabulary: KmeansOptions::default(), pca: PcaOptions::default() }
    }
}

/// Compact encodings in the bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncodingStage {
    /// How keypoints are stored: `compact` (format 1.1, 8 bytes: 16-bit fixed-point pixel, f16
    /// depth, the world point rebuilt from the view) or `f32` (format 1.0 records, 32 bytes).
    pub keypoints: KeypointEncoding,
    /// `f32`, `f16`, `i8` (scalar rows) or `pq<m>` (product-quantised, m bytes per keypoint, with
    /// a codebook section; format 1.1).
    pub local_descriptors: LocalEncoding,
    pub global_descriptors: Encoding,
    /// SH degree kept in the compact Gaussians (at most the map's).
    pub gaussians_sh_degree: u8,
    /// Embed the LightGlue graphs (HGVL matching) next to ALIKED's.
    pub include_lightglue: bool,
    /// Keypoints a reference view keeps at most, its strongest by detection score (0: all).
    /// LightGlue sees each side's 256 best anyway (`[hgvl.lightglue] max_keypoints`).
    pub max_keypoints_per_view: usize,
}

impl EncodingStage {
    /// The per-view keypoint cap, None when views keep all their keypoints.
    pub fn keypoint_cap(&self) -> Option<usize> {
        (self.max_keypoints_per_view > 0).then_some(self.max_keypoints_per_view)
    }
}

impl Default for EncodingStage {
    fn default() -> Self {
        Self {
            keypoints: KeypointEncoding::Compact,
            // Issue 18: 64 bytes per keypoint kept HGVL recall on the hall (300 queries) and
            // kitchen50; pq32 was 1 point lower at two thresholds (ARCHITECTURE.md, bundle format).
            local_descriptors: LocalEncoding::Pq(64),
            global_descriptors: Encoding::F16,
            gaussians_sh_degree: 3,
            include_lightglue: true,
            // Issue 18: 19.0 -> 8.5 KiB per view on the hall preset (b) at equal recall (offline-builder README).
            max_keypoints_per_view: 256,
        }
    }
}

/// The bundle's keypoint encoding ([`EncodingStage::keypoints`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KeypointEncoding {
    /// `plumb_bundle::KeypointRecord` (32 bytes: f32 pixel, score, flags, f32 world point).
    F32,
    /// `plumb_bundle::CompactKeypoint` (8 bytes).
    Compact,
}

impl KeypointEncoding {
    pub fn label(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::Compact => "compact",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CacheStage {
    pub enabled: bool,
    /// Cache folder; empty = `${PLUMB_CACHE:-~/.cache/plumb}/build-cache`.
    pub dir: Option<PathBuf>,
}

impl Default for CacheStage {
    fn default() -> Self {
        Self { enabled: true, dir: None }
    }
}

/// Scene coordinate regression: the site head trained on frozen-encoder features.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScrStage {
    /// Train the head and put the SCR sections into the bundle.
    pub enabled: bool,
    /// Network input size; with `keep_aspect` the height follows the camera's aspect ratio
    /// (a 16:9 camera gets exactly `input_width` x `input_height`).
    pub input_width: usize,
    pub input_height: usize,
    pub keep_aspect: bool,
    /// With `keep_aspect`: a camera taller than `input_width` x `input_height` (4:3 against
    /// 16:9) gets that many pixels at its own aspect (416 x 312), not `input_width` and a
    /// taller input, so SCR costs the same per frame for every camera.
    pub keep_pixels: bool,
    /// Frozen encoder: the backbone of this ALIKED variant (aliked-n16, aliked-t16, ...).
    pub encoder: String,
    /// Append the backbone's stride-32 features to the stride-8 ones (more context per cell).
    pub use_s32: bool,
    /// Cells in the training buffer at most (cells per image shrink to fit).
    pub max_buffer_samples: usize,
    /// Training images at most: above it keyframes and renders are each taken at one even
    /// stride (every k-th), so a site of 29k views encodes thousands, not all, for a buffer
    /// that holds `max_buffer_samples` cells anyway.
    pub max_images: usize,
    /// Site regions of a region-coded head (k-means of the keyframe positions; the head takes
    /// the one-hot code of its camera's region, so look-alike places in different regions are
    /// told apart); 0 = no code.
    pub regions: usize,
    /// How a head with regions tells them apart: their one-hot code as extra input of one
    /// head, or one expert head per region.
    pub region_model: plumb_scr_train::RegionModel,
    /// A render's depth is a training target only where its alpha is at least this (depth is
    /// normalised by alpha, so a half-opaque trained surface still has its depth).
    pub render_min_alpha: f32,
    pub buffer: plumb_scr_train::BufferOptions,
    pub train: plumb_scr_train::TrainOptions,
}

impl Default for ScrStage {
    fn default() -> Self {
        Self {
            enabled: true,
            input_width: 480,
            input_height: 270,
            keep_aspect: true,
            keep_pixels: true,
            encoder: "aliked-n16".into(),
            use_s32: true,
            max_buffer_samples: 400_000,
            max_images: 4000,
            regions: 0,
            // Experts fit a hall's buffer to 0.21 m where a one-hot code reaches 0.34-0.60 m
            // (offline-builder/scr-train/README.md), at the same samples.
            region_model: plumb_scr_train::RegionModel::Experts,
            render_min_alpha: 0.5,
            buffer: plumb_scr_train::BufferOptions::default(),
            train: plumb_scr_train::TrainOptions::default(),
        }
    }
}

/// Sane caps on the builder's own sizes (the shared option structs state theirs in `validate()`).
pub mod limits {
    /// RGB-D initialisation frames.
    pub const INIT_FRAMES: usize = 100_000;
    pub const RENDER_BATCH: usize = 256;
    /// Keypoints per view.
    pub const KEYPOINTS: usize = 32_768;
    /// Global descriptor dimension: PCA keeps at most its input's (clusters x 128).
    pub const VLAD_PER_CLUSTER: usize = 128;
    /// SCR training cells (192 floats each).
    pub const SCR_SAMPLES: usize = 5_000_000;
    /// Distances in metres (depth ranges).
    pub const METRES: f64 = 1_000.0;
}

/// `[novel_views]` of builder.toml and configs/novel-views.toml (`prefix` = "novel_views" or "").
pub fn check_novel_views(o: &NovelViewOptions, prefix: &str) -> Validated {
    o.validate().map_err(|e| if prefix.is_empty() { e } else { e.under(prefix) })
}

/// `min < max` for a range given as two keys.
fn below(min_key: &str, min: f64, max_key: &str, max: f64) -> Validated {
    if min < max { Ok(()) } else { Err(OptionError::new(min_key, min, format!("must be below {max_key} ({max})"))) }
}

/// A retrieval option error (same shape, no geometry dependency there) under `prefix`.
fn retrieval(prefix: &str, r: Result<(), plumb_retrieval::OptionError>) -> Validated {
    r.map_err(|e| OptionError { key: e.key, value: e.value, allowed: e.allowed }.under(prefix))
}

impl BuildConfig {
    /// Reads a config file; missing keys keep their defaults, unknown keys and values out of
    /// range are errors naming the file and the dotted key.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let cfg: Self = parse_file(path)?;
        cfg.check().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(cfg)
    }

    /// What `build` and `eval` run with: the file's settings (else the defaults) and a
    /// `--renders-per-keyframe` override, checked.
    pub fn from_command_line(path: Option<&Path>, renders_per_keyframe: Option<usize>) -> anyhow::Result<Self> {
        let mut cfg = match path {
            Some(p) => Self::load(p)?,
            None => Self::default(),
        };
        if let Some(n) = renders_per_keyframe {
            cfg.novel_views.per_keyframe = n;
            cfg.check().map_err(|e| anyhow::anyhow!("--renders-per-keyframe {n}: {e}"))?;
        }
        Ok(cfg)
    }

    /// Every value in range: each shared option struct's own `validate()` (what its stage or
    /// solver refuses), the builder's own settings, and the bounds one key puts on another.
    pub fn check(&self) -> anyhow::Result<()> {
        self.validate()?;
        if self.retrieval.method == GlobalMethod::Onnx {
            let p = self.retrieval.onnx_model.as_ref().ok_or_else(|| anyhow::anyhow!("retrieval.method = \"onnx\" needs retrieval.onnx_model"))?;
            anyhow::ensure!(p.is_file(), "{}: global-descriptor model not found (retrieval.onnx_model)", p.display());
            // The switch and the file check exist so configurations can name a model; running one
            // is not built yet, and silently using VLAD instead would misreport what the bundle holds.
            anyhow::bail!("{}: retrieval.method = \"onnx\" is not supported by this build yet; use \"vlad\"", p.display());
        }
        Ok(())
    }

    /// The range checks, with dotted keys (`retrieval.pca.dimension = 100000 is out of range: ...`).
    pub fn validate(&self) -> Validated {
        if self.site.len() > 128 || self.site.chars().any(char::is_control) {
            return Err(OptionError::new("site", format!("{:?}", self.site), "must be at most 128 printable characters"));
        }
        count("gaussians.init_max_frames", self.gaussians.init_max_frames, 1, limits::INIT_FRAMES)?;
        self.gaussians.train.validate().map_err(|e| e.under("gaussians.train"))?;
        if self.gaussians.source == GaussianSource::Train && self.render.options.mip_compensation {
            return Err(OptionError::new(
                "render.options.mip_compensation",
                true,
                "must be false with gaussians.source = \"train\" (the trainer does not differentiate it)",
            ));
        }
        self.init.validate().map_err(|e| e.under("init"))?;
        check_novel_views(&self.novel_views, "novel_views")?;
        self.work_poses.validate().map_err(|e| e.under("work_poses"))?;

        let f = &self.features;
        if !plumb_features::aliked::MODELS.contains(&f.model.as_str()) {
            return Err(OptionError::new("features.model", format!("{:?}", f.model), format!("must be one of {:?}", plumb_features::aliked::MODELS)));
        }
        in_range("features.detection_threshold", f.detection_threshold, 0.0, 0.999)?;
        count("features.max_keypoints", f.max_keypoints, 1, limits::KEYPOINTS)?;
        count("features.nms_radius", f.nms_radius, 0, 16)?;
        count("features.threads", f.threads, 1, 256)?;
        // And what the runtime checks when it reads them from the bundle.
        f.extraction().validate().map_err(|e| OptionError::new("features", format!("{:?}", f.model), e))?;

        if let LocalEncoding::Pq(m) = self.encoding.local_descriptors
            && !(m.is_power_of_two() && m <= 64)
        {
            // Every ALIKED variant's descriptor length (64 or 128) must split into m sub-vectors.
            return Err(OptionError::new("encoding.local_descriptors", format!("\"pq{m}\""), "pq<m> with m one of 1, 2, 4, 8, 16, 32, 64".to_string()));
        }

        let r = &self.render;
        count("render.batch", r.batch, 1, limits::RENDER_BATCH)?;
        count("render.min_keypoints", r.min_keypoints, 0, f.max_keypoints)
            .map_err(|e| OptionError { allowed: format!("{} (features.max_keypoints)", e.allowed), ..e })?;
        r.options.validate().map_err(|e| e.under("render.options"))?;

        let l = &self.lift;
        in_range("lift.min_alpha", l.min_alpha, 0.0, 1.0)?;
        in_range("lift.max_edge_ratio", l.max_edge_ratio, 0.0, 10.0)?;
        in_range("lift.sensor_tolerance_abs_m", l.sensor_tolerance_abs_m, 0.0, 10.0)?;
        in_range("lift.sensor_tolerance_rel", l.sensor_tolerance_rel, 0.0, 1.0)?;
        in_range("lift.min_depth_m", l.min_depth_m, 0.0, limits::METRES)?;
        positive("lift.max_depth_m", l.max_depth_m, limits::METRES)?;
        below("lift.min_depth_m", l.min_depth_m as f64, "lift.max_depth_m", l.max_depth_m as f64)?;
        let f = &self.depth_fusion;
        count("depth_fusion.max_neighbours", f.max_neighbours, 1, 1000)?;
        positive("depth_fusion.max_distance_m", f.max_distance_m, limits::METRES)?;
        in_range("depth_fusion.max_angle_deg", f.max_angle_deg, 0.0, 180.0)?;
        in_range("depth_fusion.depth_sigma_at_1m", f.depth_sigma_at_1m, 0.0, 1.0)?;
        in_range("depth_fusion.depth_sigma_min_m", f.depth_sigma_min_m, 1e-4, 10.0)?;
        in_range("depth_fusion.rendered_depth_scale", f.rendered_depth_scale, 1.0, 100.0)?;
        in_range("depth_fusion.gate_sigmas", f.gate_sigmas, 0.5, 100.0)?;
        count("depth_fusion.iterations", f.iterations, 1, 100)?;
        in_range("depth_fusion.render_depth_sigma_m", f.render_depth_sigma_m, 1e-3, 10.0)?;
        count("depth_fusion.render_min_agreeing", f.render_min_agreeing, 1, 1000)?;
        in_range("depth_fusion.render_seed_min_alpha", f.render_seed_min_alpha as f64, 0.01, 1.0)?;

        let v = &self.retrieval.vocabulary;
        retrieval("retrieval.vocabulary", v.validate())?;
        count("retrieval.vocabulary.max_samples", v.max_samples, v.clusters, usize::MAX)
            .map_err(|e| OptionError { allowed: format!("must be at least retrieval.vocabulary.clusters ({})", v.clusters), ..e })?;
        let p = &self.retrieval.pca;
        retrieval("retrieval.pca", p.validate())?;
        // PCA keeps at most its input's dimension (clusters x 128, the VLAD length).
        let vlad = v.clusters * limits::VLAD_PER_CLUSTER;
        count("retrieval.pca.dimension", p.dimension, 1, vlad)
            .map_err(|e| OptionError { allowed: format!("{} (retrieval.vocabulary.clusters x 128)", e.allowed), ..e })?;

        count("encoding.gaussians_sh_degree", self.encoding.gaussians_sh_degree as usize, 0, 3)?;
        count("encoding.max_keypoints_per_view", self.encoding.max_keypoints_per_view, 0, limits::KEYPOINTS)?;
        self.validate_scr()
    }

    fn validate_scr(&self) -> Validated {
        let s = &self.scr;
        count("scr.input_width", s.input_width, 32, 4096)?;
        count("scr.input_height", s.input_height, 32, 4096)?;
        if let Err(e) = plumb_scr::InputGeometry::new(s.input_width, s.input_height) {
            return Err(OptionError::new("scr.input_width", s.input_width, e.to_string()));
        }
        if !plumb_features::aliked::MODELS.contains(&s.encoder.as_str()) {
            return Err(OptionError::new("scr.encoder", format!("{:?}", s.encoder), format!("must be one of {:?}", plumb_features::aliked::MODELS)));
        }
        count("scr.max_buffer_samples", s.max_buffer_samples, 16, limits::SCR_SAMPLES)?;
        count("scr.max_images", s.max_images, 1, limits::SCR_SAMPLES)?;
        count("scr.regions", s.regions, 0, plumb_scr::regions::MAX_REGIONS)?;
        in_range("scr.render_min_alpha", s.render_min_alpha, 0.01, 1.0)?;
        s.buffer.validate().map_err(|e| e.under("scr.buffer"))?;
        s.train.validate().map_err(|e| e.under("scr.train"))
    }
}

/// Reads configs/novel-views.toml-style files (plumb-gaussians `NovelViewOptions`), as strictly
/// as builder.toml: unknown keys and values out of range name the file and the key.
pub fn load_novel_views(path: &Path) -> anyhow::Result<NovelViewOptions> {
    let o: NovelViewOptions = parse_file(path)?;
    check_novel_views(&o, "").map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(o)
}

/// Deserialises a TOML file; a parse or type error names the file and the dotted key.
fn parse_file<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    toml::from_str(&text).map_err(|e| {
        let at = e.span().and_then(|s| key_at(&text, s.start));
        let msg = e.message().trim().replace('\n', " ");
        match at {
            Some(key) if !msg.contains(&key) => anyhow::anyhow!("{}: {key}: {msg}", path.display()),
            _ => anyhow::anyhow!("{}: {msg}", path.display()),
        }
    })
}

/// The dotted key of the `key = value` line (or `[table]` header) holding byte `offset`.
fn key_at(text: &str, offset: usize) -> Option<String> {
    let offset = offset.min(text.len());
    let start = text[..offset].rfind('\n').map_or(0, |i| i + 1);
    let line = text[start..].lines().next().unwrap_or("").trim();
    let header = |l: &str| l.trim().strip_prefix('[').map(|h| h.trim_start_matches('[').split(']').next().unwrap_or("").trim().to_string());
    if let Some(h) = header(line) {
        return Some(h);
    }
    let key = line.split('=').next()?.trim().trim_matches('"');
    if key.is_empty() || key.starts_with('#') {
        return None;
    }
    let table = text[..start].lines().rev().find_map(|l| header(l).filter(|_| !l.trim().starts_with('#')));
    Some(match table {
        Some(t) if !t.is_empty() => format!("{t}.{key}"),
        _ => key.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_builder_toml_is_exactly_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/builder.toml");
        let cfg = BuildConfig::load(&path).unwrap();
        assert_eq!(cfg, BuildConfig::default());
        // And every default is written in the file (no field left implicit).
        let text = std::fs::read_to_string(&path).unwrap();
        let file: toml::Table = toml::from_str(&text).unwrap();
        let defaults: toml::Table = toml::Table::try_from(BuildConfig::default()).unwrap();
        for (section, value) in &defaults {
            let Some(table) = value.as_table() else {
                assert!(file.contains_key(section), "builder.toml lacks `{section}`");
                continue;
            };
            for key in table.keys() {
                let in_file = file.get(section).and_then(|s| s.as_table()).is_some_and(|s| s.contains_key(key));
                assert!(in_file, "builder.toml lacks `{section}.{key}`");
            }
        }
    }

    #[test]
    fn the_sharp_init_preset_changes_only_the_initialisation() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sharp-init.toml");
        let cfg = BuildConfig::load(&path).unwrap();
        let init = cfg.init;
        assert!(init.free_space_noise_at_1m > 0.0 && init.max_in_plane_voxels == 1.0 && init.ball_where_normals_disagree);
        assert_eq!(BuildConfig { init: BuildConfig::default().init, ..cfg }, BuildConfig::default());
    }

    #[test]
    fn partial_files_keep_defaults_and_unknown_keys_fail() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("b.toml");
        std::fs::write(&p, "[novel_views]\nper_keyframe = 3\n[retrieval.pca]\ndimension = 32\n").unwrap();
        let cfg = BuildConfig::load(&p).unwrap();
        assert_eq!(cfg.novel_views.per_keyframe, 3);
        assert_eq!(cfg.novel_views.lateral_m, NovelViewOptions::default().lateral_m);
        assert_eq!(cfg.retrieval.pca.dimension, 32);
        assert_eq!(cfg.retrieval.pca.max_samples, PcaOptions::default().max_samples);
        std::fs::write(&p, "[render]\nbackend = \"gpu\"\nbatchh = 3\n").unwrap();
        let e = format!("{:#}", BuildConfig::load(&p).unwrap_err());
        assert!(e.contains("b.toml") && e.contains("batchh"), "{e}");
        std::fs::write(&p, "[retrieval]\nmethod = \"onnx\"\nonnx_model = \"/nonexistent/eigenplaces.onnx\"\n").unwrap();
        let e = format!("{:#}", BuildConfig::load(&p).unwrap_err());
        assert!(e.contains("/nonexistent/eigenplaces.onnx"), "{e}");
    }

    /// One key or table header of a shipped config file.
    struct Item {
        line: usize,
        /// Dotted: `retrieval.pca.dimension`, or the table's name.
        dotted: String,
        /// The key's own name (empty for a table).
        key: String,
        value: String,
        /// A commented-out optional key (`# up = [...]`).
        commented: bool,
    }

    fn walk(text: &str) -> Vec<Item> {
        let mut table = String::new();
        let mut items = Vec::new();
        for (line, raw) in text.lines().enumerate() {
            let l = raw.trim();
            if let Some(h) = l.strip_prefix('[') {
                table = h.split(']').next().unwrap().trim().to_string();
                items.push(Item { line, dotted: table.clone(), key: String::new(), value: String::new(), commented: false });
                continue;
            }
            let (body, commented) = match l.strip_prefix('#') {
                Some(b) => (b.trim(), true),
                None => (l, false),
            };
            let Some((k, v)) = body.split_once('=') else { continue };
            let k = k.trim();
            if k.is_empty() || !k.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_') {
                continue;
            }
            let value = v.split('#').next().unwrap().trim().to_string();
            let dotted = if table.is_empty() { k.to_string() } else { format!("{table}.{k}") };
            items.push(Item { line, dotted, key: k.to_string(), value, commented });
        }
        items
    }

    fn with_line(text: &str, line: usize, new: &str) -> String {
        text.lines().enumerate().map(|(i, l)| if i == line { new.to_string() } else { l.to_string() }).collect::<Vec<_>>().join("\n") + "\n"
    }

    const SHIPPED: [&str; 2] = ["builder.toml", "novel-views.toml"];

    fn shipped(name: &str) -> String {
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs").join(name)).unwrap()
    }

    /// Loads `text` as the shipped file `name` would be loaded.
    fn load_as(name: &str, text: &str, dir: &Path) -> anyhow::Result<()> {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        match name {
            "builder.toml" => BuildConfig::load(&p).map(|_| ()),
            _ => load_novel_views(&p).map(|_| ()),
        }
    }

    #[test]
    fn every_misspelt_key_of_the_shipped_configs_is_refused_naming_file_and_key() {
        let dir = tempfile::tempdir().unwrap();
        for name in SHIPPED {
            let text = shipped(name);
            load_as(name, &text, dir.path()).unwrap();
            let items = walk(&text);
            assert!(items.len() > 10, "{name}: only {} keys found", items.len());
            for it in &items {
                if it.commented {
                    // The optional keys load when uncommented as written.
                    load_as(name, &with_line(&text, it.line, &format!("{} = {}", it.key, it.value)), dir.path())
                        .unwrap_or_else(|e| panic!("{name}: uncommented {}: {e:#}", it.dotted));
                }
                let bad = if it.key.is_empty() { format!("[{}x]", it.dotted) } else { format!("{}x = {}", it.key, it.value) };
                let e = format!("{:#}", load_as(name, &with_line(&text, it.line, &bad), dir.path()).unwrap_err());
                assert!(e.contains(name) && e.contains(&format!("{}x", it.dotted)), "{name}: `{bad}` refused as: {e}");
                assert_eq!(e.lines().count(), 1, "{e}");
            }
        }
    }

    #[test]
    fn every_numeric_key_out_of_range_is_refused_naming_the_key() {
        let dir = tempfile::tempdir().unwrap();
        for name in SHIPPED {
            let text = shipped(name);
            let mut checked = 0;
            for it in walk(&text).iter().filter(|it| !it.key.is_empty() && !it.commented) {
                let is_float = it.value.parse::<f64>().is_ok() && it.value.contains('.');
                let is_int = it.value.parse::<i64>().is_ok();
                let bad: &[&str] = match (is_float, is_int) {
                    (true, _) => &["nan", "inf", "-inf", "-1.0", "1e30"],
                    (_, true) if it.key == "seed" => &["-1"],
                    (_, true) => &["-1", "9223372036854775807"],
                    _ => continue,
                };
                for v in bad {
                    let r = load_as(name, &with_line(&text, it.line, &format!("{} = {v}", it.key)), dir.path());
                    let e = format!("{:#}", r.err().unwrap_or_else(|| panic!("{name}: {} = {v} was accepted", it.dotted)));
                    assert!(e.contains(name) && e.contains(&it.dotted), "{name}: {} = {v} refused as: {e}", it.dotted);
                }
                checked += 1;
            }
            assert!(checked > 8, "{name}: only {checked} numeric keys");
        }
        // Pairs and the sizes bounded by others.
        let dir = dir.path();
        for (bad, key) in [
            ("[lift]\nmin_depth_m = 60.0\n", "lift.min_depth_m"),
            ("[init]\nmin_depth = 9.0\n", "init.min_depth"),
            ("[scr.buffer.augmentation]\nscale_min = 2.0\n", "scr.buffer.augmentation.scale_min"),
            ("[retrieval.pca]\ndimension = 100000\n", "retrieval.pca.dimension"),
            ("[retrieval.vocabulary]\nclusters = 2\n[retrieval.pca]\ndimension = 257\n", "retrieval.pca.dimension"),
            ("[render]\nmin_keypoints = 3000\n", "render.min_keypoints"),
            ("[novel_views]\nup = [0.0, 0.0, 0.0]\n", "novel_views.up"),
            ("[novel_views]\nup = [nan, 0.0, 1.0]\n", "novel_views.up"),
            ("[features]\nmodel = \"aliked-x\"\n", "features.model"),
        ] {
            let e = format!("{:#}", load_as("builder.toml", bad, dir).unwrap_err());
            assert!(e.contains("builder.toml") && e.contains(key), "{bad:?} refused as: {e}");
        }
    }

    /// Which stages read a key directly (the downstream ones follow from their upstream keys),
    /// with `gaussians.source = "train"` or not.
    fn readers(key: &str, training: bool) -> Vec<&'static str> {
        let r: &[&str] = match key {
            "site" => &["write"],
            // How often progress lines and checkpoints are written, not what is trained.
            "gaussians.train.log_every" | "gaussians.train.checkpoint_every" => &[],
            k if k.starts_with("gaussians.train.") && !training => &[],
            k if k.starts_with("gaussians.") || k.starts_with("init.") => &["gaussians"],
            // The map is trained through the rasteriser that renders it.
            k if k.starts_with("render.options.") && training => &["gaussians", "keyframes", "renders", "scr", "write"],
            k if k.starts_with("novel_views.") => &["renders"],
            // Read only with --work-poses (these keys have none).
            k if k.starts_with("work_poses.") => &[],
            // How the tools run, not what they compute; where the cache is.
            "render.backend" | "render.batch" | "features.threads" => &[],
            k if k.starts_with("cache.") => &[],
            "render.min_keypoints" => &["renders"],
            k if k.starts_with("render.options.") => &["keyframes", "renders", "scr", "write"],
            k if k.starts_with("features.") => &["keyframes", "renders", "write"],
            k if k.starts_with("lift.") => &["keyframes", "renders"],
            // Renders fuse their keypoints with the same options (the render-only ones are
            // hashed by both: a keyframe fusion of 1-2 s redone is cheaper than two sections).
            k if k.starts_with("depth_fusion.") => &["depth_fusion", "renders"],
            k if k.starts_with("retrieval.") => &["retrieval"],
            k if k.starts_with("encoding.") => &["write"],
            k if k.starts_with("scr.") => &["scr"],
            other => panic!("no readers listed for `{other}`"),
        };
        r.to_vec()
    }

    fn downstream(direct: &[&'static str]) -> std::collections::BTreeSet<&'static str> {
        let mut s: std::collections::BTreeSet<&str> = direct.iter().copied().collect();
        if s.contains("gaussians") {
            s.extend(["keyframes", "renders"]);
        }
        if s.contains("keyframes") {
            s.insert("depth_fusion");
        }
        if s.contains("keyframes") || s.contains("depth_fusion") || s.contains("renders") {
            s.extend(["retrieval", "scr"]);
        }
        if !s.is_empty() {
            s.insert("write");
        }
        s
    }

    fn changed(a: &crate::build::StageKeys, b: &crate::build::StageKeys) -> std::collections::BTreeSet<&'static str> {
        let mut s = std::collections::BTreeSet::new();
        for (name, x, y) in [
            ("gaussians", Some(a.gaussians), Some(b.gaussians)),
            ("keyframes", Some(a.keyframes), Some(b.keyframes)),
            ("depth_fusion", a.depth_fusion, b.depth_fusion),
            ("renders", Some(a.renders), Some(b.renders)),
            ("retrieval", Some(a.retrieval), Some(b.retrieval)),
            ("scr", a.scr, b.scr),
            ("write", Some(a.write), Some(b.write)),
        ] {
            if x != y {
                s.insert(name);
            }
        }
        s
    }

    /// Another valid value for a key of builder.toml.
    fn other_value(it: &Item) -> Vec<String> {
        match it.value.as_str() {
            "true" => return vec!["false".into()],
            "false" => return vec!["true".into()],
            _ => {}
        }
        match it.dotted.as_str() {
            "site" => return vec!["\"hall\"".into()],
            // Not "ply": that needs a --gaussians file (each pass resolves the source without one).
            "gaussians.source" => return vec!["\"train\"".into(), "\"rgbd\"".into()],
            "render.backend" => return vec!["\"cpu\"".into()],
            "features.model" | "scr.encoder" => return vec!["\"aliked-t16\"".into()],
            "encoding.local_descriptors" | "encoding.global_descriptors" => return vec!["\"i8\"".into()],
            "encoding.keypoints" => return vec!["\"f32\"".into()],
            "scr.region_model" => return vec!["\"one_hot\"".into()],
            "gaussians.train.exposure_gauge" => return vec!["\"mean\"".into()],
            "retrieval.method" => return vec![],
            _ => {}
        }
        if let Ok(v) = it.value.parse::<i64>() {
            return vec![(v + 1).to_string(), (v - 1).to_string()];
        }
        if let Ok(v) = it.value.parse::<f64>() {
            return [if v == 0.0 { 0.1 } else { v * 0.5 }, v * 1.1].iter().map(|x| format!("{x:?}")).collect();
        }
        // Arrays and paths (the commented optional keys).
        match it.key.as_str() {
            "up" => vec!["[0.0, -1.0, 0.0]".into()],
            _ => vec!["\"/tmp/elsewhere\"".into()],
        }
    }

    /// `text` with `dotted` set to `value`.
    fn set_key(text: &str, dotted: &str, value: &str) -> String {
        let it = walk(text).into_iter().find(|it| it.dotted == dotted).unwrap_or_else(|| panic!("no key {dotted}"));
        with_line(text, it.line, &format!("{} = {value}", it.key))
    }

    #[test]
    fn each_key_changes_exactly_the_keys_of_the_stages_that_read_it() {
        let dir = tempfile::tempdir().unwrap();
        let inputs = crate::build::cache::KeyBuilder::new("test-inputs", 1).finish();
        let encoder = crate::build::cache::KeyBuilder::new("test-encoder", 1).finish();
        let keys = |cfg: &BuildConfig, ply: bool| {
            let source = crate::build::gaussians::resolve_source(cfg.gaussians.source, ply).unwrap();
            crate::build::stage_keys(cfg, inputs, source, encoder)
        };
        let mut tried = 0;
        // As shipped (source = "rgbd"), then training: the training settings count only then.
        for training in [false, true] {
            let text = if training { set_key(&shipped("builder.toml"), "gaussians.source", "\"train\"") } else { shipped("builder.toml") };
            let p = dir.path().join("builder.toml");
            std::fs::write(&p, &text).unwrap();
            let base = BuildConfig::load(&p).unwrap();
            for it in walk(&text).iter().filter(|it| !it.key.is_empty()) {
                let cfg = other_value(it).into_iter().find_map(|v| {
                    std::fs::write(&p, with_line(&text, it.line, &format!("{} = {v}", it.key))).unwrap();
                    BuildConfig::load(&p).ok().filter(|c| *c != base)
                });
                let Some(cfg) = cfg else {
                    // The trainer does not differentiate mip compensation: refused when training.
                    let refused = it.dotted == "retrieval.method" || (training && it.dotted == "render.options.mip_compensation");
                    assert!(refused, "no other valid value found for {} (training {training})", it.dotted);
                    continue;
                };
                let expected = downstream(&readers(&it.dotted, training));
                assert_eq!(changed(&keys(&base, false), &keys(&cfg, false)), expected, "changing {} (training {training})", it.dotted);
                // With a PLY the initialisation and training settings are read by nobody (and
                // training refuses a PLY).
                if !training && cfg.gaussians.source != GaussianSource::Train {
                    let with_ply = if it.dotted.starts_with("init.") || it.dotted.starts_with("gaussians.") { Default::default() } else { expected };
                    assert_eq!(changed(&keys(&base, true), &keys(&cfg, true)), with_ply, "changing {} (with a PLY)", it.dotted);
                }
                tried += 1;
            }
        }
        assert!(tried > 150, "only {tried} keys tried");
        // Inputs and the encoder graph reach the stages that read them.
        let base = BuildConfig::default();
        let other = crate::build::cache::KeyBuilder::new("other", 1).finish();
        let (a, b) = (keys(&base, false), crate::build::stage_keys(&base, other, GaussianSource::Rgbd, encoder));
        assert_eq!(changed(&a, &b).len(), 7);
        let c = crate::build::stage_keys(&base, inputs, GaussianSource::Rgbd, other);
        assert_eq!(changed(&a, &c), ["scr", "write"].into_iter().collect());
    }

    #[test]
    fn a_bad_gaussian_source_is_one_line_naming_file_key_and_choices() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("b.toml");
        std::fs::write(&p, "[gaussians]\nsource = \"trained\"\n").unwrap();
        let e = format!("{:#}", BuildConfig::load(&p).unwrap_err());
        assert!(e.contains("b.toml") && e.contains("gaussians.source") && e.contains("trained"), "{e}");
        assert!(["rgbd", "train", "ply"].iter().all(|c| e.contains(c)), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
        // Training options are checked at load, whatever the source.
        std::fs::write(&p, "[gaussians.train]\niterations = 0\n").unwrap();
        let e = format!("{:#}", BuildConfig::load(&p).unwrap_err());
        assert!(e.contains("gaussians.train.iterations"), "{e}");
        std::fs::write(&p, "[gaussians]\nsource = \"train\"\n[render.options]\nmip_compensation = true\n").unwrap();
        let e = format!("{:#}", BuildConfig::load(&p).unwrap_err());
        assert!(e.contains("render.options.mip_compensation") && e.contains("train"), "{e}");
        // `--gaussians` means "ply" unless training; "ply" needs it.
        use crate::build::gaussians::resolve_source;
        assert_eq!(resolve_source(GaussianSource::Rgbd, true).unwrap(), GaussianSource::Ply);
        assert_eq!(resolve_source(GaussianSource::Rgbd, false).unwrap(), GaussianSource::Rgbd);
        assert_eq!(resolve_source(GaussianSource::Train, false).unwrap(), GaussianSource::Train);
        assert_eq!(resolve_source(GaussianSource::Ply, true).unwrap(), GaussianSource::Ply);
        assert!(resolve_source(GaussianSource::Ply, false).unwrap_err().to_string().contains("needs --gaussians"));
        assert!(resolve_source(GaussianSource::Train, true).unwrap_err().to_string().contains("source = \"train\""));
    }
}
