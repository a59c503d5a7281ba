//! LightGlue (Lindenberger et al. 2023) for ALIKED descriptors as ONNX graphs, one per stage,
//! so the runtime can stop early and prune points between layers exactly as the reference:
//! - `encode`: normalised keypoints + descriptors -> projected descriptors and the rotary
//!   position encoding (cos, sin), per image.
//! - `layer_i` (i = 0..n): one self + cross attention layer on a pair; for i < n-1 also the
//!   token confidence and matchability of every point (for early stopping and pruning).
//! - `assign_i`: the log assignment matrix (without dustbins) from layer i's descriptors.
//!
//! All tensors carry a leading batch dimension, so equal-sized pairs can run together.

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

/// torch Linear (y = x W^T + b) as MatMul + Add with the weight pre-transposed.
fn linear(g: &mut Graph, w: &W, x: &str, key: &str, scale: f32) -> Result<String, ExportError> {
    let (shape, weight) = w.get(&format!("{key}.weight"))?;
    let mut wt = transpose(shape, weight);
    let (_, bias) = w.get(&format!("{key}.bias"))?;
    let mut b = bias.to_vec();
    if scale != 1.0 {
        wt.iter_mut().for_each(|v| *v *= scale);
        b.iter_mut().for_each(|v| *v *= scale);
    }
    // Scaled copies get their own names: initializers are shared by name.
    let suffix = if scale != 1.0 { format!("_x{scale}") } else { String::new() };
    let wn = g.f32s(&format!("{key}.weight_t{suffix}"), &[shape[1], shape[0]], &wt);
    let bn = g.f32s(&format!("{key}.bias{suffix}"), &[shape[0]], &b);
    let y = g.op("MatMul", &[x, &wn], vec![]);
    Ok(g.op("Add", &[&y, &bn], vec![]))
}

fn linear_raw(g: &mut Graph, x: &str, name: &str, wt: &[f32], in_dim: usize, out_dim: usize, b: &[f32]) -> String {
    let wn = g.f32s(&format!("{name}.weight_t"), &[in_dim, out_dim], wt);
    let bn = g.f32s(&format!("{name}.bias"), &[out_dim], b);
    let y = g.op("MatMul", &[x, &wn], vec![]);
    g.op("Add", &[&y, &bn], vec![])
}

/// [B, N, 256] -> [B, 4, N, 64]
fn split_heads(g: &mut Graph, x: &str) -> String {
    let s = g.i64s(&[0, 0, HEADS as i64, HEAD_DIM as i64]);
    let x = g.op("Reshape", &[x, &s], vec![]);
    g.op("Transpose", &[&x], vec![("perm", Attr::Ints(vec![0, 2, 1, 3]))])
}

