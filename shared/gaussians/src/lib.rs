//! plumb-gaussians: 3D Gaussians in memory and on disk.
//!
//! - [`Gaussians`]: the map as plain arrays (position, unit quaternion `w x y z`, log-scale,
//!   opacity logit, spherical-harmonics colour up to degree 3).
//! - [`ply`]: the INRIA / gsplat PLY layout, read and written.
//! - [`compact`]: the compact bundle encoding (f16 / 8-bit attributes, SH degree chosen at build time).
//! - [`init`]: Gaussians from RGB-D keyframes, for users without a trained 3DGS.
//! - [`sampling`]: novel-view pose sampling around keyframes, and the rejection report.
//!
//! Depends on plumb-geometry only (poses, cameras). Rendering lives in plumb-render.

pub mod compact;
pub mod init;
pub mod ply;
pub mod sampling;
pub mod sh;

pub use compact::{CompactError, CompactGaussians, CompactHeader, CompactRecord, decode_compact, decode_compact_up_to, encode_compact};
pub use init::{InitError, InitOptions, InitStats, RgbdFrame, init_from_rgbd};
pub use ply::{PlyError, read_ply, read_ply_bytes, write_ply, write_ply_bytes};
pub use sampling::{
    NovelViewOptions, Rejection, RejectionReport, SampledAround, SampledPose, ViewCheck, WorkPoseOptions, estimate_up, filter_samples, judge,
    sample_around_work_poses, sample_novel_poses,
};

/// Highest spherical-harmonics degree supported (16 coefficients per channel).
pub const MAX_SH_DEGREE: u8 = 3;

/// SH coefficients per colour channel for a degree: (degree + 1)^2.
pub const fn sh_coeffs(degree: u8) -> usize {
    (degree as usize + 1) * (degree as usize + 1)
}

/// Why a set of Gaussians is not usable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GaussiansError {
    /// The SH degree is above [`MAX_SH_DEGREE`].
    #[error("SH degree {0} is not supported (0..=3)")]
    BadShDegree(u8),
    /// The attribute arrays have different lengths.
    #[error("attribute arrays disagree in length ({what}: {got}, expected {expected})")]
    LengthMismatch { what: &'static str, got: usize, expected: usize },
    /// An attribute of one Gaussian is NaN or infinite.
    #[error("Gaussian {index} has a non-finite {what}")]
    NonFinite { index: usize, what: &'static str },
    /// A rotation quaternion has (near) zero length.
    #[error("Gaussian {index} has a zero-length rotation quaternion")]
    ZeroRotation { index: usize },
}

/// A set of 3D Gaussians, structure-of-arrays, world frame, metres.
///
/// `sh` holds `sh_coeffs(sh_degree)` RGB triples per Gaussian, Gaussian-major:
/// `sh[i * k + j]` is coefficient `j` of Gaussian `i`; `sh[i * k]` is the DC term, so the base colour
/// is `SH_C0 * dc + 0.5`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Gaussians {
    pub sh_degree: u8,
    pub positions: Vec<[f32; 3]>,
    /// Unit quaternions, `[w, x, y, z]`.
    pub rotations: Vec<[f32; 4]>,
    /// Natural log of the three standard deviations along the rotated axes.
    pub log_scales: Vec<[f32; 3]>,
    /// Opacity before the sigmoid.
    pub opacity_logits: Vec<f32>,
    pub sh: Vec<[f32; 3]>,
}

/// One Gaussian by value, for building maps one at a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gaussian {
    pub position: [f32; 3],
    pub rotation: [f32; 4],
    pub log_scale: [f32; 3],
    pub opacity_logit: f32,
}

pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Inverse of [`sigmoid`] for `p` in (0, 1); clamped away from 0 and 1.
pub fn logit(p: f32) -> f32 {
    let p = p.clamp(1e-6, 1.0 - 1e-6);
    (p / (1.0 - p)).ln()
}

