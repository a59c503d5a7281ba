//! Deployment replaces a bundle while the robot reads it: a reader process must always see a
//! complete bundle (old or new), never a half-written one, because the writer renames a
//! finished temporary file over the target.

use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use plumb_hil_tests::workspace_binary;

#[test]
fn readers_never_see_a_partial_bundle_while_it_is_replaced() {
    let build = workspace_binary("plumb-build");
    let run = workspace_binary("plumb-run");
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("site.plumb");
    assert!(Command::new(&build).args(["example-bundle", "--out"]).arg(&target).status().unwrap().success());

    let stop = Arc::new(AtomicBool::new(false));
    let writer = {
        let (stop, build, target) = (stop.clone(), build.clone(), target.clone());
        std::thread::spawn(move || {
            let mut writes = 0;
            while !stop.load(Ordering::Relaxed) {
                let st = Command::new(&build).args(["example-bundle", "--out"]).arg(&target).output().unwrap();
                assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
                writes += 1;
            }
            writes
        })
    };
    for i in 0..40 {
        let out = Command::new(&run).args(["verify", "--format-only"]).arg(&target).output().unwrap();
        assert!(out.status.success(), "read {i}: {}", String::from_utf8_lossy(&out.stderr));
    }
    stop.store(true, Ordering::Relaxed);
    let writes = writer.join().unwrap();
    assert!(writes > 0);
    // Only the bundle remains: no temporary files left behind by the writers.
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, vec![std::ffi::OsString::from("site.plumb")]);
}
