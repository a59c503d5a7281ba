//! LightGlue (Lindenberger et al. 2023) for ALIKED descriptors as ONNX graphs, one per stage,
//! so the runtime can stop early and prune points between layers exactly as the reference:
//! - `encode`: normalised keypoints + descriptors -> projected descriptors and the rotary
//!   position encoding (cos, sin), per image.
//! - `layer_i` (i = 0..n): one self + cross attention layer on a pair; for i < n-1 also the
//!   token confidence and matchability of every point (for early stopping and pruning).
//! - `assign_i`: the log assignment matrix (without dustbins) from layer i's descriptors.
//!
//! Inputs and outputs carry a leading batch dimension of 1 (one pair per run). Inside the
//! layer and assignment graphs the two images' rows are stacked, [M + N, 256]: the blocks
//! share their weights between the images, so every linear is one Gemm with its bias fused,
//! and only attention runs per image. Each attention output projection is folded into the
//! first FFN linear that alone consumes it.

use crate::ExportError;
use crate::onnx::{Attr, Dim, Elem, Graph};
use crate::pth::StateDict;

/// Layers and widths of the published ALIKED LightGlue.
pub const N_LAYERS: usize = 9;
const DIM: usize = 256;
const HEADS: usize = 4;
const HEAD_DIM: usize = DIM / HEADS;

struct W<'a> {
    sd: &'a StateDict,
}

impl W<'_> {
    fn get(&self, key: &str) -> Result<(&[usize], &[f32]), ExportError> {
        let t = self.sd.get(key).ok_or_else(|| ExportError::MissingWeight { model: "aliked_lightglue".into(), key: key.to_string() })?;
        Ok((&t.shape, &t.data))
    }
}

fn transpose(shape: &[usize], w: &[f32]) -> Vec<f32> {
    let (o, i) = (shape[0], shape[1]);
    let mut t = vec![0.0f32; o * i];
    for a in 0..o {
        for b in 0..i {
            t[b * o + a] = w[a * i + b];
        }
    }
    t
}

/// A linear layer's weights as the graphs use them: pre-transposed to [in, out], bias [out].
struct Dense {
    wt: Vec<f32>,
    bias: Vec<f32>,
    in_dim: usize,
    out_dim: usize,
}

impl Dense {
    /// A torch Linear (y = x W^T + b) under `key`, weight and bias times `scale`.
    fn from_torch(w: &W, key: &str, scale: f32) -> Result<Self, ExportError> {
        let (shape, weight) = w.get(&format!("{key}.weight"))?;
        let (_, bias) = w.get(&format!("{key}.bias"))?;
        let wt = transpose(shape, weight).into_iter().map(|v| v * scale).collect();
        Ok(Self { wt, bias: bias.iter().map(|v| v * scale).collect(), in_dim: shape[1], out_dim: shape[0] })
    }

    /// Several linears on the same input as one: their output columns side by side.
    fn side_by_side(parts: &[Dense]) -> Self {
        let in_dim = parts[0].in_dim;
        let out_dim = parts.iter().map(|p| p.out_dim).sum();
        let mut wt = Vec::with_capacity(in_dim * out_dim);
        for r in 0..in_dim {
            for p in parts {
                wt.extend_from_slice(&p.wt[r * p.out_dim..(r + 1) * p.out_dim]);
            }
        }
        Self { wt, bias: parts.iter().flat_map(|p| p.bias.iter().copied()).collect(), in_dim, out_dim }
    }
}

/// torch Linear on a batched input [B, N, in] as MatMul + Add (the encoder's).
fn linear(g: &mut Graph, w: &W, x: &str, key: &str) -> Result<String, ExportError> {
    let d = Dense::from_torch(w, key, 1.0)?;
    let wn = g.f32s(&format!("{key}.weight_t"), &[d.in_dim, d.out_dim], &d.wt);
    let bn = g.f32s(&format!("{key}.bias"), &[d.out_dim], &d.bias);
    let y = g.op("MatMul", &[x, &wn], vec![]);
    Ok(g.op("Add", &[&y, &bn], vec![]))
}

/// A stacked linear: `x` [T, in] (both images' rows) -> [T, out] as one Gemm with the bias
/// fused. Initializers are shared by name, so `name` must say what was folded in.
fn gemm(g: &mut Graph, x: &str, name: &str, d: &Dense) -> String {
    let wn = g.f32s(&format!("{name}.weight_t"), &[d.in_dim, d.out_dim], &d.wt);
    let bn = g.f32s(&format!("{name}.bias"), &[d.out_dim], &d.bias);
    g.op("Gemm", &[x, &wn, &bn], vec![])
}

