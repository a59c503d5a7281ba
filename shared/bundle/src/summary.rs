//! A serialisable description of a bundle, shared by `plumb-build inspect` and `plumb-run verify`.

use serde::Serialize;

use crate::{Bundle, Metadata};

#[derive(Debug, Clone, Serialize)]
pub struct BundleSummary {
    pub path: String,
    pub file_bytes: u64,
    pub format_major: u16,
    pub format_minor: u16,
    pub flags: u32,
    pub sections: Vec<SectionSummary>,
    /// `None` when the bundle has no metadata section or it does not parse.
    pub metadata: Option<Metadata>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SectionSummary {
    pub index: usize,
    pub kind: String,
    pub kind_code: u32,
    pub name: String,
    pub offset: u64,
    pub bytes: u64,
    pub element_size: u32,
    pub count: u64,
    /// xxh3-64 of the payload, hex.
    pub checksum: String,
}

impl Bundle {
    pub fn summary(&self) -> BundleSummary {
        let h = self.header();
        BundleSummary {
            path: self.path().display().to_string(),
            file_bytes: self.file_len(),
            format_major: h.format_major,
            format_minor: h.format_minor,
            flags: h.flags,
            sections: self
                .sections()
                .map(|s| SectionSummary {
                    index: s.index,
                    kind: s.kind().label(),
                    kind_code: s.entry.kind,
                    name: s.name().to_string(),
                    offset: s.entry.offset,
                    bytes: s.entry.length,
                    element_size: s.element_size(),
                    count: s.element_count(),
                    checksum: format!("{:016x}", s.entry.checksum),
                })
                .collect(),
            metadata: self.metadata().ok(),
        }
    }
}

impl BundleSummary {
    /// A human-readable table of the sections.
    pub fn table(&self) -> String {
        let mut s =
            format!("{}: plumb bundle v{}.{}, {} bytes, {} sections\n", self.path, self.format_major, self.format_minor, self.file_bytes, self.sections.len());
        s += &format!("{:>3}  {:<20} {:<24} {:>12} {:>10} {:>8}\n", "#", "kind", "name", "bytes", "count", "elem");
        for x in &self.sections {
            s += &format!("{:>3}  {:<20} {:<24} {:>12} {:>10} {:>8}\n", x.index, x.kind, x.name, x.bytes, x.count, x.element_size);
        }
        if let Some(m) = &self.metadata {
            s += &format!(
                "site: {}  builder: {}  created: {} (unix s) on {}\nunits: {}  poses: {}  axes: {}\n",
                m.site, m.builder_version, m.created_unix_s, m.created_on, m.units, m.pose_convention, m.camera_axes
            );
        }
        s
    }
}
