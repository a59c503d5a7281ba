//! Spherical k-means: the site's visual vocabulary. Descriptors are unit vectors (ALIKED), so
//! assignment is by the largest dot product and centroids are re-normalised after each update.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{Result, RetrievalError, check_rows, dot, normalise};

/// Vocabulary training settings (builder.toml `[retrieval]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KmeansOptions {
    /// Number of visual words.
    pub clusters: usize,
    /// Lloyd iterations (stops earlier when no assignment changes).
    pub iterations: usize,
    /// Descriptors used for training at most (a deterministic subsample of the site's).
    pub max_samples: usize,
    pub seed: u64,
}

impl Default for KmeansOptions {
    fn default() -> Self {
        Self { clusters: 64, iterations: 25, max_samples: 100_000, seed: 0 }
    }
}

impl KmeansOptions {
    /// Every value in range ([`train`] refuses what this refuses); keys relative to `[retrieval.vocabulary]`.
    pub fn validate(&self) -> std::result::Result<(), crate::OptionError> {
        // VLAD is clusters x 128 floats per view, and PCA works on it.
        crate::count("clusters", self.clusters, 1, 512)?;
        crate::count("iterations", self.iterations, 1, 1000)?;
        // 128 floats each.
        crate::count("max_samples", self.max_samples, 1, 5_000_000)
    }
}

/// `k` unit centroids of dimension `dim`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Vocabulary {
    pub dim: usize,
    pub centroids: Vec<f32>,
}

impl Vocabulary {
    pub fn len(&self) -> usize {
        self.centroids.len() / self.dim
    }
    pub fn is_empty(&self) -> bool {
        self.centroids.is_empty()
    }
    pub fn centroid(&self, i: usize) -> &[f32] {
        &self.centroids[i * self.dim..(i + 1) * self.dim]
    }
    /// Index of the nearest centroid (largest dot product) and that dot product.
    pub fn assign(&self, x: &[f32]) -> (usize, f32) {
        let mut best = (0, f32::NEG_INFINITY);
        for (i, c) in self.centroids.chunks_exact(self.dim).enumerate() {
            let s = dot(x, c);
            if s > best.1 {
                best = (i, s);
            }
        }
        best
    }
}

/// Every `n / m`-th row (evenly spread), at most `m` rows.
pub fn subsample(data: &[f32], dim: usize, m: usize) -> Vec<f32> {
    let n = data.len() / dim;
    if n <= m {
        return data.to_vec();
    }
    let mut out = Vec::with_capacity(m * dim);
    for j in 0..m {
        let i = (j as u128 * n as u128 / m as u128) as usize;
        out.extend_from_slice(&data[i * dim..(i + 1) * dim]);
    }
    out
}

