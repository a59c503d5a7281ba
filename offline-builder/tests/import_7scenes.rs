//! `plumb-build import --from 7scenes`: a 7-Scenes sequence (no intrinsics file) is copied with
//! its frame names and validated; a plumb dataset is validated before anything is written.

use std::path::Path;
use std::process::Command;

use plumb_dataset::Dataset;
use plumb_geometry::pose::pose_from_tum;

fn write_sequence(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    for (i, n) in [0u32, 10, 20].iter().enumerate() {
        let stem = dir.join(format!("frame-{n:06}"));
        plumb_dataset::write_color_png(&stem.with_extension("color.png"), &image::RgbImage::from_pixel(8, 6, image::Rgb([i as u8, 2, 3]))).unwrap();
        plumb_dataset::write_depth_png(&stem.with_extension("depth.png"), &[1.5; 48], 8, 6, 1000.0).unwrap();
        let p = pose_from_tum(&[0.1 * i as f64, 0.2, 0.3, 0.0, 0.1 * i as f64, 0.0, 1.0]).unwrap();
        plumb_dataset::write_pose_txt(&stem.with_extension("pose.txt"), &p).unwrap();
    }
}

fn import(extra: &[&str], src: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_plumb-build"))
        .args(["import", "--quiet", "--from", "7scenes"])
        .args(extra)
        .arg(src)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn seven_scenes_copy_keeps_names_and_poses() {
    let dir = tempfile::tempdir().unwrap();
    let (src, out) = (dir.path().join("seq-01"), dir.path().join("out"));
    write_sequence(&src);
    let o = import(&[], &src, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("camera-intrinsics.txt: missing") && stderr.contains("--intrinsics"), "{stderr}");

    let o = import(&["--intrinsics", "585,585,320,240"], &src, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--intrinsics do not fit frame-000000.color.png (8x6)"), "{stderr}");
    assert!(!out.exists());

    let o = import(&["--intrinsics", "5.85,5.85,3.5,2.5"], &src, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ds = Dataset::open(&out).unwrap();
    ds.validate().unwrap();
    let names: Vec<&str> = ds.frames().iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["frame-000000", "frame-000010", "frame-000020"]);
    assert_eq!(ds.color_camera().pinhole.fx, 5.85);
    for f in ds.frames() {
        for (path, suffix) in [(f.pose_path.as_ref().unwrap(), "pose.txt"), (f.depth_path.as_ref().unwrap(), "depth.png"), (&f.color_path, "color.png")] {
            assert_eq!(std::fs::read(path).unwrap(), std::fs::read(src.join(format!("{}.{suffix}", f.name))).unwrap(), "{}", path.display());
        }
    }

    // The imported folder (it has intrinsics now) imports again as it is.
    let o = import(&[], &out, &dir.path().join("again"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn seven_scenes_malformed_pose_is_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let (src, out) = (dir.path().join("seq-01"), dir.path().join("out"));
    write_sequence(&src);
    plumb_dataset::write_intrinsics_txt(&src.join("camera-intrinsics.txt"), &plumb_geometry::Pinhole { fx: 5.0, fy: 5.0, cx: 3.5, cy: 2.5 }).unwrap();
    std::fs::write(src.join("frame-000010.pose.txt"), "1 0 0 0\n0 1 0 0\n0 0 1 zero\n0 0 0 1\n").unwrap();
    let o = import(&[], &src, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("frame-000010.pose.txt") && stderr.contains("`zero` is not a number"), "{stderr}");
    assert!(!out.exists());
}

#[test]
fn frames_select_a_split_of_one_recording_and_refuse_an_empty_one() {
    let dir = tempfile::tempdir().unwrap();
    let (src, map, query) = (dir.path().join("seq-01"), dir.path().join("map"), dir.path().join("query"));
    write_sequence(&src);
    let k = ["--intrinsics", "5.85,5.85,3.5,2.5"];
    let o = import(&[&k[..], &["--frames", "0-5,20"]].concat(), &src, &map);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let names: Vec<String> = Dataset::open(&map).unwrap().frames().iter().map(|f| f.name.clone()).collect();
    assert_eq!(names, ["frame-000000", "frame-000020"]);
    let o = import(&[&k[..], &["--frames", "10"]].concat(), &src, &query);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(Dataset::open(&query).unwrap().frames().len(), 1);

    let empty = dir.path().join("empty");
    let o = import(&[&k[..], &["--frames", "30-40"]].concat(), &src, &empty);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no frame"), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!empty.exists(), "nothing written for an empty selection");
    let o = import(&[&k[..], &["--frames", "9-3"]].concat(), &src, &empty);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("a <= b"), "{}", String::from_utf8_lossy(&o.stderr));
}
