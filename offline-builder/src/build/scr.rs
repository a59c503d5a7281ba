//! Stage: the site's SCR head (plumb-scr-train). The frozen encoder (the ALIKED backbone
//! graph) runs on augmented keyframes (sensor depth as targets) and every render that passed
//! the view check, keypoints or not (rendered depth where alpha >= `[scr] render_min_alpha`),
//! re-rendered here since the views stage keeps no images; the head is trained on the sampled cells and cached as ONNX with its
//! normalisation, so a rebuild with the same inputs and [scr] settings skips all of it.

use std::path::{Path, PathBuf};

use anyhow::Context;
use plumb_bundle::{ScrNormalisation, ScrRegion};
use plumb_features::{AlikedBackbone, SessionOptions};
use plumb_gaussians::SampledPose;
use plumb_render::RenderCamera;
use plumb_scr::{Encoder, InputGeometry, InputSizing};
use plumb_scr_train::{BufferBuilder, BufferOptions, DepthMap, RegionModel, Regions, SampleRegions, TrainStats, TrainingImage};
use serde::{Deserialize, Serialize};

use super::cache::{Key, KeyBuilder, read_usable, write_entry};
use super::config::ScrStage;
use super::input::Inputs;
use super::tools::Tools;
use super::{StageContext, StageOutcome};

/// What this stage reads from the build configuration (its cache key hashes all of it).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Config {
    pub scr: ScrStage,
    /// The accepted renders are rendered again with these.
    pub render: plumb_render::RenderOptions,
}

/// What the bundle gets.
pub struct ScrModel {
    pub encoder_path: PathBuf,
    pub head_onnx: Vec<u8>,
    pub normalisation: ScrNormalisation,
    /// The head's region codes, in code order (empty: no code).
    pub regions: Vec<ScrRegion>,
    pub report: ScrReport,
    pub outcome: StageOutcome,
}

/// The stage's record in the cache and in the bundle metadata (`scr`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ScrReport {
    pub input_width: u32,
    pub input_height: u32,
    pub encoder: String,
    pub with_s32: bool,
    pub centre: [f32; 3],
    pub scale: f32,
    /// Training images: keyframes and renders that passed the view check, each taken every
    /// `image_stride`-th (`[scr] max_images`).
    pub keyframe_images: usize,
    pub render_images: usize,
    #[serde(default = "one")]
    pub image_stride: usize,
    pub cells_per_image: usize,
    pub buffer_seconds: f64,
    /// Region centres of a region-coded head (camera positions, world metres), in code order.
    #[serde(default)]
    pub regions: Vec<[f32; 3]>,
    /// How the head tells its regions apart (one-hot code or experts; one_hot without regions,
    /// and in records written before experts existed).
    #[serde(default = "one_hot")]
    pub region_model: RegionModel,
    pub training: TrainStats,
}

fn one() -> usize {
    1
}

fn one_hot() -> RegionModel {
    RegionModel::OneHot
}

/// The smallest k such that every k-th keyframe and every k-th render are at most
/// `max_images` in all (`[scr] max_images`; 1 when all fit). Each list keeps its first image,
/// so a cap of 1 with both lists non-empty still takes 2.
fn image_stride(keyframes: usize, renders: usize, max_images: usize) -> usize {
    let taken = |k: usize| keyframes.div_ceil(k) + renders.div_ceil(k);
    let longest = keyframes.max(renders).max(1);
    let mut k = (keyframes + renders).div_ceil(max_images.max(1)).clamp(1, longest);
    // Rounding up each list separately can take one image too many.
    while taken(k) > max_images && k < longest {
        k += 1;
    }
    k
}

const HEAD_FILE: &str = "head.onnx";
const REPORT_FILE: &str = "scr.json";

fn load(dir: &Path, log: &super::Log) -> Option<(Vec<u8>, ScrReport)> {
    let head = read_usable(&dir.join(HEAD_FILE), log, |b| Ok(b.to_vec()))?;
    let report = read_usable(&dir.join(REPORT_FILE), log, |b| Ok(serde_json::from_slice(b)?))?;
    Some((head, report))
}

/// The encoder graph the stage uses (its bytes are part of the key).
pub fn encoder_path(cfg: &Config) -> anyhow::Result<PathBuf> {
    Ok(plumb_features::locate::model_file(&AlikedBackbone::graph_name(&cfg.scr.encoder))?)
}

/// The stage's cache key: its slice, the encoder graph's bytes and the view stages' keys.
pub fn key(cfg: &Config, encoder: Key, views: [Key; 2]) -> Key {
    KeyBuilder::new("scr", 5).config(cfg).key(encoder).key(views[0]).key(views[1]).finish()
}

