//! The projection stage in f64 and its analytic backward: one Gaussian's parameters to its
//! splat (screen mean, conic, opacity, colour, view depth), following plumb-render's
//! `project_gaussian` step by step (EWA with the Jacobian's x/z, y/z clamped to 1.3x the image,
//! low-pass on the screen covariance, SH colour clamped at 0).
//!
//! Chain (3DGS notation): q, s -> R, M = R diag(s), Σ = M Mᵀ; camera point t = W p + b;
//! J(t) -> T = J W -> Σ' = T Σ Tᵀ + low_pass I -> conic = Σ'⁻¹. A clamped x/z passes no
//! gradient to x, as in 3DGS.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector3};
use plumb_gaussians::Gaussians;
use plumb_render::{RenderCamera, RenderOptions};

use crate::sh_grad;

/// One Gaussian's parameters in f64.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    pub position: [f64; 3],
    /// `[w, x, y, z]`, not necessarily unit (the projection normalises it).
    pub rotation: [f64; 4],
    pub log_scale: [f64; 3],
    pub opacity_logit: f64,
    pub sh: Vec<[f64; 3]>,
}

impl Params {
    pub fn of(g: &Gaussians, i: usize) -> Self {
        Self {
            position: g.positions[i].map(f64::from),
            rotation: g.rotations[i].map(f64::from),
            log_scale: g.log_scales[i].map(f64::from),
            opacity_logit: g.opacity_logits[i] as f64,
            sh: g.sh_of(i).iter().map(|c| c.map(f64::from)).collect(),
        }
    }

    /// All zeros with `k` SH coefficients: the shape of a gradient.
    pub fn zeros(k: usize) -> Self {
        Self { position: [0.0; 3], rotation: [0.0; 4], log_scale: [0.0; 3], opacity_logit: 0.0, sh: vec![[0.0; 3]; k] }
    }
}

/// A splat in f64 (what compositing reads).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Splat64 {
    pub mean: [f64; 2],
    /// (a, b, c): power = -0.5 (a dx² + c dy²) - b dx dy.
    pub conic: [f64; 3],
    pub opacity: f64,
    pub color: [f64; 3],
    pub depth: f64,
}

/// Gradient of the loss with respect to a splat's values (same layout as [`Splat64`]).
pub type SplatGrad = Splat64;

impl SplatGrad {
    pub fn add(&mut self, o: &SplatGrad) {
        for a in 0..2 {
            self.mean[a] += o.mean[a];
        }
        for a in 0..3 {
            self.conic[a] += o.conic[a];
            self.color[a] += o.color[a];
        }
        self.opacity += o.opacity;
        self.depth += o.depth;
    }
}

/// Everything the forward computes that the backward reuses.
struct Inter {
    qn: [f64; 4],
    qlen: f64,
    rot: Matrix3<f64>,
    s: Vector3<f64>,
    m: Matrix3<f64>,
    sigma: Matrix3<f64>,
    w: Matrix3<f64>,
    t_cam: Vector3<f64>,
    clamped: [bool; 2],
    ratio: [f64; 2],
    t: Matrix2x3<f64>,
    conic: Matrix2<f64>,
    sig: f64,
    dir_v: Vector3<f64>,
    color_raw: [f64; 3],
    splat: Splat64,
}

fn quat_to_rot(q: [f64; 4]) -> Matrix3<f64> {
    let [w, a, b, c] = q;
    Matrix3::new(
        1.0 - 2.0 * (b * b + c * c),
        2.0 * (a * b - w * c),
        2.0 * (a * c + w * b),
        2.0 * (a * b + w * c),
        1.0 - 2.0 * (a * a + c * c),
        2.0 * (b * c - w * a),
        2.0 * (a * c - w * b),
        2.0 * (b * c + w * a),
        1.0 - 2.0 * (a * a + b * b),
    )
}

