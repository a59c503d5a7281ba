// Shared by the build_* tests (included with `mod`, not a test target of its own).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub const KITCHEN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/kitchen50");

/// A dataset folder with kitchen50 frames `numbers` (colour, depth, pose) and both intrinsics.
pub fn kitchen_subset(dir: &Path, numbers: &[u32]) -> PathBuf {
    let ds = dir.join("dataset");
    std::fs::create_dir_all(&ds).unwrap();
    for n in numbers {
        for part in ["color.png", "depth.png", "pose.txt"] {
            let name = format!("frame-{n:06}.{part}");
            std::fs::copy(Path::new(KITCHEN).join(&name), ds.join(&name)).unwrap();
        }
    }
    for f in ["camera-intrinsics.txt", "depth-intrinsics.txt"] {
        std::fs::copy(Path::new(KITCHEN).join(f), ds.join(f)).unwrap();
    }
    ds
}

/// A small, fast configuration with its cache inside `dir`; `encoding` lines go into `[encoding]`.
pub fn fast_config(dir: &Path, name: &str, encoding: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    let cache = dir.join("cache");
    std::fs::write(
        &p,
        format!(
            "[init]\nvoxel_size = 0.02\n[features]\nmax_keypoints = 400\n[retrieval.vocabulary]\nclusters = 8\n\
             [retrieval.pca]\ndimension = 32\n[encoding]\ninclude_lightglue = false\n{encoding}\n[cache]\ndir = \"{}\"\n\
             [scr]\nmax_buffer_samples = 20000\n[scr.train]\niterations = 60\nbatch = 512\n[scr.train.head]\nhidden = 32\nlayers = 2\n",
            cache.display()
        ),
    )
    .unwrap();
    p
}

pub fn plumb_build(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_plumb-build")).args(args).output().unwrap()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}