/// The key of a file's bytes (the encoder graph).
pub fn file_key(path: &Path) -> anyhow::Result<Key> {
    Ok(KeyBuilder::new("file", 1).file(path)?.finish())
}

fn regions(r: &ScrReport) -> Vec<ScrRegion> {
    r.regions.iter().map(|&centre| ScrRegion { centre, reserved: 0 }).collect()
}

fn normalisation(r: &ScrReport) -> ScrNormalisation {
    ScrNormalisation {
        centre: r.centre,
        scale: r.scale,
        input_width: r.input_width,
        input_height: r.input_height,
        stride: plumb_scr::input::STRIDE as u32,
        reserved: 0,
    }
}

/// Trains (or takes from the cache) the head; `None` when `[scr] enabled = false`.
pub fn run(cfg: &Config, inputs: &Inputs, views: [Key; 2], renders: &[SampledPose], tools: &mut Tools, ctx: &StageContext) -> anyhow::Result<Option<ScrModel>> {
    let s = &cfg.scr;
    if !s.enabled {
        return Ok(None);
    }
    let log = ctx.log;
    let encoder_path = encoder_path(cfg)?;
    let key = key(cfg, file_key(&encoder_path)?, views);
    let dir = ctx.cache.stage_dir("scr", key)?;
    if let Some((head_onnx, report)) = load(&dir, log) {
        return Ok(Some(ScrModel {
            encoder_path,
            head_onnx,
            normalisation: normalisation(&report),
            regions: regions(&report),
            report,
            outcome: StageOutcome::Cached,
        }));
    }

    let ds = &inputs.dataset;
    let cam = *ds.color_camera();
    let geom = InputGeometry::for_camera(s.input_width, s.input_height, InputSizing::from_keys(s.keep_aspect, s.keep_pixels), cam.width, cam.height)?;
    let bytes = std::fs::read(&encoder_path).with_context(|| format!("{}", encoder_path.display()))?;
    let encoder = Encoder::new(&bytes, geom, SessionOptions { intra_threads: tools.settings().threads, ..Default::default() })?;
    let views_checked = renders.len();
    let stride = image_stride(ds.frames().len(), renders.len(), s.max_images);
    let keyframes: Vec<usize> = (0..ds.frames().len()).step_by(stride).collect();
    let renders: Vec<SampledPose> = renders.iter().step_by(stride).copied().collect();
    let images = keyframes.len() + renders.len();
    // passes = 0: as many augmented passes as fill the buffer (at most 16): a site with few
    // keyframes gets more augmented copies of each.
    let passes = if s.buffer.passes == 0 { (s.max_buffer_samples / (images * s.buffer.cells_per_image).max(1)).clamp(1, 16) } else { s.buffer.passes };
    let per_image = s.buffer.cells_per_image.min(s.max_buffer_samples / (images * passes).max(1)).max(1);
    let opts = BufferOptions { cells_per_image: per_image, passes, ..s.buffer };
    let mut builder = BufferBuilder::new(encoder, s.use_s32, opts);
    log.line(format!(
        "scr: encoder {} at {}x{} (padded {}x{}), {} images (of {} keyframes and {} renders, at stride {stride}) x {} passes x {} cells",
        s.encoder,
        geom.width,
        geom.height,
        geom.padded_width,
        geom.padded_height,
        images,
        ds.frames().len(),
        views_checked,
        opts.passes.max(1),
        per_image
    ));

    let t = std::time::Instant::now();
    let bar = log.bar(images as u64, "scr: encoder features");
    for &i in &keyframes {
        let f = &ds.frames()[i];
        let color = ds.load_color(f)?;
        let depth = ds.load_depth_in_colour(f)?;
        let depth = depth.as_ref().map(|d| DepthMap { metres: &d.metres, width: d.width as usize, height: d.height as usize, k: cam.pinhole });
        builder.add(&TrainingImage { rgb: color.as_raw(), camera: cam, pose: inputs.poses[i], depth }).with_context(|| f.name.clone())?;
        bar.inc(1);
    }
    for chunk in renders.chunks(tools.settings().batch.max(1)) {
        let cams: Vec<RenderCamera> = chunk.iter().map(|r| RenderCamera::from_camera(&cam, &r.pose)).collect::<Result<_, _>>()?;
        for (out, r) in tools.render(&cams, &cfg.render)?.iter().zip(chunk) {
            let rgb = out.color_rgb8();
            let metres: Vec<f32> = out.depth.iter().zip(&out.alpha).map(|(d, a)| if *a >= s.render_min_alpha { *d } else { 0.0 }).collect();
            let depth = Some(DepthMap { metres: &metres, width: out.width as usize, height: out.height as usize, k: cam.pinhole });
            builder.add(&TrainingImage { rgb: &rgb, camera: cam, pose: r.pose, depth })?;
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    let buffer_seconds = t.elapsed().as_secs_f64();
    let buf = builder.buffer;
    let (centre, scale) = plumb_scr_train::normalisation(&buf);
    log.line(format!(
        "scr: buffer of {} cells ({} with depth) in {buffer_seconds:.1} s; training {} steps of {}",
        buf.len(),
        buf.with_target(),
        s.train.iterations,
        s.train.batch
    ));

    let site_regions = (s.regions > 0).then(|| {
        let positions: Vec<_> = inputs.poses.iter().map(|p| p.translation.vector).collect();
        Regions::fit(&positions, s.regions, s.buffer.seed)
    });
    let of_sample = site_regions.as_ref().map(|r| r.of_samples(&buf));
    let codes = of_sample.as_deref().zip(site_regions.as_ref()).map(|(of_sample, r)| SampleRegions { of_sample, count: r.len() });
    let experts = codes.filter(|_| s.region_model == RegionModel::Experts);
    if let Some(r) = &site_regions {
        let how = if experts.is_some() { "one expert head per region" } else { "one-hot code as head input" };
        log.line(format!("scr: {} site regions (k-means of the keyframe positions), {how}", r.len()));
    }
    let steps = s.train.iterations * experts.map_or(1, |c| c.count);
    let bar = log.bar(steps as u64, "scr: training the head");
    let every = (steps / 5).max(1);
    let mut progress = |step: usize, loss: f64| {
        bar.set_position(step as u64 + 1);
        bar.set_message(format!("scr: training the head, loss {loss:.2}"));
        if step.is_multiple_of(every) && bar.is_hidden() {
            log.line(format!("scr: step {step} of {steps}, loss {loss:.2}"));
        }
    };
    let (head_onnx, training) = match experts {
        Some(codes) => {
            let (heads, training) = plumb_scr_train::train_experts(&buf, centre, scale, &s.train, codes, &mut progress)?;
            (plumb_scr_train::experts_to_onnx(&heads)?, training)
        }
        None => {
            let (head, training) = plumb_scr_train::train(&buf, centre, scale, &s.train, codes, &mut progress)?;
            (head.to_onnx(), training)
        }
    };
    bar.finish_and_clear();
    log.line(format!(
        "scr: trained {} steps in {:.1} s, loss {:.2} -> {:.2}; on the buffer: median error {:.3} m, {:.1} % within 10 cm, {:.1} % within 10 px",
        training.iterations,
        training.seconds,
        training.loss_start,
        training.loss_end,
        training.median_error_m,
        100.0 * training.within_10cm,
        100.0 * training.reproj_within_10px
    ));
    let report = ScrReport {
        input_width: geom.width as u32,
        input_height: geom.height as u32,
        encoder: AlikedBackbone::graph_name(&s.encoder),
        with_s32: s.use_s32,
        centre,
        scale,
        keyframe_images: keyframes.len(),
        render_images: renders.len(),
        image_stride: stride,
        cells_per_image: per_image,
        buffer_seconds,
        regions: site_regions.map_or(Vec::new(), |r| r.centres.iter().map(|c| [c.x as f32, c.y as f32, c.z as f32]).collect()),
        region_model: if experts.is_some() { RegionModel::Experts } else { RegionModel::OneHot },
        training,
    };
    write_entry(&dir.join(HEAD_FILE), &head_onnx)?;
    write_entry(&dir.join(REPORT_FILE), &serde_json::to_vec_pretty(&report)?)?;
    Ok(Some(ScrModel { encoder_path, head_onnx, normalisation: normalisation(&report), regions: regions(&report), report, outcome: StageOutcome::Computed }))
}

#[cfg(test)]
mod tests {
    use super::image_stride;

    #[test]
    fn the_stride_keeps_training_images_within_the_cap() {
        assert_eq!(image_stride(204, 114, 4000), 1, "a ci hall is untouched");
        assert_eq!(image_stride(2052, 0, 4000), 1);
        assert_eq!(image_stride(1, 1, 1), 1, "each list keeps its first image");
        assert_eq!(image_stride(0, 0, 5), 1);
        for (kf, r, max) in [(2052, 33_000, 4000), (3, 3, 5), (10, 0, 3), (7, 9, 4), (2046, 27_000, 4000), (5, 5, 2)] {
            let k = image_stride(kf, r, max);
            let taken = kf.div_ceil(k) + r.div_ceil(k);
            assert!(taken <= max, "{kf} + {r} at stride {k}: {taken} > {max}");
            assert!(k == 1 || kf.div_ceil(k - 1) + r.div_ceil(k - 1) > max, "{kf} + {r}: stride {k} is not the smallest");
        }
    }
}
