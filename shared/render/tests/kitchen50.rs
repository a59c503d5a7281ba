//! Real data: Gaussians initialised from kitchen50 RGB-D keyframes (even frames), rendered at
//! held-out poses and compared with the measured depth and colour; the compact encoding's PSNR
//! cost; novel-view sampling with render-based rejection.

use std::path::PathBuf;

use plumb_dataset::{Dataset, scale_pinhole};
use plumb_gaussians::{
    Gaussians, InitOptions, NovelViewOptions, RgbdFrame, decode_compact, encode_compact, filter_samples, init_from_rgbd, sample_novel_poses,
};
use plumb_render::synthetic::random_cloud;
use plumb_render::{RenderCamera, RenderOptions, psnr, render_cpu, view_check};

fn kitchen() -> Dataset {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/kitchen50");
    Dataset::open(&root).unwrap_or_else(|e| panic!("kitchen50 test data: {e}"))
}

/// Gaussians from every 5th frame (0, 5, ..., 45).
fn init_map(ds: &Dataset) -> Gaussians {
    let depth_k = ds.depth_camera().map(|c| c.pinhole).unwrap_or(ds.color_camera().pinhole);
    let mut loaded = Vec::new();
    for f in ds.frames().iter().step_by(5) {
        let color = ds.load_color(f).unwrap();
        let depth = ds.load_depth_m(f).unwrap().expect("kitchen50 has depth");
        let pose = ds.load_pose(f).unwrap().expect("kitchen50 has poses");
        loaded.push((color, depth, pose));
    }
    let frames: Vec<RgbdFrame> = loaded
        .iter()
        .map(|(c, d, pose)| RgbdFrame {
            color: c.as_raw(),
            color_size: c.dimensions(),
            color_k: ds.color_camera().pinhole,
            depth: &d.metres,
            depth_size: (d.width, d.height),
            depth_k,
            pose: *pose,
        })
        .collect();
    let (g, stats) = init_from_rgbd(&frames, &InitOptions { voxel_size: 0.01, target_count: 200_000, pixel_stride: 2, ..Default::default() }).unwrap();
    eprintln!("init: {stats:?}");
    g
}

#[test]
fn init_render_compact_and_novel_views_on_kitchen50() {
    let ds = kitchen();
    let g = init_map(&ds);
    assert!(g.len() > 50_000 && g.len() <= 200_000, "{}", g.len());
    let opts = RenderOptions::default();

    // Held-out frames (odd numbers): rendered depth against measured depth, at half resolution
    // in the depth camera; colour against the photo in the colour camera.
    let depth_k = scale_pinhole(&ds.depth_camera().unwrap().pinhole, 0.5, 0.5);
    let color_k = scale_pinhole(&ds.color_camera().pinhole, 0.5, 0.5);
    for f in [&ds.frames()[13], &ds.frames()[27], &ds.frames()[41]] {
        let pose = ds.load_pose(f).unwrap().unwrap();
        let measured = ds.load_depth_m(f).unwrap().unwrap();
        let out = render_cpu(&g, &RenderCamera::new(320, 240, &depth_k, &pose).unwrap(), &opts);
        let mut rel: Vec<f32> = Vec::new();
        for y in 0..240u32 {
            for x in 0..320u32 {
                let i = (y * 320 + x) as usize;
                if let Some(m) = measured.at(2 * x, 2 * y)
                    && out.alpha[i] > 0.5
                {
                    rel.push((out.depth[i] - m).abs() / m);
                }
            }
        }
        let covered = rel.len() as f32 / (320.0 * 240.0);
        rel.sort_by(f32::total_cmp);
        let median = rel[rel.len() / 2];
        let photo = ds.load_color(f).unwrap();
        let render = render_cpu(&g, &RenderCamera::new(320, 240, &color_k, &pose).unwrap(), &opts);
        let mut real = plumb_render::RenderOutput::new(320, 240);
        for y in 0..240u32 {
            for x in 0..320u32 {
                let p = photo.get_pixel(2 * x, 2 * y).0;
                real.color[(y * 320 + x) as usize] = p.map(|v| v as f32 / 255.0);
            }
        }
        let p = psnr(&render, &real);
        eprintln!("{}: depth median rel err {median:.4}, compared {covered:.2} of pixels; colour PSNR vs photo {p:.1} dB", f.name);
        assert!(covered > 0.6, "{}: only {covered} of pixels compared", f.name);
        assert!(median < 0.03, "{}: median relative depth error {median}", f.name);
        assert!(p > 14.0, "{}: PSNR vs photo {p}", f.name);
    }

    // Compact encoding cost on the real map (SH degree 0) and on a degree-3 cloud.
    let cam = RenderCamera::new(320, 240, &color_k, &ds.load_pose(&ds.frames()[27]).unwrap().unwrap()).unwrap();
    let c = encode_compact(&g, 0);
    let back = decode_compact(&c).unwrap();
    let p_real = psnr(&render_cpu(&g, &cam, &opts), &render_cpu(&back, &cam, &opts));
    let cloud = random_cloud(20_000, 3, 2.0, (2.0, 6.0), (0.01, 0.08), 3);
    let cloud_cam = RenderCamera::new(320, 240, &color_k, &nalgebra::Isometry3::identity()).unwrap();
    let mut cloud_psnr = Vec::new();
    for d in [3u8, 1, 0] {
        let back = decode_compact(&encode_compact(&cloud, d)).unwrap().with_sh_degree(3).unwrap();
        cloud_psnr.push((d, psnr(&render_cpu(&cloud, &cloud_cam, &opts), &render_cpu(&back, &cloud_cam, &opts))));
    }
    eprintln!("compact: kitchen map {} B/Gaussian, PSNR {p_real:.1} dB vs f32; degree-3 cloud (SH kept, PSNR): {cloud_psnr:?}", c.byte_len() / g.len());
    assert!(p_real >= 40.0, "compact encoding costs too much: {p_real} dB");
    assert!(cloud_psnr[0].1 >= 40.0, "compact degree-3 encoding: {} dB", cloud_psnr[0].1);

    // Novel views around the map's keyframes, rejected by a small render.
    let keyframes: Vec<_> = ds.frames().iter().step_by(5).map(|f| ds.load_pose(f).unwrap().unwrap()).collect();
    let nv = NovelViewOptions { per_keyframe: 4, ..Default::default() };
    let samples = sample_novel_poses(&keyframes, &nv);
    let small_k = scale_pinhole(&ds.color_camera().pinhole, 0.125, 0.125);
    let (kept, report) = filter_samples(samples, |s| view_check(&render_cpu(&g, &RenderCamera::new(80, 60, &small_k, &s.pose).unwrap(), &opts)), &nv);
    eprintln!("novel views: {report:?}");
    assert_eq!(report.candidates, 40);
    assert_eq!(report.accepted + report.inside_geometry + report.low_coverage, 40);
    assert_eq!(kept.len(), report.accepted);
    // The keyframe poses themselves pass the checks (the map covers what they saw).
    for kf in &keyframes[..3] {
        let check = view_check(&render_cpu(&g, &RenderCamera::new(80, 60, &small_k, kf).unwrap(), &opts));
        assert!(check.alpha_coverage > 0.6 && check.near_depth > 0.3, "{check:?}");
    }
}
