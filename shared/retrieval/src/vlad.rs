//! VLAD (Jégou et al. 2010) with the normalisations of Arandjelović & Zisserman ("All about
//! VLAD", 2013): residuals to the nearest word summed per word, signed square root (power
//! normalisation), L2 per word (intra-normalisation), then L2 over the whole vector.

use crate::{Result, Vocabulary, check_rows, normalise};

/// The VLAD vector (`vocab.len() * vocab.dim` values, unit length unless `local` is empty,
/// which gives zeros) of one image's local descriptors.
pub fn aggregate(vocab: &Vocabulary, local: &[f32]) -> Result<Vec<f32>> {
    let dim = vocab.dim;
    check_rows("local descriptors", local, dim)?;
    let mut v = vec![0.0f32; vocab.len() * dim];
    for x in local.chunks_exact(dim) {
        let (c, _) = vocab.assign(x);
        for ((acc, xi), ci) in v[c * dim..(c + 1) * dim].iter_mut().zip(x).zip(vocab.centroid(c)) {
            *acc += xi - ci;
        }
    }
    v.iter_mut().for_each(|x| *x = x.signum() * x.abs().sqrt());
    for block in v.chunks_exact_mut(dim) {
        normalise(block);
    }
    normalise(&mut v);
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vocab() -> Vocabulary {
        Vocabulary { dim: 2, centroids: vec![1.0, 0.0, 0.0, 1.0] }
    }

    #[test]
    fn residuals_go_to_the_nearest_word_and_are_normalised() {
        let s = std::f32::consts::FRAC_1_SQRT_2;
        // Two descriptors near word 0, none near word 1.
        let v = aggregate(&vocab(), &[0.8, 0.6, 0.8, 0.6]).unwrap();
        assert!((v.iter().map(|x| x * x).sum::<f32>() - 1.0).abs() < 1e-6);
        assert_eq!(&v[2..], &[0.0, 0.0]);
        // Residual (-0.2, 0.6) each: signed sqrt then L2 keeps the signs.
        assert!(v[0] < 0.0 && v[1] > 0.0);
        // One descriptor per word: both blocks intra-normalised to equal weight.
        let v = aggregate(&vocab(), &[s, 0.1, 0.1, s]).unwrap();
        let w0 = v[0] * v[0] + v[1] * v[1];
        let w1 = v[2] * v[2] + v[3] * v[3];
        assert!((w0 - w1).abs() < 1e-6 && (w0 - 0.5).abs() < 1e-6);
        assert_eq!(aggregate(&vocab(), &[]).unwrap(), vec![0.0; 4]);
        assert!(aggregate(&vocab(), &[1.0, 0.0, 1.0]).is_err());
    }
}
