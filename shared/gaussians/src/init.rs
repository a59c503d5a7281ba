//! Gaussians from RGB-D keyframes, for users without a trained 3DGS.
//!
//! Valid depth pixels are back-projected with the depth camera's intrinsics, coloured by
//! projecting them into the colour image (the two cameras are co-located: the builder passes
//! depth already registered to the colour camera by plumb-dataset, with the colour camera's
//! pose), and merged in a voxel
//! grid. Each occupied voxel becomes one flat disc: centre and colour are the means of its
//! points, the disc normal is the mean of the per-pixel normals (from depth neighbours, oriented
//! towards the camera), the in-plane size is the larger of the pixel footprint and half the
//! voxel, the thickness a tenth of that. When more voxels are occupied than the target count,
//! the grid is coarsened until the count fits.
//!
//! Off by default (configs/sharp-init.toml turns them on; README "RGB-D initialisation: sharp
//! renders"): the means weigh each point by `1 / z^p`, the in-plane size is clamped to
//! `max_in_plane_voxels`, voxels whose normals disagree become balls, and free-space carving
//! drops the discs more frames saw past than saw. A hall's far views have centimetres of depth
//! noise and pixels wider than a voxel; without these their discs streak every wall.

use std::collections::HashMap;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use plumb_geometry::options::{Validated, count, in_range, positive};
use plumb_geometry::{OptionError, Pinhole, Pose};
use serde::{Deserialize, Serialize};

use crate::{Gaussian, Gaussians, logit, sh::rgb_to_dc};

/// One RGB-D keyframe as plain arrays.
#[derive(Debug, Clone, Copy)]
pub struct RgbdFrame<'a> {
    /// RGB8, row-major, `color_size.0 * color_size.1 * 3` bytes.
    pub color: &'a [u8],
    pub color_size: (u32, u32),
    pub color_k: Pinhole,
    /// Depth in metres, row-major; 0 or non-finite means no measurement.
    pub depth: &'a [f32],
    pub depth_size: (u32, u32),
    /// Depth intrinsics (equal to `color_k` when depth is registered to colour).
    pub depth_k: Pinhole,
    /// Camera-to-world pose.
    pub pose: Pose,
}

/// Settings of the initialisation (builder.toml `[init]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitOptions {
    /// Starting voxel edge, metres.
    pub voxel_size: f32,
    /// Upper bound on the number of Gaussians.
    pub target_count: usize,
    /// Use every n-th depth pixel in each direction.
    pub pixel_stride: u32,
    pub min_depth: f32,
    pub max_depth: f32,
    /// Opacity given to every disc.
    pub opacity: f32,
    /// Disc thickness relative to its in-plane size.
    pub flatness: f32,
    /// Each point weighs `1 / depth^p` in its voxel's means (4: inverse depth-noise variance
    /// of a sensor whose noise grows as z²; 0: every point alike).
    pub depth_weight_power: f32,
    /// Free-space carving: a disc more frames saw past (their depth beyond it by more than
    /// `max(voxel, this x z²)`) than saw it is a floater of noisy depth and is dropped (0: keep all).
    pub free_space_noise_at_1m: f32,
    /// A disc's in-plane std at least this many voxel edges (neighbouring discs overlap, no holes)...
    pub min_in_plane_voxels: f32,
    /// ...and at most this many (its pixel footprint may ask for more).
    pub max_in_plane_voxels: f32,
    /// A voxel whose points' normals disagree (noisy depth, a corner) becomes a ball, not a
    /// disc at a random tilt: thickness `max(flatness, 1 - |mean normal|)` of the in-plane size.
    pub ball_where_normals_disagree: bool,
}

