//! ALIKED keypoints and descriptors: the dense graph (ONNX Runtime) -> DKD (Rust) -> the
//! SDDH descriptor graph (ONNX Runtime) on the dense map, which stays inside ONNX Runtime.

use ort::session::Session;
use ort::value::Tensor;

use crate::dkd::{self, DkdOptions};
use crate::error::{FeaturesError, Result, ort_err};
use crate::image::RgbImage;
use crate::runtime::{self, SessionOptions};
use crate::store::{CacheStore, ModelStore};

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
    /// Detection again at a lower threshold when the first finds too few keypoints (None: never).
    pub sparse: Option<SparseFallback>,
    pub session: SessionOptions,
}

impl Default for AlikedOptions {
    fn default() -> Self {
        Self { model: "aliked-n16".into(), detection: DkdOptions::default(), sparse: None, session: SessionOptions::default() }
    }
}

/// For images where the detection threshold leaves few keypoints (a bare wall, a floor): the
/// same score map is thresholded again, lower. The network is not run twice; images with
/// enough keypoints are untouched, so they stay exact against the reference.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SparseFallback {
    /// Fewer keypoints than this at the detection threshold trigger the fallback.
    pub min_keypoints: usize,
    /// The lower threshold (threshold mode only; a top-k detection never falls back).
    pub threshold: f32,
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
    /// Detected at [`SparseFallback::threshold`]: the detection threshold found too few.
    pub sparse_fallback: bool,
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

/// One feature level of the dense graph: C x H x W at the padded image's scale / `stride`.
#[derive(Debug, Clone)]
pub struct Level {
    pub channels: usize,
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

/// ALIKED's dense outputs: the score map and the four feature levels the descriptor map is
/// made of (the reference's descriptor map is their bilinear (align_corners) upsampling to
/// full resolution, concatenated and L2-normalised per pixel; [`DenseMaps::descriptor_at`]
/// evaluates it at one pixel, [`DenseMaps::descriptor_map`] everywhere).
#[derive(Debug, Clone)]
pub struct DenseMaps {
    pub width: usize,
    pub height: usize,
    /// Keypoint score map, height x width, in (0, 1).
    pub score_map: Vec<f32>,
    /// Levels at strides 1, 2, 8, 32 of the padded image.
    pub levels: [Level; 4],
    /// Padding added on the left and top (the image sits at these offsets in the levels).
    pub pad_left: usize,
    pub pad_top: usize,
    pub padded_width: usize,
    pub padded_height: usize,
}

impl DenseMaps {
    /// Descriptor dimension (sum of the levels' channels).
    pub fn dim(&self) -> usize {
        self.levels.iter().map(|l| l.channels).sum()
    }

    fn view(&self) -> LevelsView<'_> {
        LevelsView {
            parts: std::array::from_fn(|i| {
                let l = &self.levels[i];
                (l.data.as_slice(), l.channels, l.height, l.width)
            }),
            hp: self.padded_height,
            wp: self.padded_width,
            top: self.pad_top,
            left: self.pad_left,
            h: self.height,
            w: self.width,
        }
    }

    /// The unit descriptor-map vector at pixel (x, y) of the image into `out` (len `dim`).
    pub fn descriptor_at(&self, x: usize, y: usize, out: &mut [f32]) -> Result<()> {
        if x >= self.width || y >= self.height || out.len() != self.dim() {
            return Err(FeaturesError::InvalidInput(format!("pixel ({x}, {y}) or buffer of {} outside the map", out.len())));
        }
        self.view().pixel(x as i64, y as i64, out);
        Ok(())
    }

    /// The whole descriptor map, dim x height x width (large: 128 x H x W floats).
    pub fn descriptor_map(&self) -> Vec<f32> {
        let (dim, n) = (self.dim(), self.width * self.height);
        let view = self.view();
        let mut map = vec![0.0f32; dim * n];
        let mut px = vec![0.0f32; dim];
        for y in 0..self.height {
            for x in 0..self.width {
                view.pixel(x as i64, y as i64, &mut px);
                for (c, v) in px.iter().enumerate() {
                    map[c * n + y * self.width + x] = *v;
                }
            }
        }
        map
    }
}

