//! Spherical harmonics in f64 with their derivatives: the basis of plumb-gaussians' `eval_sh`
//! (3DGS's real basis and signs), and its gradient with respect to the unit view direction.

const C0: f64 = 0.282_094_791_773_878_14;
const C1: f64 = 0.488_602_511_902_919_9;
const C2: [f64; 5] = [1.092_548_430_592_079_2, -1.092_548_430_592_079_2, 0.315_391_565_252_520_05, -1.092_548_430_592_079_2, 0.546_274_215_296_039_6];
const C3: [f64; 7] = [
    -0.590_043_589_926_643_5,
    2.890_611_442_640_554,
    -0.457_045_799_464_465_8,
    0.373_176_332_590_115_4,
    -0.457_045_799_464_465_8,
    1.445_305_721_320_277,
    -0.590_043_589_926_643_5,
];

/// The first `k` (1, 4, 9 or 16) basis values at direction `d`, and each one's gradient in `d`.
pub fn basis(d: [f64; 3], k: usize) -> ([f64; 16], [[f64; 3]; 16]) {
    let [x, y, z] = d;
    let mut b = [0.0; 16];
    let mut g = [[0.0; 3]; 16];
    b[0] = C0;
    if k > 1 {
        b[1] = -C1 * y;
        g[1] = [0.0, -C1, 0.0];
        b[2] = C1 * z;
        g[2] = [0.0, 0.0, C1];
        b[3] = -C1 * x;
        g[3] = [-C1, 0.0, 0.0];
    }
    if k > 4 {
        let (xx, yy, zz) = (x * x, y * y, z * z);
        b[4] = C2[0] * x * y;
        g[4] = [C2[0] * y, C2[0] * x, 0.0];
        b[5] = C2[1] * y * z;
        g[5] = [0.0, C2[1] * z, C2[1] * y];
        b[6] = C2[2] * (2.0 * zz - xx - yy);
        g[6] = [-2.0 * C2[2] * x, -2.0 * C2[2] * y, 4.0 * C2[2] * z];
        b[7] = C2[3] * x * z;
        g[7] = [C2[3] * z, 0.0, C2[3] * x];
        b[8] = C2[4] * (xx - yy);
        g[8] = [2.0 * C2[4] * x, -2.0 * C2[4] * y, 0.0];
        if k > 9 {
            b[9] = C3[0] * y * (3.0 * xx - yy);
            g[9] = [C3[0] * 6.0 * x * y, C3[0] * (3.0 * xx - 3.0 * yy), 0.0];
            b[10] = C3[1] * x * y * z;
            g[10] = [C3[1] * y * z, C3[1] * x * z, C3[1] * x * y];
            b[11] = C3[2] * y * (4.0 * zz - xx - yy);
            g[11] = [C3[2] * -2.0 * x * y, C3[2] * (4.0 * zz - xx - 3.0 * yy), C3[2] * 8.0 * y * z];
            b[12] = C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
            g[12] = [C3[3] * -6.0 * x * z, C3[3] * -6.0 * y * z, C3[3] * (6.0 * zz - 3.0 * xx - 3.0 * yy)];
            b[13] = C3[4] * x * (4.0 * zz - xx - yy);
            g[13] = [C3[4] * (4.0 * zz - 3.0 * xx - yy), C3[4] * -2.0 * x * y, C3[4] * 8.0 * x * z];
            b[14] = C3[5] * z * (xx - yy);
            g[14] = [C3[5] * 2.0 * x * z, C3[5] * -2.0 * y * z, C3[5] * (xx - yy)];
            b[15] = C3[6] * x * (xx - 3.0 * yy);
            g[15] = [C3[6] * (3.0 * xx - 3.0 * yy), C3[6] * -6.0 * x * y, 0.0];
        }
    }
    (b, g)
}

/// Colour before the clamp at 0: `sum_j b_j(d) sh_j + 0.5`.
pub fn eval(sh: &[[f64; 3]], d: [f64; 3]) -> [f64; 3] {
    let (b, _) = basis(d, sh.len());
    let mut c = [0.5; 3];
    for (bj, s) in b.iter().zip(sh) {
        for ch in 0..3 {
            c[ch] += bj * s[ch];
        }
    }
    c
}

/// Backward of [`eval`]: adds dL/dsh to `d_sh` and returns dL/dd, given dL/dcolour `gc`.
pub fn backward(sh: &[[f64; 3]], d: [f64; 3], gc: [f64; 3], d_sh: &mut [[f64; 3]]) -> [f64; 3] {
    let (b, g) = basis(d, sh.len());
    let mut d_dir = [0.0; 3];
    for j in 0..sh.len() {
        let mut along = 0.0;
        for ch in 0..3 {
            d_sh[j][ch] += b[j] * gc[ch];
            along += gc[ch] * sh[j][ch];
        }
        for a in 0..3 {
            d_dir[a] += along * g[j][a];
        }
    }
    d_dir
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_sh(rng: &mut ChaCha8Rng, k: usize) -> Vec<[f64; 3]> {
        (0..k).map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0))).collect()
    }

    /// The f64 basis is plumb-gaussians' `eval_sh` (to f32 rounding) at every degree.
    #[test]
    fn eval_matches_plumb_gaussians() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for k in [1, 4, 9, 16] {
            let sh = random_sh(&mut rng, k);
            let v: [f64; 3] = [0.3, -0.5, 0.8];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            let d = v.map(|c| c / n);
            let ours = eval(&sh, d);
            let sh32: Vec<[f32; 3]> = sh.iter().map(|c| c.map(|v| v as f32)).collect();
            let theirs = plumb_gaussians::sh::eval_sh(&sh32, d.map(|c| c as f32));
            for ch in 0..3 {
                assert!((ours[ch] - theirs[ch] as f64).abs() < 1e-5, "k {k}: {ours:?} vs {theirs:?}");
            }
        }
    }

    /// SH stage: dL/dsh and dL/ddirection against central differences (L = w . colour).
    #[test]
    fn sh_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let sh = random_sh(&mut rng, 16);
        let d = [0.36, -0.48, 0.8];
        let w = [0.7, -1.3, 0.4];
        let loss = |sh: &[[f64; 3]], d: [f64; 3]| eval(sh, d).iter().zip(w).map(|(c, w)| c * w).sum::<f64>();
        let mut d_sh = vec![[0.0; 3]; 16];
        let d_dir = backward(&sh, d, w, &mut d_sh);
        let h = 1e-6;
        for j in 0..16 {
            for ch in 0..3 {
                let (mut p, mut m) = (sh.clone(), sh.clone());
                p[j][ch] += h;
                m[j][ch] -= h;
                let fd = (loss(&p, d) - loss(&m, d)) / (2.0 * h);
                assert!((fd - d_sh[j][ch]).abs() < 1e-7, "sh[{j}][{ch}]: fd {fd} analytic {}", d_sh[j][ch]);
            }
        }
        for a in 0..3 {
            let (mut p, mut m) = (d, d);
            p[a] += h;
            m[a] -= h;
            let fd = (loss(&sh, p) - loss(&sh, m)) / (2.0 * h);
            assert!((fd - d_dir[a]).abs() < 1e-6 * (1.0 + fd.abs()), "dir[{a}]: fd {fd} analytic {}", d_dir[a]);
        }
    }
}
