//! Experiment: render the bundle's Gaussians at given poses and compare with a query image.
//! Usage: render_compare BUNDLE QUERY.png OUTDIR POSEFILE...  (POSEFILE: 4x4 pose.txt, camera-to-world)
use plumb_bundle::Bundle;
use plumb_bundle::format::SectionKind;
use plumb_gaussians::{CompactGaussians, decode_compact};

fn grey(c: [f32; 3]) -> f32 {
    0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let bundle = Bundle::open(&a[1]).unwrap();
    let sec = bundle.section(SectionKind::Gaussians).unwrap();
    let g = decode_compact(&CompactGaussians::from_bytes(sec.bytes()).unwrap()).unwrap();
    let cam0 = bundle.cameras().unwrap()[0].to_camera();
    let sw: u32 = std::env::var("W").ok().and_then(|v| v.parse().ok()).unwrap_or(cam0.width);
    let sh = (cam0.height as f64 * sw as f64 / cam0.width as f64).round() as u32;
    let cam = cam0.resized(sw, sh);
    let q = image::imageops::resize(&image::open(&a[2]).unwrap().to_rgb8(), sw, sh, image::imageops::FilterType::Triangle);
    println!("gaussians {}", g.len());
    let out = std::path::Path::new(&a[3]);
    std::fs::create_dir_all(out).unwrap();
    for p in &a[4..] {
        let pose = plumb_dataset::read_pose_txt(std::path::Path::new(p)).unwrap();
        let rc = plumb_render::RenderCamera::from_camera(&cam, &pose).unwrap();
        let t = std::time::Instant::now();
        let r = plumb_render::render_cpu(&g, &rc, &Default::default());
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let (w, h) = (r.width, r.height);
        let mut img = image::RgbImage::new(w, h);
        let (mut qs, mut rs) = (Vec::new(), Vec::new());
        for y in 0..h {
            for x in 0..w {
                let c = r.color[(y * w + x) as usize];
                let px = image::Rgb([0, 1, 2].map(|i| (c[i].clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0) as u8));
                img.put_pixel(x, y, px);
                let qp = q.get_pixel(x, y).0;
                qs.push(grey([qp[0] as f32 / 255.0, qp[1] as f32 / 255.0, qp[2] as f32 / 255.0]));
                rs.push(grey([px.0[0] as f32 / 255.0, px.0[1] as f32 / 255.0, px.0[2] as f32 / 255.0]));
            }
        }
        let ncc = |a: &[f32], b: &[f32]| {
            let n = a.len() as f32;
            let (ma, mb) = (a.iter().sum::<f32>() / n, b.iter().sum::<f32>() / n);
            let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
            for (x, y) in a.iter().zip(b) {
                ab += (x - ma) * (y - mb);
                aa += (x - ma) * (x - ma);
                bb += (y - mb) * (y - mb);
            }
            ab / (aa * bb).sqrt().max(1e-9)
        };
        // Per 8x8 block NCC of 4x-downsampled images, and the global NCC.
        let cov = r.alpha.iter().filter(|&&a| a > 0.5).count() as f64 / r.alpha.len() as f64;
        let name = std::path::Path::new(p).file_name().unwrap().to_string_lossy().to_string();
        img.save(out.join(format!("{name}.png"))).unwrap();
        let l1: f32 = qs.iter().zip(&rs).map(|(a, b)| (a - b).abs()).sum::<f32>() / qs.len() as f32;
        let mut mc = Vec::new();
        for ch in 0..3 {
            let (mut qa, mut ra) = (Vec::new(), Vec::new());
            for i in 0..r.alpha.len() {
                if r.alpha[i] > 0.5 {
                    let (x, y) = (i as u32 % w, i as u32 / w);
                    qa.push(q.get_pixel(x, y).0[ch] as f32 / 255.0);
                    ra.push(img.get_pixel(x, y).0[ch] as f32 / 255.0);
                }
            }
            mc.push(ncc(&qa, &ra));
        }
        println!("  masked rgb ncc {:.3} {:.3} {:.3} mean {:.3}", mc[0], mc[1], mc[2], (mc[0] + mc[1] + mc[2]) / 3.0);
        println!("{name}: ncc {:.3} l1 {:.3} alpha>0.5 {:.2} render {:.0} ms", ncc(&qs, &rs), l1, cov, ms);
    }
}
