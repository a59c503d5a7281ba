//! `plumb-run replay` and `fix` as separate processes, refusing bad input up front: exit 2 and
//! one stderr line naming the problem, before any map is opened (so these need no bundle; the
//! bundle path given is a placeholder file, or none at all).

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const KITCHEN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/kitchen50");

fn plumb_run(args: &[&str]) -> Output {
    run_within(Command::new(env!("CARGO_BIN_EXE_plumb-run")).args(args), Duration::from_secs(120))
}

/// Runs `cmd`, killing it (and failing) when it takes longer than `limit`: a hang is a defect.
fn run_within(cmd: &mut Command, limit: Duration) -> Output {
    let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > limit {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!("plumb-run hung; killed after {limit:?}; stderr: {}", String::from_utf8_lossy(&o.stderr));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

/// Exit code 2 and exactly one stderr line (no warnings expected), returned.
fn refused(o: &Output) -> String {
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "stdout: {} stderr: {stderr}", String::from_utf8_lossy(&o.stdout));
    assert_eq!(stderr.lines().count(), 1, "one line: {stderr}");
    assert!(stderr.starts_with("plumb-run: error: "), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr
}

/// A placeholder bundle (never opened by these tests: everything is refused before).
fn placeholder(dir: &Path) -> PathBuf {
    let p = dir.join("site.plumb");
    std::fs::write(&p, b"PLUMBMAP placeholder").unwrap();
    p
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Kitchen frames 150..=152 (colour + pose) and the intrinsics, in `dir/seq`.
fn small_sequence(dir: &Path) -> PathBuf {
    let seq = dir.join("seq");
    std::fs::create_dir_all(&seq).unwrap();
    for n in 150..=152 {
        for part in ["color.png", "pose.txt"] {
            let name = format!("frame-{n:06}.{part}");
            std::fs::copy(Path::new(KITCHEN).join(&name), seq.join(&name)).unwrap();
        }
    }
    std::fs::copy(Path::new(KITCHEN).join("camera-intrinsics.txt"), seq.join("camera-intrinsics.txt")).unwrap();
    seq
}

#[test]
fn a_config_typo_or_out_of_range_value_is_refused_naming_file_key_and_range() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = placeholder(dir.path());
    let cfg = dir.path().join("robot.toml");
    // D2: `min_inlier` for `min_inliers` let `fix` return a fix with exit 0.
    std::fs::write(&cfg, "[hgvl.pnp]\nmin_inlier = 200\n").unwrap();
    let e = refused(&plumb_run(&["fix", "--bundle", s(&bundle), "--sequence", KITCHEN, "--config", s(&cfg)]));
    assert!(e.contains("robot.toml: hgvl.pnp.min_inlier: unknown field `min_inlier`"), "{e}");
    let e = refused(&plumb_run(&["replay", "--method", "hgvl", "--bundle", s(&bundle), "--sequence", KITCHEN, "--config", s(&cfg)]));
    assert!(e.contains("hgvl.pnp.min_inlier"), "{e}");
    for (text, want) in [
        ("[hgvl.pnp]\nmax_reproj_px = 0.0\n", "robot.toml: hgvl.pnp.max_reproj_px = 0 is out of range: must be finite, in (0, 10000]"),
        ("[hgvl.retrieval]\nk = 1000000000000\n", "robot.toml: hgvl.retrieval.k = 1000000000000 is out of range: must be 1..=10000"),
        ("[scr.session]\nintra_threads = 512\n", "robot.toml: scr.session.intra_threads = 512 is out of range: must be 1..=64"),
        ("[hgvl.pnp.ransac]\nmode = \"fixed\"\nfixed_iterations = 100000000000\n", "hgvl.pnp.ransac.fixed_iterations = 100000000000 is out of range"),
        ("[scr]\nransac.hypotheses = 100000000000\n", "scr.ransac.hypotheses = 100000000000 is out of range: must be 1..=16384"),
        ("[hgvll]\n", "robot.toml: hgvll: unknown field `hgvll`"),
    ] {
        std::fs::write(&cfg, text).unwrap();
        let e = refused(&plumb_run(&["replay", "--method", "scr", "--bundle", s(&bundle), "--sequence", KITCHEN, "--config", s(&cfg)]));
        assert!(e.contains(want), "{text}: {e}");
    }
    // A folder given as the config is named for what it is, its cause said once.
    let e = refused(&plumb_run(&["fix", "--bundle", s(&bundle), "--sequence", KITCHEN, "--config", s(dir.path())]));
    assert!(e.contains("cannot read the config: is a directory"), "{e}");
}

#[test]
fn fake_fixes_and_bad_numbers_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = placeholder(dir.path());
    let fix = |extra: &[&str]| {
        let mut a = vec!["fix", "--bundle", s(&bundle), "--sequence", KITCHEN];
        a.extend_from_slice(extra);
        refused(&plumb_run(&a))
    };
    // D5: one frame three times, or one frame, gave "fix: true" with spread 0.
    let e = fix(&["--frames", "frame-000150,frame-000150,frame-000150"]);
    assert!(e.contains("--frames: frame-000150 is given twice"), "{e}");
    let e = fix(&["--frames", "frame-000150"]);
    assert!(e.contains("a fix needs 2..=1000 distinct frames"), "{e}");
    let e = fix(&["--count", "1"]);
    assert!(e.contains("--count 1: must be 2..=1000"), "{e}");
    // D12: numbers validated up front, exit 2 (not 1, "no fix").
    for (flag, v) in [("--max-rot-deg", "-1"), ("--max-rot-deg", "NaN"), ("--max-trans-m", "0"), ("--max-trans-m", "inf")] {
        let e = fix(&[flag, v]);
        assert!(e.contains(&format!("{flag} ")) && e.contains("must be a finite number"), "{flag} {v}: {e}");
    }
    let replay = |extra: &[&str]| {
        let mut a = vec!["replay", "--method", "hgvl", "--bundle", s(&bundle), "--sequence", KITCHEN];
        a.extend_from_slice(extra);
        refused(&plumb_run(&a))
    };
    for (flag, v) in [("--prior-noise-m", "NaN"), ("--prior-noise-m", "-0.5"), ("--prior-noise-deg", "inf"), ("--prior-noise-deg", "1e9")] {
        let e = replay(&["--prior", "gt-noise", flag, v]);
        assert!(e.contains(&format!("{flag} ")) && e.contains("must be a finite number"), "{flag} {v}: {e}");
    }
    let e = replay(&["--limit", "0"]);
    assert!(e.contains("--limit must be at least 1"), "{e}");
}

#[test]
fn outputs_that_are_inputs_or_unwritable_are_refused_before_the_replay() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = placeholder(dir.path());
    let seq = small_sequence(dir.path());
    let gt = seq.join("frame-000150.pose.txt");
    let gt_before = std::fs::read(&gt).unwrap();
    let cfg = dir.path().join("robot.toml");
    std::fs::write(&cfg, "").unwrap();
    let replay = |extra: &[&str]| {
        let mut a = vec!["replay", "--method", "hgvl", "--bundle", s(&bundle), "--sequence", s(&seq), "--config", s(&cfg)];
        a.extend_from_slice(extra);
        refused(&plumb_run(&a))
    };
    // D10: the bundle, under its own name or another spelling, and the config.
    let e = replay(&["--report", s(&bundle)]);
    assert!(e.contains("--report") && e.contains("is the bundle"), "{e}");
    let other_spelling = seq.join("..").join("site.plumb");
    let e = replay(&["--poses-out", s(&other_spelling)]);
    assert!(e.contains("--poses-out") && e.contains("is the bundle"), "{e}");
    let e = replay(&["--report", s(&cfg)]);
    assert!(e.contains("is the config"), "{e}");
    // ... and ground truth inside the sequence folder.
    let e = replay(&["--poses-out", s(&gt)]);
    assert!(e.contains("is inside the sequence folder"), "{e}");
    assert_eq!(std::fs::read(&bundle).unwrap(), b"PLUMBMAP placeholder", "the bundle is untouched");
    assert_eq!(std::fs::read(&gt).unwrap(), gt_before, "ground truth is untouched");
    // D15: an output that cannot be written is found before the replay, not after it (the
    // placeholder bundle would fail to open if the replay had started).
    let e = replay(&["--report", s(&dir.path().join("no/such/folder/r.json"))]);
    assert!(e.contains("--report") && e.contains("does not exist"), "{e}");
    let e = replay(&["--report", s(dir.path())]);
    assert!(e.contains("--report") && e.contains("is a directory") && !e.contains("os error 21): Is a directory"), "{e}");
    let e = replay(&["--report", s(&dir.path().join("same.txt")), "--poses-out", s(&dir.path().join("same.txt"))]);
    assert!(e.contains("is also --poses-out"), "{e}");
}