/// Borrowed levels (straight from ONNX Runtime's output buffers) and the crop window.
struct LevelsView<'a> {
    /// (data, channels, height, width) per level.
    parts: [(&'a [f32], usize, usize, usize); 4],
    hp: usize,
    wp: usize,
    top: usize,
    left: usize,
    h: usize,
    w: usize,
}

/// align_corners source coordinate of output index `i` (as torch: scale in f32, then multiply).
fn src_coord(i: usize, in_len: usize, out_len: usize) -> (usize, usize, f32) {
    if in_len == 1 || out_len == 1 {
        return (0, 0, 0.0);
    }
    let scale = (in_len - 1) as f32 / (out_len - 1) as f32;
    let src = scale * i as f32;
    let i0 = (src.floor() as usize).min(in_len - 1);
    let i1 = (i0 + 1).min(in_len - 1);
    (i0, i1, src - i0 as f32)
}

impl LevelsView<'_> {
    /// The unit descriptor at image pixel (x, y); zeros outside the image (grid_sample's
    /// zero padding). Returns whether the pixel was inside.
    fn pixel(&self, x: i64, y: i64, out: &mut [f32]) -> bool {
        if x < 0 || y < 0 || x >= self.w as i64 || y >= self.h as i64 {
            out.iter_mut().for_each(|v| *v = 0.0);
            return false;
        }
        let (py, px) = (y as usize + self.top, x as usize + self.left);
        let mut o = 0;
        for &(data, c, hl, wl) in &self.parts {
            let plane = hl * wl;
            if hl == self.hp && wl == self.wp {
                for ch in 0..c {
                    out[o + ch] = data[ch * plane + py * wl + px];
                }
            } else {
                let (y0, y1, ly) = src_coord(py, hl, self.hp);
                let (x0, x1, lx) = src_coord(px, wl, self.wp);
                let (w00, w01, w10, w11) = ((1.0 - ly) * (1.0 - lx), (1.0 - ly) * lx, ly * (1.0 - lx), ly * lx);
                for ch in 0..c {
                    let p = &data[ch * plane..(ch + 1) * plane];
                    out[o + ch] = w00 * p[y0 * wl + x0] + w01 * p[y0 * wl + x1] + w10 * p[y1 * wl + x0] + w11 * p[y1 * wl + x1];
                }
            }
            o += c;
        }
        let norm = out.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
        out.iter_mut().for_each(|v| *v /= norm);
        true
    }

    /// Bilinear sample of the descriptor map at (x, y) in image pixels, zero outside
    /// (grid_sample bilinear, zeros, align_corners), accumulated into `out`.
    fn sample(&self, x: f32, y: f32, out: &mut [f32], tmp: &mut [f32]) {
        out.iter_mut().for_each(|v| *v = 0.0);
        let (x0, y0) = (x.floor(), y.floor());
        let (ax, ay) = (x - x0, y - y0);
        for (dx, dy, wgt) in [(0, 0, (1.0 - ax) * (1.0 - ay)), (1, 0, ax * (1.0 - ay)), (0, 1, (1.0 - ax) * ay), (1, 1, ax * ay)] {
            if self.pixel(x0 as i64 + dx, y0 as i64 + dy, tmp) {
                for (o, t) in out.iter_mut().zip(tmp.iter()) {
                    *o += wgt * t;
                }
            }
        }
    }
}

/// An image padded for the network.
struct Padded {
    tensor: Tensor<f32>,
    left: usize,
    top: usize,
    wp: usize,
    hp: usize,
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
            let row = &img.data[(c * h + sy) * w..(c * h + sy + 1) * w];
            let dst = &mut data[(c * hp + y) * wp..(c * hp + y + 1) * wp];
            dst[..left].fill(row[0]);
            dst[left..left + w].copy_from_slice(row);
            dst[left + w..].fill(row[w - 1]);
        }
    }
    let tensor = Tensor::from_array((vec![1i64, 3, hp as i64, wp as i64], data)).map_err(ort_err("creating input"))?;
    Ok(Padded { tensor, left, top, wp, hp })
}

/// The ALIKED extractor (dense graph + the two descriptor-head graphs).
pub struct Aliked {
    opts: AlikedOptions,
    dense: Session,
    offsets: Session,
    descriptors: Session,
}

const LEVELS: [&str; 4] = ["x1", "x2", "x3", "x4"];

impl Aliked {
    /// Opens the provisioned graphs of `opts.model`.
    pub fn new(opts: AlikedOptions) -> Result<Self> {
        Self::from_store(opts, &CacheStore)
    }

