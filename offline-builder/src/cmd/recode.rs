//! `plumb-build recode`: rewrites a bundle's view data (keypoints, local descriptors) in other
//! encodings and copies every other section unchanged, so each encoding's size and accuracy can
//! be measured on the same map without rebuilding it (`plumb-run replay` on the output).

use std::path::PathBuf;

use anyhow::{Context, bail};
use plumb_bundle::{Bundle, BundleWriter, KeypointRecord, SectionKind, ViewRecord, contract};
use plumb_retrieval::LocalEncoding;
use serde::Serialize;

use crate::build::config::KeypointEncoding;
use crate::build::prune::{PruneOptions, PruneView, keypoints_to_keep};
use crate::build::view_file::strongest_keypoints;
use crate::build::write::{LocalDescriptorStats, compact_keypoints, encode_local_descriptors};

/// Arguments of `plumb-build recode`.
#[derive(clap::Args)]
pub struct Args {
    /// The bundle to read (verified first).
    pub bundle: PathBuf,
    /// The bundle to write (never the input).
    #[arg(long)]
    pub out: PathBuf,
    /// Keypoint encoding: compact (8 B, format 1.1) | f32 (32 B records).
    #[arg(long, default_value = "compact")]
    pub keypoints: String,
    /// Local-descriptor encoding: f32 | f16 | i8 | pq<m> (m bytes per keypoint, m divides 128).
    #[arg(long, default_value = "f16")]
    pub local_descriptors: String,
    /// Keep at most this many keypoints per view, the best by detection score (in their order):
    /// HGVL's LightGlue sees 256 per side anyway (`[hgvl.lightglue] max_keypoints`).
    #[arg(long)]
    pub max_keypoints_per_view: Option<usize>,
    /// Drop the keypoints no nearby view matches (leave-one-out: mutual nearest neighbours
    /// confirmed by their 3D points; offline-builder README "Leave-one-out pruning"), each view
    /// keeping at least --prune-min-keep.
    #[arg(long)]
    pub prune_unmatched: bool,
    /// With --prune-unmatched: the fewest keypoints a view keeps, its strongest others filling up.
    #[arg(long, default_value_t = PruneOptions::default().min_keep)]
    pub prune_min_keep: usize,
    /// With --prune-unmatched: a keypoint is kept when this many other views confirm it.
    #[arg(long, default_value_t = PruneOptions::default().min_confirmations)]
    pub prune_min_confirmations: usize,
    /// With --prune-unmatched: the nearest views each view is matched against.
    #[arg(long, default_value_t = PruneOptions::default().neighbours)]
    pub prune_neighbours: usize,
    /// For resource benchmarks only: write every view this many times at its own pose, the
    /// copies as renders of it (the reference count of a denser site: 14 on the hall preset's
    /// 2046 keyframes is the paper's 29k). Recall on such a bundle means nothing.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub replicate_views: u32,
    /// Write what changed (bytes per reference view before and after, encoding errors) as JSON.
    #[arg(long)]
    pub report: Option<PathBuf>,
}

/// What `recode` measured.
#[derive(Debug, Serialize)]
pub struct RecodeReport {
    pub input: PathBuf,
    pub output: PathBuf,
    pub views: usize,
    pub keypoints: usize,
    /// Keypoints before --prune-unmatched dropped any (after --max-keypoints-per-view; times
    /// --replicate-views).
    pub keypoints_before_pruning: usize,
    pub keypoint_encoding: String,
    pub local_encoding: String,
    /// Bundle bytes other than neural models, SCR head, retrieval model and Gaussians, per view.
    pub view_data_bytes_per_view_before: f64,
    pub view_data_bytes_per_view_after: f64,
    pub keypoint_max_point_error_m: f64,
    pub local: LocalDescriptorStats,
}

