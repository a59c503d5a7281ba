//! ALIKED (Zhao et al. 2023) as ONNX graphs, built from the published state dicts.
//!
//! Four graphs per variant:
//! - `dense`: padded image -> score map and the four feature levels the descriptor map is
//!   made of. Batch norms are folded into the convolutions; the deformable convolutions of
//!   blocks 3 and 4 are ONNX DeformConv.
//! - `backbone`: padded image -> block 3 (stride 8) and block 4 (stride 32) features, for
//!   reuse as an encoder.
//! - `sddh_offsets`, `sddh_descriptors`: the sparse deformable descriptor head, split where
//!   it samples the descriptor map (the caller samples). Keypoint detection (NMS,
//!   soft-argmax) and the sampling run in Rust between these graphs.

use crate::ExportError;
use crate::onnx::{Attr, Dim, Elem, Graph};
use crate::pth::StateDict;

/// Channel configuration of one ALIKED variant: c1..c4, descriptor dim, SDDH kernel, positions.
#[derive(Debug, Clone, Copy)]
pub struct Config {
    pub c: [usize; 4],
    pub dim: usize,
    pub kernel: usize,
    pub n_pos: usize,
}

/// The variants the published weights cover (n16rot shares n16's layout).
pub fn config(name: &str) -> Option<Config> {
    let (c, dim, n_pos) = match name {
        "aliked-t16" => ([8, 16, 32, 64], 64, 16),
        "aliked-n16" | "aliked-n16rot" => ([16, 32, 64, 128], 128, 16),
        "aliked-n32" => ([16, 32, 64, 128], 128, 32),
        _ => return None,
    };
    Some(Config { c, dim, kernel: 3, n_pos })
}

struct W<'a> {
    sd: &'a StateDict,
    model: &'a str,
}

impl W<'_> {
    fn get(&self, key: &str) -> Result<(&[usize], &[f32]), ExportError> {
        let t = self.sd.get(key).ok_or_else(|| ExportError::MissingWeight { model: self.model.to_string(), key: key.to_string() })?;
        Ok((&t.shape, &t.data))
    }
}

/// A conv's (shape, weight, bias).
type ConvParams = (Vec<usize>, Vec<f32>, Vec<f32>);

/// Conv weight and bias with an eval-mode batch norm folded in.
fn fold_bn(w: &W, conv: &str, bn: &str, conv_bias: Option<&str>) -> Result<ConvParams, ExportError> {
    let (shape, weight) = w.get(conv)?;
    let (_, gamma) = w.get(&format!("{bn}.weight"))?;
    let (_, beta) = w.get(&format!("{bn}.bias"))?;
    let (_, mean) = w.get(&format!("{bn}.running_mean"))?;
    let (_, var) = w.get(&format!("{bn}.running_var"))?;
    let out = shape[0];
    let per = weight.len() / out;
    let bias0: Vec<f32> = match conv_bias {
        Some(k) => w.get(k)?.1.to_vec(),
        None => vec![0.0; out],
    };
    let mut wf = weight.to_vec();
    let mut bf = vec![0.0f32; out];
    for o in 0..out {
        // BatchNorm2d eps = 1e-5; computed in f64 then rounded once.
        let s = gamma[o] as f64 / (var[o] as f64 + 1e-5).sqrt();
        for v in &mut wf[o * per..(o + 1) * per] {
            *v = (*v as f64 * s) as f32;
        }
        bf[o] = ((bias0[o] as f64 - mean[o] as f64) * s + beta[o] as f64) as f32;
    }
    Ok((shape.to_vec(), wf, bf))
}

fn conv(g: &mut Graph, x: &str, name: &str, shape: &[usize], w: &[f32], b: Option<&[f32]>, pad: i64) -> String {
    let wn = g.f32s(&format!("{name}.weight"), shape, w);
    let k = shape[2] as i64;
    let attrs = vec![("kernel_shape", Attr::Ints(vec![k, k])), ("pads", Attr::Ints(vec![pad, pad, pad, pad])), ("strides", Attr::Ints(vec![1, 1]))];
    match b {
        Some(b) => {
            let bn = g.f32s(&format!("{name}.bias"), &[shape[0]], b);
            g.op("Conv", &[x, &wn, &bn], attrs)
        }
        None => g.op("Conv", &[x, &wn], attrs),
    }
}