    /// The graphs an extractor of `model` needs, by store name.
    pub fn graph_names(model: &str) -> Vec<String> {
        ["dense", "sddh_offsets", "sddh_descriptors"].iter().map(|p| format!("{model}.{p}.onnx")).collect()
    }

    /// Opens the graphs of `opts.model` from `store`.
    pub fn from_store(opts: AlikedOptions, store: &dyn ModelStore) -> Result<Self> {
        if !MODELS.contains(&opts.model.as_str()) {
            return Err(FeaturesError::UnknownModel(opts.model.clone()));
        }
        runtime::init()?;
        let names = Self::graph_names(&opts.model);
        let dense = store.session(&names[0], opts.session)?;
        let offsets = store.session(&names[1], opts.session)?;
        let descriptors = store.session(&names[2], opts.session)?;
        Ok(Self { opts, dense, offsets, descriptors })
    }

    pub fn options(&self) -> &AlikedOptions {
        &self.opts
    }

    /// The dense score map and feature levels of `img` (copied out).
    pub fn dense_maps(&mut self, img: &RgbImage) -> Result<DenseMaps> {
        let p = pad_image(img)?;
        let out = self.dense.run(ort::inputs!["image" => p.tensor]).map_err(ort_err("running the ALIKED dense graph"))?;
        let (_, score) = out["score_map"].try_extract_tensor::<f32>().map_err(ort_err("reading score_map"))?;
        let mut levels = Vec::new();
        for name in LEVELS {
            let (s, d) = out[name].try_extract_tensor::<f32>().map_err(ort_err(format!("reading {name}")))?;
            levels.push(Level { channels: s[1] as usize, height: s[2] as usize, width: s[3] as usize, data: d.to_vec() });
        }
        Ok(DenseMaps {
            width: img.width,
            height: img.height,
            score_map: crop(score, p.wp, p.left, p.top, img.width, img.height),
            levels: levels.try_into().expect("four levels"),
            pad_left: p.left,
            pad_top: p.top,
            padded_width: p.wp,
            padded_height: p.hp,
        })
    }

