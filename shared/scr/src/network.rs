//! The two ONNX Runtime sessions of SCR, each on a fixed input size with its input and output
//! tensors allocated once and bound (ort `IoBinding`): the run writes straight into them.
//!
//! - [`Encoder`]: the scene-agnostic frozen encoder, ALIKED-n16's backbone (blocks 1-4):
//!   `image` [1,3,H,W] -> `features_s8` [1,64,H/8,W/8] and `features_s32` [1,128,H/32,W/32].
//!   [`Encoder::assemble`] builds the head's input per stride-8 cell: the s8 features, and
//!   (with `with_s32`) the s32 features of the cell's 4x4 block appended (nearest upsampling),
//!   which adds the wider context the stride-8 block alone lacks.
//! - [`Head`]: the site's 1x1-convolution head: `features` [1,C,h,w] -> `coords` [1,3,h,w],
//!   scene coordinates normalised by the bundle's `ScrNormalisation`; a region-experts graph
//!   also takes `expert` (int64 [1]): which region's head to run.

use ort::memory::Allocator;
use ort::session::{IoBinding, Session};
use ort::value::Tensor;
use plumb_features::{SessionOptions, runtime};

use crate::error::{Result, ScrError, ort_err};
use crate::input::{InputGeometry, STRIDE};

/// Channel count of a graph's input / output `name` (its dimension 1), checked to be fixed.
fn channels(session: &Session, graph: &'static str, name: &str, input: bool) -> Result<usize> {
    let list = if input { session.inputs() } else { session.outputs() };
    let outlet = list
        .iter()
        .find(|o| o.name() == name)
        .ok_or_else(|| ScrError::Graph { graph, what: format!("no {} named `{name}`", if input { "input" } else { "output" }) })?;
    let shape = outlet.dtype().tensor_shape().ok_or_else(|| ScrError::Graph { graph, what: format!("`{name}` is not a tensor") })?;
    match shape.get(1) {
        Some(&c) if shape.len() == 4 && c > 0 => Ok(c as usize),
        _ => Err(ScrError::Graph { graph, what: format!("`{name}` must be [1, C, H, W] with a fixed C, found {shape:?}") }),
    }
}

/// A zeroed tensor in ONNX Runtime's CPU allocator (only such tensors can be bound as outputs).
fn zeros(shape: [usize; 4], what: &'static str) -> Result<Tensor<f32>> {
    let mut t = Tensor::<f32>::new(&Allocator::default(), shape.map(|d| d as i64).to_vec()).map_err(ort_err(what))?;
    t.extract_tensor_mut().1.fill(0.0);
    Ok(t)
}

/// The frozen encoder on one fixed input size.
pub struct Encoder {
    geom: InputGeometry,
    session: Session,
    binding: IoBinding,
    image: Tensor<f32>,
    s8: Tensor<f32>,
    s32: Tensor<f32>,
    c8: usize,
    c32: usize,
}

impl Encoder {
    /// Opens the encoder graph `onnx` (ALIKED backbone ONNX bytes) for input size `geom`.
    pub fn new(onnx: &[u8], geom: InputGeometry, opts: SessionOptions) -> Result<Self> {
        let mut session = runtime::session_from_memory("scr/encoder", onnx, opts)?;
        let c8 = channels(&session, "encoder", "features_s8", false)?;
        let c32 = channels(&session, "encoder", "features_s32", false)?;
        let (hp, wp) = (geom.padded_height, geom.padded_width);
        let image = zeros([1, 3, hp, wp], "creating the encoder input")?;
        let mut s8 = zeros([1, c8, hp / STRIDE, wp / STRIDE], "creating features_s8")?;
        let mut s32 = zeros([1, c32, hp / 32, wp / 32], "creating features_s32")?;
        let mut binding = session.create_binding().map_err(ort_err("binding the encoder"))?;
        binding.bind_input("image", &image).map_err(ort_err("binding the encoder input"))?;
        binding.bind_output("features_s8", &mut s8).map_err(ort_err("binding features_s8"))?;
        binding.bind_output("features_s32", &mut s32).map_err(ort_err("binding features_s32"))?;
        // One run now: ONNX Runtime plans its memory on the first run, not on every frame.
        session.run_binding(&binding).map_err(ort_err("running the encoder"))?;
        Ok(Self { geom, session, binding, image, s8, s32, c8, c32 })
    }

    pub fn geometry(&self) -> &InputGeometry {
        &self.geom
    }

    /// The planar padded input to fill (see [`crate::input::resample`]).
    pub fn input_mut(&mut self) -> &mut [f32] {
        self.image.extract_tensor_mut().1
    }

