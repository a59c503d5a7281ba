//! plumb-scr-fit: how well SCR heads of several shapes fit a site, to tell compute from
//! ambiguity before choosing a design. Fills one training buffer from a mapping run's
//! keyframes (as `plumb-build build` does, sensor depth as targets), optionally a held-out
//! buffer from a query run (no augmentation), then trains every `--variant` on the same buffer
//! and writes the fit of each (median error to the depth target, share within 5 / 10 cm, share
//! reprojecting within 10 px) on the training and the held-out cells as JSON.
//!
//! A variant is `HIDDENxLAYERS:STEPS` with an optional `:rK` (K site regions from a k-means of
//! the keyframe positions; each cell gets the one-hot code of its camera's region, the oracle
//! code on held-out cells too), `:eK` (K region experts instead: one head per region, each on
//! its region's cells at 1/K of the batch; the oracle region's expert on held-out cells) and
//! `:sSECONDS` (wall-time budget, default none):
//!
//!     plumb-scr-fit --mapping hall/mapping --query hall/query \
//!         --variant 128x3:2000 --variant 512x4:20000 --variant 128x3:2000:r8 --out fit.json

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Parser;
use plumb_dataset::Dataset;
use plumb_features::{AlikedBackbone, SessionOptions};
use plumb_scr::{Encoder, InputGeometry};
use plumb_scr_train::buffer::Augmentation;
use plumb_scr_train::train::{evaluate, evaluate_experts};
use plumb_scr_train::{BufferBuilder, BufferOptions, DepthMap, FeatureBuffer, HeadShape, Regions, SampleRegions, TrainOptions, TrainStats, TrainingImage};
use serde::Serialize;

#[derive(Parser)]
#[command(name = "plumb-scr-fit", version, about = "Fit of SCR head variants on a site's keyframes (and held-out query frames): compute or ambiguity?")]
struct Args {
    /// Dataset-layout mapping run (colour, depth, poses).
    #[arg(long)]
    mapping: PathBuf,
    /// Dataset-layout query run with depth and poses: held-out cells (no augmentation).
    #[arg(long)]
    query: Option<PathBuf>,
    /// `HIDDENxLAYERS:STEPS[:rK][:sSECONDS]`, repeatable.
    #[arg(long = "variant", required = true)]
    variants: Vec<String>,
    /// Training cells at most (cells per image shrink to fit).
    #[arg(long, default_value_t = 400_000)]
    max_samples: usize,
    /// Augmented passes per keyframe.
    #[arg(long, default_value_t = 2)]
    passes: usize,
    /// Input size (the runtime's default).
    #[arg(long, default_value_t = 480)]
    width: usize,
    #[arg(long, default_value_t = 270)]
    height: usize,
    #[arg(long, default_value = "aliked-n16")]
    encoder: String,
    #[arg(long, default_value_t = 2)]
    threads: usize,
    #[arg(long)]
    out: Option<PathBuf>,
}

struct Variant {
    spec: String,
    shape: HeadShape,
    steps: usize,
    regions: usize,
    /// Region experts: one head per region, each trained on its region's cells only.
    experts: usize,
    seconds: f64,
}

fn parse_variant(spec: &str) -> anyhow::Result<Variant> {
    let bad = || format!("variant `{spec}`: expected HIDDENxLAYERS:STEPS[:rK][:sSECONDS], e.g. 128x3:2000:r8");
    let mut parts = spec.split(':');
    let shape = parts.next().with_context(bad)?;
    let (h, l) = shape.split_once('x').with_context(bad)?;
    let steps = parts.next().with_context(bad)?.parse().with_context(bad)?;
    let mut v = Variant {
        spec: spec.into(),
        shape: HeadShape { hidden: h.parse().with_context(bad)?, layers: l.parse().with_context(bad)? },
        steps,
        regions: 0,
        experts: 0,
        seconds: 0.0,
    };
    for p in parts {
        if let Some(k) = p.strip_prefix('r') {
            v.regions = k.parse().with_context(bad)?;
        } else if let Some(k) = p.strip_prefix('e') {
            v.experts = k.parse().with_context(bad)?;
        } else if let Some(s) = p.strip_prefix('s') {
            v.seconds = s.parse().with_context(bad)?;
        } else {
            bail!(bad());
        }
    }
    Ok(v)
}