    /// Keypoints, scores and descriptors of `img`, as the reference `extract(img, resize=None)`.
    pub fn extract(&mut self, img: &RgbImage) -> Result<Features> {
        let (w, h) = (img.width, img.height);
        let p = pad_image(img)?;
        let out = self.dense.run(ort::inputs!["image" => p.tensor]).map_err(ort_err("running the ALIKED dense graph"))?;
        let (_, score_padded) = out["score_map"].try_extract_tensor::<f32>().map_err(ort_err("reading score_map"))?;
        let score = crop(score_padded, p.wp, p.left, p.top, w, h);
        let mut det = dkd::detect(&score, w, h, &self.opts.detection);
        let mut sparse_fallback = false;
        if let Some(s) = self.opts.sparse
            && self.opts.detection.top_k.is_none()
            && s.threshold < self.opts.detection.threshold
            && det.normalized.len() < s.min_keypoints
        {
            det = dkd::detect(&score, w, h, &DkdOptions { threshold: s.threshold, ..self.opts.detection });
            sparse_fallback = true;
        }
        let mut parts: Vec<(&[f32], usize, usize, usize)> = Vec::new();
        for name in LEVELS {
            let (s, d) = out[name].try_extract_tensor::<f32>().map_err(ort_err(format!("reading {name}")))?;
            parts.push((d, s[1] as usize, s[2] as usize, s[3] as usize));
        }
        let view = LevelsView { parts: [parts[0], parts[1], parts[2], parts[3]], hp: p.hp, wp: p.wp, top: p.top, left: p.left, h, w };
        let dim: usize = parts.iter().map(|p| p.1).sum();
        let n = det.normalized.len();
        let wh = [(w - 1) as f32, (h - 1) as f32];
        let mut features = Features { width: w, height: h, dim, sparse_fallback, ..Default::default() };
        if n == 0 {
            return Ok(features);
        }

        // SDDH step 1: the 3x3 descriptor-map patch at each keypoint -> sampling offsets.
        let kpts: Vec<[f32; 2]> = det.normalized.iter().map(|nk| [(nk[0] / 2.0 + 0.5) * wh[0], (nk[1] / 2.0 + 0.5) * wh[1]]).collect();
        let mut patches = vec![0.0f32; n * dim * PATCH * PATCH];
        let mut px = vec![0.0f32; dim];
        for (k, kp) in kpts.iter().enumerate() {
            // corner = long(long(kpt) - ps/2 + 1), clamped so the patch stays inside.
            let corner = |v: f32, size: usize| -> usize {
                let c = ((v as i64) as f32 - PATCH as f32 / 2.0 + 1.0) as i64;
                c.clamp(0, size as i64 - 1 - PATCH as i64) as usize
            };
            let (cx, cy) = (corner(kp[0], w), corner(kp[1], h));
            for a in 0..PATCH {
                for b in 0..PATCH {
                    view.pixel((cx + b) as i64, (cy + a) as i64, &mut px);
                    for (c, v) in px.iter().enumerate() {
                        patches[((k * dim + c) * PATCH + a) * PATCH + b] = *v;
                    }
                }
            }
        }
        let patches = Tensor::from_array((vec![n as i64, dim as i64, PATCH as i64, PATCH as i64], patches)).map_err(ort_err("creating patches"))?;
        let off_out = self.offsets.run(ort::inputs!["patches" => patches]).map_err(ort_err("running the SDDH offsets"))?;
        let (off_shape, offsets) = off_out["offsets"].try_extract_tensor::<f32>().map_err(ort_err("reading offsets"))?;
        let m = off_shape[1] as usize / 2;

        // Sample the descriptor map at keypoint + offset (clamped to +-max(h, w)/4).
        let max_off = w.max(h) as f32 / 4.0;
        let mut samples = vec![0.0f32; n * m * dim];
        let mut tmp = vec![0.0f32; dim];
        for (k, kp) in kpts.iter().enumerate() {
            for j in 0..m {
                let ox = offsets[k * 2 * m + j].clamp(-max_off, max_off);
                let oy = offsets[k * 2 * m + m + j].clamp(-max_off, max_off);
                // Through [-1, 1] and back, as grid_sample(align_corners=True) does.
                let gx = 2.0 * (kp[0] + ox) / wh[0] - 1.0;
                let gy = 2.0 * (kp[1] + oy) / wh[1] - 1.0;
                let (sx, sy) = ((gx + 1.0) / 2.0 * wh[0], (gy + 1.0) / 2.0 * wh[1]);
                view.sample(sx, sy, &mut samples[(k * m + j) * dim..(k * m + j + 1) * dim], &mut tmp);
            }
        }
        drop(off_out);
        let samples = Tensor::from_array((vec![n as i64, m as i64, dim as i64], samples)).map_err(ort_err("creating samples"))?;
        let desc_out = self.descriptors.run(ort::inputs!["samples" => samples]).map_err(ort_err("running the SDDH descriptor graph"))?;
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

/// The `w` x `h` window at (left, top) of a padded map `wp` wide.
fn crop(padded: &[f32], wp: usize, left: usize, top: usize, w: usize, h: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        out.extend_from_slice(&padded[(top + y) * wp + left..(top + y) * wp + left + w]);
    }
    out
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
        Self::from_store(model, session, &CacheStore)
    }

    /// The graph name of `model`'s backbone in a [`ModelStore`].
    pub fn graph_name(model: &str) -> String {
        format!("{model}.backbone.onnx")
    }

    pub fn from_store(model: &str, session: SessionOptions, store: &dyn ModelStore) -> Result<Self> {
        if !MODELS.contains(&model) {
            return Err(FeaturesError::UnknownModel(model.to_string()));
        }
        runtime::init()?;
        Ok(Self { session: store.session(&Self::graph_name(model), session)? })
    }

    pub fn run(&mut self, img: &RgbImage) -> Result<BackboneFeatures> {
        if !img.width.is_multiple_of(PAD_TO) || !img.height.is_multiple_of(PAD_TO) || img.width == 0 || img.height == 0 {
            return Err(FeaturesError::InvalidInput(format!("backbone input {}x{} is not a positive multiple of {PAD_TO}", img.width, img.height)));
        }
        if img.data.len() != 3 * img.width * img.height || img.data.iter().any(|v| !v.is_finite()) {
            return Err(FeaturesError::InvalidInput("image data has the wrong size or non-finite values".into()));
        }
        let t = Tensor::from_array((vec![1i64, 3, img.height as i64, img.width as i64], img.data.clone())).map_err(ort_err("creating input"))?;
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