impl Default for InitOptions {
    fn default() -> Self {
        Self {
            voxel_size: 0.01,
            target_count: 500_000,
            pixel_stride: 2,
            min_depth: 0.1,
            max_depth: 8.0,
            opacity: 0.95,
            flatness: 0.1,
            // The sharper initialisation (configs/sharp-init.toml) is measured, not yet the default:
            // shared/gaussians/README.md "RGB-D initialisation: sharp renders".
            depth_weight_power: 0.0,
            free_space_noise_at_1m: 0.0,
            min_in_plane_voxels: 0.5,
            max_in_plane_voxels: 1000.0,
            ball_where_normals_disagree: false,
        }
    }
}

impl InitOptions {
    /// Every value in range ([`init_from_rgbd`] refuses what this refuses); keys relative to `[init]`.
    pub fn validate(&self) -> Validated {
        in_range("voxel_size", self.voxel_size, 1e-4, 1.0)?;
        // About 250 bytes per Gaussian in memory.
        count("target_count", self.target_count, 1, 20_000_000)?;
        count("pixel_stride", self.pixel_stride as usize, 1, 64)?;
        in_range("min_depth", self.min_depth, 0.0, 1000.0)?;
        positive("max_depth", self.max_depth, 1000.0)?;
        if self.min_depth >= self.max_depth {
            return Err(OptionError::new("min_depth", self.min_depth, format!("must be below max_depth ({})", self.max_depth)));
        }
        positive("opacity", self.opacity, 1.0)?;
        positive("flatness", self.flatness, 1.0)?;
        in_range("depth_weight_power", self.depth_weight_power, 0.0, 8.0)?;
        in_range("free_space_noise_at_1m", self.free_space_noise_at_1m, 0.0, 1.0)?;
        in_range("min_in_plane_voxels", self.min_in_plane_voxels, 0.1, 10.0)?;
        in_range("max_in_plane_voxels", self.max_in_plane_voxels, self.min_in_plane_voxels as f64, 1000.0)
    }
}

/// What the initialisation did.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct InitStats {
    pub frames: usize,
    pub points: usize,
    /// Pixels without a colour (projected outside the colour image).
    pub uncoloured: usize,
    /// Discs dropped as free space (more frames saw past them than saw them).
    pub carved: usize,
    pub voxel_size: f32,
    pub gaussians: usize,
}

