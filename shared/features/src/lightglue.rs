//! LightGlue for ALIKED features: one ONNX Runtime session per stage (encode, each layer,
//! each layer's assignment head); the loop between them runs here, with the reference's
//! early stopping (depth confidence) and point pruning (width confidence).

use ort::session::Session;
use ort::value::Tensor;

use crate::error::{FeaturesError, Result, ort_err};
use crate::runtime::{self, SessionOptions};
use crate::store::{CacheStore, ModelStore};

const DIM: usize = 256;
const HEAD_DIM: usize = 64;

/// Matcher settings; the defaults are the reference's.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct LightGlueOptions {
    /// Stop when more than this fraction of points is confident (<= 0: run every layer).
    pub depth_confidence: f32,
    /// Prune points whose matchability is below 1 - this (<= 0: never prune).
    pub width_confidence: f32,
    /// Minimum matching score of a kept match.
    pub filter_threshold: f32,
    /// Layers to run at most (1..=9); fewer trades accuracy for a fixed, shorter time.
    pub n_layers: usize,
    pub session: SessionOptions,
}

impl Default for LightGlueOptions {
    fn default() -> Self {
        Self { depth_confidence: 0.95, width_confidence: 0.99, filter_threshold: 0.1, n_layers: 9, session: SessionOptions::default() }
    }
}

impl LightGlueOptions {
    /// All layers on all points, no early stopping or pruning.
    pub fn non_adaptive() -> Self {
        Self { depth_confidence: -1.0, width_confidence: -1.0, ..Self::default() }
    }
}

/// One side of a pair: keypoints in pixels (pixel-centre convention), their 128-d
/// descriptors (row-major) and the image size used to normalise the keypoints.
#[derive(Debug, Clone, Copy)]
pub struct MatchInput<'a> {
    pub keypoints: &'a [[f32; 2]],
    pub descriptors: &'a [f32],
    pub width: usize,
    pub height: usize,
}

impl<'a> From<&'a crate::aliked::Features> for MatchInput<'a> {
    fn from(f: &'a crate::aliked::Features) -> Self {
        Self { keypoints: &f.keypoints, descriptors: &f.descriptors, width: f.width, height: f.height }
    }
}

/// Matches between two keypoint sets.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Matches {
    /// (index into A, index into B), ascending in A.
    pub matches: Vec<[usize; 2]>,
    pub scores: Vec<f32>,
    /// Transformer layers run (LightGlue; 0 for other matchers).
    pub layers_run: usize,
}

/// The reference's per-layer confidence threshold 0.8 + 0.1 exp(-4 i / n), clipped to [0, 1].
pub fn confidence_threshold(layer: usize, n_layers: usize) -> f32 {
    (0.8 + 0.1 * (-4.0 * layer as f64 / n_layers as f64).exp()).clamp(0.0, 1.0) as f32
}

/// Per-image state through the layers.
struct Side {
    desc: Vec<f32>,
    cos: Vec<f32>,
    sin: Vec<f32>,
    /// Original index of each remaining point.
    index: Vec<usize>,
}

impl Side {
    fn len(&self) -> usize {
        self.index.len()
    }

    fn keep(&mut self, keep: &[bool]) {
        let gather = |v: &[f32], d: usize| -> Vec<f32> { v.chunks_exact(d).zip(keep).filter(|(_, k)| **k).flat_map(|(r, _)| r.iter().copied()).collect() };
        self.desc = gather(&self.desc, DIM);
        self.cos = gather(&self.cos, HEAD_DIM);
        self.sin = gather(&self.sin, HEAD_DIM);
        self.index = self.index.iter().zip(keep).filter(|(_, k)| **k).map(|(i, _)| *i).collect();
    }
}

fn tensor(shape: Vec<i64>, data: Vec<f32>) -> Result<Tensor<f32>> {
    Tensor::from_array((shape, data)).map_err(ort_err("creating a LightGlue input"))
}

/// LightGlue (ALIKED weights).
pub struct LightGlue {
    opts: LightGlueOptions,
    encode: Session,
    layers: Vec<Session>,
    assign: Vec<Session>,
}

impl LightGlue {
    /// Opens the provisioned LightGlue graphs.
    pub fn new(opts: LightGlueOptions) -> Result<Self> {
        Self::from_store(opts, &CacheStore)
    }

