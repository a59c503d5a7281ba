//! `plumb-run replay` on a real map with an imperfect sequence, as separate processes:
//! - ground truth is only for scoring: one missing and one malformed pose.txt leave those
//!   frames unscored, the others scored, and the replay completes with its report (D13);
//! - a FIFO named like a frame is flagged and skipped, never opened (D8);
//! - an output that is the bundle is refused and the map is untouched (D10);
//! - ONNX Runtime's own log lines do not reach the terminal (D17).

use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use plumb_hil_tests::{build_kitchen_bundle, kitchen_frames, workspace_binary};

const MAP: [u32; 8] = [150, 154, 158, 162, 166, 170, 174, 178];
const QUERIES: [u32; 3] = [152, 160, 168];

fn plumb_run(args: &[&std::ffi::OsStr]) -> Output {
    let mut child = Command::new(workspace_binary("plumb-run")).args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(300) {
            let _ = child.kill();
            panic!("plumb-run hung: {:?}", child.wait_with_output().map(|o| String::from_utf8_lossy(&o.stderr).into_owned()));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

fn os(s: &str) -> &std::ffi::OsStr {
    s.as_ref()
}

#[test]
fn partial_ground_truth_a_fifo_and_an_output_over_the_map_do_not_hurt_the_replay() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = build_kitchen_bundle(dir.path(), &MAP);
    let map_bytes = std::fs::read(&bundle).unwrap();
    let seq = dir.path().join("query");
    kitchen_frames(&seq, &QUERIES).unwrap();
    std::fs::remove_file(seq.join("frame-000160.pose.txt")).unwrap();
    std::fs::write(seq.join("frame-000168.pose.txt"), "1 0 0 0\nnot a matrix\n").unwrap();
    assert!(Command::new("mkfifo").arg(seq.join("frame-000001.color.png")).status().unwrap().success());
    let report = dir.path().join("r.json");

    let base = |extra: &[&std::ffi::OsStr]| {
        let mut a: Vec<&std::ffi::OsStr> =
            vec![os("replay"), os("--method"), os("hgvl"), os("--quiet"), os("--bundle"), bundle.as_os_str(), os("--sequence"), seq.as_os_str()];
        a.extend_from_slice(extra);
        plumb_run(&a)
    };
    // D10: the report over the map is refused; the map is byte for byte what was built.
    let o = base(&[os("--report"), bundle.as_os_str()]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.lines().last().unwrap().contains("is the bundle"), "{stderr}");
    assert!(std::fs::read(&bundle).unwrap() == map_bytes, "the map was modified");

    let o = base(&[os("--report"), report.as_os_str()]);
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{stderr}");
    // D8 flagged on stderr; D17: nothing else there (no ONNX Runtime log lines, no colour codes).
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("frame-000001.color.png: is a FIFO, not a regular file; skipped"), "{stderr}");
    assert!(!stderr.contains("onnxruntime") && !stderr.contains('\u{1b}'), "{stderr}");
    // D13: one frame scored, two unscored with their reasons; the table says so.
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!((r["queries"].as_u64(), r["scored"].as_u64(), r["unscored"].as_u64()), (Some(3), Some(1), Some(2)), "{r}");
    assert!(r["recall"]["3deg_0.1m"].is_f64(), "recall over the scored frame: {}", r["recall"]);
    assert_eq!(r["skipped"].as_array().map(Vec::len), Some(1), "{}", r["skipped"]);
    let frame = |n: u32| r["frames"].as_array().unwrap().iter().find(|f| f["name"] == format!("frame-{n:06}")).unwrap().clone();
    assert!(frame(152).get("unscored").is_none() && frame(152)["rot_err_deg"].is_f64(), "{}", frame(152));
    assert_eq!(frame(160)["unscored"], "no pose.txt");
    assert!(frame(168)["unscored"].as_str().unwrap().starts_with("ground truth unreadable: "), "{}", frame(168));
    assert!(frame(160)["localized"].as_bool().unwrap() && frame(168)["localized"].as_bool().unwrap(), "unscored frames are still localised");
    assert!(stdout.contains("% of the 1 scored queries") && stdout.contains("2 unscored"), "{stdout}");
    for key in ["p50", "p95", "p99", "max", "mean", "count"] {
        assert!(r["latency_ms"][key].is_number(), "latency_ms.{key}: {}", r["latency_ms"]);
    }
}
