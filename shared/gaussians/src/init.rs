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
}

impl Default for InitOptions {
    fn default() -> Self {
        Self { voxel_size: 0.01, target_count: 500_000, pixel_stride: 2, min_depth: 0.1, max_depth: 8.0, opacity: 0.95, flatness: 0.1 }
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
        positive("flatness", self.flatness, 1.0)
    }
}

/// What the initialisation did.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct InitStats {
    pub frames: usize,
    pub points: usize,
    /// Pixels without a colour (projected outside the colour image).
    pub uncoloured: usize,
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

#[derive(Default, Clone, Copy)]
struct Cell {
    pos: Vector3<f64>,
    rgb: Vector3<f64>,
    normal: Vector3<f64>,
    footprint: f64,
    n: f64,
}

impl Cell {
    fn add(&mut self, o: &Cell) {
        self.pos += o.pos;
        self.rgb += o.rgb;
        self.normal += o.normal;
        self.footprint += o.footprint;
        self.n += o.n;
    }
}

fn key(p: &Vector3<f64>, voxel: f64) -> [i64; 3] {
    [(p.x / voxel).floor() as i64, (p.y / voxel).floor() as i64, (p.z / voxel).floor() as i64]
}

/// Builds flat-disc Gaussians (SH degree 0) from RGB-D frames.
pub fn init_from_rgbd(frames: &[RgbdFrame], opts: &InitOptions) -> Result<(Gaussians, InitStats), InitError> {
    opts.validate()?;
    let mut stats = InitStats { frames: frames.len(), ..Default::default() };
    let voxel = opts.voxel_size as f64;
    let mut grid: HashMap<[i64; 3], Cell> = HashMap::new();
    for (fi, f) in frames.iter().enumerate() {
        let (cw, ch) = (f.color_size.0 as usize, f.color_size.1 as usize);
        let (dw, dh) = (f.depth_size.0 as usize, f.depth_size.1 as usize);
        if f.color.len() != cw * ch * 3 {
            return Err(InitError::BadBuffer { frame: fi, what: "colour", got: f.color.len(), expected: cw * ch * 3 });
        }
        if f.depth.len() != dw * dh {
            return Err(InitError::BadBuffer { frame: fi, what: "depth", got: f.depth.len(), expected: dw * dh });
        }
        let dk = f.depth_k;
        let valid = |d: f32| d.is_finite() && d >= opts.min_depth && d <= opts.max_depth;
        let back = |u: usize, v: usize| -> Option<Vector3<f64>> {
            let d = f.depth[v * dw + u];
            valid(d).then(|| {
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
                let (uc, vc) = (ck.fx * pc.x / pc.z + ck.cx, ck.fy * pc.y / pc.z + ck.cy);
                let (ui, vi) = (uc.round(), vc.round());
                if ui < 0.0 || vi < 0.0 || ui >= cw as f64 || vi >= ch as f64 {
                    stats.uncoloured += 1;
                    continue;
                }
                let o = (vi as usize * cw + ui as usize) * 3;
                let rgb = Vector3::new(f.color[o] as f64, f.color[o + 1] as f64, f.color[o + 2] as f64) / 255.0;
                let pw = f.pose * Point3::from(pc);
                let cell = Cell { pos: pw.coords, rgb, normal: f.pose.rotation * normal, footprint: pc.z / dk.fx.min(dk.fy) * s as f64, n: 1.0 };
                stats.points += 1;
                grid.entry(key(&pw.coords, voxel)).or_default().add(&cell);
            }
        }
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
            coarse.entry(key(&(c.pos / c.n), voxel)).or_default().add(c);
        }
        grid = coarse;
    }
    stats.voxel_size = voxel as f32;

    let mut cells: Vec<([i64; 3], Cell)> = grid.into_iter().collect();
    cells.sort_unstable_by_key(|(k, _)| *k); // deterministic order
    let mut g = Gaussians::new(0).expect("degree 0");
    for (_, c) in &cells {
        let pos = c.pos / c.n;
        let normal = c.normal.try_normalize(1e-9).unwrap_or(Vector3::z());
        let in_plane = (c.footprint / c.n).max(voxel * 0.5);
        let rot = UnitQuaternion::rotation_between(&Vector3::z(), &normal)
            .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI));
        let q = rot.quaternion();
        let rgb = c.rgb / c.n;
        g.push(
            Gaussian {
                position: [pos.x as f32, pos.y as f32, pos.z as f32],
                rotation: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                log_scale: [in_plane.ln() as f32, in_plane.ln() as f32, (in_plane * opts.flatness as f64).ln() as f32],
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
