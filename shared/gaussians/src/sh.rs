//! Real spherical harmonics up to degree 3, in the basis and sign convention 3DGS uses.
//! The WGSL in shaders/project.wgsl evaluates the same polynomial.

/// Degree-0 constant: 1 / (2 sqrt(pi)).
pub const SH_C0: f32 = 0.282_094_8;
const SH_C1: f32 = 0.488_602_52;
const SH_C2: [f32; 5] = [1.092_548_5, -1.092_548_5, 0.315_391_57, -1.092_548_5, 0.546_274_2];
const SH_C3: [f32; 7] = [-0.590_043_6, 2.890_611_4, -0.457_045_8, 0.373_176_33, -0.457_045_8, 1.445_305_7, -0.590_043_6];

/// Colour for a unit view direction `d` (from camera to Gaussian), before clamping:
/// `sum_j basis_j(d) * sh[j] + 0.5`. `sh.len()` must be 1, 4, 9 or 16.
pub fn eval_sh(sh: &[[f32; 3]], d: [f32; 3]) -> [f32; 3] {
    let [x, y, z] = d;
    let mut b = [0.0f32; 16];
    b[0] = SH_C0;
    if sh.len() > 1 {
        b[1] = -SH_C1 * y;
        b[2] = SH_C1 * z;
        b[3] = -SH_C1 * x;
    }
    if sh.len() > 4 {
        let (xx, yy, zz, xy, yz, xz) = (x * x, y * y, z * z, x * y, y * z, x * z);
        b[4] = SH_C2[0] * xy;
        b[5] = SH_C2[1] * yz;
        b[6] = SH_C2[2] * (2.0 * zz - xx - yy);
        b[7] = SH_C2[3] * xz;
        b[8] = SH_C2[4] * (xx - yy);
        if sh.len() > 9 {
            b[9] = SH_C3[0] * y * (3.0 * xx - yy);
            b[10] = SH_C3[1] * xy * z;
            b[11] = SH_C3[2] * y * (4.0 * zz - xx - yy);
            b[12] = SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy);
            b[13] = SH_C3[4] * x * (4.0 * zz - xx - yy);
            b[14] = SH_C3[5] * z * (xx - yy);
            b[15] = SH_C3[6] * x * (xx - 3.0 * yy);
        }
    }
    let mut c = [0.5f32; 3];
    for (j, coeff) in sh.iter().enumerate().take(16) {
        for ch in 0..3 {
            c[ch] += b[j] * coeff[ch];
        }
    }
    c
}

/// DC coefficient that gives the colour `rgb` (in [0, 1]) from every direction.
pub fn rgb_to_dc(rgb: [f32; 3]) -> [f32; 3] {
    rgb.map(|c| (c - 0.5) / SH_C0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dc_round_trip_and_view_dependence() {
        let dc = rgb_to_dc([0.2, 0.4, 0.9]);
        let c = eval_sh(&[dc], [0.0, 0.0, 1.0]);
        assert!((c[0] - 0.2).abs() < 1e-6 && (c[2] - 0.9).abs() < 1e-6);
        // A degree-1 x coefficient changes colour with the viewing side.
        let sh = [dc, [0.0; 3], [0.0; 3], [0.5; 3]];
        let left = eval_sh(&sh, [-1.0, 0.0, 0.0]);
        let right = eval_sh(&sh, [1.0, 0.0, 0.0]);
        assert!(left[0] > right[0] + 0.4);
    }
}
