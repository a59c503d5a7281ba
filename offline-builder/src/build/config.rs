//! The build configuration: typed, nested per stage, every field defaulted (configs/builder.toml
//! mirrors these defaults). A config file only names what differs; unknown keys are errors.

use std::path::{Path, PathBuf};

use anyhow::Context;
use plumb_gaussians::{InitOptions, NovelViewOptions};
use plumb_render::RenderOptions;
use plumb_retrieval::{Encoding, KmeansOptions, PcaOptions};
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
    pub render: RenderStage,
    pub features: FeatureStage,
    pub lift: LiftOptions,
    pub retrieval: RetrievalStage,
    pub encoding: EncodingStage,
    pub cache: CacheStage,
    pub scr: ScrStage,
}

/// Where the Gaussians come from when they are initialised from the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GaussiansStage {
    /// RGB-D initialisation uses at most this many keyframes (evenly spread), bounding memory.
    pub init_max_frames: usize,
}

impl Default for GaussiansStage {
    fn default() -> Self {
        Self { init_max_frames: 300 }
    }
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
    /// Depth outside (min, max) is dropped.
    pub min_depth_m: f32,
    pub max_depth_m: f32,
}

impl Default for LiftOptions {
    fn default() -> Self {
        Self {
            min_alpha: 0.9,
            max_edge_ratio: 0.05,
            use_sensor_depth: true,
            sensor_tolerance_abs_m: 0.03,
            sensor_tolerance_rel: 0.03,
            min_depth_m: 0.1,
            max_depth_m: 50.0,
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
    pub local_descriptors: Encoding,
    pub global_descriptors: Encoding,
    /// SH degree kept in the compact Gaussians (at most the map's).
    pub gaussians_sh_degree: u8,
    /// Embed the LightGlue graphs (HGVL matching) next to ALIKED's.
    pub include_lightglue: bool,
}

impl Default for EncodingStage {
    fn default() -> Self {
        Self { local_descriptors: Encoding::F16, global_descriptors: Encoding::F16, gaussians_sh_degree: 3, include_lightglue: true }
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
    /// Frozen encoder: the backbone of this ALIKED variant (aliked-n16, aliked-t16, ...).
    pub encoder: String,
    /// Append the backbone's stride-32 features to the stride-8 ones (more context per cell).
    pub use_s32: bool,
    /// Cells in the training buffer at most (cells per image shrink to fit).
    pub max_buffer_samples: usize,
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
            encoder: "aliked-n16".into(),
            use_s32: true,
            max_buffer_samples: 400_000,
            buffer: plumb_scr_train::BufferOptions::default(),
            train: plumb_scr_train::TrainOptions::default(),
        }
    }
}

impl BuildConfig {
    /// Reads a config file; missing keys keep their defaults, unknown keys are errors.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
        let cfg: Self = toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.message()))?;
        cfg.check().with_context(|| format!("{}", path.display()))?;
        Ok(cfg)
    }

    /// Range checks that serde cannot express.
    pub fn check(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.render.batch >= 1, "render.batch must be at least 1");
        anyhow::ensure!(self.features.max_keypoints >= 1, "features.max_keypoints must be at least 1");
        anyhow::ensure!(self.features.threads >= 1, "features.threads must be at least 1");
        anyhow::ensure!(self.gaussians.init_max_frames >= 1, "gaussians.init_max_frames must be at least 1");
        anyhow::ensure!(self.encoding.gaussians_sh_degree <= 3, "encoding.gaussians_sh_degree must be 0..=3");
        anyhow::ensure!(
            (0.0..=1.0).contains(&self.lift.min_alpha) && self.lift.max_edge_ratio >= 0.0 && self.lift.min_depth_m < self.lift.max_depth_m,
            "lift: min_alpha in [0, 1], max_edge_ratio >= 0 and min_depth_m < max_depth_m"
        );
        plumb_scr::InputGeometry::new(self.scr.input_width, self.scr.input_height).map_err(|e| anyhow::anyhow!("scr: {e}"))?;
        anyhow::ensure!(
            plumb_features::aliked::MODELS.contains(&self.scr.encoder.as_str()),
            "scr.encoder = {:?}: expected one of {:?}",
            self.scr.encoder,
            plumb_features::aliked::MODELS
        );
        self.scr.train.check().map_err(|e| anyhow::anyhow!("scr.train: {e}"))?;
        anyhow::ensure!(
            self.scr.max_buffer_samples >= 16 && self.scr.buffer.cells_per_image >= 1,
            "scr: max_buffer_samples >= 16 and buffer.cells_per_image >= 1"
        );
        if self.retrieval.method == GlobalMethod::Onnx {
            let p = self.retrieval.onnx_model.as_ref().ok_or_else(|| anyhow::anyhow!("retrieval.method = \"onnx\" needs retrieval.onnx_model"))?;
            anyhow::ensure!(p.is_file(), "{}: global-descriptor model not found (retrieval.onnx_model)", p.display());
            // The switch and the file check exist so configurations can name a model; running one
            // is not built yet, and silently using VLAD instead would misreport what the bundle holds.
            anyhow::bail!("{}: retrieval.method = \"onnx\" is not supported by this build yet; use \"vlad\"", p.display());
        }
        Ok(())
    }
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
}
