//! The INRIA / gsplat 3DGS PLY layout.
//!
//! Binary little-endian, one `vertex` element with float properties: `x y z`, optional
//! `nx ny nz`, `f_dc_0..2`, `f_rest_0..` (channel-major: all red coefficients, then green, then
//! blue), `opacity` (logit), `scale_0..2` (log), `rot_0..3` (quaternion, w first). The SH degree
//! follows from the number of `f_rest_*` fields (0, 9, 24 or 45).

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use crate::{Gaussians, GaussiansError, sh_coeffs};

/// Why a PLY file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    /// The file does not start with a PLY header.
    #[error("not a PLY file (missing 'ply' magic line)")]
    NotPly,
    /// The header has no `end_header` line or a line it cannot parse.
    #[error("bad PLY header: {0}")]
    BadHeader(String),
    /// The data format is ascii or big-endian; only binary_little_endian is read.
    #[error("PLY format '{0}' is not supported (only binary_little_endian 1.0)")]
    UnsupportedFormat(String),
    /// There is no vertex element, or it is not the first element.
    #[error("PLY has no vertex element as its first element")]
    NoVertexElement,
    /// A property type that a Gaussian PLY never uses (list properties, unknown names).
    #[error("PLY property '{name}' has unsupported type '{ty}'")]
    UnsupportedProperty { name: String, ty: String },
    /// A field that every Gaussian PLY needs is missing.
    #[error("PLY lacks the field '{0}' (not a 3DGS PLY?)")]
    MissingField(String),
    /// The `f_rest_*` count is not 0, 9, 24 or 45.
    #[error("PLY has {0} f_rest fields; expected 0, 9, 24 or 45 (SH degree 0..3)")]
    BadRestCount(usize),
    /// The file ends before `count` vertices.
    #[error("PLY data truncated: header says {expected} vertices, file holds {got}")]
    Truncated { expected: usize, got: usize },
    /// The values read are not a valid set of Gaussians (NaN, zero quaternion).
    #[error("PLY content invalid: {0}")]
    Invalid(#[from] GaussiansError),
}

#[derive(Clone, Copy)]
enum Scalar {
    F32,
    F64,
    Other(usize),
}

impl Scalar {
    fn parse(ty: &str) -> Option<Self> {
        Some(match ty {
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            "char" | "uchar" | "int8" | "uint8" => Self::Other(1),
            "short" | "ushort" | "int16" | "uint16" => Self::Other(2),
            "int" | "uint" | "int32" | "uint32" => Self::Other(4),
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Self::F32 => 4,
            Self::F64 => 8,
            Self::Other(n) => n,
        }
    }
}

/// Reads a 3DGS PLY file.
pub fn read_ply(path: &Path) -> Result<Gaussians, PlyError> {
    let bytes = std::fs::read(path).map_err(|source| PlyError::Io { path: path.display().to_string(), source })?;
    read_ply_bytes(&bytes)
}

/// Reads a 3DGS PLY from memory; quaternions come back normalised.
pub fn read_ply_bytes(bytes: &[u8]) -> Result<Gaussians, PlyError> {
    if !bytes.starts_with(b"ply\n") && !bytes.starts_with(b"ply\r\n") {
        return Err(PlyError::NotPly);
    }
    let end = find(bytes, b"end_header").ok_or_else(|| PlyError::BadHeader("no end_header".into()))?;
    let data_start = match bytes[end + 10..].iter().position(|&b| b == b'\n') {
        Some(p) => end + 10 + p + 1,
        None => return Err(PlyError::BadHeader("nothing after end_header".into())),
    };
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| PlyError::BadHeader("header is not text".into()))?;

