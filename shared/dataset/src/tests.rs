use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};

use super::*;

fn kitchen50() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/kitchen50")
}

/// A tiny valid dataset: `n` frames of 8x6 with depth and poses.
fn tiny(dir: &Path, n: u64) {
    write_intrinsics_txt(&dir.join(COLOR_INTRINSICS_FILE), &Pinhole { fx: 10.0, fy: 10.0, cx: 3.5, cy: 2.5 }).unwrap();
    for i in 0..n {
        let stem = format!("frame-{:06}", i * 3);
        write_color_png(&dir.join(format!("{stem}.color.png")), &image::RgbImage::new(8, 6)).unwrap();
        let depth: Vec<f32> = (0..48).map(|k| if k % 5 == 0 { 0.0 } else { 1.5 }).collect();
        write_depth_png(&dir.join(format!("{stem}.depth.png")), &depth, 8, 6, 1000.0).unwrap();
        let pose = Isometry3::new(Vector3::new(i as f64, 0.0, 0.0), Vector3::new(0.0, 0.1 * i as f64, 0.0));
        write_pose_txt(&dir.join(format!("{stem}.pose.txt")), &pose).unwrap();
    }
}

#[test]
fn opens_kitchen50_in_order_with_unregistered_depth() {
    let ds = Dataset::open(kitchen50()).unwrap();
    assert_eq!(ds.frames().len(), 50);
    assert_eq!(ds.frames()[0].name, "frame-000150");
    assert!(ds.frames().windows(2).all(|w| w[0].number < w[1].number));
    assert_eq!((ds.color_camera().width, ds.color_camera().height), (640, 480));
    assert_eq!(ds.color_camera().pinhole.fx, 525.0);
    assert_eq!(ds.depth_camera().unwrap().pinhole.fx, 585.0);
    assert!(ds.has_poses() && ds.has_depth());
    ds.validate().unwrap();
    let f = &ds.frames()[0];
    let depth = ds.load_depth_m(f).unwrap().unwrap();
    let valid: Vec<f32> = depth.metres.iter().copied().filter(|d| *d > 0.0).collect();
    assert!(valid.len() > 100_000, "kitchen depth is mostly valid");
    assert!(valid.iter().all(|d| (0.3..8.0).contains(d)), "depth in metres, not millimetres");
    let pose = ds.load_pose(f).unwrap().unwrap();
    assert!((pose.translation.vector - Vector3::new(-0.91287065, -0.34388667, 0.75986093)).norm() < 1e-6);
}

#[test]
fn written_dataset_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path(), 3);
    let ds = Dataset::open(dir.path()).unwrap();
    ds.validate().unwrap();
    assert_eq!(ds.frames().iter().map(|f| f.number).collect::<Vec<_>>(), vec![0, 3, 6]);
    assert!(ds.depth_camera().is_none());
    let d = ds.load_depth_m(&ds.frames()[1]).unwrap().unwrap();
    assert_eq!(d.at(0, 0), None);
    assert_eq!(d.at(1, 0), Some(1.5));
    let p = ds.load_pose(&ds.frames()[2]).unwrap().unwrap();
    assert!((p.translation.vector.x - 2.0).abs() < 1e-9);
    assert!((p.rotation.angle() - 0.2).abs() < 1e-9);
}

#[test]
fn dataset_toml_sets_scale_distortion_and_timestamps() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path(), 2);
    let meta = DatasetToml {
        frame_rate: Some(10.0),
        camera: CameraSection { distortion: Some([0.1, -0.01, 0.0, 0.0, 0.0]) },
        depth: DepthSection { units_per_metre: 500.0, max_range_m: None, colour_from_depth: None },
        poses: Default::default(),
        ..Default::default()
    };
    meta.write(dir.path()).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.color_camera().distortion.unwrap().k1, 0.1);
    assert_eq!(ds.frames()[1].timestamp_s, Some(0.1));
    // 1500 units at 500 per metre = 3 m.
    assert_eq!(ds.load_depth_m(&ds.frames()[0]).unwrap().unwrap().at(1, 0), Some(3.0));
}

