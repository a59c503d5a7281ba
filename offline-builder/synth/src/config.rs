//! Typed, nested generator settings. The presets below are the one source of defaults;
//! a TOML file may override any subset of fields (deep-merged over the preset, see
//! [`SynthConfig::with_overrides`]).

use serde::{Deserialize, Serialize};

use crate::SynthError;

/// Which world to build.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// About 12 x 8 m, small enough for the whole pipeline to run in CI.
    Ci,
    /// 50 x 50 m floor, 8 m walls, as Ress et al.'s evaluation hall.
    Hall,
}

impl std::str::FromStr for Preset {
    type Err = SynthError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "ci" => Ok(Preset::Ci),
            "hall" => Ok(Preset::Hall),
            other => Err(SynthError::Config(format!("unknown preset '{other}' (expected ci or hall)"))),
        }
    }
}

impl Preset {
    pub fn name(self) -> &'static str {
        match self {
            Preset::Ci => "ci",
            Preset::Hall => "hall",
        }
    }
}

/// Everything that decides what is generated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthConfig {
    pub world: WorldConfig,
    pub camera: CameraConfig,
    pub render: RenderConfig,
    pub photometric: PhotometricConfig,
    pub depth: DepthNoiseConfig,
    pub mapping: MappingConfig,
    pub query: QueryConfig,
}

/// Hall size and how its floor plan is cut into aisles and blocks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldConfig {
    pub width_m: f64,
    pub depth_m: f64,
    pub height_m: f64,
    /// Target size of a block between aisles (its long side), metres.
    pub block_size_m: [f64; 2],
    /// Aisle widths: narrow corridors, normal aisles, wide roads (metres).
    pub narrow_aisle_m: [f64; 2],
    pub normal_aisle_m: [f64; 2],
    pub wide_aisle_m: [f64; 2],
    /// Probabilities of a narrow / wide aisle (the rest are normal).
    pub p_narrow: f64,
    pub p_wide: f64,
    /// Structural column grid spacing (metres).
    pub column_spacing_m: f64,
    /// Fraction of blocks left empty (wide open areas with floor markings).
    pub p_open_block: f64,
    /// Side length of the ray caster's floor-plan grid cells.
    pub grid_cell_m: f64,
}

