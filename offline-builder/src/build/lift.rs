//! Keypoints to 3D points. Renders: the rendered depth. Keyframes: the sensor depth where it is
//! valid and agrees with the depth rendered at the keyframe pose, else the rendered depth.
//! A keypoint whose depth is missing, out of range or on an occlusion edge is dropped.

use plumb_bundle::KeypointRecord;
use plumb_dataset::DepthImage;
use plumb_geometry::{Pinhole, Pose};
use plumb_render::RenderOutput;
use serde::{Deserialize, Serialize};

use super::config::LiftOptions;

/// Sensor depth of a keyframe and the intrinsics of its camera, co-located with the colour
/// camera: the builder passes depth registered to colour (`Dataset::load_depth_in_colour`), so
/// `k` is the colour camera's and a colour pixel maps to a depth pixel by the ratio of the
/// intrinsics (the identity at equal resolution).
pub struct SensorDepth<'a> {
    pub depth: &'a DepthImage,
    pub k: Pinhole,
}

/// What lifting did with one view's keypoints.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LiftStats {
    pub detected: u64,
    pub from_sensor: u64,
    pub from_render: u64,
    /// Sensor depth was valid but disagreed with the rendered depth (counted, then rendered depth used or dropped).
    pub sensor_disagrees: u64,
    /// No trustworthy depth at all: dropped.
    pub dropped_no_depth: u64,
    /// Depth on an occlusion edge: dropped.
    pub dropped_edge: u64,
}

impl LiftStats {
    pub fn add(&mut self, o: &LiftStats) {
        self.detected += o.detected;
        self.from_sensor += o.from_sensor;
        self.from_render += o.from_render;
        self.sensor_disagrees += o.sensor_disagrees;
        self.dropped_no_depth += o.dropped_no_depth;
        self.dropped_edge += o.dropped_edge;
    }
    pub fn kept(&self) -> u64 {
        self.from_sensor + self.from_render
    }
}

pub(super) enum Depth {
    Ok(f32),
    Edge,
    Missing,
}

