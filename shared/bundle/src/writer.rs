//! Streaming writer: sections go to a temporary file beside the target, the table and header
//! are written last, the file is fsynced and then renamed over the target. A reader therefore
//! sees either the old bundle or the complete new one, never a half-written file.

use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use bytemuck::Pod;

use crate::contract::ManifestEntry;
use crate::format::*;
use crate::{BundleError, Metadata};

/// Writes one bundle. Dropping it without [`finish`](Self::finish) removes the temporary file.
pub struct BundleWriter {
    target: PathBuf,
    tmp: PathBuf,
    out: Option<BufWriter<File>>,
    pos: u64,
    entries: Vec<SectionEntry>,
    /// Written last by `finish`, with the manifest of every other section.
    metadata: Option<Metadata>,
}

impl BundleWriter {
    /// Starts a bundle that will appear at `target` when finished. The target's folder must exist.
    pub fn create(target: impl AsRef<Path>) -> Result<Self, BundleError> {
        let target = target.as_ref().to_path_buf();
        let file_name =
            target.file_name().and_then(|n| n.to_str()).ok_or_else(|| BundleError::Invalid { path: target.clone(), reason: "not a file path".into() })?;
        if target.is_dir() {
            return Err(BundleError::IsDirectory(target));
        }
        let dir = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        // The temporary lives in the target folder so the final rename stays on one filesystem.
        let tmp = dir.join(format!(".{file_name}.tmp-{}", std::process::id()));
        let file = File::create(&tmp).map_err(|e| BundleError::io(&tmp, e))?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        // Placeholder header; the real one is written by `finish`.
        out.write_all(&[0u8; HEADER_SIZE]).map_err(|e| BundleError::io(&tmp, e))?;
        Ok(Self { target, tmp, out: Some(out), pos: HEADER_SIZE as u64, entries: Vec::new(), metadata: None })
    }

    /// Where the finished bundle will be.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Number of sections added so far.
    pub fn section_count(&self) -> usize {
        self.entries.len()
    }

    /// Adds a section from bytes. `bytes.len()` must be `element_size * element_count`.
    pub fn add_section(&mut self, kind: SectionKind, name: &str, element_size: u32, element_count: u64, bytes: &[u8]) -> Result<(), BundleError> {
        if (element_size as u64).checked_mul(element_count) != Some(bytes.len() as u64) {
            return Err(self.invalid(format!("section {}: {element_count} elements of {element_size} bytes but {} bytes given", kind.label(), bytes.len())));
        }
        let mut s = self.begin_section(kind, name, element_size)?;
        s.write_all(bytes).map_err(|e| BundleError::io(&s.writer.tmp.clone(), e))?;
        s.finish()
    }

    /// Adds a section of fixed-size records.
    pub fn add_records<T: Pod>(&mut self, kind: SectionKind, name: &str, records: &[T]) -> Result<(), BundleError> {
        self.add_section(kind, name, size_of::<T>() as u32, records.len() as u64, bytemuck::cast_slice(records))
    }

    /// Sets the metadata. It is written by [`finish`](Self::finish) as the last section, with
    /// the manifest (kind, name, length, checksum of every other section) and the map id
    /// filled in, so the metadata vouches for exactly the sections of this bundle.
    pub fn add_metadata(&mut self, meta: &Metadata) -> Result<(), BundleError> {
        if self.metadata.is_some() {
            return Err(self.invalid("metadata added twice".into()));
        }
        self.metadata = Some(meta.clone());
        Ok(())
    }

