//! Whitespace-separated matrices in text files (7-Scenes pose and intrinsics files).

use std::path::Path;

use nalgebra::{Matrix3, Matrix4};
use plumb_geometry::{Pinhole, Pose, pose::pose_from_matrix};

use crate::DatasetError;

/// Reads `R x C` numbers, row-major, any whitespace; blank lines and `#` comments ignored.
fn read_numbers<const N: usize>(path: &Path, rows: usize) -> Result<[f64; N], DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    let mut out = [0.0; N];
    let mut n = 0;
    for token in text.lines().map(|l| l.split('#').next().unwrap_or("")).flat_map(str::split_whitespace) {
        let v: f64 = token.parse().map_err(|_| DatasetError::malformed(path, format!("`{token}` is not a number")))?;
        if !v.is_finite() {
            return Err(DatasetError::malformed(path, format!("non-finite value `{token}`")));
        }
        if n == N {
            return Err(DatasetError::malformed(path, format!("more than {N} numbers (expected a {rows}x{} matrix)", N / rows)));
        }
        out[n] = v;
        n += 1;
    }
    if n != N {
        return Err(DatasetError::malformed(path, format!("found {n} numbers, expected {N} (a {rows}x{} matrix)", N / rows)));
    }
    Ok(out)
}

/// Reads a 4x4 camera-to-world matrix and checks that it is rigid (rotation projected onto SO(3)).
pub fn read_pose_txt(path: &Path) -> Result<Pose, DatasetError> {
    let v = read_numbers::<16>(path, 4)?;
    let m = Matrix4::from_row_slice(&v);
    pose_from_matrix(&m).map_err(|source| DatasetError::BadPose { path: path.to_path_buf(), source })
}

/// Reads a 3x3 calibration matrix `[fx s cx; 0 fy cy; 0 0 1]`. Skew must be zero.
pub fn read_intrinsics_txt(path: &Path) -> Result<Pinhole, DatasetError> {
    let v = read_numbers::<9>(path, 3)?;
    let k = Matrix3::from_row_slice(&v);
    let bad = |reason: &str| DatasetError::malformed(path, reason);
    if k[(1, 0)] != 0.0 || k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 || (k[(2, 2)] - 1.0).abs() > 1e-9 {
        return Err(bad("not a calibration matrix (expected last row 0 0 1 and zeros below the diagonal)"));
    }
    if k[(0, 1)].abs() > 1e-9 {
        return Err(bad("non-zero skew is not supported"));
    }
    if k[(0, 0)] <= 0.0 || k[(1, 1)] <= 0.0 {
        return Err(bad("focal lengths must be positive"));
    }
    Ok(Pinhole { fx: k[(0, 0)], fy: k[(1, 1)], cx: k[(0, 2)], cy: k[(1, 2)] })
}
