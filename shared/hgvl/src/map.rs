//! The reference map as HGVL reads it from a bundle: views with poses, keypoints with 3D points,
//! local and global descriptors, the VLAD model and the neural graphs. Everything is checked
//! once at open; per-view reads afterwards are bounds-checked slices of the mapped file.

use plumb_bundle::{Bundle, KeypointRecord, SectionKind, ViewRecord};
use plumb_features::{FeaturesError, ModelStore, SessionOptions};
use plumb_geometry::{CamFromWorld, Camera, Pose};
use plumb_retrieval::{Encoding, VladModel, decode_rows};

use crate::error::HgvlError;

/// The builder's ALIKED settings, read from the bundle's metadata so the query is described
/// like the references were.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureSettings {
    pub model: String,
    pub detection_threshold: f32,
    pub nms_radius: usize,
}

pub struct ReferenceMap {
    bundle: Bundle,
    camera: Camera,
    poses: Vec<Pose>,
    /// World-to-camera of each view (for frustum tests without recomputing inverses).
    world_to_cam: Vec<CamFromWorld>,
    local_encoding: Encoding,
    local_dim: usize,
    global_encoding: Encoding,
    global_dim: usize,
    vlad: VladModel,
    features: FeatureSettings,
}

fn encoding_of(section_name: &str, what: &'static str) -> Result<Encoding, HgvlError> {
    let label = section_name.rsplit(':').next().unwrap_or("");
    Encoding::from_label(label).ok_or_else(|| HgvlError::Bundle(format!("{what} section '{section_name}' names no known encoding (f32, f16, i8)")))
}

impl ReferenceMap {
    /// Takes the bundle and checks that it holds everything HGVL needs.
    pub fn new(bundle: Bundle) -> Result<Self, HgvlError> {
        let b = |e: plumb_bundle::BundleError| HgvlError::Bundle(e.to_string());
        let cameras = bundle.cameras().map_err(b)?;
        let camera = cameras.first().ok_or_else(|| HgvlError::Bundle("bundle has no camera".into()))?.to_camera();
        camera.validate().map_err(|e| HgvlError::Bundle(format!("bundle camera: {e}")))?;
        let views = bundle.views().map_err(b)?;
        if views.is_empty() {
            return Err(HgvlError::Bundle("bundle has no reference views".into()));
        }
        if views.iter().any(|v| v.camera_id != 0) {
            return Err(HgvlError::Bundle("reference views with several cameras are not supported yet".into()));
        }
        let keypoints = bundle.keypoints().map_err(b)?;
        for v in views {
            let end = v.first_keypoint.checked_add(v.keypoint_count as u64);
            if end.is_none_or(|e| e > keypoints.len() as u64) {
                return Err(HgvlError::Bundle(format!("view {} keypoint range exceeds the keypoint section", v.name_str())));
            }
        }
        let local = bundle.require(SectionKind::LocalDescriptors).map_err(b)?;
        let local_encoding = encoding_of(local.name(), "local descriptor")?;
        let local_dim = local.element_size() as usize / local_encoding.bytes_per_value();
        if local.element_count() != keypoints.len() as u64 || local_dim != 128 {
            return Err(HgvlError::Bundle(format!(
                "local descriptors: {} rows of {local_dim} values for {} keypoints; 128-d ALIKED rows, one per keypoint, expected",
                local.element_count(),
                keypoints.len()
            )));
        }
        let global = bundle.require(SectionKind::GlobalDescriptors).map_err(b)?;
        let global_encoding = encoding_of(global.name(), "global descriptor")?;
        let global_dim = global.element_size() as usize / global_encoding.bytes_per_value();
        if global.element_count() != views.len() as u64 {
            return Err(HgvlError::Bundle(format!("{} global descriptors for {} views", global.element_count(), views.len())));
        }
        let vlad_bytes = bundle.require(SectionKind::RetrievalModel).map_err(b)?.bytes();
        let vlad = VladModel::from_bytes(vlad_bytes).map_err(|e| HgvlError::Bundle(format!("retrieval model: {e}")))?;
        if vlad.output_dim() != global_dim || vlad.local_dim() != local_dim {
            return Err(HgvlError::Bundle(format!(
                "retrieval model maps {}-d descriptors to {} values, the index holds {global_dim}-d rows of {local_dim}-d features",
                vlad.local_dim(),
                vlad.output_dim()
            )));
        }
        let features = feature_settings(&bundle)?;
        let poses: Vec<Pose> = views.iter().map(ViewRecord::pose).collect();
        if poses.iter().any(|p| !p.translation.vector.iter().all(|x| x.is_finite())) {
            return Err(HgvlError::Bundle("a reference view has a non-finite pose".into()));
        }
        let world_to_cam = poses.iter().map(CamFromWorld::from_pose).collect();
        Ok(Self { bundle, camera, poses, world_to_cam, local_encoding, local_dim, global_encoding, global_dim, vlad, features })
    }

