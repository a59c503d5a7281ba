//! render-bench: render time against Gaussian count and resolution, CPU and wgpu, as JSON.
//!
//! `render-bench [--out FILE] [--counts 10000,100000,1000000] [--sizes 480x270,960x540]
//!               [--repeats 3] [--batch 4] [--no-cpu] [--no-gpu]`
//!
//! The scene is a random cloud (SH degree 3) filling the view, seen from the origin with a
//! 60-degree horizontal field of view. Each entry is the median of `repeats` timed renders after
//! one warm-up; the wgpu numbers include upload-free rendering and read-back of all outputs,
//! and `gpu_batch` is the per-view time of one `render_batch` of `--batch` views.

use std::time::Instant;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use plumb_geometry::Pinhole;
use plumb_render::synthetic::random_cloud;
use plumb_render::{GpuRenderer, RenderCamera, RenderOptions, render_cpu};
use serde::Serialize;

#[derive(Serialize)]
struct Entry {
    backend: String,
    gaussians: usize,
    width: u32,
    height: u32,
    views: usize,
    ms_per_view_median: f64,
    ms_per_view_min: f64,
    /// Process CPU time (all threads, lavapipe's included) per view, from /proc/self/stat.
    cpu_ms_per_view: Option<f64>,
    repeats: usize,
}

#[derive(Serialize)]
struct Report {
    threads: usize,
    /// /proc/loadavg at the start: on a shared machine the wall times depend on it.
    loadavg: Option<String>,
    adapter: Option<String>,
    gpu_error: Option<String>,
    results: Vec<Entry>,
}

fn arg<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).map(String::as_str)
}

/// User + system CPU time of this process in ms (Linux), `None` elsewhere.
fn process_cpu_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks * 10.0) // USER_HZ = 100 on Linux
}

/// (median wall ms, min wall ms, CPU ms per run).
fn time_ms(repeats: usize, mut f: impl FnMut()) -> (f64, f64, Option<f64>) {
    f(); // warm-up
    let cpu0 = process_cpu_ms();
    let mut t: Vec<f64> = (0..repeats)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    let cpu = process_cpu_ms().zip(cpu0).map(|(b, a)| (b - a) / repeats as f64);
    t.sort_by(f64::total_cmp);
    (t[t.len() / 2], t[0], cpu)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let parse_list = |name: &str, default: &str| -> Vec<String> { arg(&args, name).unwrap_or(default).split(',').map(String::from).collect() };
    let counts: Vec<usize> = parse_list("--counts", "10000,100000,1000000").iter().map(|s| s.parse().expect("--counts: integers")).collect();
    let sizes: Vec<(u32, u32)> = parse_list("--sizes", "480x270,960x540")
        .iter()
        .map(|s| {
            let (w, h) = s.split_once('x').expect("--sizes: WxH");
            (w.parse().expect("width"), h.parse().expect("height"))
        })
        .collect();
    let repeats: usize = arg(&args, "--repeats").map(|s| s.parse().expect("--repeats")).unwrap_or(3).max(1);
    let batch: usize = arg(&args, "--batch").map(|s| s.parse().expect("--batch")).unwrap_or(4).max(1);
    let run_cpu = !args.iter().any(|a| a == "--no-cpu");
    let run_gpu = !args.iter().any(|a| a == "--no-gpu");
    let opts = RenderOptions::default();

    let (gpu, gpu_error) = if run_gpu {
        match GpuRenderer::new() {
            Ok(r) => (Some(r), None),
            Err(e) => (None, Some(e.to_string())),
        }
    } else {
        (None, None)
    };
    let loadavg = std::fs::read_to_string("/proc/loadavg").ok().map(|s| s.trim().to_string());
    let mut report =
        Report { threads: rayon::current_num_threads(), loadavg, adapter: gpu.as_ref().map(GpuRenderer::adapter_name), gpu_error, results: Vec::new() };

    for &n in &counts {
        let g = random_cloud(n, 42, 2.0, (2.0, 8.0), (0.004, 0.03), 3);
        let scene = gpu.as_ref().map(|r| r.upload(&g).expect("upload"));
        for &(w, h) in &sizes {
            let f = w as f64 / (2.0 * 30f64.to_radians().tan());
            let k = Pinhole { fx: f, fy: f, cx: (w as f64 - 1.0) / 2.0, cy: (h as f64 - 1.0) / 2.0 };
            let pose = |i: usize| {
                Isometry3::from_parts(Translation3::new(0.05 * i as f64, 0.0, 0.0), UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.02 * i as f64))
            };
            let cams: Vec<RenderCamera> = (0..batch).map(|i| RenderCamera::new(w, h, &k, &pose(i)).unwrap()).collect();
            let mut push = |backend: &str, views: usize, (med, min, cpu): (f64, f64, Option<f64>)| {
                let v = views as f64;
                let cpu = cpu.map(|c| c / v);
                eprintln!("{backend:>10} {n:>8} Gaussians {w}x{h}: {:.1} ms/view (min {:.1}, CPU {:.0} ms)", med / v, min / v, cpu.unwrap_or(f64::NAN));
                report.results.push(Entry {
                    backend: backend.into(),
                    gaussians: n,
                    width: w,
                    height: h,
                    views,
                    ms_per_view_median: med / v,
                    ms_per_view_min: min / v,
                    cpu_ms_per_view: cpu,
                    repeats,
                });
            };
            if run_cpu {
                push("cpu", 1, time_ms(repeats, || drop(render_cpu(&g, &cams[0], &opts))));
            }
            if let (Some(r), Some(s)) = (&gpu, &scene) {
                push("gpu", 1, time_ms(repeats, || drop(r.render(s, &cams[0], &opts).expect("gpu render"))));
                push("gpu_batch", batch, time_ms(repeats, || drop(r.render_batch(s, &cams, &opts).expect("gpu batch"))));
            }
        }
    }
    let json = serde_json::to_string_pretty(&report).expect("serialise");
    match arg(&args, "--out") {
        Some(path) => std::fs::write(path, json + "\n").unwrap_or_else(|e| panic!("{path}: {e}")),
        None => println!("{json}"),
    }
}
