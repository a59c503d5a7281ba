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
    /// The path exists but is a directory, FIFO, socket or device, which is never read (a FIFO
    /// would block the reader forever).
    #[error("{path}: is {kind}, not a regular file")]
    NotAFile { path: PathBuf, kind: &'static str },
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

/// What a non-regular file is, for messages.
pub(crate) fn kind_of(ft: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_fifo() {
            return "a FIFO";
        }
        if ft.is_socket() {
            return "a socket";
        }
        if ft.is_block_device() || ft.is_char_device() {
            return "a device";
        }
    }
    if ft.is_dir() {
        "a directory"
    } else if ft.is_symlink() {
        "a symbolic link"
    } else if ft.is_file() {
        "a regular file"
    } else {
        "not a file"
    }
}

/// `Ok(true)` for a regular file (symbolic links followed), `Ok(false)` when nothing is there,
/// an error naming what is there otherwise. Never opens the path.
pub(crate) fn regular_file(path: &Path) -> Result<bool, DatasetError> {
    match std::fs::metadata(path) {
        Ok(md) if md.is_file() => Ok(true),
        Ok(md) => Err(DatasetError::NotAFile { path: path.to_path_buf(), kind: kind_of(&md.file_type()) }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(DatasetError::Io { path: path.to_path_buf(), source: e }),
    }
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
