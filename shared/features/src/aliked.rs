//! ALIKED keypoints and descriptors: the dense graph (ONNX Runtime) -> DKD (Rust) -> the
//! SDDH descriptor graph (ONNX Runtime) on the dense map, which stays inside ONNX Runtime.

use ort::session::Session;
use ort::value::Tensor;

use crate::dkd::{self, DkdOptions};
use crate::error::{FeaturesError, Result, ort_err};
use crate::image::RgbImage;
use crate::locate;
use crate::runtime::{self, SessionOptions};

/// The ALIKED variants plumb provisions.
pub const MODELS: [&str; 4] = ["aliked-n16", "aliked-t16", "aliked-n32", "aliked-n16rot"];

/// Input sides are padded (replicate, centred) to a multiple of this.
const PAD_TO: usize = 32;
/// SDDH patch size.
const PATCH: usize = 3;

/// Extractor settings; the defaults are the reference's.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct AlikedOptions {
    /// One of [`MODELS`].
    pub model: String,
    pub detection: DkdOptions,
    pub session: SessionOptions,
}

impl Default for AlikedOptions {
    fn default() -> Self {
        Self { model: "aliked-n16".into(), detection: DkdOptions::default(), session: SessionOptions::default() }
    }
}

impl AlikedOptions {
    /// The reference's configuration for `max_num_keypoints` / `detection_threshold`:
    /// a positive threshold keeps peaks above it (at most `max_keypoints`, best first when
    /// cut); threshold <= 0 with `max_keypoints` takes the top k.
    pub fn with_limits(mut self, detection_threshold: f32, max_keypoints: Option<usize>) -> Self {
        self.detection.threshold = detection_threshold;
        if detection_threshold > 0.0 {
            self.detection.top_k = None;
            self.detection.max_keypoints = max_keypoints.unwrap_or(20_000);
        } else {
            self.detection.top_k = max_keypoints;
        }
        self
    }
}

/// Keypoints, scores and descriptors of one image.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Features {
    pub width: usize,
    pub height: usize,
    /// Pixel coordinates, pixel-centre convention (the top-left pixel's centre is (0, 0)).
    pub keypoints: Vec<[f32; 2]>,
    pub scores: Vec<f32>,
    /// Row-major N x `dim`, each row of unit length.
    pub descriptors: Vec<f32>,
    pub dim: usize,
}

impl Features {
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
    pub fn descriptor(&self, i: usize) -> &[f32] {
        &self.descriptors[i * self.dim..(i + 1) * self.dim]
    }
}

/// ALIKED's dense outputs at input resolution: what the sparse features are taken from.
#[derive(Debug, Clone)]
pub struct DenseMaps {
    pub width: usize,
    pub height: usize,
    /// Keypoint score map, height x width, in (0, 1).
    pub score_map: Vec<f32>,
    /// Descriptor map, dim x height x width, unit length per pixel.
    pub feature_map: Vec<f32>,
    pub dim: usize,
}

/// An image padded for the network, with the region to crop back.
struct Padded {
    tensor: Tensor<f32>,
    crop_begin: Tensor<i64>,
    crop_end: Tensor<i64>,
}

fn pad_image(img: &RgbImage) -> Result<Padded> {
    let (w, h) = (img.width, img.height);
    if w < 8 || h < 8 {
        return Err(FeaturesError::InvalidInput(format!("image {w}x{h} is smaller than 8x8")));
    }
    if img.data.len() != 3 * w * h {
        return Err(FeaturesError::InvalidInput(format!("image data has {} values, expected 3x{h}x{w}", img.data.len())));
    }
    if img.data.iter().any(|v| !v.is_finite()) {
        return Err(FeaturesError::InvalidInput("image contains NaN or infinite values".into()));
    }
    let pad = |n: usize| (PAD_TO - n % PAD_TO) % PAD_TO;
    let (pw, ph) = (pad(w), pad(h));
    let (left, top) = (pw / 2, ph / 2);
    let (wp, hp) = (w + pw, h + ph);
    let mut data = vec![0.0f32; 3 * wp * hp];
    for c in 0..3 {
        for y in 0..hp {
            let sy = y.saturating_sub(top).min(h - 1);
            for x in 0..wp {
                let sx = x.saturating_sub(left).min(w - 1);
                data[(c * hp + y) * wp + x] = img.data[(c * h + sy) * w + sx];
            }
        }
    }
    let t = |shape: Vec<i64>, v: Vec<i64>| Tensor::from_array((shape, v)).map_err(ort_err("creating input"));
    Ok(Padded {
        tensor: Tensor::from_array((vec![1i64, 3, hp as i64, wp as i64], data)).map_err(ort_err("creating input"))?,
        crop_begin: t(vec![2], vec![top as i64, left as i64])?,
        crop_end: t(vec![2], vec![(top + h) as i64, (left + w) as i64])?,
    })
}

