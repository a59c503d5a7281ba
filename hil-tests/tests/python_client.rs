//! A client in a second language reads real poses across processes: tools/plumb_pose_client.py
//! (Python, ctypes structs, the `iceoryx2` 0.10.0 wheel) subscribes under a unique iceoryx2
//! prefix while this test publishes statuses and poses through `plumb_messages::services`, the
//! openers `plumb-run serve` uses; every field the client prints must equal what was sent.
//!
//! Needs the wheel in `$PLUMB_CACHE/tools-venv` (scripts/setup.sh installs it); without it the
//! test says `skipped: <why>` and passes.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use plumb_messages::services::{self, ServiceNames};
use plumb_messages::*;
use serde_json::{Value, json};

const CLIENT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../tools/plumb_pose_client.py");
const WHEEL_VERSION: &str = "0.10.0";
const POSES: u64 = 3;
/// Python start-up and the client's service open; generous for a loaded 2-core machine.
const STEP_TIMEOUT: Duration = Duration::from_secs(30);

fn unique_prefix() -> String {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).expect("clock").subsec_nanos();
    format!("plumb_t{}_{nanos}_", std::process::id())
}

/// A pose with a distinctive value in every field: codes that differ from each other, u64
/// values above 2^53 (and above i64::MAX), negative and fractional floats, 36 different
/// covariance entries. Floats have at most 15 significant digits (so every JSON parser reads
/// them exactly) except `confidence`, whose 17 digits show the client prints full precision.
fn distinctive_pose(i: u64) -> PoseMsg {
    let f = i as f64;
    PoseMsg {
        version: VERSION,
        method: Method::Fix as u32,
        status: PoseStatus::Degraded as u32,
        reason: Reason::ScrTooFewInliers as u32,
        flags: POSE_FLAG_VALID | POSE_FLAG_COVARIANCE | POSE_FLAG_JUMP,
        inliers: 1234 + i as u32,
        seq: 1000 + i,
        frame_seq: 77_000 + i,
        stamp_ns: 1_765_000_000_123_456_789 + i,
        capture_mono_ns: 5_000_000_001 + i,
        received_mono_ns: 5_000_000_002 + i,
        published_mono_ns: 5_000_000_003 + i,
        map_id: 0xFEDC_BA98_7654_3210,
        reset_counter: 4_000_000_007 + i,
        position: [1.25 + f, -2.5 - f, 0.001],
        orientation_xyzw: [0.125, -0.25, 0.375 + f / 8.0, 0.884651736929383],
        covariance: std::array::from_fn(|k| (k as f64 + 1.0) * 0.0625 + 100.0 * f),
        confidence: 0.1 + 0.2,
        latency_ms: 12.5 + f,
        compute_ms: 7.75 - f,
    }
}

fn distinctive_status() -> StatusMsg {
    StatusMsg {
        version: VERSION,
        state: ServiceState::Tracking as u32,
        last_reason: Reason::NoFrames as u32,
        pid: 424_242,
        map_id: 0xFEDC_BA98_7654_3210,
        config_hash: 0x0123_4567_89AB_CDEF,
        seq: 17,
        mono_ns: 6_000_000_000_000,
        counters: Counters {
            frames_in: 101,
            upstream_gaps: 102,
            overwritten: 103,
            invalid: 104,
            poses_out: 105,
            lost: 106,
            deadline_misses: 107,
            fixes_ok: 108,
            fixes_failed: 109,
            escalations: 110,
            reset_counter: 111,
        },
        latency_p50_ms: 3.5,
        latency_p99_ms: 21.25,
        latency_max_ms: 48.125,
        last_frame_age_ms: -1.0,
        budget_ms: 50.0,
    }
}

/// What the client must print for `m`: every field by name (destructured, so a new field must
/// be added here).
fn pose_json(m: &PoseMsg) -> Value {
    let PoseMsg {
        version,
        method,
        status,
        reason,
        flags,
        inliers,
        seq,
        frame_seq,
        stamp_ns,
        capture_mono_ns,
        received_mono_ns,
        published_mono_ns,
        map_id,
        reset_counter,
        position,
        orientation_xyzw,
        covariance,
        confidence,
        latency_ms,
        compute_ms,
    } = *m;
    json!({
        "type": "pose", "version": version, "method": method, "status": status, "reason": reason, "flags": flags,
        "inliers": inliers, "seq": seq, "frame_seq": frame_seq, "stamp_ns": stamp_ns, "capture_mono_ns": capture_mono_ns,
        "received_mono_ns": received_mono_ns, "published_mono_ns": published_mono_ns, "map_id": map_id,
        "reset_counter": reset_counter, "position": position, "orientation_xyzw": orientation_xyzw,
        "covariance": covariance.to_vec(), "confidence": confidence, "latency_ms": latency_ms, "compute_ms": compute_ms,
    })
}

