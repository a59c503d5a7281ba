//! The site head: per-cell MLP = 1x1 convolutions, `dim -> hidden (ReLU) x layers -> 3`.
//! Trained in candle as matrices on [batch, dim] rows; exported as ONNX Conv 1x1 nodes on
//! [1, dim, h, w] with the input standardisation folded into the first layer.

use candle_core::{DType, Device, Tensor, Var};
use plumb_model_export::onnx::{Attr, Dim, Elem, Graph};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::TrainError;

/// Head shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeadShape {
    /// Width of the hidden layers.
    pub hidden: usize,
    /// Hidden layers (each a 1x1 convolution + ReLU); the output layer comes on top.
    pub layers: usize,
}

impl Default for HeadShape {
    fn default() -> Self {
        Self { hidden: 128, layers: 3 }
    }
}

impl HeadShape {
    /// Every value in range; keys relative to `[scr.train.head]`.
    pub fn validate(&self) -> plumb_geometry::options::Validated {
        plumb_geometry::options::count("hidden", self.hidden, 1, 4096)?;
        plumb_geometry::options::count("layers", self.layers, 1, 16)
    }
}

/// One dense layer's parameters as plain row-major arrays (`weight` is out x in).
#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    pub inputs: usize,
    pub outputs: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// A trained head: layers in order (ReLU between them, none after the last), taking
/// raw encoder features (the standardisation is already folded in).
#[derive(Debug, Clone, PartialEq)]
pub struct TrainedHead {
    pub layers: Vec<Layer>,
}

impl TrainedHead {
    pub fn input_dim(&self) -> usize {
        self.layers[0].inputs
    }

    /// Forward pass of one feature row, in f64 (the reference the exported graph is checked against).
    pub fn forward(&self, x: &[f32]) -> [f32; 3] {
        let mut cur: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        for (k, l) in self.layers.iter().enumerate() {
            let mut next = vec![0.0f64; l.outputs];
            for (o, n) in next.iter_mut().enumerate() {
                let row = &l.weight[o * l.inputs..(o + 1) * l.inputs];
                let mut s = l.bias[o] as f64;
                for (w, v) in row.iter().zip(&cur) {
                    s += *w as f64 * v;
                }
                *n = if k + 1 < self.layers.len() { s.max(0.0) } else { s };
            }
            cur = next;
        }
        [cur[0] as f32, cur[1] as f32, cur[2] as f32]
    }

    /// The head as an ONNX model: `features` [1, dim, h, w] -> `coords` [1, 3, h, w].
    pub fn to_onnx(&self) -> Vec<u8> {
        let mut g = Graph::new();
        let dim = self.input_dim() as i64;
        let mut x = g.input("features", Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(dim), Dim::Named("h"), Dim::Named("w")]);
        for (k, l) in self.layers.iter().enumerate() {
            let w = g.f32s(&format!("layer{k}.weight"), &[l.outputs, l.inputs, 1, 1], &l.weight);
            let b = g.f32s(&format!("layer{k}.bias"), &[l.outputs], &l.bias);
            x = g.op("Conv", &[&x, &w, &b], vec![("kernel_shape", Attr::Ints(vec![1, 1]))]);
            if k + 1 < self.layers.len() {
                x = g.op("Relu", &[&x], vec![]);
            }
        }
        g.output("coords", &x, Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(3), Dim::Named("h"), Dim::Named("w")]);
        g.to_model_bytes("plumb-scr-head", "plumb SCR site head: 1x1 convolutions, normalised scene coordinates")
    }
}

