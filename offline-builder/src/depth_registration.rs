//! Estimating where a dataset's depth camera sits relative to its colour camera
//! (`depth.colour_from_depth` of dataset.toml) from the frames themselves: 7-Scenes and
//! kitchen50 ship no extrinsic for their Kinect.
//!
//! The evidence is inside each frame, so pose errors do not enter: where the registered depth
//! jumps (an object's outline in front of the background), the colour image has an edge too.
//! A candidate extrinsic warps the depth image into the colour camera
//! ([`plumb_dataset::register_depth`]); its cost is the mean distance, in colour pixels, from the
//! foreground side of each depth jump to the nearest strong colour gradient (capped, so texture
//! and missing edges cannot dominate). A pattern search over the extrinsic's parameters finds
//! the lowest cost. A 2.5 cm offset moves a 1.5 m outline by 9 px at 525 px focal length, so the
//! cost is sharp where multi-frame evidence is not (between frames that look the same way the
//! offset cancels out).

use image::RgbImage;
use nalgebra::{Vector3, Vector6};
use plumb_dataset::{DepthImage, register_depth};
use plumb_geometry::{Camera, Pinhole, Pose};

/// One frame's evidence: its raw depth image and the distance of every colour pixel to the
/// nearest strong colour edge.
pub struct EdgeFrame {
    pub depth: DepthImage,
    /// Row-major, colour pixels, capped at [`RegistrationOptions::cap_px`].
    pub edge_distance: Vec<f32>,
}

/// Options of [`estimate`].
#[derive(Debug, Clone, Copy)]
pub struct RegistrationOptions {
    /// Share of a frame's pixels, the strongest gradients, that count as colour edges.
    pub edge_share: f32,
    /// Distances are capped here (pixels): a depth jump without a colour edge costs this much.
    pub cap_px: f32,
    /// Relative depth jump that makes a depth edge (0.1: 10 %).
    pub min_jump: f32,
    /// Fit the rotation too; otherwise only the offset, the rotation staying at the start's.
    pub fit_rotation: bool,
    /// Fewest depth-edge pixels, over all frames, for a cost that means something.
    pub min_edge_pixels: usize,
    /// Pattern search: first step (m, rad) and the step at which it stops.
    pub first_step_m: f64,
    pub first_step_rad: f64,
    pub last_step_m: f64,
    pub last_step_rad: f64,
}

impl Default for RegistrationOptions {
    fn default() -> Self {
        Self {
            edge_share: 0.1,
            cap_px: 8.0,
            min_jump: 0.1,
            fit_rotation: false,
            min_edge_pixels: 500,
            first_step_m: 0.02,
            first_step_rad: 0.01,
            last_step_m: 0.0005,
            last_step_rad: 0.0002,
        }
    }
}

/// The fitted extrinsic and its cost against the start's.
#[derive(Debug, Clone)]
pub struct Registration {
    /// `T_colour_depth`.
    pub colour_from_depth: Pose,
    /// Mean distance of depth edges to colour edges (px) at the start and at the fit.
    pub cost_start_px: f64,
    pub cost_fit_px: f64,
    /// Depth-edge pixels scored at the fit, over all frames.
    pub edge_pixels: usize,
    /// Cost evaluations the search made.
    pub evaluations: usize,
}

/// Why nothing was estimated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RegistrationError {
    #[error("only {found} depth-edge pixels in the frames (at least {needed}): the depth images show no object outlines")]
    TooFewEdges { found: usize, needed: usize },
}

/// Distance (px, capped at `cap`) of each pixel to the nearest of the `share` strongest colour
/// gradients (Sobel on grey); a two-pass 3-4 chamfer transform, within 8 % of Euclidean.
pub fn colour_edge_distance(rgb: &RgbImage, share: f32, cap: f32) -> Vec<f32> {
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let grey: Vec<f32> = rgb.pixels().map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32).collect();
    let mut magnitude = vec![0.0f32; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let g = |dx: isize, dy: isize| grey[(y as isize + dy) as usize * w + (x as isize + dx) as usize];
            let gx = g(1, -1) + 2.0 * g(1, 0) + g(1, 1) - g(-1, -1) - 2.0 * g(-1, 0) - g(-1, 1);
            let gy = g(-1, 1) + 2.0 * g(0, 1) + g(1, 1) - g(-1, -1) - 2.0 * g(0, -1) - g(1, -1);
            magnitude[y * w + x] = (gx * gx + gy * gy).sqrt();
        }
    }
    let thin = non_maximum_suppressed(&magnitude, &grey, w, h);
    let mut sorted = magnitude.clone();
    let k = ((1.0 - share.clamp(0.0, 1.0)) * (sorted.len() - 1) as f32) as usize;
    let threshold = *sorted.select_nth_unstable_by(k, f32::total_cmp).1;
    let far = 3.0 * cap;
    let mut d: Vec<f32> = magnitude.iter().zip(&thin).map(|(&m, &keep)| if keep && m > threshold && m > 0.0 { 0.0 } else { far }).collect();
    // Chamfer weights 1 (axial) and 4/3 (diagonal), forward then backward.
    for y in 0..h {
        for x in 0..w {
            let mut v = d[y * w + x];
            if x > 0 {
                v = v.min(d[y * w + x - 1] + 1.0);
            }
            if y > 0 {
                v = v.min(d[(y - 1) * w + x] + 1.0);
                if x > 0 {
                    v = v.min(d[(y - 1) * w + x - 1] + 4.0 / 3.0);
                }
                if x + 1 < w {
                    v = v.min(d[(y - 1) * w + x + 1] + 4.0 / 3.0);
                }
            }
            d[y * w + x] = v;
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let mut v = d[y * w + x];
            if x + 1 < w {
                v = v.min(d[y * w + x + 1] + 1.0);
            }
            if y + 1 < h {
                v = v.min(d[(y + 1) * w + x] + 1.0);
                if x + 1 < w {
                    v = v.min(d[(y + 1) * w + x + 1] + 4.0 / 3.0);
                }
                if x > 0 {
                    v = v.min(d[(y + 1) * w + x - 1] + 4.0 / 3.0);
                }
            }
            d[y * w + x] = v;
        }
    }
    d.iter().map(|v| v.min(cap)).collect()
}

