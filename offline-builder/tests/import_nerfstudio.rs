//! `plumb-build import --from nerfstudio` on a tiny transforms.json capture written here:
//! OpenGL to OpenCV axes, intrinsics (half-pixel shift), distortion and depth survive;
//! malformed input names the line.

use std::path::Path;
use std::process::Command;

use nalgebra::{Matrix4, Vector4};
use plumb_dataset::Dataset;
use plumb_geometry::pose::pose_from_tum;

const POSES: [[f64; 7]; 3] = [[0.1, -0.2, 0.3, 0.0, 0.0, 0.0, 1.0], [0.4, 0.5, -0.6, 0.1, -0.2, 0.3, 0.9], [-0.7, 0.8, 0.9, -0.5, 0.5, 0.5, 0.5]];

/// OpenCV camera-to-world of frame i.
fn opencv_pose(i: usize) -> Matrix4<f64> {
    pose_from_tum(&POSES[i]).unwrap().to_homogeneous()
}

fn write_capture(dir: &Path) {
    std::fs::create_dir_all(dir.join("images")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    let mut frames = Vec::new();
    for i in 0..3 {
        // RGBA, as nerfstudio captures often are: the PNG is copied, plumb reads it as RGB.
        image::RgbaImage::from_pixel(10, 8, image::Rgba([i as u8 * 50, 1, 2, 255])).save(dir.join(format!("images/frame_{:05}.png", i + 1))).unwrap();
        image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(5, 4, image::Luma([1000 * (i as u16 + 1)]))
            .save(dir.join(format!("depth/frame_{:05}.png", i + 1)))
            .unwrap();
        let gl = opencv_pose(i) * Matrix4::from_diagonal(&Vector4::new(1.0, -1.0, -1.0, 1.0));
        let rows: Vec<Vec<f64>> = (0..4).map(|r| (0..4).map(|c| gl[(r, c)]).collect()).collect();
        frames.push(serde_json::json!({
            "file_path": format!("images/frame_{:05}.png", i + 1),
            "depth_file_path": format!("depth/frame_{:05}.png", i + 1),
            "transform_matrix": rows,
            "colmap_im_id": i + 1,
        }));
    }
    let t = serde_json::json!({
        "camera_model": "OPENCV",
        "fl_x": 12.5, "fl_y": 13.0, "cx": 5.0, "cy": 4.0, "w": 10, "h": 8,
        "k1": 0.01, "k2": -0.002, "p1": 0.0005, "p2": -0.0001,
        "frames": frames,
        "applied_transform": [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]],
    });
    std::fs::write(dir.join("transforms.json"), serde_json::to_string_pretty(&t).unwrap()).unwrap();
}

fn import(src: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_plumb-build")).args(["import", "--quiet", "--from", "nerfstudio"]).arg(src).arg("--out").arg(out).output().unwrap()
}

#[test]
fn nerfstudio_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let (src, out) = (dir.path().join("ns"), dir.path().join("out"));
    write_capture(&src);
    let o = import(&src, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ds = Dataset::open(&out).unwrap();
    ds.validate().unwrap();
    assert_eq!(ds.frames().len(), 3);
    let k = ds.color_camera();
    assert_eq!((k.width, k.height), (10, 8));
    assert_eq!((k.pinhole.fx, k.pinhole.fy, k.pinhole.cx, k.pinhole.cy), (12.5, 13.0, 4.5, 3.5));
    let d = k.distortion.unwrap();
    assert_eq!([d.k1, d.k2, d.p1, d.p2, d.k3], [0.01, -0.002, 0.0005, -0.0001, 0.0]);
    // Depth at half resolution: the depth camera is the colour camera scaled.
    let dk = ds.depth_camera().unwrap();
    assert_eq!((dk.width, dk.height, dk.pinhole.fx, dk.pinhole.cx), (5, 4, 6.25, 2.0));
    for (i, f) in ds.frames().iter().enumerate() {
        let got = ds.load_pose(f).unwrap().unwrap().to_homogeneous();
        assert!((got - opencv_pose(i)).abs().max() < 1e-9, "{}: {got} vs {}", f.name, opencv_pose(i));
        assert!((ds.load_depth_m(f).unwrap().unwrap().at(1, 1).unwrap() - (i + 1) as f32).abs() < 1e-6);
        assert_eq!(ds.load_color(f).unwrap().get_pixel(0, 0).0, [i as u8 * 50, 1, 2]);
    }
}

