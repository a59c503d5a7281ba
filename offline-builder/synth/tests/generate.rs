//! End to end: a reduced ci scene is generated, opens as a valid dataset, its depth and
//! poses agree with the world it was rendered from, scene.toml matches the frames, and the
//! output is byte-identical for the same seed.

use std::path::Path;

use plumb_dataset::Dataset;
use plumb_synth::math::V3;
use plumb_synth::{GenerateOptions, Preset, SynthConfig};

/// The ci preset with small images and short runs so that the test stays quick.
fn small_ci() -> SynthConfig {
    let mut cfg = SynthConfig::preset(Preset::Ci);
    cfg.camera.downscale = 12; // 160 x 90
    cfg.query.max_frames = 24;
    cfg.query.stop_frames = 4;
    cfg.mapping.keyframe_distance_m = 2.0;
    cfg.mapping.keyframe_angle_deg = 60.0;
    cfg
}

fn generate(dir: &Path, seed: u64, cfg: &SynthConfig) -> plumb_synth::SynthSummary {
    let opts = GenerateOptions { preset: Preset::Ci, seed, out: dir.to_path_buf(), overwrite: true };
    plumb_synth::generate(cfg, &opts).expect("generation succeeds")
}

#[test]
fn output_is_a_valid_dataset_consistent_with_the_world() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = small_ci();
    let summary = generate(tmp.path(), 3, &cfg);
    assert_eq!(summary.query_frames, 24);
    assert!(summary.mapping_frames > 10);

    let mapping = Dataset::open(tmp.path().join("mapping")).unwrap();
    mapping.validate().unwrap();
    let query = Dataset::open(tmp.path().join("query")).unwrap();
    query.validate().unwrap();
    assert_eq!(mapping.frames().len(), summary.mapping_frames);
    assert_eq!(query.frames().len(), 24);
    assert!(mapping.has_poses() && mapping.has_depth() && query.has_poses() && query.has_depth());
    let cam = query.color_camera();
    assert_eq!((cam.width, cam.height), (160, 90));
    // 1080p intrinsics scaled by 1/12: fx = 1100 / 12, principal point at the centre.
    assert!((cam.pinhole.fx - 1100.0 / 12.0).abs() < 1e-9);
    assert!((cam.pinhole.cx - 79.5).abs() < 1e-9 && (cam.pinhole.cy - 44.5).abs() < 1e-9);
    // Query timestamps at 10 fps.
    let t: Vec<f64> = query.frames().iter().map(|f| f.timestamp_s.unwrap()).collect();
    assert!(t.windows(2).all(|w| (w[1] - w[0] - 0.1).abs() < 1e-3));

    // Rebuild the same world and cast rays from the written poses: the depth PNGs must
    // agree within the stereo noise model, which checks poses, intrinsics and depth units.
    let layout = plumb_synth::layout::generate(&cfg.world, 3);
    let k = cam.pinhole;
    let mut checked = 0;
    for ds in [&mapping, &query] {
        for f in ds.frames().iter().step_by(3) {
            let pose = ds.load_pose(f).unwrap().unwrap();
            // OpenCV axes and a level robot: the camera's y axis points down in the world.
            let down = pose.rotation * nalgebra::Vector3::y();
            assert!(down.z < -0.99, "camera y axis {down:?}");
            assert!((pose.translation.vector.z - cfg.camera.height_m).abs() < 0.02);
            let depth = ds.load_depth_m(f).unwrap().unwrap();
            let c = pose.translation.vector;
            let o = V3::new(c.x as f32, c.y as f32, c.z as f32);
            for (u, v) in [(20u32, 20u32), (80, 45), (140, 70), (40, 80), (120, 15)] {
                let Some(z) = depth.at(u, v) else { continue };
                let dc = nalgebra::Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
                let dw = pose.rotation * dc.normalize();
                let hit = layout.world.trace(o, V3::new(dw.x as f32, dw.y as f32, dw.z as f32)).unwrap();
                let z_true = hit.t as f64 / dc.norm();
                let sigma = cfg.depth.sigma_at_1m * z_true * z_true;
                assert!((z as f64 - z_true).abs() < 6.0 * sigma + 0.002, "{}: ({u},{v}) depth {z} vs {z_true}", f.name);
                checked += 1;
            }
        }
    }
    assert!(checked > 30, "only {checked} depth samples checked");

    // scene.toml: one entry per query, distances agree with the written poses.
    let scene: toml::Value = toml::from_str(&std::fs::read_to_string(tmp.path().join("scene.toml")).unwrap()).unwrap();
    let queries = scene["queries"].as_array().unwrap();
    assert_eq!(queries.len(), 24);
    let kf_poses: Vec<_> = mapping.frames().iter().map(|f| mapping.load_pose(f).unwrap().unwrap()).collect();
    for (q, f) in queries.iter().zip(query.frames()) {
        assert_eq!(q["frame"].as_str().unwrap(), f.name);
        let p = query.load_pose(f).unwrap().unwrap();
        let nearest = kf_poses.iter().map(|k| (k.translation.vector - p.translation.vector).norm()).fold(f64::INFINITY, f64::min);
        assert!((q["distance_m"].as_float().unwrap() - nearest).abs() < 1e-6);
        assert!(q["angle_deg"].as_float().unwrap() >= 0.0);
    }
    assert_eq!(scene["preset"].as_str(), Some("ci"));
}

#[test]
fn same_seed_gives_identical_files_and_refuses_to_overwrite_silently() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let mut cfg = small_ci();
    cfg.query.max_frames = 8;
    cfg.camera.downscale = 24;
    cfg.photometric.motion_blur = true;
    generate(a.path(), 9, &cfg);
    generate(b.path(), 9, &cfg);
    for sub in ["mapping", "query"] {
        let mut names: Vec<_> = std::fs::read_dir(a.path().join(sub)).unwrap().map(|e| e.unwrap().file_name()).collect();
        names.sort();
        assert!(names.len() > 10);
        for n in names {
            let fa = std::fs::read(a.path().join(sub).join(&n)).unwrap();
            let fb = std::fs::read(b.path().join(sub).join(&n)).unwrap();
            assert!(fa == fb, "{sub}/{n:?} differs between runs");
        }
    }
    assert_eq!(std::fs::read(a.path().join("scene.toml")).unwrap(), std::fs::read(b.path().join("scene.toml")).unwrap());

    let opts = GenerateOptions { preset: Preset::Ci, seed: 9, out: a.path().to_path_buf(), overwrite: false };
    let err = plumb_synth::generate(&cfg, &opts).unwrap_err();
    assert!(matches!(err, plumb_synth::SynthError::OutputExists(_)), "{err}");
}

#[test]
fn bad_config_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = small_ci();
    cfg.world.width_m = f64::NAN;
    let opts = GenerateOptions { preset: Preset::Ci, seed: 1, out: tmp.path().to_path_buf(), overwrite: true };
    let err = plumb_synth::generate(&cfg, &opts).unwrap_err();
    assert!(err.to_string().contains("world size"), "{err}");
}
