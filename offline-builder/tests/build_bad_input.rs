//! Bad input fails before any work with one line naming the file, exit code 2, and no bundle.

mod build_common;

use std::path::Path;

use build_common::*;

/// Runs a build expected to fail; returns its one-line error.
fn fails(ds: &Path, extra: &[&str], tmp: &Path) -> String {
    let out = tmp.join("never.plumb");
    let cfg = match extra.iter().position(|a| *a == "--config") {
        Some(i) => std::path::PathBuf::from(extra[i + 1]),
        None => fast_config(tmp, "fast", ""),
    };
    let extra: Vec<&str> = match extra.iter().position(|a| *a == "--config") {
        Some(i) => extra.iter().enumerate().filter(|(j, _)| *j != i && *j != i + 1).map(|(_, a)| *a).collect(),
        None => extra.to_vec(),
    };
    let mut args = vec!["build", "--dataset", ds.to_str().unwrap(), "--config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--quiet"];
    args.extend_from_slice(&extra);
    let t = std::time::Instant::now();
    let o = plumb_build(&args);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(!out.exists());
    assert!(t.elapsed().as_secs() < 60, "bad input took {:?} to report", t.elapsed());
    lines[0].to_string()
}

#[test]
fn bad_datasets_name_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = kitchen_subset(tmp.path(), &[150, 160, 170]);

    let e = fails(&tmp.path().join("nope"), &[], tmp.path());
    assert!(e.contains("nope"), "{e}");

    // A pose file that is not a rigid transform.
    let pose = ds.join("frame-000160.pose.txt");
    let good_pose = std::fs::read(&pose).unwrap();
    std::fs::write(&pose, "1 0 0 0\n0 1 0 0\n0 0 1 0\n").unwrap();
    let e = fails(&ds, &[], tmp.path());
    assert!(e.contains("frame-000160.pose.txt"), "{e}");
    // No pose at all for a frame.
    std::fs::remove_file(&pose).unwrap();
    let e = fails(&ds, &[], tmp.path());
    assert!(e.contains("frame-000160.pose.txt") && e.contains("missing"), "{e}");
    std::fs::write(&pose, &good_pose).unwrap();

    // A truncated colour image.
    let color = ds.join("frame-000170.color.png");
    let good_color = std::fs::read(&color).unwrap();
    std::fs::write(&color, &good_color[..100]).unwrap();
    let e = fails(&ds, &[], tmp.path());
    assert!(e.contains("frame-000170.color.png"), "{e}");
    // A colour image of another size.
    image::RgbImage::new(320, 240).save(&color).unwrap();
    let e = fails(&ds, &[], tmp.path());
    assert!(e.contains("frame-000170.color.png") && e.contains("320x240"), "{e}");
    std::fs::write(&color, &good_color).unwrap();

    // No depth and no PLY: nothing to make Gaussians from.
    let depth = ds.join("frame-000150.depth.png");
    let good_depth = std::fs::read(&depth).unwrap();
    std::fs::remove_file(&depth).unwrap();
    let e = fails(&ds, &[], tmp.path());
    assert!(e.contains("frame-000150.depth.png") && e.contains("missing"), "{e}");
    std::fs::write(&depth, &good_depth).unwrap();

    // A PLY that is a point cloud, not 3DGS.
    let ply = tmp.path().join("cloud.ply");
    std::fs::write(
        &ply,
        "ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0\0\0\0\0\0\0\0\0",
    )
    .unwrap();
    let e = fails(&ds, &["--gaussians", ply.to_str().unwrap()], tmp.path());
    assert!(e.contains("cloud.ply") && e.contains("3DGS"), "{e}");
    std::fs::write(&ply, b"not a ply at all").unwrap();
    let e = fails(&ds, &["--gaussians", ply.to_str().unwrap()], tmp.path());
    assert!(e.contains("cloud.ply"), "{e}");

    // A config with a misspelt key.
    let cfg = tmp.path().join("typo.toml");
    std::fs::write(&cfg, "[novel_views]\nper_keyframes = 3\n").unwrap();
    let e = fails(&ds, &["--config", cfg.to_str().unwrap()], tmp.path());
    assert!(e.contains("typo.toml") && e.contains("per_keyframes"), "{e}");

    // Values out of range (D14): a 3.3 GB global index, NaN, an absurd render count.
    for (text, key) in [
        ("[retrieval.pca]\ndimension = 100000\n", "retrieval.pca.dimension"),
        ("[lift]\nmin_alpha = nan\n", "lift.min_alpha"),
        ("[render.options]\nnear = -1.0\n", "render.options.near"),
    ] {
        std::fs::write(&cfg, text).unwrap();
        let e = fails(&ds, &["--config", cfg.to_str().unwrap()], tmp.path());
        assert!(e.contains("typo.toml") && e.contains(key), "{e}");
    }
    let e = fails(&ds, &["--renders-per-keyframe", "100000"], tmp.path());
    assert!(e.contains("--renders-per-keyframe") && e.contains("novel_views.per_keyframe"), "{e}");
}
