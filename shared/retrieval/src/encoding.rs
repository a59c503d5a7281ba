//! Row encodings of descriptors in a bundle and exact top-k search over them.
//!
//! - `f32`: as is.
//! - `f16`: IEEE half per value (unit vectors lose ~1e-3 relative per value).
//! - `i8`: `q = round(127 * x)` clamped, value = `q / 127`: for unit-length descriptors, whose
//!   values lie in [-1, 1].
//!
//! Search is a dot product against every row (descriptors are unit length, so this ranks by
//! cosine), rows contiguous in memory, the k best kept in a small sorted buffer.

use half::f16;
use half::slice::HalfFloatSliceExt;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{Result, RetrievalError, check_rows};

/// How descriptor rows are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Encoding {
    F32,
    F16,
    I8,
}

impl Encoding {
    pub fn bytes_per_value(self) -> usize {
        match self {
            Self::F32 => 4,
            Self::F16 => 2,
            Self::I8 => 1,
        }
    }
    /// Short label used in section names (`vlad:f16`).
    pub fn label(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::F16 => "f16",
            Self::I8 => "i8",
        }
    }
    pub fn from_label(s: &str) -> Option<Self> {
        [Self::F32, Self::F16, Self::I8].into_iter().find(|e| e.label() == s)
    }
}

/// Encodes rows of `dim` as little-endian bytes.
pub fn encode_rows(values: &[f32], enc: Encoding) -> Vec<u8> {
    match enc {
        Encoding::F32 => values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        Encoding::F16 => values.iter().flat_map(|v| f16::from_f32(*v).to_le_bytes()).collect(),
        Encoding::I8 => values.iter().map(|v| ((v * 127.0).round().clamp(-127.0, 127.0) as i8) as u8).collect(),
    }
}

/// Decodes bytes written by [`encode_rows`].
pub fn decode_rows(bytes: &[u8], enc: Encoding) -> Result<Vec<f32>> {
    let b = enc.bytes_per_value();
    if !bytes.len().is_multiple_of(b) {
        return Err(RetrievalError::BadLength { what: "encoded rows", len: bytes.len(), dim: b });
    }
    Ok(match enc {
        Encoding::F32 => bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
        Encoding::F16 => bytes.chunks_exact(2).map(|c| f16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
        Encoding::I8 => bytes.iter().map(|&q| q as i8 as f32 / 127.0).collect(),
    })
}

/// One search result: row index and similarity (dot product).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub index: usize,
    pub score: f32,
}

/// The `k` rows of `db` (rows of `query.len()`, encoded as `enc`) with the largest dot product
/// with `query`, best first; ties go to the lower index.
pub fn top_k(db: &[u8], enc: Encoding, query: &[f32], k: usize) -> Result<Vec<Hit>> {
    top_k_where(db, enc, query, k, |_| true)
}

/// [`top_k`] over the rows for which `keep(row index)` holds (e.g. the views a pose prior
/// allows); the other rows are skipped without being scored.
pub fn top_k_where(db: &[u8], enc: Encoding, query: &[f32], k: usize, keep: impl Fn(usize) -> bool + Sync) -> Result<Vec<Hit>> {
    let [best, _] = top_k_per_class(db, enc, query, [k, 0], |i| keep(i).then_some(0))?;
    Ok(best)
}

