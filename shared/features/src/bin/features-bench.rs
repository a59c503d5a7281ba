//! features-bench: times ALIKED, LightGlue and the nearest-neighbour matcher on this machine
//! and writes the numbers as JSON.
//!
//!   features-bench [--image PNG] [--image2 PNG] [--threads N] [--iters N] [--spin] [--out FILE]
//!                  [--only aliked|lightglue] [--keypoints N,..] [--keep-denormals] [--ort-selu]
//!                  [--compare-selu] [--compare-lightglue DIR]
//!
//! Wall-clock and process CPU time are both reported: on a machine shared with other work
//! the wall clock includes waiting for a core, the CPU time does not.
//!
//! Defaults: kitchen50 frames 000150 / 000160 from ../shared/data, 2 intra-op threads,
//! 10 timed runs after 2 warm-up runs, JSON to stdout.

use std::path::PathBuf;
use std::time::Instant;

use plumb_features::{
    Aliked, AlikedBackbone, AlikedOptions, FolderStore, LightGlue, LightGlueOptions, MatchInput, Matches, NnOptions, RgbImage, SessionOptions, match_nn,
};
use serde_json::json;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

struct Args {
    image: PathBuf,
    image2: PathBuf,
    threads: usize,
    iters: usize,
    out: Option<PathBuf>,
    spin: bool,
    /// Keep subnormal floats (the setting before `flush_denormals`), for before/after runs.
    keep_denormals: bool,
    /// ONNX Runtime's own SELU kernel instead of plumb's (`plumb_selu` off), for before/after runs.
    ort_selu: bool,
    /// Time ALIKED with both SELU kernels, alternating run by run ("this" is the one asked for).
    compare_selu: bool,
    /// Only this part: `aliked` or `lightglue` (both by default).
    only: Option<String>,
    /// A second models folder whose LightGlue graphs are timed against the cache's,
    /// interleaved run by run (the machine's drift hits both alike).
    compare: Option<PathBuf>,
    /// Keypoints per image of the LightGlue and mutual-NN pairs.
    keypoints: Vec<usize>,
}

