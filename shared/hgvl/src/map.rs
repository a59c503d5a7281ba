//! The reference map as HGVL reads it from a bundle: views with poses, keypoints with 3D points,
//! local and global descriptors, the VLAD model and the neural graphs. Everything is checked
//! once at open; per-view reads afterwards are bounds-checked slices of the mapped file.

use std::sync::{Arc, OnceLock};

use plumb_bundle::contract::{self, FeatureSettings};
use plumb_bundle::{Bundle, KeypointRecord, SectionKind, ViewRecord, view_kind};
use plumb_features::{FeaturesError, ModelStore, SessionOptions};
use plumb_gaussians::{CompactGaussians, decode_compact_up_to};
use plumb_geometry::{CamFromWorld, Camera, Pose};
use plumb_retrieval::{Encoding, LocalEncoding, ProductQuantiser, VladModel, decode_rows};

use crate::appearance::CellMap;
use crate::error::HgvlError;

/// Side of the cells the Gaussians are sorted into for culling renders, metres.
pub const GAUSSIAN_CELL_M: f32 = 2.0;
/// Sides of the voxels whose Gaussians the appearance check's renders merge into one, metres,
/// one per level of detail, finest first (each divides [`GAUSSIAN_CELL_M`]).
pub const APPEARANCE_VOXELS_M: [f32; 4] = [0.1, 0.2, 0.4, 1.0];

/// How the local descriptors decode: scalar rows, or product-quantised with the bundle's codebook.
enum LocalCodec {
    Rows(Encoding),
    Pq(ProductQuantiser),
}

pub struct ReferenceMap {
    bundle: Arc<Bundle>,
    camera: Camera,
    poses: Vec<Pose>,
    /// World-to-camera of each view (for frustum tests without recomputing inverses).
    world_to_cam: Vec<CamFromWorld>,
    /// Per view: a render (else a keyframe).
    renders: Vec<bool>,
    /// Some view is a render (asked on every retrieval).
    any_render: bool,
    local_section: String,
    local_encoding: LocalCodec,
    local_dim: usize,
    global_section: String,
    global_encoding: Encoding,
    global_dim: usize,
    vlad: VladModel,
    features: FeatureSettings,
    /// The bundle's Gaussians, decoded and sorted into cells on first use (the appearance
    /// check): tens of MiB that a robot which never meets a look-alike place does not hold.
    gaussians: OnceLock<Result<Option<CellMap>, String>>,
}