fn error_of(dir: &Path) -> String {
    match Dataset::open(dir).and_then(|ds| ds.validate()) {
        Ok(()) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn missing_intrinsics_is_named() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path(), 1);
    std::fs::remove_file(dir.path().join(COLOR_INTRINSICS_FILE)).unwrap();
    let e = error_of(dir.path());
    assert!(e.contains("camera-intrinsics.txt") && e.contains("missing"), "{e}");
}

#[test]
fn malformed_matrices_are_named() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path(), 2);
    std::fs::write(dir.path().join("frame-000003.pose.txt"), "1 0 0 0\n0 1 0 0\n0 0 1\n").unwrap();
    let e = error_of(dir.path());
    assert!(e.contains("frame-000003.pose.txt") && e.contains("found 11 numbers"), "{e}");

    std::fs::write(dir.path().join("frame-000003.pose.txt"), "2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n").unwrap();
    let e = error_of(dir.path());
    assert!(e.contains("frame-000003.pose.txt") && e.contains("not a rotation"), "{e}");

    std::fs::write(dir.path().join("frame-000003.pose.txt"), "1 0 0 x\n0 1 0 0\n0 0 1 0\n0 0 0 1\n").unwrap();
    assert!(error_of(dir.path()).contains("`x` is not a number"));

    std::fs::write(dir.path().join(COLOR_INTRINSICS_FILE), "500 0 320\n0 500 240\n0 1 1\n").unwrap();
    assert!(error_of(dir.path()).contains("not a calibration matrix"));
}

#[test]
fn image_size_mismatch_and_garbage_are_named() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path(), 3);
    write_color_png(&dir.path().join("frame-000006.color.png"), &image::RgbImage::new(9, 6)).unwrap();
    let e = error_of(dir.path());
    assert!(e.contains("frame-000006.color.png") && e.contains("9x6") && e.contains("8x6"), "{e}");

    write_color_png(&dir.path().join("frame-000006.color.png"), &image::RgbImage::new(8, 6)).unwrap();
    std::fs::write(dir.path().join("frame-000003.depth.png"), b"not a png at all").unwrap();
    let e = error_of(dir.path());
    assert!(e.contains("frame-000003.depth.png"), "{e}");

    // An 8-bit depth image is refused when loaded, not silently misread.
    image::GrayImage::new(8, 6).save(dir.path().join("frame-000003.depth.png")).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    let e = ds.load_depth_m(&ds.frames()[1]).unwrap_err().to_string();
    assert!(e.contains("16-bit"), "{e}");
}

#[test]
fn empty_and_non_directories_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    assert!(error_of(dir.path()).contains("no frame-"));
    let file = dir.path().join("x.txt");
    std::fs::write(&file, "x").unwrap();
    assert!(error_of(&file).contains("not a directory"));
    assert!(error_of(&dir.path().join("nope")).contains("missing"));
}

#[test]
fn scaled_intrinsics_keep_pixel_centres() {
    let p = Pinhole { fx: 1000.0, fy: 1000.0, cx: 959.5, cy: 539.5 };
    let s = scale_pinhole(&p, 0.25, 0.25);
    assert_eq!((s.fx, s.cx, s.cy), (250.0, 239.5, 134.5));
}

#[test]
fn an_odd_first_frame_is_the_one_flagged() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path(), 4);
    write_color_png(&dir.path().join("frame-000000.color.png"), &image::RgbImage::new(12, 6)).unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!((ds.color_camera().width, ds.color_camera().height), (8, 6), "the size most frames have");
    let e = ds.validate().unwrap_err().to_string();
    assert!(e.contains("frame-000000.color.png") && e.contains("12x6"), "{e}");
}

