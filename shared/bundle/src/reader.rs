//! Opening a bundle: memory-map, check the layout, hand out typed views without copying.

use std::path::{Path, PathBuf};

use bytemuck::Pod;

use crate::Metadata;
use crate::error::{BundleError, Damage};
use crate::format::*;
use crate::layout::{self, Layout};
use crate::records::*;

/// The bundle's bytes: a read-only map of the file, or an aligned copy (tests, fuzzing).
enum Storage {
    Mapped(memmap2::Mmap),
    Owned(Vec<AlignedBlock>),
}

/// 64-byte aligned storage unit so owned bytes satisfy the same alignment as a page-aligned map.
#[repr(C, align(64))]
#[derive(Clone, Copy, bytemuck::Zeroable, bytemuck::Pod)]
struct AlignedBlock([u8; 64]);

impl Storage {
    fn bytes(&self) -> &[u8] {
        match self {
            Self::Mapped(m) => m,
            Self::Owned(v) => bytemuck::cast_slice(v),
        }
    }
}

/// An opened, layout-checked bundle. Cheap to open whatever its size: only the header and
/// table are read; payload checksums are checked by [`verify`](Self::verify).
pub struct Bundle {
    path: PathBuf,
    storage: Storage,
    owned_len: usize,
    layout: Layout,
}

/// A view of one section. Its bytes live as long as the bundle.
#[derive(Clone, Copy)]
pub struct Section<'a> {
    pub index: usize,
    pub entry: &'a SectionEntry,
    bytes: &'a [u8],
    path: &'a Path,
}

impl Bundle {
    /// Opens and memory-maps a bundle, checking header, table, every bound and alignment.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BundleError> {
        let path = path.as_ref().to_path_buf();
        let md = std::fs::metadata(&path).map_err(|e| BundleError::io(&path, e))?;
        if md.is_dir() {
            return Err(BundleError::IsDirectory(path));
        }
        if md.len() == 0 {
            // A zero-length file cannot be mapped; report it as the damage it is.
            return Err(BundleError::Damaged { path, problem: Damage::Empty });
        }
        let file = std::fs::File::open(&path).map_err(|e| BundleError::io(&path, e))?;
        #[allow(unsafe_code)]
        // SAFETY: memmap2 requires that the file is not modified while mapped. Bundles are
        // immutable once written: the writer only ever renames a complete new file over the
        // target (new inode), so an existing map keeps seeing the old bytes. Every read of the
        // map goes through bounds checked by `layout::parse` first.
        let map = unsafe { memmap2::MmapOptions::new().map(&file) }.map_err(|e| BundleError::io(&path, e))?;
        Self::from_storage(path, Storage::Mapped(map), 0)
    }

    /// Opens a bundle held in memory (copied into aligned storage). `name` is used in messages.
    pub fn from_bytes(name: impl Into<PathBuf>, bytes: &[u8]) -> Result<Self, BundleError> {
        let mut blocks = vec![AlignedBlock([0; 64]); bytes.len().div_ceil(64)];
        bytemuck::cast_slice_mut::<AlignedBlock, u8>(&mut blocks)[..bytes.len()].copy_from_slice(bytes);
        Self::from_storage(name.into(), Storage::Owned(blocks), bytes.len())
    }

    fn from_storage(path: PathBuf, storage: Storage, owned_len: usize) -> Result<Self, BundleError> {
        let bytes = match &storage {
            Storage::Mapped(m) => &m[..],
            Storage::Owned(_) => &storage.bytes()[..owned_len],
        };
        let layout = match layout::parse(bytes) {
            Ok(l) => l,
            Err(Err(problem)) => return Err(BundleError::Damaged { path, problem }),
            Err(Ok((found_major, found_minor))) => {
                let hint = if found_major > FORMAT_MAJOR {
                    "it was written by a newer plumb-build: update plumb on this machine"
                } else {
                    "it was written by an older plumb-build: rebuild the bundle"
                };
                return Err(BundleError::UnsupportedVersion { path, found_major, found_minor, supported: FORMAT_MAJOR, hint });
            }
        };
        Ok(Self { path, storage, owned_len, layout })
    }

    fn bytes(&self) -> &[u8] {
        match &self.storage {
            Storage::Mapped(m) => m,
            Storage::Owned(_) => &self.storage.bytes()[..self.owned_len],
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
    pub fn header(&self) -> &Header {
        &self.layout.header
    }
    pub fn file_len(&self) -> u64 {
        self.bytes().len() as u64
    }

    /// Every section, in table order, unknown kinds included.
    pub fn sections(&self) -> impl Iterator<Item = Section<'_>> {
        let bytes = self.bytes();
        self.layout.entries.iter().enumerate().map(move |(index, entry)| Section {
            index,
            entry,
            bytes: &bytes[entry.offset as usize..(entry.offset + entry.length) as usize],
            path: &self.path,
        })
    }

    /// The first section of `kind`.
    pub fn section(&self, kind: SectionKind) -> Option<Section<'_>> {
        self.sections().find(|s| s.kind() == kind)
    }

    /// The section of `kind` called `name`.
    pub fn section_named(&self, kind: SectionKind, name: &str) -> Option<Section<'_>> {
        self.sections().find(|s| s.kind() == kind && s.name() == name)
    }

    /// A required section, or an error naming it.
    pub fn require(&self, kind: SectionKind) -> Result<Section<'_>, BundleError> {
        self.section(kind).ok_or_else(|| self.invalid(format!("no {} section", kind.label())))
    }

    /// Parses the metadata section.
    pub fn metadata(&self) -> Result<Metadata, BundleError> {
        let s = self.require(SectionKind::Metadata)?;
        serde_json::from_slice(s.bytes()).map_err(|e| self.invalid(format!("metadata is not valid JSON: {e}")))
    }

    pub fn cameras(&self) -> Result<&[CameraRecord], BundleError> {
        self.records(SectionKind::Cameras)
    }
    pub fn views(&self) -> Result<&[ViewRecord], BundleError> {
        self.records(SectionKind::ReferenceViews)
    }
    pub fn keypoints(&self) -> Result<&[KeypointRecord], BundleError> {
        self.records(SectionKind::Keypoints)
    }

    /// Typed records of a section; an empty slice when the section is absent.
    pub fn records<T: Pod>(&self, kind: SectionKind) -> Result<&[T], BundleError> {
        match self.section(kind) {
            Some(s) => s.as_slice::<T>(),
            None => Ok(&[]),
        }
    }

    /// Checks every payload checksum, then the contents of the known sections (metadata parses,
    /// views name existing cameras, keypoint ranges fit, descriptor counts match).
    pub fn verify(&self) -> Result<(), BundleError> {
        layout::check_payload_checksums(self.bytes(), &self.layout).map_err(|problem| BundleError::Damaged { path: self.path.clone(), problem })?;
        self.metadata()?;
        let cameras = self.cameras()?;
        let views = self.views()?;
        let keypoints = self.keypoints()?;
        for v in views {
            if !cameras.iter().any(|c| c.id == v.camera_id) {
                return Err(self.invalid(format!("view {} names camera {} which does not exist", v.id, v.camera_id)));
            }
            let end = v.first_keypoint.checked_add(v.keypoint_count as u64);
            if end.is_none_or(|e| e > keypoints.len() as u64) {
                return Err(self.invalid(format!(
                    "view {} keypoints {}..+{} exceed the {} keypoints stored",
                    v.id,
                    v.first_keypoint,
                    v.keypoint_count,
                    keypoints.len()
                )));
            }
            if v.rotation_xyzw.iter().chain(&v.translation).any(|x| !x.is_finite()) {
                return Err(self.invalid(format!("view {} has a non-finite pose", v.id)));
            }
        }
        if let Some(k) = keypoints.iter().position(|k| !(k.x.is_finite() && k.y.is_finite() && k.point.iter().all(|p| p.is_finite()))) {
            return Err(self.invalid(format!("keypoint {k} has a non-finite value")));
        }
        if let Some(d) = self.section(SectionKind::LocalDescriptors)
            && d.element_count() != keypoints.len() as u64
        {
            return Err(self.invalid(format!("{} local descriptors for {} keypoints", d.element_count(), keypoints.len())));
        }
        if let Some(d) = self.section(SectionKind::GlobalDescriptors)
            && d.element_count() != views.len() as u64
        {
            return Err(self.invalid(format!("{} global descriptors for {} views", d.element_count(), views.len())));
        }
        Ok(())
    }

    fn invalid(&self, reason: String) -> BundleError {
        BundleError::Invalid { path: self.path.clone(), reason }
    }
}

