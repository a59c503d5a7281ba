//! Product quantisation of local descriptors (Jégou et al., "Product quantization for nearest
//! neighbor search", TPAMI 2011): a `dim`-d row is cut into `m` sub-vectors of `dim / m`
//! values, each stored as the index (one byte) of its nearest of 256 centroids learnt on the
//! site's own descriptors. `m` bytes per row instead of `2 dim` (f16). Decoding concatenates
//! the centroids and re-normalises to unit length (ALIKED descriptors are unit vectors, which
//! is what LightGlue and the mutual-NN matcher expect).

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rayon::prelude::*;

use crate::{Result, RetrievalError, check_rows};

/// Centroids per sub-space (one byte per code).
pub const CENTROIDS: usize = 256;

/// A trained product quantiser: `m` sub-spaces x [`CENTROIDS`] centroids x `dim / m` values.
#[derive(Debug, Clone, PartialEq)]
pub struct ProductQuantiser {
    dim: usize,
    m: usize,
    /// Sub-space major: `centroids[(s * CENTROIDS + c) * sub + j]`.
    centroids: Vec<f32>,
}

/// Training settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PqOptions {
    /// Rows sampled for training at most (evenly spread).
    pub max_samples: usize,
    /// Lloyd iterations per sub-space.
    pub iterations: usize,
    pub seed: u64,
}

impl Default for PqOptions {
    fn default() -> Self {
        Self { max_samples: 20_000, iterations: 12, seed: 7 }
    }
}

impl ProductQuantiser {
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Bytes per encoded row.
    pub fn m(&self) -> usize {
        self.m
    }
    fn sub(&self) -> usize {
        self.dim / self.m
    }

    /// Learns `m` codebooks on `data` (rows of `dim`); `m` must divide `dim`.
    pub fn train(data: &[f32], dim: usize, m: usize, opts: &PqOptions) -> Result<Self> {
        let n = check_rows("pq training rows", data, dim)?;
        if m == 0 || !dim.is_multiple_of(m) {
            return Err(RetrievalError::BadLength { what: "pq sub-spaces", len: dim, dim: m.max(1) });
        }
        if n == 0 {
            return Err(RetrievalError::TooFew { what: "pq training rows", need: 1, got: 0 });
        }
        let sample = crate::kmeans::subsample(data, dim, opts.max_samples.max(CENTROIDS));
        let ns = sample.len() / dim;
        let sub = dim / m;
        let centroids: Vec<Vec<f32>> = (0..m)
            .into_par_iter()
            .map(|s| {
                let x: Vec<f32> = (0..ns).flat_map(|i| sample[i * dim + s * sub..i * dim + (s + 1) * sub].iter().copied()).collect();
                lloyd(&x, sub, opts.iterations, opts.seed.wrapping_add(s as u64))
            })
            .collect();
        Ok(Self { dim, m, centroids: centroids.concat() })
    }

    /// Codes of `rows` (rows of `dim`): `m` bytes per row.
    pub fn encode(&self, rows: &[f32]) -> Result<Vec<u8>> {
        let n = check_rows("pq rows", rows, self.dim)?;
        let sub = self.sub();
        let mut out = vec![0u8; n * self.m];
        out.par_chunks_mut(self.m).zip(rows.par_chunks(self.dim)).for_each(|(code, row)| {
            for (s, c) in code.iter_mut().enumerate() {
                *c = nearest(&self.centroids[s * CENTROIDS * sub..(s + 1) * CENTROIDS * sub], &row[s * sub..(s + 1) * sub], sub).0 as u8;
            }
        });
        Ok(out)
    }

    /// Rows decoded from `codes` (`m` bytes each), unit length.
    pub fn decode(&self, codes: &[u8]) -> Result<Vec<f32>> {
        if !codes.len().is_multiple_of(self.m) {
            return Err(RetrievalError::BadLength { what: "pq codes", len: codes.len(), dim: self.m });
        }
        let sub = self.sub();
        let mut out = Vec::with_capacity(codes.len() / self.m * self.dim);
        for code in codes.chunks_exact(self.m) {
            let start = out.len();
            for (s, &c) in code.iter().enumerate() {
                let o = (s * CENTROIDS + c as usize) * sub;
                out.extend_from_slice(&self.centroids[o..o + sub]);
            }
            let row = &mut out[start..];
            let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
            if norm > 0.0 {
                row.iter_mut().for_each(|v| *v /= norm);
            }
        }
        Ok(out)
    }

    /// The codebook as stored in the bundle (f32 values, sub-space major).
    pub fn codebook(&self) -> &[f32] {
        &self.centroids
    }

    /// A quantiser from a stored codebook of `m` sub-spaces for `dim`-d rows; the length must
    /// be `m x 256 x dim / m` finite values.
    pub fn from_codebook(codebook: &[f32], dim: usize, m: usize) -> Result<Self> {
        if m == 0 || !dim.is_multiple_of(m) || codebook.len() != CENTROIDS * dim {
            return Err(RetrievalError::BadModel(format!(
                "pq codebook of {} values does not hold {m} sub-spaces x {CENTROIDS} centroids of {dim}-d rows",
                codebook.len()
            )));
        }
        if codebook.iter().any(|v| !v.is_finite()) {
            return Err(RetrievalError::NonFinite("pq codebook"));
        }
        Ok(Self { dim, m, centroids: codebook.to_vec() })
    }
}

/// Index and squared distance of the nearest of the `centroids` (rows of `sub`) to `x`.
fn nearest(centroids: &[f32], x: &[f32], sub: usize) -> (usize, f32) {
    let mut best = (0, f32::INFINITY);
    for (c, row) in centroids.chunks_exact(sub).enumerate() {
        let d: f32 = row.iter().zip(x).map(|(a, b)| (a - b) * (a - b)).sum();
        if d < best.1 {
            best = (c, d);
        }
    }
    best
}