#[test]
fn a_fifo_named_like_a_frame_is_skipped_and_flagged_never_opened() {
    let dir = tempfile::tempdir().unwrap();
    let seq = small_sequence(dir.path());
    let fifo = seq.join("frame-000001.color.png");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    // D8: the replay blocked forever opening the FIFO. Now it is listed as skipped and the run
    // goes on to the next problem, the missing bundle.
    let missing = dir.path().join("none.plumb");
    let o = plumb_run(&["replay", "--method", "hgvl", "--bundle", s(&missing), "--sequence", s(&seq)]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 2, "{stderr}");
    assert!(lines[0].starts_with("plumb-run: warning: ") && lines[0].ends_with("frame-000001.color.png: is a FIFO, not a regular file; skipped"), "{stderr}");
    assert!(lines[1].starts_with("plumb-run: error: ") && lines[1].contains("none.plumb"), "{stderr}");
    let o = plumb_run(&["fix", "--bundle", s(&missing), "--sequence", s(&seq)]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn camera_refuses_a_start_past_the_last_frame_before_opening_any_service() {
    let tmp = tempfile::tempdir().unwrap();
    let seq = small_sequence(tmp.path());
    let frames = plumb_dataset::Dataset::open(&seq).unwrap().frames().len();
    let o = plumb_run(&["camera", "--sequence", s(&seq), "--prefix", "plumb_cli_test_", "--start", &frames.to_string()]);
    let err = refused(&o);
    assert!(err.contains(&format!("--start {frames}")) && err.contains(&format!("has {frames} frames")), "{err}");
}