fn parse() -> Res<Args> {
    let kit = PathBuf::from("../shared/data/kitchen50");
    let mut a = Args {
        image: kit.join("frame-000150.color.png"),
        image2: kit.join("frame-000160.color.png"),
        threads: 2,
        iters: 10,
        out: None,
        spin: false,
        keep_denormals: false,
        ort_selu: false,
        compare_selu: false,
        only: None,
        compare: None,
        keypoints: vec![128, 256, 512, 1024],
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--image" => a.image = val()?.into(),
            "--image2" => a.image2 = val()?.into(),
            "--threads" => a.threads = val()?.parse()?,
            "--iters" => a.iters = val()?.parse()?,
            "--out" => a.out = Some(val()?.into()),
            "--spin" => a.spin = true,
            "--keep-denormals" => a.keep_denormals = true,
            "--ort-selu" => a.ort_selu = true,
            "--compare-selu" => a.compare_selu = true,
            "--compare-lightglue" => a.compare = Some(val()?.into()),
            "--keypoints" => a.keypoints = val()?.split(',').map(|v| v.trim().parse()).collect::<Result<_, _>>()?,
            "--only" => {
                let part = val()?;
                if !["aliked", "lightglue"].contains(&part.as_str()) {
                    return Err(format!("--only takes aliked or lightglue, got {part}").into());
                }
                a.only = Some(part)
            }
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    Ok(a)
}

/// Times `f` (2 warm-up runs, then `iters`), returning stats in milliseconds.
fn time<T>(iters: usize, mut f: impl FnMut() -> Res<T>) -> Res<(serde_json::Value, T)> {
    let mut last = f()?;
    last = f().map(|_| last)?;
    let mut ms = Vec::with_capacity(iters);
    let cpu0 = process_cpu_ms();
    for _ in 0..iters {
        let t = Instant::now();
        last = f()?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let cpu_ms = (process_cpu_ms() - cpu0) / iters as f64;
    let mut stats = summary(&mut ms);
    stats["cpu_ms_per_run"] = json!(cpu_ms);
    Ok((stats, last))
}

/// Times `a` and `b` alternately, swapping which runs first each round, so that drift of the
/// machine's speed hits both alike (after one warm-up run each).
fn time_alternating<A, B>(rounds: usize, mut a: impl FnMut() -> Res<A>, mut b: impl FnMut() -> Res<B>) -> Res<(serde_json::Value, serde_json::Value)> {
    a()?;
    b()?;
    let (mut ta, mut tb) = (Vec::with_capacity(rounds), Vec::with_capacity(rounds));
    for round in 0..rounds {
        let b_first = round % 2 == 1;
        for run_b in [b_first, !b_first] {
            let t = Instant::now();
            if run_b {
                b()?;
            } else {
                a()?;
            }
            let ms = t.elapsed().as_secs_f64() * 1e3;
            if run_b { tb.push(ms) } else { ta.push(ms) }
        }
    }
    Ok((summary(&mut ta), summary(&mut tb)))
}

/// Run count, min, p50, p90, max and mean of `ms` (sorted in place).
fn summary(ms: &mut [f64]) -> serde_json::Value {
    ms.sort_by(f64::total_cmp);
    // Nearest rank, the definition of plumb_geometry::stats::percentile (this crate may not
    // depend on plumb-geometry): the smallest sample with at least p of the samples <= it.
    let pct = |p: f64| ms[(((p * 100.0).round() * ms.len() as f64 / 100.0).ceil() as usize).clamp(1, ms.len()) - 1];
    json!({
        "runs": ms.len(), "min_ms": ms[0], "p50_ms": pct(0.5), "p90_ms": pct(0.9), "max_ms": ms[ms.len() - 1],
        "mean_ms": ms.iter().sum::<f64>() / ms.len() as f64,
    })
}

/// User + system CPU time of this process (all threads) from /proc/self/stat, in ms.
fn process_cpu_ms() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // Linux reports these in USER_HZ, 100 per second on every mainstream configuration.
    (ticks(11) + ticks(12)) * 10.0
}

fn main() -> Res<()> {
    let args = parse()?;
    // Other work on the machine inflates wall-clock times; the load average says how much.
    let load_start = std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim().to_string();
    let session = SessionOptions {
        intra_threads: args.threads,
        spin_wait: args.spin,
        flush_denormals: !args.keep_denormals,
        plumb_selu: !args.ort_selu,
        ..Default::default()
    };
    let runs = |part: &str| args.only.as_deref().is_none_or(|o| o == part);
    let img = RgbImage::open(&args.image)?;
    let img2 = RgbImage::open(&args.image2)?;

    let mut aliked_rows = Vec::new();
    let mut aliked = Aliked::new(AlikedOptions { session, ..Default::default() })?;
    let sizes: &[(usize, usize)] = if runs("aliked") { &[(320, 180), (480, 270), (640, 480), (960, 540)] } else { &[] };
    for &(w, h) in sizes {
        let im = if (w, h) == (img.width, img.height) { img.clone() } else { img.resized(w, h)? };
        let (stats, f) = time(args.iters, || Ok(aliked.extract(&im)?))?;
        eprintln!("aliked-n16 {w}x{h}: {} keypoints, p50 {:.1} ms", f.len(), stats["p50_ms"].as_f64().unwrap_or(0.0));
        let (dense, _) = time(args.iters, || Ok(aliked.dense_maps(&im)?.score_map.len()))?;
        aliked_rows.push(json!({"model": "aliked-n16", "width": w, "height": h, "keypoints": f.len(),
            "extract": stats, "dense_graph_with_copy_out": dense}));
    }
    // plumb's SELU kernel against ONNX Runtime's, run by run on the same images.
    let mut selu_rows = Vec::new();
    if args.compare_selu && runs("aliked") {
        let other_session = SessionOptions { plumb_selu: !session.plumb_selu, ..session };
        let mut other = Aliked::new(AlikedOptions { session: other_session, ..Default::default() })?;
        let mut other_backbone = AlikedBackbone::new("aliked-n16", other_session)?;
        let mut backbone = AlikedBackbone::new("aliked-n16", session)?;
        for &(w, h) in sizes {
            let im = if (w, h) == (img.width, img.height) { img.clone() } else { img.resized(w, h)? };
            let (sa, sb) = time_alternating(args.iters.max(2), || aliked.extract(&im).map_err(Into::into), || other.extract(&im).map_err(Into::into))?;
            let ms = |v: &serde_json::Value| v["p50_ms"].as_f64().unwrap_or(0.0);
            eprintln!(
                "aliked-n16 {w}x{h}: plumb_selu {} p50 {:.1} ms, plumb_selu {} p50 {:.1} ms",
                session.plumb_selu,
                ms(&sa),
                other_session.plumb_selu,
                ms(&sb)
            );
            selu_rows.push(json!({"what": "extract", "width": w, "height": h, "this": sa, "other": sb}));
        }
        let bb_img = img.resized(480, 288)?;
        let (sa, sb) = time_alternating(args.iters.max(2), || backbone.run(&bb_img).map_err(Into::into), || other_backbone.run(&bb_img).map_err(Into::into))?;
        selu_rows.push(json!({"what": "backbone", "width": 480, "height": 288, "this": sa, "other": sb}));
    }

    // The Rust part between the graphs: keypoint detection on a 480x270 score map.
    let small = img.resized(480, 270)?;
    let maps = aliked.dense_maps(&small)?;
    let iters_aliked = if runs("aliked") { args.iters } else { 1 };
    let (dkd_stats, n_dkd) = time(iters_aliked, || Ok(plumb_features::dkd::detect(&maps.score_map, 480, 270, &aliked.options().detection).scores.len()))?;
    eprintln!("dkd 480x270: {n_dkd} keypoints, p50 {:.2} ms", dkd_stats["p50_ms"].as_f64().unwrap_or(0.0));

    let mut backbone = AlikedBackbone::new("aliked-n16", session)?;
    let bb_img = img.resized(480, 288)?;
    let (bb, _) = time(iters_aliked, || Ok(backbone.run(&bb_img)?.s8.len()))?;

    let mut lg_rows = Vec::new();
    let mut nn_rows = Vec::new();
    let mut compare_rows = Vec::new();
    let counts: &[usize] = if runs("lightglue") { &args.keypoints } else { &[] };
    for &n in counts {
        let mut ex = Aliked::new(AlikedOptions { session, ..Default::default() }.with_limits(0.0, Some(n)))?;
        let (fa, fb) = (ex.extract(&img)?, ex.extract(&img2)?);
        for (mode, opts) in [("adaptive", LightGlueOptions::default()), ("all_layers", LightGlueOptions::non_adaptive())] {
            let mut lg = LightGlue::new(LightGlueOptions { session, ..opts })?;
            let (stats, m) = time(args.iters, || Ok(lg.match_pair(&MatchInput::from(&fa), &MatchInput::from(&fb))?))?;
            let ms = |k: &str| stats[k].as_f64().unwrap_or(0.0);
            eprintln!("lightglue {n}x{n} {mode}: {} matches, {} layers, p50 {:.1} ms, min {:.1} ms", m.matches.len(), m.layers_run, ms("p50_ms"), ms("min_ms"));
            lg_rows.push(json!({"keypoints": [fa.len(), fb.len()], "mode": mode, "matches": m.matches.len(),
                "layers_run": m.layers_run, "time": stats}));
            if let Some(dir) = &args.compare {
                let mut other = LightGlue::from_store(*lg.options(), &FolderStore { root: dir.clone() })?;
                let (ia, ib) = (MatchInput::from(&fa), MatchInput::from(&fb));
                let mut mb = Matches::default();
                let (sa, sb) = time_alternating(
                    args.iters.max(2),
                    || lg.match_pair(&ia, &ib).map_err(Into::into),
                    || {
                        mb = other.match_pair(&ia, &ib)?;
                        Ok(())
                    },
                )?;
                let same = m.matches.iter().filter(|x| mb.matches.contains(x)).count();
                let ms = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(0.0);
                eprintln!(
                    "lightglue {n}x{n} {mode}: cache p50 {:.1} / min {:.1} ms, {} p50 {:.1} / min {:.1} ms; {same} of {} matches shared",
                    ms(&sa, "p50_ms"),
                    ms(&sa, "min_ms"),
                    dir.display(),
                    ms(&sb, "p50_ms"),
                    ms(&sb, "min_ms"),
                    m.matches.len()
                );
                compare_rows.push(json!({"keypoints": [fa.len(), fb.len()], "mode": mode, "cache": sa, "other": sb,
                    "other_dir": dir.display().to_string(), "matches_cache": m.matches.len(), "matches_other": mb.matches.len(),
                    "matches_shared": same, "layers_run": [m.layers_run, mb.layers_run]}));
            }
        }
        let (stats, m) = time(args.iters, || Ok(match_nn(&fa.descriptors, &fb.descriptors, 128, &NnOptions::default())?))?;
        nn_rows.push(json!({"keypoints": [fa.len(), fb.len()], "matches": m.matches.len(), "time": stats}));
    }

    let report = json!({
        "bench": "features-bench",
        "onnxruntime": plumb_features::locate::ORT_VERSION,
        "intra_op_threads": args.threads,
        "inter_op_threads": 1,
        "flush_denormals": session.flush_denormals,
        "plumb_selu": session.plumb_selu,
        "only": args.only,
        "available_cpus": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "loadavg_at_start": load_start,
        "loadavg_at_end": std::fs::read_to_string("/proc/loadavg").unwrap_or_default().trim(),
        "images": [args.image.display().to_string(), args.image2.display().to_string()],
        "aliked": aliked_rows,
        "aliked_backbone_480x288": bb,
        "dkd_480x270": dkd_stats,
        "lightglue": lg_rows,
        "mutual_nn": nn_rows,
        "lightglue_compare": compare_rows,
        "selu_compare": selu_rows,
    });
    let text = serde_json::to_string_pretty(&report)?;
    match args.out {
        Some(p) => std::fs::write(&p, text + "\n")?,
        None => println!("{text}"),
    }
    Ok(())
}
