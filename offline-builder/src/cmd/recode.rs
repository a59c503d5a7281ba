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
    /// Keypoints before --prune-unmatched dropped any (after --max-keypoints-per-view).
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
    let keypoints_before_pruning = decoded.iter().map(|(k, _)| k.len()).sum();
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
    let (mut all_kps, mut all_desc) = (Vec::<KeypointRecord>::new(), Vec::<f32>::new());
    let mut new_views: Vec<ViewRecord> = Vec::with_capacity(views.len());
    for (v, (k, d)) in views.iter().zip(decoded) {
        let mut nv = *v;
        nv.first_keypoint = all_kps.len() as u64;
        nv.keypoint_count = k.len() as u32;
        new_views.push(nv);
        all_kps.extend_from_slice(&k);
        all_desc.extend_from_slice(&d);
    }
    let (desc_bytes, codebook, local_stats) = encode_local_descriptors(&all_desc, dim, local)?;

    let mut w = BundleWriter::create(&args.out)?;
    let mut max_err = 0.0f64;
    for s in b.sections() {
        match s.kind() {
            SectionKind::Metadata | SectionKind::DescriptorCodebook | SectionKind::CompactKeypoints => {}
            SectionKind::ReferenceViews => w.add_records(SectionKind::ReferenceViews, s.name(), &new_views)?,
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
            "prune_unmatched": args.prune_unmatched.then_some(serde_json::json!({"min_keep": args.prune_min_keep, "neighbours": args.prune_neighbours, "min_confirmations": args.prune_min_confirmations})),
        }),
    );
    w.add_metadata(&meta)?;
    w.finish()?;

    let out = Bundle::load(&args.out)?;
    let report = RecodeReport {
        input: args.bundle.clone(),
        output: args.out.clone(),
        views: views.len(),
        keypoints: all_kps.len(),
        keypoints_before_pruning,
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
