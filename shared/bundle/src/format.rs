//! The on-disk layout of format v1. Everything little-endian; every section starts on a
//! 64-byte boundary so typed views of any record (alignment <= 64) are valid in the mmap.
//!
//! ```text
//! offset 0     Header (64 bytes; its last 8 bytes checksum the first 56)
//! offset 64    section payloads, each 64-byte aligned, zero padding between
//! table_offset SectionEntry x section_count (64 bytes each), 64-byte aligned
//! ```
//!
//! The table comes last so sections can be streamed without knowing their count in advance.

use bytemuck::{Pod, Zeroable};

/// First eight bytes of every bundle.
pub const MAGIC: [u8; 8] = *b"PLUMBMAP";
/// Readers refuse a bundle whose major version differs from this.
pub const FORMAT_MAJOR: u16 = 1;
/// The newest minor this reader understands and the writer writes. Minors add section kinds
/// and encodings; a reader opens every minor up to its own (older bundles still open) and
/// refuses newer ones, which may hold encodings it would misread.
///
/// - 1.0: keypoints as 32-byte [`KeypointRecord`](crate::KeypointRecord)s (world point in f32).
/// - 1.1: adds `compact_keypoints` (kind 12, 8-byte [`CompactKeypoint`](crate::CompactKeypoint):
///   16-bit fixed-point pixel, f16 depth along the view's optical axis, the world point rebuilt
///   from the view's pose and camera) and `i8` / `pq<m>` local descriptors with
///   `descriptor_codebook` (kind 13) for product quantisation.
///   Also `scr_regions` (kind 14, [`ScrRegion`](crate::ScrRegion)): the site regions of a
///   region-coded SCR head.
pub const FORMAT_MINOR: u16 = 1;
/// Section payloads and the table start at multiples of this.
pub const ALIGN: u64 = 64;
pub const HEADER_SIZE: usize = 64;
pub const ENTRY_SIZE: usize = 64;
/// Longest section name (bytes of UTF-8, NUL-padded on disk).
pub const NAME_LEN: usize = 24;

/// The fixed header at offset 0.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable)]
pub struct Header {
    pub magic: [u8; 8],
    pub format_major: u16,
    pub format_minor: u16,
    /// Reserved for whole-file options; v1 writes 0 and readers ignore unknown bits.
    pub flags: u32,
    pub section_count: u32,
    /// Size of this header as written (64 in v1); lets a later minor grow it.
    pub header_size: u32,
    pub table_offset: u64,
    /// Total file length: a shorter file was truncated, a longer one appended to.
    pub file_length: u64,
    /// xxh3-64 of the section table bytes.
    pub table_checksum: u64,
    pub reserved: [u8; 8],
    /// xxh3-64 of header bytes 0..56 (everything before this last field).
    pub header_checksum: u64,
}

/// One row of the section table.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable)]
pub struct SectionEntry {
    pub kind: u32,
    /// Size of one element in bytes; 1 for byte blobs (JSON, ONNX).
    pub element_size: u32,
    pub offset: u64,
    pub length: u64,
    pub element_count: u64,
    /// xxh3-64 of the payload bytes.
    pub checksum: u64,
    /// Section name, UTF-8, NUL-padded: tells apart several sections of one kind (models).
    pub name: [u8; NAME_LEN],
}

const _: () = assert!(size_of::<Header>() == HEADER_SIZE);
const _: () = assert!(size_of::<SectionEntry>() == ENTRY_SIZE);

/// Byte offset of `Header::header_checksum`; the checksum covers the bytes before it.
pub const HEADER_CHECKSUM_SPAN: usize = 56;

pub fn checksum(bytes: &[u8]) -> u64 {
    xxhash_rust::xxh3::xxh3_64(bytes)
}

pub fn align_up(x: u64) -> u64 {
    x.div_ceil(ALIGN) * ALIGN
}

impl Header {
    /// The checksum this header should carry.
    pub fn compute_checksum(&self) -> u64 {
        checksum(&bytemuck::bytes_of(self)[..HEADER_CHECKSUM_SPAN])
    }
}

impl SectionEntry {
    /// The name as text; `None` when the bytes are not UTF-8.
    pub fn name_str(&self) -> Option<&str> {
        let end = self.name.iter().position(|&b| b == 0).unwrap_or(NAME_LEN);
        std::str::from_utf8(&self.name[..end]).ok()
    }
}