/// [B, 4, N, 64] -> [B, N, 256]
fn merge_heads(g: &mut Graph, x: &str) -> String {
    let x = g.op("Transpose", &[x], vec![("perm", Attr::Ints(vec![0, 2, 1, 3]))]);
    let s = g.i64s(&[0, 0, DIM as i64]);
    g.op("Reshape", &[&x, &s], vec![])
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

/// x + ffn(cat[x, message]): Linear 512 -> LayerNorm -> GELU -> Linear 256.
fn ffn_residual(g: &mut Graph, w: &W, x: &str, msg: &str, key: &str) -> Result<String, ExportError> {
    let cat = g.op("Concat", &[x, msg], vec![("axis", Attr::Int(-1))]);
    let h = linear(g, w, &cat, &format!("{key}.ffn.0"), 1.0)?;
    let (_, gamma) = w.get(&format!("{key}.ffn.1.weight"))?;
    let (_, beta) = w.get(&format!("{key}.ffn.1.bias"))?;
    let gn = g.f32s(&format!("{key}.ffn.1.weight"), &[gamma.len()], gamma);
    let bn = g.f32s(&format!("{key}.ffn.1.bias"), &[beta.len()], beta);
    let h = g.op("LayerNormalization", &[&h, &gn, &bn], vec![("axis", Attr::Int(-1)), ("epsilon", Attr::Float(1e-5))]);
    let h = gelu(g, &h);
    let h = linear(g, w, &h, &format!("{key}.ffn.3"), 1.0)?;
    Ok(g.op("Add", &[x, &h], vec![]))
}

/// Rotary embedding: t * cos + rotate_half(t) * sin, rotate_half as a fixed 64x64 matmul.
fn rotary(g: &mut Graph, t: &str, cos: &str, sin: &str, rot: &str) -> String {
    let a = g.op("Mul", &[t, cos], vec![]);
    let r = g.op("MatMul", &[t, rot], vec![]);
    let b = g.op("Mul", &[&r, sin], vec![]);
    g.op("Add", &[&a, &b], vec![])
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

fn self_block(g: &mut Graph, w: &W, x: &str, cos: &str, sin: &str, rot: &str, key: &str) -> Result<String, ExportError> {
    // Wqkv rows are laid out [head][dim][q|k|v]; take out q, k and v as three linears.
    let (shape, wqkv) = w.get(&format!("{key}.Wqkv.weight"))?;
    let (_, bqkv) = w.get(&format!("{key}.Wqkv.bias"))?;
    let in_dim = shape[1];
    let mut heads = Vec::new();
    // The attention scale 1/sqrt(head_dim) is folded into the query projection: the rotary
    // embedding is linear, so scaling before or after it is the same.
    let q_scale = (HEAD_DIM as f32).powf(-0.5);
    for (t, name) in ["q", "k", "v"].iter().enumerate() {
        let sc = if t == 0 { q_scale } else { 1.0 };
        let mut wt = vec![0.0f32; in_dim * DIM];
        let mut b = vec![0.0f32; DIM];
        for h in 0..HEADS {
            for d in 0..HEAD_DIM {
                let src = h * HEAD_DIM * 3 + d * 3 + t;
                let dst = h * HEAD_DIM + d;
                for c in 0..in_dim {
                    wt[c * DIM + dst] = wqkv[src * in_dim + c] * sc;
                }
                b[dst] = bqkv[src] * sc;
            }
        }
        let y = linear_raw(g, x, &format!("{key}.W{name}"), &wt, in_dim, DIM, &b);
        heads.push(split_heads(g, &y));
    }
    let q = rotary(g, &heads[0], cos, sin, rot);
    let k = rotary(g, &heads[1], cos, sin, rot);
    let kt = g.op("Transpose", &[&k], vec![("perm", Attr::Ints(vec![0, 1, 3, 2]))]);
    let sim = g.op("MatMul", &[&q, &kt], vec![]);
    let attn = g.op("Softmax", &[&sim], vec![("axis", Attr::Int(-1))]);
    let ctx = g.op("MatMul", &[&attn, &heads[2]], vec![]);
    let ctx = merge_heads(g, &ctx);
    let msg = linear(g, w, &ctx, &format!("{key}.out_proj"), 1.0)?;
    ffn_residual(g, w, x, &msg, key)
}

fn cross_block(g: &mut Graph, w: &W, x0: &str, x1: &str, key: &str) -> Result<(String, String), ExportError> {
    // The shared query/key projection is scaled by head_dim^-1/4 on both sides (folded in).
    let s = (HEAD_DIM as f32).powf(-0.25);
    let qk0 = linear(g, w, x0, &format!("{key}.to_qk"), s)?;
    let qk1 = linear(g, w, x1, &format!("{key}.to_qk"), s)?;
    let v0 = linear(g, w, x0, &format!("{key}.to_v"), 1.0)?;
    let v1 = linear(g, w, x1, &format!("{key}.to_v"), 1.0)?;
    let qk0 = split_heads(g, &qk0);
    let qk1 = split_heads(g, &qk1);
    let v0 = split_heads(g, &v0);
    let v1 = split_heads(g, &v1);
    let qk1t = g.op("Transpose", &[&qk1], vec![("perm", Attr::Ints(vec![0, 1, 3, 2]))]);
    let sim = g.op("MatMul", &[&qk0, &qk1t], vec![]); // [B, H, M, N]
    let a01 = g.op("Softmax", &[&sim], vec![("axis", Attr::Int(-1))]);
    let simt = g.op("Transpose", &[&sim], vec![("perm", Attr::Ints(vec![0, 1, 3, 2]))]);
    let a10 = g.op("Softmax", &[&simt], vec![("axis", Attr::Int(-1))]);
    let m0 = g.op("MatMul", &[&a01, &v1], vec![]);
    let m1 = g.op("MatMul", &[&a10, &v0], vec![]);
    let m0 = merge_heads(g, &m0);
    let m1 = merge_heads(g, &m1);
    let m0 = linear(g, w, &m0, &format!("{key}.to_out"), 1.0)?;
    let m1 = linear(g, w, &m1, &format!("{key}.to_out"), 1.0)?;
    let y0 = ffn_residual(g, w, x0, &m0, key)?;
    let y1 = ffn_residual(g, w, x1, &m1, key)?;
    Ok((y0, y1))
}

fn desc_dims(n: &'static str) -> Vec<Dim> {
    vec![Dim::Named("batch"), Dim::Named(n), Dim::Fixed(DIM as i64)]
}

fn enc_dims(n: &'static str) -> Vec<Dim> {
    vec![Dim::Named("batch"), Dim::Fixed(1), Dim::Named(n), Dim::Fixed(HEAD_DIM as i64)]
}

/// `encode`: `keypoints` [B,N,2] (normalised as the reference: (k - size/2) / (max(size)/2)),
/// `descriptors` [B,N,128] -> `desc` [B,N,256], `cos`, `sin` [B,1,N,64].
pub fn encode_graph(sd: &StateDict) -> Result<Graph, ExportError> {
    let w = W { sd };
    let mut g = Graph::new();
    let k = g.input("keypoints", Elem::F32, vec![Dim::Named("batch"), Dim::Named("n"), Dim::Fixed(2)]);
    let (dshape, _) = w.get("input_proj.weight")?;
    let in_dim = dshape[1] as i64;
    let d = g.input("descriptors", Elem::F32, vec![Dim::Named("batch"), Dim::Named("n"), Dim::Fixed(in_dim)]);
    let desc = linear(&mut g, &w, &d, "input_proj", 1.0)?;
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

/// `layer_i`: `desc0` [B,M,256], `desc1` [B,N,256], `cos0`, `sin0` [B,1,M,64], `cos1`, `sin1`
/// -> `desc0_out`, `desc1_out`; for i < N_LAYERS-1 also `conf0` [B,M,1], `conf1` (token
/// confidence) and `match0` [B,M,1], `match1` (matchability), all after the sigmoid.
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
    let key = format!("transformers.{i}.self_attn");
    let x0 = self_block(&mut g, &w, &d0, &c0, &s0, &rot, &key)?;
    let x1 = self_block(&mut g, &w, &d1, &c1, &s1, &rot, &key)?;
    let (y0, y1) = cross_block(&mut g, &w, &x0, &x1, &format!("transformers.{i}.cross_attn"))?;
    g.output("desc0_out", &y0, Elem::F32, desc_dims("m"));
    g.output("desc1_out", &y1, Elem::F32, desc_dims("n"));
    if i + 1 < N_LAYERS {
        for (name, y, n) in [("0", &y0, "m"), ("1", &y1, "n")] {
            let conf = linear(&mut g, &w, y, &format!("token_confidence.{i}.token.0"), 1.0)?;
            let conf = g.op("Sigmoid", &[&conf], vec![]);
            let mt = linear(&mut g, &w, y, &format!("log_assignment.{i}.matchability"), 1.0)?;
            let mt = g.op("Sigmoid", &[&mt], vec![]);
            let dims = vec![Dim::Named("batch"), Dim::Named(n), Dim::Fixed(1)];
            g.output(&format!("conf{name}"), &conf, Elem::F32, dims.clone());
            g.output(&format!("match{name}"), &mt, Elem::F32, dims);
        }
    }
    Ok(g)
}

/// `assign_i`: `desc0` [B,M,256], `desc1` [B,N,256] -> `log_assignment` [B,M,N]:
/// log_softmax over rows + over columns + log sigmoid of both matchabilities.
pub fn assign_graph(sd: &StateDict, i: usize) -> Result<Graph, ExportError> {
    let w = W { sd };
    let mut g = Graph::new();
    let d0 = g.input("desc0", Elem::F32, desc_dims("m"));
    let d1 = g.input("desc1", Elem::F32, desc_dims("n"));
    let key = format!("log_assignment.{i}");
    let s = (DIM as f32).powf(-0.25);
    let m0 = linear(&mut g, &w, &d0, &format!("{key}.final_proj"), s)?;
    let m1 = linear(&mut g, &w, &d1, &format!("{key}.final_proj"), s)?;
    let m1t = g.op("Transpose", &[&m1], vec![("perm", Attr::Ints(vec![0, 2, 1]))]);
    let sim = g.op("MatMul", &[&m0, &m1t], vec![]);
    let ls0 = g.op("LogSoftmax", &[&sim], vec![("axis", Attr::Int(2))]);
    let ls1 = g.op("LogSoftmax", &[&sim], vec![("axis", Attr::Int(1))]);
    let z0 = linear(&mut g, &w, &d0, &format!("{key}.matchability"), 1.0)?;
    let z1 = linear(&mut g, &w, &d1, &format!("{key}.matchability"), 1.0)?;
    // log sigmoid(z) = -softplus(-z)
    let logsig = |g: &mut Graph, z: &str| {
        let nz = g.op("Neg", &[z], vec![]);
        let sp = g.op("Softplus", &[&nz], vec![]);
        g.op("Neg", &[&sp], vec![])
    };
    let l0 = logsig(&mut g, &z0); // [B, M, 1]
    let l1 = logsig(&mut g, &z1); // [B, N, 1]
    let l1t = g.op("Transpose", &[&l1], vec![("perm", Attr::Ints(vec![0, 2, 1]))]);
    let s = g.op("Add", &[&ls0, &ls1], vec![]);
    let s = g.op("Add", &[&s, &l0], vec![]);
    let s = g.op("Add", &[&s, &l1t], vec![]);
    g.output("log_assignment", &s, Elem::F32, vec![Dim::Named("batch"), Dim::Named("m"), Dim::Named("n")]);
    Ok(g)
}