    let mut count = None;
    let mut in_vertex = false;
    let mut seen_element = false;
    let mut props: Vec<(String, Scalar)> = Vec::new();
    for line in header.lines().skip(1) {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", fmt, ver] => {
                if *fmt != "binary_little_endian" || *ver != "1.0" {
                    return Err(PlyError::UnsupportedFormat(format!("{fmt} {ver}")));
                }
            }
            ["format", ..] => return Err(PlyError::BadHeader(line.into())),
            ["element", name, n] => {
                if !seen_element && *name != "vertex" {
                    return Err(PlyError::NoVertexElement);
                }
                in_vertex = *name == "vertex" && !seen_element;
                seen_element = true;
                if in_vertex {
                    count = Some(n.parse::<usize>().map_err(|_| PlyError::BadHeader(line.into()))?);
                }
            }
            ["property", "list", .., name] if in_vertex => {
                return Err(PlyError::UnsupportedProperty { name: (*name).into(), ty: "list".into() });
            }
            ["property", ty, name] if in_vertex => {
                let s = Scalar::parse(ty).ok_or_else(|| PlyError::UnsupportedProperty { name: (*name).into(), ty: (*ty).into() })?;
                props.push(((*name).into(), s));
            }
            ["property", ..] => {}
            _ => return Err(PlyError::BadHeader(line.into())),
        }
    }
    let count = count.ok_or(PlyError::NoVertexElement)?;

    let mut offsets: HashMap<&str, (usize, Scalar)> = HashMap::new();
    let mut stride = 0;
    for (name, s) in &props {
        offsets.insert(name.as_str(), (stride, *s));
        stride += s.size();
    }
    let field = |name: &str| -> Result<(usize, Scalar), PlyError> {
        match offsets.get(name) {
            Some(&(o, s @ (Scalar::F32 | Scalar::F64))) => Ok((o, s)),
            Some(_) => Err(PlyError::UnsupportedProperty { name: name.into(), ty: "integer".into() }),
            None => Err(PlyError::MissingField(name.into())),
        }
    };
    let names = |prefix: &str, n: usize| (0..n).map(|i| format!("{prefix}{i}")).collect::<Vec<_>>();
    let pos = ["x", "y", "z"].map(&field);
    let dc = names("f_dc_", 3).iter().map(|n| field(n)).collect::<Result<Vec<_>, _>>()?;
    let opacity = field("opacity")?;
    let scale = names("scale_", 3).iter().map(|n| field(n)).collect::<Result<Vec<_>, _>>()?;
    let rot = names("rot_", 4).iter().map(|n| field(n)).collect::<Result<Vec<_>, _>>()?;
    let pos = pos.into_iter().collect::<Result<Vec<_>, _>>()?;
    let n_rest = props.iter().filter(|(n, _)| n.starts_with("f_rest_")).count();
    let degree = match n_rest {
        0 => 0,
        9 => 1,
        24 => 2,
        45 => 3,
        n => return Err(PlyError::BadRestCount(n)),
    };
    let rest = names("f_rest_", n_rest).iter().map(|n| field(n)).collect::<Result<Vec<_>, _>>()?;

    let data = &bytes[data_start..];
    let available = data.len().checked_div(stride).unwrap_or(0);
    if available < count {
        return Err(PlyError::Truncated { expected: count, got: available });
    }
    let k = sh_coeffs(degree);
    let per_channel = k - 1;
    let mut g = Gaussians::new(degree)?;
    g.positions.reserve(count);
    g.sh.reserve(count * k);
    for i in 0..count {
        let rec = &data[i * stride..(i + 1) * stride];
        let get = |(o, s): (usize, Scalar)| -> f32 {
            match s {
                Scalar::F64 => f64::from_le_bytes(rec[o..o + 8].try_into().expect("8 bytes")) as f32,
                _ => f32::from_le_bytes(rec[o..o + 4].try_into().expect("4 bytes")),
            }
        };
        g.positions.push([get(pos[0]), get(pos[1]), get(pos[2])]);
        g.rotations.push([get(rot[0]), get(rot[1]), get(rot[2]), get(rot[3])]);
        g.log_scales.push([get(scale[0]), get(scale[1]), get(scale[2])]);
        g.opacity_logits.push(get(opacity));
        g.sh.push([get(dc[0]), get(dc[1]), get(dc[2])]);
        for j in 0..per_channel {
            g.sh.push(std::array::from_fn(|c| get(rest[c * per_channel + j])));
        }
    }
    g.validate()?;
    Ok(g)
}

/// Writes the INRIA layout (with zero normals, as the reference trainer does).
pub fn write_ply_bytes(g: &Gaussians) -> Vec<u8> {
    let k = g.coeffs();
    let per_channel = k - 1;
    let mut names: Vec<String> = ["x", "y", "z", "nx", "ny", "nz"].map(String::from).to_vec();
    names.extend((0..3).map(|i| format!("f_dc_{i}")));
    names.extend((0..3 * per_channel).map(|i| format!("f_rest_{i}")));
    names.push("opacity".into());
    names.extend((0..3).map(|i| format!("scale_{i}")));
    names.extend((0..4).map(|i| format!("rot_{i}")));
    let mut out = Vec::with_capacity(256 + g.len() * names.len() * 4);
    out.extend_from_slice(format!("ply\nformat binary_little_endian 1.0\nelement vertex {}\n", g.len()).as_bytes());
    for n in &names {
        out.extend_from_slice(format!("property float {n}\n").as_bytes());
    }
    out.extend_from_slice(b"end_header\n");
    for i in 0..g.len() {
        let sh = g.sh_of(i);
        let mut put = |v: f32| out.extend_from_slice(&v.to_le_bytes());
        g.positions[i].iter().for_each(|&v| put(v));
        (0..3).for_each(|_| put(0.0));
        sh[0].iter().for_each(|&v| put(v));
        for c in 0..3 {
            for coeff in &sh[1..] {
                put(coeff[c]);
            }
        }
        put(g.opacity_logits[i]);
        g.log_scales[i].iter().for_each(|&v| put(v));
        g.rotations[i].iter().for_each(|&v| put(v));
    }
    out
}

