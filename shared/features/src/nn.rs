//! Mutual nearest-neighbour matching with Lowe's ratio test: the fast fallback matcher.

use crate::error::{FeaturesError, Result};
use crate::lightglue::Matches;

/// Nearest-neighbour matcher settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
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

/// Matches unit-length descriptors `a` (n_a x dim) against `b` (n_b x dim); match score is
/// the cosine similarity.
pub fn match_nn(a: &[f32], b: &[f32], dim: usize, opts: &NnOptions) -> Result<Matches> {
    if dim == 0 || !a.len().is_multiple_of(dim) || !b.len().is_multiple_of(dim) {
        return Err(FeaturesError::InvalidInput(format!(
            "descriptor buffers of {} and {} values are not multiples of dim {dim}",
            a.len(),
            b.len()
        )));
    }
    if a.iter().chain(b).any(|v| !v.is_finite()) {
        return Err(FeaturesError::InvalidInput("descriptors contain NaN or infinite values".into()));
    }
    let (na, nb) = (a.len() / dim, b.len() / dim);
    let mut out = Matches::default();
    if na == 0 || nb == 0 {
        return Ok(out);
    }
    let dot = |x: &[f32], y: &[f32]| x.iter().zip(y).map(|(p, q)| p * q).sum::<f32>();
    // Best and second-best similarity per row of A; best per column of B.
    let mut row = vec![(0usize, f32::NEG_INFINITY, f32::NEG_INFINITY); na];
    let mut col = vec![(0usize, f32::NEG_INFINITY); nb];
    for (i, da) in a.chunks_exact(dim).enumerate() {
        for (j, db) in b.chunks_exact(dim).enumerate() {
            let s = dot(da, db);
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

    fn unit(v: &[f32]) -> Vec<f32> {
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter().map(|x| x / n).collect()
    }

    #[test]
    fn finds_permuted_copies_and_rejects_ambiguous_ones() {
        let a: Vec<f32> = [unit(&[1.0, 0.0, 0.0]), unit(&[0.0, 1.0, 0.0]), unit(&[0.0, 0.0, 1.0])].concat();
        // B: A2, A0 (slightly perturbed), and two near-copies of A1 (ambiguous)
        let b: Vec<f32> = [
            unit(&[0.0, 0.0, 1.0]),
            unit(&[1.0, 0.1, 0.0]),
            unit(&[0.0, 1.0, 0.01]),
            unit(&[0.01, 1.0, 0.0]),
        ]
        .concat();
        let m = match_nn(&a, &b, 3, &NnOptions { ratio: 0.8, ..Default::default() }).unwrap();
        assert_eq!(m.matches, vec![[0, 1], [2, 0]]);
        let m = match_nn(&a, &b, 3, &NnOptions { ratio: 1.0, ..Default::default() }).unwrap();
        assert_eq!(m.matches.len(), 3);
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        assert!(match_nn(&[1.0, 0.0], &[1.0], 2, &NnOptions::default()).is_err());
        assert!(match_nn(&[f32::NAN, 0.0], &[1.0, 0.0], 2, &NnOptions::default()).is_err());
        assert!(match_nn(&[], &[1.0, 0.0], 2, &NnOptions::default()).unwrap().matches.is_empty());
    }
}