/// The ALIKED extractor (dense + descriptor-head sessions).
pub struct Aliked {
    opts: AlikedOptions,
    dense: Session,
    sddh: Session,
}

impl Aliked {
    /// Opens the provisioned graphs of `opts.model`.
    pub fn new(opts: AlikedOptions) -> Result<Self> {
        if !MODELS.contains(&opts.model.as_str()) {
            return Err(FeaturesError::UnknownModel(opts.model.clone()));
        }
        runtime::init()?;
        let dense = runtime::session(&locate::model_file(&format!("{}.dense.onnx", opts.model))?, opts.session)?;
        let sddh = runtime::session(&locate::model_file(&format!("{}.sddh.onnx", opts.model))?, opts.session)?;
        Ok(Self { opts, dense, sddh })
    }

    pub fn options(&self) -> &AlikedOptions {
        &self.opts
    }

    /// Dense score and descriptor maps at the image's resolution (copied out).
    pub fn dense_maps(&mut self, img: &RgbImage) -> Result<DenseMaps> {
        let p = pad_image(img)?;
        let out = self
            .dense
            .run(ort::inputs!["image" => p.tensor, "crop_begin" => p.crop_begin, "crop_end" => p.crop_end])
            .map_err(ort_err("running the ALIKED dense graph"))?;
        let (_, score) = out["score_map"].try_extract_tensor::<f32>().map_err(ort_err("reading score_map"))?;
        let (shape, feat) = out["feature_map"].try_extract_tensor::<f32>().map_err(ort_err("reading feature_map"))?;
        Ok(DenseMaps {
            width: img.width,
            height: img.height,
            score_map: score.to_vec(),
            feature_map: feat.to_vec(),
            dim: shape[1] as usize,
        })
    }

