//! The live service across real processes: `plumb-run serve`, `camera`, `listen` and
//! `request-fix` (and, for garbage frames and raw requests, this test process itself on
//! plumb_messages::services), each test under its own iceoryx2 prefix, on kitchen50 frames with
//! a tiny SCR head (its poses are mostly LOST: the tests assert structure, not accuracy).
//!
//! Faults covered (../shared/RUNTIME.md numbering): 1 camera killed and restarted, 2 plumb
//! killed and restarted, 3 plumb killed mid-fix, 4 fix client killed mid-fix, 5 burst at 5x,
//! 6 a pose subscriber that never reads, 7 garbage frames, 9 stamps echoed exactly and every
//! frame answered or counted, 10 bundle swapped by rename and a damaged bundle at start,
//! 12 stale resources of a killed plumb, 13 invalid / concurrent fix requests and a deadline
//! shorter than HGVL, 14 SIGTERM. Every test ends by checking that nothing of its prefix is
//! left in /dev/shm; every child process is killed and reaped on every path (`Proc`'s Drop).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use plumb_hil_tests::{KITCHEN50, build_kitchen_bundle_with_scr, kitchen_frames, workspace_binary};
use plumb_messages::services::{self, monotonic_ns};
use plumb_messages::{FRAME_FLAG_INTRINSICS, FixCode, FixRequest, FixResponseKind, FrameHeader, PixelFormat, VERSION};
use serde_json::Value;

const MAP: [u32; 8] = [150, 154, 158, 162, 166, 170, 174, 178];
/// The camera's frames: kitchen50 frames not in the map, played at 10 fps (dataset.toml).
const QUERY_FRAMES: usize = 20;
/// tools/plumb_pose_client.py and the wheel it is written for (scripts/setup.sh installs it).
const PYTHON_CLIENT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../tools/plumb_pose_client.py");
const WHEEL_VERSION: &str = "0.10.0";
const FPS: f64 = 10.0;

struct Data {
    _dir: tempfile::TempDir,
    /// The site bundle, and a second one of the same frames with another SCR head (another
    /// map id).
    bundle: PathBuf,
    other: PathBuf,
    query: PathBuf,
}

/// Built once per test binary (about half a minute; the second bundle reuses the cache).
fn data() -> &'static Data {
    static DATA: OnceLock<Data> = OnceLock::new();
    DATA.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let bundle = build_kitchen_bundle_with_scr(dir.path(), &MAP, 60);
        let other = build_kitchen_bundle_with_scr(dir.path(), &MAP, 40);
        let numbers: Vec<u32> = (151..200).filter(|n| !MAP.contains(n)).take(QUERY_FRAMES).collect();
        let query = dir.path().join("query");
        kitchen_frames(&query, &numbers).unwrap();
        // Stamps i / 10 s: the camera sends at 10 fps with stamp_ns = (i / 10 * 1e9) as u64.
        std::fs::write(query.join("dataset.toml"), format!("frame_rate = {FPS:.1}\n")).unwrap();
        Data { _dir: dir, bundle, other, query }
    })
}

/// The capture stamp the camera gives frame `seq` of the query run (dataset timestamps).
fn expected_stamp(seq: u64) -> u64 {
    let i = seq % QUERY_FRAMES as u64;
    ((i as f64 / FPS) * 1e9) as u64
}

// ---------------------------------------------------------------------------------------------
// Processes

/// A child process with its stdout and stderr collected line by line (with arrival times);
/// killed and reaped when dropped, so a failing test leaves no process behind.
struct Proc {
    name: String,
    child: Child,
    out: Arc<Mutex<Vec<(Instant, String)>>>,
    err: Arc<Mutex<Vec<(Instant, String)>>>,
    readers: Vec<JoinHandle<()>>,
    status: Option<ExitStatus>,
}

fn collect(stream: impl std::io::Read + Send + 'static, into: Arc<Mutex<Vec<(Instant, String)>>>) -> JoinHandle<()> {
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines() {
            let Ok(line) = line else { break };
            into.lock().unwrap().push((Instant::now(), line));
        }
    })
}