/// Writes a 3DGS PLY file (through a temporary file and a rename).
pub fn write_ply(g: &Gaussians, path: &Path) -> Result<(), PlyError> {
    let io = |source| PlyError::Io { path: path.display().to_string(), source };
    let tmp = path.with_extension("ply.tmp");
    let mut f = std::fs::File::create(&tmp).map_err(io)?;
    f.write_all(&write_ply_bytes(g)).map_err(io)?;
    f.sync_all().map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

fn find(haystack: &[u8], needle: &[u8]) -> Option<usize> {
    haystack.windows(needle.len()).position(|w| w == needle)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Gaussian;

    fn sample(degree: u8, n: usize) -> Gaussians {
        let mut g = Gaussians::new(degree).unwrap();
        for i in 0..n {
            let f = i as f32;
            let sh: Vec<[f32; 3]> = (0..sh_coeffs(degree)).map(|j| [f + j as f32, -f, 0.5 * j as f32]).collect();
            g.push(Gaussian { position: [f, 2.0 * f, -f], rotation: [0.5, 0.5, 0.5, 0.5], log_scale: [-1.0, -2.0, -3.0], opacity_logit: f - 1.0 }, &sh);
        }
        g
    }

    #[test]
    fn round_trip_every_degree() {
        for d in 0..=3 {
            let g = sample(d, 5);
            let back = read_ply_bytes(&write_ply_bytes(&g)).unwrap();
            assert_eq!(back, g, "degree {d}");
        }
    }

    #[test]
    fn rest_is_channel_major() {
        let g = sample(1, 1);
        let bytes = write_ply_bytes(&g);
        let header_end = find(&bytes, b"end_header\n").unwrap() + 11;
        let floats: Vec<f32> = bytes[header_end..].chunks(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
        // x y z nx ny nz dc0 dc1 dc2 then f_rest_0..2 = red of coefficients 1..3.
        assert_eq!(&floats[9..12], &[g.sh[1][0], g.sh[2][0], g.sh[3][0]]);
        assert_eq!(&floats[12..15], &[g.sh[1][1], g.sh[2][1], g.sh[3][1]]);
    }

    #[test]
    fn clear_errors() {
        let mut bytes = write_ply_bytes(&sample(0, 2));
        assert!(matches!(read_ply_bytes(b"garbage"), Err(PlyError::NotPly)));
        let ascii = String::from_utf8_lossy(&bytes).replace("binary_little_endian", "ascii").into_bytes();
        assert!(matches!(read_ply_bytes(&ascii), Err(PlyError::UnsupportedFormat(_))));
        let be = String::from_utf8_lossy(&bytes).replace("binary_little_endian", "binary_big_endian").into_bytes();
        assert!(matches!(read_ply_bytes(&be), Err(PlyError::UnsupportedFormat(_))));
        let no_opacity = String::from_utf8_lossy(&bytes).replace("property float opacity", "property float opacityx").into_bytes();
        let e = read_ply_bytes(&no_opacity).unwrap_err();
        assert_eq!(e.to_string(), "PLY lacks the field 'opacity' (not a 3DGS PLY?)");
        bytes.truncate(bytes.len() - 4);
        assert!(matches!(read_ply_bytes(&bytes), Err(PlyError::Truncated { expected: 2, got: 1 })));
        let e = read_ply(Path::new("/nonexistent/x.ply")).unwrap_err();
        assert!(e.to_string().starts_with("/nonexistent/x.ply:"));
    }

    #[test]
    fn nan_is_reported_not_loaded() {
        let mut g = sample(0, 3);
        g.opacity_logits[2] = f32::NAN;
        let e = read_ply_bytes(&write_ply_bytes(&g)).unwrap_err();
        assert!(matches!(e, PlyError::Invalid(GaussiansError::NonFinite { index: 2, what: "opacity" })), "{e}");
    }

    #[test]
    fn file_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("g.ply");
        let g = sample(3, 4);
        write_ply(&g, &p).unwrap();
        assert_eq!(read_ply(&p).unwrap(), g);
    }
}
