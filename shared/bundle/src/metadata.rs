//! The metadata section: JSON, so it is readable with any tool and grows without a format change.

use serde::{Deserialize, Serialize};

use crate::contract::{FeatureSettings, ManifestEntry};

/// What a bundle says about itself. Unknown JSON fields are kept in `extra` so that a newer
/// builder's metadata survives a round trip through an older tool.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metadata {
    /// Site or map name.
    pub site: String,
    /// Version of the plumb-build that wrote the bundle.
    pub builder_version: String,
    /// Creation time, seconds since the Unix epoch (UTC).
    pub created_unix_s: u64,
    /// Host that built the bundle (informational).
    #[serde(default)]
    pub created_on: String,
    /// Length unit of every position in the bundle.
    pub units: String,
    /// Pose convention of every stored pose.
    pub pose_convention: String,
    /// Camera axes convention.
    pub camera_axes: String,
    /// Pixel-centre convention of every stored pixel coordinate.
    pub pixel_centre: String,
    /// The full build configuration that produced this bundle (informational: readers use
    /// the typed fields below, never this).
    #[serde(default)]
    pub build_config: serde_json::Value,
    /// The builder's ALIKED settings; required by HGVL (a bundle without them is refused).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub features: Option<FeatureSettings>,
    /// Every other section as the writer wrote it (filled in by [`crate::BundleWriter`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sections: Vec<ManifestEntry>,
    /// Identity of this map: xxh3-64 of the manifest, 16 hex digits (filled in by the writer).
    /// Poses published against the map carry it.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub map_id: String,
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl Metadata {
    /// Metadata with plumb's conventions filled in.
    pub fn new(site: impl Into<String>, builder_version: impl Into<String>) -> Self {
        let created_unix_s = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        Self {
            site: site.into(),
            builder_version: builder_version.into(),
            created_unix_s,
            created_on: std::fs::read_to_string("/etc/hostname").map(|s| s.trim().to_string()).unwrap_or_default(),
            units: "metres".into(),
            pose_convention: "camera-to-world (T_wc)".into(),
            camera_axes: "opencv (x right, y down, z forward)".into(),
            pixel_centre: "centre of the top-left pixel is (0, 0)".into(),
            build_config: serde_json::Value::Null,
            features: None,
            sections: Vec::new(),
            map_id: String::new(),
            extra: Default::default(),
        }
    }
}