/// The best `ks[c]` rows of each class `c` in one scan of `db`: `class(row index)` is 0, 1 or
/// None (skipped unscored). Each list is [`top_k_where`] over its class, hit for hit (the
/// same scores, the same ties): a site's keyframes and renders are ranked apart without
/// reading its 29k descriptors twice.
pub fn top_k_per_class(db: &[u8], enc: Encoding, query: &[f32], ks: [usize; 2], class: impl Fn(usize) -> Option<usize> + Sync) -> Result<[Vec<Hit>; 2]> {
    let dim = query.len();
    check_rows("query", query, dim.max(1))?;
    let row_bytes = dim * enc.bytes_per_value();
    if dim == 0 || !db.len().is_multiple_of(row_bytes) {
        return Err(RetrievalError::BadLength { what: "descriptor rows", len: db.len(), dim: row_bytes.max(1) });
    }
    // No more hits than rows: a huge k must not size a buffer (k = 1e12 aborted on allocation).
    let ks = ks.map(|k| k.min(db.len() / row_bytes));
    if ks == [0, 0] {
        return Ok([Vec::new(), Vec::new()]);
    }
    // Rows in blocks, each block's best merged: parallel without sharing state.
    let block = 4096;
    let partial: Vec<[Vec<Hit>; 2]> = db
        .par_chunks(block * row_bytes)
        .enumerate()
        .map(|(b, chunk)| {
            let mut best: [Vec<Hit>; 2] = ks.map(|k| Vec::with_capacity(k.min(block) + 1));
            let mut values = vec![0.0f32; dim];
            for (i, row) in chunk.chunks_exact(row_bytes).enumerate() {
                let Some(c) = class(b * block + i).filter(|&c| c < 2 && ks[c] > 0) else { continue };
                let score = dot(row, enc, query, &mut values);
                push_best(&mut best[c], Hit { index: b * block + i, score }, ks[c]);
            }
            best
        })
        .collect();
    let mut best: [Vec<Hit>; 2] = ks.map(|k| Vec::with_capacity(k + 1));
    for lists in partial {
        for (c, list) in lists.into_iter().enumerate() {
            for h in list {
                push_best(&mut best[c], h, ks[c]);
            }
        }
    }
    Ok(best)
}

/// The dot product of one encoded row with `query`, summed in row order. An f16 row is widened
/// in bulk first (`half`'s slice conversion uses the CPU's F16C instructions where present;
/// the values are the same as one at a time), through `values`, the row's scratch.
fn dot(row: &[u8], enc: Encoding, query: &[f32], values: &mut [f32]) -> f32 {
    match enc {
        Encoding::F32 => row.chunks_exact(4).zip(query).map(|(c, q)| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) * q).sum(),
        Encoding::F16 => match bytemuck::try_cast_slice::<u8, f16>(row) {
            Ok(halves) if cfg!(target_endian = "little") => {
                halves.convert_to_f32_slice(values);
                values.iter().zip(query).map(|(v, q)| v * q).sum()
            }
            // A row off its 2-byte alignment (bundle sections are 64-aligned; a caller's
            // buffer may not be).
            _ => row.chunks_exact(2).zip(query).map(|(c, q)| f16::from_le_bytes([c[0], c[1]]).to_f32() * q).sum(),
        },
        Encoding::I8 => row.iter().zip(query).map(|(&c, q)| (c as i8) as f32 * q).sum::<f32>() / 127.0,
    }
}

fn push_best(best: &mut Vec<Hit>, h: Hit, k: usize) {
    if best.len() == k && !better(&h, best.last().expect("k > 0")) {
        return;
    }
    let at = best.partition_point(|b| better(b, &h));
    best.insert(at, h);
    best.truncate(k);
}

