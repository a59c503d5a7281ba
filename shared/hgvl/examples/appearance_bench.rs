//! What the appearance check's renders cost: the map decoded, merged per voxel and sorted into
//! cells once (as `Hgvl::open` does), then one render per query frame at its ground-truth pose,
//! at the check's default width, culled as the check culls.
//!
//! `cargo run --release -p plumb-hgvl --example appearance_bench -- BUNDLE QUERY_DIR OUT.json [--every N] [--lod-pixels P] [--width W]`
//!
//! Writes the set-up time, the merged Gaussians' count, and per render the Gaussians in view
//! and the time (p50 / p95 / max), at the level of detail `P` (default: the check's) and at the
//! finest level (P = 0), with how far the two renders' correlations with the frame differ.
//! The check renders twice per frame it weighs (shared/hgvl/README.md "The appearance check",
//! "Cost").

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use plumb_bundle::Bundle;
use plumb_dataset::Dataset;
use plumb_features::RgbImage;
use plumb_hgvl::appearance::{AppearanceFrame, CellMap};
use plumb_hgvl::{AppearanceOptions, ReferenceMap};
use serde_json::json;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted.get(((sorted.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(f64::NAN)
}

fn main() -> Res<()> {
    let mut args = std::env::args().skip(1);
    let (Some(bundle), Some(query), Some(out)) = (args.next(), args.next(), args.next()) else {
        return Err("usage: appearance_bench BUNDLE QUERY_DIR OUT.json [--every N] [--lod-pixels P] [--width W]".into());
    };
    let mut every = 1usize;
    let mut check = AppearanceOptions::default();
    while let Some(flag) = args.next() {
        let value = args.next().ok_or_else(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--every" => every = value.parse::<usize>()?.max(1),
            "--lod-pixels" => check.lod_pixels = value.parse()?,
            "--width" => check.width = value.parse()?,
            other => return Err(format!("unknown flag {other}").into()),
        }
    }
    check.validate()?;
    let finest_check = AppearanceOptions { lod_pixels: 0.0, ..check };
    let bundle = Arc::new(Bundle::load(Path::new(&bundle))?);
    let map = ReferenceMap::new(&bundle)?;
    let t = Instant::now();
    let cells = map.gaussians()?.ok_or("the bundle holds no Gaussians")?;
    let setup_ms = t.elapsed().as_secs_f64() * 1e3;

    let ds = Dataset::open(Path::new(&query))?;
    let camera = *ds.color_camera();
    let frames: Vec<_> = ds.frames().iter().step_by(every).cloned().collect();
    let (mut lod, mut finest) = (Side::default(), Side::default());
    let mut ncc_gap = Vec::new();
    for (n, f) in frames.iter().enumerate() {
        let Some(pose) = ds.load_pose(f)? else { continue };
        let img = ds.load_color(f)?;
        let image = RgbImage::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw())?;
        let Some(frame) = AppearanceFrame::new(&image, &camera, check.width) else { continue };
        let a = lod.measure(&frame, cells, &pose, &check);
        let b = finest.measure(&frame, cells, &pose, &finest_check);
        if let (Some(a), Some(b)) = (a, b) {
            ncc_gap.push((a - b).abs());
        }
        eprint!("\rappearance_bench: {} of {} frames", n + 1, frames.len());
    }
    eprintln!();
    ncc_gap.sort_by(f64::total_cmp);
    let report = json!({
        "setup_ms": setup_ms,
        "merged_gaussians": cells.len(),
        "width": check.width,
        "lod_pixels": check.lod_pixels,
        "renders": lod.ms.len(),
        "lod": lod.summary(),
        "finest": finest.summary(),
        "ncc_gap_to_finest": {"p50": percentile(&ncc_gap, 0.5), "p95": percentile(&ncc_gap, 0.95), "max": ncc_gap.last()},
    });
    std::fs::write(&out, serde_json::to_string_pretty(&report)? + "\n")?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// One level-of-detail setting's renders: time (cull, render, compare) and Gaussians in view.
#[derive(Default)]
struct Side {
    ms: Vec<f64>,
    seen: Vec<f64>,
}

impl Side {
    fn measure(&mut self, frame: &AppearanceFrame, cells: &CellMap, pose: &plumb_geometry::Pose, o: &AppearanceOptions) -> Option<f64> {
        let t = Instant::now();
        let ncc = frame.resemblance(cells, pose, o);
        self.ms.push(t.elapsed().as_secs_f64() * 1e3);
        self.seen.push(frame.visible(cells, pose, o).map_or(0, |g| g.len()) as f64);
        ncc
    }

    fn summary(&mut self) -> serde_json::Value {
        self.ms.sort_by(f64::total_cmp);
        self.seen.sort_by(f64::total_cmp);
        let (ms, seen) = (&self.ms, &self.seen);
        json!({
            "render_ms": {"p50": percentile(ms, 0.5), "p95": percentile(ms, 0.95), "max": ms.last()},
            "visible_gaussians": {"p50": percentile(seen, 0.5), "max": seen.last()},
        })
    }
}
