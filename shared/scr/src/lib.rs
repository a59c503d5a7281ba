//! plumb-scr: scene coordinate regression at run time, at a fixed cost per frame.
//!
//! Per frame ([`Scr::localise`]): the camera image is resampled into the fixed network input
//! ([`input`], 480 x 270 by default, padded to 480 x 288), the frozen encoder and the site's
//! head run on ONNX Runtime ([`network`]) giving one scene coordinate per stride-8 cell, and a
//! DSAC*-style RANSAC with a fixed hypothesis budget turns them into a pose ([`ransac`]).
//! All buffers are allocated when the bundle is opened; the per-frame path of this crate does
//! not allocate (ONNX Runtime's own work inside a run is outside Rust's allocator; see the
//! README for what was measured).
//!
//! Bundle sections ([`sections`]): the encoder graph (`neural_model` `scr/encoder`), the head
//! graph (`scr_head` `scr/head`) and the [`ScrNormalisation`] (`scr_normalisation` `scr`).

pub mod error;
pub mod input;
pub mod network;
pub mod ransac;
pub mod regions;
pub mod tracking;

use std::time::Instant;

use nalgebra::{Vector2, Vector3};
use plumb_bundle::{Bundle, ScrNormalisation, ScrRegion, SectionKind};
use plumb_features::SessionOptions;
use plumb_geometry::pose::CamFromWorld;
use plumb_geometry::{Camera, Pose};
use serde::{Deserialize, Serialize};

pub use error::{FrameError, Result, ScrError};
pub use input::{Affine, InputGeometry, InputSizing, Photometric, resample};
pub use network::{Encoder, Head};
pub use ransac::{EngineStage, NoPose, PriorGate, RansacOptions, RansacResult, ScrRansac};
pub use regions::{RegionCodes, RegionOptions};
pub use tracking::TrackingOptions;

/// Section names in the bundle (the builder-to-runtime contract of plumb-bundle).
pub mod sections {
    pub use plumb_bundle::contract::{SCR_ENCODER as ENCODER, SCR_HEAD as HEAD, SCR_NORMALISATION as NORMALISATION, SCR_REGIONS as REGIONS};
}

/// Run-time settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct ScrOptions {
    pub session: SessionOptions,
    pub ransac: RansacOptions,
    /// Which region codes a frame tries (region-coded heads only).
    pub regions: RegionOptions,
    /// What the prior (the last published pose) buys a frame.
    pub tracking: TrackingOptions,
}

impl ScrOptions {
    /// Every value within what it can mean (keys relative to `[scr]`, e.g. `ransac.hypotheses`).
    pub fn validate(&self) -> std::result::Result<(), plumb_geometry::OptionError> {
        self.session.validate().map_err(|e| plumb_geometry::OptionError { key: e.key, value: e.value, allowed: e.allowed }.under("session"))?;
        self.ransac.validate().map_err(|e| e.under("ransac"))?;
        self.regions.validate().map_err(|e| e.under("regions"))?;
        self.tracking.validate().map_err(|e| e.under("tracking"))
    }
}

/// Wall time of one frame's stages, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct StageTimes {
    pub resample_ms: f64,
    pub encoder_ms: f64,
    pub head_ms: f64,
    pub ransac_ms: f64,
}

/// A pose SCR trusts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScrEstimate {
    /// Camera-to-world.
    pub pose: Pose,
    /// Inlier fraction of the cells, in [0, 1].
    pub confidence: f64,
}

/// Found (the estimate) or no pose (the reason): the same shape as plumb-geometry's
/// `PoseOutcome` and plumb-hgvl's outcome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ScrOutcome {
    Found(ScrEstimate),
    NoPose(NoPose),
}

impl ScrOutcome {
    pub fn estimate(&self) -> Option<&ScrEstimate> {
        match self {
            Self::Found(e) => Some(e),
            Self::NoPose(_) => None,
        }
    }
    pub fn pose(&self) -> Option<Pose> {
        self.estimate().map(|e| e.pose)
    }
    pub fn no_pose(&self) -> Option<NoPose> {
        match self {
            Self::Found(_) => None,
            Self::NoPose(r) => Some(*r),
        }
    }
}

