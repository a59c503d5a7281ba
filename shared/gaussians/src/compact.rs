//! The compact bundle encoding of Gaussians.
//!
//! Three parts, each a plain little-endian array that a bundle section can hold and a reader can
//! view without copying:
//! - one [`CompactHeader`] (magic, format version, count, SH degree, SH quantisation scales),
//! - `count` [`CompactRecord`]s of 36 bytes: f32 position, snorm16 quaternion, f16 log-scale,
//!   f16 opacity logit, f16 DC colour,
//! - `count * 3 * (coeffs - 1)` signed bytes of higher-order SH, Gaussian-major then coefficient
//!   then channel, each band (degree 1, 2, 3) with its own scale in the header.
//!
//! The SH degree kept is chosen at encode time (it may be lower than the source's). The PSNR cost
//! against f32 is measured by plumb-render's tests and written in this crate's README.

use bytemuck::{Pod, Zeroable};
use half::f16;

use crate::{Gaussians, GaussiansError, MAX_SH_DEGREE, sh_coeffs};

pub const COMPACT_MAGIC: [u8; 4] = *b"PGC1";
pub const COMPACT_VERSION: u32 = 1;

/// Header of a compact Gaussian block.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct CompactHeader {
    pub magic: [u8; 4],
    pub version: u32,
    pub count: u32,
    pub sh_degree: u32,
    /// Dequantisation scale of the SH bands 1, 2, 3: `value = q / 127 * scale`.
    pub rest_scale: [f32; 3],
    pub record_bytes: u32,
}

/// One Gaussian, 36 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct CompactRecord {
    pub position: [f32; 3],
    /// Unit quaternion `w x y z` as snorm16.
    pub rotation: [i16; 4],
    /// f16 bits.
    pub log_scale: [u16; 3],
    /// f16 bits.
    pub opacity_logit: u16,
    /// f16 bits.
    pub dc: [u16; 3],
    pub _pad: u16,
}

/// A compact block held in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct CompactGaussians {
    pub header: CompactHeader,
    pub records: Vec<CompactRecord>,
    pub sh_rest: Vec<i8>,
}

