use std::path::{Path, PathBuf};

/// Why a dataset folder or one of its files cannot be used. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{0}: not a directory")]
    NotADirectory(PathBuf),
    #[error("{0}: no frame-XXXXXX.color.png|jpg files")]
    NoFrames(PathBuf),
    #[error("{0}: missing")]
    Missing(PathBuf),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: cannot decode image: {source}")]
    Image { path: PathBuf, source: image::ImageError },
    #[error("{path}: {reason}")]
    Malformed { path: PathBuf, reason: String },
    #[error("{path}: image is {}x{}, expected {}x{}", found.0, found.1, expected.0, expected.1)]
    SizeMismatch { path: PathBuf, found: (u32, u32), expected: (u32, u32) },
    #[error("{path}: not a rigid camera-to-world pose: {source}")]
    BadPose { path: PathBuf, source: plumb_geometry::PoseError },
    /// The intrinsics (or dataset.toml's distortion) do not describe the frames' camera.
    #[error("{path}: {source}")]
    BadCamera { path: PathBuf, source: plumb_geometry::CameraError },
}

impl DatasetError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        if source.kind() == std::io::ErrorKind::NotFound { Self::Missing(path.to_path_buf()) } else { Self::Io { path: path.to_path_buf(), source } }
    }
    pub(crate) fn image(path: &Path, source: image::ImageError) -> Self {
        match source {
            image::ImageError::IoError(e) => Self::io(path, e),
            source => Self::Image { path: path.to_path_buf(), source },
        }
    }
    pub(crate) fn malformed(path: &Path, reason: impl Into<String>) -> Self {
        Self::Malformed { path: path.to_path_buf(), reason: reason.into() }
    }
}
