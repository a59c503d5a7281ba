//! Stage 5: the bundle, with compact encodings, and what each encoding costs in accuracy.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use bytemuck::Zeroable;
use plumb_bundle::contract::{self, AlikedPart};
use plumb_bundle::{BundleWriter, CameraRecord, CompactKeypoint, KeypointRecord, Metadata, NONE_U32, SectionKind, ViewRecord, view_kind};
use plumb_gaussians::{Gaussians, decode_compact, encode_compact};
use plumb_retrieval::{Encoding, LocalEncoding, PqOptions, ProductQuantiser, decode_rows, encode_rows, top_k};
use serde::Serialize;

use super::config::{EncodingStage, Extraction, KeypointEncoding};
use super::global::GlobalIndex;
use super::tools::Renderer;
use super::view_file::ViewData;

/// What writing reads from the build configuration. Writing is not cached; [`key`] exists so a
/// test can see which settings reach it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Config {
    pub encoding: EncodingStage,
    /// The extractor's settings: the model names sections, all of it goes into the metadata.
    pub extraction: Extraction,
    /// The compact Gaussians' PSNR check renders with these.
    pub render: plumb_render::RenderOptions,
}

/// One reference view to write: its cache file, kind and origin.
pub struct ViewEntry {
    pub file: PathBuf,
    pub kind: u32,
    pub name: String,
    /// For renders: the keyframe's view id.
    pub source_keyframe: u32,
}

/// Accuracy cost of the compact encodings.
#[derive(Debug, Clone, Default, Serialize)]
pub struct EncodingCost {
    /// `f32` or `compact`.
    pub keypoint_encoding: String,
    /// Largest distance between a keypoint's lifted world point and the one rebuilt from its
    /// compact record (0 for `f32`).
    pub keypoint_max_point_error_m: f64,
    /// The cap each view's keypoints were cut to (0: none), and the keypoints written and cut.
    pub max_keypoints_per_view: usize,
    pub keypoints_written: u64,
    pub keypoints_cut: u64,
    pub local_encoding: String,
    pub local_mean_cosine: f64,
    pub local_min_cosine: f64,
    pub global_encoding: String,
    pub global_mean_cosine: f64,
    /// Leave-one-out top-1 over the reference views: fraction whose best other view is the same
    /// with encoded rows as with f32 rows.
    pub global_top1_agreement: f64,
    pub global_top1_agreement_int8: f64,
    pub global_top1_agreement_f16: f64,
    pub gaussians_sh_degree: u8,
    pub gaussians_bytes_per_gaussian: f64,
    pub gaussians_max_position_error_m: f64,
    /// PSNR of a render of the compact map against the f32 map at the first keyframe.
    pub gaussians_psnr_db: f64,
}

/// Queries used for the leave-one-out agreement at most (evenly spread over the views).
const MAX_AGREEMENT_QUERIES: usize = 2000;

/// Leave-one-out top-1 agreement of `enc` rows with f32 rows.
fn top1_agreement(desc: &[f32], dim: usize, enc: Encoding) -> anyhow::Result<f64> {
    let n = desc.len() / dim;
    if n < 2 {
        return Ok(1.0);
    }
    let exact = encode_rows(desc, Encoding::F32);
    let coded = encode_rows(desc, enc);
    let queries = n.min(MAX_AGREEMENT_QUERIES);
    let mut same = 0usize;
    for i in (0..queries).map(|j| j * n / queries) {
        let q = &desc[i * dim..(i + 1) * dim];
        let best_other = |db: &[u8], e| -> anyhow::Result<usize> {
            let hits = top_k(db, e, q, 2)?;
            Ok(hits.iter().find(|h| h.index != i).map(|h| h.index).unwrap_or(usize::MAX))
        };
        same += (best_other(&exact, Encoding::F32)? == best_other(&coded, enc)?) as usize;
    }
    Ok(same as f64 / queries as f64)
}

fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| (*x as f64) * (*y as f64)).sum();
    let na: f64 = a.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    if na == 0.0 || nb == 0.0 { 1.0 } else { dot / (na * nb) }
}

/// How close decoded local descriptors are to the extractor's.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct LocalDescriptorStats {
    pub mean_cosine: f64,
    pub min_cosine: f64,
}

#[derive(Default)]
struct CosineStats {
    sum: f64,
    min: Option<f64>,
    n: u64,
}

impl CosineStats {
    fn add(&mut self, a: &[f32], b: &[f32], dim: usize) {
        for (x, y) in a.chunks_exact(dim).zip(b.chunks_exact(dim)) {
            let c = cosine(x, y);
            self.sum += c;
            self.min = Some(self.min.map_or(c, |m: f64| m.min(c)));
            self.n += 1;
        }
    }
    fn finish(&self) -> LocalDescriptorStats {
        LocalDescriptorStats { mean_cosine: if self.n > 0 { self.sum / self.n as f64 } else { 1.0 }, min_cosine: self.min.unwrap_or(1.0) }
    }
}