/// Pixels whose gradient magnitude is a maximum across the edge (along the gradient direction,
/// quantised to 4 directions): a step in intensity gives a one-pixel line, not the two-pixel
/// band a Sobel response has, so an outline can be placed to within a pixel.
fn non_maximum_suppressed(magnitude: &[f32], grey: &[f32], w: usize, h: usize) -> Vec<bool> {
    let mut keep = vec![false; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let i = y * w + x;
            let m = magnitude[i];
            if m <= 0.0 {
                continue;
            }
            let (gx, gy) = (grey[i + 1] - grey[i - 1], grey[i + w] - grey[i - w]);
            let (a, b) = if gx.abs() > 2.0 * gy.abs() {
                (i - 1, i + 1)
            } else if gy.abs() > 2.0 * gx.abs() {
                (i - w, i + w)
            } else if (gx > 0.0) == (gy > 0.0) {
                (i - w - 1, i + w + 1)
            } else {
                (i - w + 1, i + w - 1)
            };
            // Ties go to the first pixel of a plateau, so an edge stays one pixel wide.
            keep[i] = m > magnitude[a] && m >= magnitude[b];
        }
    }
    keep
}

/// Sum of capped edge distances over the foreground side of every depth jump of one registered
/// depth image, and the number of such pixels.
fn frame_cost(reg: &DepthImage, edge_distance: &[f32], min_jump: f32) -> (f64, usize) {
    let (w, h) = (reg.width as usize, reg.height as usize);
    let (mut sum, mut n) = (0.0f64, 0usize);
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let i = y * w + x;
            let z = reg.metres[i];
            if z <= 0.0 {
                continue;
            }
            // Foreground side: a valid neighbour lies much farther away.
            let behind = [i - 1, i + 1, i - w, i + w].iter().any(|&j| reg.metres[j] > z * (1.0 + min_jump));
            if behind {
                sum += edge_distance[i] as f64;
                n += 1;
            }
        }
    }
    (sum, n)
}

/// Mean edge distance (px) of all frames under `colour_from_depth`, and the edge pixels counted.
pub fn alignment_cost(frames: &[EdgeFrame], depth_k: &Pinhole, colour: &Camera, colour_from_depth: &Pose, opts: &RegistrationOptions) -> (f64, usize) {
    let (sum, n) = frames
        .iter()
        .map(|f| frame_cost(&register_depth(&f.depth, depth_k, colour, colour_from_depth), &f.edge_distance, opts.min_jump))
        .fold((0.0, 0), |(s, n), (a, b)| (s + a, n + b));
    (if n == 0 { f64::INFINITY } else { sum / n as f64 }, n)
}

/// `base` moved by `(tx, ty, tz, rx, ry, rz)` (metres; rotation vector, radians) on the colour side.
fn perturbed(base: &Pose, d: &Vector6<f64>) -> Pose {
    Pose::new(Vector3::new(d[0], d[1], d[2]), Vector3::new(d[3], d[4], d[5])) * base
}