#[derive(Clone, Serialize)]
struct VariantReport {
    spec: String,
    hidden: usize,
    layers: usize,
    regions: usize,
    train: TrainStats,
    held_out: Option<TrainStats>,
}

#[derive(Serialize)]
struct Report {
    mapping: PathBuf,
    query: Option<PathBuf>,
    training_cells: usize,
    held_out_cells: usize,
    buffer_seconds: f64,
    variants: Vec<VariantReport>,
}

fn fill(ds: &Dataset, encoder: Encoder, opts: BufferOptions) -> anyhow::Result<FeatureBuffer> {
    let cam = *ds.color_camera();
    let mut b = BufferBuilder::new(encoder, true, opts);
    for f in ds.frames() {
        let pose = ds.load_pose(f)?.with_context(|| format!("{}: no pose", f.name))?;
        let color = ds.load_color(f)?;
        let depth = ds.load_depth_in_colour(f)?;
        let depth = depth.as_ref().map(|d| DepthMap { metres: &d.metres, width: d.width as usize, height: d.height as usize, k: cam.pinhole });
        b.add(&TrainingImage { rgb: color.as_raw(), camera: cam, pose, depth })?;
    }
    Ok(b.buffer)
}

fn codes<'a>(of_sample: Option<&'a [u16]>, regions: Option<&Regions>) -> Option<SampleRegions<'a>> {
    of_sample.zip(regions).map(|(of_sample, r)| SampleRegions { of_sample, count: r.len() })
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let variants: Vec<Variant> = args.variants.iter().map(|s| parse_variant(s)).collect::<anyhow::Result<_>>()?;
    let mapping = Dataset::open(&args.mapping)?;
    let cam = *mapping.color_camera();
    let geom = InputGeometry::for_camera(args.width, args.height, plumb_scr::InputSizing::KeepWidth, cam.width, cam.height)?;
    let graph = plumb_features::locate::model_file(&AlikedBackbone::graph_name(&args.encoder))?;
    let bytes = std::fs::read(&graph).with_context(|| graph.display().to_string())?;
    let session = SessionOptions { intra_threads: args.threads, ..Default::default() };
    let t = Instant::now();
    let images = mapping.frames().len();
    let cells = (args.max_samples / (images * args.passes).max(1)).clamp(1, 1024);
    let train_buf = fill(&mapping, Encoder::new(&bytes, geom, session)?, BufferOptions { cells_per_image: cells, passes: args.passes, ..Default::default() })?;
    let held_out = match &args.query {
        Some(q) => Some(fill(
            &Dataset::open(q)?,
            Encoder::new(&bytes, geom, session)?,
            BufferOptions { cells_per_image: 128, passes: 1, augmentation: Augmentation::NONE, ..Default::default() },
        )?),
        None => None,
    };
    let buffer_seconds = t.elapsed().as_secs_f64();
    eprintln!("buffer: {} training cells, {} held out, {buffer_seconds:.0} s", train_buf.len(), held_out.as_ref().map_or(0, |b| b.len()));
    let (centre, scale) = plumb_scr_train::normalisation(&train_buf);
    let positions: Vec<_> = (0..images)
        .map(|i| mapping.load_pose(&mapping.frames()[i]).map(|p| p.map(|p| p.translation.vector)))
        .collect::<Result<Option<Vec<_>>, _>>()?
        .context("poses")?;

    let mut reports = Vec::new();
    for v in &variants {
        if v.experts > 0 {
            let r = experts(v, &train_buf, held_out.as_ref(), &positions, centre, scale)?;
            reports.push(r);
            write_report(&args, &train_buf, held_out.as_ref(), buffer_seconds, &reports)?;
            continue;
        }
        let regions = (v.regions > 0).then(|| Regions::fit(&positions, v.regions, 0));
        let of_train = regions.as_ref().map(|r| r.of_samples(&train_buf));
        let of_held = regions.as_ref().zip(held_out.as_ref()).map(|(r, b)| r.of_samples(b));
        let opts = TrainOptions { head: v.shape, iterations: v.steps, max_seconds: v.seconds, ..Default::default() };
        let every = (v.steps / 10).max(1);
        let (head, stats) = plumb_scr_train::train(&train_buf, centre, scale, &opts, codes(of_train.as_deref(), regions.as_ref()), &mut |step, loss| {
            if step % every == 0 {
                eprintln!("{}: step {step}, loss {loss:.2}", v.spec);
            }
        })?;
        let held = held_out.as_ref().map(|b| {
            let mut s = TrainStats::default();
            evaluate(&head, b, codes(of_held.as_deref(), regions.as_ref()), centre, scale, &mut s);
            s
        });
        eprintln!(
            "{}: {:.0} s; training cells median {:.3} m, {:.1} % within 10 cm; held out {}",
            v.spec,
            stats.seconds,
            stats.median_error_m,
            100.0 * stats.within_10cm,
            held.as_ref().map_or("-".into(), |h| format!("median {:.3} m, {:.1} % within 10 cm", h.median_error_m, 100.0 * h.within_10cm))
        );
        reports.push(VariantReport { spec: v.spec.clone(), hidden: v.shape.hidden, layers: v.shape.layers, regions: v.regions, train: stats, held_out: held });
        write_report(&args, &train_buf, held_out.as_ref(), buffer_seconds, &reports)?;
    }
    Ok(())
}

