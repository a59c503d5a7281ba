//! `plumb-run verify` as a separate process: every damaged-file kind exits 2 with exactly one
//! stderr line naming the file, never a panic; a sound bundle exits 0 with a summary.

use std::path::Path;
use std::process::{Command, Output};

fn verify(path: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_plumb-run")).arg("verify").arg(path).output().unwrap()
}

fn verify_format(path: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_plumb-run")).args(["verify", "--format-only"]).arg(path).output().unwrap()
}

#[test]
fn the_example_bundle_is_sound_but_not_a_map_the_runtime_can_serve() {
    let dir = tempfile::tempdir().unwrap();
    let path = plumb_bundle::example::write_example(&dir.path().join("site.plumb")).unwrap();
    // Without --format-only, verify checks what replay and fix check when they open the map:
    // the example (fake model, no feature settings) would not open there, so it fails here.
    let out = verify(&path);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("site.plumb") && stderr.contains("feature settings"), "{stderr}");
}

#[test]
fn sound_bundle_verifies() {
    let dir = tempfile::tempdir().unwrap();
    let path = plumb_bundle::example::write_example(&dir.path().join("site.plumb")).unwrap();
    let out = verify_format(&path);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("verify: ok (7 sections"), "{stdout}");
    assert!(stdout.contains("reference_views"), "{stdout}");
}

#[test]
fn every_damage_kind_exits_2_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let good = plumb_bundle::example::write_example(&dir.path().join("site.plumb")).unwrap();
    let valid = std::fs::read(&good).unwrap();
    let mut cases: Vec<(String, std::path::PathBuf)> = Vec::new();
    for (label, bytes) in plumb_bundle::example::damaged_variants(&valid) {
        let p = dir.path().join(format!("{label}.plumb"));
        std::fs::write(&p, bytes).unwrap();
        cases.push((label.to_string(), p));
    }
    let sub = dir.path().join("a-directory.plumb");
    std::fs::create_dir(&sub).unwrap();
    cases.push(("directory".into(), sub));
    cases.push(("missing".into(), dir.path().join("missing.plumb")));

    for (label, path) in cases {
        let out = verify(&path);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{label}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{label}: exactly one line: {stderr}");
        let name = path.file_name().unwrap().to_str().unwrap();
        assert!(stderr.contains(name), "{label}: names the file: {stderr}");
        assert!(!stderr.contains("panicked"), "{label}: {stderr}");
        assert!(out.stdout.is_empty(), "{label}: nothing on stdout");
    }
}

#[test]
fn newer_major_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let good = plumb_bundle::example::write_example(&dir.path().join("site.plumb")).unwrap();
    let valid = std::fs::read(&good).unwrap();
    let (_, bytes) = plumb_bundle::example::damaged_variants(&valid).into_iter().find(|(l, _)| *l == "newer-major-version").unwrap();
    let p = dir.path().join("newer.plumb");
    std::fs::write(&p, bytes).unwrap();
    let stderr = String::from_utf8_lossy(&verify(&p).stderr).to_string();
    let found = format!("format 2.{}", plumb_bundle::FORMAT_MINOR);
    assert!(stderr.contains(&found) && stderr.contains("update plumb"), "{stderr}");
}

#[test]
fn a_closed_stdout_ends_quietly_with_141_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let path = plumb_bundle::example::write_example(&dir.path().join("site.plumb")).unwrap();
    // `plumb-run verify X | head` after head has exited: the reader is gone before the first line.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_plumb-run")).args(["verify", "--format-only"]).arg(&path).stdout(writer).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(141), "{stderr}");
    assert!(stderr.is_empty(), "{stderr}");
}
