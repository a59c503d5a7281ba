//! PCA with whitening, fitted on few samples of high dimension (a site's VLAD vectors: hundreds
//! to thousands of views, thousands of dimensions) through the N x N Gram matrix: the
//! eigenvectors `u` of `X Xᵀ` give the principal directions `Xᵀ u / sqrt(λ)`.
//!
//! Whitening divides each component by `sqrt(λ + floor)` where `floor = regularisation * mean(λ)`
//! over the kept components, so weak directions are not blown up to the noise level. The output
//! dimension is fixed; components beyond the data's rank project to zero.

use nalgebra::{DMatrix, SymmetricEigen};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{Result, RetrievalError, check_rows, dot, normalise};

/// PCA settings (builder.toml `[retrieval]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PcaOptions {
    /// Output dimension of the global descriptor.
    pub dimension: usize,
    /// Whiten (divide by the regularised standard deviation per component).
    pub whiten: bool,
    /// Eigenvalue floor relative to the mean kept eigenvalue.
    pub regularisation: f32,
    /// Views used for fitting at most (evenly spread).
    pub max_samples: usize,
}

impl Default for PcaOptions {
    fn default() -> Self {
        Self { dimension: 256, whiten: true, regularisation: 0.1, max_samples: 1024 }
    }
}

impl PcaOptions {
    /// Every value in range ([`Pca::fit`] refuses what this refuses); keys relative to `[retrieval.pca]`.
    pub fn validate(&self) -> std::result::Result<(), crate::OptionError> {
        // The projection is dimension x input floats; the global descriptor is stored per view.
        crate::count("dimension", self.dimension, 1, 4096)?;
        let r = self.regularisation;
        if !(r.is_finite() && (0.0..=100.0).contains(&r)) {
            return Err(crate::OptionError { key: "regularisation".into(), value: r.to_string(), allowed: "must be finite, in [0, 100]".into() });
        }
        // The fit's Gram matrix is max_samples² doubles.
        crate::count("max_samples", self.max_samples, 2, 8192)
    }
}

/// A fitted projection `y = normalise(P (x - mean))`.
#[derive(Debug, Clone, PartialEq)]
pub struct Pca {
    pub input_dim: usize,
    pub output_dim: usize,
    /// Non-zero rows of `projection` (the data's rank, at most `output_dim`).
    pub rank: usize,
    pub mean: Vec<f32>,
    /// `output_dim x input_dim`, row-major, whitening folded in.
    pub projection: Vec<f32>,
    /// Eigenvalues of the kept components (descending), for reports.
    pub eigenvalues: Vec<f32>,
}

impl Pca {
    /// Fits on `data` (rows of `dim`).
    pub fn fit(data: &[f32], dim: usize, opts: &PcaOptions) -> Result<Self> {
        opts.validate()?;
        let n_all = check_rows("PCA samples", data, dim)?;
        if n_all < 2 {
            return Err(RetrievalError::TooFew { what: "views for PCA", need: 2, got: n_all });
        }
        let sample = crate::kmeans::subsample(data, dim, opts.max_samples);
        let n = sample.len() / dim;
        let mut mean = vec![0.0f64; dim];
        for r in sample.chunks_exact(dim) {
            mean.iter_mut().zip(r).for_each(|(m, x)| *m += *x as f64);
        }
        let mean: Vec<f32> = mean.iter().map(|m| (m / n as f64) as f32).collect();
        let centred: Vec<f32> = sample.chunks_exact(dim).flat_map(|r| r.iter().zip(&mean).map(|(x, m)| x - m)).collect();
        let row = |i: usize| &centred[i * dim..(i + 1) * dim];
        let gram_rows: Vec<Vec<f64>> = (0..n).into_par_iter().map(|i| (0..n).map(|j| dot(row(i), row(j)) as f64).collect()).collect();
        let gram = DMatrix::from_fn(n, n, |i, j| gram_rows[i][j]);
        let eig = SymmetricEigen::new(gram);
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let top = eig.eigenvalues[order[0]].max(0.0);
        let kept: Vec<usize> = order.into_iter().filter(|&i| eig.eigenvalues[i] > top * 1e-5 && top > 0.0).take(opts.dimension.min(dim)).collect();
        let rank = kept.len();
        // Eigenvalues below 1e-5 of the largest are f32 round-off of a rank-deficient Gram matrix.
        // Eigenvalues of the covariance, i.e. of XᵀX / n.
        let eigenvalues: Vec<f32> = kept.iter().map(|&i| (eig.eigenvalues[i] / n as f64) as f32).collect();
        let floor = if rank > 0 { opts.regularisation * eigenvalues.iter().sum::<f32>() / rank as f32 } else { 0.0 };
        let mut projection = vec![0.0f32; opts.dimension * dim];
        projection.par_chunks_mut(dim).take(rank).enumerate().for_each(|(c, out)| {
            let i = kept[c];
            let lambda_gram = eig.eigenvalues[i];
            let u = eig.eigenvectors.column(i);
            // Unit principal direction: Xᵀ u / sqrt(λ_gram).
            for (s, &w) in u.iter().enumerate() {
                let w = (w / lambda_gram.sqrt()) as f32;
                out.iter_mut().zip(row(s)).for_each(|(o, x)| *o += w * x);
            }
            let scale = if opts.whiten { 1.0 / (eigenvalues[c] + floor).sqrt() } else { 1.0 };
            out.iter_mut().for_each(|o| *o *= scale);
        });
        Ok(Self { input_dim: dim, output_dim: opts.dimension, rank, mean, projection, eigenvalues })
    }