fn forward_inter(p: &Params, cam: &RenderCamera, opts: &RenderOptions) -> Option<Inter> {
    let w = Matrix3::from_fn(|r, c| cam.rotation[r][c] as f64);
    let pos = Vector3::from(p.position);
    let t_cam = w * pos + Vector3::from(cam.translation.map(f64::from));
    let (x, y, z) = (t_cam.x, t_cam.y, t_cam.z);
    if !(z > opts.near as f64) {
        return None;
    }
    let qlen = p.rotation.iter().map(|v| v * v).sum::<f64>().sqrt();
    let qn = p.rotation.map(|v| v / qlen);
    let rot = quat_to_rot(qn);
    let s = Vector3::from(p.log_scale.map(f64::exp));
    let m = rot * Matrix3::from_diagonal(&s);
    let sigma = m * m.transpose();

    let (fx, fy, cx, cy) = (cam.fx as f64, cam.fy as f64, cam.cx as f64, cam.cy as f64);
    let (wi, hi) = (cam.width as f64, cam.height as f64);
    let lim = |v: f64, size: f64, f: f64, c: f64| -> (f64, bool) {
        let lo = (-0.5 - 0.15 * size - c) / f;
        let hi = (size - 0.5 + 0.15 * size - c) / f;
        (v.clamp(lo, hi), v < lo || v > hi)
    };
    let (tx, cl_x) = lim(x / z, wi, fx, cx);
    let (ty, cl_y) = lim(y / z, hi, fy, cy);
    let j = Matrix2x3::new(fx / z, 0.0, -fx * tx / z, 0.0, fy / z, -fy * ty / z);
    let t = j * w;
    let cov = t * sigma * t.transpose() + Matrix2::identity() * opts.low_pass as f64;
    let conic = cov.try_inverse()?;
    if !(cov.determinant() > 0.0) {
        return None;
    }
    let sig = 1.0 / (1.0 + (-p.opacity_logit).exp());
    let campos = Vector3::from(cam.position.map(f64::from));
    let dir_v = pos - campos;
    let dir = dir_v / dir_v.norm().max(1e-12);
    let color_raw = sh_grad::eval(&p.sh, [dir.x, dir.y, dir.z]);
    let splat = Splat64 {
        mean: [fx * x / z + cx, fy * y / z + cy],
        conic: [conic[(0, 0)], conic[(0, 1)], conic[(1, 1)]],
        opacity: sig,
        color: color_raw.map(|c| c.max(0.0)),
        depth: z,
    };
    Some(Inter { qn, qlen, rot, s, m, sigma, w, t_cam, clamped: [cl_x, cl_y], ratio: [tx, ty], t, conic, sig, dir_v, color_raw, splat })
}

/// The splat of one Gaussian in f64; `None` when behind the near plane or degenerate. (Tile
/// culling is the f32 forward's business.)
pub fn project(p: &Params, cam: &RenderCamera, opts: &RenderOptions) -> Option<Splat64> {
    forward_inter(p, cam, opts).map(|i| i.splat)
}

