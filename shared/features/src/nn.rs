//! Mutual nearest-neighbour matching with Lowe's ratio test: the fast fallback matcher.

use crate::error::{FeaturesError, OptionError, Result};
use crate::lightglue::Matches;

/// Nearest-neighbour matcher settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NnOptions {
    /// Keep a match only if its descriptor distance is below `ratio` times the second
    /// nearest's (1.0 disables the test).
    pub ratio: f32,
    /// Keep a match only if its cosine similarity is at least this.
    pub min_similarity: f32,
    /// Require the match to be each other's nearest neighbour.
    pub mutual: bool,
}

impl Default for NnOptions {
    fn default() -> Self {
        Self { ratio: 0.9, min_similarity: 0.0, mutual: true }
    }
}

impl NnOptions {
    /// Every value within what it can mean; [`match_nn`] refuses options this refuses.
    pub fn validate(&self) -> std::result::Result<(), OptionError> {
        if !(self.ratio > 0.0 && self.ratio <= 1.0) {
            return Err(OptionError { key: "ratio".into(), value: self.ratio.to_string(), allowed: "must be in (0, 1] (1 disables the test)".into() });
        }
        if !(-1.0..=1.0).contains(&self.min_similarity) {
            return Err(OptionError {
                key: "min_similarity".into(),
                value: self.min_similarity.to_string(),
                allowed: "must be a cosine similarity, in [-1, 1]".into(),
            });
        }
        Ok(())
    }
}