fn better(a: &Hit, b: &Hit) -> bool {
    a.score > b.score || (a.score == b.score && a.index < b.index)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn one_scan_per_class_gives_each_class_its_own_top_k_for_every_encoding_and_alignment() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (n, dim) = (9000, 32);
        let values: Vec<f32> = (0..n * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let query: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let class = |i: usize| match i % 3 {
            0 => None,
            1 => Some(0),
            _ => Some(1),
        };
        for enc in [Encoding::F32, Encoding::F16, Encoding::I8] {
            let bytes = encode_rows(&values, enc);
            // The same rows one byte off their alignment: f16 rows take the one-at-a-time path.
            let mut shifted = vec![0u8; bytes.len() + 1];
            shifted[1..].copy_from_slice(&bytes);
            for db in [&bytes[..], &shifted[1..]] {
                let [a, b] = top_k_per_class(db, enc, &query, [7, 5], class).unwrap();
                assert_eq!(a, top_k_where(db, enc, &query, 7, |i| class(i) == Some(0)).unwrap(), "{enc:?}");
                assert_eq!(b, top_k_where(db, enc, &query, 5, |i| class(i) == Some(1)).unwrap(), "{enc:?}");
                assert!(a.iter().all(|h| h.index % 3 == 1) && b.iter().all(|h| h.index % 3 == 2) && (a.len(), b.len()) == (7, 5));
                // Every row decoded and scored by hand agrees with the scan's best.
                let decoded = decode_rows(db, enc).unwrap();
                let score = |r: usize| decoded[r * dim..(r + 1) * dim].iter().zip(&query).map(|(v, q)| v * q).sum::<f32>();
                let best = (0..n).filter(|&r| r % 3 == 2).max_by(|&x, &y| score(x).total_cmp(&score(y)).then(y.cmp(&x))).unwrap();
                assert_eq!(b[0].index, best, "{enc:?}");
            }
        }
        assert_eq!(top_k_per_class(&encode_rows(&values, Encoding::F16), Encoding::F16, &query, [0, 0], class).unwrap(), [Vec::new(), Vec::new()]);
    }

    #[test]
    fn encodings_round_trip_within_their_precision() {
        let v: Vec<f32> = vec![0.0, 1.0, -1.0, 0.3333, -0.05, 0.7];
        assert_eq!(decode_rows(&encode_rows(&v, Encoding::F32), Encoding::F32).unwrap(), v);
        for (enc, tol) in [(Encoding::F16, 5e-4), (Encoding::I8, 0.5 / 127.0 + 1e-6)] {
            let d = decode_rows(&encode_rows(&v, enc), enc).unwrap();
            for (a, b) in v.iter().zip(&d) {
                assert!((a - b).abs() <= tol, "{enc:?}: {a} -> {b}");
            }
        }
        assert!(decode_rows(&[0u8; 3], Encoding::F16).is_err());
    }

    #[test]
    fn top_k_equals_a_full_sort_on_every_encoding() {
        let dim = 16;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut db: Vec<f32> = (0..9000 * dim).map(|_| rng.random::<f32>() - 0.5).collect();
        for r in db.chunks_exact_mut(dim) {
            crate::normalise(r);
        }
        let query = db[1234 * dim..1235 * dim].to_vec();
        for enc in [Encoding::F32, Encoding::F16, Encoding::I8] {
            let bytes = encode_rows(&db, enc);
            let decoded = decode_rows(&bytes, enc).unwrap();
            let mut all: Vec<Hit> = decoded.chunks_exact(dim).enumerate().map(|(index, r)| Hit { index, score: crate::dot(r, &query) }).collect();
            all.sort_by(|a, b| b.score.total_cmp(&a.score).then(a.index.cmp(&b.index)));
            let hits = top_k(&bytes, enc, &query, 10).unwrap();
            assert_eq!(hits.len(), 10);
            assert_eq!(hits[0].index, 1234, "{enc:?}: a row finds itself first");
            for (h, a) in hits.iter().zip(&all) {
                assert_eq!(h.index, a.index, "{enc:?}");
                assert!((h.score - a.score).abs() < 1e-4);
            }
        }
        let odd = top_k_where(&encode_rows(&db, Encoding::F32), Encoding::F32, &query, 5, |i| i % 2 == 1).unwrap();
        let want: Vec<usize> = all_f32(&db, dim, &query).into_iter().filter(|i| i % 2 == 1).take(5).collect();
        assert_eq!(odd.iter().map(|h| h.index).collect::<Vec<_>>(), want, "filtered search skips exactly the excluded rows");
        assert!(top_k(&[0u8; 10], Encoding::F32, &query, 3).is_err());
        assert!(top_k(&encode_rows(&db, Encoding::F32), Encoding::F32, &query, 0).unwrap().is_empty());
    }

    #[test]
    fn a_k_beyond_the_row_count_returns_every_row_without_sizing_a_buffer_by_k() {
        let db: Vec<f32> = vec![1.0, 0.0, 0.0, 1.0, 0.6, 0.8];
        let bytes = encode_rows(&db, Encoding::F32);
        // k = 1e12 used to ask for a 16 TB buffer and abort the process.
        let hits = top_k(&bytes, Encoding::F32, &[1.0, 0.0], 1_000_000_000_000).unwrap();
        assert_eq!(hits.iter().map(|h| h.index).collect::<Vec<_>>(), vec![0, 2, 1]);
        assert_eq!(top_k(&bytes, Encoding::F32, &[1.0, 0.0], usize::MAX).unwrap().len(), 3);
    }

    fn all_f32(db: &[f32], dim: usize, query: &[f32]) -> Vec<usize> {
        let mut all: Vec<(usize, f32)> = db.chunks_exact(dim).enumerate().map(|(i, r)| (i, crate::dot(r, query))).collect();
        all.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        all.into_iter().map(|(i, _)| i).collect()
    }
}
