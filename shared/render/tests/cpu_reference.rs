//! The CPU rasteriser against closed-form expectations.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use plumb_gaussians::{Gaussian, Gaussians, logit, sh::rgb_to_dc};
use plumb_geometry::Pinhole;
use plumb_render::{RenderCamera, RenderOptions, render_cpu, view_check};

fn cam(w: u32, h: u32, pose: Isometry3<f64>) -> RenderCamera {
    RenderCamera::new(w, h, &Pinhole { fx: 100.0, fy: 100.0, cx: (w as f64 - 1.0) / 2.0, cy: (h as f64 - 1.0) / 2.0 }, &pose).unwrap()
}

fn blob(g: &mut Gaussians, p: [f32; 3], sigma: f32, opacity: f32, rgb: [f32; 3]) {
    g.push(Gaussian { position: p, rotation: [1.0, 0.0, 0.0, 0.0], log_scale: [sigma.ln(); 3], opacity_logit: logit(opacity) }, &[rgb_to_dc(rgb)]);
}

#[test]
fn single_gaussian_matches_closed_form() {
    let mut g = Gaussians::new(0).unwrap();
    blob(&mut g, [0.0, 0.0, 2.0], 0.05, 0.8, [1.0, 0.5, 0.25]);
    let c = cam(65, 49, Isometry3::identity());
    let out = render_cpu(&g, &c, &RenderOptions { low_pass: 0.0, ..Default::default() });
    // Centre pixel (32, 24): alpha = opacity, colour = rgb * opacity, depth = 2.
    let o = 24 * 65 + 32;
    assert!((out.alpha[o] - 0.8).abs() < 1e-4, "{}", out.alpha[o]);
    assert!((out.color[o][1] - 0.4).abs() < 1e-4);
    assert!((out.depth[o] - 2.0).abs() < 1e-5);
    // Screen sigma = f * s / z = 2.5 px: one sigma to the right, alpha falls by exp(-0.5).
    let r = 24 * 65 + 32 + 2;
    let expect = 0.8 * (-0.5f32 * (2.0 / 2.5f32).powi(2)).exp();
    assert!((out.alpha[r] - expect).abs() < 1e-3, "{} vs {expect}", out.alpha[r]);
    // Far corner untouched.
    assert_eq!(out.alpha[0], 0.0);
}

#[test]
fn low_pass_and_mip_compensation() {
    let mut g = Gaussians::new(0).unwrap();
    blob(&mut g, [0.0, 0.0, 20.0], 0.06, 0.9, [1.0; 3]); // screen sigma 0.3 px
    let c = cam(33, 33, Isometry3::identity());
    let plain = render_cpu(&g, &c, &RenderOptions::default());
    let mip = render_cpu(&g, &c, &RenderOptions { mip_compensation: true, ..Default::default() });
    let o = 16 * 33 + 16;
    // The low-pass widens it at full peak opacity; compensation scales the opacity by
    // sqrt(det(S) / det(S + 0.3 I)) = 0.09 / 0.39.
    assert!((plain.alpha[o] - 0.9).abs() < 1e-4);
    assert!((mip.alpha[o] - 0.9 * 0.09 / 0.39).abs() < 1e-3, "{}", mip.alpha[o]);
}

#[test]
fn front_surface_hides_back_and_depth_is_expected() {
    let mut g = Gaussians::new(0).unwrap();
    // An opaque red wall of discs at z = 1 over a green one at z = 3.
    for (z, rgb) in [(3.0f32, [0.0, 1.0, 0.0]), (1.0, [1.0, 0.0, 0.0])] {
        for i in -20..=20 {
            for j in -20..=20 {
                g.push(
                    Gaussian {
                        position: [i as f32 * 0.05 * z, j as f32 * 0.05 * z, z],
                        rotation: [1.0, 0.0, 0.0, 0.0],
                        log_scale: [(0.05 * z).ln(), (0.05 * z).ln(), (0.001f32).ln()],
                        opacity_logit: logit(0.99),
                    },
                    &[rgb_to_dc(rgb)],
                );
            }
        }
    }
    let c = cam(64, 48, Isometry3::identity());
    let out = render_cpu(&g, &c, &RenderOptions::default());
    let o = 24 * 64 + 32;
    assert!(out.alpha[o] > 0.999);
    assert!(out.color[o][0] > 0.99 && out.color[o][1] < 0.01, "{:?}", out.color[o]);
    assert!((out.depth[o] - 1.0).abs() < 0.01, "{}", out.depth[o]);
    let check = view_check(&out);
    assert!(check.alpha_coverage > 0.99);
    assert!((check.near_depth - 1.0).abs() < 0.01);
}

#[test]
fn behind_camera_is_culled_and_pose_moves_image() {
    let mut g = Gaussians::new(0).unwrap();
    blob(&mut g, [0.0, 0.0, -2.0], 0.2, 0.9, [1.0; 3]);
    let c = cam(32, 32, Isometry3::identity());
    let out = render_cpu(&g, &c, &RenderOptions::default());
    assert!(out.alpha.iter().all(|a| *a == 0.0));
    // Turn around (yaw 180 degrees): now it is in view, centred.
    let back = Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI));
    let out = render_cpu(&g, &cam(33, 33, back), &RenderOptions::default());
    let o = 16 * 33 + 16;
    assert!((out.alpha[o] - 0.9).abs() < 1e-3 && (out.depth[o] - 2.0).abs() < 1e-3);
}
