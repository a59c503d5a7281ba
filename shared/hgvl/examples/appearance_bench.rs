//! What the appearance check's renders cost: the map decoded, merged per voxel and sorted into
//! cells once (as `Hgvl::open` does), then one render per query frame at its ground-truth pose,
//! at the check's default width, culled as the check culls.
//!
//! `cargo run --release -p plumb-hgvl --example appearance_bench -- BUNDLE QUERY_DIR OUT.json [--every N]`
//!
//! Writes the set-up time, the merged Gaussians' count, and per render the Gaussians in view
//! and the time (p50 / p95 / max). The check renders twice per frame it weighs
//! (shared/hgvl/README.md "The appearance check", "Cost").

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use plumb_bundle::Bundle;
use plumb_dataset::Dataset;
use plumb_hgvl::{AppearanceOptions, ReferenceMap};
use plumb_render::{RenderCamera, RenderOptions, render_cpu};
use serde_json::json;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted.get(((sorted.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(f64::NAN)
}

fn main() -> Res<()> {
    let mut args = std::env::args().skip(1);
    let (Some(bundle), Some(query), Some(out)) = (args.next(), args.next(), args.next()) else {
        return Err("usage: appearance_bench BUNDLE QUERY_DIR OUT.json [--every N]".into());
    };
    let mut every = 1usize;
    while let Some(flag) = args.next() {
        let value = args.next().ok_or_else(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--every" => every = value.parse::<usize>()?.max(1),
            other => return Err(format!("unknown flag {other}").into()),
        }
    }
    let bundle = Arc::new(Bundle::load(Path::new(&bundle))?);
    let map = ReferenceMap::new(&bundle)?;
    let t = Instant::now();
    let cells = map.gaussians()?.ok_or("the bundle holds no Gaussians")?;
    let setup_ms = t.elapsed().as_secs_f64() * 1e3;

    let ds = Dataset::open(Path::new(&query))?;
    let width = AppearanceOptions::default().width as u32;
    let cam = map.camera();
    let camera = cam.resized(width, ((cam.height as f64 * width as f64 / cam.width as f64).round() as u32).max(1));
    let opts = RenderOptions::default();
    let (mut ms, mut seen) = (Vec::new(), Vec::new());
    for f in ds.frames().iter().step_by(every) {
        let Some(pose) = ds.load_pose(f)? else { continue };
        let rc = RenderCamera::from_camera(&camera, &pose)?;
        let t = Instant::now();
        let visible = cells.visible(&rc, opts.near);
        let _ = render_cpu(&visible, &rc, &opts);
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        seen.push(visible.len() as f64);
    }
    ms.sort_by(f64::total_cmp);
    seen.sort_by(f64::total_cmp);
    let report = json!({
        "setup_ms": setup_ms,
        "merged_gaussians": cells.len(),
        "width": width,
        "renders": ms.len(),
        "render_ms": {"p50": percentile(&ms, 0.5), "p95": percentile(&ms, 0.95), "max": ms.last()},
        "visible_gaussians": {"p50": percentile(&seen, 0.5), "max": seen.last()},
    });
    std::fs::write(&out, serde_json::to_string_pretty(&report)?)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