/// [L, heads * 64] -> [heads, L, 64]
fn split_heads(g: &mut Graph, x: &str, heads: usize) -> String {
    let s = g.i64s(&[-1, heads as i64, HEAD_DIM as i64]);
    let x = g.op("Reshape", &[x, &s], vec![]);
    g.op("Transpose", &[&x], vec![("perm", Attr::Ints(vec![1, 0, 2]))])
}

/// [4, L, 64] -> [L, 256]
fn merge_heads(g: &mut Graph, x: &str) -> String {
    let x = g.op("Transpose", &[x], vec![("perm", Attr::Ints(vec![1, 0, 2]))]);
    let s = g.i64s(&[-1, DIM as i64]);
    g.op("Reshape", &[&x, &s], vec![])
}

/// Splits the stacked rows [M + N, d] back into the two images' [M, d] and [N, d].
fn split_rows(g: &mut Graph, x: &str, sizes: &str) -> (String, String) {
    let mut parts = g.op_n("Split", &[x, sizes], vec![("axis", Attr::Int(0))], 2);
    let b = parts.pop().expect("two parts");
    (parts.pop().expect("two parts"), b)
}

fn stack_rows(g: &mut Graph, a: &str, b: &str) -> String {
    g.op("Concat", &[a, b], vec![("axis", Attr::Int(0))])
}

fn gelu(g: &mut Graph, x: &str) -> String {
    // exact GELU: 0.5 x (1 + erf(x / sqrt 2)), in the Div form ONNX Runtime fuses to one kernel.
    let r = g.scalar(std::f32::consts::SQRT_2);
    let t = g.op("Div", &[x, &r], vec![]);
    let e = g.op("Erf", &[&t], vec![]);
    let one = g.scalar(1.0);
    let e = g.op("Add", &[&e, &one], vec![]);
    let y = g.op("Mul", &[x, &e], vec![]);
    let half = g.scalar(0.5);
    g.op("Mul", &[&y, &half], vec![])
}

/// x + ffn(cat[x, out_proj(ctx)]) on the stacked rows: Linear 512 -> LayerNorm -> GELU ->
/// Linear 256. The message projection is linear and feeds only the first FFN linear, so it
/// is folded into that linear's lower half (W1b Wo, b1 + W1b bo, computed in f64): one Gemm
/// on cat[x, ctx] instead of two, and 256 x 256 multiply-adds per point fewer.
fn ffn_residual(g: &mut Graph, w: &W, x: &str, ctx: &str, key: &str, out_key: &str) -> Result<String, ExportError> {
    let (s1, w1) = w.get(&format!("{key}.ffn.0.weight"))?; // [512 out, 512 in]
    let (_, b1) = w.get(&format!("{key}.ffn.0.bias"))?;
    let (so, wo) = w.get(&format!("{out_key}.weight"))?; // [256 out, 256 in]
    let (_, bo) = w.get(&format!("{out_key}.bias"))?;
    let (hid, cat_in, d) = (s1[0], s1[1], so[0]);
    if cat_in != 2 * d || so[1] != d {
        return Err(ExportError::WeightShape {
            model: "aliked_lightglue".into(),
            key: format!("{key}.ffn.0 / {out_key}"),
            expected: format!("[h, {}] and [{d}, {d}]", 2 * d),
        });
    }
    let mut wt = vec![0.0f32; cat_in * hid]; // [in = x (d) | ctx (d), out = hid]
    let mut bias = vec![0.0f32; hid];
    for o in 0..hid {
        let row = &w1[o * cat_in..(o + 1) * cat_in];
        for c in 0..d {
            wt[c * hid + o] = row[c];
        }
        for c in 0..d {
            let folded: f64 = (0..d).map(|k| row[d + k] as f64 * wo[k * d + c] as f64).sum();
            wt[(d + c) * hid + o] = folded as f32;
        }
        let fb: f64 = (0..d).map(|k| row[d + k] as f64 * bo[k] as f64).sum();
        bias[o] = (b1[o] as f64 + fb) as f32;
    }
    let cat = g.op("Concat", &[x, ctx], vec![("axis", Attr::Int(-1))]);
    let h = gemm(g, &cat, &format!("{key}.ffn.0+{out_key}"), &Dense { wt, bias, in_dim: cat_in, out_dim: hid });
    let (_, gamma) = w.get(&format!("{key}.ffn.1.weight"))?;
    let (_, beta) = w.get(&format!("{key}.ffn.1.bias"))?;
    let gn = g.f32s(&format!("{key}.ffn.1.weight"), &[gamma.len()], gamma);
    let bn = g.f32s(&format!("{key}.ffn.1.bias"), &[beta.len()], beta);
    let h = g.op("LayerNormalization", &[&h, &gn, &bn], vec![("axis", Attr::Int(-1)), ("epsilon", Attr::Float(1e-5))]);
    let h = gelu(g, &h);
    let h = gemm(g, &h, &format!("{key}.ffn.3"), &Dense::from_torch(w, &format!("{key}.ffn.3"), 1.0)?);
    Ok(g.op("Add", &[x, &h], vec![]))
}