    /// The unit-length projection of one input vector.
    pub fn project(&self, x: &[f32]) -> Result<Vec<f32>> {
        if x.len() != self.input_dim {
            return Err(RetrievalError::BadLength { what: "PCA input", len: x.len(), dim: self.input_dim });
        }
        let centred: Vec<f32> = x.iter().zip(&self.mean).map(|(a, m)| a - m).collect();
        let mut y: Vec<f32> = self.projection.chunks_exact(self.input_dim).map(|p| dot(p, &centred)).collect();
        normalise(&mut y);
        Ok(y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn options_out_of_range_are_refused_by_key_before_any_work() {
        let data = vec![0.5f32; 3 * 4];
        for (opts, key) in [
            (PcaOptions { dimension: 100_000, ..Default::default() }, "dimension"),
            (PcaOptions { regularisation: f32::NAN, ..Default::default() }, "regularisation"),
            (PcaOptions { max_samples: 1_000_000, ..Default::default() }, "max_samples"),
        ] {
            assert!(matches!(Pca::fit(&data, 3, &opts), Err(RetrievalError::BadOption(e)) if e.key == key), "{key}");
        }
        assert!(crate::KmeansOptions { clusters: 0, ..Default::default() }.validate().is_err());
    }

    #[test]
    fn finds_the_dominant_directions_and_whitens() {
        // 3-d data spread mostly along x, less along y, not at all along z.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let data: Vec<f32> = (0..200).flat_map(|_| [10.0 * (rng.random::<f32>() - 0.5), 1.0 * (rng.random::<f32>() - 0.5), 3.0]).collect();
        let p = Pca::fit(&data, 3, &PcaOptions { dimension: 4, whiten: true, regularisation: 0.0, max_samples: 1000 }).unwrap();
        assert_eq!(p.rank, 2, "z is constant, so the rank is 2");
        assert!(p.eigenvalues[0] > 50.0 * p.eigenvalues[1]);
        let first = &p.projection[..3];
        assert!(first[0].abs() > 100.0 * first[1].abs().max(first[2].abs()), "first component along x: {first:?}");
        assert_eq!(&p.projection[6..], &[0.0; 6], "components beyond the rank are zero");
        // Whitened: projected training data has unit variance per kept component.
        let ys: Vec<Vec<f32>> = data
            .chunks_exact(3)
            .map(|x| {
                let c: Vec<f32> = x.iter().zip(&p.mean).map(|(a, m)| a - m).collect();
                p.projection.chunks_exact(3).map(|r| dot(r, &c)).collect()
            })
            .collect();
        for c in 0..2 {
            let var = ys.iter().map(|y| y[c] * y[c]).sum::<f32>() / ys.len() as f32;
            assert!((var - 1.0).abs() < 1e-2, "component {c} variance {var}");
        }
        let y = p.project(&[1.0, 0.0, 3.0]).unwrap();
        assert_eq!(y.len(), 4);
        assert!((dot(&y, &y) - 1.0).abs() < 1e-5);
        assert!(p.project(&[1.0]).is_err());
    }
}
