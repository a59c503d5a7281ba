//! HGVL latency A/B: two option sets on the same frames, alternating frame by frame.
//!
//! `cargo run --release -p plumb-hgvl --example hgvl_ab -- BUNDLE QUERY_DIR OUT.json [--every N] [--a FILE] [--b FILE]`
//!
//! FILE is a runtime config (configs/runtime.toml's layout; only its `[hgvl]` tables are read,
//! over the defaults). Separate replays of the same config on this shared 2-core machine drift
//! by up to 50 % in p95 within minutes; here both configs see the same drift, because each frame
//! is localised by both, in turns (A first on even frames, B first on odd ones), in one process.
//! Writes p50 / p95 / p99 per config, the localised and wrong (> 10 deg or > 1 m) counts, and how
//! many frames got the same answer from both.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use plumb_bundle::Bundle;
use plumb_dataset::Dataset;
use plumb_features::RgbImage;
use plumb_geometry::metrics::pose_errors;
use plumb_hgvl::{Hgvl, HgvlOptions};
use serde_json::json;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// The `[hgvl]` tables of a runtime config over the defaults (none: the defaults).
fn options(file: Option<&Path>) -> Res<HgvlOptions> {
    let Some(file) = file else { return Ok(HgvlOptions::default()) };
    let text = std::fs::read_to_string(file).map_err(|e| format!("{}: {e}", file.display()))?;
    let doc: toml::Table = toml::from_str(&text).map_err(|e| format!("{}: {e}", file.display()))?;
    let hgvl = doc.get("hgvl").cloned().unwrap_or(toml::Value::Table(toml::Table::new()));
    let opts: HgvlOptions = hgvl.try_into().map_err(|e| format!("{}: [hgvl]: {e}", file.display()))?;
    opts.check().map_err(|e| format!("{}: {e}", file.display()))?;
    Ok(opts)
}

fn summary(ms: &[f64]) -> serde_json::Value {
    let mut s = ms.to_vec();
    s.sort_by(f64::total_cmp);
    let p = |q: f64| plumb_geometry::stats::percentile(&s, q);
    json!({"p50": p(50.0), "p95": p(95.0), "p99": p(99.0), "max": s.last().copied().unwrap_or(0.0), "count": s.len()})
}

fn main() -> Res<()> {
    let mut args = std::env::args().skip(1);
    let (Some(bundle), Some(query), Some(out)) = (args.next(), args.next(), args.next()) else {
        return Err("usage: hgvl_ab BUNDLE QUERY_DIR OUT.json [--every N] [--a FILE] [--b FILE]".into());
    };
    let (mut every, mut a_file, mut b_file) = (1usize, None::<PathBuf>, None::<PathBuf>);
    while let Some(flag) = args.next() {
        let value = args.next().ok_or_else(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--every" => every = value.parse::<usize>()?.max(1),
            "--a" => a_file = Some(value.into()),
            "--b" => b_file = Some(value.into()),
            other => return Err(format!("unknown flag {other}").into()),
        }
    }
    let bundle = Arc::new(Bundle::load(Path::new(&bundle))?);
    let mut hgvl = [Hgvl::open(&bundle, &options(a_file.as_deref())?)?, Hgvl::open(&bundle, &options(b_file.as_deref())?)?];
    let ds = Dataset::open(Path::new(&query))?;
    let camera = *ds.color_camera();
    let frames: Vec<_> = ds.frames().iter().step_by(every).cloned().collect();
    let mut latency = [Vec::new(), Vec::new()];
    let (mut localised, mut wrong, mut same) = ([0usize; 2], [0usize; 2], 0usize);
    for (n, f) in frames.iter().enumerate() {
        let img = ds.load_color(f)?;
        let image = RgbImage::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw())?;
        let gt = ds.load_pose(f)?;
        let mut poses = [None, None];
        let order = if n % 2 == 0 { [0, 1] } else { [1, 0] };
        for k in order {
            let t = Instant::now();
            let r = hgvl[k].localise(&image, &camera, None)?;
            latency[k].push(t.elapsed().as_secs_f64() * 1e3);
            poses[k] = r.pose();
        }
        for k in 0..2 {
            if let Some(p) = &poses[k] {
                localised[k] += 1;
                if let Some(g) = &gt {
                    let e = pose_errors(p, g);
                    wrong[k] += usize::from(e.rot_deg > 10.0 || e.trans_m > 1.0);
                }
            }
        }
        same += usize::from(match (&poses[0], &poses[1]) {
            (Some(a), Some(b)) => (a.translation.vector - b.translation.vector).norm() < 1e-9,
            (None, None) => true,
            _ => false,
        });
        eprint!("\rhgvl_ab: {} of {} frames", n + 1, frames.len());
    }
    eprintln!();
    let side = |k: usize, file: &Option<PathBuf>| json!({"config": file.as_ref().map(|f| f.display().to_string()), "latency_ms": summary(&latency[k]), "localised": localised[k], "wrong_poses": wrong[k]});
    let report = json!({"frames": frames.len(), "every": every, "same_outcome": same, "a": side(0, &a_file), "b": side(1, &b_file)});
    std::fs::write(&out, serde_json::to_string_pretty(&report)? + "\n")?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