fn conv_from(g: &mut Graph, w: &W, x: &str, key: &str, with_bias: bool, pad: i64) -> Result<String, ExportError> {
    let (shape, data) = w.get(&format!("{key}.weight"))?;
    let bias = if with_bias { Some(w.get(&format!("{key}.bias"))?.1) } else { None };
    Ok(conv(g, x, key, shape, data, bias, pad))
}

fn selu(g: &mut Graph, x: &str) -> String {
    // ONNX Selu defaults are the same constants as torch.nn.SELU.
    g.op("Selu", &[x], vec![])
}

fn avg_pool(g: &mut Graph, x: &str, k: i64) -> String {
    g.op("AveragePool", &[x], vec![("kernel_shape", Attr::Ints(vec![k, k])), ("strides", Attr::Ints(vec![k, k]))])
}

/// max(h, w) / 4 of a NCHW tensor, as a rank-0 float: the deformable offsets' clamp.
fn max_offset(g: &mut Graph, x: &str) -> (String, String) {
    let shape = g.op("Shape", &[x], vec![]);
    let (s, e) = (g.i64s(&[2]), g.i64s(&[4]));
    let hw = g.op("Slice", &[&shape, &s, &e], vec![]);
    let m = g.op("ReduceMax", &[&hw], vec![("keepdims", Attr::Int(0))]);
    let mf = g.op("Cast", &[&m], vec![("to", Attr::Int(Elem::F32 as i64))]);
    let four = g.scalar(4.0);
    let pos = g.op("Div", &[&mf, &four], vec![]);
    let neg = g.op("Neg", &[&pos], vec![]);
    (neg, pos)
}

/// Deformable 3x3 conv (no mask), torchvision semantics, offsets clamped to +-max(h,w)/4.
fn deform_conv(g: &mut Graph, w: &W, x: &str, key: &str, weight: (&[usize], &[f32]), bias: &[f32]) -> Result<String, ExportError> {
    let off = conv_from(g, w, x, &format!("{key}.offset_conv"), true, 1)?;
    let (lo, hi) = max_offset(g, x);
    let off = g.op("Clip", &[&off, &lo, &hi], vec![]);
    let wn = g.f32s(&format!("{key}.regular_conv.weight"), weight.0, weight.1);
    let bn = g.f32s(&format!("{key}.regular_conv.bias"), &[weight.0[0]], bias);
    Ok(g.op(
        "DeformConv",
        &[x, &wn, &off, &bn],
        vec![
            ("kernel_shape", Attr::Ints(vec![3, 3])),
            ("pads", Attr::Ints(vec![1, 1, 1, 1])),
            ("strides", Attr::Ints(vec![1, 1])),
            ("dilations", Attr::Ints(vec![1, 1])),
            ("group", Attr::Int(1)),
            ("offset_group", Attr::Int(1)),
        ],
    ))
}

fn res_block(g: &mut Graph, w: &W, x: &str, key: &str, deformable: bool) -> Result<String, ExportError> {
    let mut out = x.to_string();
    for (i, last) in [(1, false), (2, true)] {
        let conv_key = if deformable { format!("{key}.conv{i}.regular_conv.weight") } else { format!("{key}.conv{i}.weight") };
        let (shape, wf, bf) = fold_bn(w, &conv_key, &format!("{key}.bn{i}"), None)?;
        out = if deformable {
            deform_conv(g, w, &out, &format!("{key}.conv{i}"), (&shape, &wf), &bf)?
        } else {
            conv(g, &out, &format!("{key}.conv{i}"), &shape, &wf, Some(&bf), 1)
        };
        if !last {
            out = selu(g, &out);
        }
    }
    let identity = conv_from(g, w, x, &format!("{key}.downsample"), true, 0)?;
    let sum = g.op("Add", &[&out, &identity], vec![]);
    Ok(selu(g, &sum))
}

struct Backbone {
    x1: String,
    x2: String,
    x3: String,
    x4: String,
}