/// Matches unit-length descriptors `a` (n_a x dim) against `b` (n_b x dim); match score is
/// the cosine similarity.
pub fn match_nn(a: &[f32], b: &[f32], dim: usize, opts: &NnOptions) -> Result<Matches> {
    opts.validate()?;
    if dim == 0 || !a.len().is_multiple_of(dim) || !b.len().is_multiple_of(dim) {
        return Err(FeaturesError::InvalidInput(format!("descriptor buffers of {} and {} values are not multiples of dim {dim}", a.len(), b.len())));
    }
    if a.iter().chain(b).any(|v| !v.is_finite()) {
        return Err(FeaturesError::InvalidInput("descriptors contain NaN or infinite values".into()));
    }
    let (na, nb) = (a.len() / dim, b.len() / dim);
    let mut out = Matches::default();
    if na == 0 || nb == 0 {
        return Ok(out);
    }
    // Best and second-best similarity per row of A; best per column of B. The similarities
    // come from a blocked matrix product (nalgebra's sgemm): ~10x the naive double loop.
    let mut row = vec![(0usize, f32::NEG_INFINITY, f32::NEG_INFINITY); na];
    let mut col = vec![(0usize, f32::NEG_INFINITY); nb];
    // B^T as dim x nb (column j = descriptor j, contiguous).
    let bt = nalgebra::DMatrix::<f32>::from_column_slice(dim, nb, b);
    const BLOCK: usize = 256;
    for i0 in (0..na).step_by(BLOCK) {
        let len = BLOCK.min(na - i0);
        let ab = nalgebra::DMatrix::<f32>::from_row_slice(len, dim, &a[i0 * dim..(i0 + len) * dim]);
        let sims = ab * &bt; // len x nb, column-major: column j holds A-rows' similarity to B_j
        for (j, column) in sims.column_iter().enumerate() {
            for (k, &s) in column.iter().enumerate() {
                let i = i0 + k;
                let r = &mut row[i];
                if s > r.1 {
                    r.2 = r.1;
                    *r = (j, s, r.2);
                } else if s > r.2 {
                    r.2 = s;
                }
                if s > col[j].1 {
                    col[j] = (i, s);
                }
            }
        }
    }
    // Distances of unit vectors: d = sqrt(2 - 2 s).
    let dist = |s: f32| (2.0 - 2.0 * s).max(0.0).sqrt();
    for (i, &(j, s1, s2)) in row.iter().enumerate() {
        if opts.mutual && col[j].0 != i {
            continue;
        }
        if s1 < opts.min_similarity {
            continue;
        }
        if opts.ratio < 1.0 && nb > 1 && dist(s1) >= opts.ratio * dist(s2) {
            continue;
        }
        out.matches.push([i, j]);
        out.scores.push(s1);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_out_of_range_are_refused_by_the_matcher_with_their_key() {
        assert!(NnOptions::default().validate().is_ok());
        for (o, key) in [
            (NnOptions { ratio: 0.0, ..Default::default() }, "ratio"),
            (NnOptions { ratio: f32::NAN, ..Default::default() }, "ratio"),
            (NnOptions { min_similarity: 1.5, ..Default::default() }, "min_similarity"),
        ] {
            assert_eq!(o.validate().unwrap_err().key, key);
            match match_nn(&[1.0, 0.0], &[1.0, 0.0], 2, &o) {
                Err(FeaturesError::BadOption(e)) => assert_eq!(e.key, key),
                other => panic!("{other:?}"),
            }
        }
        let e = crate::SessionOptions { intra_threads: 512, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.to_string(), "intra_threads = 512 is out of range: must be 1..=64");
    }

    fn unit(v: &[f32]) -> Vec<f32> {
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter().map(|x| x / n).collect()
    }

    #[test]
    fn finds_permuted_copies_and_rejects_ambiguous_ones() {
        let a: Vec<f32> = [unit(&[1.0, 0.0, 0.0]), unit(&[0.0, 1.0, 0.0]), unit(&[0.0, 0.0, 1.0])].concat();
        // B: A2, A0 (slightly perturbed), and two near-copies of A1 (ambiguous)
        let b: Vec<f32> = [unit(&[0.0, 0.0, 1.0]), unit(&[1.0, 0.1, 0.0]), unit(&[0.0, 1.0, 0.01]), unit(&[0.01, 1.0, 0.0])].concat();
        let m = match_nn(&a, &b, 3, &NnOptions { ratio: 0.8, ..Default::default() }).unwrap();
        assert_eq!(m.matches, vec![[0, 1], [2, 0]]);
        let m = match_nn(&a, &b, 3, &NnOptions { ratio: 1.0, ..Default::default() }).unwrap();
        assert_eq!(m.matches.len(), 3);
    }

    #[test]
    fn blocked_product_equals_brute_force_on_random_descriptors() {
        // 600 x 300 rows spans several 256-row blocks.
        let mut x = 12345u64;
        let mut rnd = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % 2001) as f32 / 1000.0 - 1.0
        };
        let dim = 16;
        let a: Vec<f32> = (0..600).flat_map(|_| unit(&(0..dim).map(|_| rnd()).collect::<Vec<_>>())).collect();
        let b: Vec<f32> = (0..300).flat_map(|_| unit(&(0..dim).map(|_| rnd()).collect::<Vec<_>>())).collect();
        let opts = NnOptions { ratio: 0.95, ..Default::default() };
        let m = match_nn(&a, &b, dim, &opts).unwrap();
        let dot = |i: usize, j: usize| (0..dim).map(|k| a[i * dim + k] * b[j * dim + k]).sum::<f32>();
        let best_b = |i: usize| (0..300).max_by(|&p, &q| dot(i, p).total_cmp(&dot(i, q))).unwrap();
        let best_a = |j: usize| (0..600).max_by(|&p, &q| dot(p, j).total_cmp(&dot(q, j))).unwrap();
        assert!(m.matches.len() > 20);
        for &[i, j] in &m.matches {
            assert_eq!(best_b(i), j);
            assert_eq!(best_a(j), i, "mutual");
        }
        let mutual = (0..600).filter(|&i| best_a(best_b(i)) == i).count();
        assert!(m.matches.len() <= mutual);
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        assert!(match_nn(&[1.0, 0.0], &[1.0], 2, &NnOptions::default()).is_err());
        assert!(match_nn(&[f32::NAN, 0.0], &[1.0, 0.0], 2, &NnOptions::default()).is_err());
        assert!(match_nn(&[], &[1.0, 0.0], 2, &NnOptions::default()).unwrap().matches.is_empty());
    }
}