impl Proc {
    fn spawn(name: &str, mut cmd: Command) -> Proc {
        let mut child = cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap_or_else(|e| panic!("{name}: {e}"));
        let (out, err) = (Arc::default(), Arc::default());
        let readers = vec![collect(child.stdout.take().unwrap(), Arc::clone(&out)), collect(child.stderr.take().unwrap(), Arc::clone(&err))];
        Proc { name: name.into(), child, out, err, readers, status: None }
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn signal(&self, sig: &str) {
        let ok = Command::new("kill").args(["-s", sig, &self.pid().to_string()]).status().unwrap().success();
        assert!(ok, "kill -s {sig} {}", self.name);
    }

    fn running(&mut self) -> bool {
        self.poll().is_none()
    }

    fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().unwrap();
        }
        self.status
    }

    /// Waits for the exit; `None` when it is still running after `timeout`.
    fn wait(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if let Some(s) = self.poll() {
                // All output is in once the pipes close.
                for r in self.readers.drain(..) {
                    let _ = r.join();
                }
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    /// Waits for the exit and returns its code; panics (the process is then killed) on a
    /// timeout or a signal.
    fn exit_code(&mut self, timeout: Duration) -> i32 {
        let s = self.wait(timeout).unwrap_or_else(|| panic!("{} still running after {timeout:?}; stderr: {}", self.name, self.stderr()));
        s.code().unwrap_or_else(|| panic!("{} ended by a signal: {s:?}; stderr: {}", self.name, self.stderr()))
    }

    fn stderr(&self) -> String {
        self.err.lock().unwrap().iter().map(|(_, l)| l.as_str()).collect::<Vec<_>>().join("\n")
    }

    /// The stdout lines that are JSON objects, with their arrival times.
    fn json(&self) -> Vec<(Instant, Value)> {
        self.out.lock().unwrap().iter().filter_map(|(t, l)| serde_json::from_str::<Value>(l).ok().map(|v| (*t, v))).collect()
    }

    /// Waits until a JSON line of stdout satisfies `pred` (or the process ends); returns it.
    fn wait_json(&mut self, timeout: Duration, pred: impl Fn(&Value) -> bool) -> Option<(Instant, Value)> {
        self.wait_json_since(None, timeout, pred)
    }

    /// The first matching line printed at or after `since` (all lines when None).
    fn wait_json_since(&mut self, since: Option<Instant>, timeout: Duration, pred: impl Fn(&Value) -> bool) -> Option<(Instant, Value)> {
        let end = Instant::now() + timeout;
        let hit = |lines: Vec<(Instant, Value)>| lines.into_iter().find(|(at, v)| since.is_none_or(|s| *at >= s) && pred(v));
        loop {
            if let Some(hit) = hit(self.json()) {
                return Some(hit);
            }
            if Instant::now() >= end || !self.running() {
                // One last look: the process may have printed it just before ending.
                return hit(self.json());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn wait_stderr(&mut self, timeout: Duration, needle: &str) -> bool {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if self.stderr().contains(needle) {
                return true;
            }
            if !self.running() {
                std::thread::sleep(Duration::from_millis(50));
                return self.stderr().contains(needle);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.poll().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn plumb_run(args: &[&str], prefix: &str) -> Command {
    let mut c = Command::new(workspace_binary("plumb-run"));
    c.args(args).args(["--prefix", prefix]);
    c
}

/// `serve` on `bundle`, once it says it is ready; returns it with the map id it printed.
fn serve(prefix: &str, bundle: &Path) -> (Proc, String) {
    let mut c = plumb_run(&["serve"], prefix);
    c.arg("--bundle").arg(bundle);
    let mut p = Proc::spawn("serve", c);
    assert!(p.wait_stderr(Duration::from_secs(120), "ready: map "), "serve did not get ready: {}", p.stderr());
    let err = p.stderr();
    let id = err.split("ready: map ").nth(1).and_then(|s| s.split_whitespace().next()).unwrap().to_string();
    assert_eq!(id.len(), 16, "{err}");
    (p, id)
}

/// `listen --json`, once it has seen serve's status (history 1: at once when serve runs).
fn listen(prefix: &str) -> Proc {
    let mut p = Proc::spawn("listen", plumb_run(&["listen", "--json"], prefix));
    assert!(p.wait_json(Duration::from_secs(10), |v| v["type"] == "status").is_some(), "listen saw no status: {}", p.stderr());
    p
}

fn camera(prefix: &str, extra: &[&str]) -> Proc {
    let mut c = plumb_run(&["camera", "--json"], prefix);
    c.arg("--sequence").arg(&data().query).args(extra);
    Proc::spawn("camera", c)
}

/// SIGTERM, then the exit code within `timeout`.
fn stop(p: &mut Proc, timeout: Duration) -> i32 {
    p.signal("TERM");
    p.exit_code(timeout)
}

fn poses(v: &[(Instant, Value)]) -> Vec<&Value> {
    v.iter().map(|(_, v)| v).filter(|v| v["type"] == "pose").collect()
}

fn statuses(v: &[(Instant, Value)]) -> Vec<&Value> {
    v.iter().map(|(_, v)| v).filter(|v| v["type"] == "status").collect()
}

fn counter(status: &Value, name: &str) -> u64 {
    status["counters"][name].as_u64().unwrap_or_else(|| panic!("{name} in {status}"))
}

/// Waits until listen has seen a status whose counters satisfy `pred`; returns it.
fn wait_status(l: &mut Proc, timeout: Duration, pred: impl Fn(&Value) -> bool) -> Value {
    l.wait_json(timeout, |v| v["type"] == "status" && pred(v)).map(|(_, v)| v).unwrap_or_else(|| {
        let last = statuses(&l.json()).last().map(|v| v.to_string());
        panic!("no such status within {timeout:?}; last: {last:?}")
    })
}

// ---------------------------------------------------------------------------------------------
// Prefixes and shared memory

/// A unique iceoryx2 prefix. When a test panics, its drop removes what the prefix left in
/// /dev/shm (a passing test has checked that nothing was left).
struct Prefix(String);

impl Prefix {
    fn new() -> Prefix {
        static N: AtomicU32 = AtomicU32::new(0);
        Prefix(format!("plumb_t{}_{}_", std::process::id(), N.fetch_add(1, Ordering::Relaxed)))
    }

    fn files(&self) -> Vec<String> {
        std::fs::read_dir("/dev/shm").unwrap().filter_map(|e| e.ok()?.file_name().into_string().ok()).filter(|n| n.starts_with(&self.0)).collect()
    }

    /// Asserts that the processes of this prefix (all ended) left nothing in /dev/shm.
    ///
    /// One file is expected and removed here: `<prefix><40 hex>_node.0_10_0.global_mgmt`, the
    /// 16-byte node counter of iceoryx2's GlobalManagementSegment (iceoryx2 0.10
    /// src/node/global_management_segment.rs). It is created persistent
    /// (`has_ownership(false)`) on every node creation and by design never removed by iceoryx2
    /// (only the hidden, unsafe `iceoryx2::testing::remove_global_mgmt_segment`), so a clean
    /// run under a fresh prefix always leaves exactly it. Anything else is a leak.
    fn assert_clean(&self) {
        let files = self.files();
        let is_mgmt = |n: &str| {
            n.strip_prefix(&self.0)
                .and_then(|rest| rest.strip_suffix("_node.0_10_0.global_mgmt"))
                .is_some_and(|h| h.len() == 40 && h.bytes().all(|b| b.is_ascii_hexdigit()))
        };
        let leaked: Vec<&String> = files.iter().filter(|n| !is_mgmt(n)).collect();
        for f in files.iter().filter(|n| is_mgmt(n)) {
            let _ = std::fs::remove_file(Path::new("/dev/shm").join(f));
        }
        assert!(leaked.is_empty(), "shared memory left under prefix {}: {leaked:?}", self.0);
    }
}

impl Drop for Prefix {
    fn drop(&mut self) {
        if std::thread::panicking() {
            for f in self.files() {
                let _ = std::fs::remove_file(Path::new("/dev/shm").join(f));
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Tests

/// Every frame sent is answered (an SCR pose message, valid or not) or counted as overwritten;
/// each pose echoes its frame's capture stamp exactly and carries serve's map id.
#[test]
fn every_frame_is_answered_or_counted_and_stamps_are_echoed() {
    let d = data();
    let prefix = Prefix::new();
    let p = &prefix.0;
    let (mut serve, map_id) = serve(p, &d.bundle);
    let mut l = listen(p);
    let mut cam = camera(p, &["--recorded-rate"]);
    assert_eq!(cam.exit_code(Duration::from_secs(30)), 0, "{}", cam.stderr());
    let sent = cam.json().last().map(|(_, v)| v["sent"].as_u64().unwrap()).unwrap();
    let n = QUERY_FRAMES as u64;
    assert_eq!(sent, n);
    // The status after the last frame was taken (its pose is published before that status).
    let last = wait_status(&mut l, Duration::from_secs(15), |s| counter(s, "frames_in") + counter(s, "upstream_gaps") >= n);
    std::thread::sleep(Duration::from_millis(1000));
    assert_eq!(stop(&mut l, Duration::from_secs(5)), 0, "{}", l.stderr());
    let lines = l.json();
    let final_status = statuses(&lines).last().copied().cloned().unwrap();
    assert!(counter(&final_status, "frames_in") >= counter(&last, "frames_in"));
    let s = &final_status;
    let all = poses(&lines);
    let published = counter(s, "poses_out");
    // Pose seq is +1 per message: the listener got every pose up to the last status.
    let seen: Vec<&&Value> = all.iter().filter(|v| v["seq"].as_u64().unwrap() <= published).collect();
    assert_eq!(seen.len() as u64, published, "listen missed poses: {s}");
    let scr: Vec<&&Value> = seen.iter().copied().filter(|v| v["method"] == "SCR").collect();
    for v in &seen {
        assert!(v["method"] == "SCR" || v["method"] == "HGVL", "only SCR and escalation poses without a fix: {v}");
    }
    assert_eq!(counter(s, "upstream_gaps"), 0, "plumb's own subscriber dropped frames (counted as upstream gaps): {s}");
    assert_eq!(counter(s, "frames_in"), n, "{s}");
    assert_eq!(scr.len() as u64 + counter(s, "overwritten"), n, "SCR poses + overwritten = frames sent: {s}");
    assert_eq!(counter(s, "poses_out"), seen.len() as u64);
    eprintln!("happy path: {} SCR poses, {} escalation poses, counters {}", scr.len(), seen.len() - scr.len(), s["counters"]);
    // Stamps echoed exactly, in frame order; one pose per frame; map id everywhere.
    let mut last_seq = None;
    let mono_minus_stamp = scr[0]["capture_mono_ns"].as_u64().unwrap() as i128 - scr[0]["stamp_ns"].as_u64().unwrap() as i128;
    for v in &scr {
        let fs = v["frame_seq"].as_u64().unwrap();
        assert!(fs < n, "{v}");
        assert!(last_seq.is_none_or(|l| fs > l), "frame_seq strictly increasing: {v}");
        last_seq = Some(fs);
        assert_eq!(v["stamp_ns"].as_u64().unwrap(), expected_stamp(fs), "stamp echoed: {v}");
        // The camera schedules capture_mono at the stamp's offset: one constant difference.
        assert_eq!(v["capture_mono_ns"].as_u64().unwrap() as i128 - v["stamp_ns"].as_u64().unwrap() as i128, mono_minus_stamp, "{v}");
        assert_eq!(v["map_id"], map_id.as_str(), "{v}");
        assert!(v["status"] != "INVALID_INPUT" && v["status"] != "NOT_READY", "{v}");
    }
    for v in seen.iter().filter(|v| v["method"] == "HGVL") {
        let fs = v["frame_seq"].as_u64().unwrap();
        assert_eq!(v["stamp_ns"].as_u64().unwrap(), expected_stamp(fs), "escalation pose echoes its frame's stamp: {v}");
        assert!(v["jump"] == true && v["valid"] == true, "{v}");
    }
    for st in statuses(&lines) {
        assert_eq!(st["map_id"], map_id.as_str());
        assert_eq!(st["pid"].as_u64().unwrap(), serve.pid() as u64);
    }
    assert_eq!(stop(&mut serve, Duration::from_secs(5)), 0, "{}", serve.stderr());
    prefix.assert_clean();
}

/// SIGTERM: serve publishes STOPPING, exits 0 within 2 s and leaves no shared memory.
#[test]
fn sigterm_stops_serve_cleanly() {
    let d = data();
    let prefix = Prefix::new();
    let p = &prefix.0;
    let (mut serve, _) = serve(p, &d.bundle);
    let mut l = listen(p);
    let mut cam = camera(p, &["--rate", "10", "--limit", "5"]);
    assert_eq!(cam.exit_code(Duration::from_secs(30)), 0, "{}", cam.stderr());
    wait_status(&mut l, Duration::from_secs(10), |s| counter(s, "frames_in") >= 1);
    let t0 = Instant::now();
    serve.signal("TERM");
    let code = serve.wait(Duration::from_secs(2)).map(|s| s.code());
    assert_eq!(code, Some(Some(0)), "serve did not exit 0 within 2 s of SIGTERM (after {:?}); stderr: {}", t0.elapsed(), serve.stderr());
    assert!(serve.stderr().contains("stopped:"), "{}", serve.stderr());
    assert!(l.wait_json(Duration::from_secs(2), |v| v["type"] == "status" && v["state"] == "STOPPING").is_some(), "no STOPPING status");
    assert_eq!(stop(&mut l, Duration::from_secs(5)), 0);
    prefix.assert_clean();
}

/// A bundle with one flipped payload byte: serve refuses it (exit 2, one line) before offering
/// any service, so a fix client finds no server.
#[test]
fn a_damaged_bundle_is_refused_before_any_service_is_offered() {
    let d = data();
    let prefix = Prefix::new();
    let p = &prefix.0;
    let dir = tempfile::tempdir().unwrap();
    let damaged = dir.path().join("damaged.plumb");
    let mut bytes = std::fs::read(&d.bundle).unwrap();
    let b = plumb_bundle::Bundle::open(&d.bundle).unwrap();
    let s = b.sections().find(|s| s.name() == "views").unwrap();
    bytes[s.entry.offset as usize + 40] ^= 0x10;
    std::fs::write(&damaged, &bytes).unwrap();
    let mut c = plumb_run(&["serve"], p);
    c.arg("--bundle").arg(&damaged);
    let mut serve = Proc::spawn("serve", c);
    assert_eq!(serve.exit_code(Duration::from_secs(60)), 2, "{}", serve.stderr());
    let err = serve.stderr();
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("damaged.plumb") && err.contains("checksum") && !err.contains("ready"), "{err}");
    let mut fix = Proc::spawn("request-fix", plumb_run(&["request-fix", "--json", "--deadline-ms", "500"], p));
    assert_eq!(fix.exit_code(Duration::from_secs(10)), 2, "{}", fix.stderr());
    assert!(fix.stderr().contains("no plumb serves"), "{}", fix.stderr());
    prefix.assert_clean();
}

/// The site bundle is replaced by an atomic rename and serve restarted: the new process's
/// poses and status carry the new map id, and its first poses flag the reset.
#[test]
fn a_bundle_swapped_by_rename_gives_the_new_map_id_after_restart() {
    let d = data();
    let prefix = Prefix::new();
    let p = &prefix.0;
    let dir = tempfile::tempdir().unwrap();
    let site = dir.path().join("site.plumb");
    std::fs::copy(&d.bundle, &site).unwrap();
    let (mut serve1, id1) = serve(p, &site);
    let mut l = listen(p);
    let mut cam = camera(p, &["--rate", "10", "--limit", "6"]);
    assert_eq!(cam.exit_code(Duration::from_secs(30)), 0, "{}", cam.stderr());
    wait_status(&mut l, Duration::from_secs(10), |s| counter(s, "frames_in") + counter(s, "upstream_gaps") >= 6);
    let tmp = dir.path().join("site.plumb.new");
    std::fs::copy(&d.other, &tmp).unwrap();
    std::fs::rename(&tmp, &site).unwrap();
    assert_eq!(stop(&mut serve1, Duration::from_secs(5)), 0, "{}", serve1.stderr());
    let before = l.json().len();
    let (mut serve2, id2) = serve(p, &site);
    assert_ne!(id1, id2, "a different bundle has a different map id");
    let mut cam = camera(p, &["--rate", "10", "--limit", "6"]);
    assert_eq!(cam.exit_code(Duration::from_secs(30)), 0, "{}", cam.stderr());
    wait_status(&mut l, Duration::from_secs(10), |s| s["map_id"] == id2.as_str() && counter(s, "frames_in") + counter(s, "upstream_gaps") >= 6);
    assert_eq!(stop(&mut l, Duration::from_secs(5)), 0);
    let lines = l.json();
    let (old, new) = lines.split_at(before);
    let old_poses = poses(old);
    let new_poses = poses(new);
    assert!(!old_poses.is_empty() && !new_poses.is_empty());
    assert!(old_poses.iter().all(|v| v["map_id"] == id1.as_str()), "old process: old map id");
    assert!(new_poses.iter().all(|v| v["map_id"] == id2.as_str()), "new process: new map id only");
    assert!(statuses(new).iter().all(|v| v["map_id"] == id2.as_str() && v["pid"].as_u64() == Some(serve2.pid() as u64)));
    // A new process is a reset: pose seq starts again at 1, reset_counter >= 1, and its first
    // valid pose (if any) flags the jump.
    assert_eq!(new_poses[0]["seq"], 1, "{}", new_poses[0]);
    assert!(new_poses.iter().all(|v| v["reset_counter"].as_u64().unwrap() >= 1));
    if let Some(first_valid) = new_poses.iter().find(|v| v["valid"] == true) {
        assert_eq!(first_valid["jump"], true, "{first_valid}");
    }
    assert_eq!(stop(&mut serve2, Duration::from_secs(5)), 0, "{}", serve2.stderr());
    prefix.assert_clean();
}

/// serve killed with SIGKILL while the camera runs: the listener reports the missed status
/// heartbeat, the camera keeps publishing, and a new serve on the same prefix starts cleanly
/// (the dead node's resources cleaned) and answers frames.
#[test]
fn plumb_killed_and_restarted_on_the_same_prefix() {
    let d = data();
    let prefix = Prefix::new();
    let p = &prefix.0;
    let (mut serve1, id) = serve(p, &d.bundle);
    let mut l = listen(p);
    let mut cam = camera(p, &["--rate", "5", "--loop", "--limit", "400"]);
    assert!(l.wait_json(Duration::from_secs(20), |v| v["type"] == "pose").is_some(), "no pose before the kill");
    // Taken before the signal: on a loaded machine reaping the child can take longer than the
    // 500 ms status deadline, and the miss is then reported before `wait` returns.
    let killed = Instant::now();
    serve1.signal("KILL");
    assert!(serve1.wait(Duration::from_secs(5)).is_some());
    // A miss before the kill (a late status on a loaded machine) is not the one looked for.
    let missed = l.wait_json_since(Some(killed), Duration::from_secs(5), |v| v["type"] == "heartbeat_missed");
    let (at, _) = missed.expect("listen reported no missed heartbeat while plumb was dead");
    assert!(at - killed < Duration::from_millis(1500), "heartbeat miss {:?} after the kill", at - killed);
    assert!(cam.running(), "the camera stopped when plumb died: {}", cam.stderr());
    let before = l.json().len();
    let (mut serve2, id2) = serve(p, &d.bundle);
    assert_eq!(id, id2);
    let pid2 = serve2.pid() as u64;
    // The new plumb answers frames of the running camera.
    wait_status(&mut l, Duration::from_secs(20), |s| s["pid"].as_u64() == Some(pid2) && counter(s, "poses_out") >= 2);
    assert!(cam.running(), "{}", cam.stderr());
    assert!(!serve2.stderr().to_lowercase().contains("warning"), "{}", serve2.stderr());
    let lines = l.json();
    let new_poses = poses(&lines[before..]);
    assert!(new_poses.len() >= 2, "no poses from the restarted plumb");
    assert_eq!(new_poses[0]["seq"], 1, "a new process: {}", new_poses[0]);
    assert!(new_poses.iter().all(|v| v["status"] != "INVALID_INPUT"), "a restarted plumb takes the running camera's frames");
    assert_eq!(stop(&mut cam, Duration::from_secs(5)), 0, "{}", cam.stderr());
    assert_eq!(stop(&mut serve2, Duration::from_secs(5)), 0, "{}", serve2.stderr());
    assert_eq!(stop(&mut l, Duration::from_secs(5)), 0);
    prefix.assert_clean();
}

/// The camera killed mid-stream: status DEGRADED with NO_FRAMES within the frame timeout
/// (500 ms) plus slack; a restarted camera (seq from 0, a new publisher) is served by the same
/// plumb.
#[test]
fn camera_killed_and_restarted() {
    let d = data();
    let prefix = Prefix::new();
    let p = &prefix.0;
    let (mut serve, _) = serve(p, &d.bundle);
    let mut l = listen(p);
    let mut cam = camera(p, &["--rate", "10", "--loop", "--limit", "400"]);
    assert!(l.wait_json(Duration::from_secs(20), |v| v["type"] == "pose" && v["frame_seq"].as_u64() >= Some(2)).is_some(), "no poses");
    cam.signal("KILL");
    assert!(cam.wait(Duration::from_secs(5)).is_some());
    let killed = Instant::now();
    let before = l.json().len();
    let (at, degraded) = l
        .wait_json(Duration::from_secs(5), |v| v["type"] == "status" && v["state"] == "DEGRADED" && v["last_reason"] == "NO_FRAMES")
        .expect("no DEGRADED / NO_FRAMES status after the camera died");
    // frame_timeout_ms 500, plus one SCR frame in progress and the status period.
    assert!(at.saturating_duration_since(killed) < Duration::from_millis(1500), "DEGRADED {:?} after the kill: {degraded}", at - killed);
    assert!(degraded["last_frame_age_ms"].as_f64().unwrap() > 500.0, "{degraded}");
    let mut cam2 = camera(p, &["--rate", "10", "--limit", "10"]);
    assert_eq!(cam2.exit_code(Duration::from_secs(30)), 0, "{}", cam2.stderr());
    wait_status(&mut l, Duration::from_secs(10), |s| s["state"] != "DEGRADED" || s["last_reason"] != "NO_FRAMES");
    std::thread::sleep(Duration::from_millis(800));
    assert!(serve.running(), "serve died: {}", serve.stderr());
    assert_eq!(stop(&mut l, Duration::from_secs(5)), 0);
    let lines = l.json();
    let after = poses(&lines[before..]);
    let restarted: Vec<&&Value> = after.iter().filter(|v| v["method"] == "SCR").collect();
    assert!(!restarted.is_empty(), "the restarted camera's frames got no poses");
    assert!(restarted.iter().any(|v| v["frame_seq"].as_u64().unwrap() < 10), "seq started again at 0");
    for v in &restarted {
        assert_ne!(v["status"], "INVALID_INPUT", "a new publisher's seq 0 is not a backward seq: {v}");
    }
    assert_eq!(stop(&mut serve, Duration::from_secs(5)), 0, "{}", serve.stderr());
    prefix.assert_clean();
}

fn fix_lines(p: &Proc) -> Vec<Value> {
    p.json().into_iter().map(|(_, v)| v).filter(|v| v["type"] == "fix").collect()
}

/// The response stream of a fix: ACCEPTED first, PROGRESS, exactly one RESULT (last); a
/// second request meanwhile gets BUSY; invalid requests are refused by the client (exit 2)
/// and, sent raw, by the service (INVALID_REQUEST, never ACCEPTED).
#[test]
fn fix_stream_busy_and_invalid_requests() {
    let d = data();
    let prefix = Prefix::new();
    let p = &prefix.0;
    let (mut serve, map_id) = serve(p, &d.bundle);
    let mut cam = camera(p, &["--rate", "5", "--loop", "--limit", "1000"]);
    std::thread::sleep(Duration::from_millis(1000));
    let mut first = Proc::spawn("request-fix", plumb_run(&["request-fix", "--json", "--frames", "2", "--deadline-ms", "30000"], p));
    assert!(first.wait_json(Duration::from_secs(10), |v| v["kind"] == "ACCEPTED").is_some(), "no ACCEPTED: {}", first.stderr());
    let mut second = Proc::spawn("request-fix", plumb_run(&["request-fix", "--json", "--deadline-ms", "5000"], p));
    assert_eq!(second.exit_code(Duration::from_secs(10)), 1, "{}", second.stderr());
    let busy = fix_lines(&second);
    assert_eq!(busy.len(), 1, "BUSY is the only response: {busy:?}");
    assert_eq!((busy[0]["kind"].as_str(), busy[0]["code"].as_str()), (Some("RESULT"), Some("BUSY")), "{busy:?}");
    let code = first.exit_code(Duration::from_secs(35));
    let stream = fix_lines(&first);
    assert_eq!(stream[0]["kind"], "ACCEPTED", "{stream:?}");
    assert!(stream.iter().any(|v| v["kind"] == "PROGRESS"), "no PROGRESS: {stream:?}");
    assert_eq!(stream.iter().filter(|v| v["kind"] == "RESULT").count(), 1, "{stream:?}");
    let result = stream.last().unwrap();
    assert_eq!(result["kind"], "RESULT", "{stream:?}");
    assert!(stream.iter().all(|v| v["map_id"] == map_id.as_str()), "{stream:?}");
    let mut progress = stream.iter().filter(|v| v["kind"] == "PROGRESS").map(|v| v["frames_done"].as_u64().unwrap());
    assert!(progress.clone().zip(progress.clone().skip(1)).all(|(a, b)| b == a + 1), "{stream:?}");
    assert!(progress.all(|n| n <= 2));
    assert_eq!(code == 0, result["code"] == "SUCCEEDED", "exit {code} for {result}");
    eprintln!("fix: {} after {} ms", result["code"], result["elapsed_ms"]);
    if result["code"] != "SUCCEEDED" {
        assert!(result["position"].is_null(), "no pose without a fix: {result}");
    }

    // Invalid requests, refused by the client before anything is sent.
    for args in [["--frames", "0"], ["--frames", "9"], ["--deadline-ms", "0"]] {
        let mut c = Proc::spawn("request-fix", plumb_run(&["request-fix", "--json", args[0], args[1]], p));
        assert_eq!(c.exit_code(Duration::from_secs(10)), 2, "{args:?}: {}", c.stderr());
        assert!(fix_lines(&c).is_empty(), "{args:?}");
        assert!(c.stderr().contains(&args[0][2..]) || c.stderr().contains("frames") || c.stderr().contains("deadline"), "{}", c.stderr());
    }
    // ... and by the service when a client sends them anyway.
    for bad in [FixRequest { frames: 99, request_id: 42, ..FixRequest::default() }, FixRequest { version: 7, request_id: 43, ..FixRequest::default() }] {
        let responses = raw_fix(p, bad, Duration::from_secs(5));
        assert_eq!(responses.len(), 1, "{responses:?}");
        let r = responses[0];
        assert_eq!((r.kind, r.code, r.request_id), (FixResponseKind::Result as u32, FixCode::InvalidRequest as u32, bad.request_id), "{r:?}");
    }
    assert!(serve.running() && cam.running());
    assert_eq!(stop(&mut cam, Duration::from_secs(5)), 0, "{}", cam.stderr());
    assert_eq!(stop(&mut serve, Duration::from_secs(5)), 0, "{}", serve.stderr());
    prefix.assert_clean();
}

/// Sends `req` on the fix service from this process; returns the responses until the RESULT
/// (or `timeout`).
fn raw_fix(prefix: &str, req: FixRequest, timeout: Duration) -> Vec<plumb_messages::FixResponse> {
    let node = services::node(prefix, "test-fix").unwrap();
    let client = services::fix(&node, "plumb/fix").unwrap().client_builder().create().unwrap();
    let pending = client.send_copy(req).unwrap();
    assert_eq!(pending.number_of_server_connections(), 1);
    let end = Instant::now() + timeout;
    let mut out = Vec::new();
    while Instant::now() < end {
        while let Some(r) = pending.receive().unwrap() {
            out.push(*r.payload());
        }
        if out.iter().any(|r| r.kind == FixResponseKind::Result as u32) {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    out
}

/// A deadline shorter than HGVL: TIMEOUT or NO_FRAMES close to the deadline, one RESULT, no late
/// result. A fix client killed mid-fix: serve serves the next request.
#[test]
fn fix_deadline_and_a_client_killed_mid_fix() {
    let d = data();
    let prefix = Prefix::new();
    let p = &prefix.0;
    let (mut serve, _) = serve(p, &d.bundle);
    let mut cam = camera(p, &["--rate", "5", "--loop", "--limit", "1000"]);
    std::thread::sleep(Duration::from_millis(1000));
    let t0 = Instant::now();
    let mut short = Proc::spawn("request-fix", plumb_run(&["request-fix", "--json", "--deadline-ms", "50"], p));
    assert_eq!(short.exit_code(Duration::from_secs(10)), 1, "{}", short.stderr());
    let took = t0.elapsed();
    let stream = fix_lines(&short);
    let results: Vec<&Value> = stream.iter().filter(|v| v["kind"] == "RESULT").collect();
    assert_eq!(results.len(), 1, "{stream:?}");
    assert!(results[0]["code"] == "TIMEOUT" || results[0]["code"] == "NO_FRAMES", "{stream:?}");
    let elapsed = results[0]["elapsed_ms"].as_f64().unwrap();
    // The worker answers a little before the deadline (two polls, at most a tenth of it) so
    // the result is there by it; polling and a loaded machine add a few milliseconds.
    assert!((40.0..100.0).contains(&elapsed), "server answered {elapsed} ms into a 50 ms deadline");
    // The process start counts too (a debug binary): the client returns within deadline + 0.5 s
    // of its own clock, and well within a second of ours.
    assert!(took < Duration::from_millis(1500), "request-fix took {took:?} with --deadline-ms 50");

    // A client killed mid-fix: the fix is dropped between frames and the next request served.
    let mut doomed = Proc::spawn("request-fix", plumb_run(&["request-fix", "--json", "--frames", "3", "--deadline-ms", "30000"], p));
    assert!(doomed.wait_json(Duration::from_secs(10), |v| v["kind"] == "ACCEPTED").is_some(), "{}", doomed.stderr());
    doomed.signal("KILL");
    assert!(doomed.wait(Duration::from_secs(5)).is_some());
    // The next request: the server notices the dead client (its node is cleaned when the next
    // client's node is created, and by the server when a request finds it busy) and accepts.
    // A request that comes within milliseconds of the kill can still find the dead client's
    // port connected and be answered BUSY, as any request during a fix is; a client retries,
    // and the server must serve it well before the dead client's 3 frames or 30 s are up.
    let t_kill = Instant::now();
    let (next, code, stream) = loop {
        let mut next = Proc::spawn("request-fix", plumb_run(&["request-fix", "--json", "--frames", "1", "--deadline-ms", "30000"], p));
        let code = next.exit_code(Duration::from_secs(35));
        let stream = fix_lines(&next);
        let busy = stream.first().is_some_and(|v| v["kind"] == "RESULT" && v["code"] == "BUSY");
        if !busy || t_kill.elapsed() > Duration::from_secs(2) {
            break (next, code, stream);
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert_eq!(stream.first().map(|v| v["kind"].clone()), Some(Value::from("ACCEPTED")), "the next request after a killed client: {stream:?}");
    assert_eq!(stream.iter().filter(|v| v["kind"] == "RESULT").count(), 1, "{stream:?}");
    assert!(code == 0 || code == 1, "{}", next.stderr());
    assert!(serve.running(), "{}", serve.stderr());
    assert_eq!(stop(&mut cam, Duration::from_secs(5)), 0, "{}", cam.stderr());
    assert_eq!(stop(&mut serve, Duration::from_secs(5)), 0, "{}", serve.stderr());
    prefix.assert_clean();
}

/// serve killed (SIGKILL) during a fix: the client returns by its deadline plus its grace
/// (300 ms), exit 1, never hangs.
#[test]
fn plumb_killed_mid_fix_the_client_returns_by_its_deadline() {
    let d = data();
    let prefix = Prefix::new();
    let p = &prefix.0;
    let (mut serve, _) = serve(p, &d.bundle);
    let mut cam = camera(p, &["--rate", "5", "--loop", "--limit", "1000"]);
    std::thread::sleep(Duration::from_millis(1000));
    let t0 = Instant::now();
    let mut fix = Proc::spawn("request-fix", plumb_run(&["request-fix", "--json", "--frames", "8", "--deadline-ms", "4000"], p));
    assert!(fix.wait_json(Duration::from_secs(3), |v| v["kind"] == "ACCEPTED").is_some(), "{}", fix.stderr());
    serve.signal("KILL");
    assert!(serve.wait(Duration::from_secs(5)).is_some());
    let code = fix.exit_code(Duration::from_secs(10));
    let took = t0.elapsed();
    assert_eq!(code, 1, "{}", fix.stderr());
    assert!(took < Duration::from_millis(4000 + 300 + 700), "the client took {took:?} for a 4 s deadline");
    let stream = fix_lines(&fix);
    let last = stream.last().unwrap();
    assert!(last["kind"] == "timeout" || last["kind"] == "no_result", "{stream:?}");
    assert_eq!(stop(&mut cam, Duration::from_secs(5)), 0, "{}", cam.stderr());
    // The killed serve's resources are cleaned by the next node under the prefix (as a
    // restarted plumb would): here a listener run for a moment.
    let mut l = Proc::spawn("listen", plumb_run(&["listen", "--json", "--duration", "0.3"], p));
    assert_eq!(l.exit_code(Duration::from_secs(10)), 0, "{}", l.stderr());
    prefix.assert_clean();
}

/// Frames published by this process with broken headers or contents: each answered with
/// INVALID_INPUT and its reason (noise and black images: no valid pose); serve keeps running
/// and answers a good frame afterwards.
#[test]
fn garbage_frames_are_answered_with_their_reason() {
    let d = data();
    let prefix = Prefix::new();
    let p = &prefix.0;
    let (mut serve, _) = serve(p, &d.bundle);
    let mut l = listen(p);
    let good = image::open(Path::new(KITCHEN50).join("frame-000152.color.png")).unwrap().to_rgb8();
    let (w, h) = good.dimensions();
    let len = (w * h * 3) as usize;
    let header = |seq: u64| FrameHeader {
        version: VERSION,
        format: PixelFormat::Rgb8 as u32,
        camera_id: 0,
        flags: 0,
        seq,
        stamp_ns: 1_000_000_000 + seq,
        mono_ns: 0,
        width: w,
        height: h,
        stride: w * 3,
        exposure_us: 0.0,
        intrinsics: [0.0; 4],
    };
    let noise = plumb_hil_tests::noise_bytes(len);
    let black = vec![0u8; len];
    type Case = (FrameHeader, Vec<u8>, &'static str, &'static str);
    let cases: Vec<Case> = vec![
        (header(1), good.as_raw()[..len - 1].to_vec(), "INVALID_INPUT", "PAYLOAD_LENGTH"),
        (FrameHeader { width: 0, height: 0, stride: 0, ..header(2) }, vec![0; 16], "INVALID_INPUT", "FRAME_SIZE"),
        (FrameHeader { width: 100_000, height: 100_000, stride: 300_000, ..header(3) }, vec![0; 64], "INVALID_INPUT", "FRAME_SIZE"),
        (FrameHeader { format: 9, ..header(4) }, good.as_raw().clone(), "INVALID_INPUT", "PIXEL_FORMAT"),
        (FrameHeader { camera_id: 7, ..header(5) }, good.as_raw().clone(), "INVALID_INPUT", "UNKNOWN_CAMERA"),
        (
            FrameHeader { flags: FRAME_FLAG_INTRINSICS, intrinsics: [f64::NAN, 525.0, 320.0, 240.0], ..header(6) },
            good.as_raw().clone(),
            "INVALID_INPUT",
            "BAD_INTRINSICS",
        ),
        (FrameHeader { version: 2, ..header(7) }, good.as_raw().clone(), "INVALID_INPUT", "BAD_VERSION"),
        (FrameHeader { stride: w * 3 + 1, ..header(8) }, good.as_raw().clone(), "INVALID_INPUT", "PAYLOAD_LENGTH"),
        (header(20), good.as_raw().clone(), "GOOD", ""),
        (header(15), good.as_raw().clone(), "INVALID_INPUT", "SEQ_NOT_INCREASING"),
        (header(20), good.as_raw().clone(), "INVALID_INPUT", "SEQ_NOT_INCREASING"),
        (header(21), noise, "NO_POSE", ""),
        (header(22), black, "NO_POSE", ""),
        (header(23), good.as_raw().clone(), "GOOD", ""),
    ];
    let node = services::node(p, "test-garbage").unwrap();
    let publisher = services::frames(&node, "plumb/camera/frames")
        .unwrap()
        .publisher_builder()
        .initial_max_slice_len(len + 64)
        .allocation_strategy(AllocationStrategy::Static)
        .max_loaned_samples(2)
        .create()
        .unwrap();
    let notifier = services::notifier(&services::events(&node, "plumb/camera/frames", None).unwrap(), "plumb/camera/frames").unwrap();
    for (i, (hd, payload, want_status, want_reason)) in cases.iter().enumerate() {
        let mut sample = publisher.loan_slice_uninit(payload.len()).unwrap();
        *sample.user_header_mut() = FrameHeader { mono_ns: monotonic_ns(), ..*hd };
        sample.write_from_slice(payload).send().unwrap();
        notifier.notify().unwrap();
        // One at a time: the loop takes the newest frame, so wait for this one's pose.
        let (_, pose) = l
            .wait_json(Duration::from_secs(20), |v| v["type"] == "pose" && v["method"] == "SCR" && v["seq"].as_u64() == Some(i as u64 + 1))
            .unwrap_or_else(|| panic!("case {i} ({want_reason}): no pose; serve: {}", serve.stderr()));
        assert_eq!(pose["frame_seq"].as_u64(), Some(hd.seq), "case {i}: {pose}");
        assert_eq!(pose["stamp_ns"].as_u64(), Some(hd.stamp_ns), "case {i}: {pose}");
        match *want_status {
            "INVALID_INPUT" => {
                assert_eq!((pose["status"].as_str(), pose["reason"].as_str()), (Some("INVALID_INPUT"), Some(*want_reason)), "case {i}: {pose}");
                assert_eq!(pose["valid"], false);
            }
            "NO_POSE" => {
                assert_eq!(pose["valid"], false, "case {i}: a pose from a noise or black image: {pose}");
                assert!(pose["status"] == "LOST" || pose["status"] == "INVALID_INPUT", "case {i}: {pose}");
                assert_ne!(pose["reason"], "NONE", "case {i}: {pose}");
            }
            _ => assert!(pose["status"] != "INVALID_INPUT" && pose["status"] != "NOT_READY", "case {i}: a good frame: {pose}"),
        }
        assert!(serve.running(), "serve died on case {i}: {}", serve.stderr());
    }
    drop((publisher, notifier, node));
    let s = wait_status(&mut l, Duration::from_secs(5), |s| counter(s, "poses_out") >= cases.len() as u64);
    let invalid = cases.iter().filter(|c| c.2 == "INVALID_INPUT").count() as u64;
    assert!(counter(&s, "invalid") >= invalid, "{s}");
    assert_eq!(counter(&s, "frames_in"), cases.len() as u64, "{s}");
    assert_eq!(stop(&mut l, Duration::from_secs(5)), 0);
    assert_eq!(stop(&mut serve, Duration::from_secs(5)), 0, "{}", serve.stderr());
    prefix.assert_clean();
}

/// A burst at 5x the rate: the camera never blocks, the newest frames are answered and the
/// rest counted as overwritten; a pose subscriber that never reads changes nothing.
#[test]
fn a_burst_at_five_times_the_rate_and_a_subscriber_that_never_reads() {
    let d = data();
    let prefix = Prefix::new();
    let p = &prefix.0;
    let (mut serve, _) = serve(p, &d.bundle);
    // A subscriber that never reads, in this process.
    let node = services::node(p, "test-never-reads").unwrap();
    let pose_service = services::pose(&node, "plumb/pose").unwrap();
    let unread = pose_service.subscriber_builder().create().unwrap();
    let mut l = listen(p);
    let n = 60u64;
    let mut cam = camera(p, &["--rate", "50", "--loop", "--limit", "60"]);
    assert_eq!(cam.exit_code(Duration::from_secs(30)), 0, "{}", cam.stderr());
    let summary = cam.json().last().map(|(_, v)| v.clone()).unwrap();
    assert_eq!(summary["sent"].as_u64(), Some(n), "{summary}");
    // Never blocked: every frame went out within a few ms of its schedule (N / rate = 1.2 s).
    let late = &summary["send_lateness_ms"];
    assert!(late["max"].as_f64().unwrap() < 100.0 && late["p90"].as_f64().unwrap() < 20.0, "the camera was held up: {summary}");
    let s = wait_status(&mut l, Duration::from_secs(15), |s| counter(s, "frames_in") + counter(s, "upstream_gaps") >= n);
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(stop(&mut l, Duration::from_secs(5)), 0);
    let lines = l.json();
    let s = statuses(&lines).last().copied().cloned().unwrap_or(s);
    let published = counter(&s, "poses_out");
    let scr = poses(&lines).iter().filter(|v| v["seq"].as_u64().unwrap() <= published && v["method"] == "SCR").count() as u64;
    let all = poses(&lines).iter().filter(|v| v["seq"].as_u64().unwrap() <= published).count() as u64;
    assert_eq!(all, published, "the reading listener got every pose beside the unread subscriber: {s}");
    eprintln!("burst: {scr} SCR poses, counters {}, camera lateness {late}", s["counters"]);
    assert!(counter(&s, "overwritten") > 0, "a 5x burst overwrites frames: {s}");
    assert_eq!(counter(&s, "frames_in"), scr + counter(&s, "overwritten"), "frames taken = answered + overwritten: {s}");
    assert_eq!(counter(&s, "frames_in") + counter(&s, "upstream_gaps"), n, "every frame sent is taken or counted: {s}");
    // The unread subscriber holds at most its buffer, the newest poses; plumb was not held up.
    let mut held = 0;
    while let Ok(Some(_)) = unread.receive() {
        held += 1;
    }
    assert!(held > 0 && held <= plumb_messages::services::limits::POSE_BUFFER as u64, "{held}");
    assert!(serve.running());
    drop((unread, pose_service, node));
    assert_eq!(stop(&mut serve, Duration::from_secs(5)), 0, "{}", serve.stderr());
    prefix.assert_clean();
}

/// Fault 15 on the real service: the Python client (tools/plumb_pose_client.py on the iceoryx2
/// 0.10.0 wheel, ctypes structs) reads the poses `serve` publishes with the same field values
/// the Rust consumer sees. Skips with the reason when the wheel is not installed.
#[test]
fn the_python_client_reads_the_poses_serve_publishes() {
    let python = match plumb_hil_tests::tools_python(WHEEL_VERSION) {
        Ok(p) => p,
        Err(why) => {
            eprintln!("skipped: {why}");
            return;
        }
    };
    let prefix = Prefix::new();
    let (mut s, map_id) = serve(&prefix.0, &data().bundle);
    let mut l = listen(&prefix.0);
    let mut c = Command::new(python);
    c.arg(PYTHON_CLIENT).args(["--prefix", &prefix.0, "--count", "5"]);
    let mut py = Proc::spawn("python client", c);
    // The client subscribes first (it prints nothing before a pose).
    std::thread::sleep(Duration::from_secs(3));
    let mut cam = camera(&prefix.0, &["--rate", "10", "--limit", "20"]);
    assert_eq!(py.exit_code(Duration::from_secs(60)), 0, "python client: {}", py.stderr());
    assert_eq!(cam.exit_code(Duration::from_secs(30)), 0, "camera: {}", cam.stderr());
    std::thread::sleep(Duration::from_millis(1500));
    let rust: Vec<Value> = poses(&l.json()).into_iter().cloned().collect();
    let from_python: Vec<Value> = py.json().into_iter().map(|(_, v)| v).filter(|v| v["type"] == "pose").collect();
    assert_eq!(from_python.len(), 5, "{}", py.stderr());
    for p in &from_python {
        let r = rust.iter().find(|r| r["seq"] == p["seq"]).unwrap_or_else(|| panic!("listen has no pose seq {}", p["seq"]));
        for key in ["frame_seq", "stamp_ns", "reset_counter", "capture_mono_ns", "published_mono_ns", "inliers", "latency_ms", "confidence"] {
            assert_eq!(p[key], r[key], "{key}: python {p} vs listen {r}");
        }
        assert_eq!(format!("{:016x}", p["map_id"].as_u64().unwrap()), map_id);
        let status = plumb_messages::PoseStatus::try_from(p["status"].as_u64().unwrap() as u32).unwrap();
        assert_eq!(r["status"], status.name());
        if r["valid"] == true {
            assert_eq!(p["position"], r["position"]);
            assert_eq!(p["orientation_xyzw"], r["orientation_xyzw"]);
        }
    }
    assert_eq!(stop(&mut l, Duration::from_secs(5)), 0);
    assert_eq!(stop(&mut s, Duration::from_secs(5)), 0);
    prefix.assert_clean();
}

/// `[track] recovery = "worker"` across processes (configs/scr-tracked-worker.toml): the frame
/// loop only tracks map points, HGVL beside it finds the pose and hands its anchors to the
/// tracks with the frame they belong to, and a frame without a tracked pose says why with a
/// TRACK_* reason (SCR never runs in the loop).
#[test]
fn tracking_with_recovery_on_the_worker_publishes_tracked_poses_seeded_by_hgvl() {
    let d = data();
    let prefix = Prefix::new();
    let p = &prefix.0;
    let cfg = d._dir.path().join("tracked-worker.toml");
    std::fs::write(&cfg, "[hgvl.guided]\nrefine_scr = true\n[serve]\nlost_frames_to_escalate = 2\n[track]\nenabled = true\nrecovery = \"worker\"\n").unwrap();
    let mut c = plumb_run(&["serve"], p);
    c.arg("--bundle").arg(&d.bundle).arg("--config").arg(&cfg);
    let mut serve = Proc::spawn("serve", c);
    assert!(serve.wait_stderr(Duration::from_secs(120), "ready: map "), "serve did not get ready: {}", serve.stderr());
    let mut l = listen(p);
    // 3 fps: HGVL's first fix (a second or more while the other tests run) comes back while
    // the frame it belongs to is still among the pyramids the tracking keeps.
    let mut cam = camera(p, &["--rate", "3"]);
    assert_eq!(cam.exit_code(Duration::from_secs(30)), 0, "{}", cam.stderr());
    let n = QUERY_FRAMES as u64;
    wait_status(&mut l, Duration::from_secs(15), |s| counter(s, "frames_in") + counter(s, "upstream_gaps") >= n);
    std::thread::sleep(Duration::from_millis(1000));
    assert_eq!(stop(&mut l, Duration::from_secs(5)), 0, "{}", l.stderr());
    let lines = l.json();
    let all = poses(&lines);
    let numbers: Vec<u32> = (151..200).filter(|n| !MAP.contains(n)).take(QUERY_FRAMES).collect();
    let truth = |frame_seq: u64| -> [f64; 3] {
        let text = std::fs::read_to_string(Path::new(KITCHEN50).join(format!("frame-{:06}.pose.txt", numbers[frame_seq as usize]))).unwrap();
        let m: Vec<f64> = text.split_whitespace().map(|v| v.parse().unwrap()).collect();
        [m[3], m[7], m[11]]
    };
    let mut tracked = 0;
    for v in all.iter().filter(|v| v["method"] == "SCR") {
        if v["valid"] == true {
            tracked += 1;
            let (at, want) = (v["position"].as_array().unwrap(), truth(v["frame_seq"].as_u64().unwrap()));
            let err = (0..3).map(|i| (at[i].as_f64().unwrap() - want[i]).powi(2)).sum::<f64>().sqrt();
            assert!(err < 0.05, "a tracked pose {err:.3} m off: {v}");
        } else if v["status"] == "LOST" {
            assert!(v["reason"] == "TRACK_LOST" || v["reason"] == "TRACK_RECOVERING", "the loop only tracks: {v}");
        }
    }
    assert!(all.iter().any(|v| v["method"] == "HGVL"), "HGVL found the first pose: {}", lines.len());
    eprintln!("tracking on the worker: {tracked} of {n} frames tracked");
    assert!(tracked * 4 >= n, "{tracked} of {n} frames tracked");
    assert_eq!(stop(&mut serve, Duration::from_secs(5)), 0, "{}", serve.stderr());
    prefix.assert_clean();
}