/// The issue-18 measure: every section but the neural models, SCR head, retrieval model and
/// Gaussians, divided by the number of reference views.
pub fn view_data_bytes_per_view(b: &Bundle) -> anyhow::Result<f64> {
    let views = b.views()?.len().max(1);
    let bytes: u64 = b
        .sections()
        .filter(|s| !matches!(s.kind(), SectionKind::NeuralModel | SectionKind::ScrHead | SectionKind::RetrievalModel | SectionKind::Gaussians))
        .map(|s| s.entry.length)
        .sum();
    Ok(bytes as f64 / views as f64)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let keypoints = match args.keypoints.as_str() {
        "compact" => KeypointEncoding::Compact,
        "f32" => KeypointEncoding::F32,
        other => bail!("--keypoints {other:?}: compact or f32"),
    };
    let local = LocalEncoding::from_label(&args.local_descriptors)
        .filter(|e| match e {
            LocalEncoding::Pq(m) => 128 % m == 0,
            LocalEncoding::Rows(_) => true,
        })
        .with_context(|| format!("--local-descriptors {:?}: f32, f16, i8 or pq<m> with m dividing 128", args.local_descriptors))?;
    if args.out.exists() && std::fs::canonicalize(&args.out).ok() == std::fs::canonicalize(&args.bundle).ok() {
        bail!("--out {} is the input bundle", args.out.display());
    }
    let b = Bundle::load(&args.bundle)?;
    let meta = b.metadata()?;
    let features = b.feature_settings()?;
    let views = b.views()?;
    let camera = b.cameras()?.first().context("bundle has no camera")?.to_camera();

    // Every view's keypoints and descriptors, decoded, in view order.
    let dim = 128;
    let mut decoded: Vec<(Vec<KeypointRecord>, Vec<f32>)> = Vec::with_capacity(views.len());
    for v in views {
        decoded.push(strongest_keypoints(b.view_keypoints(v)?, decode_view_descriptors(&b, v)?, dim, args.max_keypoints_per_view));
    }
    let keypoints_before_pruning: usize = decoded.iter().map(|(k, _)| k.len()).sum();
    if args.prune_unmatched {
        let o = PruneOptions {
            min_keep: args.prune_min_keep,
            neighbours: args.prune_neighbours,
            min_confirmations: args.prune_min_confirmations,
            ..Default::default()
        };
        let inputs: Vec<PruneView> = views.iter().zip(&decoded).map(|(v, (k, d))| PruneView { pose: v.pose(), keypoints: k, descriptors: d }).collect();
        let keep = keypoints_to_keep(&inputs, &camera, dim, &o)?;
        for ((k, d), keep) in decoded.iter_mut().zip(keep) {
            *d = keep.iter().flat_map(|&i| d[i * dim..(i + 1) * dim].iter().copied()).collect();
            *k = keep.iter().map(|&i| k[i]).collect();
        }
    }
    // Encoded once per view, then copied: the codebook is trained on the views as they are.
    let all_desc: Vec<f32> = decoded.iter().flat_map(|(_, d)| d.iter().copied()).collect();
    let (unique_codes, codebook, local_stats) = encode_local_descriptors(&all_desc, dim, local)?;
    let row = local.row_bytes(dim);
    let copies = args.replicate_views as usize;
    let (mut all_kps, mut desc_bytes) = (Vec::<KeypointRecord>::new(), Vec::<u8>::with_capacity(unique_codes.len() * copies));
    let mut new_views: Vec<ViewRecord> = Vec::with_capacity(views.len() * copies);
    let mut unique_first = 0;
    for (v, (k, _)) in views.iter().zip(&decoded) {
        let codes = &unique_codes[unique_first * row..(unique_first + k.len()) * row];
        unique_first += k.len();
        for copy in 0..copies {
            new_views.push(replicated(v, copy, copies, all_kps.len(), k.len()));
            all_kps.extend_from_slice(k);
            desc_bytes.extend_from_slice(codes);
        }
    }
    let mut w = BundleWriter::create(&args.out)?;
    let mut max_err = 0.0f64;
    for s in b.sections() {
        match s.kind() {
            SectionKind::Metadata | SectionKind::DescriptorCodebook | SectionKind::CompactKeypoints => {}
            SectionKind::ReferenceViews => w.add_records(SectionKind::ReferenceViews, s.name(), &new_views)?,
            // One row per view: each row as many times as its view.
            SectionKind::GlobalDescriptors if copies > 1 => {
                let row = s.element_size() as usize;
                let rows: Vec<u8> = s.bytes().chunks(row).flat_map(|r| std::iter::repeat_n(r, copies).flatten().copied()).collect();
                w.add_section(SectionKind::GlobalDescriptors, s.name(), s.element_size(), s.element_count() * copies as u64, &rows)?
            }
            SectionKind::Keypoints => {}
            SectionKind::LocalDescriptors => {
                // Keypoints go right before the descriptors (where the builder puts them).
                match keypoints {
                    KeypointEncoding::F32 => w.add_records(SectionKind::Keypoints, contract::KEYPOINTS, &all_kps)?,
                    KeypointEncoding::Compact => {
                        let mut compact = Vec::with_capacity(all_kps.len());
                        for v in &new_views {
                            let r = v.first_keypoint as usize..v.first_keypoint as usize + v.keypoint_count as usize;
                            let (c, e) = compact_keypoints(&all_kps[r], &v.pose(), &camera.pinhole).with_context(|| format!("view {}", v.name_str()))?;
                            max_err = max_err.max(e);
                            compact.extend(c);
                        }
                        w.add_records(SectionKind::CompactKeypoints, contract::COMPACT_KEYPOINTS, &compact)?;
                    }
                }
                let name = contract::local_descriptors(&features.model, &local.label());
                w.add_section(SectionKind::LocalDescriptors, &name, local.row_bytes(dim) as u32, all_kps.len() as u64, &desc_bytes)?;
                if let Some(book) = &codebook {
                    w.add_section(SectionKind::DescriptorCodebook, &contract::descriptor_codebook(&name), 4, book.len() as u64, bytemuck::cast_slice(book))?;
                }
            }
            kind => w.add_section(kind, s.name(), s.element_size(), s.element_count(), s.bytes())?,
        }
    }
    let mut meta = meta.clone();
    meta.extra.insert(
        "recoded".into(),
        serde_json::json!({
            "from": args.bundle,
            "keypoints": keypoints.label(),
            "local_descriptors": local.label(),
            "max_keypoints_per_view": args.max_keypoints_per_view,
            "replicate_views": args.replicate_views,
            "prune_unmatched": args.prune_unmatched.then_some(serde_json::json!({"min_keep": args.prune_min_keep, "neighbours": args.prune_neighbours, "min_confirmations": args.prune_min_confirmations})),
        }),
    );
    w.add_metadata(&meta)?;
    w.finish()?;

    let out = Bundle::load(&args.out)?;
    let report = RecodeReport {
        input: args.bundle.clone(),
        output: args.out.clone(),
        views: new_views.len(),
        keypoints: all_kps.len(),
        keypoints_before_pruning: keypoints_before_pruning * copies,
        keypoint_encoding: keypoints.label().into(),
        local_encoding: local.label(),
        view_data_bytes_per_view_before: view_data_bytes_per_view(&b)?,
        view_data_bytes_per_view_after: view_data_bytes_per_view(&out)?,
        keypoint_max_point_error_m: max_err,
        local: local_stats,
    };
    outln!(
        "{}: {} views, {} keypoints ({} before pruning); view data {:.1} -> {:.1} KiB per view ({} keypoints, {} descriptors: mean cosine {:.4}); max point error {:.2} mm",
        args.out.display(),
        report.views,
        report.keypoints,
        report.keypoints_before_pruning,
        report.view_data_bytes_per_view_before / 1024.0,
        report.view_data_bytes_per_view_after / 1024.0,
        report.keypoint_encoding,
        report.local_encoding,
        report.local.mean_cosine,
        report.keypoint_max_point_error_m * 1000.0
    )?;
    if let Some(p) = &args.report {
        std::fs::write(p, serde_json::to_string_pretty(&report)?).with_context(|| format!("{}", p.display()))?;
    }
    Ok(())
}

