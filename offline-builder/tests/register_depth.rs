//! `plumb-build register-depth` on real Kinect frames (kitchen50): the fitted extrinsic puts
//! the depth outlines closer to the colour edges than co-located cameras do, is written into
//! dataset.toml, and from then on the dataset's depth and poses are the registered ones.

mod build_common;

use std::process::Command;

use build_common::kitchen_subset;
use plumb_dataset::{Dataset, PoseCamera, read_pose_txt};

fn register(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_plumb-build")).args(["register-depth", "--quiet"]).args(args).output().unwrap()
}

#[test]
fn kinect_depth_is_registered_to_colour_and_written() {
    let dir = tempfile::tempdir().unwrap();
    let ds_dir = kitchen_subset(dir.path(), &[150, 160, 170, 180]);
    let report = dir.path().join("reg.json");
    let o = register(&["--dataset", ds_dir.to_str().unwrap(), "--frames", "4", "--poses-of", "depth", "--write", "--report", report.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("co-located") && stdout.contains("fitted") && stdout.contains("even frames"), "{stdout}");

    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let (colocated, fitted) = (r["cost_colocated_px"].as_f64().unwrap(), r["cost_fit_px"].as_f64().unwrap());
    assert!(fitted < 0.9 * colocated, "outlines {fitted} px from colour edges fitted, {colocated} px co-located");
    assert!(r["edge_pixels"].as_u64().unwrap() > 2000, "{r}");

    // The Kinect's colour camera sits a couple of centimetres beside the depth camera.
    let ds = Dataset::open(&ds_dir).unwrap();
    let t = ds.colour_from_depth().expect("written to dataset.toml").translation.vector;
    assert!(t.norm() > 0.005 && t.norm() < 0.06, "offset {t:?}");
    assert_eq!(ds.meta().poses.camera, PoseCamera::Depth);
    let f = &ds.frames()[0];
    let depth_pose = read_pose_txt(f.pose_path.as_ref().unwrap()).unwrap();
    let colour_pose = ds.load_pose(f).unwrap().unwrap();
    assert!(((colour_pose.translation.vector - depth_pose.translation.vector).norm() - t.norm()).abs() < 1e-9);
    let depth = ds.load_depth_in_colour(f).unwrap().unwrap();
    assert_eq!((depth.width, depth.height), (640, 480));
    assert!(depth.metres.iter().filter(|d| **d > 0.0).count() > 150_000, "registered depth is mostly valid");
}

#[test]
fn frames_without_depth_are_refused_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let ds_dir = kitchen_subset(dir.path(), &[150, 151]);
    std::fs::remove_file(ds_dir.join("frame-000151.depth.png")).unwrap();
    let o = register(&["--dataset", ds_dir.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("needs a depth image"), "{stderr}");
}