/// Region experts as one ONNX model: `features` [1, dim, h, w] and `expert` (int64 [1], the
/// region) -> `coords` [1, 3, h, w]. The experts' layers are stacked and the graph gathers the
/// chosen expert's weights (a few hundred kilobytes) before its 1x1 convolutions, so one
/// session serves every region and a frame pays only for the experts it tries.
pub fn experts_to_onnx(experts: &[TrainedHead]) -> Result<Vec<u8>, TrainError> {
    let Some(first) = experts.first() else {
        return Err(TrainError::BadInput("no experts to export".into()));
    };
    let shape: Vec<(usize, usize)> = first.layers.iter().map(|l| (l.outputs, l.inputs)).collect();
    if let Some(k) = experts.iter().position(|e| e.layers.iter().map(|l| (l.outputs, l.inputs)).collect::<Vec<_>>() != shape) {
        return Err(TrainError::BadInput(format!("expert {k} has other layer shapes than expert 0")));
    }
    let count = experts.len();
    let mut g = Graph::new();
    let dim = first.input_dim() as i64;
    let mut x = g.input("features", Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(dim), Dim::Named("h"), Dim::Named("w")]);
    let expert = g.input("expert", Elem::I64, vec![Dim::Fixed(1)]);
    for (k, &(o, i)) in shape.iter().enumerate() {
        let w: Vec<f32> = experts.iter().flat_map(|e| e.layers[k].weight.iter().copied()).collect();
        let b: Vec<f32> = experts.iter().flat_map(|e| e.layers[k].bias.iter().copied()).collect();
        let w = g.f32s(&format!("layer{k}.weight"), &[count, o, i, 1, 1], &w);
        let b = g.f32s(&format!("layer{k}.bias"), &[count, o], &b);
        let w_shape = g.i64s(&[o as i64, i as i64, 1, 1]);
        let b_shape = g.i64s(&[o as i64]);
        let w = g.op("Gather", &[&w, &expert], vec![("axis", Attr::Int(0))]);
        let w = g.op("Reshape", &[&w, &w_shape], vec![]);
        let b = g.op("Gather", &[&b, &expert], vec![("axis", Attr::Int(0))]);
        let b = g.op("Reshape", &[&b, &b_shape], vec![]);
        x = g.op("Conv", &[&x, &w, &b], vec![("kernel_shape", Attr::Ints(vec![1, 1]))]);
        if k + 1 < shape.len() {
            x = g.op("Relu", &[&x], vec![]);
        }
    }
    g.output("coords", &x, Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(3), Dim::Named("h"), Dim::Named("w")]);
    Ok(g.to_model_bytes("plumb-scr-experts", &format!("plumb SCR site head: {count} region experts of 1x1 convolutions, normalised scene coordinates")))
}

/// The head's variables while training (on standardised inputs).
pub(crate) struct CandleHead {
    pub weights: Vec<Var>,
    pub biases: Vec<Var>,
}

impl CandleHead {
    /// Kaiming-uniform weights, small biases, from `seed`; the output layer starts near 0
    /// (the normalised scene centre).
    pub fn new(dim: usize, shape: HeadShape, seed: u64, dev: &Device) -> Result<Self, TrainError> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut dims = vec![dim];
        dims.extend(std::iter::repeat_n(shape.hidden, shape.layers));
        dims.push(3);
        let (mut weights, mut biases) = (Vec::new(), Vec::new());
        for (k, pair) in dims.windows(2).enumerate() {
            let (i, o) = (pair[0], pair[1]);
            let last = k + 2 == dims.len();
            let bound = if last { (1.0 / i as f64).sqrt() * 0.1 } else { (6.0 / i as f64).sqrt() };
            let w: Vec<f32> = (0..i * o).map(|_| rng.random_range(-bound..bound) as f32).collect();
            weights.push(Var::from_tensor(&Tensor::from_vec(w, (o, i), dev)?)?);
            biases.push(Var::from_tensor(&Tensor::zeros(o, DType::F32, dev)?)?);
        }
        Ok(Self { weights, biases })
    }

    pub fn vars(&self) -> Vec<Var> {
        self.weights.iter().chain(&self.biases).cloned().collect()
    }

    /// [batch, dim] -> [batch, 3].
    pub fn forward(&self, x: &Tensor) -> Result<Tensor, TrainError> {
        let mut h = x.clone();
        let n = self.weights.len();
        for (k, (w, b)) in self.weights.iter().zip(&self.biases).enumerate() {
            h = h.matmul(&w.as_tensor().t()?)?.broadcast_add(b.as_tensor())?;
            if k + 1 < n {
                h = h.relu()?;
            }
        }
        Ok(h)
    }

    /// The layers with the input standardisation `(x - mean) / std` folded into the first.
    pub fn export(&self, mean: &[f32], std: &[f32]) -> Result<TrainedHead, TrainError> {
        let mut layers = Vec::new();
        for (k, (w, b)) in self.weights.iter().zip(&self.biases).enumerate() {
            let (o, i) = w.as_tensor().dims2()?;
            let mut weight: Vec<f32> = w.as_tensor().flatten_all()?.to_vec1()?;
            let mut bias: Vec<f32> = b.as_tensor().to_vec1()?;
            if k == 0 {
                for r in 0..o {
                    let row = &mut weight[r * i..(r + 1) * i];
                    let mut shift = 0.0f64;
                    for c in 0..i {
                        row[c] /= std[c];
                        shift += row[c] as f64 * mean[c] as f64;
                    }
                    bias[r] -= shift as f32;
                }
            }
            layers.push(Layer { inputs: i, outputs: o, weight, bias });
        }
        Ok(TrainedHead { layers })
    }
}
