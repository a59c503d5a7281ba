//! The differentiable forward: plumb-render's projection and tile lists, composited exactly as
//! `render_cpu` does (splat-major within a tile, front to back), recording what the backward
//! needs: per pixel the final transmittance, the un-normalised depth and how far along its
//! tile's list the last contributing splat was.

use plumb_gaussians::Gaussians;
use plumb_render::cpu::tile_lists;
use plumb_render::project::splat_box;
use plumb_render::project::{MIN_TRANSMITTANCE, project_gaussian, splat_alpha};
use plumb_render::{RenderCamera, RenderOptions, RenderOutput, Splat, TILE};
use rayon::prelude::*;

/// One rendered view and the records of its forward pass.
#[derive(Debug, Clone)]
pub struct Forward {
    pub cam: RenderCamera,
    /// The projected Gaussians (`None` where culled).
    pub splats: Vec<Option<Splat>>,
    /// Gaussian indices in compositing order, tile after tile: tile `t` owns
    /// `lists[starts[t]..starts[t + 1]]`.
    pub lists: Vec<u32>,
    pub starts: Vec<usize>,
    /// Per pixel (row-major): transmittance after the last contributing splat.
    pub final_t: Vec<f32>,
    /// Per pixel: one past the list position of the last contributing splat (0: none).
    pub n_contrib: Vec<u32>,
    /// Per pixel: sum of weight x view depth (before the division by alpha).
    pub raw_depth: Vec<f32>,
    /// Colour, normalised depth and alpha, identical to `render_cpu`'s.
    pub out: RenderOutput,
}

/// Renders one view and keeps the records.
pub fn forward(g: &Gaussians, cam: &RenderCamera, opts: &RenderOptions) -> Forward {
    let splats: Vec<Option<Splat>> = (0..g.len()).into_par_iter().map(|i| project_gaussian(g, i, cam, opts)).collect();
    let (keys, starts) = tile_lists(&splats, cam);
    let lists: Vec<u32> = keys.iter().map(|&(_, i)| i).collect();
    let (tw, _) = cam.tiles();
    let tiles: Vec<TileRecord> =
        (0..starts.len() - 1).into_par_iter().map(|t| composite_tile(t as u32 % tw, t as u32 / tw, &lists[starts[t]..starts[t + 1]], &splats, cam)).collect();

    let n = (cam.width * cam.height) as usize;
    let mut f = Forward {
        cam: *cam,
        splats,
        lists,
        starts,
        final_t: vec![1.0; n],
        n_contrib: vec![0; n],
        raw_depth: vec![0.0; n],
        out: RenderOutput::new(cam.width, cam.height),
    };
    for (t, tile) in tiles.iter().enumerate() {
        for (l, o) in tile_pixels(t as u32 % tw, t as u32 / tw, cam) {
            f.out.color[o] = tile.color[l];
            f.raw_depth[o] = tile.depth[l];
            f.final_t[o] = tile.t[l];
            f.n_contrib[o] = tile.last[l];
            let alpha = 1.0 - tile.t[l];
            f.out.alpha[o] = alpha;
            f.out.depth[o] = if alpha > 0.0 { tile.depth[l] / alpha } else { 0.0 };
        }
    }
    f
}

/// (index within the tile, index within the image) of every image pixel of tile (tx, ty).
pub fn tile_pixels(tx: u32, ty: u32, cam: &RenderCamera) -> impl Iterator<Item = (usize, usize)> + '_ {
    (0..TILE).flat_map(move |ly| {
        (0..TILE).filter_map(move |lx| {
            let (x, y) = (tx * TILE + lx, ty * TILE + ly);
            (x < cam.width && y < cam.height).then(|| ((ly * TILE + lx) as usize, (y * cam.width + x) as usize))
        })
    })
}

/// Image pixels `[x0, x1) x [y0, y1)` of tile (tx, ty).
pub fn tile_span(tx: u32, ty: u32, cam: &RenderCamera) -> (u32, u32, u32, u32) {
    let (x0, y0) = (tx * TILE, ty * TILE);
    (x0, y0, (x0 + TILE).min(cam.width), (y0 + TILE).min(cam.height))
}

struct TileRecord {
    color: Vec<[f32; 3]>,
    depth: Vec<f32>,
    t: Vec<f32>,
    last: Vec<u32>,
}

fn composite_tile(tx: u32, ty: u32, list: &[u32], splats: &[Option<Splat>], cam: &RenderCamera) -> TileRecord {
    const N: usize = (TILE * TILE) as usize;
    let mut rec = TileRecord { color: vec![[0.0; 3]; N], depth: vec![0.0; N], t: vec![1.0; N], last: vec![0; N] };
    let mut done = [false; N];
    let span = tile_span(tx, ty, cam);
    let (x0, y0, x1, y1) = span;
    let mut active = ((x1 - x0) * (y1 - y0)) as usize;
    for (k, &gi) in list.iter().enumerate() {
        if active == 0 {
            break;
        }
        let s = splats[gi as usize].as_ref().expect("listed splats are projected");
        let (bx0, by0, bx1, by1) = splat_box(s, span);
        for y in by0..by1 {
            for x in bx0..bx1 {
                let l = ((y - y0) * TILE + (x - x0)) as usize;
                if done[l] {
                    continue;
                }
                let Some(alpha) = splat_alpha(s, x as f32, y as f32) else { continue };
                let next_t = rec.t[l] * (1.0 - alpha);
                if next_t < MIN_TRANSMITTANCE {
                    done[l] = true;
                    active -= 1;
                    continue;
                }
                let w = alpha * rec.t[l];
                for ch in 0..3 {
                    rec.color[l][ch] += s.color[ch] * w;
                }
                rec.depth[l] += s.depth * w;
                rec.t[l] = next_t;
                rec.last[l] = k as u32 + 1;
            }
        }
    }
    rec
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use plumb_geometry::Pinhole;
    use plumb_render::render_cpu;
    use plumb_render::synthetic::random_cloud;

    /// The forward is `render_cpu` bit for bit (colour, depth, alpha) on random scenes, SH
    /// degrees 3 and 0, with an image size that is not a multiple of the tile.
    #[test]
    fn forward_equals_render_cpu_on_random_scenes() {
        for (seed, degree) in [(1u64, 3u8), (2, 0)] {
            let g = random_cloud(3000, seed, 2.0, (1.5, 6.0), (0.01, 0.2), degree);
            let k = Pinhole { fx: 90.0, fy: 95.0, cx: 50.0, cy: 37.0 };
            let pose = Isometry3::from_parts(Translation3::new(0.1, -0.2, 0.3), UnitQuaternion::from_euler_angles(0.05, -0.1, 0.02));
            let cam = RenderCamera::new(101, 75, &k, &pose).unwrap();
            let opts = RenderOptions::default();
            let f = forward(&g, &cam, &opts);
            let reference = render_cpu(&g, &cam, &opts);
            assert_eq!(f.out, reference, "seed {seed}");
            let covered = f.out.alpha.iter().filter(|a| **a > 0.5).count();
            assert!(covered > 1000, "scene too empty to test: {covered}");
            // The records agree with the image: alpha = 1 - final T, nobody contributes where T = 1.
            for o in 0..f.final_t.len() {
                assert_eq!(f.out.alpha[o], 1.0 - f.final_t[o]);
                assert_eq!(f.n_contrib[o] == 0, f.final_t[o] == 1.0);
            }
        }
    }
}