impl<'a> Section<'a> {
    pub fn kind(&self) -> SectionKind {
        SectionKind::from_code(self.entry.kind)
    }
    pub fn name(&self) -> &'a str {
        self.entry.name_str().unwrap_or("")
    }
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }
    pub fn element_count(&self) -> u64 {
        self.entry.element_count
    }
    pub fn element_size(&self) -> u32 {
        self.entry.element_size
    }

    /// The section as records of `T`; `T`'s size must equal the section's element size.
    pub fn as_slice<T: Pod>(&self) -> Result<&'a [T], BundleError> {
        if size_of::<T>() != self.entry.element_size as usize {
            return Err(self.invalid(format!("element size {} is not that of the requested record ({})", self.entry.element_size, size_of::<T>())));
        }
        bytemuck::try_cast_slice(self.bytes).map_err(|e| self.invalid(format!("cannot view as records: {e}")))
    }

    /// The section as a row-major matrix of `T` with one row per element (descriptors):
    /// returns the row length and the flat slice.
    pub fn as_rows<T: Pod>(&self) -> Result<(usize, &'a [T]), BundleError> {
        let size = size_of::<T>();
        if size == 0 || !(self.entry.element_size as usize).is_multiple_of(size) {
            return Err(self.invalid(format!("element size {} is not a whole number of {size}-byte values", self.entry.element_size)));
        }
        let flat = bytemuck::try_cast_slice(self.bytes).map_err(|e| self.invalid(format!("cannot view as values: {e}")))?;
        Ok((self.entry.element_size as usize / size, flat))
    }

    fn invalid(&self, reason: String) -> BundleError {
        BundleError::Invalid {
            path: self.path.to_path_buf(),
            reason: format!("section {} ({} \"{}\"): {reason}", self.index, self.kind().label(), self.name()),
        }
    }
}