fn status_json(m: &StatusMsg) -> Value {
    let StatusMsg {
        version,
        state,
        last_reason,
        pid,
        map_id,
        config_hash,
        seq,
        mono_ns,
        counters,
        latency_p50_ms,
        latency_p99_ms,
        latency_max_ms,
        last_frame_age_ms,
        budget_ms,
    } = *m;
    let Counters { frames_in, upstream_gaps, overwritten, invalid, poses_out, lost, deadline_misses, fixes_ok, fixes_failed, escalations, reset_counter } =
        counters;
    json!({
        "type": "status", "version": version, "state": state, "last_reason": last_reason, "pid": pid, "map_id": map_id,
        "config_hash": config_hash, "seq": seq, "mono_ns": mono_ns,
        "counters": {
            "frames_in": frames_in, "upstream_gaps": upstream_gaps, "overwritten": overwritten, "invalid": invalid,
            "poses_out": poses_out, "lost": lost, "deadline_misses": deadline_misses, "fixes_ok": fixes_ok,
            "fixes_failed": fixes_failed, "escalations": escalations, "reset_counter": reset_counter,
        },
        "latency_p50_ms": latency_p50_ms, "latency_p99_ms": latency_p99_ms, "latency_max_ms": latency_max_ms,
        "last_frame_age_ms": last_frame_age_ms, "budget_ms": budget_ms,
    })
}

/// Field-by-field differences between what the client printed and what was sent.
fn differences(got: &Value, want: &Value, path: &str, out: &mut Vec<String>) {
    match (got, want) {
        (Value::Object(g), Value::Object(w)) => {
            for (k, wv) in w {
                match g.get(k) {
                    Some(gv) => differences(gv, wv, &format!("{path}.{k}"), out),
                    None => out.push(format!("{path}.{k}: missing, sent {wv}")),
                }
            }
            for k in g.keys().filter(|k| !w.contains_key(*k)) {
                out.push(format!("{path}.{k}: printed, not a field"));
            }
        }
        (Value::Array(g), Value::Array(w)) if g.len() == w.len() => {
            for (i, (gv, wv)) in g.iter().zip(w).enumerate() {
                differences(gv, wv, &format!("{path}[{i}]"), out);
            }
        }
        _ if got == want => {}
        _ => out.push(format!("{path}: printed {got}, sent {want}")),
    }
}

/// The client, its stdout lines arriving on a channel.
struct Client {
    child: Child,
    lines: mpsc::Receiver<String>,
}

