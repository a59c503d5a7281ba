//! Helpers for plumb's hardware-in-the-loop style tests: they run the real `plumb-build` and
//! `plumb-run` binaries as separate processes, the way a robot and a deployment script do.

use std::path::PathBuf;

/// Path of a workspace binary built alongside the tests (`cargo test --workspace` builds them
/// into the target directory one level above the test executable's `deps/`).
pub fn workspace_binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(|deps| deps.parent()).expect("target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} not built: run the tests with `cargo test --workspace` (or `make test`)",
        path.display()
    );
    path
}
