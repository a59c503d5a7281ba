//! dataset.toml: what the 7-Scenes layout itself cannot say.

use std::path::Path;

use nalgebra::Matrix4;
use plumb_geometry::Pose;
use plumb_geometry::pose::pose_from_matrix;
use serde::{Deserialize, Serialize};

use crate::{DatasetError, Frame};

/// Depth PNG units per metre when dataset.toml does not say (millimetres).
pub const DEFAULT_DEPTH_UNITS_PER_METRE: f64 = 1000.0;

/// The optional dataset.toml. Every field has a default, so a folder without it is valid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct DatasetToml {
    /// Free-form description (who recorded it, which preset generated it).
    pub description: Option<String>,
    /// Frames per second; gives timestamps `index / frame_rate` when `timestamps` is absent.
    pub frame_rate: Option<f64>,
    /// File (relative to the dataset) with one `frame-name seconds` line per frame.
    pub timestamps: Option<String>,
    pub camera: CameraSection,
    pub depth: DepthSection,
    pub poses: PosesSection,
}

/// Colour camera details beyond K.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct CameraSection {
    /// OpenCV distortion `[k1, k2, p1, p2, k3]` of the colour camera.
    pub distortion: Option<[f64; 5]>,
}

/// Depth encoding.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthSection {
    /// Depth PNG value per metre (1000 = millimetres, 7-Scenes and kitchen50).
    pub units_per_metre: f64,
    /// Depth beyond this is treated as invalid.
    pub max_range_m: Option<f64>,
    /// The depth camera's pose in the colour camera's frame, `T_colour_depth`, as a row-major
    /// 4x4 (`x_colour = T x_depth`, metres). Absent: the two cameras share their optical centre
    /// and axes (only their intrinsics may differ). [`crate::Dataset::load_depth_in_colour`]
    /// applies it; `plumb-build register-depth` estimates it.
    pub colour_from_depth: Option<[[f64; 4]; 4]>,
}

impl Default for DepthSection {
    fn default() -> Self {
        Self { units_per_metre: DEFAULT_DEPTH_UNITS_PER_METRE, max_range_m: None, colour_from_depth: None }
    }
}

/// Which camera the pose files describe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct PosesSection {
    pub camera: PoseCamera,
}

/// The camera whose camera-to-world pose each `frame-XXXXXX.pose.txt` holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum PoseCamera {
    /// The colour camera (plumb's own datasets, COLMAP, nerfstudio, TUM after import).
    #[default]
    Colour,
    /// The depth camera (7-Scenes: KinectFusion tracked the depth camera).
    /// [`crate::Dataset::load_pose`] moves such poses to the colour camera with
    /// `depth.colour_from_depth`.
    Depth,
}

/// `depth.colour_from_depth` as a rigid transform, checked like a pose file.
pub(crate) fn colour_from_depth_pose(m: &[[f64; 4]; 4]) -> Result<Pose, plumb_geometry::PoseError> {
    let rows: Vec<f64> = m.iter().flatten().copied().collect();
    pose_from_matrix(&Matrix4::from_row_slice(&rows))
}

/// A rigid transform as the row-major 4x4 of `depth.colour_from_depth`.
pub fn pose_to_rows(p: &Pose) -> [[f64; 4]; 4] {
    let m = p.to_homogeneous();
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

impl DatasetToml {
    pub(crate) fn read_or_default(path: &Path) -> Result<Self, DatasetError> {
        // A FIFO or folder of that name is refused before it is opened (a FIFO blocks the read).
        if !crate::error::regular_file(path)? {
            return Ok(Self::default());
        }
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Self::default()),
            Err(e) => return Err(DatasetError::io(path, e)),
        };
        let meta: Self = toml::from_str(&text).map_err(|e| DatasetError::malformed(path, e.message().to_string()))?;
        if !(meta.depth.units_per_metre.is_finite() && meta.depth.units_per_metre > 0.0) {
            return Err(DatasetError::malformed(path, "depth.units_per_metre must be positive"));
        }
        if let Some(r) = meta.frame_rate.filter(|r| !(r.is_finite() && *r > 0.0)) {
            return Err(DatasetError::malformed(path, format!("frame_rate {r} must be positive")));
        }
        if meta.camera.distortion.is_some_and(|d| d.iter().any(|c| !c.is_finite())) {
            return Err(DatasetError::malformed(path, "camera.distortion has a non-finite coefficient"));
        }
        if let Some(m) = &meta.depth.colour_from_depth {
            colour_from_depth_pose(m).map_err(|e| DatasetError::malformed(path, format!("depth.colour_from_depth: {e}")))?;
        }
        Ok(meta)
    }

    /// Writes this as `dir/dataset.toml`.
    pub fn write(&self, dir: &Path) -> Result<(), DatasetError> {
        let path = dir.join(crate::DATASET_TOML_FILE);
        let text = toml::to_string(self).map_err(|e| DatasetError::malformed(&path, e.to_string()))?;
        std::fs::write(&path, text).map_err(|e| DatasetError::io(&path, e))
    }

    pub(crate) fn assign_timestamps(&self, root: &Path, frames: &mut [Frame]) -> Result<(), DatasetError> {
        if let Some(file) = &self.timestamps {
            let path = root.join(file);
            let text = std::fs::read_to_string(&path).map_err(|e| DatasetError::io(&path, e))?;
            let mut stamps = std::collections::HashMap::new();
            for (i, line) in text.lines().enumerate() {
                let line = line.split('#').next().unwrap_or("").trim();
                if line.is_empty() {
                    continue;
                }
                let mut it = line.split_whitespace();
                let (Some(name), Some(t), None) = (it.next(), it.next(), it.next()) else {
                    return Err(DatasetError::malformed(&path, format!("line {}: expected `frame-name seconds`", i + 1)));
                };
                let t: f64 = t
                    .parse()
                    .ok()
                    .filter(|t: &f64| t.is_finite())
                    .ok_or_else(|| DatasetError::malformed(&path, format!("line {}: `{t}` is not a time", i + 1)))?;
                stamps.insert(name.to_string(), t);
            }
            for f in frames.iter_mut() {
                f.timestamp_s = Some(*stamps.get(&f.name).ok_or_else(|| DatasetError::malformed(&path, format!("no timestamp for {}", f.name)))?);
            }
        } else if let Some(rate) = self.frame_rate {
            for (i, f) in frames.iter_mut().enumerate() {
                f.timestamp_s = Some(i as f64 / rate);
            }
        }
        Ok(())
    }
}
