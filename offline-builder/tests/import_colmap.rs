//! `plumb-build import --from colmap` on tiny COLMAP models written here, text and binary:
//! world-to-camera poses inverted, camera models mapped, half-pixel shift; malformed input and
//! unsupported models named.

use std::path::Path;
use std::process::Command;

use plumb_dataset::Dataset;
use plumb_geometry::pose::pose_from_tum;

/// Camera-to-world poses (TUM order) of the three images.
const POSES: [[f64; 7]; 3] = [[0.1, -0.2, 0.3, 0.0, 0.0, 0.0, 1.0], [0.4, 0.5, -0.6, 0.1, -0.2, 0.3, 0.9], [-0.7, 0.8, 0.9, -0.5, 0.5, 0.5, 0.5]];
/// OPENCV: fx fy cx cy k1 k2 p1 p2.
const OPENCV: [f64; 8] = [12.5, 13.0, 6.0, 4.0, 0.01, -0.002, 0.0005, -0.0001];

/// (image id, qw qx qy qz, tx ty tz, name) of each image, world-to-camera.
fn images() -> Vec<(u32, [f64; 7], String)> {
    // Written in another order than their names, to check the name order.
    [2usize, 0, 1]
        .iter()
        .map(|&i| {
            let t_cw = pose_from_tum(&POSES[i]).unwrap().inverse();
            let (q, t) = (t_cw.rotation.quaternion(), t_cw.translation.vector);
            (i as u32 + 10, [q.w, q.i, q.j, q.k, t.x, t.y, t.z], format!("img_{i}.jpg"))
        })
        .collect()
}

fn write_images(dir: &Path) {
    std::fs::create_dir_all(dir.join("images")).unwrap();
    std::fs::create_dir_all(dir.join("sparse/0")).unwrap();
    for i in 0..3 {
        image::RgbImage::from_pixel(12, 8, image::Rgb([i as u8 * 60, 100, 100])).save(dir.join(format!("images/img_{i}.jpg"))).unwrap();
    }
}

fn write_text_model(dir: &Path, camera_line: &str) {
    write_images(dir);
    std::fs::write(
        dir.join("sparse/0/cameras.txt"),
        format!("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n# Number of cameras: 1\n{camera_line}\n"),
    )
    .unwrap();
    let mut s = String::from(
        "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n",
    );
    for (k, (id, v, name)) in images().iter().enumerate() {
        let v: Vec<String> = v.iter().map(|x| format!("{x}")).collect();
        s.push_str(&format!("{id} {} 1 {name}\n", v.join(" ")));
        // One image with 2D points, the others with an empty points line.
        s.push_str(if k == 0 { "1.5 2.5 -1 3.5 4.5 7\n" } else { "\n" });
    }
    std::fs::write(dir.join("sparse/0/images.txt"), s).unwrap();
    std::fs::write(dir.join("sparse/0/points3D.txt"), "# 3D point list\n7 0.1 0.2 0.3 10 20 30 0.5 12 0\n").unwrap();
}

fn write_binary_model(dir: &Path) {
    write_images(dir);
    let mut c = Vec::new();
    c.extend(1u64.to_le_bytes());
    c.extend(1i32.to_le_bytes());
    c.extend(4i32.to_le_bytes()); // OPENCV
    c.extend(12u64.to_le_bytes());
    c.extend(8u64.to_le_bytes());
    OPENCV.iter().for_each(|v| c.extend(v.to_le_bytes()));
    std::fs::write(dir.join("sparse/0/cameras.bin"), c).unwrap();
    let mut b = Vec::new();
    b.extend(3u64.to_le_bytes());
    for (k, (id, v, name)) in images().iter().enumerate() {
        b.extend((*id as i32).to_le_bytes());
        v.iter().for_each(|x| b.extend(x.to_le_bytes()));
        b.extend(1i32.to_le_bytes());
        b.extend(name.as_bytes());
        b.push(0);
        let points = if k == 0 { 2u64 } else { 0 };
        b.extend(points.to_le_bytes());
        for p in 0..points {
            b.extend(1.5f64.to_le_bytes());
            b.extend(2.5f64.to_le_bytes());
            b.extend((p as i64 - 1).to_le_bytes());
        }
    }
    std::fs::write(dir.join("sparse/0/images.bin"), b).unwrap();
}