impl ReferenceMap {
    /// Checks that the (shared) bundle holds everything HGVL needs; keeps a reference to it.
    pub fn new(bundle: &Arc<Bundle>) -> Result<Self, HgvlError> {
        let bundle = Arc::clone(bundle);
        let path = bundle.path().to_path_buf();
        let bad = |what: String| HgvlError::Map { path: path.clone(), what };
        let features = bundle.feature_settings()?;
        let cameras = bundle.cameras()?;
        let camera = cameras.first().ok_or_else(|| bad("bundle has no camera".into()))?.to_camera();
        camera.validate().map_err(|e| bad(format!("bundle camera: {e}")))?;
        let views = bundle.views()?;
        if views.is_empty() {
            return Err(bad("bundle has no reference views".into()));
        }
        if views.iter().any(|v| v.camera_id != 0) {
            return Err(bad("reference views with several cameras are not supported yet".into()));
        }
        let n_keypoints = bundle.keypoint_store()?.len();
        for v in views {
            let end = v.first_keypoint.checked_add(v.keypoint_count as u64);
            if end.is_none_or(|e| e > n_keypoints as u64) {
                return Err(bad(format!("view {} keypoint range exceeds the keypoint section", v.name_str())));
            }
        }
        let encoded = |kind: SectionKind, name: String, what: &str| -> Result<(String, Encoding, usize, u64), HgvlError> {
            let s = bundle.require(kind)?;
            let label = contract::encoding_label(s.name()).unwrap_or("");
            let encoding = Encoding::from_label(label).ok_or_else(|| bad(format!("{what} section '{}' names no known encoding (f32, f16, i8)", s.name())))?;
            if s.name() != name.replace("{}", label) {
                return Err(bad(format!("{what} section is '{}', expected '{}'", s.name(), name.replace("{}", label))));
            }
            Ok((s.name().to_string(), encoding, s.element_size() as usize / encoding.bytes_per_value(), s.element_count()))
        };
        let (local_section, local_encoding, local_dim, local_rows) = {
            let s = bundle.require(SectionKind::LocalDescriptors)?;
            let label = contract::encoding_label(s.name()).unwrap_or("");
            let expected = contract::local_descriptors(&features.model, label);
            if s.name() != expected {
                return Err(bad(format!("local descriptor section is '{}', expected '{expected}'", s.name())));
            }
            let encoding = match LocalEncoding::from_label(label) {
                Some(LocalEncoding::Rows(e)) => LocalCodec::Rows(e),
                Some(LocalEncoding::Pq(m)) => {
                    let name = contract::descriptor_codebook(s.name());
                    let book = bundle
                        .section_named(SectionKind::DescriptorCodebook, &name)
                        .ok_or_else(|| bad(format!("local descriptors '{}' are product-quantised but no descriptor_codebook '{name}' is stored", s.name())))?;
                    let (_, values) = book.as_rows::<f32>()?;
                    if s.element_size() as usize != m {
                        return Err(bad(format!("local descriptors '{}': rows of {} bytes, {m} expected", s.name(), s.element_size())));
                    }
                    let pq = ProductQuantiser::from_codebook(values, values.len() / plumb_retrieval::pq::CENTROIDS, m)
                        .map_err(|e| bad(format!("descriptor codebook '{name}': {e}")))?;
                    LocalCodec::Pq(pq)
                }
                None => return Err(bad(format!("local descriptor section '{}' names no known encoding (f32, f16, i8, pq<m>)", s.name()))),
            };
            let dim = match &encoding {
                LocalCodec::Rows(e) => s.element_size() as usize / e.bytes_per_value(),
                LocalCodec::Pq(pq) => pq.dim(),
            };
            (s.name().to_string(), encoding, dim, s.element_count())
        };
        if local_rows != n_keypoints as u64 || local_dim != 128 {
            return Err(bad(format!(
                "local descriptors: {local_rows} rows of {local_dim} values for {n_keypoints} keypoints; 128-d ALIKED rows, one per keypoint, expected"
            )));
        }
        let (global_section, global_encoding, global_dim, global_rows) =
            encoded(SectionKind::GlobalDescriptors, contract::global_descriptors("{}"), "global descriptor")?;
        if global_rows != views.len() as u64 {
            return Err(bad(format!("{global_rows} global descriptors for {} views", views.len())));
        }
        let vlad_bytes = bundle
            .section_named(SectionKind::RetrievalModel, contract::RETRIEVAL_MODEL)
            .ok_or_else(|| bad(format!("no retrieval_model section '{}'", contract::RETRIEVAL_MODEL)))?
            .bytes();
        let vlad = VladModel::from_bytes(vlad_bytes).map_err(|e| bad(format!("retrieval model: {e}")))?;
        if vlad.output_dim() != global_dim || vlad.local_dim() != local_dim {
            return Err(bad(format!(
                "retrieval model maps {}-d descriptors to {} values, the index holds {global_dim}-d rows of {local_dim}-d features",
                vlad.local_dim(),
                vlad.output_dim()
            )));
        }
        let poses: Vec<Pose> = views.iter().map(ViewRecord::pose).collect();
        if poses.iter().any(|p| !p.translation.vector.iter().chain(p.rotation.coords.iter()).all(|x| x.is_finite())) {
            return Err(bad("a reference view has a non-finite pose".into()));
        }
        let world_to_cam = poses.iter().map(CamFromWorld::from_pose).collect();
        let renders: Vec<bool> = views.iter().map(|v| v.kind == view_kind::RENDER).collect();
        let any_render = renders.contains(&true);
        Ok(Self {
            bundle,
            camera,
            poses,
            world_to_cam,
            renders,
            any_render,
            local_section,
            local_encoding,
            local_dim,
            global_section,
            global_encoding,
            global_dim,
            vlad,
            features,
            gaussians: OnceLock::new(),
        })
    }

    pub fn bundle(&self) -> &Bundle {
        &self.bundle
    }