fn rotate_half_matrix() -> Vec<f32> {
    // out[2i] = -x[2i+1], out[2i+1] = x[2i]  (out_j = sum_k x_k R[k][j])
    let mut r = vec![0.0f32; HEAD_DIM * HEAD_DIM];
    for i in 0..HEAD_DIM / 2 {
        r[(2 * i + 1) * HEAD_DIM + 2 * i] = -1.0;
        r[(2 * i) * HEAD_DIM + 2 * i + 1] = 1.0;
    }
    r
}

/// One image's self-attention from its rows of the stacked q|k|v projection [L, 768]:
/// rotary encoding on q and k together (t cos + rotate_half(t) sin, rotate_half as a fixed
/// 64 x 64 matmul), softmax attention, heads merged -> [L, 256].
fn self_attention(g: &mut Graph, qkv: &str, cos: &str, sin: &str, rot: &str) -> String {
    let h = split_heads(g, qkv, 3 * HEADS); // [12, L, 64]: q heads, k heads, v heads
    let split = g.i64s(&[2 * HEADS as i64, HEADS as i64]);
    let parts = g.op_n("Split", &[&h, &split], vec![("axis", Attr::Int(0))], 2);
    let flat = g.i64s(&[-1, HEAD_DIM as i64]);
    let (cos, sin) = (g.op("Reshape", &[cos, &flat], vec![]), g.op("Reshape", &[sin, &flat], vec![]));
    let a = g.op("Mul", &[&parts[0], &cos], vec![]);
    let r = g.op("MatMul", &[&parts[0], rot], vec![]);
    let b = g.op("Mul", &[&r, &sin], vec![]);
    let qk = g.op("Add", &[&a, &b], vec![]);
    let halves = g.i64s(&[HEADS as i64, HEADS as i64]);
    let qk = g.op_n("Split", &[&qk, &halves], vec![("axis", Attr::Int(0))], 2);
    let kt = g.op("Transpose", &[&qk[1]], vec![("perm", Attr::Ints(vec![0, 2, 1]))]);
    let sim = g.op("MatMul", &[&qk[0], &kt], vec![]);
    let attn = g.op("Softmax", &[&sim], vec![("axis", Attr::Int(-1))]);
    let ctx = g.op("MatMul", &[&attn, &parts[1]], vec![]);
    merge_heads(g, &ctx)
}

