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
    /// The file version the bytes came from (None for in-memory bundles).
    identity: Option<FileIdentity>,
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
        // Also refuses FIFOs and devices, which would block or never end.
        let identity = FileIdentity::of(&path)?;
        if identity.len == 0 {
            // A zero-length file cannot be mapped; report it as the damage it is.
            return Err(BundleError::Damaged { path, problem: Damage::Empty });
        }
        let file = std::fs::File::open(&path).map_err(|e| BundleError::io(&path, e))?;
        #[allow(unsafe_code)]
        // SAFETY: memmap2 requires that the file is not modified while mapped. Bundles are
        // immutable once written: the writer only ever renames a complete new file over the
        // target (new inode), so an existing map keeps seeing the old bytes. Every read of the
        // map goes through bounds checked by `layout::parse` first. A file rewritten in place
        // (`cp` over it) breaks the contract; that is why the robot runtime reads a private,
        // verified copy with [`Bundle::load`] and only short-lived tools (inspect, verify)
        // map, and why deployment is documented as write-then-rename.
        let map = unsafe { memmap2::MmapOptions::new().map(&file) }.map_err(|e| BundleError::io(&path, e))?;
        Self::from_storage(path, Storage::Mapped(map), 0, Some(identity))
    }

    /// Reads the whole bundle into private memory and verifies it (every checksum, the
    /// manifest, the contents): what the robot runtime uses. Nothing done to the file
    /// afterwards (`cp` over it while localising, truncation) can reach the localiser, which a
    /// shared map cannot promise: a truncated mapped file raises SIGBUS on the next read. The
    /// cost is memory equal to the file and one read at start (the same pass `verify` makes).
    /// A file that changes while it is read (size, inode or modification time) is refused.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, BundleError> {
        use std::io::Read;
        let path = path.as_ref().to_path_buf();
        let before = FileIdentity::of(&path)?;
        if before.len == 0 {
            return Err(BundleError::Damaged { path, problem: Damage::Empty });
        }
        let mut file = std::fs::File::open(&path).map_err(|e| BundleError::io(&path, e))?;
        let len =
            usize::try_from(before.len).map_err(|_| BundleError::Invalid { path: path.clone(), reason: "larger than this machine's address space".into() })?;
        let mut blocks = vec![AlignedBlock([0; 64]); len.div_ceil(64)];
        let buf = &mut bytemuck::cast_slice_mut::<AlignedBlock, u8>(&mut blocks)[..len];
        file.read_exact(buf).map_err(|e| match e.kind() {
            std::io::ErrorKind::UnexpectedEof => BundleError::ChangedWhileReading { path: path.clone() },
            _ => BundleError::io(&path, e),
        })?;
        // One byte more would mean the file grew while it was read.
        let grew = file.read(&mut [0u8; 1]).map_err(|e| BundleError::io(&path, e))? > 0;
        if grew || FileIdentity::of(&path)? != before {
            return Err(BundleError::ChangedWhileReading { path });
        }
        let bundle = Self::from_storage(path, Storage::Owned(blocks), len, Some(before))?;
        bundle.verify()?;
        Ok(bundle)
    }

    /// Opens a bundle held in memory (copied into aligned storage). `name` is used in messages.
    pub fn from_bytes(name: impl Into<PathBuf>, bytes: &[u8]) -> Result<Self, BundleError> {
        let mut blocks = vec![AlignedBlock([0; 64]); bytes.len().div_ceil(64)];
        bytemuck::cast_slice_mut::<AlignedBlock, u8>(&mut blocks)[..bytes.len()].copy_from_slice(bytes);
        Self::from_storage(name.into(), Storage::Owned(blocks), bytes.len(), None)
    }

    fn from_storage(path: PathBuf, storage: Storage, owned_len: usize, identity: Option<FileIdentity>) -> Result<Self, BundleError> {
        let bytes = match &storage {
            Storage::Mapped(m) => &m[..],
            Storage::Owned(_) => &storage.bytes()[..owned_len],
        };
        let layout = match layout::parse(bytes) {
            Ok(l) => l,
            Err(Err(problem)) => return Err(BundleError::Damaged { path, problem }),
            Err(Ok((found_major, found_minor))) => {
                let hint = if found_major > FORMAT_MAJOR || (found_major == FORMAT_MAJOR && found_minor > FORMAT_MINOR) {
                    "it was written by a newer plumb-build: update plumb on this machine"
                } else {
                    "it was written by an older plumb-build: rebuild the bundle"
                };
                return Err(BundleError::UnsupportedVersion { path, found_major, found_minor, supported: FORMAT_MAJOR, supported_minor: FORMAT_MINOR, hint });
            }
        };
        Ok(Self { path, storage, owned_len, layout, identity })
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
    /// The format-1.0 keypoint records; empty when the bundle stores compact keypoints (use
    /// [`view_keypoints`](Self::view_keypoints), which reads either).
    pub fn keypoints(&self) -> Result<&[KeypointRecord], BundleError> {
        self.records(SectionKind::Keypoints)
    }

    /// The keypoints in whichever encoding the bundle holds (`keypoints` or, from 1.1,
    /// `compact_keypoints`); holding both is refused.
    pub fn keypoint_store(&self) -> Result<KeypointStore<'_>, BundleError> {
        match (self.section(SectionKind::Keypoints), self.section(SectionKind::CompactKeypoints)) {
            (Some(_), Some(_)) => Err(self.invalid("holds both keypoints and compact_keypoints sections".into())),
            (None, Some(s)) => Ok(KeypointStore::Compact(s.as_slice()?)),
            (Some(s), None) => Ok(KeypointStore::Full(s.as_slice()?)),
            (None, None) => Ok(KeypointStore::Full(&[])),
        }
    }

    /// The keypoints of `view` as full records (pixel, score, flags, world point), decoded
    /// from either encoding; an error naming the view when its range exceeds the section.
    pub fn view_keypoints(&self, view: &ViewRecord) -> Result<Vec<KeypointRecord>, BundleError> {
        let store = self.keypoint_store()?;
        let range = || {
            let start = usize::try_from(view.first_keypoint).ok()?;
            let end = start.checked_add(view.keypoint_count as usize)?;
            (end <= store.len()).then_some(start..end)
        };
        let Some(range) = range() else {
            return Err(self.invalid(format!(
                "view {} keypoints {}..+{} exceed the {} keypoints stored",
                view.id,
                view.first_keypoint,
                view.keypoint_count,
                store.len()
            )));
        };
        match store {
            KeypointStore::Full(k) => Ok(k[range].to_vec()),
            KeypointStore::Compact(k) => {
                let camera = self
                    .cameras()?
                    .iter()
                    .find(|c| c.id == view.camera_id)
                    .ok_or_else(|| self.invalid(format!("view {} names camera {} which does not exist", view.id, view.camera_id)))?;
                let pinhole = camera.to_camera().pinhole;
                let pose = view.pose();
                Ok(k[range].iter().map(|c| c.decode(&pose, &pinhole)).collect())
            }
        }
    }

    /// The builder's feature settings (typed metadata), checked. A bundle without them was
    /// written by an older plumb-build and is refused: the robot never guesses them.
    pub fn feature_settings(&self) -> Result<crate::contract::FeatureSettings, BundleError> {
        let f = self.metadata()?.features.ok_or_else(|| {
            self.invalid("metadata has no feature settings (written by an older plumb-build): rebuild the bundle with this plumb-build".into())
        })?;
        f.validate().map_err(|reason| self.invalid(format!("metadata: {reason}")))?;
        Ok(f)
    }

    /// The map's identity (metadata `map_id`), empty for bundles without a manifest.
    pub fn map_id(&self) -> Result<String, BundleError> {
        Ok(self.metadata()?.map_id)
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
        let meta = self.metadata()?;
        self.check_manifest(&meta)?;
        let cameras = self.cameras()?;
        let views = self.views()?;
        let store = self.keypoint_store()?;
        let n_keypoints = store.len();
        for v in views {
            if !cameras.iter().any(|c| c.id == v.camera_id) {
                return Err(self.invalid(format!("view {} names camera {} which does not exist", v.id, v.camera_id)));
            }
            let end = v.first_keypoint.checked_add(v.keypoint_count as u64);
            if end.is_none_or(|e| e > n_keypoints as u64) {
                return Err(
                    self.invalid(format!("view {} keypoints {}..+{} exceed the {} keypoints stored", v.id, v.first_keypoint, v.keypoint_count, n_keypoints))
                );
            }
            if v.rotation_xyzw.iter().chain(&v.translation).any(|x| !x.is_finite()) {
                return Err(self.invalid(format!("view {} has a non-finite pose", v.id)));
            }
        }
        match store {
            KeypointStore::Full(keypoints) => {
                if let Some(k) = keypoints.iter().position(|k| !(k.x.is_finite() && k.y.is_finite() && k.point.iter().all(|p| p.is_finite()))) {
                    return Err(self.invalid(format!("keypoint {k} has a non-finite value")));
                }
            }
            KeypointStore::Compact(keypoints) => {
                if let Some(k) = keypoints.iter().position(|k| !(k.depth().is_finite() && k.depth() > 0.0)) {
                    return Err(self.invalid(format!("compact keypoint {k} has depth {} (positive and finite expected)", keypoints[k].depth())));
                }
            }
        }
        if let Some(d) = self.section(SectionKind::LocalDescriptors)
            && d.element_count() != n_keypoints as u64
        {
            return Err(self.invalid(format!("{} local descriptors for {} keypoints", d.element_count(), n_keypoints)));
        }
        if let Some(d) = self.section(SectionKind::GlobalDescriptors)
            && d.element_count() != views.len() as u64
        {
            return Err(self.invalid(format!("{} global descriptors for {} views", d.element_count(), views.len())));
        }
        Ok(())
    }

    /// The metadata's manifest must list exactly the other sections, with their checksums:
    /// a section swapped in from another bundle (table checksums recomputed) is caught here.
    fn check_manifest(&self, meta: &Metadata) -> Result<(), BundleError> {
        if meta.sections.is_empty() {
            return Err(self.invalid("metadata has no section manifest (written by an older plumb-build): rebuild the bundle".into()));
        }
        let written: Vec<_> = self.layout.entries.iter().filter(|e| SectionKind::from_code(e.kind) != SectionKind::Metadata).collect();
        for e in &written {
            let m = crate::writer::manifest_entry(e);
            if !meta.sections.contains(&m) {
                return Err(self.invalid(format!(
                    "section {} \"{}\" is not the one the builder wrote (not in the metadata's manifest): sections of another bundle?",
                    m.kind, m.name
                )));
            }
        }
        if written.len() != meta.sections.len() {
            return Err(self.invalid(format!("the manifest lists {} sections, the bundle holds {}", meta.sections.len(), written.len())));
        }
        if crate::writer::map_id(&meta.sections) != meta.map_id {
            return Err(self.invalid("metadata map_id does not match its manifest".into()));
        }
        Ok(())
    }

    fn invalid(&self, reason: String) -> BundleError {
        BundleError::Invalid { path: self.path.clone(), reason }
    }

    /// Whether the file at [`path`](Self::path) is no longer the one this bundle was read
    /// from (replaced by a rename, rewritten, or removed): a long-running service polls this
    /// to reopen a newly deployed map. Always false for bundles not read from a file.
    pub fn source_changed(&self) -> bool {
        match &self.identity {
            Some(id) => FileIdentity::of(&self.path).map_or(true, |now| now != *id),
            None => false,
        }
    }
}

