//! HGVL latency benchmark at site scale.
//!
//! `cargo run --release -p plumb-hgvl --example hgvl_bench -- BUNDLE QUERY_DIR OUT_DIR [QUERIES]`
//!
//! 1. Retrieval scaling: the exact global search (the query's VLAD descriptor against every
//!    view) over 1k, 10k, 29k and 100k reference rows: the bundle's real rows plus generated
//!    unit-length rows (contiguous f16 memory, as in a bundle).
//! 2. End to end at 29k: a bundle with the real views plus generated distractor views (random
//!    global descriptors, 64 random keypoints each, far away) is written next to OUT_DIR and
//!    the real query frames are localised against it with the default options; latency
//!    percentiles and per-stage times, and the accuracy against the real-only bundle.
//!
//! Writes OUT_DIR/hgvl_bench.json. Generated features only test scaling: their descriptors are
//! random, so they rarely reach the candidate list (a site with repeated structure would put
//! more of them there; the prior filter is the answer to that).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use bytemuck::Zeroable;
use plumb_bundle::{Bundle, BundleWriter, KeypointRecord, SectionKind, ViewRecord, view_kind};
use plumb_dataset::Dataset;
use plumb_features::RgbImage;
use plumb_geometry::metrics::{accuracy_report, pose_errors};
use plumb_hgvl::{Hgvl, HgvlOptions};
use plumb_retrieval::{Encoding, decode_rows, encode_rows, top_k};
use rand::{Rng, SeedableRng};

type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// Nearest-rank percentile (`p` in 0..=1), as every plumb report computes it
/// ([`plumb_geometry::stats::percentile`]).
fn percentile(v: &[f64], p: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    plumb_geometry::stats::percentile(&s, p * 100.0)
}

fn random_unit_rows(n: usize, dim: usize, rng: &mut impl Rng) -> Vec<f32> {
    let mut v: Vec<f32> = (0..n * dim).map(|_| rng.random::<f32>() - 0.5).collect();
    for r in v.chunks_exact_mut(dim) {
        let norm = r.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
        r.iter_mut().for_each(|x| *x /= norm);
    }
    v
}