/// What a section holds. Numbers are stable on disk; new kinds take new numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SectionKind {
    /// UTF-8 JSON [`Metadata`](crate::Metadata): build configuration, units, frames, creation info.
    Metadata,
    /// [`CameraRecord`](crate::CameraRecord) array.
    Cameras,
    /// [`ViewRecord`](crate::ViewRecord) array: keyframes and renders.
    ReferenceViews,
    /// Gaussians in the compact encoding named by the section name (plumb-gaussians defines it).
    Gaussians,
    /// One global retrieval descriptor per reference view; element = one descriptor.
    GlobalDescriptors,
    /// [`KeypointRecord`](crate::KeypointRecord) array with 3D points, grouped by view.
    Keypoints,
    /// One local descriptor per keypoint, same order; element = one descriptor.
    LocalDescriptors,
    /// ONNX model bytes; the section name says which model.
    NeuralModel,
    /// ONNX bytes of the per-site scene-coordinate-regression head.
    ScrHead,
    /// [`ScrNormalisation`](crate::ScrNormalisation): the SCR output's centre and scale.
    ScrNormalisation,
    /// Byte blob of the global-descriptor model (plumb-retrieval `VladModel`: vocabulary + PCA);
    /// the section name says which (`vlad`).
    RetrievalModel,
    /// (1.1) [`ScrRegion`](crate::ScrRegion) array: the site regions of a region-coded SCR
    /// head (a head without regions has none).
    ScrRegions,
    /// (1.1) [`CompactKeypoint`](crate::CompactKeypoint) array, grouped by view: replaces
    /// `keypoints` (a bundle holds one of the two).
    CompactKeypoints,
    /// (1.1) f32 codebook of a product-quantised descriptor section (`<model>:pq<m>`): `m`
    /// sub-spaces x 256 centroids x `dim / m` values, sub-space major.
    DescriptorCodebook,
    /// A kind this reader does not know (written by a newer minor version); skipped.
    Unknown(u32),
}

impl SectionKind {
    pub const fn code(self) -> u32 {
        match self {
            Self::Metadata => 1,
            Self::Cameras => 2,
            Self::ReferenceViews => 3,
            Self::Gaussians => 4,
            Self::GlobalDescriptors => 5,
            Self::Keypoints => 6,
            Self::LocalDescriptors => 7,
            Self::NeuralModel => 8,
            Self::ScrHead => 9,
            Self::ScrNormalisation => 10,
            Self::RetrievalModel => 11,
            Self::ScrRegions => 14,
            Self::CompactKeypoints => 12,
            Self::DescriptorCodebook => 13,
            Self::Unknown(c) => c,
        }
    }

    pub const fn from_code(code: u32) -> Self {
        match code {
            1 => Self::Metadata,
            2 => Self::Cameras,
            3 => Self::ReferenceViews,
            4 => Self::Gaussians,
            5 => Self::GlobalDescriptors,
            6 => Self::Keypoints,
            7 => Self::LocalDescriptors,
            8 => Self::NeuralModel,
            9 => Self::ScrHead,
            10 => Self::ScrNormalisation,
            11 => Self::RetrievalModel,
            14 => Self::ScrRegions,
            12 => Self::CompactKeypoints,
            13 => Self::DescriptorCodebook,
            c => Self::Unknown(c),
        }
    }

    /// Lower-case name used by `inspect` and in messages.
    pub fn label(self) -> String {
        match self {
            Self::Metadata => "metadata".into(),
            Self::Cameras => "cameras".into(),
            Self::ReferenceViews => "reference_views".into(),
            Self::Gaussians => "gaussians".into(),
            Self::GlobalDescriptors => "global_descriptors".into(),
            Self::Keypoints => "keypoints".into(),
            Self::LocalDescriptors => "local_descriptors".into(),
            Self::NeuralModel => "neural_model".into(),
            Self::ScrHead => "scr_head".into(),
            Self::ScrNormalisation => "scr_normalisation".into(),
            Self::RetrievalModel => "retrieval_model".into(),
            Self::ScrRegions => "scr_regions".into(),
            Self::CompactKeypoints => "compact_keypoints".into(),
            Self::DescriptorCodebook => "descriptor_codebook".into(),
            Self::Unknown(c) => format!("unknown_{c}"),
        }
    }

    /// The element size a known fixed-record kind must have; `None` when it varies.
    pub fn fixed_element_size(self) -> Option<u32> {
        use crate::records::*;
        Some(match self {
            Self::Metadata | Self::NeuralModel | Self::ScrHead => 1,
            Self::Cameras => size_of::<CameraRecord>() as u32,
            Self::ReferenceViews => size_of::<ViewRecord>() as u32,
            Self::Keypoints => size_of::<KeypointRecord>() as u32,
            Self::CompactKeypoints => size_of::<CompactKeypoint>() as u32,
            Self::DescriptorCodebook => 4,
            Self::ScrNormalisation => size_of::<ScrNormalisation>() as u32,
            Self::ScrRegions => size_of::<ScrRegion>() as u32,
            Self::Gaussians | Self::GlobalDescriptors | Self::LocalDescriptors | Self::RetrievalModel | Self::Unknown(_) => {
                return None;
            }
        })
    }
}