#[test]
fn intrinsics_of_another_camera_and_absurd_distortion_are_refused() {
    // The kitchen's K (640x480) over 480x270 frames: principal point far off the centre.
    let dir = tempfile::tempdir().unwrap();
    write_intrinsics_txt(&dir.path().join(COLOR_INTRINSICS_FILE), &Pinhole { fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 }).unwrap();
    write_color_png(&dir.path().join("frame-000000.color.png"), &image::RgbImage::new(480, 270)).unwrap();
    let e = Dataset::open(dir.path()).unwrap_err().to_string();
    assert!(e.contains("camera-intrinsics.txt") && e.contains("480x270"), "{e}");

    for distortion in [[1e6, -1e6, 0.0, 0.0, 1e9], [100.0, 0.0, 0.0, 0.0, 0.0], [-4.0, 0.0, 0.0, 0.0, 0.0]] {
        let dir = tempfile::tempdir().unwrap();
        tiny(dir.path(), 1);
        DatasetToml { camera: CameraSection { distortion: Some(distortion) }, ..Default::default() }.write(dir.path()).unwrap();
        let e = Dataset::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("dataset.toml") && e.contains("distortion"), "{distortion:?}: {e}");
    }
    // A real wide-angle lens is fine.
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path(), 1);
    DatasetToml { camera: CameraSection { distortion: Some([-0.28, 0.07, 1e-4, -2e-4, 0.0]) }, ..Default::default() }.write(dir.path()).unwrap();
    Dataset::open(dir.path()).unwrap();
}

fn mkfifo(path: &Path) {
    let ok = std::process::Command::new("mkfifo").arg(path).status().map(|s| s.success()).unwrap_or(false);
    assert!(ok, "mkfifo {}", path.display());
}

/// Nothing may open a FIFO: an open for reading blocks until a writer comes, forever in a
/// replay. Runs the listing on a thread so a regression fails instead of hanging the suite.
fn open_within(dir: &Path) -> Result<Dataset, DatasetError> {
    let (tx, rx) = std::sync::mpsc::channel();
    let d = dir.to_path_buf();
    std::thread::spawn(move || {
        let _ = tx.send(Dataset::open(&d));
    });
    rx.recv_timeout(std::time::Duration::from_secs(30)).expect("Dataset::open blocked (opened a FIFO?)")
}

#[test]
fn fifos_named_like_frames_are_skipped_and_flagged_never_opened() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path(), 2); // frame-000000 and frame-000003
    mkfifo(&dir.path().join("frame-000001.color.png"));
    std::fs::remove_file(dir.path().join("frame-000003.pose.txt")).unwrap();
    mkfifo(&dir.path().join("frame-000003.pose.txt"));
    std::fs::create_dir(dir.path().join("frame-000009.color.jpg")).unwrap();
    let ds = open_within(dir.path()).unwrap();
    assert_eq!(ds.frames().iter().map(|f| f.name.as_str()).collect::<Vec<_>>(), ["frame-000000", "frame-000003"]);
    assert!(ds.frames()[1].pose_path.is_none(), "a FIFO pose is no pose");
    let flagged: Vec<(String, &str)> = ds.skipped().iter().map(|s| (s.path.file_name().unwrap().to_string_lossy().into_owned(), s.kind)).collect();
    assert_eq!(
        flagged,
        [("frame-000001.color.png".into(), "a FIFO"), ("frame-000003.pose.txt".into(), "a FIFO"), ("frame-000009.color.jpg".into(), "a directory")]
    );
    assert!(ds.skipped()[0].to_string().ends_with("frame-000001.color.png: is a FIFO, not a regular file; skipped"), "{}", ds.skipped()[0]);
    ds.validate().unwrap();
}