/// Fits `T_colour_depth` from `start` by a pattern search: each parameter in turn is moved one
/// step either way and kept where the cost falls; when no move helps, the steps halve, until
/// they reach the last step.
pub fn estimate(frames: &[EdgeFrame], depth_k: &Pinhole, colour: &Camera, start: &Pose, opts: &RegistrationOptions) -> Result<Registration, RegistrationError> {
    let cost = |t: &Pose| alignment_cost(frames, depth_k, colour, t, opts);
    let (cost_start_px, n) = cost(start);
    if n < opts.min_edge_pixels {
        return Err(RegistrationError::TooFewEdges { found: n, needed: opts.min_edge_pixels });
    }
    let params = if opts.fit_rotation { 6 } else { 3 };
    let (mut current, mut best, mut evaluations) = (*start, cost_start_px, 1usize);
    let (mut step_m, mut step_rad) = (opts.first_step_m, opts.first_step_rad);
    while step_m >= opts.last_step_m || (opts.fit_rotation && step_rad >= opts.last_step_rad) {
        let mut moved = false;
        for k in 0..params {
            let step = if k < 3 { step_m } else { step_rad };
            for sign in [1.0, -1.0] {
                let mut d = Vector6::zeros();
                d[k] = sign * step;
                let candidate = perturbed(&current, &d);
                let (c, n) = cost(&candidate);
                evaluations += 1;
                if n >= opts.min_edge_pixels && c < best {
                    (current, best, moved) = (candidate, c, true);
                    break;
                }
            }
        }
        if !moved {
            step_m *= 0.5;
            step_rad *= 0.5;
        }
    }
    let (cost_fit_px, edge_pixels) = cost(&current);
    Ok(Registration { colour_from_depth: current, cost_start_px, cost_fit_px, edge_pixels, evaluations: evaluations + 1 })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bright box (1 m away, the left half of the view) in front of a dark wall (2.5 m), seen
    /// by a colour camera and by a depth camera at `colour_from_depth`.
    fn scene(colour: &Camera, depth_k: &Pinhole, colour_from_depth: &Pose) -> EdgeFrame {
        let (w, h) = (colour.width, colour.height);
        // The box's edge is the plane x = 0 (colour camera coordinates), z < 1.5 side.
        let in_box = |p: &Vector3<f64>| p.x < 0.0 && p.y > -0.3 && p.y < 0.3;
        let rgb = RgbImage::from_fn(w, h, |x, y| {
            let ray = colour.unproject(&nalgebra::Vector2::new(x as f64, y as f64)).unwrap();
            if in_box(&(ray * 1.0)) { image::Rgb([220, 200, 180]) } else { image::Rgb([40, 50, 60]) }
        });
        let depth_from_colour = colour_from_depth.inverse();
        let mut metres = vec![0.0f32; (w * h) as usize];
        for v in 0..h {
            for u in 0..w {
                let ray = Vector3::new((u as f64 - depth_k.cx) / depth_k.fx, (v as f64 - depth_k.cy) / depth_k.fy, 1.0);
                // The ray in colour coordinates; the box face is z = 1, the wall z = 2.5.
                let (o, dir) = (colour_from_depth.translation.vector, colour_from_depth.rotation * ray);
                let hit = |z: f64| o + dir * ((z - o.z) / dir.z);
                let p = if in_box(&hit(1.0)) { hit(1.0) } else { hit(2.5) };
                metres[(v * w + u) as usize] = (depth_from_colour * nalgebra::Point3::from(p)).z as f32;
            }
        }
        EdgeFrame { depth: DepthImage { width: w, height: h, metres }, edge_distance: colour_edge_distance(&rgb, 0.05, 8.0) }
    }

    #[test]
    fn edge_distance_is_zero_on_edges_and_grows_away_from_them() {
        let rgb = RgbImage::from_fn(40, 20, |x, _| if x < 20 { image::Rgb([0, 0, 0]) } else { image::Rgb([255, 255, 255]) });
        let d = colour_edge_distance(&rgb, 0.1, 8.0);
        assert_eq!(d[10 * 40 + 19], 0.0);
        assert_eq!(d[10 * 40 + 14], 5.0);
        assert_eq!(d[10 * 40 + 2], 8.0, "capped");
    }

    #[test]
    fn recovers_a_kinect_like_offset_from_one_frame() {
        let colour = Camera::pinhole(320, 240, 262.5, 262.5, 159.5, 119.5);
        let depth_k = Pinhole { fx: 292.5, fy: 292.5, cx: 159.5, cy: 119.5 };
        let truth = Pose::translation(-0.025, 0.0, 0.002);
        let frames = [scene(&colour, &depth_k, &truth)];
        let opts = RegistrationOptions { min_edge_pixels: 200, ..Default::default() };
        let fit = estimate(&frames, &depth_k, &colour, &Pose::identity(), &opts).unwrap();
        let t = fit.colour_from_depth.translation.vector;
        // The outline is at 1 m: 1 px of it is 3.8 mm of offset.
        assert!((t.x - truth.translation.x).abs() < 0.004, "{fit:?}");
        // Co-located cameras put the box's side outline about 6.5 px off its colour edge (its top
        // and bottom outlines run along the offset and stay on theirs).
        assert!(fit.cost_start_px > 1.5 && fit.cost_fit_px < 0.5 * fit.cost_start_px, "{fit:?}");
    }

    #[test]
    fn frames_without_outlines_are_refused() {
        let colour = Camera::pinhole(40, 30, 40.0, 40.0, 19.5, 14.5);
        let flat = EdgeFrame { depth: DepthImage { width: 40, height: 30, metres: vec![2.0; 1200] }, edge_distance: vec![0.0; 1200] };
        let e = estimate(&[flat], &colour.pinhole, &colour, &Pose::identity(), &RegistrationOptions::default()).unwrap_err();
        assert_eq!(e, RegistrationError::TooFewEdges { found: 0, needed: 500 });
    }
}
