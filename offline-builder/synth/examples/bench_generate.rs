//! Times a full generation and prints one JSON line (the measurement behind the README's
//! numbers; no timing is asserted in tests).
//!
//! `cargo run --release -p plumb-synth --example bench_generate -- [ci|hall] [seed] [out_dir|-] [overrides.toml]`
//! Without out_dir (or with `-`) a temporary folder is used and removed. RAYON_NUM_THREADS sets the threads.

use std::time::Instant;

use plumb_synth::{GenerateOptions, Preset, SynthConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let preset: Preset = args.get(1).map(String::as_str).unwrap_or("ci").parse()?;
    let seed: u64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let tmp = tempfile::tempdir()?;
    let out = args.get(3).filter(|a| *a != "-").map(std::path::PathBuf::from).unwrap_or_else(|| tmp.path().to_path_buf());
    let cfg = match args.get(4) {
        Some(path) => SynthConfig::with_overrides(preset, &std::fs::read_to_string(path)?)?,
        None => SynthConfig::preset(preset),
    };
    let t = Instant::now();
    let s = plumb_synth::generate(&cfg, &GenerateOptions { preset, seed, out, overwrite: true })?;
    let total = t.elapsed().as_secs_f64();
    let frames = s.mapping_frames + s.query_frames;
    println!(
        "{{\"preset\":\"{}\",\"seed\":{seed},\"threads\":{},\"width\":{},\"height\":{},\"mapping_frames\":{},\"query_frames\":{},\"objects\":{},\"seconds_world\":{:.3},\"seconds_mapping\":{:.3},\"seconds_query\":{:.3},\"seconds_total\":{total:.3},\"ms_per_frame\":{:.1},\"profile\":\"{}\"}}",
        preset.name(),
        rayon::current_num_threads(),
        s.width,
        s.height,
        s.mapping_frames,
        s.query_frames,
        s.objects,
        s.seconds_world,
        s.seconds_mapping,
        s.seconds_query,
        1000.0 * total / frames.max(1) as f64,
        if cfg!(debug_assertions) { "dev" } else { "release" }
    );
    Ok(())
}
