//! PnP benchmark on generated 2D-3D correspondences.
//!
//!     cargo run --release -p plumb-geometry --example pnp_bench -- [--out DIR] [--problems N]
//!         [--repeats R] [--seed S] [--threshold PX] [--smoke] [--options JSON]
//!         [--outliers 0,0.5,...]
//!
//! Writes DIR/problems.json + problems.bin (the problems, for tools/pnp_bench_compare.py) and
//! DIR/plumb.json (results), then prints one line per setting. DIR defaults to
//! $PLUMB_CACHE/pnp_bench (~/.cache/plumb/pnp_bench). `--options` replaces the solver options
//! (AbsolutePoseOptions as JSON; missing fields take their defaults) for tuning runs; the
//! threshold always comes from `--threshold`. Measure in release mode.

mod bench;

use std::path::PathBuf;

use plumb_geometry::AbsolutePoseOptions;

fn main() {
    if let Err(e) = run() {
        eprintln!("pnp_bench: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let cache = std::env::var_os("PLUMB_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/plumb")))
        .ok_or("neither PLUMB_CACHE nor HOME is set")?;
    let mut out = cache.join("pnp_bench");
    let (mut per_setting, mut repeats, mut seed, mut threshold, mut smoke) = (20usize, 3usize, 2026u64, 5.0f64, false);
    // Library defaults, except the shared threshold and PoseLib's acceptance rule (a pose with
    // more than 3 inliers counts), so success rates compare like with like.
    let mut opts = AbsolutePoseOptions { min_inliers: 4, ..Default::default() };
    let mut outlier_filter: Option<Vec<f64>> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--out" => out = PathBuf::from(val()?),
            "--problems" => per_setting = val()?.parse()?,
            "--repeats" => repeats = val()?.parse()?,
            "--seed" => seed = val()?.parse()?,
            "--threshold" => threshold = val()?.parse()?,
            "--smoke" => smoke = true,
            "--options" => opts = serde_json::from_str(&val()?)?,
            "--outliers" => {
                outlier_filter = Some(val()?.split(',').map(str::parse).collect::<Result<Vec<f64>, _>>()?);
            }
            other => {
                return Err(format!("unknown argument {other} (see the file header for usage)").into());
            }
        }
    }
    let mut settings = bench::full_grid();
    if let Some(keep) = &outlier_filter {
        settings.retain(|s| keep.contains(&s.outlier_ratio));
    }
    if smoke {
        settings.retain(|s| s.points == 50 && s.noise_px == 2.0 && s.outlier_ratio == 0.5);
        per_setting = per_setting.min(2);
    }
    let problems = bench::generate(&settings, per_setting, seed);
    bench::write_problems(&out, &settings, &problems, threshold)?;
    let (set, problems) = bench::read_problems(&out)?;
    opts.max_reproj_px = threshold;
    let report = bench::solve_all(&set, &problems, &opts, repeats);
    std::fs::write(out.join("plumb.json"), serde_json::to_string_pretty(&report)?)?;
    println!("{:>9} {:>5} {:>5} {:>5} | {:>7} {:>9} {:>9} {:>9}", "camera", "n", "out", "noise", "success", "rot_deg", "trans_m", "ms");
    for r in &report.settings {
        let s = &r.setting;
        let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
        println!(
            "{:>9} {:>5} {:>5.2} {:>5.1} | {:>7.3} {:>9} {:>9} {:>9.3}",
            s.camera,
            s.points,
            s.outlier_ratio,
            s.noise_px,
            r.success_rate,
            f(r.median_rot_deg),
            f(r.median_trans_m),
            r.median_time_ms
        );
    }
    println!("wrote {}", out.display());
    Ok(())
}