fn write_report(
    args: &Args,
    train_buf: &FeatureBuffer,
    held_out: Option<&FeatureBuffer>,
    buffer_seconds: f64,
    reports: &[VariantReport],
) -> anyhow::Result<()> {
    if let Some(out) = &args.out {
        let report = Report {
            mapping: args.mapping.clone(),
            query: args.query.clone(),
            training_cells: train_buf.len(),
            held_out_cells: held_out.map_or(0, |b| b.len()),
            buffer_seconds,
            variants: reports.to_vec(),
        };
        std::fs::write(out, serde_json::to_vec_pretty(&report)?).with_context(|| out.display().to_string())?;
    }
    Ok(())
}

/// K region experts ([`plumb_scr_train::train_experts`]); held-out cells go to their region's
/// expert (the oracle region).
fn experts(
    v: &Variant,
    train_buf: &FeatureBuffer,
    held_out: Option<&FeatureBuffer>,
    positions: &[nalgebra::Vector3<f64>],
    centre: [f32; 3],
    scale: f32,
) -> anyhow::Result<VariantReport> {
    let regions = Regions::fit(positions, v.experts, 0);
    let of_train = regions.of_samples(train_buf);
    let opts = TrainOptions { head: v.shape, iterations: v.steps, max_seconds: v.seconds, ..Default::default() };
    let every = (v.steps / 2).max(1);
    let codes = SampleRegions { of_sample: &of_train, count: regions.len() };
    let (heads, train) = plumb_scr_train::train_experts(train_buf, centre, scale, &opts, codes, &mut |step, loss| {
        if step % every == 0 {
            eprintln!("{}: step {step} (expert {}), loss {loss:.2}", v.spec, step / v.steps.max(1));
        }
    })?;
    let held = held_out.map(|b| {
        let of_held = regions.of_samples(b);
        let mut s = TrainStats::default();
        evaluate_experts(&heads, b, SampleRegions { of_sample: &of_held, count: regions.len() }, centre, scale, &mut s);
        s
    });
    eprintln!(
        "{}: {:.0} s; training cells median {:.3} m, {:.1} % within 10 px; held out {}",
        v.spec,
        train.seconds,
        train.median_error_m,
        100.0 * train.reproj_within_10px,
        held.as_ref().map_or("-".into(), |h| format!("median {:.3} m, {:.1} % within 10 px", h.median_error_m, 100.0 * h.reproj_within_10px))
    );
    Ok(VariantReport { spec: v.spec.clone(), hidden: v.shape.hidden, layers: v.shape.layers, regions: v.experts, train, held_out: held })
}