fn import(src: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_plumb-build")).args(["import", "--quiet", "--from", "colmap"]).arg(src).arg("--out").arg(out).output().unwrap()
}

fn check(out: &Path) {
    let ds = Dataset::open(out).unwrap();
    ds.validate().unwrap();
    assert_eq!(ds.frames().len(), 3);
    assert!(ds.has_poses() && !ds.frames().iter().any(|f| f.depth_path.is_some()));
    let k = ds.color_camera();
    assert_eq!((k.width, k.height), (12, 8));
    assert_eq!((k.pinhole.fx, k.pinhole.fy, k.pinhole.cx, k.pinhole.cy), (12.5, 13.0, 5.5, 3.5));
    let d = k.distortion.unwrap();
    assert_eq!([d.k1, d.k2, d.p1, d.p2, d.k3], [0.01, -0.002, 0.0005, -0.0001, 0.0]);
    for (i, f) in ds.frames().iter().enumerate() {
        let got = ds.load_pose(f).unwrap().unwrap().to_homogeneous();
        let want = pose_from_tum(&POSES[i]).unwrap().to_homogeneous();
        assert!((got - want).abs().max() < 1e-9, "{}: {got} vs {want}", f.name);
        // Frames in image-name order: img_0, img_1, img_2 (JPEG: colours approximately).
        let px = ds.load_color(f).unwrap().get_pixel(5, 4).0;
        assert!((px[0] as i32 - i as i32 * 60).abs() <= 3, "{}: {px:?}", f.name);
    }
}

#[test]
fn colmap_text_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let (src, out) = (dir.path().join("colmap"), dir.path().join("out"));
    let params: Vec<String> = OPENCV.iter().map(|v| format!("{v}")).collect();
    write_text_model(&src, &format!("1 OPENCV 12 8 {}", params.join(" ")));
    let o = import(&src, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    check(&out);
}

#[test]
fn colmap_binary_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let (src, out) = (dir.path().join("colmap"), dir.path().join("out"));
    write_binary_model(&src);
    let o = import(&src, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    check(&out);

    // A truncated images.bin names the file and the byte.
    let path = src.join("sparse/0/images.bin");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
    let o = import(&src, &dir.path().join("out2"));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("images.bin: byte ") && stderr.contains("file ends inside"), "{stderr}");
}

#[test]
fn colmap_malformed_and_unsupported_name_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let (src, out) = (dir.path().join("colmap"), dir.path().join("out"));
    write_text_model(&src, "1 PINHOLE 12 8 12.5 13 6 4");
    let path = src.join("sparse/0/images.txt");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    // Line 6 is the second image's line (three comments, first image, its points).
    let bad = lines[5].replacen(' ', " x", 2);
    lines[5] = &bad;
    std::fs::write(&path, lines.join("\n")).unwrap();
    let o = import(&src, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("images.txt:6: pose value `x"), "{stderr}");
    assert!(!out.exists());

    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("colmap");
    write_text_model(&src, "1 OPENCV_FISHEYE 12 8 12.5 13 6 4 0.1 0.01 0 0");
    let o = import(&src, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("cameras.txt:4: camera model OPENCV_FISHEYE is not supported"), "{stderr}");

    // A camera of another size than the images.
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("colmap");
    write_text_model(&src, "1 PINHOLE 24 16 12.5 13 12 8");
    let o = import(&src, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("cameras.txt:4: camera is 24x16 but ") && stderr.contains("img_0.jpg is 12x8"), "{stderr}");
}
