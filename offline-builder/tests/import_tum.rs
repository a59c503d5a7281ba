//! `plumb-build import --from tum` on a tiny TUM RGB-D sequence written here: association by
//! timestamp, poses, intrinsics, depth scale and timestamps survive; malformed input names the line.

use std::path::Path;
use std::process::Command;

use plumb_dataset::Dataset;
use plumb_geometry::pose::pose_from_tum;

const STAMPS: [f64; 4] = [1305031102.175304, 1305031102.211214, 1305031102.243211, 1305031102.275326];
const POSES: [[f64; 7]; 4] =
    [[0.1, -0.2, 0.3, 0.0, 0.0, 0.0, 1.0], [0.4, 0.5, -0.6, 0.1, -0.2, 0.3, 0.9], [-0.7, 0.8, 0.9, -0.5, 0.5, 0.5, 0.5], [0.2, 0.2, 0.2, 0.3, 0.1, -0.4, 0.8]];

fn write_sequence(dir: &Path) {
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    let mut rgb = String::from("# color images\n# file: 'rgbd_dataset_test.bag'\n# timestamp filename\n");
    let mut depth = String::from("# depth maps\n# timestamp filename\n");
    let mut gt = String::from("# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n");
    for (i, t) in STAMPS.iter().enumerate() {
        let name = format!("{t:.6}.png");
        image::RgbImage::from_pixel(64, 48, image::Rgb([i as u8 * 40, 20, 30])).save(dir.join("rgb").join(&name)).unwrap();
        rgb.push_str(&format!("{t:.6} rgb/{name}\n"));
        // The last colour frame has no depth within 0.02 s.
        if i < 3 {
            let td = t + 0.007;
            let dname = format!("{td:.6}.png");
            image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(64, 48, image::Luma([5000 * (i as u16 + 1)])).save(dir.join("depth").join(&dname)).unwrap();
            depth.push_str(&format!("{td:.6} depth/{dname}\n"));
        }
        // Ground truth at 100 Hz around each frame, the frame's own pose nearest.
        for (dt, p) in [(-0.01, [9.0, 9.0, 9.0, 0.0, 0.0, 0.0, 1.0]), (0.001, POSES[i]), (0.012, [8.0, 8.0, 8.0, 0.0, 0.0, 0.0, 1.0])] {
            let v: Vec<String> = p.iter().map(|x| format!("{x}")).collect();
            gt.push_str(&format!("{:.4} {}\n", t + dt, v.join(" ")));
        }
    }
    std::fs::write(dir.join("rgb.txt"), rgb).unwrap();
    std::fs::write(dir.join("depth.txt"), depth).unwrap();
    std::fs::write(dir.join("groundtruth.txt"), gt).unwrap();
}

fn import(args: &[&str], src: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_plumb-build")).args(["import", "--quiet"]).args(args).arg(src).arg("--out").arg(out).output().unwrap()
}

#[test]
fn tum_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let (src, out) = (dir.path().join("tum"), dir.path().join("out"));
    write_sequence(&src);
    let o = import(&["--from", "tum", "--intrinsics", "51.73,51.65,31.86,25.53,0.02,-0.01,0.001,-0.0005,0.003"], &src, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("imported 3 frames"), "{}", String::from_utf8_lossy(&o.stdout));

    let ds = Dataset::open(&out).unwrap();
    ds.validate().unwrap();
    assert_eq!(ds.frames().len(), 3);
    assert!(ds.has_poses() && ds.has_depth());
    let k = ds.color_camera();
    assert_eq!((k.width, k.height), (64, 48));
    assert_eq!((k.pinhole.fx, k.pinhole.fy, k.pinhole.cx, k.pinhole.cy), (51.73, 51.65, 31.86, 25.53));
    let d = k.distortion.unwrap();
    assert_eq!([d.k1, d.k2, d.p1, d.p2, d.k3], [0.02, -0.01, 0.001, -0.0005, 0.003]);
    assert_eq!(ds.meta().depth.units_per_metre, 5000.0);
    for (i, f) in ds.frames().iter().enumerate() {
        assert_eq!(f.timestamp_s, Some(STAMPS[i]), "{}", f.name);
        let got = ds.load_pose(f).unwrap().unwrap().to_homogeneous();
        let want = pose_from_tum(&POSES[i]).unwrap().to_homogeneous();
        assert!((got - want).abs().max() < 1e-9, "{}: {got} vs {want}", f.name);
        let depth = ds.load_depth_m(f).unwrap().unwrap();
        assert!((depth.at(0, 0).unwrap() - (i + 1) as f32).abs() < 1e-6);
        assert_eq!(ds.load_color(f).unwrap().get_pixel(0, 0).0, [i as u8 * 40, 20, 30]);
    }

    // An existing non-empty --out is refused without --force, replaced with it.
    let o = import(&["--from", "tum", "--intrinsics", "51.73,51.65,31.86,25.53"], &src, &out);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"), "{}", String::from_utf8_lossy(&o.stderr));
    let o = import(&["--from", "tum", "--force", "--intrinsics", "51.73,51.65,31.86,25.53"], &src, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(Dataset::open(&out).unwrap().color_camera().distortion.is_none());
}

#[test]
fn tum_malformed_ground_truth_names_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let (src, out) = (dir.path().join("tum"), dir.path().join("out"));
    write_sequence(&src);
    let text = std::fs::read_to_string(src.join("groundtruth.txt")).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines[4] = "1305031102.2 1 2 3 0 0 zero 1";
    std::fs::write(src.join("groundtruth.txt"), lines.join("\n")).unwrap();
    let o = import(&["--from", "tum", "--intrinsics", "51.73,51.65,31.86,25.53"], &src, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("groundtruth.txt:5: pose value `zero`"), "{stderr}");
    assert!(!out.exists());

    // A listed image that is not there: the list's line.
    write_sequence(&src);
    std::fs::remove_file(src.join(format!("rgb/{:.6}.png", STAMPS[1]))).unwrap();
    let o = import(&["--from", "tum", "--intrinsics", "51.73,51.65,31.86,25.53"], &src, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("rgb.txt:5: ") && stderr.contains("is missing"), "{stderr}");

    // 8-bit depth is not plumb's depth.
    write_sequence(&src);
    let d = src.join(format!("depth/{:.6}.png", STAMPS[0] + 0.007));
    image::GrayImage::from_pixel(64, 48, image::Luma([9])).save(&d).unwrap();
    let o = import(&["--from", "tum", "--intrinsics", "51.73,51.65,31.86,25.53"], &src, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("depth must be a 16-bit single-channel PNG"), "{stderr}");
    assert!(!out.exists());

    // No intrinsics at all: the error says how to give them.
    let o = import(&["--from", "tum"], &src, &out);
    assert!(String::from_utf8_lossy(&o.stderr).contains("--intrinsics"), "{}", String::from_utf8_lossy(&o.stderr));
}
