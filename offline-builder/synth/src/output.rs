//! Generation end to end: world, runs, rendering, sensor models, files.

use std::path::{Path, PathBuf};
use std::time::Instant;

use plumb_dataset::{DatasetToml, DepthSection};
use plumb_geometry::{Pinhole, Pose};
use rayon::prelude::*;

use crate::SynthError;
use crate::config::{Preset, SynthConfig};
use crate::layout::{self, Layout};
use crate::render::{self, CamPose};
use crate::scene::{self, CameraSection, QueryEntry, RunSection, SceneToml};
use crate::sensor::{self, AutoExposure};
use crate::trajectory::{self, State};

/// How to run a generation (what to generate is [`SynthConfig`]).
#[derive(Debug, Clone)]
pub struct GenerateOptions {
    pub preset: Preset,
    pub seed: u64,
    pub out: PathBuf,
    /// Replace existing `mapping/` and `query/` folders.
    pub overwrite: bool,
}

/// What was written and how long it took (timings are not part of scene.toml, which must
/// be identical for identical inputs).
#[derive(Debug, Clone)]
pub struct SynthSummary {
    pub mapping_frames: usize,
    pub query_frames: usize,
    pub width: u32,
    pub height: u32,
    pub objects: usize,
    pub median_query_distance_m: f64,
    pub median_query_angle_deg: f64,
    pub seconds_world: f64,
    pub seconds_mapping: f64,
    pub seconds_query: f64,
}

pub const MAPPING_DIR: &str = "mapping";
pub const QUERY_DIR: &str = "query";
pub const SCENE_FILE: &str = "scene.toml";
/// Frames rendered together (bounds memory: about 3 MB per 480x270 frame).
const FRAME_CHUNK: usize = 8;

/// Generates the scene described by `cfg` into `opts.out`.
pub fn generate(cfg: &SynthConfig, opts: &GenerateOptions) -> Result<SynthSummary, SynthError> {
    cfg.validate()?;
    let t0 = Instant::now();
    let out = &opts.out;
    let dirs = [out.join(MAPPING_DIR), out.join(QUERY_DIR)];
    for d in &dirs {
        if d.exists() {
            let non_empty = std::fs::read_dir(d).map_err(|e| io(d, e))?.next().is_some();
            if non_empty && !opts.overwrite {
                return Err(SynthError::OutputExists(d.clone()));
            }
            std::fs::remove_dir_all(d).map_err(|e| io(d, e))?;
        }
        std::fs::create_dir_all(d).map_err(|e| io(d, e))?;
    }

    let layout = layout::generate(&cfg.world, opts.seed);
    let mapping = trajectory::mapping_run(&layout.graph, &cfg.mapping, opts.seed);
    let query = trajectory::query_run(&layout.world, &layout.graph, &layout.blocks, &cfg.query, opts.seed);
    let seconds_world = t0.elapsed().as_secs_f64();

    let (width, height) = cfg.image_size();
    let c = &cfg.camera;
    let k = plumb_dataset::scale_pinhole(
        &Pinhole { fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy },
        width as f64 / c.full_width as f64,
        height as f64 / c.full_height as f64,
    );

    let t1 = Instant::now();
    let kf_states: Vec<State> = mapping.keyframes.iter().map(|&i| mapping.states[i]).collect();
    let kf_poses = write_run(cfg, &layout, &k, &dirs[0], &mapping.states, &mapping.keyframes, opts.seed, 10)?;
    let seconds_mapping = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let all: Vec<usize> = (0..query.len()).collect();
    let q_poses = write_run(cfg, &layout, &k, &dirs[1], &query, &all, opts.seed, 20)?;
    let seconds_query = t2.elapsed().as_secs_f64();

    let queries: Vec<QueryEntry> = q_poses
        .iter()
        .zip(&query)
        .enumerate()
        .map(|(i, (p, s))| {
            let (kf, d, a) = scene::nearest_keyframe(p, &kf_poses);
            let (vk, vd, va) = scene::nearest_view(p, &kf_poses);
            QueryEntry {
                frame: frame_name(i),
                t_s: s.t,
                motion: s.motion,
                nearest_keyframe: frame_name(kf),
                distance_m: d,
                angle_deg: a,
                nearest_view_keyframe: frame_name(vk),
                view_distance_m: vd,
                view_angle_deg: va,
            }
        })
        .collect();
    let stats = scene::query_stats(&queries);
    let summary = SynthSummary {
        mapping_frames: kf_poses.len(),
        query_frames: q_poses.len(),
        width,
        height,
        objects: layout.world.objects.len(),
        median_query_distance_m: stats.median_distance_m,
        median_query_angle_deg: stats.median_angle_deg,
        seconds_world,
        seconds_mapping,
        seconds_query,
    };
    let doc = SceneToml {
        generator: format!("plumb-synth {}", env!("CARGO_PKG_VERSION")),
        preset: opts.preset.name().to_string(),
        seed: opts.seed,
        world: scene::world_section(cfg, &layout),
        camera: CameraSection {
            full_width: c.full_width,
            full_height: c.full_height,
            downscale: c.downscale,
            width,
            height,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        },
        mapping: RunSection {
            dir: MAPPING_DIR.into(),
            frames: kf_poses.len(),
            duration_s: run_duration(&kf_states),
            path_length_m: path_length(&mapping.states),
        },
        query: RunSection { dir: QUERY_DIR.into(), frames: q_poses.len(), duration_s: run_duration(&query), path_length_m: path_length(&query) },
        query_stats: stats,
        queries,
        config: cfg.clone(),
    };
    let text = toml::to_string(&doc).map_err(|e| SynthError::Config(format!("cannot write scene.toml: {e}")))?;
    let path = out.join(SCENE_FILE);
    std::fs::write(&path, text).map_err(|e| io(&path, e))?;
    Ok(summary)
}

