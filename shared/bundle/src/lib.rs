//! plumb-bundle: the map bundle, one little-endian file that holds everything the robot needs.
//!
//! Opened through a read-only memory map in milliseconds whatever its size; typed views are
//! handed out only after every bound and alignment has been checked; payload checksums are
//! checked by [`Bundle::verify`] (deploy time, or optionally at start). Written by
//! [`BundleWriter`], which streams to a temporary file and renames, so a half-written bundle
//! never appears under the target name. The byte layout is documented in [`format`].
//!
//! Depends on plumb-geometry (pose and camera conversions of the records) only.

pub mod contract;
mod error;
pub mod example;
pub mod format;
mod layout;
mod metadata;
mod reader;
mod records;
mod summary;
mod writer;

pub use error::{BundleError, Damage};
pub use format::{FORMAT_MAJOR, FORMAT_MINOR, SectionEntry, SectionKind};
pub use metadata::Metadata;
pub use reader::{Bundle, KeypointStore, Section};
pub use records::*;
pub use summary::{BundleSummary, SectionSummary};
pub use writer::{BundleWriter, SectionStream};

/// Checks the layout of raw bytes without keeping them: the entry point for fuzzing.
/// Never panics, whatever the input.
pub fn check_bytes(bytes: &[u8]) -> Result<(), BundleError> {
    let bundle = Bundle::from_bytes("<bytes>", bytes)?;
    bundle.verify()
}