#[test]
fn nerfstudio_malformed_names_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let (src, out) = (dir.path().join("ns"), dir.path().join("out"));
    write_capture(&src);
    let path = src.join("transforms.json");
    let text = std::fs::read_to_string(&path).unwrap();
    // A non-rigid matrix in the second frame: the error names that frame's line.
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["frames"][1]["transform_matrix"][0][0] = serde_json::json!(3.0);
    let bad = serde_json::to_string_pretty(&v).unwrap();
    let line = bad.lines().position(|l| l.contains("images/frame_00002.png")).unwrap() + 1;
    std::fs::write(&path, &bad).unwrap();
    let o = import(&src, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(&format!("transforms.json:{line}: frames[1]")), "{stderr}");

    // Broken JSON: serde_json's line.
    let mut lines: Vec<&str> = text.lines().collect();
    let i = lines.iter().position(|l| l.contains("\"fl_x\"")).unwrap();
    lines[i] = "  \"fl_x\": twelve,";
    std::fs::write(&path, lines.join("\n")).unwrap();
    let o = import(&src, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(&format!("transforms.json:{}: ", i + 1)), "{stderr}");
    assert!(!out.exists());
}

#[test]
fn nerfstudio_blender_style_camera_angle_and_paths_without_extension() {
    let dir = tempfile::tempdir().unwrap();
    let (src, out) = (dir.path().join("lego"), dir.path().join("out"));
    std::fs::create_dir_all(src.join("train")).unwrap();
    image::RgbaImage::from_pixel(20, 10, image::Rgba([9, 8, 7, 255])).save(src.join("train/r_0.png")).unwrap();
    let gl = opencv_pose(1) * Matrix4::from_diagonal(&Vector4::new(1.0, -1.0, -1.0, 1.0));
    let rows: Vec<Vec<f64>> = (0..4).map(|r| (0..4).map(|c| gl[(r, c)]).collect()).collect();
    let angle = 2.0 * (0.5f64).atan(); // f = 0.5 * 20 / tan(angle / 2) = 20
    let t = serde_json::json!({"camera_angle_x": angle, "frames": [{"file_path": "./train/r_0", "rotation": 0.0, "transform_matrix": rows}]});
    std::fs::write(src.join("transforms_train.json"), serde_json::to_string_pretty(&t).unwrap()).unwrap();
    let o = import(&src.join("transforms_train.json"), &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ds = Dataset::open(&out).unwrap();
    let k = ds.color_camera().pinhole;
    assert!((k.fx - 20.0).abs() < 1e-9 && (k.fy - 20.0).abs() < 1e-9, "{k:?}");
    assert_eq!((k.cx, k.cy), (9.5, 4.5));
    let got = ds.load_pose(&ds.frames()[0]).unwrap().unwrap().to_homogeneous();
    assert!((got - opencv_pose(1)).abs().max() < 1e-9);

    // A frame naming a missing image: the error names its line.
    let text = std::fs::read_to_string(src.join("transforms_train.json")).unwrap().replace("r_0", "r_1");
    std::fs::write(src.join("transforms_train.json"), &text).unwrap();
    let line = text.lines().position(|l| l.contains("r_1")).unwrap() + 1;
    let o = import(&src.join("transforms_train.json"), &dir.path().join("out2"));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(&format!("transforms_train.json:{line}: frames[0]: image ")) && stderr.contains("is missing"), "{stderr}");
}
