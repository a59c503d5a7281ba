//! Parsing and checking the header and section table of a byte buffer. Pure functions on
//! `&[u8]`: every bound, alignment and overlap is checked here before any view exists.

use crate::error::Damage;
use crate::format::*;

/// A checked header and table.
#[derive(Debug, Clone)]
pub struct Layout {
    pub header: Header,
    pub entries: Vec<SectionEntry>,
}

/// Checks header and table of `bytes`. Payload checksums are not checked here (see
/// [`check_payload_checksums`]); everything else that could make a view unsound is.
/// A newer major version is reported as `Err(Ok((major, minor)))` so the caller can name it.
pub fn parse(bytes: &[u8]) -> Result<Layout, Result<(u16, u16), Damage>> {
    let len = bytes.len() as u64;
    if len == 0 {
        return Err(Err(Damage::Empty));
    }
    if len < HEADER_SIZE as u64 {
        return Err(Err(Damage::TooShortForHeader(len)));
    }
    let header: Header = bytemuck::pod_read_unaligned(&bytes[..HEADER_SIZE]);
    if header.magic != MAGIC {
        return Err(Err(Damage::BadMagic));
    }
    if header.header_checksum != header.compute_checksum() {
        return Err(Err(Damage::HeaderChecksum));
    }
    // Version is checked after the header checksum so a flipped version byte reads as damage.
    // A newer minor may carry encodings this reader would misread: refused like a new major.
    if header.format_major != FORMAT_MAJOR || header.format_minor > FORMAT_MINOR {
        return Err(Ok((header.format_major, header.format_minor)));
    }
    if header.file_length != len {
        return Err(Err(Damage::LengthMismatch { declared: header.file_length, actual: len }));
    }
    if (header.header_size as usize) < HEADER_SIZE {
        return Err(Err(Damage::BadHeaderSize(header.header_size)));
    }
    if !header.table_offset.is_multiple_of(ALIGN) {
        return Err(Err(Damage::TableMisaligned(header.table_offset)));
    }
    let payload_start = align_up(header.header_size as u64);
    let table_len = header.section_count as u64 * ENTRY_SIZE as u64;
    let table_end = header.table_offset.checked_add(table_len);
    if header.table_offset < payload_start || table_end.is_none_or(|end| end > len) {
        return Err(Err(Damage::TableOutOfRange { offset: header.table_offset, count: header.section_count }));
    }
    let table = &bytes[header.table_offset as usize..(header.table_offset + table_len) as usize];
    if checksum(table) != header.table_checksum {
        return Err(Err(Damage::TableChecksum));
    }
    let entries: Vec<SectionEntry> = table.chunks_exact(ENTRY_SIZE).map(bytemuck::pod_read_unaligned::<SectionEntry>).collect();

    for (index, e) in entries.iter().enumerate() {
        let kind_enum = SectionKind::from_code(e.kind);
        let kind = kind_enum.label();
        if e.offset % ALIGN != 0 {
            return Err(Err(Damage::SectionMisaligned { index, kind, offset: e.offset }));
        }
        let end = e.offset as u128 + e.length as u128;
        if e.offset < payload_start || end > header.table_offset as u128 {
            return Err(Err(Damage::SectionOutOfRange { index, kind, offset: e.offset, end }));
        }
        if e.element_size == 0 || (e.element_size as u128) * (e.element_count as u128) != e.length as u128 {
            return Err(Err(Damage::CountMismatch { index, kind, count: e.element_count, size: e.element_size, length: e.length }));
        }
        if let Some(expected) = kind_enum.fixed_element_size().filter(|s| *s != e.element_size) {
            return Err(Err(Damage::ElementSize { index, kind, found: e.element_size, expected }));
        }
        if e.name_str().is_none() {
            return Err(Err(Damage::BadName { index, kind }));
        }
    }
    // One section per (kind, name), and one metadata section: a reader looking a section up
    // must not depend on which of two copies it finds first.
    for (index, e) in entries.iter().enumerate() {
        let duplicate = entries[..index].iter().position(|f| f.kind == e.kind && (f.name == e.name || SectionKind::from_code(e.kind) == SectionKind::Metadata));
        if let Some(first) = duplicate {
            return Err(Err(Damage::DuplicateSection { first, second: index, kind: SectionKind::from_code(e.kind).label() }));
        }
    }
    let mut order: Vec<usize> = (0..entries.len()).collect();
    order.sort_by_key(|&i| (entries[i].offset, entries[i].length));
    for w in order.windows(2) {
        let (a, b) = (&entries[w[0]], &entries[w[1]]);
        if a.offset + a.length > b.offset {
            let (first, second) = (w[0].min(w[1]), w[0].max(w[1]));
            return Err(Err(Damage::SectionsOverlap { first, second }));
        }
    }
    Ok(Layout { header, entries })
}

/// Checks every section's payload checksum; the first mismatch is returned.
pub fn check_payload_checksums(bytes: &[u8], layout: &Layout) -> Result<(), Damage> {
    for (index, e) in layout.entries.iter().enumerate() {
        let payload = &bytes[e.offset as usize..(e.offset + e.length) as usize];
        if checksum(payload) != e.checksum {
            return Err(Damage::PayloadChecksum { index, kind: SectionKind::from_code(e.kind).label(), name: e.name_str().unwrap_or("").to_string() });
        }
    }
    Ok(())
}