/// The bundle with `total` views: the real ones, then generated distractors.
fn scaled_bundle(real: &Bundle, total: usize, out: &Path, rng: &mut impl Rng) -> Res<()> {
    const KP: usize = 64;
    let views = real.views()?;
    // Decoded from either keypoint encoding; the scaled bundle stores 1.0 records.
    let kps: Vec<KeypointRecord> = views.iter().map(|v| real.view_keypoints(v)).collect::<Result<Vec<_>, _>>()?.concat();
    let local = real.require(SectionKind::LocalDescriptors)?;
    let global = real.require(SectionKind::GlobalDescriptors)?;
    let lenc = Encoding::from_label(local.name().rsplit(':').next().unwrap_or("")).ok_or("local encoding (the bench scales scalar rows: f32, f16, i8)")?;
    let genc = Encoding::from_label(global.name().rsplit(':').next().unwrap_or("")).ok_or("global encoding")?;
    let gdim = global.element_size() as usize / genc.bytes_per_value();
    let extra = total.saturating_sub(views.len());
    let cam = real.cameras()?[0];
    let mut w = BundleWriter::create(out)?;
    for s in real.sections() {
        match s.kind() {
            SectionKind::ReferenceViews
            | SectionKind::Keypoints
            | SectionKind::CompactKeypoints
            | SectionKind::LocalDescriptors
            | SectionKind::GlobalDescriptors
            | SectionKind::Metadata => {}
            k => w.add_section(k, s.name(), s.element_size(), s.element_count(), s.bytes())?,
        }
    }
    let mut all_views = views.to_vec();
    let mut first = kps.len() as u64;
    for i in 0..extra {
        let mut v = ViewRecord::zeroed();
        v.id = (views.len() + i) as u32;
        v.kind = view_kind::RENDER;
        v.source_keyframe = 0;
        // Far from the site (another building), facing +z.
        v.rotation_xyzw = [0.0, 0.0, 0.0, 1.0];
        v.translation = [1000.0 + (i % 100) as f64 * 10.0, 1000.0 + (i / 100) as f64 * 10.0, 0.0];
        v.first_keypoint = first;
        v.keypoint_count = KP as u32;
        v.set_name(&format!("distractor-{i}"));
        first += KP as u64;
        all_views.push(v);
    }
    w.add_records(SectionKind::ReferenceViews, "views", &all_views)?;
    {
        let mut s = w.begin_section(SectionKind::Keypoints, "keypoints", size_of::<KeypointRecord>() as u32)?;
        s.write_all(bytemuck::cast_slice(&kps))?;
        for v in &all_views[views.len()..] {
            let recs: Vec<KeypointRecord> = (0..KP)
                .map(|_| KeypointRecord {
                    x: rng.random::<f32>() * (cam.width - 1) as f32,
                    y: rng.random::<f32>() * (cam.height - 1) as f32,
                    score: 0.5,
                    flags: 0,
                    point: [v.translation[0] as f32 + rng.random::<f32>(), v.translation[1] as f32 + rng.random::<f32>(), 3.0],
                    reserved: 0,
                })
                .collect();
            s.write_all(bytemuck::cast_slice(&recs))?;
        }
        s.finish()?;
    }
    {
        let mut s = w.begin_section(SectionKind::LocalDescriptors, local.name(), local.element_size())?;
        s.write_all(local.bytes())?;
        for _ in 0..extra {
            s.write_all(&encode_rows(&random_unit_rows(KP, 128, rng), lenc))?;
        }
        s.finish()?;
    }
    {
        let mut s = w.begin_section(SectionKind::GlobalDescriptors, global.name(), global.element_size())?;
        s.write_all(global.bytes())?;
        for chunk in 0..extra.div_ceil(4096) {
            let n = (extra - chunk * 4096).min(4096);
            s.write_all(&encode_rows(&random_unit_rows(n, gdim, rng), genc))?;
        }
        s.finish()?;
    }
    let meta = real.metadata()?;
    w.add_metadata(&meta)?;
    w.finish()?;
    Ok(())
}

struct Query {
    name: String,
    image: RgbImage,
    gt: Option<plumb_geometry::Pose>,
}

fn load_queries(dir: &Path, n: usize) -> Res<(Vec<Query>, plumb_geometry::Camera)> {
    let ds = Dataset::open(dir)?;
    let frames = ds.frames();
    let step = (frames.len() / n.max(1)).max(1);
    let mut out = Vec::new();
    for f in frames.iter().step_by(step).take(n) {
        let img = ds.load_color(f)?;
        out.push(Query { name: f.name.clone(), image: RgbImage::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw())?, gt: ds.load_pose(f)? });
    }
    Ok((out, *ds.color_camera()))
}

fn localise_all(bundle: &Path, queries: &[Query], camera: &plumb_geometry::Camera) -> Res<serde_json::Value> {
    let t = Instant::now();
    let mut hgvl = Hgvl::open(&std::sync::Arc::new(Bundle::load(bundle)?), &HgvlOptions::default())?;
    let setup_ms = t.elapsed().as_secs_f64() * 1e3;
    let (mut lat, mut retr, mut errs) = (Vec::new(), Vec::new(), Vec::new());
    let mut distractor_candidates = 0usize;
    for q in queries {
        let t = Instant::now();
        let r = hgvl.localise(&q.image, camera, None)?;
        lat.push(t.elapsed().as_secs_f64() * 1e3);
        retr.push(r.timings.retrieval_ms);
        distractor_candidates += r.candidates.iter().filter(|c| c.name.starts_with("distractor-")).count();
        errs.push(match (r.pose(), q.gt) {
            (Some(p), Some(g)) => Some(pose_errors(&p, &g)),
            _ => None,
        });
        eprintln!("  {} {:.0} ms {:?}", q.name, lat.last().unwrap(), errs.last().unwrap());
    }
    let acc = accuracy_report(&errs);
    Ok(serde_json::json!({
        "bundle": bundle.display().to_string(),
        "views": hgvl.map().len(),
        "setup_ms": setup_ms,
        "latency_ms": {"p50": percentile(&lat, 0.5), "p95": percentile(&lat, 0.95), "p99": percentile(&lat, 0.99), "max": percentile(&lat, 1.0)},
        "retrieval_ms": {"p50": percentile(&retr, 0.5), "p95": percentile(&retr, 0.95)},
        "distractors_among_candidates": distractor_candidates,
        "accuracy": acc,
    }))
}