/// Why initialisation failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InitError {
    /// An image buffer does not match its declared size.
    #[error("frame {frame}: {what} buffer has {got} values, expected {expected}")]
    BadBuffer { frame: usize, what: &'static str, got: usize, expected: usize },
    /// An option is out of range.
    #[error("invalid init option: {0}")]
    BadOption(#[from] OptionError),
    /// No valid depth in any frame.
    #[error("no valid depth pixels in {0} frames")]
    NoPoints(usize),
}

/// Weighted sums of a voxel's points (`w` the total weight).
#[derive(Default, Clone, Copy)]
struct Cell {
    pos: Vector3<f64>,
    rgb: Vector3<f64>,
    normal: Vector3<f64>,
    footprint: f64,
    w: f64,
}

impl Cell {
    fn add(&mut self, o: &Cell) {
        self.pos += o.pos;
        self.rgb += o.rgb;
        self.normal += o.normal;
        self.footprint += o.footprint;
        self.w += o.w;
    }
}

fn key(p: &Vector3<f64>, voxel: f64) -> [i64; 3] {
    [(p.x / voxel).floor() as i64, (p.y / voxel).floor() as i64, (p.z / voxel).floor() as i64]
}

/// One back-projected depth pixel of a frame.
struct DepthPoint {
    /// Camera frame, metres.
    camera: Vector3<f64>,
    world: Vector3<f64>,
    /// World frame, oriented towards the camera.
    normal: Vector3<f64>,
    /// Colour where the point projects into the colour image (None: outside it).
    rgb: Option<Vector3<f64>>,
}

fn valid_depth(d: f32, opts: &InitOptions) -> bool {
    d.is_finite() && d >= opts.min_depth && d <= opts.max_depth
}

/// Visits every `pixel_stride`-th valid depth pixel of `f` (buffers already checked).
fn for_each_point(f: &RgbdFrame, opts: &InitOptions, mut visit: impl FnMut(&DepthPoint)) {
    let (cw, ch) = (f.color_size.0 as usize, f.color_size.1 as usize);
    let (dw, dh) = (f.depth_size.0 as usize, f.depth_size.1 as usize);
    let dk = f.depth_k;
    let back = |u: usize, v: usize| -> Option<Vector3<f64>> {
        let d = f.depth[v * dw + u];
        valid_depth(d, opts).then(|| {
            let z = d as f64;
            Vector3::new((u as f64 - dk.cx) / dk.fx * z, (v as f64 - dk.cy) / dk.fy * z, z)
        })
    };
    let s = opts.pixel_stride as usize;
    for v in (0..dh).step_by(s) {
        for u in (0..dw).step_by(s) {
            let Some(pc) = back(u, v) else { continue };
            // Normal from the neighbours one stride away (forward differences, else backward).
            let du = if u + s < dw {
                back(u + s, v).map(|q| q - pc)
            } else if u >= s {
                back(u - s, v).map(|q| pc - q)
            } else {
                None
            };
            let dv = if v + s < dh {
                back(u, v + s).map(|q| q - pc)
            } else if v >= s {
                back(u, v - s).map(|q| pc - q)
            } else {
                None
            };
            let mut normal = match (du, dv) {
                (Some(a), Some(b)) => a.cross(&b).try_normalize(1e-12).unwrap_or(-pc.normalize()),
                _ => -pc.normalize(),
            };
            if normal.dot(&pc) > 0.0 {
                normal = -normal;
            }
            // Colour: project the point into the colour camera.
            let ck = f.color_k;
            let (ui, vi) = ((ck.fx * pc.x / pc.z + ck.cx).round(), (ck.fy * pc.y / pc.z + ck.cy).round());
            let rgb = (ui >= 0.0 && vi >= 0.0 && ui < cw as f64 && vi < ch as f64).then(|| {
                let o = (vi as usize * cw + ui as usize) * 3;
                Vector3::new(f.color[o] as f64, f.color[o + 1] as f64, f.color[o + 2] as f64) / 255.0
            });
            let world = (f.pose * Point3::from(pc)).coords;
            visit(&DepthPoint { camera: pc, world, normal: f.pose.rotation * normal, rgb });
        }
    }
}

fn check_buffers(fi: usize, f: &RgbdFrame) -> Result<(), InitError> {
    let (cw, ch) = (f.color_size.0 as usize, f.color_size.1 as usize);
    let (dw, dh) = (f.depth_size.0 as usize, f.depth_size.1 as usize);
    if f.color.len() != cw * ch * 3 {
        return Err(InitError::BadBuffer { frame: fi, what: "colour", got: f.color.len(), expected: cw * ch * 3 });
    }
    if f.depth.len() != dw * dh {
        return Err(InitError::BadBuffer { frame: fi, what: "depth", got: f.depth.len(), expected: dw * dh });
    }
    Ok(())
}

/// Whether each frame's depth says a point is free space (seen through) or on a surface:
/// returns (frames that saw past it, frames that saw it), with the tolerance
/// `max(voxel, free_space_noise_at_1m z²)` at its depth z in that frame.
fn depth_votes(p: &Vector3<f64>, frames: &[RgbdFrame], world_to_camera: &[Pose], voxel: f64, opts: &InitOptions) -> (u32, u32) {
    let (mut free, mut seen) = (0, 0);
    for (f, t) in frames.iter().zip(world_to_camera) {
        let c = t * Point3::from(*p);
        if c.z < opts.min_depth as f64 || c.z > opts.max_depth as f64 {
            continue;
        }
        let k = f.depth_k;
        let (u, v) = ((k.fx * c.x / c.z + k.cx).round(), (k.fy * c.y / c.z + k.cy).round());
        let (dw, dh) = (f.depth_size.0 as f64, f.depth_size.1 as f64);
        if u < 0.0 || v < 0.0 || u >= dw || v >= dh {
            continue;
        }
        let d = f.depth[v as usize * f.depth_size.0 as usize + u as usize];
        if !valid_depth(d, opts) {
            continue;
        }
        let d = d as f64;
        let tolerance = voxel.max(opts.free_space_noise_at_1m as f64 * c.z * c.z);
        if d > c.z + tolerance {
            free += 1;
        } else if d >= c.z - tolerance {
            seen += 1;
        }
    }
    (free, seen)
}

/// Builds flat-disc Gaussians (SH degree 0) from RGB-D frames.
pub fn init_from_rgbd(frames: &[RgbdFrame], opts: &InitOptions) -> Result<(Gaussians, InitStats), InitError> {
    opts.validate()?;
    for (fi, f) in frames.iter().enumerate() {
        check_buffers(fi, f)?;
    }
    let mut stats = InitStats { frames: frames.len(), ..Default::default() };
    let voxel = opts.voxel_size as f64;
    let mut grid: HashMap<[i64; 3], Cell> = HashMap::new();
    for f in frames {
        let footprint_per_m = opts.pixel_stride as f64 / f.depth_k.fx.min(f.depth_k.fy);
        for_each_point(f, opts, |p| {
            let z = p.camera.z;
            let Some(rgb) = p.rgb else {
                stats.uncoloured += 1;
                return;
            };
            let w = z.powf(-(opts.depth_weight_power as f64));
            let cell = Cell { pos: w * p.world, rgb: w * rgb, normal: w * p.normal, footprint: w * z * footprint_per_m, w };
            stats.points += 1;
            grid.entry(key(&p.world, voxel)).or_default().add(&cell);
        });
    }
    if grid.is_empty() {
        return Err(InitError::NoPoints(frames.len()));
    }
    // Coarsen: surfaces are 2-D, so the count falls with the square of the voxel size.
    let mut voxel = voxel;
    while grid.len() > opts.target_count {
        voxel *= ((grid.len() as f64 / opts.target_count as f64).sqrt() * 1.05).max(1.1);
        let mut coarse: HashMap<[i64; 3], Cell> = HashMap::with_capacity(grid.len() / 2);
        for c in grid.values() {
            coarse.entry(key(&(c.pos / c.w), voxel)).or_default().add(c);
        }
        grid = coarse;
    }
    stats.voxel_size = voxel as f32;

    let mut cells: Vec<([i64; 3], Cell)> = grid.into_iter().collect();
    if opts.free_space_noise_at_1m > 0.0 {
        let world_to_camera: Vec<Pose> = frames.iter().map(|f| f.pose.inverse()).collect();
        let before = cells.len();
        cells.retain(|(_, c)| {
            let (free, seen) = depth_votes(&(c.pos / c.w), frames, &world_to_camera, voxel, opts);
            free <= seen
        });
        stats.carved = before - cells.len();
    }
    cells.sort_unstable_by_key(|(k, _)| *k); // deterministic order
    let mut g = Gaussians::new(0).expect("degree 0");
    for (_, c) in &cells {
        let pos = c.pos / c.w;
        let normal = c.normal.try_normalize(1e-9).unwrap_or(Vector3::z());
        // A far view's pixel covers centimetres: its disc is kept inside the voxel, or one
        // noisy far point draws a streak across a surface the near views saw sharply.
        let in_plane = (c.footprint / c.w).clamp(voxel * opts.min_in_plane_voxels as f64, voxel * opts.max_in_plane_voxels as f64);
        let flatness = if opts.ball_where_normals_disagree { (opts.flatness as f64).max(1.0 - c.normal.norm() / c.w) } else { opts.flatness as f64 };
        let thickness = in_plane * flatness;
        let rot = UnitQuaternion::rotation_between(&Vector3::z(), &normal)
            .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI));
        let q = rot.quaternion();
        let rgb = c.rgb / c.w;
        g.push(
            Gaussian {
                position: [pos.x as f32, pos.y as f32, pos.z as f32],
                rotation: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                log_scale: [in_plane.ln() as f32, in_plane.ln() as f32, thickness.ln() as f32],
                opacity_logit: logit(opts.opacity),
            },
            &[rgb_to_dc([rgb.x as f32, rgb.y as f32, rgb.z as f32])],
        );
    }
    stats.gaussians = g.len();
    Ok((g, stats))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3};

    /// A camera 2 m in front of a wall (plane z = 2 in camera frame), wall colour red.
    fn wall_frame<'a>(color: &'a [u8], depth: &'a [f32]) -> RgbdFrame<'a> {
        let k = Pinhole { fx: 50.0, fy: 50.0, cx: 31.5, cy: 23.5 };
        RgbdFrame {
            color,
            color_size: (64, 48),
            color_k: k,
            depth,
            depth_size: (64, 48),
            depth_k: k,
            pose: Isometry3::from_parts(Translation3::new(1.0, 0.0, 0.0), UnitQuaternion::identity()),
        }
    }

    #[test]
    fn wall_becomes_discs_facing_camera() {
        let color: Vec<u8> = (0..64 * 48).flat_map(|_| [200u8, 20, 20]).collect();
        let depth = vec![2.0f32; 64 * 48];
        let opts = InitOptions { voxel_size: 0.05, pixel_stride: 1, ..Default::default() };
        let (g, stats) = init_from_rgbd(&[wall_frame(&color, &depth)], &opts).unwrap();
        assert_eq!(stats.points, 64 * 48);
        assert!(g.len() > 100, "{}", g.len());
        for i in 0..g.len() {
            assert!((g.positions[i][2] - 2.0).abs() < 1e-4);
            // Disc normal (rotated z) points back to the camera: -z in world.
            let q = g.rotations[i];
            let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64));
            let n = r * Vector3::z();
            assert!(n.z < -0.99, "{n:?}");
            let s = g.scale(i);
            assert!(s[2] < 0.2 * s[0]);
            let c = crate::sh::eval_sh(g.sh_of(i), [0.0, 0.0, 1.0]);
            assert!((c[0] - 200.0 / 255.0).abs() < 1e-3);
        }
    }

    fn frame_at<'a>(color: &'a [u8], depth: &'a [f32], x: f64) -> RgbdFrame<'a> {
        RgbdFrame { pose: Isometry3::from_parts(Translation3::new(x, 0.0, 0.0), UnitQuaternion::identity()), ..wall_frame(color, depth) }
    }

    #[test]
    fn a_floater_the_near_views_saw_through_is_carved() {
        // Two views see a wall at 2 m; a third (a far, noisy view, say) puts a patch 30 cm in front of it.
        let color = vec![128u8; 64 * 48 * 3];
        let wall = vec![2.0f32; 64 * 48];
        let mut floater = wall.clone();
        for v in 20..28 {
            for u in 28..36 {
                floater[v * 64 + u] = 1.7;
            }
        }
        let frames = [frame_at(&color, &wall, 1.0), frame_at(&color, &wall, 1.02), frame_at(&color, &floater, 1.0)];
        let in_front = |g: &Gaussians| (0..g.len()).filter(|&i| g.positions[i][2] < 1.9).count();
        let keep_all = InitOptions { voxel_size: 0.02, pixel_stride: 1, ..Default::default() };
        let (g, stats) = init_from_rgbd(&frames, &keep_all).unwrap();
        assert!(in_front(&g) > 10, "without carving the patch stays: {}", in_front(&g));
        assert_eq!(stats.carved, 0);
        let (g, stats) = init_from_rgbd(&frames, &InitOptions { free_space_noise_at_1m: 0.005, ..keep_all }).unwrap();
        assert_eq!(in_front(&g), 0, "two views saw past the patch, one saw it");
        assert!(stats.carved > 10 && g.len() > 100, "{stats:?}, {} left", g.len());
    }

    #[test]
    fn a_far_views_footprint_does_not_grow_a_disc_past_its_voxel() {
        // At 8 m a pixel of this 50 px focal length covers 16 cm; the voxel is 5 cm.
        let color = vec![128u8; 64 * 48 * 3];
        let depth = vec![8.0f32; 64 * 48];
        let opts = InitOptions { voxel_size: 0.05, pixel_stride: 1, max_in_plane_voxels: 1.0, ..Default::default() };
        let (g, _) = init_from_rgbd(&[wall_frame(&color, &depth)], &opts).unwrap();
        let largest = (0..g.len()).map(|i| g.scale(i)[0]).fold(0.0f32, f32::max);
        assert!(largest <= 0.05 * 1.0001, "{largest}");
        let (g, _) = init_from_rgbd(&[wall_frame(&color, &depth)], &InitOptions { max_in_plane_voxels: 1000.0, ..opts }).unwrap();
        assert!(g.scale(0)[0] > 0.15, "unclamped, the footprint decides: {}", g.scale(0)[0]);
    }

    #[test]
    fn a_near_view_decides_the_colour_a_far_view_also_saw() {
        // A wall at 4 m: red from 1 m away, blue from 4 m in ten views (each pixel 4x the wall's).
        let red: Vec<u8> = (0..64 * 48).flat_map(|_| [255u8, 0, 0]).collect();
        let blue: Vec<u8> = (0..64 * 48).flat_map(|_| [0u8, 0, 255]).collect();
        let (near, far) = (vec![1.0f32; 64 * 48], vec![4.0f32; 64 * 48]);
        let mut near_frame = wall_frame(&red, &near);
        near_frame.pose.translation.vector.z = 3.0;
        let mut frames = vec![near_frame];
        frames.extend(std::iter::repeat_n(wall_frame(&blue, &far), 10));
        let opts = InitOptions { voxel_size: 0.5, pixel_stride: 1, depth_weight_power: 4.0, ..Default::default() };
        let centre = |g: &Gaussians| {
            let off_axis = |i: usize| (g.positions[i][0] - 1.0).abs() + g.positions[i][1].abs();
            let i = (0..g.len()).min_by(|&a, &b| off_axis(a).total_cmp(&off_axis(b))).unwrap();
            crate::sh::eval_sh(g.sh_of(i), [0.0, 0.0, 1.0])
        };
        let (g, _) = init_from_rgbd(&frames, &opts).unwrap();
        let c = centre(&g);
        assert!(c[0] > 0.9 && c[2] < 0.1, "weighted by 1/z^4: {c:?}");
        let (g, _) = init_from_rgbd(&frames, &InitOptions { depth_weight_power: 0.0, ..opts }).unwrap();
        let c = centre(&g);
        assert!(c[2] > 0.3, "unweighted, the far views' points tint it: {c:?}");
    }

    #[test]
    fn target_count_bounds_output() {
        let color = vec![128u8; 64 * 48 * 3];
        let depth = vec![2.0f32; 64 * 48];
        let opts = InitOptions { voxel_size: 0.005, pixel_stride: 1, target_count: 50, ..Default::default() };
        let (g, stats) = init_from_rgbd(&[wall_frame(&color, &depth)], &opts).unwrap();
        assert!(g.len() <= 50 && g.len() > 10, "{}", g.len());
        assert!(stats.voxel_size > 0.005);
    }

    #[test]
    fn bad_input_is_an_error() {
        let color = vec![0u8; 10];
        let depth = vec![2.0f32; 64 * 48];
        assert!(matches!(init_from_rgbd(&[wall_frame(&color, &depth)], &InitOptions::default()), Err(InitError::BadBuffer { what: "colour", .. })));
        let color = vec![0u8; 64 * 48 * 3];
        let depth = vec![f32::NAN; 64 * 48];
        assert_eq!(init_from_rgbd(&[wall_frame(&color, &depth)], &InitOptions::default()), Err(InitError::NoPoints(1)));
    }
}