    /// The graphs a matcher with `n_layers` layers needs, by store name.
    pub fn graph_names(n_layers: usize) -> Vec<String> {
        let mut names = vec!["lightglue-aliked/encode.onnx".to_string()];
        for i in 0..n_layers {
            names.push(format!("lightglue-aliked/layer_{i}.onnx"));
            names.push(format!("lightglue-aliked/assign_{i}.onnx"));
        }
        names
    }

    /// Opens the LightGlue graphs from `store`.
    pub fn from_store(opts: LightGlueOptions, store: &dyn ModelStore) -> Result<Self> {
        if !(1..=9).contains(&opts.n_layers) {
            return Err(FeaturesError::InvalidInput(format!("n_layers must be 1..=9, got {}", opts.n_layers)));
        }
        runtime::init()?;
        let open = |name: String| -> Result<Session> { store.session(&format!("lightglue-aliked/{name}.onnx"), opts.session) };
        let encode = open("encode".into())?;
        let layers = (0..opts.n_layers).map(|i| open(format!("layer_{i}"))).collect::<Result<Vec<_>>>()?;
        let assign = (0..opts.n_layers).map(|i| open(format!("assign_{i}"))).collect::<Result<Vec<_>>>()?;
        Ok(Self { opts, encode, layers, assign })
    }

    pub fn options(&self) -> &LightGlueOptions {
        &self.opts
    }

    fn encode_side(&mut self, x: &MatchInput) -> Result<Side> {
        let n = x.keypoints.len();
        if x.descriptors.len() != n * 128 {
            return Err(FeaturesError::InvalidInput(format!(
                "{} descriptor values for {n} keypoints; LightGlue (ALIKED) needs 128 per keypoint",
                x.descriptors.len()
            )));
        }
        if x.width == 0 || x.height == 0 {
            return Err(FeaturesError::InvalidInput("image size must be positive".into()));
        }
        if x.keypoints.iter().flatten().chain(x.descriptors).any(|v| !v.is_finite()) {
            return Err(FeaturesError::InvalidInput("keypoints or descriptors contain NaN or infinite values".into()));
        }
        // (k - size/2) / (max(w, h)/2), as normalize_keypoints.
        let (sw, sh) = (x.width as f32, x.height as f32);
        let scale = sw.max(sh) / 2.0;
        let kn: Vec<f32> = x.keypoints.iter().flat_map(|k| [(k[0] - sw / 2.0) / scale, (k[1] - sh / 2.0) / scale]).collect();
        let out = self
            .encode
            .run(ort::inputs![
                "keypoints" => tensor(vec![1, n as i64, 2], kn)?,
                "descriptors" => tensor(vec![1, n as i64, 128], x.descriptors.to_vec())?
            ])
            .map_err(ort_err("running the LightGlue encoder"))?;
        let get = |name: &str| -> Result<Vec<f32>> { Ok(out[name].try_extract_tensor::<f32>().map_err(ort_err(format!("reading {name}")))?.1.to_vec()) };
        Ok(Side { desc: get("desc")?, cos: get("cos")?, sin: get("sin")?, index: (0..n).collect() })
    }