/// Why a compact block cannot be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CompactError {
    /// The magic bytes are not `PGC1`.
    #[error("not a compact Gaussian block (bad magic)")]
    BadMagic,
    /// A format version this build does not read.
    #[error("compact Gaussian format version {0} is not supported (this build reads {COMPACT_VERSION})")]
    UnsupportedVersion(u32),
    /// The SH degree in the header is above 3.
    #[error("compact Gaussian SH degree {0} is not supported")]
    BadShDegree(u32),
    /// A part is shorter or longer than the header says.
    #[error("compact Gaussian {what} has {got} bytes, expected {expected}")]
    BadLength { what: &'static str, got: usize, expected: usize },
    /// A dequantisation scale is negative or not finite.
    #[error("compact Gaussian header has an invalid SH scale")]
    BadScale,
    /// The decoded values are not valid Gaussians.
    #[error("compact Gaussian content invalid: {0}")]
    Invalid(#[from] GaussiansError),
}

fn h(x: f32) -> u16 {
    f16::from_f32(x).to_bits()
}

fn band_of(coeff: usize) -> usize {
    match coeff {
        1..=3 => 0,
        4..=8 => 1,
        _ => 2,
    }
}

/// Encodes Gaussians keeping SH up to `sh_degree` (clamped to the source's degree and to 3).
pub fn encode_compact(g: &Gaussians, sh_degree: u8) -> CompactGaussians {
    let degree = sh_degree.min(g.sh_degree).min(MAX_SH_DEGREE);
    let k = sh_coeffs(degree);
    let mut rest_scale = [0.0f32; 3];
    for i in 0..g.len() {
        for (j, c) in g.sh_of(i)[1..k].iter().enumerate() {
            let b = band_of(j + 1);
            rest_scale[b] = c.iter().fold(rest_scale[b], |m, v| m.max(v.abs()));
        }
    }
    let records = (0..g.len())
        .map(|i| {
            let q = g.rotations[i];
            let dc = g.sh_of(i)[0];
            CompactRecord {
                position: g.positions[i],
                rotation: q.map(|v| (v.clamp(-1.0, 1.0) * 32767.0).round() as i16),
                log_scale: g.log_scales[i].map(h),
                opacity_logit: h(g.opacity_logits[i].clamp(-60000.0, 60000.0)),
                dc: dc.map(h),
                _pad: 0,
            }
        })
        .collect();
    let mut sh_rest = Vec::with_capacity(g.len() * 3 * (k - 1));
    for i in 0..g.len() {
        for (j, c) in g.sh_of(i)[1..k].iter().enumerate() {
            let s = rest_scale[band_of(j + 1)];
            for v in c {
                sh_rest.push(if s > 0.0 { (v / s * 127.0).round().clamp(-127.0, 127.0) as i8 } else { 0 });
            }
        }
    }
    CompactGaussians {
        header: CompactHeader {
            magic: COMPACT_MAGIC,
            version: COMPACT_VERSION,
            count: g.len() as u32,
            sh_degree: degree as u32,
            rest_scale,
            record_bytes: size_of::<CompactRecord>() as u32,
        },
        records,
        sh_rest,
    }
}

/// Checks a header and the sizes of the parts it describes.
pub fn check_parts(header: &CompactHeader, records_len: usize, rest_len: usize) -> Result<(), CompactError> {
    if header.magic != COMPACT_MAGIC {
        return Err(CompactError::BadMagic);
    }
    if header.version != COMPACT_VERSION {
        return Err(CompactError::UnsupportedVersion(header.version));
    }
    if header.sh_degree > MAX_SH_DEGREE as u32 {
        return Err(CompactError::BadShDegree(header.sh_degree));
    }
    if header.record_bytes as usize != size_of::<CompactRecord>() {
        return Err(CompactError::BadLength { what: "record size", got: header.record_bytes as usize, expected: size_of::<CompactRecord>() });
    }
    if header.rest_scale.iter().any(|s| !s.is_finite() || *s < 0.0) {
        return Err(CompactError::BadScale);
    }
    let n = header.count as usize;
    if records_len != n {
        return Err(CompactError::BadLength { what: "records", got: records_len * size_of::<CompactRecord>(), expected: n * size_of::<CompactRecord>() });
    }
    let rest = n * 3 * (sh_coeffs(header.sh_degree as u8) - 1);
    if rest_len != rest {
        return Err(CompactError::BadLength { what: "SH rest", got: rest_len, expected: rest });
    }
    Ok(())
}

/// Decodes the three parts (as views from a bundle) into Gaussians.
pub fn decode_parts(header: &CompactHeader, records: &[CompactRecord], sh_rest: &[i8]) -> Result<Gaussians, CompactError> {
    decode_parts_up_to(header, records, sh_rest, MAX_SH_DEGREE)
}

/// As [`decode_parts`], with the SH bands above `max_degree` left out: a caller that draws only
/// the base colour holds a sixteenth of the colour table of a degree-3 map.
pub fn decode_parts_up_to(header: &CompactHeader, records: &[CompactRecord], sh_rest: &[i8], max_degree: u8) -> Result<Gaussians, CompactError> {
    check_parts(header, records.len(), sh_rest.len())?;
    let stored = sh_coeffs(header.sh_degree as u8);
    let degree = (header.sh_degree as u8).min(max_degree);
    let k = sh_coeffs(degree);
    let mut g = Gaussians::new(degree)?;
    let n = records.len();
    g.positions.reserve(n);
    g.sh.reserve(n * k);
    let f = |b: u16| f16::from_bits(b).to_f32();
    for (i, r) in records.iter().enumerate() {
        g.positions.push(r.position);
        g.rotations.push(r.rotation.map(|v| v as f32 / 32767.0));
        g.log_scales.push(r.log_scale.map(f));
        g.opacity_logits.push(f(r.opacity_logit));
        g.sh.push(r.dc.map(f));
        let rest = &sh_rest[i * 3 * (stored - 1)..(i + 1) * 3 * (stored - 1)];
        for j in 1..k {
            let s = header.rest_scale[band_of(j)] / 127.0;
            g.sh.push(std::array::from_fn(|c| rest[(j - 1) * 3 + c] as f32 * s));
        }
    }
    g.validate()?;
    Ok(g)
}

/// Decodes a block held in memory.
pub fn decode_compact(c: &CompactGaussians) -> Result<Gaussians, CompactError> {
    decode_parts(&c.header, &c.records, &c.sh_rest)
}

/// Decodes a block held in memory up to SH degree `max_degree` ([`decode_parts_up_to`]).
pub fn decode_compact_up_to(c: &CompactGaussians, max_degree: u8) -> Result<Gaussians, CompactError> {
    decode_parts_up_to(&c.header, &c.records, &c.sh_rest, max_degree)
}

impl CompactGaussians {
    /// Header, records and SH bytes concatenated (one blob for a single bundle section).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(size_of::<CompactHeader>() + self.records.len() * size_of::<CompactRecord>() + self.sh_rest.len());
        out.extend_from_slice(bytemuck::bytes_of(&self.header));
        out.extend_from_slice(bytemuck::cast_slice(&self.records));
        out.extend_from_slice(bytemuck::cast_slice(&self.sh_rest));
        out
    }

    /// Inverse of [`Self::to_bytes`]; checks every length, never panics on garbage.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, CompactError> {
        let hsize = size_of::<CompactHeader>();
        if bytes.len() < hsize {
            return Err(CompactError::BadLength { what: "header", got: bytes.len(), expected: hsize });
        }
        let header: CompactHeader = bytemuck::pod_read_unaligned(&bytes[..hsize]);
        if header.magic != COMPACT_MAGIC {
            return Err(CompactError::BadMagic);
        }
        let n = header.count as usize;
        let rec_bytes = n.checked_mul(size_of::<CompactRecord>()).ok_or(CompactError::BadLength { what: "records", got: 0, expected: usize::MAX })?;
        let body = &bytes[hsize..];
        if body.len() < rec_bytes {
            return Err(CompactError::BadLength { what: "records", got: body.len(), expected: rec_bytes });
        }
        let records: Vec<CompactRecord> = body[..rec_bytes].chunks_exact(size_of::<CompactRecord>()).map(bytemuck::pod_read_unaligned).collect();
        let sh_rest: Vec<i8> = body[rec_bytes..].iter().map(|&b| b as i8).collect();
        check_parts(&header, records.len(), sh_rest.len())?;
        Ok(Self { header, records, sh_rest })
    }

    /// Encoded size in bytes.
    pub fn byte_len(&self) -> usize {
        size_of::<CompactHeader>() + self.records.len() * size_of::<CompactRecord>() + self.sh_rest.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Gaussian;

    fn sample(n: usize) -> Gaussians {
        let mut g = Gaussians::new(3).unwrap();
        for i in 0..n {
            let f = i as f32 * 0.1;
            let q = [0.9f32, 0.1 * f, -0.3, 0.2];
            let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
            let sh: Vec<[f32; 3]> = (0..16).map(|j| [0.3 - f * 0.01 * j as f32, 0.05 * j as f32 - 0.4, f]).collect();
            g.push(Gaussian { position: [f, -f, 3.0 + f], rotation: q.map(|v| v / norm), log_scale: [-3.0, -2.5, -4.0 + f], opacity_logit: 2.0 - f }, &sh);
        }
        g
    }

    #[test]
    fn round_trip_is_close() {
        let g = sample(20);
        let c = encode_compact(&g, 3);
        assert_eq!(size_of::<CompactRecord>(), 36);
        assert_eq!(c.byte_len(), 32 + 20 * (36 + 45));
        let back = decode_compact(&CompactGaussians::from_bytes(&c.to_bytes()).unwrap()).unwrap();
        for i in 0..g.len() {
            assert_eq!(back.positions[i], g.positions[i]);
            for a in 0..4 {
                assert!((back.rotations[i][a] - g.rotations[i][a]).abs() < 1e-4);
            }
            for a in 0..3 {
                assert!((back.log_scales[i][a] - g.log_scales[i][a]).abs() < 4e-3);
            }
            for (x, y) in back.sh_of(i).iter().zip(g.sh_of(i)) {
                for ch in 0..3 {
                    assert!((x[ch] - y[ch]).abs() < 0.01, "{x:?} {y:?}");
                }
            }
        }
    }

    #[test]
    fn decoding_up_to_a_degree_keeps_the_lower_bands_as_stored() {
        let c = encode_compact(&sample(20), 3);
        let full = decode_compact(&c).unwrap();
        for max in 0..=3u8 {
            let part = decode_compact_up_to(&c, max).unwrap();
            assert_eq!(part.sh_degree, max);
            assert_eq!(
                (part.positions.clone(), part.log_scales.clone(), part.opacity_logits.clone()),
                (full.positions.clone(), full.log_scales.clone(), full.opacity_logits.clone())
            );
            for i in 0..full.len() {
                assert_eq!(part.sh_of(i), &full.sh_of(i)[..sh_coeffs(max)], "Gaussian {i}, degree {max}");
            }
        }
        assert_eq!(decode_compact_up_to(&encode_compact(&sample(3), 1), 3).unwrap().sh_degree, 1, "never above the stored degree");
    }

    #[test]
    fn lower_degree_drops_rest() {
        let c = encode_compact(&sample(3), 1);
        assert_eq!(c.header.sh_degree, 1);
        assert_eq!(c.sh_rest.len(), 3 * 9);
        assert_eq!(decode_compact(&c).unwrap().sh_degree, 1);
    }

    #[test]
    fn garbage_is_an_error() {
        let bytes = encode_compact(&sample(4), 2).to_bytes();
        assert!(matches!(CompactGaussians::from_bytes(&bytes[..10]), Err(CompactError::BadLength { .. })));
        assert!(matches!(CompactGaussians::from_bytes(&bytes[..bytes.len() - 1]), Err(CompactError::BadLength { what: "SH rest", .. })));
        let mut bad = bytes.clone();
        bad[0] = b'X';
        assert_eq!(CompactGaussians::from_bytes(&bad), Err(CompactError::BadMagic));
        let mut bad = bytes.clone();
        bad[4] = 9;
        assert_eq!(CompactGaussians::from_bytes(&bad), Err(CompactError::UnsupportedVersion(9)));
        let mut bad = bytes;
        bad[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(CompactGaussians::from_bytes(&bad).is_err());
    }
}