/// Copy `copy` of `copies` of view `v` (ids are indices in the new order): the first as it
/// is, the others renders of it, named `<name>~<copy>`, each with its own keypoint range.
fn replicated(v: &ViewRecord, copy: usize, copies: usize, first_keypoint: usize, keypoints: usize) -> ViewRecord {
    let mut nv = *v;
    let id = |old: u32| old * copies as u32;
    nv.id = id(v.id) + copy as u32;
    nv.first_keypoint = first_keypoint as u64;
    nv.keypoint_count = keypoints as u32;
    if v.source_keyframe != plumb_bundle::NONE_U32 {
        nv.source_keyframe = id(v.source_keyframe);
    }
    if copy > 0 {
        nv.kind = plumb_bundle::view_kind::RENDER;
        nv.source_keyframe = if v.kind == plumb_bundle::view_kind::KEYFRAME { id(v.id) } else { nv.source_keyframe };
        nv.set_name(&format!("{}~{copy}", v.name_str()));
    }
    nv
}

/// A view's local descriptors as f32 rows, from any encoding the bundle may hold.
fn decode_view_descriptors(b: &Bundle, v: &ViewRecord) -> anyhow::Result<Vec<f32>> {
    let s = b.require(SectionKind::LocalDescriptors)?;
    let label = contract::encoding_label(s.name()).unwrap_or("");
    let enc = LocalEncoding::from_label(label).with_context(|| format!("local descriptors '{}': unknown encoding", s.name()))?;
    let row = s.element_size() as usize;
    let start = v.first_keypoint as usize * row;
    let bytes = s.bytes().get(start..start + v.keypoint_count as usize * row).context("descriptor range outside the section")?;
    Ok(match enc {
        LocalEncoding::Rows(e) => plumb_retrieval::decode_rows(bytes, e)?,
        LocalEncoding::Pq(m) => {
            let book = b
                .section_named(SectionKind::DescriptorCodebook, &contract::descriptor_codebook(s.name()))
                .context("product-quantised descriptors without their codebook")?;
            let (_, values) = book.as_rows::<f32>()?;
            plumb_retrieval::ProductQuantiser::from_codebook(values, values.len() / plumb_retrieval::pq::CENTROIDS, m)?.decode(bytes)?
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use plumb_bundle::{NONE_U32, view_kind};

    #[test]
    fn a_replicated_view_keeps_its_pose_and_its_copies_are_its_renders() {
        let mut keyframe =
            ViewRecord { id: 2, kind: view_kind::KEYFRAME, source_keyframe: NONE_U32, translation: [1.0, 2.0, 3.0], ..bytemuck::Zeroable::zeroed() };
        keyframe.rotation_xyzw = [0.0, 0.0, 0.0, 1.0];
        keyframe.set_name("frame-000002");
        let render = ViewRecord { id: 3, kind: view_kind::RENDER, source_keyframe: 2, ..keyframe };
        let copies: Vec<ViewRecord> = (0..3).map(|c| replicated(&keyframe, c, 3, 100 + 10 * c, 10)).collect();
        assert_eq!(copies.iter().map(|v| v.id).collect::<Vec<_>>(), vec![6, 7, 8], "ids are the new indices");
        assert_eq!((copies[0].kind, copies[0].source_keyframe, copies[0].name_str()), (view_kind::KEYFRAME, NONE_U32, "frame-000002"));
        assert_eq!((copies[2].kind, copies[2].source_keyframe, copies[2].name_str()), (view_kind::RENDER, 6, "frame-000002~2"));
        assert!(copies.iter().all(|v| v.translation == keyframe.translation && v.keypoint_count == 10));
        assert_eq!(copies[1].first_keypoint, 110);
        let render_copy = replicated(&render, 1, 3, 0, 10);
        assert_eq!(
            (render_copy.id, render_copy.kind, render_copy.source_keyframe),
            (10, view_kind::RENDER, 6),
            "a render's copies name its keyframe's first copy"
        );
    }
}