fn io(path: &Path, source: std::io::Error) -> SynthError {
    SynthError::Io { path: path.to_path_buf(), source }
}

pub fn frame_name(i: usize) -> String {
    format!("frame-{i:06}")
}

fn run_duration(states: &[State]) -> f64 {
    match (states.first(), states.last()) {
        (Some(a), Some(b)) => b.t - a.t,
        _ => 0.0,
    }
}

fn path_length(states: &[State]) -> f64 {
    states.windows(2).map(|w| ((w[1].x - w[0].x).powi(2) + (w[1].y - w[0].y).powi(2)).sqrt()).sum()
}

/// The state at time t, interpolated between the dense states (clamped at the ends).
fn state_at(states: &[State], t: f64) -> State {
    let i = states.partition_point(|s| s.t <= t);
    if i == 0 {
        return states[0];
    }
    if i >= states.len() {
        return states[states.len() - 1];
    }
    let (a, b) = (&states[i - 1], &states[i]);
    let f = ((t - a.t) / (b.t - a.t).max(1e-12)).clamp(0.0, 1.0);
    let dyaw = (b.yaw - a.yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    State { t, x: a.x + (b.x - a.x) * f, y: a.y + (b.y - a.y) * f, yaw: a.yaw + dyaw * f, motion: a.motion }
}

/// Renders and writes the frames `pick` of one run; returns their ground-truth poses.
#[allow(clippy::too_many_arguments)]
fn write_run(
    cfg: &SynthConfig,
    layout: &Layout,
    k: &Pinhole,
    dir: &Path,
    states: &[State],
    pick: &[usize],
    seed: u64,
    stream: u64,
) -> Result<Vec<Pose>, SynthError> {
    let (width, height) = cfg.image_size();
    plumb_dataset::write_intrinsics_txt(&dir.join(plumb_dataset::COLOR_INTRINSICS_FILE), k)?;
    let mut stamps = String::new();
    for (i, &si) in pick.iter().enumerate() {
        stamps.push_str(&format!("{} {:.3}\n", frame_name(i), states[si].t));
    }
    let stamps_file = "timestamps.txt";
    std::fs::write(dir.join(stamps_file), stamps).map_err(|e| io(&dir.join(stamps_file), e))?;
    let meta = DatasetToml {
        description: Some(format!("plumb-synth {} run, seed {seed}", dir.file_name().and_then(|n| n.to_str()).unwrap_or("?"))),
        frame_rate: None,
        timestamps: Some(stamps_file.to_string()),
        camera: Default::default(),
        depth: DepthSection { units_per_metre: 1000.0, max_range_m: Some(cfg.depth.max_range_m), colour_from_depth: None },
        poses: Default::default(),
    };
    meta.write(dir)?;

    let cam = &cfg.camera;
    let ph = &cfg.photometric;
    let mut ae = AutoExposure::new(seed, stream);
    let mut poses = Vec::with_capacity(pick.len());
    // Frames are rendered a chunk at a time in parallel (rows inside each frame are parallel
    // too); only the auto exposure runs in frame order. Results do not depend on scheduling.
    let indexed: Vec<(usize, usize)> = pick.iter().copied().enumerate().collect();
    for chunk in indexed.chunks(FRAME_CHUNK) {
        let renders: Vec<(Pose, render::Render)> = chunk
            .par_iter()
            .map(|&(_, si)| {
                let s = states[si];
                let pose = trajectory::camera_pose(&s, cam.height_m, cam.wobble_deg, seed.wrapping_add(stream));
                let mut cam_poses = vec![CamPose::from_pose(&pose)];
                if ph.motion_blur && ph.motion_blur_samples > 1 && ph.exposure_time_s > 0.0 {
                    let n = ph.motion_blur_samples as usize;
                    cam_poses = (0..n)
                        .map(|j| {
                            let dt = (j as f64 / (n - 1) as f64 - 0.5) * ph.exposure_time_s;
                            let sj = if j == n / 2 { s } else { state_at(states, s.t + dt) };
                            CamPose::from_pose(&trajectory::camera_pose(&sj, cam.height_m, cam.wobble_deg, seed.wrapping_add(stream)))
                        })
                        .collect();
                }
                let r = render::render(&layout.world, k, width as usize, height as usize, &cam_poses, cfg.render.aa_samples, cfg.render.aa_contrast);
                (pose, r)
            })
            .collect();
        let exposures: Vec<_> = renders.iter().map(|(_, r)| ae.next(ph, sensor::mean_luma(r))).collect();
        chunk
            .par_iter()
            .zip(renders.par_iter())
            .zip(exposures.par_iter())
            .map(|((&(i, _), (pose, r)), e)| {
                let frame_seed = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ (stream << 40) ^ i as u64;
                let rgb = sensor::develop(r, *e, ph, frame_seed);
                let depth = sensor::depth_sensor(r, &cfg.depth, frame_seed);
                let name = frame_name(i);
                let img = image::RgbImage::from_raw(width, height, rgb).ok_or_else(|| SynthError::Config("image buffer size".into()))?;
                plumb_dataset::write_color_png(&dir.join(format!("{name}.color.png")), &img)?;
                plumb_dataset::write_depth_png(&dir.join(format!("{name}.depth.png")), &depth, width, height, 1000.0)?;
                plumb_dataset::write_pose_txt(&dir.join(format!("{name}.pose.txt")), pose)?;
                Ok(())
            })
            .collect::<Result<Vec<()>, SynthError>>()?;
        poses.extend(renders.into_iter().map(|(p, _)| p));
    }
    Ok(poses)
}