impl Client {
    fn start(python: &Path, prefix: &str, names: &ServiceNames) -> Self {
        let mut child = Command::new(python)
            .arg(CLIENT)
            .args(["--prefix", prefix, "--service", &names.pose, "--status-service", &names.status])
            .args(["--count", &POSES.to_string(), "--duration", "120", "--wait", "60"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("starting the Python client");
        let stdout = child.stdout.take().expect("client stdout");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Client { child, lines }
    }

    fn stderr(&mut self) -> String {
        let mut err = String::new();
        if let Some(mut e) = self.child.stderr.take() {
            let _ = e.read_to_string(&mut err);
        }
        err
    }

    /// Panics with the client's stderr when it exited.
    fn assert_running(&mut self, during: &str) {
        if let Some(status) = self.child.try_wait().expect("polling the client") {
            panic!("the Python client exited ({status}) {during}:\n{}", self.stderr());
        }
    }

    /// The next JSON line of `kind` ("pose", "status"), skipping others, parsed and as printed.
    fn next(&mut self, kind: &str) -> (Value, String) {
        let deadline = Instant::now() + STEP_TIMEOUT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    let v: Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("client line is not JSON ({e}): {line}"));
                    if v["type"] == kind {
                        return (v, line);
                    }
                }
                Err(_) => {
                    let _ = self.child.kill();
                    let _ = self.child.wait();
                    panic!("no {kind} line from the Python client within {STEP_TIMEOUT:?}:\n{}", self.stderr());
                }
            }
        }
    }

    /// Waits for the client's own exit after `--count` poses; it must succeed.
    fn wait_exit(mut self) {
        let deadline = Instant::now() + STEP_TIMEOUT;
        while Instant::now() < deadline {
            if let Some(status) = self.child.try_wait().expect("polling the client") {
                assert!(status.success(), "the Python client exited with {status}:\n{}", self.stderr());
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        panic!("the Python client did not exit after {POSES} poses:\n{}", self.stderr());
    }
}

impl Drop for Client {
    /// A failed assertion must not leave the client running (it holds the prefix's resources).
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Waits until `count()` (subscribers of a service) is at least one, the client still running.
fn wait_for_subscriber(client: &mut Client, what: &str, count: impl Fn() -> usize) {
    let deadline = Instant::now() + STEP_TIMEOUT;
    while count() < 1 {
        client.assert_running(&format!("before subscribing to {what}"));
        if Instant::now() > deadline {
            let _ = client.child.kill();
            let _ = client.child.wait();
            panic!("the Python client did not subscribe to {what} within {STEP_TIMEOUT:?}:\n{}", client.stderr());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Files and directories under `dir` (recursively) whose name contains `prefix`.
fn entries_with(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(dir) else { return };
    for entry in rd.flatten() {
        let path = entry.path();
        if entry.file_name().to_string_lossy().contains(prefix) {
            out.push(path.clone());
        }
        if path.is_dir() {
            entries_with(&path, prefix, out);
        }
    }
}

/// iceoryx2 keeps a per-prefix node counter in shared memory by design (`*.global_mgmt`, not
/// removed when the last node goes): this removes it when the test ends, passed or failed.
struct GlobalMgmtCleanup(String);

impl Drop for GlobalMgmtCleanup {
    fn drop(&mut self) {
        let mut found = Vec::new();
        entries_with(Path::new("/dev/shm"), &self.0, &mut found);
        for p in found.iter().filter(|p| is_global_mgmt(p)) {
            let _ = std::fs::remove_file(p);
        }
    }
}

fn is_global_mgmt(p: &Path) -> bool {
    p.to_string_lossy().ends_with(".global_mgmt")
}

#[test]
fn python_client_reads_every_field_across_processes() {
    let python = match plumb_hil_tests::tools_python(WHEEL_VERSION) {
        Ok(p) => p,
        Err(why) => {
            println!("skipped: {why}");
            return;
        }
    };
    let prefix = unique_prefix();
    let _cleanup = GlobalMgmtCleanup(prefix.clone());
    let names = ServiceNames::default();
    let sent: Vec<PoseMsg> = (0..POSES).map(distinctive_pose).collect();
    let status_sent = distinctive_status();
    let mut raw_lines = Vec::new();
    {
        let node = services::node(&prefix, "python-client-test").expect("node");
        let pose = services::pose(&node, &names.pose).expect("pose service");
        let pose_events = services::events(&node, &names.pose, None).expect("pose event service");
        let notifier = services::notifier(&pose_events, &names.pose).expect("pose notifier");
        let publisher = pose.publisher_builder().create().expect("pose publisher");
        let status = services::status(&node, &names.status).expect("status service");
        let status_publisher = status.publisher_builder().create().expect("status publisher");

        let mut client = Client::start(&python, &prefix, &names);
        wait_for_subscriber(&mut client, &names.pose, || pose.dynamic_config().number_of_subscribers());
        wait_for_subscriber(&mut client, &names.status, || status.dynamic_config().number_of_subscribers());

        status_publisher.send_copy(status_sent).expect("sending the status");
        let (status_got, _) = client.next("status");
        for (i, m) in sent.iter().enumerate() {
            publisher.send_copy(*m).expect("sending a pose");
            notifier.notify().expect("notifying the pose listeners");
            // One at a time: the client prints each before the next is sent.
            let (got, raw) = client.next("pose");
            raw_lines.push((i, raw));
            let mut diffs = Vec::new();
            differences(&got, &pose_json(m), &format!("pose {i}"), &mut diffs);
            assert!(diffs.is_empty(), "the Python client read other values than were sent:\n  {}", diffs.join("\n  "));
        }
        let mut diffs = Vec::new();
        differences(&status_got, &status_json(&status_sent), "status", &mut diffs);
        assert!(diffs.is_empty(), "the Python client read another status than was sent:\n  {}", diffs.join("\n  "));
        client.wait_exit();
        // Ports, services and node drop here, before the shared-memory check.
    }
    for (i, line) in &raw_lines {
        // Python's json prints floats with repr's shortest round-trip digits: all 17 here.
        assert!(line.contains("\"confidence\": 0.30000000000000004"), "pose {i}: confidence not printed at full precision: {line}");
    }

    // Nothing of this run is left in shared memory or iceoryx2's root directory (but the node
    // counter, see GlobalMgmtCleanup): the client and this test dropped all their resources.
    let root = services::config(&prefix).expect("config").global.root_path().to_string();
    let mut left = Vec::new();
    entries_with(Path::new("/dev/shm"), &prefix, &mut left);
    entries_with(Path::new(&root), &prefix, &mut left);
    left.retain(|p| !is_global_mgmt(p));
    assert!(left.is_empty(), "left behind under prefix {prefix}: {left:?}");
}
