//! The analytic backward of one view: per tile (in parallel), every pixel walks its splats back
//! to front from its last contributor (splat-major, the forward's order reversed), giving
//! dL/dsplat; then each Gaussian's projection is differentiated (in parallel).

use plumb_gaussians::Gaussians;
use plumb_render::RenderOptions;
use plumb_render::TILE;
use rayon::prelude::*;

use crate::composite::{PixelBack, min_power};
use crate::forward::{Forward, tile_span};
use crate::project_grad::{self, Params, Splat64, SplatGrad};
use plumb_render::project::splat_box;

/// dL/dparameters in the layout of [`Gaussians`], plus what densification reads.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Grads {
    pub positions: Vec<[f32; 3]>,
    pub rotations: Vec<[f32; 4]>,
    pub log_scales: Vec<[f32; 3]>,
    pub opacity_logits: Vec<f32>,
    /// `coeffs` triples per Gaussian, as `Gaussians::sh`.
    pub sh: Vec<[f32; 3]>,
    /// |dL/d(screen mean)| in normalised device units (pixels x size / 2), 3DGS's
    /// densification statistic; 0 where not visible.
    pub mean2d_norm: Vec<f32>,
    /// Whether the Gaussian was in a tile list of the view.
    pub visible: Vec<bool>,
}

impl Grads {
    pub fn zeros(n: usize, coeffs: usize) -> Self {
        Self {
            positions: vec![[0.0; 3]; n],
            rotations: vec![[0.0; 4]; n],
            log_scales: vec![[0.0; 3]; n],
            opacity_logits: vec![0.0; n],
            sh: vec![[0.0; 3]; n * coeffs],
            mean2d_norm: vec![0.0; n],
            visible: vec![false; n],
        }
    }
}

/// dL/dsplat for every Gaussian of the view, given dL/dcolour and dL/d(normalised depth) per
/// pixel (row-major); also returns the f64 splats it used.
pub fn splat_grads(g: &Gaussians, f: &Forward, opts: &RenderOptions, d_color: &[[f32; 3]], d_depth: &[f32]) -> Vec<SplatGrad> {
    let cam = &f.cam;
    let s64: Vec<Option<Splat64>> =
        (0..g.len()).into_par_iter().map(|i| f.splats[i].and_then(|_| project_grad::project(&Params::of(g, i), cam, opts))).collect();
    let (tw, _) = cam.tiles();
    let per_tile: Vec<Vec<(u32, SplatGrad)>> = (0..f.starts.len() - 1)
        .into_par_iter()
        .map(|t| {
            let (tx, ty) = (t as u32 % tw, t as u32 / tw);
            let span = tile_span(tx, ty, cam);
            let (x0, y0, x1, y1) = span;
            let list = &f.lists[f.starts[t]..f.starts[t + 1]];
            const N: usize = (TILE * TILE) as usize;
            let mut states: Vec<Option<PixelBack>> = vec![None; N];
            let mut last = [0u32; N];
            for y in y0..y1 {
                for x in x0..x1 {
                    let (l, o) = (((y - y0) * TILE + (x - x0)) as usize, (y * cam.width + x) as usize);
                    last[l] = f.n_contrib[o];
                    let gc = d_color[o].map(f64::from);
                    states[l] = Some(PixelBack::new(f.final_t[o] as f64, f.raw_depth[o] as f64, gc, d_depth[o] as f64));
                }
            }
            let max_last = last.iter().copied().max().unwrap_or(0) as usize;
            let mut out = Vec::new();
            for k in (0..max_last).rev() {
                let gi = list[k] as usize;
                let (Some(s32), Some(s)) = (f.splats[gi].as_ref(), s64[gi].as_ref()) else { continue };
                let (bx0, by0, bx1, by1) = splat_box(s32, span);
                let floor = min_power(s.opacity);
                let mut acc = SplatGrad::default();
                let mut any = false;
                for y in by0..by1 {
                    for x in bx0..bx1 {
                        let l = ((y - y0) * TILE + (x - x0)) as usize;
                        if k as u32 >= last[l] {
                            continue;
                        }
                        let Some(state) = states[l].as_mut() else { continue };
                        if let Some(gs) = state.step(s, s32.radius as f64, floor, x as f64, y as f64) {
                            acc.add(&gs);
                            any = true;
                        }
                    }
                }
                if any {
                    out.push((gi as u32, acc));
                }
            }
            out
        })
        .collect();
    let mut grads = vec![SplatGrad::default(); g.len()];
    for tile in &per_tile {
        for (gi, gs) in tile {
            grads[*gi as usize].add(gs);
        }
    }
    grads
}

