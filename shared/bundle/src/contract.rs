//! The builder-to-runtime contract: every section name `plumb-build` writes and the readers
//! (plumb-hgvl, plumb-scr, tools) look up, and the typed settings a reader needs to describe a
//! query exactly as the references were described. Both sides use these names and types
//! only, so a rename is a compile error instead of a "section missing" on the robot.

use serde::{Deserialize, Serialize};

/// `cameras`: [`crate::CameraRecord`]s.
pub const CAMERAS: &str = "cameras";
/// `reference_views`: [`crate::ViewRecord`]s, keyframes first, then renders.
pub const REFERENCE_VIEWS: &str = "views";
/// `keypoints`: [`crate::KeypointRecord`]s of every view, in view order.
pub const KEYPOINTS: &str = "keypoints";
/// (format 1.1) `compact_keypoints`: [`crate::CompactKeypoint`]s of every view, in view order
/// (16-bit fixed-point pixels, f16 depth).
pub const COMPACT_KEYPOINTS: &str = "keypoints:q16d16";
/// `retrieval_model`: plumb-retrieval's `VladModel` bytes (vocabulary + PCA).
pub const RETRIEVAL_MODEL: &str = "vlad";
/// The global descriptor the index holds.
pub const GLOBAL_DESCRIPTOR: &str = "vlad";
/// `neural_model`: LightGlue's input projection and positional encoding.
pub const LIGHTGLUE_ENCODE: &str = "lightglue/encode";
/// LightGlue's layer count in the exported graphs.
pub const LIGHTGLUE_LAYERS: usize = 9;
/// `neural_model`: the frozen SCR encoder (an ALIKED backbone: `image` -> `features_s8`, `features_s32`).
pub const SCR_ENCODER: &str = "scr/encoder";
/// `scr_head`: the site's SCR head (`features` -> `coords`).
pub const SCR_HEAD: &str = "scr/head";
/// `scr_normalisation`: one [`crate::ScrNormalisation`].
pub const SCR_NORMALISATION: &str = "scr";
/// `scr_regions`: the [`crate::ScrRegion`]s of a region-coded head, in code order.
pub const SCR_REGIONS: &str = "scr/regions";
/// `metadata`: the one JSON metadata section.
pub const METADATA: &str = "metadata";

/// `global_descriptors`: `vlad:<encoding>` (encoding labels f32 / f16 / i8).
pub fn global_descriptors(encoding: &str) -> String {
    format!("{GLOBAL_DESCRIPTOR}:{encoding}")
}

/// `local_descriptors`: `<feature model>:<encoding>`, e.g. `aliked-n16:f16`.
pub fn local_descriptors(model: &str, encoding: &str) -> String {
    format!("{model}:{encoding}")
}

/// (format 1.1) `descriptor_codebook` of a product-quantised descriptor section: named like
/// the section it decodes (`aliked-n16:pq32`).
pub fn descriptor_codebook(descriptor_section: &str) -> String {
    descriptor_section.to_string()
}

/// The encoding label of a `<what>:<encoding>` descriptor section name.
pub fn encoding_label(section_name: &str) -> Option<&str> {
    section_name.rsplit_once(':').map(|(_, e)| e)
}

/// `gaussians`: plumb-gaussians compact encoding v1 with SH degree `sh_degree`.
pub fn gaussians(sh_degree: u8) -> String {
    format!("pgc1-sh{sh_degree}")
}

/// The three ALIKED graphs (DKD runs in Rust between them).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlikedPart {
    /// Dense score map and feature map.
    Dense,
    /// SDDH sampling offsets.
    Offsets,
    /// SDDH descriptors.
    Descriptors,
}

impl AlikedPart {
    pub const ALL: [AlikedPart; 3] = [AlikedPart::Dense, AlikedPart::Offsets, AlikedPart::Descriptors];

    /// The part's name in the exported model files (`<model>.<file part>.onnx`).
    pub fn file_part(self) -> &'static str {
        match self {
            AlikedPart::Dense => "dense",
            AlikedPart::Offsets => "sddh_offsets",
            AlikedPart::Descriptors => "sddh_descriptors",
        }
    }

    fn section_part(self) -> &'static str {
        match self {
            AlikedPart::Dense => "dense",
            AlikedPart::Offsets => "offsets",
            // "descriptors" would not fit the 24-byte name for aliked-n16rot.
            AlikedPart::Descriptors => "desc",
        }
    }
}

/// `neural_model`: `<model>/{dense,offsets,desc}`.
pub fn aliked_graph(model: &str, part: AlikedPart) -> String {
    format!("{model}/{}", part.section_part())
}

/// `neural_model`: LightGlue transformer layer `i`.
pub fn lightglue_layer(i: usize) -> String {
    format!("lightglue/layer_{i}")
}

/// `neural_model`: LightGlue match assignment head of layer `i`.
pub fn lightglue_assign(i: usize) -> String {
    format!("lightglue/assign_{i}")
}