/// Self block on the stacked rows `x` [M + N, 256]; `sizes` = [M, N].
#[allow(clippy::too_many_arguments)]
fn self_block(g: &mut Graph, w: &W, x: &str, sizes: &str, cos: [&str; 2], sin: [&str; 2], rot: &str, key: &str) -> Result<String, ExportError> {
    // Wqkv rows are laid out [head][dim][q|k|v]; reorder the columns to [q heads | k heads |
    // v heads] so one Gemm gives all three. The attention scale 1/sqrt(head_dim) is folded
    // into the query columns: the rotary embedding is linear, so scaling before or after it
    // is the same.
    let (shape, wqkv) = w.get(&format!("{key}.Wqkv.weight"))?;
    let (_, bqkv) = w.get(&format!("{key}.Wqkv.bias"))?;
    let in_dim = shape[1];
    let out_dim = 3 * DIM;
    let q_scale = (HEAD_DIM as f32).powf(-0.5);
    let mut wt = vec![0.0f32; in_dim * out_dim];
    let mut b = vec![0.0f32; out_dim];
    for t in 0..3 {
        let sc = if t == 0 { q_scale } else { 1.0 };
        for h in 0..HEADS {
            for d in 0..HEAD_DIM {
                let src = h * HEAD_DIM * 3 + d * 3 + t;
                let dst = t * DIM + h * HEAD_DIM + d;
                for c in 0..in_dim {
                    wt[c * out_dim + dst] = wqkv[src * in_dim + c] * sc;
                }
                b[dst] = bqkv[src] * sc;
            }
        }
    }
    let qkv = gemm(g, x, &format!("{key}.Wqkv_qkv"), &Dense { wt, bias: b, in_dim, out_dim });
    let (qkv0, qkv1) = split_rows(g, &qkv, sizes);
    let ctx0 = self_attention(g, &qkv0, cos[0], sin[0], rot);
    let ctx1 = self_attention(g, &qkv1, cos[1], sin[1], rot);
    let ctx = stack_rows(g, &ctx0, &ctx1);
    ffn_residual(g, w, x, &ctx, key, &format!("{key}.out_proj"))
}

/// Cross block on the stacked rows: one similarity per head for both directions (softmax
/// over its rows for image 0, over its columns for image 1), as the reference.
fn cross_block(g: &mut Graph, w: &W, x: &str, sizes: &str, key: &str) -> Result<String, ExportError> {
    // The shared query/key projection is scaled by head_dim^-1/4 on both sides (folded in).
    let s = (HEAD_DIM as f32).powf(-0.25);
    let qk_v = Dense::side_by_side(&[Dense::from_torch(w, &format!("{key}.to_qk"), s)?, Dense::from_torch(w, &format!("{key}.to_v"), 1.0)?]);
    let qkv = gemm(g, x, &format!("{key}.to_qk_v"), &qk_v);
    let (p0, p1) = split_rows(g, &qkv, sizes);
    let halves = g.i64s(&[HEADS as i64, HEADS as i64]);
    let mut side = |p: &str| {
        let h = split_heads(g, p, 2 * HEADS); // [8, L, 64]: qk heads, v heads
        g.op_n("Split", &[&h, &halves], vec![("axis", Attr::Int(0))], 2)
    };
    let (s0, s1) = (side(&p0), side(&p1));
    let qk1t = g.op("Transpose", &[&s1[0]], vec![("perm", Attr::Ints(vec![0, 2, 1]))]);
    let sim = g.op("MatMul", &[&s0[0], &qk1t], vec![]); // [H, M, N]
    let a01 = g.op("Softmax", &[&sim], vec![("axis", Attr::Int(-1))]);
    let simt = g.op("Transpose", &[&sim], vec![("perm", Attr::Ints(vec![0, 2, 1]))]);
    let a10 = g.op("Softmax", &[&simt], vec![("axis", Attr::Int(-1))]);
    let m0 = g.op("MatMul", &[&a01, &s1[1]], vec![]);
    let m1 = g.op("MatMul", &[&a10, &s0[1]], vec![]);
    let (m0, m1) = (merge_heads(g, &m0), merge_heads(g, &m1));
    let ctx = stack_rows(g, &m0, &m1);
    ffn_residual(g, w, x, &ctx, key, &format!("{key}.to_out"))
}

fn desc_dims(n: &'static str) -> Vec<Dim> {
    vec![Dim::Fixed(1), Dim::Named(n), Dim::Fixed(DIM as i64)]
}

fn enc_dims(n: &'static str) -> Vec<Dim> {
    vec![Dim::Fixed(1), Dim::Fixed(1), Dim::Named(n), Dim::Fixed(HEAD_DIM as i64)]
}