#[test]
fn a_fifo_or_folder_in_place_of_a_folder_level_file_is_named_for_what_it_is() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path(), 1);
    mkfifo(&dir.path().join(DATASET_TOML_FILE));
    let e = open_within(dir.path()).unwrap_err().to_string();
    assert!(e.ends_with("dataset.toml: is a FIFO, not a regular file"), "{e}");
    std::fs::remove_file(dir.path().join(DATASET_TOML_FILE)).unwrap();
    std::fs::remove_file(dir.path().join(COLOR_INTRINSICS_FILE)).unwrap();
    std::fs::create_dir(dir.path().join(COLOR_INTRINSICS_FILE)).unwrap();
    let e = open_within(dir.path()).unwrap_err().to_string();
    assert!(e.ends_with("camera-intrinsics.txt: is a directory, not a regular file"), "not `missing`: {e}");
}

/// Depth of the scene `z = z0 + slope * x` (colour camera coordinates) seen by a depth camera
/// `depth_k` at `colour_from_depth`, as that camera's z: a plane is what a registration must
/// move exactly, because its depth changes across the image.
fn plane_depth_image(depth_k: &Pinhole, w: u32, h: u32, colour_from_depth: &Pose, z0: f64, slope: f64) -> DepthImage {
    let mut metres = vec![0.0f32; (w * h) as usize];
    for v in 0..h {
        for u in 0..w {
            let ray_d = Vector3::new((u as f64 - depth_k.cx) / depth_k.fx, (v as f64 - depth_k.cy) / depth_k.fy, 1.0);
            // Ray in colour coordinates: o + s * dir; solve o.z + s dir.z = z0 + slope (o.x + s dir.x).
            let o = colour_from_depth.translation.vector;
            let dir = colour_from_depth.rotation * ray_d;
            let s = (z0 + slope * o.x - o.z) / (dir.z - slope * dir.x);
            metres[(v * w + u) as usize] = s as f32; // ray_d has z = 1, so s is the depth camera's z
        }
    }
    DepthImage { width: w, height: h, metres }
}

#[test]
fn registered_depth_is_the_colour_cameras_z_of_the_same_surface() {
    // kitchen50's cameras: colour 525, depth 585, a few centimetres apart.
    let colour = Camera::pinhole(160, 120, 131.25, 131.25, 79.5, 59.5);
    let depth_k = Pinhole { fx: 146.25, fy: 146.25, cx: 79.5, cy: 59.5 };
    let colour_from_depth = Isometry3::new(Vector3::new(-0.025, 0.004, 0.002), Vector3::new(0.0, 0.01, 0.0));
    let depth = plane_depth_image(&depth_k, 160, 120, &colour_from_depth, 1.5, 0.3);
    let reg = register_depth(&depth, &depth_k, &colour, &colour_from_depth);
    // Treating the cameras as co-located (only the intrinsics applied) reads the plane about
    // 2 px to the side.
    let colocated = register_depth(&depth, &depth_k, &colour, &Pose::identity());
    assert_eq!((reg.width, reg.height), (160, 120));
    let (mut n, mut worst, mut sum, mut sum_colocated) = (0, 0.0f64, 0.0, 0.0);
    // The depth camera sees a narrower field (585 > 525): check the colour pixels well inside it.
    for y in 15..105 {
        for x in 20..140 {
            let truth = 1.5 / (1.0 - 0.3 * (x as f64 - 79.5) / 131.25);
            let got = reg.at(x, y).unwrap_or_else(|| panic!("hole at ({x}, {y})")) as f64;
            worst = worst.max((got - truth).abs() / truth);
            sum += (got - truth).abs();
            sum_colocated += colocated.at(x, y).map_or(0.0, |d| (d as f64 - truth).abs());
            n += 1;
        }
    }
    let (mean, mean_colocated) = (sum / n as f64, sum_colocated / n as f64);
    // Refined along each colour ray: the plane's depth at the pixel centre, not at the splat's.
    assert!(worst < 1e-4, "worst relative error {worst} over {n} pixels");
    assert!(mean < 0.2 * mean_colocated, "mean error {mean} m registered, {mean_colocated} m co-located");
}

