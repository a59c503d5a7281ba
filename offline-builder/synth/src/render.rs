//! The analytic ray caster: one ray per pixel centre, then adaptive supersampling where a
//! pixel differs from its neighbours (geometric edges, sharp texture edges). Rows run in
//! parallel (rayon); the result does not depend on the thread count.
//!
//! With motion blur the camera moves during the exposure: every pixel takes several
//! samples, each at its own time (distributed ray tracing), and no adaptive pass runs.

use plumb_geometry::{Pinhole, Pose};
use rayon::prelude::*;

use crate::math::{Rgb, V3, luma};
use crate::noise::hash_unit;
use crate::shade;
use crate::world::World;

/// A camera pose in the caster's f32 form: centre and the camera axes in world coordinates.
#[derive(Debug, Clone, Copy)]
pub struct CamPose {
    pub c: V3,
    pub x: V3,
    pub y: V3,
    pub z: V3,
}

impl CamPose {
    pub fn from_pose(p: &Pose) -> Self {
        let r = p.rotation.to_rotation_matrix();
        let m = r.matrix();
        let col = |j: usize| V3::new(m[(0, j)] as f32, m[(1, j)] as f32, m[(2, j)] as f32);
        let t = p.translation.vector;
        CamPose { c: V3::new(t.x as f32, t.y as f32, t.z as f32), x: col(0), y: col(1), z: col(2) }
    }
}

/// Clean render of one frame.
pub struct Render {
    pub width: usize,
    pub height: usize,
    /// Linear radiance before exposure.
    pub radiance: Vec<Rgb>,
    /// Metric depth along the optical axis (z), exact.
    pub depth: Vec<f32>,
    /// Surface id and face of the centre sample (for edge detection).
    pub ids: Vec<u64>,
}

/// Rotated-grid offsets of the supersamples inside a pixel.
fn sample_offset(k: u32, n: u32, px: usize, py: usize) -> (f32, f32) {
    // Stratified in u, a rotated pattern in v, and a per-pixel rotation so that the
    // pattern does not repeat as a visible texture.
    let base = (k as f32 + 0.5) / n as f32;
    let shift = hash_unit(px as i32, py as i32, 0x5eed);
    let u = (base + shift).fract() - 0.5;
    let v = ((k as f32 * 0.618_034 + 0.5 * shift + 0.25).fract()) - 0.5;
    (u, v)
}

struct Sample {
    colour: Rgb,
    z: f32,
    id: u64,
}

fn cast(world: &World, k: &Pinhole, pose: &CamPose, u: f32, v: f32) -> Sample {
    let dc = V3::new((u - k.cx as f32) / k.fx as f32, (v - k.cy as f32) / k.fy as f32, 1.0);
    let inv_len = 1.0 / dc.len();
    let d = (pose.x * dc.x + pose.y * dc.y + pose.z * dc.z) * inv_len;
    match world.trace(pose.c, d) {
        Some(hit) => {
            // Pixel footprint on the surface: distance over focal length, stretched by the
            // viewing angle (bounded so grazing floors do not blur to nothing).
            let cos = hit.n.dot(d).abs().max(0.2);
            let w = hit.t / (k.fx as f32) / cos;
            let colour = shade::radiance(world, &hit, w);
            Sample { colour, z: hit.t * inv_len, id: ((hit.surface.id() as u64) << 8) | hit.face as u64 }
        }
        None => Sample { colour: [0.0; 3], z: 0.0, id: u64::MAX },
    }
}

