//! The retrieval model a bundle carries: vocabulary + PCA, and its byte form.
//!
//! Bytes (little-endian): magic `PVLD`, u32 version (1), u32 local_dim, u32 clusters,
//! u32 output_dim, u32 rank, u32 flags (bit 0: whitened), u32 reserved, then f32 arrays:
//! centroids (clusters x local_dim), mean (clusters * local_dim), projection
//! (output_dim x clusters * local_dim).

use crate::{Pca, Result, RetrievalError, Vocabulary, check_rows, vlad};

pub const MAGIC: [u8; 4] = *b"PVLD";
pub const VERSION: u32 = 1;
const HEADER: usize = 32;

/// Vocabulary + PCA: local descriptors in, one unit global descriptor out.
#[derive(Debug, Clone, PartialEq)]
pub struct VladModel {
    pub vocabulary: Vocabulary,
    pub pca: Pca,
    pub whitened: bool,
}

impl VladModel {
    pub fn local_dim(&self) -> usize {
        self.vocabulary.dim
    }
    pub fn output_dim(&self) -> usize {
        self.pca.output_dim
    }

    /// The raw VLAD vector of one image's local descriptors (rows of `local_dim`).
    pub fn vlad(&self, local: &[f32]) -> Result<Vec<f32>> {
        vlad::aggregate(&self.vocabulary, local)
    }

    /// The global descriptor of one image's local descriptors.
    pub fn describe(&self, local: &[f32]) -> Result<Vec<f32>> {
        self.pca.project(&self.vlad(local)?)
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(HEADER + 4 * (self.vocabulary.centroids.len() + self.pca.mean.len() + self.pca.projection.len()));
        out.extend_from_slice(&MAGIC);
        for v in [VERSION, self.vocabulary.dim as u32, self.vocabulary.len() as u32, self.pca.output_dim as u32, self.pca.rank as u32, self.whitened as u32, 0]
        {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for a in [&self.vocabulary.centroids, &self.pca.mean, &self.pca.projection] {
            for x in a.iter() {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        out
    }

    /// Parses and checks [`to_bytes`](Self::to_bytes) output; never panics on damaged input.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let bad = |m: String| RetrievalError::BadModel(m);
        if bytes.len() < HEADER || bytes[..4] != MAGIC {
            return Err(bad("not a PVLD retrieval model".into()));
        }
        let u = |i: usize| u32::from_le_bytes(bytes[4 + 4 * i..8 + 4 * i].try_into().expect("4 bytes")) as usize;
        let (version, dim, k, out_dim, rank, flags) = (u(0), u(1), u(2), u(3), u(4), u(5));
        if version != VERSION as usize {
            return Err(bad(format!("version {version}, this reader knows {VERSION}")));
        }
        if dim == 0 || k == 0 || out_dim == 0 || rank > out_dim {
            return Err(bad(format!("bad sizes (local_dim {dim}, clusters {k}, output_dim {out_dim}, rank {rank})")));
        }
        let in_dim = dim.checked_mul(k).ok_or_else(|| bad("sizes overflow".into()))?;
        let floats = in_dim.checked_mul(out_dim).and_then(|p| p.checked_add(2 * in_dim)).ok_or_else(|| bad("sizes overflow".into()))?;
        if Some(bytes.len()) != floats.checked_mul(4).and_then(|b| b.checked_add(HEADER)) {
            return Err(bad(format!("{} bytes, sizes need {} floats after the header", bytes.len(), floats)));
        }
        let all: Vec<f32> = bytes[HEADER..].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect();
        check_rows("retrieval model", &all, 1)?;
        let (centroids, rest) = all.split_at(in_dim);
        let (mean, projection) = rest.split_at(in_dim);
        Ok(Self {
            vocabulary: Vocabulary { dim, centroids: centroids.to_vec() },
            pca: Pca { input_dim: in_dim, output_dim: out_dim, rank, mean: mean.to_vec(), projection: projection.to_vec(), eigenvalues: Vec::new() },
            whitened: flags & 1 == 1,
        })
    }
}