    /// Keypoints, scores and descriptors of `img`, as the reference `extract(img, resize=None)`.
    pub fn extract(&mut self, img: &RgbImage) -> Result<Features> {
        let (w, h) = (img.width, img.height);
        let p = pad_image(img)?;
        let out = self
            .dense
            .run(ort::inputs!["image" => p.tensor, "crop_begin" => p.crop_begin, "crop_end" => p.crop_end])
            .map_err(ort_err("running the ALIKED dense graph"))?;
        let (_, score) = out["score_map"].try_extract_tensor::<f32>().map_err(ort_err("reading score_map"))?;
        let det = dkd::detect(score, w, h, &self.opts.detection);
        let fm_value = &out["feature_map"];
        let (shape, fm) = fm_value.try_extract_tensor::<f32>().map_err(ort_err("reading feature_map"))?;
        let dim = shape[1] as usize;
        let n = det.normalized.len();
        let wh = [(w - 1) as f32, (h - 1) as f32];
        let mut features = Features { width: w, height: h, dim, ..Default::default() };
        if n == 0 {
            return Ok(features);
        }

        // SDDH inputs: keypoints back in map pixels, and the 3x3 patch at each.
        let mut kpts = Vec::with_capacity(2 * n);
        let mut patches = vec![0.0f32; n * dim * PATCH * PATCH];
        for (k, nk) in det.normalized.iter().enumerate() {
            let px = (nk[0] / 2.0 + 0.5) * wh[0];
            let py = (nk[1] / 2.0 + 0.5) * wh[1];
            kpts.extend_from_slice(&[px, py]);
            // corner = long(long(kpt) - ps/2 + 1), clamped so the patch stays inside.
            let corner = |v: f32, size: usize| -> usize {
                let c = ((v as i64) as f32 - PATCH as f32 / 2.0 + 1.0) as i64;
                c.clamp(0, size as i64 - 1 - PATCH as i64).max(0) as usize
            };
            let (cx, cy) = (corner(px, w), corner(py, h));
            for c in 0..dim {
                for a in 0..PATCH {
                    for b in 0..PATCH {
                        patches[((k * dim + c) * PATCH + a) * PATCH + b] = fm[(c * h + cy + a) * w + cx + b];
                    }
                }
            }
        }
        let patches = Tensor::from_array((vec![n as i64, dim as i64, PATCH as i64, PATCH as i64], patches))
            .map_err(ort_err("creating patches"))?;
        let kp_t = Tensor::from_array((vec![n as i64, 2], kpts)).map_err(ort_err("creating keypoints"))?;
        let desc_out = self
            .sddh
            .run(ort::inputs!["feature_map" => fm_value, "patches" => patches, "keypoints" => kp_t])
            .map_err(ort_err("running the ALIKED descriptor head"))?;
        let (_, desc) = desc_out["descriptors"].try_extract_tensor::<f32>().map_err(ort_err("reading descriptors"))?;
        features.descriptors = desc.to_vec();
        // Output convention of the reference: wh * (n + 1) / 2, then (k + 0.5) / 1 - 0.5.
        features.keypoints = det
            .normalized
            .iter()
            .map(|nk| {
                let x = wh[0] * (nk[0] + 1.0) / 2.0;
                let y = wh[1] * (nk[1] + 1.0) / 2.0;
                [(x + 0.5) - 0.5, (y + 0.5) - 0.5]
            })
            .collect();
        features.scores = det.scores;
        Ok(features)
    }
}

/// ALIKED's backbone alone (blocks 1-4): stride-8 and stride-32 features, e.g. as an
/// encoder for scene coordinate regression. Input sides must be multiples of 32.
pub struct AlikedBackbone {
    session: Session,
}

/// Backbone feature maps (row-major C x H x W each).
#[derive(Debug, Clone)]
pub struct BackboneFeatures {
    pub s8: Vec<f32>,
    pub s8_shape: [usize; 3],
    pub s32: Vec<f32>,
    pub s32_shape: [usize; 3],
}

impl AlikedBackbone {
    pub fn new(model: &str, session: SessionOptions) -> Result<Self> {
        if !MODELS.contains(&model) {
            return Err(FeaturesError::UnknownModel(model.to_string()));
        }
        runtime::init()?;
        let session = runtime::session(&locate::model_file(&format!("{model}.backbone.onnx"))?, session)?;
        Ok(Self { session })
    }

    pub fn run(&mut self, img: &RgbImage) -> Result<BackboneFeatures> {
        if !img.width.is_multiple_of(PAD_TO) || !img.height.is_multiple_of(PAD_TO) || img.width == 0 || img.height == 0 {
            return Err(FeaturesError::InvalidInput(format!(
                "backbone input {}x{} is not a positive multiple of {PAD_TO}",
                img.width, img.height
            )));
        }
        if img.data.len() != 3 * img.width * img.height || img.data.iter().any(|v| !v.is_finite()) {
            return Err(FeaturesError::InvalidInput("image data has the wrong size or non-finite values".into()));
        }
        let t = Tensor::from_array((vec![1i64, 3, img.height as i64, img.width as i64], img.data.clone()))
            .map_err(ort_err("creating input"))?;
        let out = self.session.run(ort::inputs!["image" => t]).map_err(ort_err("running the ALIKED backbone"))?;
        let get = |name: &str| -> Result<(Vec<f32>, [usize; 3])> {
            let (s, d) = out[name].try_extract_tensor::<f32>().map_err(ort_err(format!("reading {name}")))?;
            Ok((d.to_vec(), [s[1] as usize, s[2] as usize, s[3] as usize]))
        };
        let (s8, s8_shape) = get("features_s8")?;
        let (s32, s32_shape) = get("features_s32")?;
        Ok(BackboneFeatures { s8, s8_shape, s32, s32_shape })
    }
}