/// Renders one frame. `poses` are the camera poses across the exposure (one = no blur);
/// the depth and ids come from the middle one.
pub fn render(world: &World, k: &Pinhole, width: usize, height: usize, poses: &[CamPose], aa_samples: u32, aa_contrast: f32) -> Render {
    let mid = poses[poses.len() / 2];
    let mut radiance = vec![[0.0f32; 3]; width * height];
    let mut depth = vec![0.0f32; width * height];
    let mut ids = vec![0u64; width * height];
    let blur = poses.len() > 1;
    radiance.par_chunks_mut(width).zip(depth.par_chunks_mut(width)).zip(ids.par_chunks_mut(width)).enumerate().for_each(|(py, ((rad, dep), id))| {
        for px in 0..width {
            let s = cast(world, k, &mid, px as f32, py as f32);
            dep[px] = s.z;
            id[px] = s.id;
            if blur {
                let n = poses.len() as u32;
                let mut acc = [0.0f32; 3];
                for (i, pose) in poses.iter().enumerate() {
                    let (du, dv) = sample_offset(i as u32, n, px, py);
                    let c = cast(world, k, pose, px as f32 + du, py as f32 + dv).colour;
                    for ch in 0..3 {
                        acc[ch] += c[ch];
                    }
                }
                rad[px] = acc.map(|a| a / n as f32);
            } else {
                rad[px] = s.colour;
            }
        }
    });
    if !blur && aa_samples > 0 {
        let first = radiance.clone();
        let tone = |c: Rgb| luma(c).max(0.0).sqrt();
        radiance.par_chunks_mut(width).enumerate().for_each(|(py, rad)| {
            #[allow(clippy::needless_range_loop)] // px is also a neighbour coordinate
            for px in 0..width {
                let i = py * width + px;
                let (l0, id0) = (tone(first[i]), ids[i]);
                let mut edge = false;
                for (nx, ny) in [(px.wrapping_sub(1), py), (px + 1, py), (px, py.wrapping_sub(1)), (px, py + 1)] {
                    if nx < width && ny < height {
                        let j = ny * width + nx;
                        if ids[j] != id0 || (tone(first[j]) - l0).abs() > aa_contrast {
                            edge = true;
                            break;
                        }
                    }
                }
                if edge {
                    let mut acc = first[i];
                    for s in 0..aa_samples {
                        let (du, dv) = sample_offset(s, aa_samples, px, py);
                        let c = cast(world, k, &mid, px as f32 + du, py as f32 + dv).colour;
                        for ch in 0..3 {
                            acc[ch] += c[ch];
                        }
                    }
                    rad[px] = acc.map(|a| a / (aa_samples + 1) as f32);
                }
            }
        });
    }
    Render { width, height, radiance, depth, ids }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{Kind, Material};
    use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};

    fn looking_along_x(x: f64, y: f64, z: f64) -> Pose {
        // Camera axes in world: x_c = -y_w (right), y_c = -z_w (down), z_c = +x_w (forward).
        let m = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
        Pose::from_parts(Translation3::new(x, y, z), r)
    }

    #[test]
    fn depth_is_exact_z_and_the_box_projects_where_expected() {
        let mut w = World::new(20.0, 10.0, 5.0, 1.0, 1);
        // A wall-like box 4 m ahead covering the left half of the view (y > 5).
        w.add_box([6.0, 5.0, 0.0], [6.5, 9.0, 4.0], Material::Paint { colour: [0.5; 3], seed: 1 }, Kind::Machinery);
        let k = Pinhole { fx: 100.0, fy: 100.0, cx: 39.5, cy: 29.5 };
        let pose = CamPose::from_pose(&looking_along_x(2.0, 5.0, 1.2));
        let r = render(&w, &k, 80, 60, &[pose], 4, 0.04);
        // Pixel left of centre (u < cx) sees the box at z = 4 exactly, wherever in the row.
        for px in [5usize, 20, 38] {
            let z = r.depth[30 * 80 + px];
            assert!((z - 4.0).abs() < 1e-4, "px {px}: {z}");
        }
        // Right of centre the far wall at x = 20: z = 18.
        let z = r.depth[30 * 80 + 60];
        assert!((z - 18.0).abs() < 1e-3, "{z}");
        // Colour is finite and non-negative everywhere.
        assert!(r.radiance.iter().flatten().all(|c| c.is_finite() && *c >= 0.0));
    }

    #[test]
    fn render_is_deterministic_across_thread_counts() {
        let layout = crate::layout::generate(&crate::config::SynthConfig::preset(crate::config::Preset::Ci).world, 5);
        let k = Pinhole { fx: 60.0, fy: 60.0, cx: 31.5, cy: 23.5 };
        let pose = CamPose::from_pose(&looking_along_x(layout.graph.nodes[0][0], layout.graph.nodes[0][1], 1.2));
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let a = one.install(|| render(&layout.world, &k, 64, 48, &[pose], 4, 0.04));
        let b = render(&layout.world, &k, 64, 48, &[pose], 4, 0.04);
        assert_eq!(a.radiance, b.radiance);
        assert_eq!(a.depth, b.depth);
    }
}