fn main() -> Res<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 4 {
        eprintln!("usage: hgvl_bench BUNDLE QUERY_DIR OUT_DIR [QUERIES=30]");
        std::process::exit(2);
    }
    let (bundle_path, query_dir, out_dir) = (PathBuf::from(&args[1]), PathBuf::from(&args[2]), PathBuf::from(&args[3]));
    let nq: usize = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(30);
    std::fs::create_dir_all(&out_dir)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let real = Bundle::open(&bundle_path)?;
    let (queries, camera) = load_queries(&query_dir, nq)?;

    // 1. Retrieval scaling over contiguous f16 rows.
    let hgvl = Hgvl::open(&std::sync::Arc::new(Bundle::load(&bundle_path)?), &HgvlOptions::default())?;
    let (db, enc, dim) = hgvl.map().global_index()?;
    let real_rows = decode_rows(db, enc)?;
    let mut aliked = plumb_features::Aliked::from_store(
        plumb_features::AlikedOptions { model: hgvl.map().features().model.clone(), ..Default::default() }
            .with_limits(hgvl.map().features().detection_threshold, Some(1024)),
        &hgvl.map().models(),
    )?;
    let qdesc: Vec<Vec<f32>> = queries.iter().take(10).map(|q| Ok(hgvl.map().vlad().describe(&aliked.extract(&q.image)?.descriptors)?)).collect::<Res<_>>()?;
    let mut scaling = Vec::new();
    for n in [1_000usize, 10_000, 29_000, 100_000] {
        let mut rows = real_rows.clone();
        rows.truncate(n * dim);
        let missing = n.saturating_sub(rows.len() / dim);
        rows.extend(random_unit_rows(missing, dim, &mut rng));
        let bytes = encode_rows(&rows, enc);
        let mut times = Vec::new();
        for _ in 0..5 {
            for q in &qdesc {
                let t = Instant::now();
                let hits = top_k(&bytes, enc, q, 10)?;
                times.push(t.elapsed().as_secs_f64() * 1e3);
                assert_eq!(hits.len(), 10);
            }
        }
        let p50 = percentile(&times, 0.5);
        eprintln!("retrieval over {n} rows: p50 {p50:.3} ms");
        scaling.push(serde_json::json!({"references": n, "p50_ms": p50, "p95_ms": percentile(&times, 0.95), "us_per_1k_rows": 1e3 * p50 / (n as f64 / 1e3)}));
    }
    drop(hgvl);

    // 2. End to end: real-only bundle, then the 29k bundle.
    eprintln!("real bundle ({} views):", real.views()?.len());
    let base = localise_all(&bundle_path, &queries, &camera)?;
    let big = out_dir.join("hgvl-bench-29k.plumb");
    let t = Instant::now();
    scaled_bundle(&real, 29_000, &big, &mut rng)?;
    eprintln!("wrote {} in {:.1} s", big.display(), t.elapsed().as_secs_f64());
    let scaled = localise_all(&big, &queries, &camera)?;
    let _ = std::fs::remove_file(&big);

    let report = serde_json::json!({
        "machine_cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "queries": queries.len(),
        "retrieval_scaling": scaling,
        "real_bundle": base,
        "bundle_29k": scaled,
    });
    let path = out_dir.join("hgvl_bench.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)?)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    eprintln!("wrote {}", path.display());
    Ok(())
}