impl Gaussians {
    /// An empty set with the given SH degree.
    pub fn new(sh_degree: u8) -> Result<Self, GaussiansError> {
        if sh_degree > MAX_SH_DEGREE {
            return Err(GaussiansError::BadShDegree(sh_degree));
        }
        Ok(Self { sh_degree, ..Default::default() })
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// SH coefficients per channel of this set.
    pub fn coeffs(&self) -> usize {
        sh_coeffs(self.sh_degree)
    }

    /// Appends one Gaussian; `sh` must hold `self.coeffs()` RGB triples (missing higher
    /// coefficients are filled with zero, extra ones are dropped).
    pub fn push(&mut self, g: Gaussian, sh: &[[f32; 3]]) {
        self.positions.push(g.position);
        self.rotations.push(g.rotation);
        self.log_scales.push(g.log_scale);
        self.opacity_logits.push(g.opacity_logit);
        let k = self.coeffs();
        for j in 0..k {
            self.sh.push(sh.get(j).copied().unwrap_or([0.0; 3]));
        }
    }

    /// Rows `idx`, in that order (duplicates allowed).
    pub fn gather(&self, idx: &[usize]) -> Self {
        let k = self.coeffs();
        Self {
            sh_degree: self.sh_degree,
            positions: idx.iter().map(|&i| self.positions[i]).collect(),
            rotations: idx.iter().map(|&i| self.rotations[i]).collect(),
            log_scales: idx.iter().map(|&i| self.log_scales[i]).collect(),
            opacity_logits: idx.iter().map(|&i| self.opacity_logits[i]).collect(),
            sh: idx.iter().flat_map(|&i| self.sh[i * k..(i + 1) * k].iter().copied()).collect(),
        }
    }

    /// The SH coefficients of Gaussian `i`.
    pub fn sh_of(&self, i: usize) -> &[[f32; 3]] {
        let k = self.coeffs();
        &self.sh[i * k..(i + 1) * k]
    }

    /// Opacity in [0, 1].
    pub fn opacity(&self, i: usize) -> f32 {
        sigmoid(self.opacity_logits[i])
    }

    /// Standard deviations along the rotated axes.
    pub fn scale(&self, i: usize) -> [f32; 3] {
        self.log_scales[i].map(f32::exp)
    }

    /// A copy truncated (or zero-extended) to another SH degree.
    pub fn with_sh_degree(&self, degree: u8) -> Result<Self, GaussiansError> {
        let mut out = Self::new(degree)?;
        out.positions = self.positions.clone();
        out.rotations = self.rotations.clone();
        out.log_scales = self.log_scales.clone();
        out.opacity_logits = self.opacity_logits.clone();
        let (k_in, k_out) = (self.coeffs(), out.coeffs());
        out.sh.reserve(self.len() * k_out);
        for i in 0..self.len() {
            let src = &self.sh[i * k_in..(i + 1) * k_in];
            for j in 0..k_out {
                out.sh.push(src.get(j).copied().unwrap_or([0.0; 3]));
            }
        }
        Ok(out)
    }

    /// Checks lengths, finiteness and quaternion norms, and normalises the quaternions.
    pub fn validate(&mut self) -> Result<(), GaussiansError> {
        if self.sh_degree > MAX_SH_DEGREE {
            return Err(GaussiansError::BadShDegree(self.sh_degree));
        }
        let n = self.len();
        let check = |what, got| if got == n { Ok(()) } else { Err(GaussiansError::LengthMismatch { what, got, expected: n }) };
        check("rotations", self.rotations.len())?;
        check("log_scales", self.log_scales.len())?;
        check("opacity_logits", self.opacity_logits.len())?;
        if self.sh.len() != n * self.coeffs() {
            return Err(GaussiansError::LengthMismatch { what: "sh", got: self.sh.len(), expected: n * self.coeffs() });
        }
        let k = self.coeffs();
        for i in 0..n {
            let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
            let bad = |what| Err(GaussiansError::NonFinite { index: i, what });
            if !finite(&self.positions[i]) {
                return bad("position");
            }
            if !finite(&self.rotations[i]) {
                return bad("rotation");
            }
            if !finite(&self.log_scales[i]) {
                return bad("scale");
            }
            if !self.opacity_logits[i].is_finite() {
                return bad("opacity");
            }
            if !self.sh[i * k..(i + 1) * k].iter().all(|c| finite(c)) {
                return bad("colour");
            }
            let q = &mut self.rotations[i];
            let norm = q.iter().map(|x| x * x).sum::<f32>().sqrt();
            if norm < 1e-12 {
                return Err(GaussiansError::ZeroRotation { index: i });
            }
            q.iter_mut().for_each(|x| *x /= norm);
        }
        Ok(())
    }

    /// Axis-aligned bounds of the centres, `None` when empty.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let first = *self.positions.first()?;
        Some(self.positions.iter().fold((first, first), |(lo, hi), p| (std::array::from_fn(|a| lo[a].min(p[a])), std::array::from_fn(|a| hi[a].max(p[a])))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one() -> Gaussian {
        Gaussian { position: [1.0, 2.0, 3.0], rotation: [2.0, 0.0, 0.0, 0.0], log_scale: [-3.0; 3], opacity_logit: 0.0 }
    }

    #[test]
    fn push_and_validate_normalises_quaternions() {
        let mut g = Gaussians::new(1).unwrap();
        g.push(one(), &[[0.1, 0.2, 0.3]]);
        assert_eq!(g.sh.len(), 4);
        g.validate().unwrap();
        assert_eq!(g.rotations[0], [1.0, 0.0, 0.0, 0.0]);
        assert!((g.opacity(0) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn validate_flags_nan_and_zero_quaternion() {
        let mut g = Gaussians::new(0).unwrap();
        g.push(one(), &[[0.0; 3]]);
        g.positions[0][1] = f32::NAN;
        assert_eq!(g.validate(), Err(GaussiansError::NonFinite { index: 0, what: "position" }));
        g.positions[0][1] = 0.0;
        g.rotations[0] = [0.0; 4];
        assert_eq!(g.validate(), Err(GaussiansError::ZeroRotation { index: 0 }));
        assert!(Gaussians::new(4).is_err());
    }

    #[test]
    fn sh_degree_change_keeps_low_coefficients() {
        let mut g = Gaussians::new(2).unwrap();
        let sh: Vec<[f32; 3]> = (0..9).map(|j| [j as f32; 3]).collect();
        g.push(one(), &sh);
        let g1 = g.with_sh_degree(1).unwrap();
        assert_eq!(g1.sh_of(0), &sh[..4]);
        let g3 = g.with_sh_degree(3).unwrap();
        assert_eq!(&g3.sh_of(0)[..9], &sh[..]);
        assert_eq!(g3.sh_of(0)[15], [0.0; 3]);
    }
}