/// `encode`: `keypoints` [B,N,2] (normalised as the reference: (k - size/2) / (max(size)/2)),
/// `descriptors` [B,N,128] -> `desc` [B,N,256], `cos`, `sin` [B,1,N,64].
pub fn encode_graph(sd: &StateDict) -> Result<Graph, ExportError> {
    let w = W { sd };
    let mut g = Graph::new();
    let k = g.input("keypoints", Elem::F32, vec![Dim::Fixed(1), Dim::Named("n"), Dim::Fixed(2)]);
    let (dshape, _) = w.get("input_proj.weight")?;
    let in_dim = dshape[1] as i64;
    let d = g.input("descriptors", Elem::F32, vec![Dim::Fixed(1), Dim::Named("n"), Dim::Fixed(in_dim)]);
    let desc = linear(&mut g, &w, &d, "input_proj")?;
    // Wr [32, 2]; repeat_interleave(2) of cos/sin == projecting with each row used twice.
    let (wr_shape, wr) = w.get("posenc.Wr.weight")?;
    let (f, m) = (wr_shape[0], wr_shape[1]);
    let mut wt = vec![0.0f32; m * 2 * f];
    for j in 0..f {
        for c in 0..m {
            wt[c * 2 * f + 2 * j] = wr[j * m + c];
            wt[c * 2 * f + 2 * j + 1] = wr[j * m + c];
        }
    }
    let wn = g.f32s("posenc.Wr.weight_t2", &[m, 2 * f], &wt);
    let p = g.op("MatMul", &[&k, &wn], vec![]);
    let ax = g.i64s(&[1]);
    let p = g.op("Unsqueeze", &[&p, &ax], vec![]);
    let cos = g.op("Cos", &[&p], vec![]);
    let sin = g.op("Sin", &[&p], vec![]);
    g.output("desc", &desc, Elem::F32, desc_dims("n"));
    g.output("cos", &cos, Elem::F32, enc_dims("n"));
    g.output("sin", &sin, Elem::F32, enc_dims("n"));
    Ok(g)
}

/// Image 0's and image 1's descriptors [1, L, 256] as one [M + N, 256] block (the blocks'
/// weights are shared, so every linear runs once on both), and `sizes` = [M, N].
fn stacked_input(g: &mut Graph, d0: &str, d1: &str) -> (String, String) {
    let flat = g.i64s(&[-1, DIM as i64]);
    let x0 = g.op("Reshape", &[d0, &flat], vec![]);
    let x1 = g.op("Reshape", &[d1, &flat], vec![]);
    let m = g.op("Shape", &[d0], vec![("start", Attr::Int(1)), ("end", Attr::Int(2))]);
    let n = g.op("Shape", &[d1], vec![("start", Attr::Int(1)), ("end", Attr::Int(2))]);
    let sizes = g.op("Concat", &[&m, &n], vec![("axis", Attr::Int(0))]);
    (stack_rows(g, &x0, &x1), sizes)
}

/// [L, d] -> [1, L, d]
fn with_batch(g: &mut Graph, x: &str, d: usize) -> String {
    let s = g.i64s(&[1, -1, d as i64]);
    g.op("Reshape", &[x, &s], vec![])
}

/// `layer_i`: `desc0` [1,M,256], `desc1` [1,N,256], `cos0`, `sin0` [1,1,M,64], `cos1`, `sin1`
/// -> `desc0_out`, `desc1_out`; for i < N_LAYERS-1 also `conf0` [1,M,1], `conf1` (token
/// confidence) and `match0` [1,M,1], `match1` (matchability), all after the sigmoid.
/// Inside, the two images' rows are stacked so each linear is one Gemm.
pub fn layer_graph(sd: &StateDict, i: usize) -> Result<Graph, ExportError> {
    let w = W { sd };
    let mut g = Graph::new();
    let d0 = g.input("desc0", Elem::F32, desc_dims("m"));
    let d1 = g.input("desc1", Elem::F32, desc_dims("n"));
    let c0 = g.input("cos0", Elem::F32, enc_dims("m"));
    let s0 = g.input("sin0", Elem::F32, enc_dims("m"));
    let c1 = g.input("cos1", Elem::F32, enc_dims("n"));
    let s1 = g.input("sin1", Elem::F32, enc_dims("n"));
    let rot = g.f32s("rotate_half", &[HEAD_DIM, HEAD_DIM], &rotate_half_matrix());
    let (x, sizes) = stacked_input(&mut g, &d0, &d1);
    let x = self_block(&mut g, &w, &x, &sizes, [&c0, &c1], [&s0, &s1], &rot, &format!("transformers.{i}.self_attn"))?;
    let y = cross_block(&mut g, &w, &x, &sizes, &format!("transformers.{i}.cross_attn"))?;
    let (y0, y1) = split_rows(&mut g, &y, &sizes);
    let (o0, o1) = (with_batch(&mut g, &y0, DIM), with_batch(&mut g, &y1, DIM));
    g.output("desc0_out", &o0, Elem::F32, desc_dims("m"));
    g.output("desc1_out", &o1, Elem::F32, desc_dims("n"));
    if i + 1 < N_LAYERS {
        // Token confidence and matchability as one 256 -> 2 Gemm on the stacked rows.
        let heads = Dense::side_by_side(&[
            Dense::from_torch(&w, &format!("token_confidence.{i}.token.0"), 1.0)?,
            Dense::from_torch(&w, &format!("log_assignment.{i}.matchability"), 1.0)?,
        ]);
        let z = gemm(&mut g, &y, &format!("heads_{i}"), &heads);
        let z = g.op("Sigmoid", &[&z], vec![]);
        let (z0, z1) = split_rows(&mut g, &z, &sizes);
        let ones = g.i64s(&[1, 1]);
        for (name, zs, n) in [("0", &z0, "m"), ("1", &z1, "n")] {
            let cm = g.op_n("Split", &[zs, &ones], vec![("axis", Attr::Int(1))], 2);
            let dims = vec![Dim::Fixed(1), Dim::Named(n), Dim::Fixed(1)];
            let conf = with_batch(&mut g, &cm[0], 1);
            let mt = with_batch(&mut g, &cm[1], 1);
            g.output(&format!("conf{name}"), &conf, Elem::F32, dims.clone());
            g.output(&format!("match{name}"), &mt, Elem::F32, dims);
        }
    }
    Ok(g)
}