/// One frame's answer: the outcome and what led to it (plain data, no heap).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScrOutput {
    pub outcome: ScrOutcome,
    /// Cells within the threshold at the final pose (also when it was not trusted).
    pub inliers: usize,
    /// Cells with a finite prediction.
    pub cells: usize,
    /// Soft inlier count of the winning hypothesis.
    pub soft_inliers: f64,
    /// Cells the winning code's hypotheses were sampled from (fewer than `cells` when the
    /// prior gate was on).
    pub sampled: usize,
    /// The best pose RANSAC found (camera-to-world), published or not: a caller that can check
    /// it another way (the runtime's guided refinement) starts from it.
    pub candidate: Option<Pose>,
    /// Whether the frame had a prior it used (gated sampling) and its pose came out within
    /// `[scr.tracking]`'s shift of it (published with the tracked inlier ratio).
    pub tracked: bool,
    /// The region code of the pose (region-coded heads), and how many codes the frame tried.
    pub region: Option<u16>,
    pub codes_tried: usize,
    pub times: StageTimes,
}

/// The SCR localiser with everything it needs preallocated.
pub struct Scr {
    geom: InputGeometry,
    norm: ScrNormalisation,
    encoder: Encoder,
    head: Head,
    with_s32: bool,
    /// Encoder channels of the head input; the region code's channels follow.
    feature_dim: usize,
    regions: RegionCodes,
    tracking: TrackingOptions,
    /// This frame's codes and each one's RANSAC result.
    candidates: Vec<u16>,
    results: Vec<RansacResult>,
    ransac: ScrRansac,
    /// Grid cells on the image (row-major grid indices) and their centres.
    cells: Vec<usize>,
    centres: Vec<Vector2<f64>>,
    points: Vec<Vector3<f64>>,
    /// Scene coordinates of the best code so far.
    best_points: Vec<Vector3<f64>>,
}

