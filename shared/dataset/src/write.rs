//! Writers for the layout's files, used by the synthetic generator and tests.

use std::path::Path;

use plumb_geometry::{Pinhole, Pose};

use crate::DatasetError;

/// Writes a 4x4 camera-to-world matrix, one row per line, in the 7-Scenes style.
pub fn write_pose_txt(path: &Path, pose: &Pose) -> Result<(), DatasetError> {
    let m = pose.to_homogeneous();
    let mut s = String::new();
    for r in 0..4 {
        let row: Vec<String> = (0..4).map(|c| format!("{:.9e}", m[(r, c)])).collect();
        s.push_str(&row.join(" "));
        s.push('\n');
    }
    std::fs::write(path, s).map_err(|e| DatasetError::io(path, e))
}

/// Writes a 3x3 calibration matrix.
pub fn write_intrinsics_txt(path: &Path, k: &Pinhole) -> Result<(), DatasetError> {
    let s = format!("{} 0 {}\n0 {} {}\n0 0 1\n", k.fx, k.cx, k.fy, k.cy);
    std::fs::write(path, s).map_err(|e| DatasetError::io(path, e))
}

/// Writes metric depth (metres; 0, negative or non-finite = invalid) as a uint16 PNG with
/// `units_per_metre` per metre. Depth beyond the uint16 range is written as invalid.
pub fn write_depth_png(path: &Path, depth_m: &[f32], width: u32, height: u32, units_per_metre: f64) -> Result<(), DatasetError> {
    if depth_m.len() != (width as usize) * (height as usize) {
        return Err(DatasetError::malformed(path, format!("{} depth values for a {width}x{height} image", depth_m.len())));
    }
    let raw: Vec<u16> = depth_m
        .iter()
        .map(|&d| {
            let v = (d as f64 * units_per_metre).round();
            if d.is_finite() && d > 0.0 && v >= 1.0 && v <= u16::MAX as f64 { v as u16 } else { 0 }
        })
        .collect();
    let img = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(width, height, raw).ok_or_else(|| DatasetError::malformed(path, "depth buffer size"))?;
    img.save(path).map_err(|e| DatasetError::image(path, e))
}

/// Writes an 8-bit RGB colour image (PNG).
pub fn write_color_png(path: &Path, rgb: &image::RgbImage) -> Result<(), DatasetError> {
    rgb.save_with_format(path, image::ImageFormat::Png).map_err(|e| DatasetError::image(path, e))
}