fn backbone(g: &mut Graph, w: &W, image: &str) -> Result<Backbone, ExportError> {
    let mut x = image.to_string();
    for i in 1..=2 {
        let (shape, wf, bf) = fold_bn(w, &format!("block1.conv{i}.weight"), &format!("block1.bn{i}"), None)?;
        x = conv(g, &x, &format!("block1.conv{i}"), &shape, &wf, Some(&bf), 1);
        x = selu(g, &x);
    }
    let x1 = x;
    let p = avg_pool(g, &x1, 2);
    let x2 = res_block(g, w, &p, "block2", false)?;
    let p = avg_pool(g, &x2, 4);
    let x3 = res_block(g, w, &p, "block3", true)?;
    let p = avg_pool(g, &x3, 4);
    let x4 = res_block(g, w, &p, "block4", true)?;
    Ok(Backbone { x1, x2, x3, x4 })
}

fn image_input(g: &mut Graph) -> String {
    g.input("image", Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(3), Dim::Named("height"), Dim::Named("width")])
}

/// L2 normalisation over `axis`, as torch.nn.functional.normalize (eps 1e-12).
fn l2_normalize(g: &mut Graph, x: &str, axis: i64) -> String {
    let axes = g.i64s(&[axis]);
    let n = g.op("ReduceL2", &[x, &axes], vec![("keepdims", Attr::Int(1))]);
    let eps = g.scalar(1e-12);
    let n = g.op("Max", &[&n, &eps], vec![]);
    g.op("Div", &[x, &n], vec![])
}

/// The dense graph: input `image` [1,3,H,W] (H, W multiples of 32, replicate-padded);
/// outputs, all at the padded size:
/// - `score_map` [1,1,H,W], the keypoint score map (after the sigmoid);
/// - `x1` [1,dim/4,H,W], `x2` [.., H/2, W/2], `x3` [.., H/8, W/8], `x4` [.., H/32, W/32]:
///   the four aggregated feature levels (1x1 conv + SELU) before upsampling.
///
/// The reference concatenates the four levels upsampled to full resolution (bilinear,
/// align_corners) and L2-normalises per pixel to get the descriptor map; that map is only
/// ever sampled at a few thousand points, so it is not materialised here: the caller
/// evaluates it where needed. The score head's first 1x1 conv is linear and commutes with
/// the upsampling, so it runs per level at low resolution (8 channels are upsampled, not 96).
pub fn dense_graph(sd: &StateDict, model: &str) -> Result<Graph, ExportError> {
    let w = W { sd, model };
    let mut g = Graph::new();
    let image = image_input(&mut g);
    let b = backbone(&mut g, &w, &image)?;
    let (s0_shape, s0) = w.get("score_head.0.weight")?; // [8, dim, 1, 1]
    let (s_out, s_in) = (s0_shape[0], s0_shape[1]);
    let part = s_in / 4;
    let mut score_sum: Option<String> = None;
    for (i, (x, scale)) in [(&b.x1, 1.0f32), (&b.x2, 2.0), (&b.x3, 8.0), (&b.x4, 32.0)].into_iter().enumerate() {
        let y = conv_from(&mut g, &w, x, &format!("conv{}", i + 1), false, 0)?;
        let y = selu(&mut g, &y);
        let name = format!("x{}", i + 1);
        let dims = if i == 0 {
            vec![Dim::Fixed(1), Dim::Fixed(part as i64), Dim::Named("height"), Dim::Named("width")]
        } else {
            vec![Dim::Fixed(1), Dim::Fixed(part as i64), Dim::Named(["", "h2", "h8", "h32"][i]), Dim::Named(["", "w2", "w8", "w32"][i])]
        };
        g.output(&name, &y, Elem::F32, dims);
        // This level's share of score_head.0: input channels [i*part, (i+1)*part).
        let mut wi = vec![0.0f32; s_out * part];
        for o in 0..s_out {
            wi[o * part..(o + 1) * part].copy_from_slice(&s0[o * s_in + i * part..o * s_in + (i + 1) * part]);
        }
        let mut p = conv(&mut g, &y, &format!("score_head.0.part{i}"), &[s_out, part, 1, 1], &wi, None, 0);
        if scale > 1.0 {
            let scales = g.f32s(&format!("up{}", scale as i32), &[4], &[1.0, 1.0, scale, scale]);
            p = g.op("Resize", &[&p, "", &scales], vec![("mode", Attr::Str("linear")), ("coordinate_transformation_mode", Attr::Str("align_corners"))]);
        }
        score_sum = Some(match score_sum {
            None => p,
            Some(acc) => g.op("Add", &[&acc, &p], vec![]),
        });
    }
    let mut s = score_sum.expect("four levels");
    for k in [2, 4, 6] {
        s = selu(&mut g, &s);
        s = conv_from(&mut g, &w, &s, &format!("score_head.{k}"), false, 1)?;
    }
    let score = g.op("Sigmoid", &[&s], vec![]);
    g.output("score_map", &score, Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(1), Dim::Named("height"), Dim::Named("width")]);
    Ok(g)
}