/// The robot camera. Intrinsics are given at full (1080p-class) resolution; images are
/// rendered and written at `1 / downscale` of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub full_width: u32,
    pub full_height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub downscale: u32,
    /// Optical centre above the floor.
    pub height_m: f64,
    /// Standard deviation of the slow pitch / roll wobble of the robot (degrees).
    pub wobble_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderConfig {
    /// Extra samples per pixel where the first sample differs from its neighbours
    /// (adaptive antialiasing).
    pub aa_samples: u32,
    /// Luminance difference to a neighbour that triggers supersampling.
    pub aa_contrast: f32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhotometricConfig {
    /// Per-frame random-walk step of the auto exposure (EV, one sigma).
    pub exposure_step_ev: f64,
    /// Bound of the exposure excursion (EV).
    pub exposure_max_ev: f64,
    /// Probability per frame of an auto-exposure jump (lights, sudden re-metering).
    pub exposure_jump_prob: f64,
    pub exposure_jump_ev: f64,
    /// Analogue gain range; higher gain, more noise.
    pub gain: [f64; 2],
    /// Relative brightness loss at the image corner.
    pub vignetting: f64,
    /// Read noise sigma (linear units, at gain 1) and shot-noise scale.
    pub read_noise: f64,
    pub shot_noise: f64,
    pub motion_blur: bool,
    pub exposure_time_s: f64,
    /// Time samples per pixel when motion blur is on.
    pub motion_blur_samples: u32,
}

/// Stereo-like depth: error grows with distance squared, holes where stereo matching fails.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthNoiseConfig {
    /// Depth sigma at 1 m; at z it is `sigma_at_1m * z^2`.
    pub sigma_at_1m: f64,
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Mean local relative luminance gradient (|dL| / L per pixel, 9x9 window) below
    /// which stereo matching fails.
    pub low_texture_threshold: f64,
    /// Half width of the invalid band along depth discontinuities (pixels).
    pub edge_hole_px: u32,
    /// Bend of inverse depth (second difference over inverse depth) counted as a
    /// discontinuity.
    pub edge_jump: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MappingConfig {
    pub speed_mps: f64,
    pub turn_rate_dps: f64,
    /// The simulated SLAM runs at this rate; keyframes are picked from it.
    pub fps: f64,
    pub keyframe_distance_m: f64,
    pub keyframe_angle_deg: f64,
    /// Amplitude of the robot's slow sideways wander about the aisle centre line.
    pub wander_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QueryConfig {
    pub fps: f64,
    pub speed_mps: f64,
    pub turn_rate_dps: f64,
    /// Lateral offsets from the mapping paths.
    pub offset_m: [f64; 2],
    /// Heading offsets when driving crab-wise or weaving (degrees).
    pub heading_offset_deg: [f64; 2],
    /// Frames to generate (the run is cut there).
    pub max_frames: usize,
    /// The run's last frames (of `max_frames`) stand still: a robot stopped for a precision fix.
    #[serde(default)]
    pub stop_frames: usize,
    /// Free space the camera keeps to any obstacle.
    pub clearance_m: f64,
}

impl SynthConfig {
    pub fn preset(preset: Preset) -> Self {
        let camera =
            CameraConfig { full_width: 1920, full_height: 1080, fx: 1100.0, fy: 1100.0, cx: 959.5, cy: 539.5, downscale: 4, height_m: 1.2, wobble_deg: 0.4 };
        let render = RenderConfig { aa_samples: 4, aa_contrast: 0.04 };
        let photometric = PhotometricConfig {
            exposure_step_ev: 0.06,
            exposure_max_ev: 0.7,
            exposure_jump_prob: 0.02,
            exposure_jump_ev: 0.5,
            gain: [1.0, 2.5],
            vignetting: 0.35,
            read_noise: 0.0015,
            shot_noise: 0.0003,
            motion_blur: false,
            exposure_time_s: 1.0 / 60.0,
            motion_blur_samples: 4,
        };
        let depth =
            DepthNoiseConfig { sigma_at_1m: 0.0015, min_range_m: 0.3, max_range_m: 10.0, low_texture_threshold: 0.012, edge_hole_px: 1, edge_jump: 0.02 };
        let mapping = MappingConfig { speed_mps: 0.5, turn_rate_dps: 30.0, fps: 10.0, keyframe_distance_m: 0.5, keyframe_angle_deg: 15.0, wander_m: 0.08 };
        let query = QueryConfig {
            fps: 10.0,
            speed_mps: 0.6,
            turn_rate_dps: 40.0,
            offset_m: [0.3, 2.0],
            heading_offset_deg: [15.0, 40.0],
            max_frames: 200,
            stop_frames: 20,
            clearance_m: 0.35,
        };
        match preset {
            Preset::Ci => SynthConfig {
                world: WorldConfig {
                    width_m: 12.0,
                    depth_m: 8.0,
                    height_m: 5.0,
                    block_size_m: [3.5, 5.0],
                    narrow_aisle_m: [1.2, 1.4],
                    normal_aisle_m: [1.5, 1.8],
                    wide_aisle_m: [2.4, 2.8],
                    p_narrow: 0.3,
                    p_wide: 0.2,
                    column_spacing_m: 4.0,
                    p_open_block: 0.0,
                    grid_cell_m: 1.0,
                },
                camera,
                render,
                photometric,
                depth,
                mapping,
                query: QueryConfig { max_frames: 300, ..query },
            },
            Preset::Hall => SynthConfig {
                world: WorldConfig {
                    width_m: 50.0,
                    depth_m: 50.0,
                    height_m: 8.0,
                    block_size_m: [5.0, 11.0],
                    narrow_aisle_m: [1.2, 1.6],
                    normal_aisle_m: [2.2, 3.0],
                    wide_aisle_m: [3.5, 5.0],
                    p_narrow: 0.3,
                    p_wide: 0.2,
                    column_spacing_m: 10.0,
                    p_open_block: 0.2,
                    grid_cell_m: 2.0,
                },
                camera,
                render,
                photometric,
                depth,
                mapping,
                query: QueryConfig { max_frames: 3000, ..query },
            },
        }
    }

    /// The preset with the fields of a TOML document laid over it (tables merge deeply,
    /// so `[photometric] motion_blur = true` leaves the other photometric fields alone).
    pub fn with_overrides(preset: Preset, toml_text: &str) -> Result<Self, SynthError> {
        let base = toml::Value::try_from(Self::preset(preset)).map_err(|e| SynthError::Config(format!("cannot serialise preset: {e}")))?;
        let over: toml::Value = toml::from_str(toml_text).map_err(|e| SynthError::Config(format!("bad config TOML: {e}")))?;
        let merged = merge(base, over);
        let cfg: SynthConfig = merged.try_into().map_err(|e| SynthError::Config(format!("bad config: {e}")))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Rejects settings the generator cannot honour, with the reason.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: &str| Err(SynthError::Config(m.to_string()));
        let w = &self.world;
        let finite_pos = |v: f64| v.is_finite() && v > 0.0;
        if !(finite_pos(w.width_m) && finite_pos(w.depth_m) && finite_pos(w.height_m)) {
            return bad("world size must be positive and finite");
        }
        if w.width_m < 6.0 || w.depth_m < 6.0 || w.width_m > 500.0 || w.depth_m > 500.0 {
            return bad("world width and depth must be between 6 and 500 m");
        }
        if w.height_m < 3.0 {
            return bad("world height must be at least 3 m");
        }
        if !finite_pos(w.grid_cell_m) || !finite_pos(w.column_spacing_m) {
            return bad("grid cell and column spacing must be positive");
        }
        for r in [w.block_size_m, w.narrow_aisle_m, w.normal_aisle_m, w.wide_aisle_m] {
            if !(finite_pos(r[0]) && r[1] >= r[0] && r[1].is_finite()) {
                return bad("size ranges must be [lo, hi] with 0 < lo <= hi");
            }
        }
        let c = &self.camera;
        if c.downscale == 0 || c.full_width / c.downscale < 8 || c.full_height / c.downscale < 8 {
            return bad("camera downscale must leave at least 8x8 pixels");
        }
        if !(finite_pos(c.fx) && finite_pos(c.fy) && c.cx.is_finite() && c.cy.is_finite()) {
            return bad("camera intrinsics must be finite, focal lengths positive");
        }
        if !(c.height_m > 0.2 && c.height_m < w.height_m - 0.5) {
            return bad("camera height must lie between 0.2 m and 0.5 m below the roof");
        }
        if self.render.aa_samples > 64 {
            return bad("render.aa_samples must be <= 64");
        }
        let p = &self.photometric;
        if !(p.gain[0] > 0.0 && p.gain[1] >= p.gain[0] && p.gain[1].is_finite())
            || p.motion_blur_samples == 0
            || !(p.exposure_time_s >= 0.0 && p.exposure_time_s < 1.0)
        {
            return bad("photometric gain range, blur samples or exposure time invalid");
        }
        let d = &self.depth;
        if !(d.max_range_m > d.min_range_m && d.min_range_m >= 0.0 && d.max_range_m <= 65.0) {
            return bad("depth range must satisfy 0 <= min < max <= 65 m (uint16 mm)");
        }
        let m = &self.mapping;
        if !(finite_pos(m.speed_mps) && finite_pos(m.turn_rate_dps) && finite_pos(m.fps)) {
            return bad("mapping speed, turn rate and fps must be positive");
        }
        if !(finite_pos(m.keyframe_distance_m) && finite_pos(m.keyframe_angle_deg)) {
            return bad("keyframe thresholds must be positive");
        }
        let q = &self.query;
        if !(finite_pos(q.speed_mps) && finite_pos(q.turn_rate_dps) && finite_pos(q.fps)) {
            return bad("query speed, turn rate and fps must be positive");
        }
        if !(q.offset_m[0] >= 0.0 && q.offset_m[1] >= q.offset_m[0]) {
            return bad("query offset range must be [lo, hi] with 0 <= lo <= hi");
        }
        if !(q.heading_offset_deg[0] >= 0.0 && q.heading_offset_deg[1] >= q.heading_offset_deg[0] && q.heading_offset_deg[1] <= 90.0) {
            return bad("query heading offsets must be [lo, hi] with 0 <= lo <= hi <= 90 deg");
        }
        if q.max_frames == 0 || q.max_frames > 1_000_000 {
            return bad("query.max_frames must be between 1 and 1000000");
        }
        if q.stop_frames > q.max_frames {
            return bad("query.stop_frames must be at most query.max_frames");
        }
        if !(q.clearance_m >= 0.0 && q.clearance_m < 1.0) {
            return bad("query.clearance_m must be in [0, 1) m");
        }
        if !(self.render.aa_contrast.is_finite() && self.render.aa_contrast >= 0.0) {
            return bad("render.aa_contrast must be finite and >= 0");
        }
        if !(d.sigma_at_1m.is_finite() && d.sigma_at_1m >= 0.0 && d.low_texture_threshold.is_finite() && d.edge_jump.is_finite() && d.edge_jump > 0.0) {
            return bad("depth noise parameters must be finite (sigma >= 0, edge_jump > 0)");
        }
        if !(p.vignetting.is_finite() && (0.0..1.0).contains(&p.vignetting) && p.read_noise >= 0.0 && p.shot_noise >= 0.0) {
            return bad("photometric vignetting must be in [0, 1), noise levels >= 0");
        }
        Ok(())
    }

    /// Output image size after downscaling.
    pub fn image_size(&self) -> (u32, u32) {
        (self.camera.full_width / self.camera.downscale, self.camera.full_height / self.camera.downscale)
    }
}

fn merge(base: toml::Value, over: toml::Value) -> toml::Value {
    match (base, over) {
        (toml::Value::Table(mut b), toml::Value::Table(o)) => {
            for (k, v) in o {
                let merged = match b.remove(&k) {
                    Some(bv) => merge(bv, v),
                    None => v,
                };
                b.insert(k, merged);
            }
            toml::Value::Table(b)
        }
        (_, o) => o,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid() {
        SynthConfig::preset(Preset::Ci).validate().unwrap();
        SynthConfig::preset(Preset::Hall).validate().unwrap();
        assert_eq!(SynthConfig::preset(Preset::Ci).image_size(), (480, 270));
    }

    #[test]
    fn overrides_merge_deeply_and_reject_unknown_keys() {
        let cfg = SynthConfig::with_overrides(Preset::Ci, "[photometric]\nmotion_blur = true\n").unwrap();
        assert!(cfg.photometric.motion_blur);
        assert_eq!(cfg.photometric.vignetting, SynthConfig::preset(Preset::Ci).photometric.vignetting);
        assert!(SynthConfig::with_overrides(Preset::Ci, "[camera]\nfocal = 3\n").is_err());
        assert!(SynthConfig::with_overrides(Preset::Ci, "[camera]\ndownscale = 0\n").is_err());
        assert!(SynthConfig::with_overrides(Preset::Ci, "not toml [").is_err());
        assert!(SynthConfig::with_overrides(Preset::Ci, "[query]\nmax_frames = 0\n").is_err());
        assert!(SynthConfig::with_overrides(Preset::Ci, "[depth]\nsigma_at_1m = nan\n").is_err());
        assert!(SynthConfig::with_overrides(Preset::Ci, "[world]\nwidth_m = -3.0\n").is_err());
    }
}