/// Plain k-means with [`CENTROIDS`] centres on rows of `sub`; empty clusters are re-seeded
/// from the row farthest from its centre.
fn lloyd(x: &[f32], sub: usize, iterations: usize, seed: u64) -> Vec<f32> {
    let n = x.len() / sub;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(&mut rng);
    // Fewer rows than centres (a tiny map): some centres start (and stay) equal.
    let mut c: Vec<f32> = (0..CENTROIDS).map(|k| idx[k % n]).flat_map(|i| x[i * sub..(i + 1) * sub].iter().copied()).collect();
    let mut assign = vec![(0usize, 0f32); n];
    for _ in 0..iterations {
        for (i, a) in assign.iter_mut().enumerate() {
            *a = nearest(&c, &x[i * sub..(i + 1) * sub], sub);
        }
        let mut sum = vec![0f64; CENTROIDS * sub];
        let mut count = vec![0usize; CENTROIDS];
        for (i, &(k, _)) in assign.iter().enumerate() {
            count[k] += 1;
            for j in 0..sub {
                sum[k * sub + j] += x[i * sub + j] as f64;
            }
        }
        for k in 0..CENTROIDS {
            if count[k] > 0 {
                for j in 0..sub {
                    c[k * sub + j] = (sum[k * sub + j] / count[k] as f64) as f32;
                }
            } else {
                let far = (0..n).max_by(|&a, &b| assign[a].1.total_cmp(&assign[b].1)).unwrap_or(0);
                c[k * sub..(k + 1) * sub].copy_from_slice(&x[far * sub..(far + 1) * sub]);
                assign[far].1 = 0.0;
            }
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn unit_rows(n: usize, dim: usize, seed: u64) -> Vec<f32> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut v: Vec<f32> = (0..n * dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        for r in v.chunks_exact_mut(dim) {
            let s = r.iter().map(|x| x * x).sum::<f32>().sqrt();
            r.iter_mut().for_each(|x| *x /= s);
        }
        v
    }

    #[test]
    fn codes_decode_close_to_the_rows_and_the_codebook_round_trips() {
        let dim = 16;
        let rows = unit_rows(2000, dim, 1);
        let pq = ProductQuantiser::train(&rows, dim, 8, &PqOptions::default()).unwrap();
        let codes = pq.encode(&rows).unwrap();
        assert_eq!(codes.len(), 2000 * 8);
        let back = pq.decode(&codes).unwrap();
        let cos: f32 = rows.chunks_exact(dim).zip(back.chunks_exact(dim)).map(|(a, b)| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>()).sum::<f32>() / 2000.0;
        // 2-d sub-spaces with 256 centroids: a close reconstruction.
        assert!(cos > 0.97, "mean cosine {cos}");
        for r in back.chunks_exact(dim) {
            assert!((r.iter().map(|x| x * x).sum::<f32>() - 1.0).abs() < 1e-4);
        }
        let again = ProductQuantiser::from_codebook(pq.codebook(), dim, 8).unwrap();
        assert_eq!(again.decode(&codes).unwrap(), back);
    }

    #[test]
    fn bad_shapes_are_refused() {
        let rows = unit_rows(300, 16, 2);
        assert!(ProductQuantiser::train(&rows, 16, 5, &PqOptions::default()).is_err());
        assert!(ProductQuantiser::train(&[], 16, 8, &PqOptions::default()).is_err());
        // Fewer rows than centroids (a tiny map) still trains, and codes decode exactly.
        let few = ProductQuantiser::train(&rows[..16 * 100], 16, 8, &PqOptions::default()).unwrap();
        let back = few.decode(&few.encode(&rows[..16 * 100]).unwrap()).unwrap();
        for (a, b) in rows[..1600].iter().zip(&back) {
            assert!((a - b).abs() < 1e-5);
        }
        assert!(ProductQuantiser::from_codebook(&[0.0; 10], 16, 8).is_err());
        assert!(ProductQuantiser::from_codebook(&vec![f32::NAN; 256 * 16], 16, 8).is_err());
        let pq = ProductQuantiser::train(&rows, 16, 8, &PqOptions::default()).unwrap();
        assert!(pq.decode(&[0u8; 7]).is_err());
    }
}

/// How a local-descriptor section is encoded: scalar rows ([`crate::Encoding`]) or product
/// quantised (`pq<m>`, with a codebook section beside it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LocalEncoding {
    Rows(crate::Encoding),
    /// `m` bytes per row.
    Pq(usize),
}

impl LocalEncoding {
    /// `f32`, `f16`, `i8` or `pq<m>` (m in 1..=256).
    pub fn from_label(s: &str) -> Option<Self> {
        if let Some(e) = crate::Encoding::from_label(s) {
            return Some(Self::Rows(e));
        }
        let m: usize = s.strip_prefix("pq")?.parse().ok()?;
        (1..=256).contains(&m).then_some(Self::Pq(m))
    }
    pub fn label(&self) -> String {
        match self {
            Self::Rows(e) => e.label().to_string(),
            Self::Pq(m) => format!("pq{m}"),
        }
    }
    /// Bytes per row of `dim` values.
    pub fn row_bytes(&self, dim: usize) -> usize {
        match self {
            Self::Rows(e) => e.bytes_per_value() * dim,
            Self::Pq(m) => *m,
        }
    }
}

impl serde::Serialize for LocalEncoding {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(&self.label())
    }
}

impl<'de> serde::Deserialize<'de> for LocalEncoding {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::from_label(&s).ok_or_else(|| serde::de::Error::custom(format!("unknown local-descriptor encoding {s:?} (f32, f16, i8 or pq<m>)")))
    }
}