/// A rival pose this far from the winner is another place, not the same one (the wrong-pose
/// thresholds).
const RIVAL_DISTANCE_M: f64 = 1.0;
const RIVAL_ANGLE_DEG: f64 = 10.0;

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl Scr {
    /// Opens the SCR sections of `bundle` (the process's shared map: `Scr::open(&map, &opts)`
    /// like `Hgvl::open`); nothing of the bundle is kept, the graphs go into ONNX Runtime.
    pub fn open(bundle: &Bundle, opts: &ScrOptions) -> Result<Self> {
        let opts = *opts;
        let path = bundle.path().to_path_buf();
        let missing = |what| ScrError::MissingSection { path: path.clone(), what };
        let encoder = bundle.section_named(SectionKind::NeuralModel, sections::ENCODER).ok_or_else(|| missing("neural_model `scr/encoder`"))?;
        let head = bundle.section_named(SectionKind::ScrHead, sections::HEAD).ok_or_else(|| missing("scr_head `scr/head`"))?;
        let norm = bundle.section_named(SectionKind::ScrNormalisation, sections::NORMALISATION).ok_or_else(|| missing("scr_normalisation `scr`"))?;
        let norm: &[ScrNormalisation] = norm.as_slice()?;
        let [norm] = norm else {
            return Err(ScrError::BadSection { path, what: format!("scr_normalisation holds {} records, expected 1", norm.len()) });
        };
        let regions: &[ScrRegion] = match bundle.section_named(SectionKind::ScrRegions, sections::REGIONS) {
            Some(s) => s.as_slice()?,
            None => &[],
        };
        if let Some(r) = regions.iter().find(|r| !r.centre.iter().all(|v| v.is_finite())) {
            return Err(ScrError::BadSection { path, what: format!("scr_regions holds a non-finite centre {:?}", r.centre) });
        }
        let regions = regions.iter().map(|r| Vector3::new(r.centre[0] as f64, r.centre[1] as f64, r.centre[2] as f64)).collect();
        // Every error of a bundle's SCR names the bundle.
        Self::from_parts(encoder.bytes(), head.bytes(), *norm, regions, opts).map_err(|e| match e {
            ScrError::BadOptions(what) | ScrError::BadInput(what) => ScrError::BadSection { path: bundle.path().to_path_buf(), what },
            e @ (ScrError::MissingSection { .. } | ScrError::BadSection { .. } | ScrError::Bundle(_)) => e,
            other => ScrError::BadSection { path: bundle.path().to_path_buf(), what: other.to_string() },
        })
    }

    /// From the graphs' bytes, the normalisation and the region centres (empty: the head takes
    /// no region code).
    pub fn from_parts(encoder: &[u8], head: &[u8], norm: ScrNormalisation, regions: Vec<Vector3<f64>>, opts: ScrOptions) -> Result<Self> {
        opts.regions.validate().map_err(|e| ScrError::BadOptions(format!("regions.{e}")))?;
        opts.tracking.validate().map_err(|e| ScrError::BadOptions(format!("tracking.{e}")))?;
        if !(norm.scale > 0.0 && norm.scale.is_finite() && norm.centre.iter().all(|v| v.is_finite())) {
            return Err(ScrError::BadOptions(format!("SCR normalisation has scale {} and centre {:?}", norm.scale, norm.centre)));
        }
        if norm.stride as usize != input::STRIDE {
            return Err(ScrError::BadOptions(format!("SCR stride {} is not supported (only {})", norm.stride, input::STRIDE)));
        }
        let geom = InputGeometry::new(norm.input_width as usize, norm.input_height as usize)?;
        let encoder = Encoder::new(encoder, geom, opts.session)?;
        let (rows, cols) = encoder.grid();
        let mut head = Head::new(head, rows, cols, opts.session)?;
        // A one-hot head takes the region code as channels; an experts head takes the region
        // as its `expert` input.
        let codes = if head.has_experts() { 0 } else { regions.len() };
        if head.has_experts() && regions.is_empty() {
            return Err(ScrError::Graph { graph: "head", what: "holds region experts, but the bundle has no scr_regions".into() });
        }
        let with_s32 = if head.dim() == encoder.feature_dim(true) + codes {
            true
        } else if head.dim() == encoder.feature_dim(false) + codes {
            false
        } else {
            return Err(ScrError::Graph {
                graph: "head",
                what: format!(
                    "takes {} channels; the encoder gives {} (s8) or {} (s8 + s32), and the bundle has {codes} region codes",
                    head.dim(),
                    encoder.feature_dim(false),
                    encoder.feature_dim(true)
                ),
            });
        };
        let feature_dim = encoder.feature_dim(with_s32);
        if head.has_experts() {
            // Every region must have its expert: a graph with fewer fails here, not mid-run.
            head.set_expert((regions.len() - 1) as u16);
            head.run().map_err(|e| ScrError::Graph { graph: "head", what: format!("has no expert for each of the {} regions: {e}", regions.len()) })?;
            head.set_expert(0);
        }
        let cells = geom.image_cells();
        let centres = cells
            .iter()
            .map(|&i| {
                let (x, y) = geom.cell_centre(i / cols, i % cols);
                Vector2::new(x, y)
            })
            .collect();
        let ransac = ScrRansac::new(opts.ransac, cells.len())?;
        Ok(Self {
            geom,
            norm,
            encoder,
            head,
            with_s32,
            feature_dim,
            regions: RegionCodes::new(regions, opts.regions),
            tracking: opts.tracking,
            candidates: Vec::with_capacity(regions::MAX_CANDIDATES),
            results: Vec::with_capacity(regions::MAX_CANDIDATES),
            ransac,
            points: Vec::with_capacity(cells.len()),
            best_points: Vec::with_capacity(cells.len()),
            cells,
            centres,
        })
    }

    pub fn geometry(&self) -> &InputGeometry {
        &self.geom
    }

    /// Region codes of the head (0: none).
    pub fn region_count(&self) -> usize {
        self.regions.len()
    }

    /// Whether the head takes the s32 features too.
    pub fn uses_s32(&self) -> bool {
        self.with_s32
    }

    /// Scene coordinates of the last frame, one per on-image cell (world, metres).
    pub fn coordinates(&self) -> &[Vector3<f64>] {
        &self.points
    }

    /// Centres of the on-image cells, input pixels (same order as [`Self::coordinates`]).
    pub fn cell_centres(&self) -> &[Vector2<f64>] {
        &self.centres
    }

    /// Localises one frame without a prior (see [`Self::localise_near`]).
    pub fn localise(&mut self, rgb: &[u8], camera: &Camera) -> std::result::Result<ScrOutput, FrameError> {
        self.localise_near(rgb, camera, None)
    }

    /// Localises one frame: interleaved 8-bit RGB `rgb` of `camera`'s size; `prior` (the last
    /// published pose, camera-to-world) chooses the region codes a region-coded head tries.
    /// Errors are for bad input only; an engine failure inside the frame is a flagged outcome.
    pub fn localise_near(&mut self, rgb: &[u8], camera: &Camera, prior: Option<&Pose>) -> std::result::Result<ScrOutput, FrameError> {
        if prior.is_some_and(|p| !(p.translation.vector.iter().all(|v| v.is_finite()) && p.rotation.coords.iter().all(|v| v.is_finite()))) {
            return Err(FrameError::Input("prior pose is not finite".into()));
        }
        camera.validate().map_err(|e| FrameError::Input(format!("camera: {e}")))?;
        let (w, h) = (camera.width as usize, camera.height as usize);
        if rgb.len() != 3 * w * h {
            return Err(FrameError::Input(format!("image of {} bytes for a {w}x{h} camera (expected {})", rgb.len(), 3 * w * h)));
        }
        if w > input::MAX_SOURCE_SIDE || h > input::MAX_SOURCE_SIDE {
            return Err(FrameError::Input(format!("image of {w}x{h} pixels: each side must be at most {}", input::MAX_SOURCE_SIDE)));
        }
        let mut times = StageTimes::default();
        match self.run_frame(rgb, camera, prior, &mut times) {
            Ok(out) => Ok(out),
            Err(stage) => Ok(ScrOutput {
                outcome: ScrOutcome::NoPose(NoPose::Engine(stage)),
                inliers: 0,
                cells: 0,
                soft_inliers: 0.0,
                sampled: 0,
                candidate: None,
                tracked: false,
                region: None,
                codes_tried: 0,
                times,
            }),
        }
    }

    fn run_frame(&mut self, rgb: &[u8], camera: &Camera, prior: Option<&Pose>, times: &mut StageTimes) -> std::result::Result<ScrOutput, EngineStage> {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let t = Instant::now();
        let map = Affine::resize(w, h, &self.geom);
        resample(rgb, w, h, &map, Photometric::IDENTITY, &self.geom, self.encoder.input_mut()).map_err(|_| EngineStage::Resample)?;
        times.resample_ms = ms(t);

        let t = Instant::now();
        self.encoder.run().map_err(|_| EngineStage::Encoder)?;
        times.encoder_ms = ms(t);

        let (rows, cols) = self.geom.grid();
        let n = rows * cols;
        self.encoder.assemble(self.with_s32, &mut self.head.input_mut()[..self.feature_dim * n]).map_err(|_| EngineStage::Head)?;
        // A prior that kept giving no pose is not used until a frame is localised again.
        let prior = prior.filter(|_| self.regions.trusts_prior());
        self.regions.candidates(prior.map(|p| p.translation.vector), &mut self.candidates);
        let gate = prior.map(|p| PriorGate { prior: CamFromWorld::from_pose(p), radius_px: self.tracking.gate_px });
        let cam = self.geom.scale_camera(camera);
        self.results.clear();
        let mut best: Option<usize> = None;
        // A head without regions runs once, with no code.
        for j in 0..self.candidates.len().max(1) {
            let code = self.candidates.get(j).copied();
            let t = Instant::now();
            if let Some(code) = code.filter(|_| self.head.has_experts()) {
                self.head.set_expert(code);
            } else if let Some(code) = code {
                let input = self.head.input_mut();
                for k in 0..self.regions.len() {
                    input[(self.feature_dim + k) * n..(self.feature_dim + k + 1) * n].fill(if k == code as usize { 1.0 } else { 0.0 });
                }
            }
            self.head.run().map_err(|_| EngineStage::Head)?;
            let out = self.head.output();
            let (c, s) = (self.norm.centre, self.norm.scale as f64);
            self.points.clear();
            for &i in &self.cells {
                self.points.push(Vector3::new(c[0] as f64 + s * out[i] as f64, c[1] as f64 + s * out[n + i] as f64, c[2] as f64 + s * out[2 * n + i] as f64));
            }
            times.head_ms += ms(t);

            let t = Instant::now();
            let r = self.ransac.solve(&self.centres, &self.points, &cam, gate.as_ref()).map_err(|_| EngineStage::Ransac)?;
            times.ransac_ms += ms(t);
            self.results.push(r);
            if best.is_none_or(|b| r.inliers > self.results[b].inliers) {
                best = Some(j);
                std::mem::swap(&mut self.points, &mut self.best_points);
            }
        }
        std::mem::swap(&mut self.points, &mut self.best_points);
        let b = best.unwrap_or(0);
        let mut r = self.results[b];
        let tracked = prior.zip(r.pose).is_some_and(|(prior, p)| self.tracking.is_tracked(&p.to_pose(), prior));
        if tracked && r.failure == Some(NoPose::TooFewInliers) {
            let min_inliers = self.ransac.options().min_inliers;
            if r.inliers >= min_inliers && r.inliers as f64 >= self.tracking.min_inlier_ratio * r.cells as f64 {
                r.failure = None;
            }
        }
        self.regions.record(prior.is_some(), r.failure.is_none() && r.pose.is_some());
        let ambiguous = r.pose.is_some_and(|p| self.has_rival(b, &p.to_pose()));
        let outcome = match (r.failure, r.pose) {
            (None, Some(_)) if ambiguous => ScrOutcome::NoPose(NoPose::Ambiguous),
            (None, Some(p)) => ScrOutcome::Found(ScrEstimate { pose: p.to_pose(), confidence: r.inliers as f64 / r.cells.max(1) as f64 }),
            (Some(reason), _) => ScrOutcome::NoPose(reason),
            (None, None) => ScrOutcome::NoPose(NoPose::NoHypothesis),
        };
        Ok(ScrOutput {
            outcome,
            inliers: r.inliers,
            cells: r.cells,
            soft_inliers: r.soft_inliers,
            sampled: r.sampled,
            candidate: r.pose.map(|p| p.to_pose()),
            tracked,
            region: self.candidates.get(b).copied(),
            codes_tried: self.candidates.len(),
            times: *times,
        })
    }

    /// Whether another code of this frame supports a pose far from `pose` (more than 1 m or
    /// 10° away) with nearly as many inliers: two look-alike places.
    fn has_rival(&self, best: usize, pose: &Pose) -> bool {
        let need = self.regions_ambiguity_ratio() * self.results[best].inliers as f64;
        self.results.iter().enumerate().any(|(j, r)| {
            j != best
                && r.inliers as f64 >= need
                && r.pose.is_some_and(|p| {
                    let p = p.to_pose();
                    (p.translation.vector - pose.translation.vector).norm() > RIVAL_DISTANCE_M
                        || p.rotation.angle_to(&pose.rotation).to_degrees() > RIVAL_ANGLE_DEG
                })
        })
    }

    fn regions_ambiguity_ratio(&self) -> f64 {
        self.regions.options().ambiguity_ratio
    }
}
