//! The CPU reference rasteriser: project in parallel, sort (tile, depth, index) pairs, then
//! composite every 16x16 tile in parallel, front to back with early termination.

use plumb_gaussians::Gaussians;
use rayon::prelude::*;

use crate::project::{MIN_TRANSMITTANCE, project_gaussian, splat_alpha, splat_box, tile_rect};
use crate::{RenderCamera, RenderOptions, RenderOutput, Splat, TILE};

/// Renders one view.
pub fn render_cpu(g: &Gaussians, cam: &RenderCamera, opts: &RenderOptions) -> RenderOutput {
    let splats: Vec<Option<Splat>> = (0..g.len()).into_par_iter().map(|i| project_gaussian(g, i, cam, opts)).collect();
    let (tw, _) = cam.tiles();
    let (keys, starts) = tile_lists(&splats, cam);
    let n_tiles = starts.len() - 1;

    let tiles: Vec<TileOut> = (0..n_tiles)
        .into_par_iter()
        .map(|t| {
            let list = &keys[starts[t]..starts[t + 1]];
            render_tile(t as u32 % tw, t as u32 / tw, list, &splats, cam)
        })
        .collect();

    let mut out = RenderOutput::new(cam.width, cam.height);
    for (t, tile) in tiles.iter().enumerate() {
        let (tx, ty) = (t as u32 % tw, t as u32 / tw);
        for ly in 0..TILE {
            for lx in 0..TILE {
                let (x, y) = (tx * TILE + lx, ty * TILE + ly);
                if x < cam.width && y < cam.height {
                    let o = (y * cam.width + x) as usize;
                    let l = (ly * TILE + lx) as usize;
                    out.color[o] = tile.color[l];
                    out.depth[o] = tile.depth[l];
                    out.alpha[o] = tile.alpha[l];
                }
            }
        }
    }
    out
}

/// The per-tile splat lists in compositing order: `keys[starts[t]..starts[t + 1]]` are tile `t`'s
/// (key, Gaussian index) pairs sorted by (tile, view depth bits, index), tiles row-major.
pub fn tile_lists(splats: &[Option<Splat>], cam: &RenderCamera) -> (Vec<(u64, u32)>, Vec<usize>) {
    let (tw, th) = cam.tiles();
    // Intersections keyed like the GPU sort: tile in the high word, depth bits in the low word,
    // Gaussian index as the tie-break.
    let mut keys: Vec<(u64, u32)> = splats
        .par_iter()
        .enumerate()
        .flat_map_iter(|(i, s)| {
            let rect = s.map(|s| tile_rect(s.mean, s.radius, cam)).unwrap_or((0, 0, 0, 0));
            let depth_bits = s.map(|s| s.depth.to_bits()).unwrap_or(0) as u64;
            let (x0, y0, x1, y1) = rect;
            (y0..y1).flat_map(move |ty| (x0..x1).map(move |tx| ((((ty * tw + tx) as u64) << 32) | depth_bits, i as u32)))
        })
        .collect();
    keys.par_sort_unstable();

    let n_tiles = (tw * th) as usize;
    let mut starts = vec![0usize; n_tiles + 1];
    for (k, _) in &keys {
        starts[(k >> 32) as usize + 1] += 1;
    }
    for t in 0..n_tiles {
        starts[t + 1] += starts[t];
    }
    (keys, starts)
}

struct TileOut {
    color: Vec<[f32; 3]>,
    depth: Vec<f32>,
    alpha: Vec<f32>,
}

fn render_tile(tx: u32, ty: u32, list: &[(u64, u32)], splats: &[Option<Splat>], cam: &RenderCamera) -> TileOut {
    const N: usize = (TILE * TILE) as usize;
    let mut out = TileOut { color: vec![[0.0; 3]; N], depth: vec![0.0; N], alpha: vec![0.0; N] };
    let mut t = [1.0f32; N];
    let mut done = [false; N];
    let (x0, y0) = (tx * TILE, ty * TILE);
    let (x1, y1) = ((x0 + TILE).min(cam.width), (y0 + TILE).min(cam.height));
    let mut active = ((x1 - x0) * (y1 - y0)) as usize;
    // Splat-major: each splat visits only the pixels of its radius box, in list order, so
    // every pixel still composites front to back and stops on its own.
    for &(_, gi) in list {
        if active == 0 {
            break;
        }
        let s = splats[gi as usize].as_ref().expect("listed splats are projected");
        let (bx0, by0, bx1, by1) = splat_box(s, (x0, y0, x1, y1));
        for y in by0..by1 {
            for x in bx0..bx1 {
                let l = ((y - y0) * TILE + (x - x0)) as usize;
                if done[l] {
                    continue;
                }
                let Some(alpha) = splat_alpha(s, x as f32, y as f32) else { continue };
                let next_t = t[l] * (1.0 - alpha);
                if next_t < MIN_TRANSMITTANCE {
                    done[l] = true;
                    active -= 1;
                    continue;
                }
                let w = alpha * t[l];
                for ch in 0..3 {
                    out.color[l][ch] += s.color[ch] * w;
                }
                out.depth[l] += s.depth * w;
                t[l] = next_t;
            }
        }
    }
    for ((alpha, depth), t) in out.alpha.iter_mut().zip(out.depth.iter_mut()).zip(t) {
        *alpha = 1.0 - t;
        *depth = if *alpha > 0.0 { *depth / *alpha } else { 0.0 };
    }
    out
}