    /// The map's Gaussians merged per voxel at the levels of [`APPEARANCE_VOXELS_M`] and sorted into cells of
    /// [`GAUSSIAN_CELL_M`] (None: the bundle holds none), decoded once: what the appearance
    /// check renders.
    pub fn gaussians(&self) -> Result<Option<&CellMap>, HgvlError> {
        let decoded = self.gaussians.get_or_init(|| {
            let Some(section) = self.bundle.section(SectionKind::Gaussians) else { return Ok(None) };
            let bad = |e: plumb_gaussians::CompactError| format!("gaussians section '{}': {e}", section.name());
            // The renders draw the base colour only (`merged` keeps degree 0): the higher bands,
            // most of a decoded map's bytes, are never decoded.
            let g = decode_compact_up_to(&CompactGaussians::from_bytes(section.bytes()).map_err(bad)?, 0).map_err(bad)?;
            Ok(Some(CellMap::detailed(&g, GAUSSIAN_CELL_M, &APPEARANCE_VOXELS_M)))
        });
        match decoded {
            Ok(g) => Ok(g.as_ref()),
            Err(what) => Err(HgvlError::Map { path: self.bundle.path().to_path_buf(), what: what.clone() }),
        }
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
    /// The view was rendered from the Gaussians (else it is a keyframe).
    pub fn is_render(&self, view: usize) -> bool {
        self.renders.get(view).copied().unwrap_or(false)
    }
    /// The map holds renders.
    pub fn has_renders(&self) -> bool {
        self.any_render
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

    fn missing_view(&self, view: usize) -> HgvlError {
        HgvlError::Map { path: self.bundle.path().to_path_buf(), what: format!("no reference view {view}") }
    }

    pub fn view(&self, view: usize) -> Result<&ViewRecord, HgvlError> {
        self.bundle.views()?.get(view).ok_or_else(|| self.missing_view(view))
    }

    /// The view's keypoints (pixels in the bundle camera, world points), decoded from the
    /// bundle's encoding (format 1.0 records or 1.1 compact ones). Ranges were checked against
    /// the section when the map was opened.
    pub fn keypoints(&self, view: usize) -> Result<Vec<KeypointRecord>, HgvlError> {
        let v = self.view(view)?;
        Ok(self.bundle.view_keypoints(v)?)
    }

    /// The view's local descriptors decoded to f32 (keypoints x 128).
    pub fn local_descriptors(&self, view: usize) -> Result<Vec<f32>, HgvlError> {
        let v = self.view(view)?;
        let section = self.section(SectionKind::LocalDescriptors, &self.local_section)?;
        let row = section.element_size() as usize;
        let start = v.first_keypoint as usize * row;
        let bytes = section.bytes().get(start..start + v.keypoint_count as usize * row).ok_or_else(|| self.missing_view(view))?;
        let decoded = match &self.local_encoding {
            LocalCodec::Rows(e) => decode_rows(bytes, *e),
            LocalCodec::Pq(pq) => pq.decode(bytes),
        };
        decoded.map_err(|e| HgvlError::Map { path: self.bundle.path().to_path_buf(), what: format!("local descriptors: {e}") })
    }

    /// The global index: encoded rows, one per view.
    pub fn global_index(&self) -> Result<(&[u8], Encoding, usize), HgvlError> {
        let s = self.section(SectionKind::GlobalDescriptors, &self.global_section)?;
        Ok((s.bytes(), self.global_encoding, self.global_dim))
    }

    fn section(&self, kind: SectionKind, name: &str) -> Result<plumb_bundle::Section<'_>, HgvlError> {
        self.bundle
            .section_named(kind, name)
            .ok_or_else(|| HgvlError::Map { path: self.bundle.path().to_path_buf(), what: format!("no {} section '{name}'", kind.label()) })
    }

    /// The bundle's neural graphs as a [`ModelStore`].
    pub fn models(&self) -> BundleModels<'_> {
        BundleModels { bundle: &self.bundle }
    }
}

/// Graphs from a bundle's `neural_model` sections: deploying stays copying one file.
pub struct BundleModels<'a> {
    bundle: &'a Bundle,
}

impl ModelStore for BundleModels<'_> {
    fn session(&self, name: &str, opts: SessionOptions) -> plumb_features::Result<ort::session::Session> {
        let missing = || FeaturesError::ModelMissing(format!("{}: neural_model {name}", self.bundle.path().display()).into());
        let section = contract::section_for_graph(name).ok_or_else(missing)?;
        let s = self.bundle.section_named(SectionKind::NeuralModel, &section).ok_or_else(missing)?;
        plumb_features::runtime::session_from_memory(name, s.bytes(), opts)
    }
}
