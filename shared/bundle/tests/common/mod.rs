#![allow(dead_code)]
//! A small but complete bundle used by the damage and round-trip tests.

use std::path::Path;

use plumb_bundle::*;

pub fn sample_bundle(path: &Path) -> Vec<u8> {
    example::write_example(path).unwrap();
    std::fs::read(path).unwrap()
}

/// Rewrites the header checksum so a deliberately edited header is "consistent" and the
/// reader must catch the edit by its meaning, not by the checksum.
pub fn reseal_header(bytes: &mut [u8]) {
    let mut h: format::Header = bytemuck::pod_read_unaligned(&bytes[..64]);
    h.header_checksum = h.compute_checksum();
    bytes[..64].copy_from_slice(bytemuck::bytes_of(&h));
}

/// Rewrites the table checksum (and then the header) after a deliberate table edit.
pub fn reseal_table(bytes: &mut [u8]) {
    let mut h: format::Header = bytemuck::pod_read_unaligned(&bytes[..64]);
    let start = h.table_offset as usize;
    let end = start + h.section_count as usize * 64;
    h.table_checksum = format::checksum(&bytes[start..end]);
    bytes[..64].copy_from_slice(bytemuck::bytes_of(&h));
    reseal_header(bytes);
}

pub fn header(bytes: &[u8]) -> format::Header {
    bytemuck::pod_read_unaligned(&bytes[..64])
}

/// Byte offset of table entry `i`.
pub fn entry_offset(bytes: &[u8], i: usize) -> usize {
    header(bytes).table_offset as usize + i * 64
}