/// A bundle's keypoint section in its encoding: format 1.0 records or 1.1 compact ones.
#[derive(Debug, Clone, Copy)]
pub enum KeypointStore<'a> {
    Full(&'a [KeypointRecord]),
    Compact(&'a [CompactKeypoint]),
}

impl KeypointStore<'_> {
    pub fn len(&self) -> usize {
        match self {
            Self::Full(k) => k.len(),
            Self::Compact(k) => k.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Stored bytes per keypoint.
    pub fn record_size(&self) -> usize {
        match self {
            Self::Full(_) => size_of::<KeypointRecord>(),
            Self::Compact(_) => size_of::<CompactKeypoint>(),
        }
    }
}

/// What identifies one version of a file: replaced (new inode), rewritten (size, mtime).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct FileIdentity {
    dev: u64,
    ino: u64,
    len: u64,
    mtime_ns: i128,
}

impl FileIdentity {
    fn of(path: &Path) -> Result<Self, BundleError> {
        use std::os::unix::fs::MetadataExt;
        let md = std::fs::metadata(path).map_err(|e| BundleError::io(path, e))?;
        if md.is_dir() {
            return Err(BundleError::IsDirectory(path.to_path_buf()));
        }
        if !md.is_file() {
            return Err(BundleError::Invalid { path: path.to_path_buf(), reason: "not a regular file".into() });
        }
        Ok(Self { dev: md.dev(), ino: md.ino(), len: md.len(), mtime_ns: md.mtime() as i128 * 1_000_000_000 + md.mtime_nsec() as i128 })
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
