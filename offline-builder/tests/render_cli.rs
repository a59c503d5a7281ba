//! `plumb-build render` writes name.color.png and name.depth.png (uint16 mm) per pose, on the
//! CPU and on wgpu (`--gpu`; lavapipe in CI), with the same pixels.

use std::process::Command;

use plumb_gaussians::{Gaussian, Gaussians, logit, sh::rgb_to_dc, write_ply};

/// A red wall of discs 2 m in front of the origin, facing -z.
fn wall() -> Gaussians {
    let mut g = Gaussians::new(0).unwrap();
    for i in -30..=30 {
        for j in -30..=30 {
            g.push(
                Gaussian {
                    position: [i as f32 * 0.05, j as f32 * 0.05, 2.0],
                    rotation: [1.0, 0.0, 0.0, 0.0],
                    log_scale: [(0.04f32).ln(), (0.04f32).ln(), (0.004f32).ln()],
                    opacity_logit: logit(0.95),
                },
                &[rgb_to_dc([0.9, 0.1, 0.1])],
            );
        }
    }
    g
}

fn setup(dir: &std::path::Path, poses: &str) {
    write_ply(&wall(), &dir.join("wall.ply")).unwrap();
    std::fs::write(dir.join("poses.txt"), poses).unwrap();
    std::fs::write(dir.join("k.txt"), "60 0 39.5\n0 60 29.5\n0 0 1\n").unwrap();
}

fn render(dir: &std::path::Path, out: &str, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_plumb-build"))
        .arg("render")
        .args(["--gaussians", dir.join("wall.ply").to_str().unwrap(), "--poses", dir.join("poses.txt").to_str().unwrap()])
        .args(["--intrinsics", dir.join("k.txt").to_str().unwrap(), "--width", "80", "--height", "60", "--out", dir.join(out).to_str().unwrap()])
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn render_writes_colour_and_depth_per_pose() {
    let dir = tempfile::tempdir().unwrap();
    // Second pose: 0.5 m closer, turned away by 180 degrees about y (sees nothing).
    setup(dir.path(), "# name tx ty tz qx qy qz qw\nfront 0 0 0 0 0 0 1\n\naway 0 0 0.5 0 1 0 0\n");
    let out = render(dir.path(), "cpu", &["--cpu"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let color = image::open(dir.path().join("cpu/front.color.png")).unwrap().into_rgb8();
    assert_eq!(color.dimensions(), (80, 60));
    let c = color.get_pixel(40, 30).0;
    assert!(c[0] > 200 && c[1] < 40, "{c:?}");
    let image::DynamicImage::ImageLuma16(depth) = image::open(dir.path().join("cpu/front.depth.png")).unwrap() else { panic!("depth is not 16-bit") };
    assert!((depth.get_pixel(40, 30).0[0] as i32 - 2000).abs() <= 5, "{:?}", depth.get_pixel(40, 30));
    let image::DynamicImage::ImageLuma16(away) = image::open(dir.path().join("cpu/away.depth.png")).unwrap() else { panic!("depth is not 16-bit") };
    assert!(away.pixels().all(|p| p.0[0] == 0));

    // The wgpu path (lavapipe in CI) gives the same images.
    let out = render(dir.path(), "auto", &["--gpu"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for name in ["front.color.png", "front.depth.png"] {
        let a = image::open(dir.path().join("cpu").join(name)).unwrap().into_bytes();
        let b = image::open(dir.path().join("auto").join(name)).unwrap().into_bytes();
        let max_diff = a.iter().zip(&b).map(|(x, y)| (*x as i32 - *y as i32).abs()).max().unwrap();
        assert!(max_diff <= 1, "{name}: max byte difference {max_diff}");
    }
}

#[test]
fn bad_pose_file_is_one_line_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    setup(dir.path(), "front 0 0 0 0 0 0 1\nbroken 0 0 zero 0 0 0 1\n");
    let out = render(dir.path(), "o", &["--cpu"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("poses.txt:2") && stderr.contains("not a number"), "{stderr}");
}

/// D17: the wgpu probe (Vulkan loader) prints no "XDG_RUNTIME_DIR is invalid", with or
/// without a runtime dir set; the render itself still works.
#[test]
fn no_runtime_dir_complaints_on_stderr() {
    let dir = tempfile::tempdir().unwrap();
    setup(dir.path(), "front 0 0 0 0 0 0 1\n");
    for xdg in [None, Some("/nonexistent-runtime-dir")] {
        let mut c = Command::new(env!("CARGO_BIN_EXE_plumb-build"));
        c.arg("render").args(["--gaussians", dir.path().join("wall.ply").to_str().unwrap(), "--poses", dir.path().join("poses.txt").to_str().unwrap()]).args([
            "--intrinsics",
            dir.path().join("k.txt").to_str().unwrap(),
            "--width",
            "80",
            "--height",
            "60",
            "--out",
            dir.path().join("o").to_str().unwrap(),
        ]);
        match xdg {
            Some(v) => c.env("XDG_RUNTIME_DIR", v),
            None => c.env_remove("XDG_RUNTIME_DIR"),
        };
        let o = c.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{err}");
        assert!(!err.contains("XDG_RUNTIME_DIR"), "{err}");
    }
}

/// D17: a cause is said once ("dir: Is a directory (os error 21)", not twice).
#[test]
fn errors_say_each_cause_once() {
    let dir = tempfile::tempdir().unwrap();
    setup(dir.path(), "front 0 0 0 0 0 0 1\n");
    let o = Command::new(env!("CARGO_BIN_EXE_plumb-build"))
        .arg("render")
        .args(["--gaussians", dir.path().to_str().unwrap(), "--poses", dir.path().join("poses.txt").to_str().unwrap()])
        .args(["--intrinsics", dir.path().join("k.txt").to_str().unwrap(), "--width", "80", "--height", "60", "--out", dir.path().join("o").to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.matches("os error 21").count(), 1, "{err}");
    assert_eq!(err.matches(dir.path().to_str().unwrap()).count(), 1, "{err}");
}
