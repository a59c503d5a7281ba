//! plumb-live-bench: latency of the live path across real processes. For each camera rate it
//! runs `plumb-run serve` on a bundle, `plumb-run listen` as the consumer and `plumb-run
//! camera` replaying a query run, once idle and once with precision fixes requested back to
//! back, and writes capture-to-publish and capture-to-consumer p50/p90/p99/max (against the
//! camera's scheduled capture times), frames sent / answered / overwritten and the fix results
//! as JSON. A benchmark, not a test: it asserts nothing.
//!
//! `plumb-live-bench --bundle hall.plumb --sequence hall/query [--rates 10,30] [--frames 150] [--out live-bench.json]`

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use serde_json::{Value, json};

#[derive(Parser)]
#[command(name = "plumb-live-bench", about = "Latency of serve + camera + listen across processes, idle and during fixes (JSON out).")]
struct Args {
    #[arg(long)]
    bundle: PathBuf,
    /// The query run the camera replays.
    #[arg(long)]
    sequence: PathBuf,
    /// Camera rates, frames per second.
    #[arg(long, value_delimiter = ',', default_value = "10,30")]
    rates: Vec<f64>,
    /// Frames per run.
    #[arg(long, default_value_t = 150)]
    frames: usize,
    /// SCR poses left out of the latency figures at the start of each run.
    #[arg(long, default_value_t = 5)]
    warmup: u64,
    /// Fix requests: frames and deadline.
    #[arg(long, default_value_t = 3)]
    fix_frames: u32,
    #[arg(long, default_value_t = 1500)]
    fix_deadline_ms: u32,
    /// Runtime settings passed to serve.
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, default_value = "live-bench.json")]
    out: PathBuf,
}

/// Kills the child when dropped (a failed run leaves no process behind).
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn sibling(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let path = exe.parent().context("no parent of the executable")?.join(name);
    anyhow::ensure!(path.is_file(), "{} not built next to plumb-live-bench", path.display());
    Ok(path)
}

fn terminate(child: &Child) {
    let _ = Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
}

fn load_average() -> Option<String> {
    std::fs::read_to_string("/proc/loadavg").ok().map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
}

