//! `plumb-build features` / `plumb-build match` print the contract's JSON, and match indices
//! point into the keypoints that `features` prints with the same options.

use std::path::PathBuf;
use std::process::Command;

fn frame(id: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("../../shared/data/kitchen50/frame-{id}.color.png"))
}

fn run(args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_plumb-build")).args(args).output().expect("runs");
    assert!(out.status.success(), "plumb-build {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

#[test]
fn features_and_match_print_consistent_json() {
    let (a, b) = (frame("000150"), frame("000160"));
    let (a, b) = (a.to_str().unwrap(), b.to_str().unwrap());
    let fa = run(&["features", a, "--max-keypoints", "300", "--json"]);
    assert_eq!((fa["width"].as_u64(), fa["height"].as_u64()), (Some(640), Some(480)));
    let kps = fa["keypoints"].as_array().unwrap();
    assert!(!kps.is_empty() && kps.len() <= 300);
    assert_eq!(fa["scores"].as_array().unwrap().len(), kps.len());
    let d0 = fa["descriptors"][0].as_array().unwrap();
    assert_eq!(d0.len(), 128);
    for k in kps {
        let (x, y) = (k[0].as_f64().unwrap(), k[1].as_f64().unwrap());
        assert!((-0.5..639.5).contains(&x) && (-0.5..479.5).contains(&y));
    }

    let fb = run(&["features", b, "--max-keypoints", "300", "--json"]);
    let nb = fb["keypoints"].as_array().unwrap().len();
    for matcher in ["lightglue", "nn"] {
        let m = run(&["match", a, b, "--max-keypoints", "300", "--matcher", matcher, "--json"]);
        let pairs = m["matches"].as_array().unwrap();
        assert!(pairs.len() > 50, "{matcher}: only {} matches between neighbouring frames", pairs.len());
        assert_eq!(m["scores"].as_array().unwrap().len(), pairs.len());
        for p in pairs {
            assert!((p[0].as_u64().unwrap() as usize) < kps.len() && (p[1].as_u64().unwrap() as usize) < nb);
        }
    }

    // Resized extraction still reports input-image pixels.
    let small = run(&["features", a, "--width", "320", "--json"]);
    assert_eq!(small["width"].as_u64(), Some(640));
    let xs: Vec<f64> = small["keypoints"].as_array().unwrap().iter().map(|k| k[0].as_f64().unwrap()).collect();
    assert!(xs.iter().any(|&x| x > 320.0), "keypoints must be mapped back to 640-wide pixels");

    // A missing image is a one-line error, not a panic.
    let out = Command::new(env!("CARGO_BIN_EXE_plumb-build")).args(["features", "/nonexistent.png", "--json"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent.png") && err.lines().count() == 1, "{err}");
}

/// D6: sizes past 8192 px a side or 40 Mpx are one-line errors, not an allocation abort.
#[test]
fn oversized_widths_are_one_line_errors() {
    let a = frame("000150");
    let a = a.to_str().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let k = tmp.path().join("k.txt");
    std::fs::write(&k, "525 0 319.5\n0 525 239.5\n0 0 1\n").unwrap();
    let poses = tmp.path().join("poses.txt");
    std::fs::write(&poses, "a 0 0 0 0 0 0 1\n").unwrap();
    let ply = tmp.path().join("none.ply");
    let out = tmp.path().join("out");
    let (k, poses, ply, out) = (k.to_str().unwrap(), poses.to_str().unwrap(), ply.to_str().unwrap(), out.to_str().unwrap());
    for args in [
        vec!["features", a, "--width", "100000"],
        vec!["features", a, "--width", "8000"],
        vec!["features", a, "--width", "0"],
        vec!["match", a, a, "--width", "100000"],
        vec!["features", a, "--threshold", "NaN"],
        vec!["render", "--gaussians", ply, "--poses", poses, "--intrinsics", k, "--width", "100000", "--height", "100000", "--out", out],
        vec!["render", "--gaussians", ply, "--poses", poses, "--intrinsics", k, "--width", "8192", "--height", "8192", "--out", out],
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_plumb-build")).args(&args).output().expect("runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains("--width") || err.contains("--threshold"), "{args:?}: {err}");
    }
}