/// `assign_i`: `desc0` [1,M,256], `desc1` [1,N,256] -> `log_assignment` [1,M,N]:
/// log_softmax over rows + over columns + log sigmoid of both matchabilities.
pub fn assign_graph(sd: &StateDict, i: usize) -> Result<Graph, ExportError> {
    let w = W { sd };
    let mut g = Graph::new();
    let d0 = g.input("desc0", Elem::F32, desc_dims("m"));
    let d1 = g.input("desc1", Elem::F32, desc_dims("n"));
    let key = format!("log_assignment.{i}");
    let (x, sizes) = stacked_input(&mut g, &d0, &d1);
    // Final projection (scaled by 256^-1/4 on both sides) and matchability as one Gemm.
    let s = (DIM as f32).powf(-0.25);
    let proj = Dense::side_by_side(&[Dense::from_torch(&w, &format!("{key}.final_proj"), s)?, Dense::from_torch(&w, &format!("{key}.matchability"), 1.0)?]);
    let p = gemm(&mut g, &x, &format!("{key}.final_proj+matchability"), &proj);
    let (p0, p1) = split_rows(&mut g, &p, &sizes);
    let cols = g.i64s(&[DIM as i64, 1]);
    let a = g.op_n("Split", &[&p0, &cols], vec![("axis", Attr::Int(1))], 2);
    let c = g.op_n("Split", &[&p1, &cols], vec![("axis", Attr::Int(1))], 2);
    let m1t = g.op("Transpose", &[&c[0]], vec![("perm", Attr::Ints(vec![1, 0]))]);
    let sim = g.op("MatMul", &[&a[0], &m1t], vec![]); // [M, N]
    let ls0 = g.op("LogSoftmax", &[&sim], vec![("axis", Attr::Int(1))]);
    let ls1 = g.op("LogSoftmax", &[&sim], vec![("axis", Attr::Int(0))]);
    // log sigmoid(z) = -softplus(-z)
    let logsig = |g: &mut Graph, z: &str| {
        let nz = g.op("Neg", &[z], vec![]);
        let sp = g.op("Softplus", &[&nz], vec![]);
        g.op("Neg", &[&sp], vec![])
    };
    let l0 = logsig(&mut g, &a[1]); // [M, 1]
    let l1 = logsig(&mut g, &c[1]); // [N, 1]
    let row = g.i64s(&[1, -1]);
    let l1t = g.op("Reshape", &[&l1, &row], vec![]); // [1, N]
    let s = g.op("Add", &[&ls0, &ls1], vec![]);
    let s = g.op("Add", &[&s, &l0], vec![]);
    let s = g.op("Add", &[&s, &l1t], vec![]);
    let batch = g.i64s(&[0]);
    let s = g.op("Unsqueeze", &[&s, &batch], vec![]);
    g.output("log_assignment", &s, Elem::F32, vec![Dim::Fixed(1), Dim::Named("m"), Dim::Named("n")]);
    Ok(g)
}