/// The bundle section holding an exported graph file (the names plumb-features asks a model
/// store for: `aliked-n16.dense.onnx`, `lightglue-aliked/layer_0.onnx`, ...).
pub fn section_for_graph(graph: &str) -> Option<String> {
    let stem = graph.strip_suffix(".onnx")?;
    if let Some(part) = stem.strip_prefix("lightglue-aliked/") {
        return match part {
            "encode" => Some(LIGHTGLUE_ENCODE.to_string()),
            _ => {
                let (what, layer) = part.split_once('_')?;
                let layer: usize = layer.parse().ok()?;
                match what {
                    "layer" => Some(lightglue_layer(layer)),
                    "assign" => Some(lightglue_assign(layer)),
                    _ => None,
                }
            }
        };
    }
    let (model, file_part) = stem.split_once('.')?;
    let part = AlikedPart::ALL.into_iter().find(|p| p.file_part() == file_part)?;
    Some(aliked_graph(model, part))
}

/// The builder's ALIKED settings, stored typed in the metadata (`features`) so a query is
/// detected and described exactly as the references were. A bundle without them is refused:
/// the robot never guesses the builder's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeatureSettings {
    /// ALIKED variant (`aliked-n16`, `aliked-t16`, `aliked-n32`, `aliked-n16rot`).
    pub model: String,
    /// Detections scoring above this were kept.
    pub detection_threshold: f32,
    /// Non-maximum suppression radius, pixels.
    pub nms_radius: usize,
    /// Keypoints kept per reference view at most (the best by score).
    pub max_keypoints: usize,
}

impl FeatureSettings {
    /// One-line reason when the settings cannot describe a query.
    pub fn validate(&self) -> Result<(), String> {
        if self.model.is_empty() || self.model.len() > 32 || !self.model.chars().all(|c| c.is_ascii_alphanumeric() || c == '-') {
            return Err(format!("feature model {:?} is not an ALIKED variant name", self.model));
        }
        if !(self.detection_threshold.is_finite() && (0.0..1.0).contains(&self.detection_threshold)) {
            return Err(format!("feature detection_threshold {} is outside [0, 1)", self.detection_threshold));
        }
        if self.nms_radius > 16 {
            return Err(format!("feature nms_radius {} is outside 0..=16", self.nms_radius));
        }
        if !(1..=65536).contains(&self.max_keypoints) {
            return Err(format!("feature max_keypoints {} is outside 1..=65536", self.max_keypoints));
        }
        Ok(())
    }
}

/// One entry of the metadata's section manifest: what the builder wrote, so sections swapped
/// in from another bundle (even with a recomputed table) are refused by `verify`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestEntry {
    /// Section kind label (`keypoints`, `neural_model`, ...).
    pub kind: String,
    pub name: String,
    /// Payload length, bytes.
    pub length: u64,
    /// xxh3-64 of the payload, 16 hex digits.
    pub checksum: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn graph_files_map_to_the_section_names_the_builder_writes() {
        for part in AlikedPart::ALL {
            let file = format!("aliked-n16.{}.onnx", part.file_part());
            assert_eq!(section_for_graph(&file), Some(aliked_graph("aliked-n16", part)));
        }
        assert_eq!(section_for_graph("aliked-t16.sddh_descriptors.onnx").as_deref(), Some("aliked-t16/desc"));
        for i in 0..LIGHTGLUE_LAYERS {
            assert_eq!(section_for_graph(&format!("lightglue-aliked/layer_{i}.onnx")), Some(lightglue_layer(i)));
            assert_eq!(section_for_graph(&format!("lightglue-aliked/assign_{i}.onnx")), Some(lightglue_assign(i)));
        }
        assert_eq!(section_for_graph("lightglue-aliked/encode.onnx").as_deref(), Some(LIGHTGLUE_ENCODE));
        assert_eq!(section_for_graph("no-suffix"), None);
        assert_eq!(section_for_graph("aliked-n16.unknown.onnx"), None);
        assert_eq!(section_for_graph("lightglue-aliked/layer_x.onnx"), None);
    }

    #[test]
    fn names_fit_the_table_and_encodings_parse_back() {
        let names = [
            local_descriptors("aliked-n16rot", "f16"),
            global_descriptors("i8"),
            gaussians(3),
            aliked_graph("aliked-n16rot", AlikedPart::Descriptors),
            lightglue_assign(8),
            SCR_ENCODER.to_string(),
        ];
        for n in &names {
            assert!(n.len() <= crate::format::NAME_LEN, "{n}");
        }
        assert_eq!(encoding_label(&local_descriptors("aliked-n16", "f16")), Some("f16"));
        assert_eq!(encoding_label("vlad"), None);
    }

    #[test]
    fn feature_settings_are_validated() {
        let ok = FeatureSettings { model: "aliked-n16".into(), detection_threshold: 0.2, nms_radius: 2, max_keypoints: 2048 };
        assert!(ok.validate().is_ok());
        for bad in [
            FeatureSettings { detection_threshold: f32::NAN, ..ok.clone() },
            FeatureSettings { nms_radius: 1000, ..ok.clone() },
            FeatureSettings { max_keypoints: 0, ..ok.clone() },
            FeatureSettings { model: "../etc".into(), ..ok.clone() },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }
}
