//! The wgpu rasteriser against the CPU reference: RGB PSNR >= 40 dB and depth relative error
//! <= 1 % where alpha > 0.5, on several scenes and cameras.
//!
//! No adapter is a failure (CI installs lavapipe through `make test`); set
//! PLUMB_SKIP_GPU_TESTS=1 to skip explicitly on a machine without Vulkan.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use plumb_gaussians::{Gaussian, Gaussians, logit, sh::rgb_to_dc};
use plumb_geometry::Pinhole;
use plumb_render::synthetic::random_cloud;
use plumb_render::{GpuRenderer, RenderCamera, RenderOptions, RenderOutput, psnr, render_cpu};

fn gpu() -> Option<GpuRenderer> {
    match GpuRenderer::new() {
        Ok(r) => {
            eprintln!("wgpu adapter: {}", r.adapter_name());
            Some(r)
        }
        Err(e) if std::env::var("PLUMB_SKIP_GPU_TESTS").is_ok_and(|v| v == "1") => {
            eprintln!("SKIPPED (PLUMB_SKIP_GPU_TESTS=1): {e}");
            None
        }
        Err(e) => panic!("{e} (set PLUMB_SKIP_GPU_TESTS=1 to skip GPU tests explicitly)"),
    }
}

fn camera(w: u32, h: u32, f: f64, pose: Isometry3<f64>) -> RenderCamera {
    RenderCamera::new(w, h, &Pinhole { fx: f, fy: f * 1.02, cx: w as f64 * 0.48, cy: h as f64 * 0.53 }, &pose).unwrap()
}

fn look(from: [f64; 3], yaw: f64, pitch: f64) -> Isometry3<f64> {
    let r = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw) * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch);
    Isometry3::from_parts(Translation3::new(from[0], from[1], from[2]), r)
}

fn compare(name: &str, cpu: &RenderOutput, gpu: &RenderOutput) {
    let p = psnr(cpu, gpu);
    let (mut n, mut worst, mut bad) = (0usize, 0.0f32, 0usize);
    for i in 0..cpu.depth.len() {
        if cpu.alpha[i] > 0.5 && gpu.alpha[i] > 0.5 {
            n += 1;
            let rel = (cpu.depth[i] - gpu.depth[i]).abs() / cpu.depth[i].max(1e-6);
            worst = worst.max(rel);
            if rel > 0.01 {
                bad += 1;
            }
        }
    }
    let covered = cpu.alpha.iter().filter(|a| **a > 0.5).count();
    eprintln!("{name}: PSNR {p:.1} dB, depth worst rel {worst:.2e} over {n} px ({covered} covered)");
    assert!(p >= 40.0, "{name}: PSNR {p:.2} dB < 40");
    assert_eq!(bad, 0, "{name}: {bad} of {n} pixels with depth error > 1 % (worst {worst})");
    assert!(n > 0, "{name}: nothing covered, the scene tests nothing");
}

#[test]
fn gpu_matches_cpu_on_scenes_and_cameras() {
    let Some(r) = gpu() else { return };
    let opts = RenderOptions::default();
    // A dense cloud with SH degree 3, seen from several poses, one of them inside the cloud.
    let cloud = random_cloud(20_000, 7, 2.0, (-1.0, 6.0), (0.005, 0.08), 3);
    let scene = r.upload(&cloud).unwrap();
    let cams = [
        camera(160, 120, 150.0, look([0.0, 0.0, -3.0], 0.0, 0.0)),
        camera(200, 100, 120.0, look([1.0, -0.5, -2.0], -0.3, 0.1)),
        camera(97, 83, 90.0, look([0.2, 0.1, 1.0], 2.0, -0.2)), // inside: Gaussians behind and straddling near
        camera(128, 128, 300.0, look([0.0, 0.0, -6.0], 0.05, 0.0)),
    ];
    let gpu_out = r.render_batch(&scene, &cams, &opts).unwrap();
    for (i, c) in cams.iter().enumerate() {
        compare(&format!("cloud view {i}"), &render_cpu(&cloud, c, &opts), &gpu_out[i]);
    }
    // Mip compensation and a lower SH degree on the same scene.
    let mip = RenderOptions { mip_compensation: true, ..opts };
    let low = cloud.with_sh_degree(1).unwrap();
    let low_scene = r.upload(&low).unwrap();
    compare("mip", &render_cpu(&cloud, &cams[0], &mip), &r.render(&scene, &cams[0], &mip).unwrap());
    compare("sh1", &render_cpu(&low, &cams[1], &opts), &r.render(&low_scene, &cams[1], &opts).unwrap());
}

#[test]
fn gpu_matches_cpu_at_the_near_plane() {
    let Some(r) = gpu() else { return };
    let opts = RenderOptions::default();
    let mut g = Gaussians::new(0).unwrap();
    // A back wall, large Gaussians straddling the near plane (centre just beyond it, extent
    // reaching behind the camera), and some fully behind the camera.
    for i in -15..=15 {
        for j in -15..=15 {
            g.push(
                Gaussian {
                    position: [i as f32 * 0.2, j as f32 * 0.2, 4.0],
                    rotation: [1.0, 0.0, 0.0, 0.0],
                    log_scale: [(0.15f32).ln(), (0.15f32).ln(), (0.01f32).ln()],
                    opacity_logit: logit(0.9),
                },
                &[rgb_to_dc([0.2 + 0.02 * (i + 15) as f32, 0.5, 0.8 - 0.02 * (j + 15) as f32])],
            );
        }
    }
    for (k, z) in [0.06f32, 0.08, 0.12, 0.3, -0.05, -1.0].iter().enumerate() {
        g.push(
            Gaussian {
                position: [0.02 * k as f32 - 0.05, 0.01, *z],
                rotation: [0.9, 0.1, 0.3, 0.2],
                log_scale: [(0.1f32).ln(), (0.02f32).ln(), (0.2f32).ln()],
                opacity_logit: logit(0.3),
            },
            &[rgb_to_dc([0.9, 0.1 * k as f32, 0.3])],
        );
    }
    g.validate().unwrap();
    let scene = r.upload(&g).unwrap();
    for (i, c) in [camera(120, 90, 100.0, Isometry3::identity()), camera(120, 90, 100.0, look([0.0, 0.0, 0.02], 0.1, 0.05))].iter().enumerate() {
        compare(&format!("near plane {i}"), &render_cpu(&g, c, &opts), &r.render(&scene, c, &opts).unwrap());
    }
}

#[test]
fn gpu_handles_empty_and_fully_culled_scenes() {
    let Some(r) = gpu() else { return };
    let opts = RenderOptions::default();
    let c = camera(40, 30, 50.0, Isometry3::identity());
    let empty = r.upload(&Gaussians::new(0).unwrap()).unwrap();
    assert!(r.render(&empty, &c, &opts).unwrap().alpha.iter().all(|a| *a == 0.0));
    let behind = random_cloud(500, 1, 1.0, (-5.0, -1.0), (0.01, 0.1), 0);
    let scene = r.upload(&behind).unwrap();
    let out = r.render(&scene, &c, &opts).unwrap();
    assert!(out.alpha.iter().all(|a| *a == 0.0));
    assert_eq!(out, render_cpu(&behind, &c, &opts));
}