    pub fn bundle(&self) -> &Bundle {
        &self.bundle
    }
    /// The reference views' camera (all views share camera 0).
    pub fn camera(&self) -> &Camera {
        &self.camera
    }
    pub fn len(&self) -> usize {
        self.poses.len()
    }
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }
    pub fn pose(&self, view: usize) -> &Pose {
        &self.poses[view]
    }
    pub fn world_to_cam(&self, view: usize) -> &CamFromWorld {
        &self.world_to_cam[view]
    }
    pub fn features(&self) -> &FeatureSettings {
        &self.features
    }
    pub fn vlad(&self) -> &VladModel {
        &self.vlad
    }
    pub fn local_dim(&self) -> usize {
        self.local_dim
    }

    pub fn view(&self, view: usize) -> Result<&ViewRecord, HgvlError> {
        self.bundle.views().map_err(|e| HgvlError::Bundle(e.to_string()))?.get(view).ok_or(HgvlError::Bundle(format!("no view {view}")))
    }

    /// The view's keypoints (pixels in the bundle camera, world points).
    pub fn keypoints(&self, view: usize) -> Result<&[KeypointRecord], HgvlError> {
        let v = self.view(view)?;
        let all = self.bundle.keypoints().map_err(|e| HgvlError::Bundle(e.to_string()))?;
        let start = v.first_keypoint as usize;
        Ok(&all[start..start + v.keypoint_count as usize])
    }

    /// The view's local descriptors decoded to f32 (keypoints x 128).
    pub fn local_descriptors(&self, view: usize) -> Result<Vec<f32>, HgvlError> {
        let v = self.view(view)?;
        let section = self.bundle.require(SectionKind::LocalDescriptors).map_err(|e| HgvlError::Bundle(e.to_string()))?;
        let row = section.element_size() as usize;
        let start = v.first_keypoint as usize * row;
        let bytes = &section.bytes()[start..start + v.keypoint_count as usize * row];
        decode_rows(bytes, self.local_encoding).map_err(|e| HgvlError::Bundle(format!("local descriptors: {e}")))
    }

    /// The global index: encoded rows, one per view.
    pub fn global_index(&self) -> Result<(&[u8], Encoding, usize), HgvlError> {
        let s = self.bundle.require(SectionKind::GlobalDescriptors).map_err(|e| HgvlError::Bundle(e.to_string()))?;
        Ok((s.bytes(), self.global_encoding, self.global_dim))
    }

    /// The bundle's neural graphs as a [`ModelStore`].
    pub fn models(&self) -> BundleModels<'_> {
        BundleModels { bundle: &self.bundle }
    }
}

fn feature_settings(bundle: &Bundle) -> Result<FeatureSettings, HgvlError> {
    let meta = bundle.metadata().map_err(|e| HgvlError::Bundle(e.to_string()))?;
    let f = &meta.build_config["features"];
    let model = f["model"].as_str().unwrap_or("aliked-n16").to_string();
    let detection_threshold = f["detection_threshold"].as_f64().unwrap_or(0.2) as f32;
    let nms_radius = f["nms_radius"].as_u64().unwrap_or(2) as usize;
    Ok(FeatureSettings { model, detection_threshold, nms_radius })
}

/// The bundle section holding graph `graph` (a models-folder name such as
/// `aliked-n16.dense.onnx` or `lightglue-aliked/layer_0.onnx`), as plumb-build names them.
pub fn section_for_graph(graph: &str) -> Option<String> {
    let stem = graph.strip_suffix(".onnx")?;
    if let Some(part) = stem.strip_prefix("lightglue-aliked/") {
        return Some(format!("lightglue/{part}"));
    }
    let (model, part) = stem.split_once('.')?;
    let short = match part {
        "sddh_offsets" => "offsets",
        "sddh_descriptors" => "descriptors",
        other => other,
    };
    Some(format!("{model}/{short}"))
}

/// Graphs from a bundle's `neural_model` sections: deploying stays copying one file.
pub struct BundleModels<'a> {
    bundle: &'a Bundle,
}

impl ModelStore for BundleModels<'_> {
    fn session(&self, name: &str, opts: SessionOptions) -> plumb_features::Result<ort::session::Session> {
        let missing = || FeaturesError::ModelMissing(format!("{}: neural_model {name}", self.bundle.path().display()).into());
        let section = section_for_graph(name).ok_or_else(missing)?;
        let s = self.bundle.section_named(SectionKind::NeuralModel, &section).ok_or_else(missing)?;
        plumb_features::runtime::session_from_memory(name, s.bytes(), opts)
    }
}

#[cfg(test)]
mod tests {
    use super::section_for_graph;

    #[test]
    fn graph_names_map_to_the_builders_section_names() {
        assert_eq!(section_for_graph("aliked-n16.dense.onnx").as_deref(), Some("aliked-n16/dense"));
        assert_eq!(section_for_graph("aliked-n16.sddh_offsets.onnx").as_deref(), Some("aliked-n16/offsets"));
        assert_eq!(section_for_graph("aliked-t16.sddh_descriptors.onnx").as_deref(), Some("aliked-t16/descriptors"));
        assert_eq!(section_for_graph("lightglue-aliked/layer_3.onnx").as_deref(), Some("lightglue/layer_3"));
        assert_eq!(section_for_graph("lightglue-aliked/encode.onnx").as_deref(), Some("lightglue/encode"));
        assert_eq!(section_for_graph("no-suffix"), None);
    }
}