/// Every row of `rows` (of `dim`) in `enc`: the section bytes, the codebook for `pq<m>`, and
/// how close the decoded rows come to the input.
pub fn encode_local_descriptors(rows: &[f32], dim: usize, enc: LocalEncoding) -> anyhow::Result<(Vec<u8>, Option<Vec<f32>>, LocalDescriptorStats)> {
    let mut stats = CosineStats::default();
    let (bytes, book) = match enc {
        LocalEncoding::Rows(e) => {
            let b = encode_rows(rows, e);
            stats.add(rows, &decode_rows(&b, e)?, dim);
            (b, None)
        }
        LocalEncoding::Pq(m) => {
            let pq = ProductQuantiser::train(rows, dim, m, &PqOptions::default())?;
            let b = pq.encode(rows)?;
            stats.add(rows, &pq.decode(&b)?, dim);
            (b, Some(pq.codebook().to_vec()))
        }
    };
    Ok((bytes, book, stats.finish()))
}

/// A view's keypoints as compact records, with the largest world-point error the encoding makes.
pub fn compact_keypoints(
    keypoints: &[KeypointRecord],
    pose: &plumb_geometry::Pose,
    pinhole: &plumb_geometry::Pinhole,
) -> anyhow::Result<(Vec<CompactKeypoint>, f64)> {
    let mut max_err = 0.0f64;
    let mut out = Vec::with_capacity(keypoints.len());
    for (i, k) in keypoints.iter().enumerate() {
        let (c, err) = CompactKeypoint::encode(k, pose, pinhole).map_err(|e| anyhow::anyhow!("keypoint {i}: {e}"))?;
        max_err = max_err.max(err);
        out.push(c);
    }
    Ok((out, max_err))
}

/// Model files (section name in the bundle, path) to embed; names from [`contract`].
pub fn model_files(cfg: &Config) -> anyhow::Result<Vec<(String, PathBuf)>> {
    let m = &cfg.extraction.model;
    // (section, graph file as plumb-features names it)
    let mut graphs: Vec<(String, String)> = AlikedPart::ALL.iter().map(|&p| (contract::aliked_graph(m, p), format!("{m}.{}.onnx", p.file_part()))).collect();
    if cfg.encoding.include_lightglue {
        graphs.push((contract::LIGHTGLUE_ENCODE.into(), "lightglue-aliked/encode.onnx".into()));
        for l in 0..contract::LIGHTGLUE_LAYERS {
            graphs.push((contract::lightglue_layer(l), format!("lightglue-aliked/layer_{l}.onnx")));
            graphs.push((contract::lightglue_assign(l), format!("lightglue-aliked/assign_{l}.onnx")));
        }
    }
    let mut out = Vec::with_capacity(graphs.len());
    for (section, graph) in graphs {
        // The runtime finds a graph's section through this mapping: the two must agree.
        anyhow::ensure!(contract::section_for_graph(&graph).as_deref() == Some(section.as_str()), "{graph}: no contract section {section}");
        out.push((section, plumb_features::locate::model_file(&graph)?));
    }
    Ok(out)
}