/// Depth at the pixel nearest (x, y) of a `w` x `h` grid; `at` gives a pixel's depth or None.
pub(super) fn depth_at(x: f32, y: f32, w: u32, h: u32, opts: &LiftOptions, at: impl Fn(u32, u32) -> Option<f32>) -> Depth {
    let (px, py) = (x.round(), y.round());
    if !(px >= 0.0 && py >= 0.0 && px < w as f32 && py < h as f32) {
        return Depth::Missing;
    }
    let (px, py) = (px as u32, py as u32);
    let Some(d) = at(px, py).filter(|d| *d >= opts.min_depth_m && *d <= opts.max_depth_m) else { return Depth::Missing };
    let (mut lo, mut hi) = (d, d);
    for dy in -1i32..=1 {
        for dx in -1i32..=1 {
            let (nx, ny) = (px as i32 + dx, py as i32 + dy);
            if nx < 0 || ny < 0 || nx >= w as i32 || ny >= h as i32 {
                continue;
            }
            match at(nx as u32, ny as u32) {
                Some(v) => {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
                None => return Depth::Edge,
            }
        }
    }
    if hi - lo > opts.max_edge_ratio * d {
        return Depth::Edge;
    }
    if !opts.interpolate {
        return Depth::Ok(d);
    }
    // The 2x2 cell around (x, y) lies inside the 3x3 block just checked (all valid, no edge);
    // inverse depth is affine in the pixel coordinates on a plane, so it is what interpolates.
    let (x0, y0) = (x.floor(), y.floor());
    let (tx, ty) = (x - x0, y - y0);
    let (x0, y0) = (x0 as i64, y0 as i64);
    if x0 < 0 || y0 < 0 || x0 + 1 >= w as i64 || y0 + 1 >= h as i64 {
        return Depth::Ok(d);
    }
    let inv = |u: i64, v: i64| at(u as u32, v as u32).map_or(1.0 / d, |z| 1.0 / z);
    let top = inv(x0, y0) * (1.0 - tx) + inv(x0 + 1, y0) * tx;
    let bottom = inv(x0, y0 + 1) * (1.0 - tx) + inv(x0 + 1, y0 + 1) * tx;
    Depth::Ok(1.0 / (top * (1.0 - ty) + bottom * ty))
}

/// Lifts keypoints `(x, y)` with `scores` of a view with pinhole `k` at `pose` (camera-to-world).
/// Returns the kept keypoints' records and their indices into the input.
pub fn lift(
    keypoints: &[[f32; 2]],
    scores: &[f32],
    k: &Pinhole,
    pose: &Pose,
    rendered: &RenderOutput,
    sensor: Option<&SensorDepth>,
    opts: &LiftOptions,
) -> (Vec<KeypointRecord>, Vec<usize>, LiftStats) {
    let mut stats = LiftStats { detected: keypoints.len() as u64, ..Default::default() };
    let mut records = Vec::with_capacity(keypoints.len());
    let mut kept = Vec::with_capacity(keypoints.len());
    let render_at = |x: u32, y: u32| {
        let i = (y * rendered.width + x) as usize;
        (rendered.alpha[i] >= opts.min_alpha && rendered.depth[i] > 0.0).then_some(rendered.depth[i])
    };
    for (i, (&[x, y], &score)) in keypoints.iter().zip(scores).enumerate() {
        let r = depth_at(x, y, rendered.width, rendered.height, opts, render_at);
        let mut chosen = None;
        if let (Some(s), true) = (sensor, opts.use_sensor_depth) {
            // Colour pixel -> depth pixel of the co-located (registered) depth image.
            let dx = (x as f64 - k.cx) / k.fx * s.k.fx + s.k.cx;
            let dy = (y as f64 - k.cy) / k.fy * s.k.fy + s.k.cy;
            let ds = depth_at(dx as f32, dy as f32, s.depth.width, s.depth.height, opts, |u, v| s.depth.at(u, v));
            match (ds, &r) {
                (Depth::Ok(ds), Depth::Ok(dr)) => {
                    let agrees = (ds - dr).abs() <= opts.sensor_tolerance_abs_m.max(opts.sensor_tolerance_rel * dr);
                    if !agrees {
                        stats.sensor_disagrees += 1;
                    }
                    if agrees || opts.sensor_over_render {
                        chosen = Some((ds, KeypointRecord::FROM_SENSOR_DEPTH));
                    }
                }
                (Depth::Ok(ds), _) if opts.sensor_over_render => chosen = Some((ds, KeypointRecord::FROM_SENSOR_DEPTH)),
                _ => {}
            }
        }
        if chosen.is_none() {
            match r {
                Depth::Ok(d) => chosen = Some((d, 0)),
                Depth::Edge => stats.dropped_edge += 1,
                Depth::Missing => stats.dropped_no_depth += 1,
            }
        }
        let Some((d, flags)) = chosen else { continue };
        if flags == KeypointRecord::FROM_SENSOR_DEPTH {
            stats.from_sensor += 1;
        } else {
            stats.from_render += 1;
        }
        let pc = nalgebra::Point3::new((x as f64 - k.cx) / k.fx * d as f64, (y as f64 - k.cy) / k.fy * d as f64, d as f64);
        let pw = pose * pc;
        records.push(KeypointRecord { x, y, score, flags, point: [pw.x as f32, pw.y as f32, pw.z as f32], reserved: 0 });
        kept.push(i);
    }
    (records, kept, stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(w: u32, h: u32, depth: f32) -> RenderOutput {
        let mut r = RenderOutput::new(w, h);
        r.depth.iter_mut().for_each(|d| *d = depth);
        r.alpha.iter_mut().for_each(|a| *a = 1.0);
        r
    }

    const K: Pinhole = Pinhole { fx: 100.0, fy: 100.0, cx: 31.5, cy: 23.5 };

    #[test]
    fn depth_is_interpolated_at_the_sub_pixel_keypoint() {
        // A slanted plane: inverse depth affine in the pixel coordinates (1/z = 0.4 + 0.01 x).
        let mut r = flat(64, 48, 1.0);
        for y in 0..48 {
            for x in 0..64 {
                r.depth[y * 64 + x] = 1.0 / (0.4 + 0.01 * x as f32);
            }
        }
        let kps = [[20.4f32, 10.3f32]];
        let want = 1.0 / (0.4 + 0.01 * 20.4);
        let lifted_z = |interpolate: bool| {
            let opts = LiftOptions { interpolate, max_edge_ratio: 0.2, ..LiftOptions::default() };
            let (rec, _, _) = lift(&kps, &[0.9], &K, &Pose::identity(), &r, None, &opts);
            rec[0].point[2]
        };
        assert!((lifted_z(true) - want).abs() < 1e-5, "{} vs {want}", lifted_z(true));
        // The nearest pixel (x = 20) is 6 mm off along the ray here.
        assert!((lifted_z(false) - want).abs() > 5e-3);
    }

    #[test]
    fn sensor_depth_is_used_only_where_it_agrees_with_the_render_when_so_configured() {
        let mut r = flat(64, 48, 2.0);
        // An occlusion edge at x = 40..: a nearer surface.
        for y in 0..48 {
            for x in 40..64 {
                r.depth[(y * 64 + x) as usize] = 1.0;
            }
        }
        // Transparent corner: no rendered depth.
        for y in 0..5 {
            for x in 0..5 {
                r.alpha[(y * 64 + x) as usize] = 0.2;
            }
        }
        let mut metres = vec![2.01f32; 64 * 48];
        // Sensor disagrees with the render around (11, 20).
        for y in 19..=21 {
            for x in 10..=12 {
                metres[(y * 64 + x) as usize] = 2.5;
            }
        }
        let depth = DepthImage { width: 64, height: 48, metres };
        let sensor = SensorDepth { depth: &depth, k: K };
        let pose = Pose::translation(1.0, 0.0, 0.0);
        let kps = [[30.0, 30.0], [11.0, 20.0], [40.0, 10.0], [2.0, 2.0], [50.0, 10.0]];
        let render_checked = LiftOptions { sensor_over_render: false, ..LiftOptions::default() };
        let (rec, kept, stats) = lift(&kps, &[0.9; 5], &K, &pose, &r, Some(&sensor), &render_checked);
        assert_eq!(kept, vec![0, 1, 4]);
        assert_eq!(rec[0].flags, KeypointRecord::FROM_SENSOR_DEPTH);
        assert_eq!(rec[1].flags, 0, "sensor 2.5 m vs rendered 2.0 m: rendered depth wins");
        assert_eq!(stats, LiftStats { detected: 5, from_sensor: 1, from_render: 2, sensor_disagrees: 2, dropped_no_depth: 1, dropped_edge: 1 });
        // The point reprojects onto its keypoint at its depth.
        let p = pose.inverse() * nalgebra::Point3::from(rec[1].point.map(|v| v as f64));
        assert!((p.z - 2.0).abs() < 1e-6);
        assert!((K.fx * p.x / p.z + K.cx - 11.0).abs() < 1e-4 && (K.fy * p.y / p.z + K.cy - 20.0).abs() < 1e-4);
    }

    #[test]
    fn by_default_valid_sensor_depth_wins_over_the_render() {
        let mut r = flat(64, 48, 2.0);
        for y in 0..5 {
            for x in 0..5 {
                r.alpha[(y * 64 + x) as usize] = 0.2;
            }
        }
        let mut metres = vec![2.01f32; 64 * 48];
        for y in 19..=21 {
            for x in 10..=12 {
                metres[(y * 64 + x) as usize] = 2.5;
            }
        }
        metres[30 * 64 + 50] = 0.0; // a hole in the sensor depth
        let depth = DepthImage { width: 64, height: 48, metres };
        let sensor = SensorDepth { depth: &depth, k: K };
        let kps = [[30.0, 30.0], [11.0, 20.0], [2.0, 2.0], [50.0, 30.0]];
        let (rec, kept, stats) = lift(&kps, &[0.9; 4], &K, &Pose::identity(), &r, Some(&sensor), &LiftOptions::default());
        assert_eq!(kept, vec![0, 1, 2, 3]);
        assert!(rec[..3].iter().all(|k| k.flags == KeypointRecord::FROM_SENSOR_DEPTH), "also where the render has no depth (2, 2)");
        assert!((rec[1].point[2] - 2.5).abs() < 1e-6, "the sensor's 2.5 m, not the render's 2.0 m");
        assert_eq!(rec[3].flags, 0, "next to a hole in the sensor depth the render fills in");
        assert_eq!((stats.from_sensor, stats.from_render, stats.sensor_disagrees), (3, 1, 1));
    }
}