fn run_once(args: &Args, run: &Path, rate: f64, with_fix: bool, n: usize) -> anyhow::Result<Value> {
    let prefix = format!("plumb_b{}_{n}_", std::process::id());
    let mut serve = Command::new(run);
    serve.args(["serve", "--bundle"]).arg(&args.bundle).args(["--prefix", &prefix]);
    if let Some(c) = &args.config {
        serve.arg("--config").arg(c);
    }
    let mut serve = Proc(serve.stderr(Stdio::piped()).stdout(Stdio::null()).spawn()?);
    // Wait for "ready" (the map is loaded and the services are offered).
    let mut lines = BufReader::new(serve.0.stderr.take().context("serve stderr")?).lines();
    let ready = lines.by_ref().map_while(Result::ok).find(|l| l.contains("ready:"));
    anyhow::ensure!(ready.is_some(), "serve did not become ready");
    let drain = std::thread::spawn(move || lines.map_while(Result::ok).collect::<Vec<_>>());

    let listen = Command::new(run)
        .args(["listen", "--json", "--quiet", "--warmup", &args.warmup.to_string(), "--prefix", &prefix])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()?;
    let mut listen = Proc(listen);
    std::thread::sleep(Duration::from_millis(500));
    let started = Instant::now();
    let camera = Command::new(run)
        .args(["camera", "--json", "--loop", "--prefix", &prefix, "--rate", &rate.to_string(), "--limit", &args.frames.to_string(), "--sequence"])
        .arg(&args.sequence)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()?;
    let mut camera = Proc(camera);
    let mut fixes = Vec::new();
    if with_fix {
        // Fixes back to back while the camera runs.
        while camera.0.try_wait()?.is_none() {
            let t = Instant::now();
            let o = Command::new(run)
                .args([
                    "request-fix",
                    "--json",
                    "--prefix",
                    &prefix,
                    "--frames",
                    &args.fix_frames.to_string(),
                    "--deadline-ms",
                    &args.fix_deadline_ms.to_string(),
                ])
                .output()?;
            let text = String::from_utf8_lossy(&o.stdout);
            let result: Value = text.lines().rev().find_map(|l| serde_json::from_str::<Value>(l).ok()).unwrap_or(Value::Null);
            fixes.push(json!({"exit": o.status.code(), "code": result["code"], "elapsed_ms": t.elapsed().as_secs_f64() * 1e3, "server_elapsed_ms": result["elapsed_ms"]}));
        }
    }
    let cam_out = camera.0.wait_with_output_ref()?;
    let camera_summary: Value = cam_out.lines().find_map(|l| serde_json::from_str(l).ok()).unwrap_or(Value::Null);
    let wall_s = started.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_millis(1500));
    terminate(&listen.0);
    let out = listen.0.wait_with_output_ref()?;
    let summary: Value = out.lines().filter_map(|l| serde_json::from_str::<Value>(l).ok()).find(|v| v["type"] == "summary").unwrap_or(Value::Null);
    terminate(&serve.0);
    let _ = serve.0.wait();
    let serve_log = drain.join().unwrap_or_default();
    plumb_messages::services::forget_prefix(&prefix);
    let counters = &summary["last_status"]["counters"];
    Ok(json!({
        "rate_hz": rate,
        "with_fix": with_fix,
        "frames_sent": camera_summary["sent"],
        "camera_send_lateness_ms": camera_summary["send_lateness_ms"],
        "frames_in": counters["frames_in"],
        "poses_out": counters["poses_out"],
        "overwritten": counters["overwritten"],
        "upstream_gaps": counters["upstream_gaps"],
        "invalid": counters["invalid"],
        "deadline_misses": counters["deadline_misses"],
        "escalations": counters["escalations"],
        "capture_to_publish_ms": summary["publish_latency_ms"],
        "capture_to_consumer_ms": summary["consumer_latency_ms"],
        "poses_by_method_status": summary["by_method_status"],
        "poses_missed_by_consumer": summary["poses_missed"],
        "fixes": fixes,
        "wall_s": wall_s,
        "serve_stopped": serve_log.iter().find(|l| l.contains("stopped:")),
    }))
}

/// `wait_with_output` for a child whose stdout was piped, leaving the guard in place.
trait WaitOutput {
    fn wait_with_output_ref(&mut self) -> anyhow::Result<String>;
}

impl WaitOutput for Child {
    fn wait_with_output_ref(&mut self) -> anyhow::Result<String> {
        let mut text = String::new();
        if let Some(mut out) = self.stdout.take() {
            std::io::Read::read_to_string(&mut out, &mut text)?;
        }
        self.wait()?;
        Ok(text)
    }
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let run = sibling("plumb-run")?;
    let load_before = load_average();
    let mut runs = Vec::new();
    let mut n = 0;
    for &rate in &args.rates {
        for with_fix in [false, true] {
            n += 1;
            eprintln!("plumb-live-bench: {rate} fps{} ...", if with_fix { " with fixes" } else { "" });
            let r = run_once(&args, &run, rate, with_fix, n)?;
            eprintln!(
                "  capture-to-publish p50 {} p99 {} ms; sent {} in {} out {} overwritten {}",
                r["capture_to_publish_ms"]["p50"], r["capture_to_publish_ms"]["p99"], r["frames_sent"], r["frames_in"], r["poses_out"], r["overwritten"]
            );
            runs.push(r);
        }
    }
    let report = json!({
        "bench": "live",
        "bundle": args.bundle,
        "sequence": args.sequence,
        "frames_per_run": args.frames,
        "warmup_poses": args.warmup,
        "cpus": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "load_average_before": load_before,
        "load_average_after": load_average(),
        "runs": runs,
    });
    std::fs::write(&args.out, serde_json::to_string_pretty(&report)?).with_context(|| args.out.display().to_string())?;
    eprintln!("plumb-live-bench: wrote {}", args.out.display());
    Ok(())
}
