//! Closed-form alignment of corresponding point sets (S. Umeyama, "Least-squares estimation
//! of transformation parameters between two point patterns", PAMI 1991): the rotation,
//! translation and (for Sim(3)) scale minimising Σ |dst_i - (s R src_i + t)|².

use nalgebra::{Matrix3, Similarity3, Translation3, UnitQuaternion, Vector3};

/// Why two point sets cannot be aligned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum AlignError {
    #[error("{src} source points but {dst} target points")]
    LengthMismatch { src: usize, dst: usize },
    #[error("{0} point pairs, at least 3 are needed")]
    TooFewPoints(usize),
    #[error("a point has a non-finite coordinate, or coordinates so large they overflow")]
    NonFinite,
    #[error("source points are collinear or coincident: the alignment is not unique")]
    Degenerate,
}

/// Rigid (SE(3)) alignment: `dst ≈ R src + t` (scale fixed at 1).
pub fn align_se3(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Result<Similarity3<f64>, AlignError> {
    umeyama(src, dst, false)
}

/// Similarity (Sim(3)) alignment: `dst ≈ s R src + t`.
pub fn align_sim3(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Result<Similarity3<f64>, AlignError> {
    umeyama(src, dst, true)
}

fn umeyama(src: &[Vector3<f64>], dst: &[Vector3<f64>], with_scale: bool) -> Result<Similarity3<f64>, AlignError> {
    if src.len() != dst.len() {
        return Err(AlignError::LengthMismatch { src: src.len(), dst: dst.len() });
    }
    if src.len() < 3 {
        return Err(AlignError::TooFewPoints(src.len()));
    }
    if src.iter().chain(dst).any(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(AlignError::NonFinite);
    }
    let n = src.len() as f64;
    let mu_s = src.iter().sum::<Vector3<f64>>() / n;
    let mu_d = dst.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    let mut var_s = 0.0;
    for (s, d) in src.iter().zip(dst) {
        let (ds, dd) = (s - mu_s, d - mu_d);
        cov += dd * ds.transpose();
        var_s += ds.norm_squared();
    }
    cov /= n;
    var_s /= n;
    // Finite inputs can still overflow (|x| ~ 1e160); the SVD must never see that.
    if !(var_s.is_finite() && cov.iter().all(|v| v.is_finite())) {
        return Err(AlignError::NonFinite);
    }
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u.ok_or(AlignError::Degenerate)?, svd.v_t.ok_or(AlignError::Degenerate)?);
    let mut sv = svd.singular_values;
    // Sort-independent rank test: the two largest singular values must be non-zero.
    let mut sorted = [sv[0], sv[1], sv[2]];
    sorted.sort_by(|a, b| b.total_cmp(a));
    if !(var_s > 0.0) || !(sorted[1] > 1e-12 * sorted[0].max(1e-300)) {
        return Err(AlignError::Degenerate);
    }
    let mut d = Matrix3::identity();
    if (u.determinant() * v_t.determinant()) < 0.0 {
        // Reflection: flip the axis of the smallest singular value.
        let k = sv.imin();
        d[(k, k)] = -1.0;
        sv[k] = -sv[k];
    }
    let r = u * d * v_t;
    let scale = if with_scale { sv.sum() / var_s } else { 1.0 };
    let t = mu_d - r * mu_s * scale;
    let rotation = UnitQuaternion::from_matrix(&r);
    Ok(Similarity3::from_parts(Translation3::from(t), rotation, scale))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn cloud() -> Vec<Vector3<f64>> {
        (0..30)
            .map(|i| {
                let f = i as f64;
                Vector3::new((f * 0.7).sin() * 3.0, (f * 1.3).cos() * 2.0, f * 0.1)
            })
            .collect()
    }

    #[test]
    fn recovers_a_similarity_exactly() {
        let truth = Similarity3::from_parts(Translation3::new(1.0, -2.0, 0.5), UnitQuaternion::from_scaled_axis(Vector3::new(0.4, -0.9, 2.1)), 2.5);
        let src = cloud();
        let dst: Vec<_> = src.iter().map(|p| (truth * Point3::from(*p)).coords).collect();
        let est = align_sim3(&src, &dst).unwrap();
        assert!((est.to_homogeneous() - truth.to_homogeneous()).abs().max() < 1e-9);
        // SE(3) keeps scale 1 and still recovers the rotation.
        let rigid = align_se3(&src, &dst).unwrap();
        assert_eq!(rigid.scaling(), 1.0);
        assert!(rigid.isometry.rotation.angle_to(&truth.isometry.rotation) < 1e-9);
    }

    #[test]
    fn planar_points_and_reflection_guard() {
        // Planar source: unique alignment, and the result is a rotation, not a reflection.
        let src: Vec<_> = cloud().iter().map(|p| Vector3::new(p.x, p.y, 0.0)).collect();
        let mirror: Vec<_> = src.iter().map(|p| Vector3::new(p.x, -p.y, p.z)).collect();
        let est = align_se3(&src, &mirror).unwrap();
        assert!((est.isometry.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let line: Vec<_> = (0..5).map(|i| Vector3::new(i as f64, 0.0, 0.0)).collect();
        assert_eq!(align_sim3(&line, &line), Err(AlignError::Degenerate));
        assert_eq!(align_sim3(&line[..2], &line[..2]), Err(AlignError::TooFewPoints(2)));
        assert!(matches!(align_se3(&line, &line[..4]), Err(AlignError::LengthMismatch { .. })));
        let mut nan = line.clone();
        nan[1].y = f64::NAN;
        assert_eq!(align_se3(&nan, &line), Err(AlignError::NonFinite));
    }
}
