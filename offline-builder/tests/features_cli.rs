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