    /// Runs the encoder on the current input.
    pub fn run(&mut self) -> Result<()> {
        let out = self.session.run_binding(&self.binding).map_err(ort_err("running the encoder"))?;
        drop(out);
        Ok(())
    }

    /// Head input channels: s8 alone, or s8 and s32.
    pub fn feature_dim(&self, with_s32: bool) -> usize {
        self.c8 + if with_s32 { self.c32 } else { 0 }
    }

    /// Stride-8 grid (rows, cols).
    pub fn grid(&self) -> (usize, usize) {
        self.geom.grid()
    }

    /// Writes the head input, planar [dim, rows, cols], into `out`.
    pub fn assemble(&self, with_s32: bool, out: &mut [f32]) -> Result<()> {
        let (rows, cols) = self.grid();
        let n = rows * cols;
        let dim = self.feature_dim(with_s32);
        if out.len() != dim * n {
            return Err(ScrError::BadInput(format!("head input buffer of {} values, expected {}", out.len(), dim * n)));
        }
        let s8 = self.s8.extract_tensor().1;
        out[..self.c8 * n].copy_from_slice(s8);
        if with_s32 {
            let s32 = self.s32.extract_tensor().1;
            let (r32, c32) = (rows / 4, cols / 4);
            for c in 0..self.c32 {
                let src = &s32[c * r32 * c32..(c + 1) * r32 * c32];
                let dst = &mut out[(self.c8 + c) * n..(self.c8 + c + 1) * n];
                for r in 0..rows {
                    let srow = &src[(r / 4) * c32..(r / 4 + 1) * c32];
                    for (col, d) in dst[r * cols..(r + 1) * cols].iter_mut().enumerate() {
                        *d = srow[col / 4];
                    }
                }
            }
        }
        Ok(())
    }
}

/// The site head on one fixed grid.
pub struct Head {
    session: Session,
    binding: IoBinding,
    input: Tensor<f32>,
    output: Tensor<f32>,
    /// The region expert input of an experts graph (int64 [1]); None: a single head.
    expert: Option<Tensor<i64>>,
    dim: usize,
}

impl Head {
    /// Opens the head graph `onnx` for a `rows` x `cols` grid.
    pub fn new(onnx: &[u8], rows: usize, cols: usize, opts: SessionOptions) -> Result<Self> {
        let mut session = runtime::session_from_memory("scr/head", onnx, opts)?;
        let dim = channels(&session, "head", "features", true)?;
        let out_c = channels(&session, "head", "coords", false)?;
        if out_c != 3 {
            return Err(ScrError::Graph { graph: "head", what: format!("`coords` has {out_c} channels, expected 3") });
        }
        let input = zeros([1, dim, rows, cols], "creating the head input")?;
        let mut output = zeros([1, 3, rows, cols], "creating the head output")?;
        let mut binding = session.create_binding().map_err(ort_err("binding the head"))?;
        binding.bind_input("features", &input).map_err(ort_err("binding the head input"))?;
        let expert = if session.inputs().iter().any(|i| i.name() == "expert") {
            let mut t = Tensor::<i64>::new(&Allocator::default(), vec![1i64]).map_err(ort_err("creating the expert input"))?;
            t.extract_tensor_mut().1[0] = 0;
            binding.bind_input("expert", &t).map_err(ort_err("binding the expert input"))?;
            Some(t)
        } else {
            None
        };
        binding.bind_output("coords", &mut output).map_err(ort_err("binding the head output"))?;
        session.run_binding(&binding).map_err(ort_err("running the head"))?;
        Ok(Self { session, binding, input, output, expert, dim })
    }

    /// Input channels the head was trained on.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Whether the graph holds one expert head per region (input `expert`).
    pub fn has_experts(&self) -> bool {
        self.expert.is_some()
    }

    /// Chooses the region expert the next run uses (experts graphs only; ignored otherwise).
    pub fn set_expert(&mut self, k: u16) {
        if let Some(t) = &mut self.expert {
            t.extract_tensor_mut().1[0] = k as i64;
        }
    }

    pub fn input_mut(&mut self) -> &mut [f32] {
        self.input.extract_tensor_mut().1
    }

    pub fn run(&mut self) -> Result<()> {
        let out = self.session.run_binding(&self.binding).map_err(ort_err("running the head"))?;
        drop(out);
        Ok(())
    }

    /// Normalised coordinates, planar [3, rows, cols].
    pub fn output(&self) -> &[f32] {
        self.output.extract_tensor().1
    }
}