#[allow(clippy::too_many_arguments)]
pub fn write_bundle(
    out: &Path,
    meta: &mut Metadata,
    camera: &plumb_geometry::Camera,
    views: &[ViewEntry],
    global: &GlobalIndex,
    g: &Gaussians,
    renderer_for_cost: Option<(&Renderer, plumb_geometry::Pose)>,
    scr: Option<&super::scr::ScrModel>,
    cfg: &Config,
) -> anyhow::Result<EncodingCost> {
    let enc = &cfg.encoding;
    let cap = enc.keypoint_cap();
    let mut cost = EncodingCost {
        keypoint_encoding: enc.keypoints.label().into(),
        local_encoding: enc.local_descriptors.label(),
        global_encoding: enc.global_descriptors.label().into(),
        max_keypoints_per_view: enc.max_keypoints_per_view,
        ..Default::default()
    };

    // Views and keypoint ranges (headers only need counts; read each file once here).
    let mut records = Vec::with_capacity(views.len());
    let mut first = 0u64;
    let mut dim = 0usize;
    for (id, v) in views.iter().enumerate() {
        let data = ViewData::read(&v.file)?;
        let all = data.keypoints.len();
        let data = data.capped(cap);
        cost.keypoints_cut += (all - data.keypoints.len()) as u64;
        dim = dim.max(data.dim);
        let mut r = ViewRecord::zeroed();
        r.id = id as u32;
        r.kind = v.kind;
        r.camera_id = 0;
        r.source_keyframe = if v.kind == view_kind::KEYFRAME { NONE_U32 } else { v.source_keyframe };
        r.set_pose(&data.pose);
        r.first_keypoint = first;
        r.keypoint_count = data.keypoints.len() as u32;
        r.set_name(&v.name);
        first += data.keypoints.len() as u64;
        records.push(r);
    }
    cost.keypoints_written = first;

    // Gaussians: compact encoding and its cost.
    let sh = enc.gaussians_sh_degree.min(g.sh_degree);
    let compact = encode_compact(g, sh);
    let decoded = decode_compact(&compact)?;
    cost.gaussians_sh_degree = sh;
    cost.gaussians_bytes_per_gaussian = compact.byte_len() as f64 / g.len().max(1) as f64;
    cost.gaussians_max_position_error_m =
        g.positions.iter().zip(&decoded.positions).map(|(a, b)| (0..3).map(|i| (a[i] as f64 - b[i] as f64).abs()).fold(0.0, f64::max)).fold(0.0, f64::max);
    if let Some((r, pose)) = renderer_for_cost {
        let cam = plumb_render::RenderCamera::from_camera(camera, &pose)?;
        let a = r.render(g, &[cam], &cfg.render)?.remove(0);
        // The GPU path renders only its uploaded scene; the compact map goes through the CPU path there too.
        let b = match r {
            Renderer::Cpu => r.render(&decoded, &[cam], &cfg.render)?.remove(0),
            Renderer::Gpu { .. } => plumb_render::render_cpu(&decoded, &cam, &cfg.render),
        };
        let a = match r {
            Renderer::Cpu => a,
            Renderer::Gpu { .. } => plumb_render::render_cpu(g, &cam, &cfg.render),
        };
        cost.gaussians_psnr_db = plumb_render::psnr(&b, &a);
    }

    // Global descriptors: encoding costs.
    let gd = global.model.output_dim();
    let coded = decode_rows(&encode_rows(&global.descriptors, enc.global_descriptors), enc.global_descriptors)?;
    cost.global_mean_cosine =
        global.descriptors.chunks_exact(gd).zip(coded.chunks_exact(gd)).map(|(a, b)| cosine(a, b)).sum::<f64>() / views.len().max(1) as f64;
    cost.global_top1_agreement = top1_agreement(&global.descriptors, gd, enc.global_descriptors)?;
    cost.global_top1_agreement_f16 = top1_agreement(&global.descriptors, gd, Encoding::F16)?;
    cost.global_top1_agreement_int8 = top1_agreement(&global.descriptors, gd, Encoding::I8)?;

    let mut w = BundleWriter::create(out)?;
    // Local-descriptor cosines are known only after streaming them; they go into the metadata,
    // which is therefore written last among the sections (readers find sections by kind).
    w.add_records(SectionKind::Cameras, contract::CAMERAS, &[CameraRecord::from_camera(0, camera)])?;
    w.add_records(SectionKind::ReferenceViews, contract::REFERENCE_VIEWS, &records)?;
    match enc.keypoints {
        KeypointEncoding::F32 => {
            let mut s = w.begin_section(SectionKind::Keypoints, contract::KEYPOINTS, size_of::<plumb_bundle::KeypointRecord>() as u32)?;
            for v in views {
                let data = ViewData::read_capped(&v.file, cap)?;
                s.write_all(bytemuck::cast_slice(&data.keypoints)).context("writing keypoints")?;
            }
            s.finish()?;
        }
        KeypointEncoding::Compact => {
            let mut s = w.begin_section(SectionKind::CompactKeypoints, contract::COMPACT_KEYPOINTS, size_of::<CompactKeypoint>() as u32)?;
            for (v, r) in views.iter().zip(&records) {
                let data = ViewData::read_capped(&v.file, cap)?;
                let (compact, err) = compact_keypoints(&data.keypoints, &r.pose(), &camera.pinhole).with_context(|| format!("{}", v.file.display()))?;
                cost.keypoint_max_point_error_m = cost.keypoint_max_point_error_m.max(err);
                s.write_all(bytemuck::cast_slice(&compact)).context("writing keypoints")?;
            }
            s.finish()?;
        }
    }
    {
        let lenc = enc.local_descriptors;
        let d = dim.max(1);
        let name = contract::local_descriptors(&cfg.extraction.model, &lenc.label());
        // Product quantisation learns its codebooks on an even sample of the keyframes' rows
        // first (as the retrieval model, stage 4: renders are encoded, not learnt from).
        let pq = match lenc {
            LocalEncoding::Rows(_) => None,
            LocalEncoding::Pq(m) => {
                let opts = PqOptions::default();
                let training = || views.iter().zip(&records).filter(|(v, _)| v.kind == view_kind::KEYFRAME);
                let total = training().map(|(_, r)| r.keypoint_count as usize).sum::<usize>().max(1);
                let stride = total.div_ceil(opts.max_samples).max(1);
                let (mut sample, mut seen) = (Vec::new(), 0usize);
                for (v, _) in training() {
                    let data = ViewData::read_capped(&v.file, cap)?;
                    for row in data.descriptors.chunks_exact(d) {
                        if seen.is_multiple_of(stride) {
                            sample.extend_from_slice(row);
                        }
                        seen += 1;
                    }
                }
                Some(ProductQuantiser::train(&sample, d, m, &opts).with_context(|| format!("training the {} descriptor codebooks", lenc.label()))?)
            }
        };
        let mut s = w.begin_section(SectionKind::LocalDescriptors, &name, lenc.row_bytes(d) as u32)?;
        let mut stats = CosineStats::default();
        for v in views {
            let data = ViewData::read_capped(&v.file, cap)?;
            let (bytes, back) = match (&pq, lenc) {
                (Some(pq), _) => {
                    let b = pq.encode(&data.descriptors)?;
                    let back = pq.decode(&b)?;
                    (b, back)
                }
                (None, LocalEncoding::Rows(e)) => {
                    let b = encode_rows(&data.descriptors, e);
                    let back = decode_rows(&b, e)?;
                    (b, back)
                }
                (None, LocalEncoding::Pq(_)) => unreachable!("a pq encoding has its quantiser"),
            };
            stats.add(&data.descriptors, &back, d);
            s.write_all(&bytes).context("writing local descriptors")?;
        }
        s.finish()?;
        if let Some(pq) = &pq {
            w.add_section(
                SectionKind::DescriptorCodebook,
                &contract::descriptor_codebook(&name),
                4,
                pq.codebook().len() as u64,
                bytemuck::cast_slice(pq.codebook()),
            )?;
        }
        let st = stats.finish();
        cost.local_mean_cosine = st.mean_cosine;
        cost.local_min_cosine = st.min_cosine;
    }
    w.add_section(
        SectionKind::GlobalDescriptors,
        &contract::global_descriptors(enc.global_descriptors.label()),
        (gd * enc.global_descriptors.bytes_per_value()) as u32,
        views.len() as u64,
        &encode_rows(&global.descriptors, enc.global_descriptors),
    )?;
    let model = global.model.to_bytes();
    w.add_section(SectionKind::RetrievalModel, contract::RETRIEVAL_MODEL, 1, model.len() as u64, &model)?;
    let gbytes = compact.to_bytes();
    w.add_section(SectionKind::Gaussians, &contract::gaussians(sh), 1, gbytes.len() as u64, &gbytes)?;
    for (name, path) in model_files(cfg)? {
        let bytes = std::fs::read(&path).with_context(|| format!("{}", path.display()))?;
        w.add_section(SectionKind::NeuralModel, &name, 1, bytes.len() as u64, &bytes)?;
    }
    if let Some(m) = scr {
        // SCR: the frozen encoder, the site head and its normalisation (plumb-scr reads them).
        let enc = std::fs::read(&m.encoder_path).with_context(|| format!("{}", m.encoder_path.display()))?;
        w.add_section(SectionKind::NeuralModel, contract::SCR_ENCODER, 1, enc.len() as u64, &enc)?;
        w.add_section(SectionKind::ScrHead, contract::SCR_HEAD, 1, m.head_onnx.len() as u64, &m.head_onnx)?;
        w.add_records(SectionKind::ScrNormalisation, contract::SCR_NORMALISATION, &[m.normalisation])?;
        if !m.regions.is_empty() {
            w.add_records(SectionKind::ScrRegions, contract::SCR_REGIONS, &m.regions)?;
        }
    }
    meta.extra.insert("encoding_cost".into(), serde_json::to_value(&cost)?);
    // Typed: the runtime detects and describes queries with exactly these.
    meta.features = Some(cfg.extraction.clone());
    w.add_metadata(meta)?;
    w.finish()?;
    Ok(cost)
}

/// The write step's key (nothing is cached under it): its slice, the site name and every stage's key.
pub fn key(cfg: &Config, site: &str, upstream: &[super::cache::Key]) -> super::cache::Key {
    let mut kb = super::cache::KeyBuilder::new("write", 2).config(cfg).bytes(site.as_bytes());
    for k in upstream {
        kb = kb.key(*k);
    }
    kb.finish()
}