/// The backbone graph: `image` [1,3,H,W] (multiples of 32) -> `features_s8` [1,c3,H/8,W/8]
/// (block 3) and `features_s32` [1,c4,H/32,W/32] (block 4).
pub fn backbone_graph(sd: &StateDict, model: &str, cfg: Config) -> Result<Graph, ExportError> {
    let w = W { sd, model };
    let mut g = Graph::new();
    let image = image_input(&mut g);
    let b = backbone(&mut g, &w, &image)?;
    g.output("features_s8", &b.x3, Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(cfg.c[2] as i64), Dim::Named("h8"), Dim::Named("w8")]);
    g.output("features_s32", &b.x4, Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(cfg.c[3] as i64), Dim::Named("h32"), Dim::Named("w32")]);
    Ok(g)
}

/// SDDH step 1, the per-keypoint sampling offsets: `patches` [N,dim,3,3] (the descriptor map
/// around each keypoint) -> `offsets` [N,2*M] (x offsets of the M positions, then y), not
/// yet clamped to +-max(h,w)/4 (the caller knows h and w).
pub fn sddh_offsets_graph(sd: &StateDict, model: &str, cfg: Config) -> Result<Graph, ExportError> {
    let w = W { sd, model };
    let mut g = Graph::new();
    let c = cfg.dim as i64;
    let k = cfg.kernel as i64;
    let patches = g.input("patches", Elem::F32, vec![Dim::Named("n"), Dim::Fixed(c), Dim::Fixed(k), Dim::Fixed(k)]);
    let off = conv_from(&mut g, &w, &patches, "desc_head.offset_conv.0", true, 0)?;
    let off = selu(&mut g, &off);
    let off = conv_from(&mut g, &w, &off, "desc_head.offset_conv.2", true, 0)?;
    let shape = g.i64s(&[-1, 2 * cfg.n_pos as i64]);
    let off = g.op("Reshape", &[&off, &shape], vec![]);
    g.output("offsets", &off, Elem::F32, vec![Dim::Named("n"), Dim::Fixed(2 * cfg.n_pos as i64)]);
    Ok(g)
}

/// SDDH step 2: `samples` [N,M,dim] (the descriptor map sampled at the M deformed positions
/// of each keypoint) -> `descriptors` [N,dim]: 1x1 conv, SELU, the per-position aggregation
/// (einsum "ncp,pcd->nd") and L2 normalisation.
pub fn sddh_descriptors_graph(sd: &StateDict, model: &str, cfg: Config) -> Result<Graph, ExportError> {
    let w = W { sd, model };
    let mut g = Graph::new();
    let c = cfg.dim as i64;
    let m = cfg.n_pos as i64;
    let f = g.input("samples", Elem::F32, vec![Dim::Named("n"), Dim::Fixed(m), Dim::Fixed(c)]);
    let (sf_shape, sf) = w.get("desc_head.sf_conv.weight")?;
    let (o, i) = (sf_shape[0], sf_shape[1]);
    let mut sft = vec![0.0f32; o * i];
    for a in 0..o {
        for b in 0..i {
            sft[b * o + a] = sf[a * i + b];
        }
    }
    let sfw = g.f32s("desc_head.sf_conv.weight_t", &[i, o], &sft);
    let f = g.op("MatMul", &[&f, &sfw], vec![]);
    let f = selu(&mut g, &f);
    let s3 = g.i64s(&[-1, m * c]);
    let f = g.op("Reshape", &[&f, &s3], vec![]);
    let (agg_shape, agg) = w.get("desc_head.agg_weights")?;
    let aggw = g.f32s("desc_head.agg_weights", &[agg_shape[0] * agg_shape[1], agg_shape[2]], agg);
    let d = g.op("MatMul", &[&f, &aggw], vec![]);
    let d = l2_normalize(&mut g, &d, 1);
    g.output("descriptors", &d, Elem::F32, vec![Dim::Named("n"), Dim::Fixed(c)]);
    Ok(g)
}
