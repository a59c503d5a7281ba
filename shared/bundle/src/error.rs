use std::path::PathBuf;

/// Why a bundle cannot be opened, verified or written. Messages are one line and say what
/// is wrong; the caller adds the file name (see [`BundleError::with_path`]).
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{0}: is a directory, not a bundle file")]
    IsDirectory(PathBuf),
    #[error("{path}: {problem}")]
    Damaged { path: PathBuf, problem: Damage },
    #[error("{path}: bundle format {found_major}.{found_minor} is not supported by this plumb (reads {supported}.0 to {supported}.{supported_minor}); {hint}")]
    UnsupportedVersion { path: PathBuf, found_major: u16, found_minor: u16, supported: u16, supported_minor: u16, hint: &'static str },
    #[error("{path}: changed while it was being read (deploy a bundle by writing a new file and renaming it over the old one)")]
    ChangedWhileReading { path: PathBuf },
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
}

/// A specific way in which a bundle's bytes are damaged.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Damage {
    #[error("empty file")]
    Empty,
    #[error("file is {0} bytes, shorter than the 64-byte header")]
    TooShortForHeader(u64),
    #[error("wrong magic (not a plumb bundle)")]
    BadMagic,
    #[error("header checksum mismatch (header damaged)")]
    HeaderChecksum,
    #[error("header says {declared} bytes but the file has {actual} (truncated or appended to)")]
    LengthMismatch { declared: u64, actual: u64 },
    #[error("header size {0} is smaller than the v1 header")]
    BadHeaderSize(u32),
    #[error("section table at {offset} with {count} entries does not fit the file")]
    TableOutOfRange { offset: u64, count: u32 },
    #[error("section table offset {0} is not 64-byte aligned")]
    TableMisaligned(u64),
    #[error("section table checksum mismatch (table damaged)")]
    TableChecksum,
    #[error("section {index} ({kind}): offset {offset} is not 64-byte aligned")]
    SectionMisaligned { index: usize, kind: String, offset: u64 },
    #[error("section {index} ({kind}): bytes {offset}..{end} lie outside the payload area")]
    SectionOutOfRange { index: usize, kind: String, offset: u64, end: u128 },
    #[error("sections {first} and {second} overlap")]
    SectionsOverlap { first: usize, second: usize },
    #[error("section {index} ({kind}): {count} elements of {size} bytes do not fit its {length} bytes")]
    CountMismatch { index: usize, kind: String, count: u64, size: u32, length: u64 },
    #[error("section {index} ({kind}): element size {found}, expected {expected}")]
    ElementSize { index: usize, kind: String, found: u32, expected: u32 },
    #[error("section {index} ({kind}): name is not UTF-8")]
    BadName { index: usize, kind: String },
    #[error("sections {first} and {second} are both {kind} sections of the same name (or two metadata sections)")]
    DuplicateSection { first: usize, second: usize, kind: String },
    #[error("section {index} ({kind}, \"{name}\"): checksum mismatch (payload damaged)")]
    PayloadChecksum { index: usize, kind: String, name: String },
}

impl BundleError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), source }
    }
    /// The damage, when this error is one.
    pub fn damage(&self) -> Option<&Damage> {
        match self {
            Self::Damaged { problem, .. } => Some(problem),
            _ => None,
        }
    }
}
