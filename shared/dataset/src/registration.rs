//! Depth in the colour camera: the one place where a depth image from a separate depth camera
//! (its own intrinsics, a small offset) is moved onto the colour image's pixels, so every
//! consumer (initialisation, training, keypoint lifting, SCR targets) reads depth per colour pixel.

use nalgebra::Vector3;
use plumb_geometry::{Camera, Pinhole, Pose};

use crate::DepthImage;

/// Neighbours that fill a one-pixel hole must agree within this fraction of their depth, so a
/// hole on a depth edge stays a hole instead of getting a depth between the two surfaces.
const HOLE_FILL_AGREEMENT: f32 = 0.02;

/// Forward-warps `depth` (pixels of a pinhole depth camera `depth_k`) into the pixels of
/// `colour`: each valid depth pixel is back-projected, moved by `colour_from_depth`
/// (`x_colour = T x_depth`), projected with the colour camera (its distortion included) and
/// kept where it is the nearest surface at that colour pixel (a z-buffer). The value stored is
/// the colour camera's z. Colour pixels that no depth pixel reaches stay 0 (invalid), except
/// one-pixel holes between agreeing neighbours, which get their mean (a sparser depth camera
/// leaves those on smooth surfaces). On smooth surfaces each depth is then refined to the
/// colour pixel's own ray (see [`refine_along_colour_rays`]); at identity and equal
/// intrinsics the result is the input.
pub fn register_depth(depth: &DepthImage, depth_k: &Pinhole, colour: &Camera, colour_from_depth: &Pose) -> DepthImage {
    let (w, h) = (colour.width as usize, colour.height as usize);
    let mut z = vec![f32::INFINITY; w * h];
    for v in 0..depth.height {
        for u in 0..depth.width {
            let Some(d) = depth.at(u, v) else { continue };
            let d = d as f64;
            let p_depth = Vector3::new((u as f64 - depth_k.cx) / depth_k.fx * d, (v as f64 - depth_k.cy) / depth_k.fy * d, d);
            let p = colour_from_depth * nalgebra::Point3::from(p_depth);
            let Some(px) = colour.project(&p.coords) else { continue };
            let (x, y) = (px.x.round(), px.y.round());
            if !(x >= 0.0 && y >= 0.0 && x < w as f64 && y < h as f64) {
                continue;
            }
            let i = y as usize * w + x as usize;
            z[i] = z[i].min(p.z as f32);
        }
    }
    let mut metres: Vec<f32> = z.iter().map(|&d| if d.is_finite() { d } else { 0.0 }).collect();
    fill_single_pixel_holes(&mut metres, w, h);
    refine_along_colour_rays(&mut metres, depth, depth_k, colour, colour_from_depth);
    DepthImage { width: colour.width, height: colour.height, metres }
}

/// Relative change up to which the ray refinement may move a splatted depth: beyond it the
/// refinement found another surface (an occlusion edge), and the z-buffer's answer stays.
const REFINE_AGREEMENT: f64 = 0.03;

/// Splatting puts each depth sample on the nearest colour pixel, up to half a pixel from where it
/// projects. On smooth surfaces the depth at the pixel centre itself is found along its colour
/// ray: guess z, look up the depth image (bilinear, only between agreeing neighbours) where the
/// ray point at z projects, take the depth camera's z that gives, twice more. A lookup that
/// blends surfaces or wanders past [`REFINE_AGREEMENT`] keeps the splatted value.
fn refine_along_colour_rays(metres: &mut [f32], depth: &DepthImage, depth_k: &Pinhole, colour: &Camera, colour_from_depth: &Pose) {
    let depth_from_colour = colour_from_depth.inverse();
    let (rot, t) = (depth_from_colour.rotation, depth_from_colour.translation.vector);
    let w = colour.width as usize;
    for (i, m) in metres.iter_mut().enumerate() {
        if *m <= 0.0 {
            continue;
        }
        let Some(ray) = colour.unproject(&nalgebra::Vector2::new((i % w) as f64, (i / w) as f64)) else { continue };
        let r = rot * ray;
        let z0 = *m as f64;
        let mut z = z0;
        for _ in 0..3 {
            let p = r * z + t;
            let Some(d) = bilinear_agreeing(depth, depth_k.fx * p.x / p.z + depth_k.cx, depth_k.fy * p.y / p.z + depth_k.cy) else { break };
            // The ray point's z in the depth camera, (R r z + t).z, must equal the measured depth.
            z = (d - t.z) / r.z;
        }
        if (z - z0).abs() <= REFINE_AGREEMENT * z0 && z > 0.0 {
            *m = z as f32;
        }
    }
}

/// Bilinear depth at a sub-pixel position; `None` unless all four neighbours are valid and
/// within [`HOLE_FILL_AGREEMENT`] of each other (a lookup never blends two surfaces).
fn bilinear_agreeing(d: &DepthImage, x: f64, y: f64) -> Option<f64> {
    if !(x >= 0.0 && y >= 0.0) {
        return None;
    }
    let (x0, y0) = (x.floor() as u32, y.floor() as u32);
    let (tx, ty) = (x - x0 as f64, y - y0 as f64);
    let q = [d.at(x0, y0)?, d.at(x0 + 1, y0)?, d.at(x0, y0 + 1)?, d.at(x0 + 1, y0 + 1)?].map(f64::from);
    let (lo, hi) = q.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    if hi - lo > HOLE_FILL_AGREEMENT as f64 * lo {
        return None;
    }
    Some((q[0] * (1.0 - tx) + q[1] * tx) * (1.0 - ty) + (q[2] * (1.0 - tx) + q[3] * tx) * ty)
}

/// A hole whose left and right (or upper and lower) neighbours are valid and agree gets their mean.
fn fill_single_pixel_holes(m: &mut [f32], w: usize, h: usize) {
    let src = m.to_vec();
    let agree = |a: f32, b: f32| a > 0.0 && b > 0.0 && (a - b).abs() <= HOLE_FILL_AGREEMENT * a.min(b);
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let i = y * w + x;
            if src[i] > 0.0 {
                continue;
            }
            let (l, r, u, d) = (src[i - 1], src[i + 1], src[i - w], src[i + w]);
            if agree(l, r) {
                m[i] = 0.5 * (l + r);
            } else if agree(u, d) {
                m[i] = 0.5 * (u + d);
            }
        }
    }
}