/// The whole backward of one view: adds dL/dparameters into `out` (which must be shaped for
/// `g`).
pub fn backward(g: &Gaussians, f: &Forward, opts: &RenderOptions, d_color: &[[f32; 3]], d_depth: &[f32], out: &mut Grads) {
    let sg = splat_grads(g, f, opts, d_color, d_depth);
    let cam = &f.cam;
    let k = g.coeffs();
    let (hw, hh) = (0.5 * cam.width as f64, 0.5 * cam.height as f64);
    let add = |dst: &mut [f32], src: &[f64]| dst.iter_mut().zip(src).for_each(|(d, s)| *d += *s as f32);
    (
        out.positions.par_iter_mut(),
        out.rotations.par_iter_mut(),
        out.log_scales.par_iter_mut(),
        out.opacity_logits.par_iter_mut(),
        out.sh.par_chunks_mut(k.max(1)),
        out.mean2d_norm.par_iter_mut(),
        out.visible.par_iter_mut(),
    )
        .into_par_iter()
        .enumerate()
        .for_each(|(i, (position, rotation, log_scale, opacity_logit, sh, mean2d_norm, visible))| {
            if f.splats[i].is_some() {
                *visible = true;
            }
            let s = &sg[i];
            if s.opacity == 0.0 && s.depth == 0.0 && s.color == [0.0; 3] && s.mean == [0.0; 2] {
                return;
            }
            let p = project_grad::backward(&Params::of(g, i), cam, opts, s);
            add(position, &p.position);
            add(rotation, &p.rotation);
            add(log_scale, &p.log_scale);
            *opacity_logit += p.opacity_logit as f32;
            for (dst, src) in sh.iter_mut().zip(&p.sh) {
                add(dst, src);
            }
            *mean2d_norm += ((s.mean[0] * hw).powi(2) + (s.mean[1] * hh).powi(2)).sqrt() as f32;
        });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::composite::composite_pixel;
    use crate::forward::forward;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use plumb_geometry::Pinhole;
    use plumb_render::RenderCamera;
    use plumb_render::synthetic::random_cloud;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The f64 render of `params` over the forward's tile lists and radii (the function the
    /// analytic backward differentiates): colour and normalised depth per pixel.
    fn render64(params: &[Params], f: &Forward, opts: &RenderOptions) -> Vec<([f64; 3], f64)> {
        let cam = &f.cam;
        let (tw, _) = cam.tiles();
        let mut out = vec![([0.0; 3], 0.0); (cam.width * cam.height) as usize];
        for t in 0..f.starts.len() - 1 {
            let list: Vec<(Splat64, f64)> = f.lists[f.starts[t]..f.starts[t + 1]]
                .iter()
                .map(|&gi| (project_grad::project(&params[gi as usize], cam, opts).unwrap(), f.splats[gi as usize].unwrap().radius as f64))
                .collect();
            let (x0, y0, x1, y1) = tile_span(t as u32 % tw, t as u32 / tw, cam);
            for y in y0..y1 {
                for x in x0..x1 {
                    let (c, d, tr, _) = composite_pixel(&list, x as f64, y as f64);
                    let a = 1.0 - tr;
                    out[(y * cam.width + x) as usize] = (c, if a > 0.0 { d / a } else { 0.0 });
                }
            }
        }
        out
    }

    /// End to end on a tiny scene (SH degree 3, 24 Gaussians, 40x30 image, two tiles wide):
    /// the analytic gradient of L = Σ wc . colour + wd . depth against central differences of the
    /// f64 render, for every parameter of every Gaussian that contributes.
    #[test]
    fn end_to_end_gradients_match_finite_differences() {
        let g = random_cloud(24, 21, 0.6, (2.0, 3.5), (0.08, 0.3), 3);
        let k = Pinhole { fx: 40.0, fy: 40.0, cx: 20.0, cy: 15.0 };
        let pose = Isometry3::from_parts(Translation3::new(0.05, -0.02, 0.0), UnitQuaternion::from_euler_angles(0.02, -0.03, 0.01));
        let cam = RenderCamera::new(40, 30, &k, &pose).unwrap();
        let opts = RenderOptions::default();
        let f = forward(&g, &cam, &opts);
        let n_px = (cam.width * cam.height) as usize;
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let wc: Vec<[f32; 3]> = (0..n_px).map(|_| std::array::from_fn(|_| rng.random_range(-1.0f32..1.0))).collect();
        let wd: Vec<f32> = (0..n_px).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let mut grads = Grads::zeros(g.len(), g.coeffs());
        backward(&g, &f, &opts, &wc, &wd, &mut grads);

        let params: Vec<Params> = (0..g.len()).map(|i| Params::of(&g, i)).collect();
        let loss = |ps: &[Params]| -> f64 {
            render64(ps, &f, &opts).iter().enumerate().map(|(o, (c, d))| (0..3).map(|ch| wc[o][ch] as f64 * c[ch]).sum::<f64>() + wd[o] as f64 * d).sum()
        };
        // The f64 render is the forward up to f32 rounding.
        let r64 = render64(&params, &f, &opts);
        for (o, (c, _)) in r64.iter().enumerate() {
            assert!((c[0] - f.out.color[o][0] as f64).abs() < 1e-4);
        }
        let h = 1e-6;
        let mut checked = 0;
        let kc = g.coeffs();
        for i in 0..g.len() {
            if f.splats[i].is_none() {
                continue;
            }
            let fd = |edit: &dyn Fn(&mut Params, f64)| {
                let (mut p, mut m) = (params.clone(), params.clone());
                edit(&mut p[i], h);
                edit(&mut m[i], -h);
                (loss(&p) - loss(&m)) / (2.0 * h)
            };
            let check = |name: &str, fd: f64, a: f32| {
                // f32 accumulation of the analytic side; a relative bound that a wrong term fails.
                assert!((fd - a as f64).abs() <= 2e-3 * fd.abs().max(a.abs() as f64) + 1e-4, "Gaussian {i} {name}: fd {fd} analytic {a}");
            };
            for a in 0..3 {
                check("position", fd(&|p, h| p.position[a] += h), grads.positions[i][a]);
                check("log_scale", fd(&|p, h| p.log_scale[a] += h), grads.log_scales[i][a]);
            }
            for a in 0..4 {
                check("rotation", fd(&|p, h| p.rotation[a] += h), grads.rotations[i][a]);
            }
            check("opacity_logit", fd(&|p, h| p.opacity_logit += h), grads.opacity_logits[i]);
            for j in [0, 2, 7, 12] {
                check("sh", fd(&|p, h| p.sh[j][0] += h), grads.sh[i * kc + j][0]);
            }
            checked += 1;
        }
        assert!(checked >= 12, "only {checked} Gaussians visible");
        assert!(grads.positions.iter().any(|p| p.iter().any(|v| v.abs() > 1e-2)), "gradients are all tiny");
    }
}