#[test]
fn registration_of_colocated_equal_cameras_is_the_identity() {
    let colour = Camera::pinhole(64, 48, 50.0, 50.0, 31.5, 23.5);
    let depth = plane_depth_image(&colour.pinhole, 64, 48, &Pose::identity(), 1.2, 0.4);
    let reg = register_depth(&depth, &colour.pinhole, &colour, &Pose::identity());
    for (a, b) in reg.metres.iter().zip(&depth.metres) {
        assert!((a - b).abs() <= 1e-6 * b, "{a} vs {b}");
    }
}

#[test]
fn registration_keeps_the_nearest_surface_and_leaves_edges_unfilled() {
    let colour = Camera::pinhole(40, 30, 40.0, 40.0, 19.5, 14.5);
    let k = colour.pinhole;
    // A box in front (1 m) over the left half, a wall behind (3 m); the depth camera 5 cm to the right.
    let colour_from_depth = Isometry3::translation(0.05, 0.0, 0.0);
    let metres = (0..30 * 40).map(|i| if i % 40 < 20 { 1.0 } else { 3.0 }).collect();
    let reg = register_depth(&DepthImage { width: 40, height: 30, metres }, &k, &colour, &colour_from_depth);
    for &d in reg.metres.iter().filter(|d| **d > 0.0) {
        assert!((d - 1.0).abs() < 1e-6 || (d - 3.0).abs() < 1e-6, "a depth between the surfaces: {d}");
    }
    // The box moves 0.05 * 40 / 1 = 2 px to the right in the colour image and hides the wall there.
    assert_eq!(reg.at(20, 15), Some(1.0));
    assert_eq!(reg.at(21, 15), Some(1.0));
    assert_eq!(reg.at(23, 15), Some(3.0));
}

#[test]
fn depth_camera_poses_are_moved_to_the_colour_camera() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path(), 2);
    std::fs::write(
        dir.path().join(DATASET_TOML_FILE),
        "[depth]\ncolour_from_depth = [[1, 0, 0, -0.025], [0, 1, 0, 0], [0, 0, 1, 0.01], [0, 0, 0, 1]]\n[poses]\ncamera = \"depth\"\n",
    )
    .unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert!(ds.depth_needs_registration());
    let f = &ds.frames()[1];
    let depth_pose = read_pose_txt(f.pose_path.as_ref().unwrap()).unwrap();
    let colour_pose = ds.load_pose(f).unwrap().unwrap();
    // The colour camera sits at T_depth_colour = (0.025, 0, -0.01) in the depth camera's frame.
    let expected = depth_pose * nalgebra::Point3::new(0.025, 0.0, -0.01);
    assert!((colour_pose.translation.vector - expected.coords).norm() < 1e-12);
    assert!(colour_pose.rotation.angle_to(&depth_pose.rotation) < 1e-12);
    let depth = ds.load_depth_in_colour(f).unwrap().unwrap();
    assert_eq!((depth.width, depth.height), (8, 6));

    // Colour poses (the default) are left alone, with or without the extrinsic.
    std::fs::write(dir.path().join(DATASET_TOML_FILE), "[depth]\ncolour_from_depth = [[1, 0, 0, -0.025], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n").unwrap();
    let ds = Dataset::open(dir.path()).unwrap();
    assert_eq!(ds.load_pose(f).unwrap().unwrap(), depth_pose);
}

#[test]
fn a_non_rigid_depth_extrinsic_is_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    tiny(dir.path(), 1);
    std::fs::write(dir.path().join(DATASET_TOML_FILE), "[depth]\ncolour_from_depth = [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n").unwrap();
    let e = error_of(dir.path());
    assert!(e.contains("dataset.toml") && e.contains("colour_from_depth") && e.contains("rotation"), "{e}");
    std::fs::write(dir.path().join(DATASET_TOML_FILE), "[poses]\ncamera = \"infrared\"\n").unwrap();
    let e = error_of(dir.path());
    assert!(e.contains("dataset.toml") && e.contains("infrared"), "{e}");
}
