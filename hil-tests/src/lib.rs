//! Helpers for plumb's hardware-in-the-loop style tests: they run the real `plumb-build` and
//! `plumb-run` binaries as separate processes, the way a robot and a deployment script do.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Path of a workspace binary built alongside the tests (`cargo test --workspace` builds them
/// into the target directory one level above the test executable's `deps/`).
pub fn workspace_binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(|deps| deps.parent()).expect("target/<profile>/deps");
    let path = dir.join(name);
    assert!(path.is_file(), "{} not built: run the tests with `cargo test --workspace` (or `make test`)", path.display());
    path
}

/// The team kit's 50 real RGB-D kitchen frames (../shared/data/kitchen50 beside the checkout).
pub const KITCHEN50: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/kitchen50");

/// `len` bytes of deterministic noise (xorshift64): a garbage camera frame.
pub fn noise_bytes(len: usize) -> Vec<u8> {
    let mut x = 0x2545_f491_4f6c_dd1du64;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 24) as u8
        })
        .collect()
}

/// Copies kitchen50 frames `numbers` (colour, depth, pose) and both intrinsics files into `ds`,
/// making a dataset-layout folder.
pub fn kitchen_frames(ds: &std::path::Path, numbers: &[u32]) -> std::io::Result<()> {
    let src = std::path::Path::new(KITCHEN50);
    std::fs::create_dir_all(ds)?;
    for n in numbers {
        for part in ["color.png", "depth.png", "pose.txt"] {
            let name = format!("frame-{n:06}.{part}");
            std::fs::copy(src.join(&name), ds.join(&name))?;
        }
    }
    for f in ["camera-intrinsics.txt", "depth-intrinsics.txt"] {
        std::fs::copy(src.join(f), ds.join(f))?;
    }
    Ok(())
}

/// Maps kitchen50 frames `numbers` with `plumb-build build` into `dir/kitchen.plumb`
/// (keyframes only, small vocabulary, no SCR: quick, for HGVL tests); the build cache lives
/// in `dir/cache`. Panics with plumb-build's stderr when the build fails.
pub fn build_kitchen_bundle(dir: &std::path::Path, numbers: &[u32]) -> PathBuf {
    build_bundle(dir, numbers, "fast.toml", "[scr]\nenabled = false\n", "kitchen.plumb")
}

/// Like [`build_kitchen_bundle`], but with SCR sections (a tiny head trained for `iterations`
/// steps: the live service can start, its poses are mostly LOST) into
/// `dir/kitchen-scr-<iterations>.plumb`. Bundles of different `iterations` share the cache in
/// `dir/cache` (only the SCR stage is computed again) and have different map ids.
pub fn build_kitchen_bundle_with_scr(dir: &std::path::Path, numbers: &[u32], iterations: u32) -> PathBuf {
    let scr = format!("[scr]\nmax_buffer_samples = 20000\n[scr.train]\niterations = {iterations}\nbatch = 512\n[scr.train.head]\nhidden = 32\nlayers = 2\n");
    build_bundle(dir, numbers, &format!("fast-scr-{iterations}.toml"), &scr, &format!("kitchen-scr-{iterations}.plumb"))
}

fn build_bundle(dir: &std::path::Path, numbers: &[u32], config_name: &str, scr: &str, out_name: &str) -> PathBuf {
    let ds = dir.join("map");
    kitchen_frames(&ds, numbers).expect("copying kitchen50 frames");
    let cfg = dir.join(config_name);
    std::fs::write(
        &cfg,
        format!(
            "[init]\nvoxel_size = 0.02\n[features]\nmax_keypoints = 1024\n[retrieval.vocabulary]\nclusters = 8\n\
             [retrieval.pca]\ndimension = 32\n{scr}[cache]\ndir = \"{}\"\n",
            dir.join("cache").display()
        ),
    )
    .expect("writing the build config");
    let out = dir.join(out_name);
    let o = std::process::Command::new(workspace_binary("plumb-build"))
        .args(["build", "--renders-per-keyframe", "0", "--quiet", "--dataset"])
        .arg(&ds)
        .arg("--config")
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("running plumb-build");
    assert!(o.status.success(), "plumb-build failed: {}", String::from_utf8_lossy(&o.stderr));
    out
}

/// The tools venv's python (`$PLUMB_CACHE/tools-venv`, made by scripts/setup.sh), when it can
/// import the iceoryx2 wheel; `Err` says why not (the Python tests then skip with it). Another
/// wheel version than `wheel_version` is a broken set-up and panics.
pub fn tools_python(wheel_version: &str) -> Result<PathBuf, String> {
    let cache = std::env::var_os("PLUMB_CACHE").map(PathBuf::from).or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cache/plumb")));
    let cache = cache.ok_or("neither PLUMB_CACHE nor HOME is set")?;
    let python = cache.join("tools-venv/bin/python");
    if !python.is_file() {
        return Err(format!("{} does not exist (scripts/setup.sh makes it)", python.display()));
    }
    let out = Command::new(&python)
        .args(["-c", "import importlib.metadata as m, iceoryx2; print(m.version('iceoryx2'))"])
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(format!("the iceoryx2 wheel is not importable in {}: {}", python.display(), err.lines().last().unwrap_or("")));
    }
    let version = String::from_utf8_lossy(&out.stdout).trim().to_string();
    // setup.sh pins the wheel: another version is a broken set-up, not a reason to skip.
    assert_eq!(version, wheel_version, "{} has iceoryx2 {version}, the client is written for {wheel_version}", python.display());
    Ok(python)
}