/// dL/dparams of one Gaussian from dL/dsplat; zeros when the Gaussian does not project.
pub fn backward(p: &Params, cam: &RenderCamera, opts: &RenderOptions, d: &SplatGrad) -> Params {
    let mut out = Params::zeros(p.sh.len());
    let Some(it) = forward_inter(p, cam, opts) else { return out };
    let (x, y, z) = (it.t_cam.x, it.t_cam.y, it.t_cam.z);
    let (fx, fy) = (cam.fx as f64, cam.fy as f64);

    // Colour: SH coefficients and view direction (clamped channels pass nothing).
    let gc: [f64; 3] = std::array::from_fn(|ch| if it.color_raw[ch] > 0.0 { d.color[ch] } else { 0.0 });
    let n = it.dir_v.norm().max(1e-12);
    let dir = it.dir_v / n;
    let d_dir = Vector3::from(sh_grad::backward(&p.sh, [dir.x, dir.y, dir.z], gc, &mut out.sh));
    let d_pos_dir = (d_dir - dir * dir.dot(&d_dir)) / n;

    // Opacity through the sigmoid.
    out.opacity_logit = d.opacity * it.sig * (1.0 - it.sig);

    // Conic -> screen covariance: dΣ' = -Q G Q with G the symmetric gradient of Q.
    let gq = Matrix2::new(d.conic[0], 0.5 * d.conic[1], 0.5 * d.conic[1], d.conic[2]);
    let g_cov = -(it.conic * gq * it.conic);
    // Σ' = T Σ Tᵀ.
    let g_sigma = it.t.transpose() * g_cov * it.t;
    let g_t = 2.0 * g_cov * it.t * it.sigma;
    let g_j = g_t * it.w.transpose();

    // Camera-frame point: through J, the screen mean and the depth.
    let mut g_cam = Vector3::zeros();
    g_cam.z += -g_j[(0, 0)] * fx / (z * z) - g_j[(1, 1)] * fy / (z * z);
    for (row, f, v) in [(0usize, fx, x), (1, fy, y)] {
        let g = g_j[(row, 2)];
        if it.clamped[row] {
            g_cam.z += g * f * it.ratio[row] / (z * z);
        } else {
            g_cam[row] += -g * f / (z * z);
            g_cam.z += g * 2.0 * f * v / (z * z * z);
        }
    }
    g_cam.x += d.mean[0] * fx / z;
    g_cam.y += d.mean[1] * fy / z;
    g_cam.z += -d.mean[0] * fx * x / (z * z) - d.mean[1] * fy * y / (z * z);
    g_cam.z += d.depth;
    let d_pos = it.w.transpose() * g_cam + d_pos_dir;
    out.position = [d_pos.x, d_pos.y, d_pos.z];

    // Σ = M Mᵀ, M = R diag(s).
    let g_m = 2.0 * g_sigma * it.m;
    let g_r = Matrix3::from_fn(|r, k| g_m[(r, k)] * it.s[k]);
    for k in 0..3 {
        let g_s: f64 = (0..3).map(|r| g_m[(r, k)] * it.rot[(r, k)]).sum();
        out.log_scale[k] = g_s * it.s[k];
    }
    let [w, a, b, c] = it.qn;
    let g = |r, k| g_r[(r, k)];
    let g_qn = [
        2.0 * (-c * g(0, 1) + b * g(0, 2) + c * g(1, 0) - a * g(1, 2) - b * g(2, 0) + a * g(2, 1)),
        2.0 * (b * g(0, 1) + c * g(0, 2) + b * g(1, 0) - 2.0 * a * g(1, 1) - w * g(1, 2) + c * g(2, 0) + w * g(2, 1) - 2.0 * a * g(2, 2)),
        2.0 * (-2.0 * b * g(0, 0) + a * g(0, 1) + w * g(0, 2) + a * g(1, 0) + c * g(1, 2) - w * g(2, 0) + c * g(2, 1) - 2.0 * b * g(2, 2)),
        2.0 * (-2.0 * c * g(0, 0) - w * g(0, 1) + a * g(0, 2) + w * g(1, 0) - 2.0 * c * g(1, 1) + b * g(1, 2) + a * g(2, 0) + b * g(2, 1)),
    ];
    // Through the normalisation q / |q|.
    let dot: f64 = (0..4).map(|k| g_qn[k] * it.qn[k]).sum();
    out.rotation = std::array::from_fn(|k| (g_qn[k] - it.qn[k] * dot) / it.qlen);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use plumb_geometry::Pinhole;
    use plumb_render::project::project_gaussian;
    use plumb_render::synthetic::random_cloud;

    fn camera() -> RenderCamera {
        let k = Pinhole { fx: 120.0, fy: 110.0, cx: 64.0, cy: 48.0 };
        let pose = Isometry3::from_parts(Translation3::new(0.2, -0.1, -0.4), UnitQuaternion::from_euler_angles(0.1, 0.2, -0.05));
        RenderCamera::new(128, 96, &k, &pose).unwrap()
    }

    /// The f64 projection is plumb-render's `project_gaussian` up to f32 rounding.
    #[test]
    fn f64_projection_matches_plumb_render() {
        let g = random_cloud(300, 7, 1.5, (1.5, 4.0), (0.02, 0.3), 3);
        let (cam, opts) = (camera(), RenderOptions::default());
        let mut compared = 0;
        for i in 0..g.len() {
            let Some(s32) = project_gaussian(&g, i, &cam, &opts) else { continue };
            let s = project(&Params::of(&g, i), &cam, &opts).expect("projects in f64 too");
            let close = |a: f64, b: f32, tol: f64| (a - b as f64).abs() <= tol * (1.0 + a.abs());
            assert!(close(s.mean[0], s32.mean[0], 1e-5) && close(s.mean[1], s32.mean[1], 1e-5), "{i}");
            for k in 0..3 {
                assert!(close(s.conic[k], s32.conic[k], 1e-3), "{i} conic {:?} vs {:?}", s.conic, s32.conic);
                assert!(close(s.color[k], s32.color[k], 1e-5), "{i}");
            }
            assert!(close(s.opacity, s32.opacity, 1e-6) && close(s.depth, s32.depth, 1e-6), "{i}");
            compared += 1;
        }
        assert!(compared > 100, "{compared}");
    }

    /// Projection stage: dL/dparams against central differences for a random linear L of the
    /// splat, on Gaussians of every kind (SH degree 3), one of them with a clamped Jacobian.
    #[test]
    fn projection_gradients_match_finite_differences() {
        let g = random_cloud(40, 11, 1.0, (1.0, 3.0), (0.05, 0.4), 3);
        let (cam, opts) = (camera(), RenderOptions::default());
        let mut checked = 0;
        let mut params: Vec<Params> = (0..g.len()).map(|i| Params::of(&g, i)).collect();
        // Far to the side: x/z beyond the 1.3x clamp.
        params[0].position = {
            let w = Matrix3::from_fn(|r, c| cam.rotation[r][c] as f64);
            let pc = Vector3::new(2.5 * 2.0, 0.1, 2.0) - Vector3::from(cam.translation.map(f64::from));
            let p = w.transpose() * pc;
            [p.x, p.y, p.z]
        };
        for (i, p) in params.iter().enumerate() {
            let Some(s) = project(p, &cam, &opts) else { continue };
            if s.color.iter().any(|c| c.abs() < 1e-3) {
                continue; // at the clamp's kink
            }
            let wts = Splat64 { mean: [0.3, -0.7], conic: [2.0, -1.5, 0.8], opacity: 1.7, color: [0.9, -0.4, 0.6], depth: -0.8 };
            let loss = |p: &Params| -> f64 {
                let s = project(p, &cam, &opts).unwrap();
                let mut l = s.opacity * wts.opacity + s.depth * wts.depth;
                for a in 0..2 {
                    l += s.mean[a] * wts.mean[a];
                }
                for a in 0..3 {
                    l += s.conic[a] * wts.conic[a] + s.color[a] * wts.color[a];
                }
                l
            };
            let an = backward(p, &cam, &opts, &wts);
            let h = 1e-6;
            let check = |name: &str, k: usize, fd: f64, a: f64| {
                assert!((fd - a).abs() <= 1e-5 * (1.0 + fd.abs().max(a.abs())), "Gaussian {i} {name}[{k}]: fd {fd} analytic {a}");
            };
            for k in 0..3 {
                let (mut pp, mut pm) = (p.clone(), p.clone());
                pp.position[k] += h;
                pm.position[k] -= h;
                check("position", k, (loss(&pp) - loss(&pm)) / (2.0 * h), an.position[k]);
                let (mut pp, mut pm) = (p.clone(), p.clone());
                pp.log_scale[k] += h;
                pm.log_scale[k] -= h;
                check("log_scale", k, (loss(&pp) - loss(&pm)) / (2.0 * h), an.log_scale[k]);
            }
            for k in 0..4 {
                let (mut pp, mut pm) = (p.clone(), p.clone());
                pp.rotation[k] += h;
                pm.rotation[k] -= h;
                check("rotation", k, (loss(&pp) - loss(&pm)) / (2.0 * h), an.rotation[k]);
            }
            let (mut pp, mut pm) = (p.clone(), p.clone());
            pp.opacity_logit += h;
            pm.opacity_logit -= h;
            check("opacity_logit", 0, (loss(&pp) - loss(&pm)) / (2.0 * h), an.opacity_logit);
            for j in [0, 3, 8, 15] {
                let (mut pp, mut pm) = (p.clone(), p.clone());
                pp.sh[j][1] += h;
                pm.sh[j][1] -= h;
                check("sh", j, (loss(&pp) - loss(&pm)) / (2.0 * h), an.sh[j][1]);
            }
            checked += 1;
        }
        assert!(checked > 20, "{checked}");
    }
}