    /// Matches A against B.
    pub fn match_pair(&mut self, a: &MatchInput, b: &MatchInput) -> Result<Matches> {
        let (m, n) = (a.keypoints.len(), b.keypoints.len());
        let mut s0 = self.encode_side(a)?;
        let mut s1 = self.encode_side(b)?;
        if m == 0 || n == 0 {
            return Ok(Matches::default());
        }
        let n_layers = self.opts.n_layers;
        let early_stop = self.opts.depth_confidence > 0.0;
        let prune = self.opts.width_confidence > 0.0;
        let mut last = 0;
        for i in 0..n_layers {
            last = i;
            if s0.len() == 0 || s1.len() == 0 {
                break;
            }
            let (l0, l1) = (s0.len() as i64, s1.len() as i64);
            let out = self.layers[i]
                .run(ort::inputs![
                    "desc0" => tensor(vec![1, l0, DIM as i64], std::mem::take(&mut s0.desc))?,
                    "desc1" => tensor(vec![1, l1, DIM as i64], std::mem::take(&mut s1.desc))?,
                    "cos0" => tensor(vec![1, 1, l0, HEAD_DIM as i64], s0.cos.clone())?,
                    "sin0" => tensor(vec![1, 1, l0, HEAD_DIM as i64], s0.sin.clone())?,
                    "cos1" => tensor(vec![1, 1, l1, HEAD_DIM as i64], s1.cos.clone())?,
                    "sin1" => tensor(vec![1, 1, l1, HEAD_DIM as i64], s1.sin.clone())?
                ])
                .map_err(ort_err(format!("running LightGlue layer {i}")))?;
            let get = |name: &str| -> Result<Vec<f32>> { Ok(out[name].try_extract_tensor::<f32>().map_err(ort_err(format!("reading {name}")))?.1.to_vec()) };
            s0.desc = get("desc0_out")?;
            s1.desc = get("desc1_out")?;
            // No stopping or pruning after the last layer run (as the reference's last layer).
            if i + 1 == n_layers {
                continue;
            }
            let th = confidence_threshold(i, 9);
            let (c0, c1) = (get("conf0")?, get("conf1")?);
            if early_stop {
                let unconfident = c0.iter().chain(&c1).filter(|&&c| c < th).count();
                let ratio_confident = 1.0 - unconfident as f32 / (m + n) as f32;
                if ratio_confident > self.opts.depth_confidence {
                    break;
                }
            }
            if prune {
                let min_match = 1.0 - self.opts.width_confidence;
                let (g0, g1) = (get("match0")?, get("match1")?);
                // Low-confidence points are never pruned (confidences exist only with early stopping).
                let keep = |g: &[f32], c: &[f32]| -> Vec<bool> { g.iter().zip(c).map(|(&g, &c)| g > min_match || (early_stop && c <= th)).collect() };
                let (keep0, keep1) = (keep(&g0, &c0), keep(&g1, &c1));
                s0.keep(&keep0);
                s1.keep(&keep1);
            }
        }
        let layers_run = last + 1;
        if s0.len() == 0 || s1.len() == 0 {
            return Ok(Matches { layers_run, ..Default::default() });
        }
        let (l0, l1) = (s0.len(), s1.len());
        let out = self.assign[last]
            .run(ort::inputs![
                "desc0" => tensor(vec![1, l0 as i64, DIM as i64], std::mem::take(&mut s0.desc))?,
                "desc1" => tensor(vec![1, l1 as i64, DIM as i64], std::mem::take(&mut s1.desc))?
            ])
            .map_err(ort_err(format!("running LightGlue assignment {last}")))?;
        let (_, scores) = out["log_assignment"].try_extract_tensor::<f32>().map_err(ort_err("reading log_assignment"))?;
        let mut result = filter_matches(scores, l0, l1, self.opts.filter_threshold);
        for mt in &mut result.matches {
            *mt = [s0.index[mt[0]], s1.index[mt[1]]];
        }
        result.layers_run = layers_run;
        Ok(result)
    }
}

/// Mutual argmax of an `m` x `n` log assignment matrix with exp(score) > `threshold`.
pub fn filter_matches(scores: &[f32], m: usize, n: usize, threshold: f32) -> Matches {
    let mut best_in_row = vec![(0usize, f32::NEG_INFINITY); m];
    let mut best_in_col = vec![(0usize, f32::NEG_INFINITY); n];
    for i in 0..m {
        for j in 0..n {
            let s = scores[i * n + j];
            if s > best_in_row[i].1 {
                best_in_row[i] = (j, s);
            }
            if s > best_in_col[j].1 {
                best_in_col[j] = (i, s);
            }
        }
    }
    let mut out = Matches::default();
    for (i, &(j, s)) in best_in_row.iter().enumerate() {
        let score = s.exp();
        if best_in_col[j].0 == i && score > threshold {
            out.matches.push([i, j]);
            out.scores.push(score);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_follow_the_reference_schedule() {
        assert!((confidence_threshold(0, 9) - 0.9).abs() < 1e-7);
        assert!((confidence_threshold(8, 9) - (0.8 + 0.1 * (-32.0f64 / 9.0).exp()) as f32).abs() < 1e-7);
    }

    #[test]
    fn filter_keeps_only_mutual_confident_maxima() {
        let l = |p: f32| p.ln();
        // rows: A0 -> B1 (mutual), A1 -> B1 and A2 -> B0 (not mutual)
        let s = [l(0.01), l(0.9), l(0.5), l(0.8), l(0.05), l(0.02)];
        let m = filter_matches(&s, 3, 2, 0.1);
        assert_eq!(m.matches, vec![[0, 1]]);
        assert!((m.scores[0] - 0.9).abs() < 1e-6);
    }
}
