//! `plumb-build inspect` describes a bundle written by the tests, as a table and as JSON.

use std::process::Command;

#[test]
fn inspect_json_describes_the_bundle() {
    let dir = tempfile::tempdir().unwrap();
    let path = plumb_bundle::example::write_example(&dir.path().join("site.plumb")).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_plumb-build")).args(["inspect", "--json"]).arg(&path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["format_major"], 1);
    assert_eq!(v["file_bytes"], std::fs::metadata(&path).unwrap().len());
    assert_eq!(v["metadata"]["site"], "example-site");
    assert_eq!(v["metadata"]["units"], "metres");
    let sections = v["sections"].as_array().unwrap();
    let views = sections.iter().find(|s| s["kind"] == "reference_views").unwrap();
    assert_eq!(views["count"], 3);
    let desc = sections.iter().find(|s| s["kind"] == "local_descriptors").unwrap();
    assert_eq!(desc["bytes"], 6 * 128 * 4);
    assert!(sections.iter().all(|s| s["offset"].as_u64().unwrap() % 64 == 0));

    let table = Command::new(env!("CARGO_BIN_EXE_plumb-build")).arg("inspect").arg(&path).output().unwrap();
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(text.contains("7 sections") && text.contains("site: example-site"), "{text}");
}

#[test]
fn inspect_of_garbage_is_one_line_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("garbage.plumb");
    std::fs::write(&p, vec![0xAB; 4096]).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_plumb-build")).arg("inspect").arg(&p).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("garbage.plumb") && stderr.contains("wrong magic"), "{stderr}");
}

#[test]
fn a_closed_stdout_ends_quietly_with_141_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let path = plumb_bundle::example::write_example(&dir.path().join("site.plumb")).unwrap();
    // A pipe whose reader is already gone, like `plumb-build inspect X | head` once head exits.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_plumb-build")).arg("inspect").arg(&path).stdout(writer).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(141), "{stderr}");
    assert!(stderr.is_empty(), "{stderr}");
}