/// Trains a vocabulary on `data` (rows of `dim`, ideally unit length).
pub fn train(data: &[f32], dim: usize, opts: &KmeansOptions) -> Result<Vocabulary> {
    opts.validate()?;
    check_rows("k-means samples", data, dim)?;
    let sample = subsample(data, dim, opts.max_samples);
    let n = sample.len() / dim;
    let k = opts.clusters;
    if n < k {
        return Err(RetrievalError::TooFew { what: "local descriptors for the vocabulary", need: k, got: n });
    }
    let row = |i: usize| &sample[i * dim..(i + 1) * dim];

    // k-means++ seeding with distance 1 - cos (squared-distance weights for unit vectors).
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut centroids = Vec::with_capacity(k * dim);
    centroids.extend_from_slice(row(rng.random_range(0..n)));
    let mut nearest: Vec<f32> = (0..n).map(|i| (2.0 - 2.0 * dot(row(i), &centroids[..dim])).max(0.0)).collect();
    for _ in 1..k {
        let total: f64 = nearest.iter().map(|&d| d as f64).sum();
        let pick = if total > 0.0 {
            let mut r = rng.random::<f64>() * total;
            let mut pick = n - 1;
            for (i, &d) in nearest.iter().enumerate() {
                r -= d as f64;
                if r <= 0.0 {
                    pick = i;
                    break;
                }
            }
            pick
        } else {
            rng.random_range(0..n)
        };
        let c = row(pick).to_vec();
        nearest.par_iter_mut().enumerate().for_each(|(i, d)| *d = d.min((2.0 - 2.0 * dot(row(i), &c)).max(0.0)));
        centroids.extend_from_slice(&c);
    }

    let mut vocab = Vocabulary { dim, centroids };
    let mut labels = vec![usize::MAX; n];
    for _ in 0..opts.iterations {
        let assigned: Vec<(usize, f32)> = (0..n).into_par_iter().map(|i| vocab.assign(row(i))).collect();
        let changed = assigned.iter().zip(&labels).filter(|(a, b)| a.0 != **b).count();
        labels = assigned.iter().map(|a| a.0).collect();
        let mut sums = vec![0.0f64; k * dim];
        let mut counts = vec![0usize; k];
        for (i, &l) in labels.iter().enumerate() {
            counts[l] += 1;
            for (s, x) in sums[l * dim..(l + 1) * dim].iter_mut().zip(row(i)) {
                *s += *x as f64;
            }
        }
        // Empty clusters restart at the samples their centroids explain worst.
        let mut worst: Vec<usize> = (0..n).collect();
        worst.sort_by(|&a, &b| assigned[a].1.total_cmp(&assigned[b].1));
        let mut next_worst = worst.into_iter();
        for c in 0..k {
            let dst = &mut vocab.centroids[c * dim..(c + 1) * dim];
            if counts[c] == 0 {
                dst.copy_from_slice(row(next_worst.next().unwrap_or(0)));
            } else {
                for (d, s) in dst.iter_mut().zip(&sums[c * dim..(c + 1) * dim]) {
                    *d = *s as f32;
                }
            }
            normalise(dst);
        }
        if changed == 0 {
            break;
        }
    }
    Ok(vocab)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Unit vectors scattered tightly around `k` random unit directions.
    pub(crate) fn clustered(k: usize, per: usize, dim: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut centres = Vec::new();
        for _ in 0..k {
            let mut c: Vec<f32> = (0..dim).map(|_| rng.random::<f32>() - 0.5).collect();
            normalise(&mut c);
            centres.extend(c);
        }
        let mut data = Vec::new();
        for i in 0..k * per {
            let c = &centres[(i % k) * dim..(i % k + 1) * dim];
            let mut x: Vec<f32> = c.iter().map(|v| v + 0.05 * (rng.random::<f32>() - 0.5)).collect();
            normalise(&mut x);
            data.extend(x);
        }
        (centres, data)
    }

    #[test]
    fn recovers_well_separated_clusters() {
        let (centres, data) = clustered(8, 50, 32, 1);
        let v = train(&data, 32, &KmeansOptions { clusters: 8, iterations: 30, max_samples: 10_000, seed: 3 }).unwrap();
        for c in centres.chunks_exact(32) {
            let (_, s) = v.assign(c);
            assert!(s > 0.99, "a true centre is {s} from its nearest centroid");
        }
    }

    #[test]
    fn rejects_too_few_and_bad_rows() {
        let (_, data) = clustered(2, 2, 16, 1);
        assert!(matches!(train(&data, 16, &KmeansOptions { clusters: 8, ..Default::default() }), Err(RetrievalError::TooFew { .. })));
        assert!(matches!(train(&data[..5], 16, &KmeansOptions::default()), Err(RetrievalError::BadLength { .. })));
        let mut bad = data.clone();
        bad[3] = f32::NAN;
        assert!(matches!(train(&bad, 16, &KmeansOptions { clusters: 2, ..Default::default() }), Err(RetrievalError::NonFinite(_))));
    }
}