    /// Starts a section whose bytes are streamed through [`Write`]; its element count is the
    /// written length divided by `element_size` when [`SectionStream::finish`] is called.
    pub fn begin_section(&mut self, kind: SectionKind, name: &str, element_size: u32) -> Result<SectionStream<'_>, BundleError> {
        if element_size == 0 {
            return Err(self.invalid(format!("section {}: element size 0", kind.label())));
        }
        if kind == SectionKind::Metadata && name != crate::contract::METADATA {
            return Err(self.invalid("the metadata section is written through add_metadata".into()));
        }
        if self.entries.iter().any(|e| e.kind == kind.code() && e.name_str() == Some(name)) {
            return Err(self.invalid(format!("section {} \"{name}\" added twice", kind.label())));
        }
        if name.len() > NAME_LEN || name.contains('\0') {
            return Err(self.invalid(format!("section name \"{name}\" is longer than {NAME_LEN} bytes or has NUL")));
        }
        if let Some(expected) = kind.fixed_element_size().filter(|e| *e != element_size) {
            return Err(self.invalid(format!("section {}: element size {element_size}, expected {expected}", kind.label())));
        }
        let start = align_up(self.pos);
        self.pad_to(start)?;
        let mut entry_name = [0u8; NAME_LEN];
        entry_name[..name.len()].copy_from_slice(name.as_bytes());
        Ok(SectionStream {
            entry: SectionEntry { kind: kind.code(), element_size, offset: start, name: entry_name, ..Zeroable::zeroed() },
            hasher: xxhash_rust::xxh3::Xxh3::new(),
            writer: self,
        })
    }

    /// Writes table and header, fsyncs, renames onto the target and fsyncs the folder.
    pub fn finish(mut self) -> Result<PathBuf, BundleError> {
        if let Some(mut meta) = self.metadata.take() {
            meta.sections = self.entries.iter().map(manifest_entry).collect();
            meta.map_id = map_id(&meta.sections);
            let json = serde_json::to_vec_pretty(&meta).map_err(|e| self.invalid(format!("metadata: {e}")))?;
            self.add_section(SectionKind::Metadata, crate::contract::METADATA, 1, json.len() as u64, &json)?;
        }
        let table_offset = align_up(self.pos);
        self.pad_to(table_offset)?;
        let table: &[u8] = bytemuck::cast_slice(&self.entries);
        let table_checksum = checksum(table);
        let table = table.to_vec();
        self.write(&table)?;
        let mut header = Header {
            magic: MAGIC,
            format_major: FORMAT_MAJOR,
            format_minor: FORMAT_MINOR,
            flags: 0,
            section_count: self.entries.len() as u32,
            header_size: HEADER_SIZE as u32,
            table_offset,
            file_length: self.pos,
            table_checksum,
            header_checksum: 0,
            reserved: [0; 8],
        };
        header.header_checksum = header.compute_checksum();
        let tmp = self.tmp.clone();
        let out = self.out.take().expect("writer is open until finish");
        let mut file = out.into_inner().map_err(|e| BundleError::io(&tmp, e.into_error()))?;
        let io = |e| BundleError::io(&tmp, e);
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        file.write_all(bytemuck::bytes_of(&header)).map_err(io)?;
        file.sync_all().map_err(io)?;
        drop(file);
        std::fs::rename(&tmp, &self.target).map_err(io)?;
        if let Some(dir) = self.target.parent().filter(|p| !p.as_os_str().is_empty()) {
            // Makes the rename itself durable; failure here does not undo a complete bundle.
            let _ = File::open(dir).and_then(|d| d.sync_all());
        }
        Ok(self.target.clone())
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), BundleError> {
        let out = self.out.as_mut().expect("writer is open until finish");
        out.write_all(bytes).map_err(|e| BundleError::io(&self.tmp, e))?;
        self.pos += bytes.len() as u64;
        Ok(())
    }

    fn pad_to(&mut self, offset: u64) -> Result<(), BundleError> {
        let pad = (offset - self.pos) as usize;
        self.write(&[0u8; ALIGN as usize][..pad])
    }

    fn invalid(&self, reason: String) -> BundleError {
        BundleError::Invalid { path: self.target.clone(), reason }
    }
}

/// What the manifest says of a section.
pub(crate) fn manifest_entry(e: &SectionEntry) -> ManifestEntry {
    ManifestEntry {
        kind: SectionKind::from_code(e.kind).label(),
        name: e.name_str().unwrap_or("").to_string(),
        length: e.length,
        checksum: format!("{:016x}", e.checksum),
    }
}

/// The map id: xxh3-64 over the manifest's entries.
pub(crate) fn map_id(manifest: &[ManifestEntry]) -> String {
    let mut h = xxhash_rust::xxh3::Xxh3::new();
    for m in manifest {
        for part in [m.kind.as_bytes(), m.name.as_bytes(), &m.length.to_le_bytes(), m.checksum.as_bytes()] {
            h.update(&(part.len() as u64).to_le_bytes());
            h.update(part);
        }
    }
    format!("{:016x}", h.digest())
}

impl Drop for BundleWriter {
    fn drop(&mut self) {
        if self.out.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

use bytemuck::Zeroable;

/// A section being streamed; bytes written go straight to the file.
pub struct SectionStream<'w> {
    writer: &'w mut BundleWriter,
    entry: SectionEntry,
    hasher: xxhash_rust::xxh3::Xxh3,
}

impl Write for SectionStream<'_> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let out = self.writer.out.as_mut().expect("writer is open until finish");
        out.write_all(buf)?;
        self.writer.pos += buf.len() as u64;
        self.entry.length += buf.len() as u64;
        self.hasher.update(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl SectionStream<'_> {
    /// Bytes written to this section so far.
    pub fn len(&self) -> u64 {
        self.entry.length
    }
    pub fn is_empty(&self) -> bool {
        self.entry.length == 0
    }

    /// Closes the section. Fails when the length is not a whole number of elements.
    pub fn finish(mut self) -> Result<(), BundleError> {
        let size = self.entry.element_size as u64;
        if !self.entry.length.is_multiple_of(size) {
            return Err(self.writer.invalid(format!(
                "section {}: {} bytes is not a multiple of the element size {size}",
                SectionKind::from_code(self.entry.kind).label(),
                self.entry.length
            )));
        }
        self.entry.element_count = self.entry.length / size;
        self.entry.checksum = self.hasher.digest();
        self.writer.entries.push(self.entry);
        Ok(())
    }
}
