//! `plumb-build build`: keyframes (+ a 3DGS PLY) to one bundle. One module per stage:
//!
//! 0. [`input`]: dataset, poses, depth, PLY header checked before any work.
//! 1. [`gaussians`]: PLY, RGB-D initialisation, or that trained (plumb-gs-train, resumable
//!    from checkpoints in the cache).
//! 2. [`keyframes`]: ALIKED on the photos, [`lift`]ed by sensor or rendered depth, then
//!    [`depth_fusion`]: each keypoint's depth re-estimated from the neighbouring keyframes' depth.
//! 3. [`renders`]: N sampled poses per keyframe, rendered, checked, ALIKED + rendered depth.
//! 4. [`global`]: VLAD vocabulary + PCA from the site, a global descriptor per view.
//! 5. [`scr`]: the SCR head trained on keyframes and renders (depth + reprojection loss).
//! 6. [`write`]: the bundle with compact encodings and their measured cost.
//!
//! Each stage receives only its slice of the configuration ([`Slices`]) and a [`StageContext`]
//! (cache, log) plus the [`tools`]; its result lives in the [`cache`] under a key of exactly
//! that slice and its upstream keys ([`stage_keys`] computes them all without running anything).

pub mod cache;
pub mod config;
pub mod depth_fusion;
pub mod gaussians;
pub mod global;
pub mod input;
pub mod keyframes;
pub mod lift;
pub mod outputs;
pub mod prune;
pub mod renders;
pub mod scr;
pub mod tools;
pub mod view_file;
pub mod write;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use plumb_bundle::{Bundle, Metadata, view_kind};
use plumb_gaussians::SampledAround;
use plumb_geometry::Pose;
use serde::Serialize;

use cache::Key;
pub use config::{BuildConfig, GaussianSource};
use lift::LiftStats;

/// Whether a stage ran, came from the cache, or finished what an interrupted run started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum StageOutcome {
    Computed,
    Cached,
    Resumed,
}

/// Progress lines and bars on stderr (bars only on a terminal); warnings always, and kept
/// for the report.
#[derive(Default)]
pub struct Log {
    pub quiet: bool,
    warnings: std::cell::RefCell<Vec<String>>,
}

impl Log {
    pub fn new(quiet: bool) -> Self {
        Self { quiet, warnings: Default::default() }
    }
    pub fn line(&self, s: impl AsRef<str>) {
        if !self.quiet {
            eprintln!("plumb-build: {}", s.as_ref());
        }
    }
    /// Something the user should know even with --quiet (a damaged cache entry recomputed).
    pub fn warn(&self, s: impl Into<String>) {
        let s = s.into();
        eprintln!("plumb-build: warning: {s}");
        self.warnings.borrow_mut().push(s);
    }
    pub fn warnings(&self) -> Vec<String> {
        self.warnings.borrow().clone()
    }
    pub fn bar(&self, len: u64, what: &str) -> ProgressBar {
        if self.quiet {
            return ProgressBar::hidden();
        }
        let b = ProgressBar::new(len);
        b.set_style(ProgressStyle::with_template("{msg:40} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta}").expect("valid template").progress_chars("=> "));
        b.set_message(what.to_string());
        b
    }
}

/// What every stage gets besides its configuration slice.
pub struct StageContext<'a> {
    pub cache: &'a cache::Cache,
    pub log: &'a Log,
}

/// The build configuration cut into what each stage reads.
#[derive(Debug, Clone, PartialEq)]
pub struct Slices {
    pub gaussians: gaussians::Config,
    pub keyframes: keyframes::Config,
    pub depth_fusion: depth_fusion::Config,
    pub renders: renders::Config,
    pub retrieval: global::Config,
    pub scr: scr::Config,
    pub write: write::Config,
    /// How renderer and extractor run (no stage result depends on it).
    pub tools: tools::ToolSettings,
}

impl Slices {
    /// `source` as [`gaussians::resolve_source`] gives it: with a PLY the initialisation and
    /// training settings are read by nobody, without training the training settings.
    pub fn of(cfg: &BuildConfig, source: GaussianSource) -> Self {
        let extraction = cfg.features.extraction();
        let render = cfg.render.options;
        Self {
            gaussians: gaussians::Config {
                init: (source != GaussianSource::Ply).then_some(gaussians::InitConfig { max_frames: cfg.gaussians.init_max_frames, options: cfg.init }),
                train: (source == GaussianSource::Train).then_some(gaussians::TrainConfig { options: cfg.gaussians.train, render }),
            },
            keyframes: keyframes::Config { extraction: extraction.clone(), lift: cfg.lift, render },
            depth_fusion: depth_fusion::Config { fusion: cfg.depth_fusion, lift: cfg.lift },
            renders: renders::Config {
                extraction: extraction.clone(),
                lift: cfg.lift,
                render,
                novel_views: cfg.novel_views,
                min_keypoints: cfg.render.min_keypoints,
                fusion: (cfg.depth_fusion.enabled && cfg.depth_fusion.renders).then_some(cfg.depth_fusion),
                work: cfg.work_poses,
                work_poses: Vec::new(),
            },
            retrieval: cfg.retrieval.clone(),
            scr: scr::Config { scr: cfg.scr.clone(), render },
            write: write::Config { encoding: cfg.encoding.clone(), extraction, render },
            tools: tools::ToolSettings { backend: cfg.render.backend, batch: cfg.render.batch, threads: cfg.features.threads },
        }
    }
}

/// Every stage's cache key (and the write step's), as [`run`] derives them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StageKeys {
    pub gaussians: Key,
    pub keyframes: Key,
    /// None when `[depth_fusion] enabled = false`; later stages read the fused views then.
    pub depth_fusion: Option<Key>,
    pub renders: Key,
    /// The cache folder of the keyframe renders: `renders` less the keypoint floor, which is
    /// judged on the cached files (a new floor renders nothing again).
    pub renders_folder: Key,
    pub retrieval: Key,
    /// None when `[scr] enabled = false`.
    pub scr: Option<Key>,
    pub write: Key,
}

/// The stage keys of `cfg` for inputs of key `inputs`, Gaussians from `source` (resolved) and
/// an SCR encoder graph of key `scr_encoder`, computed without running any stage.
pub fn stage_keys(cfg: &BuildConfig, inputs: Key, source: GaussianSource, scr_encoder: Key) -> StageKeys {
    let s = Slices::of(cfg, source);
    let g = gaussians::key(&s.gaussians, inputs);
    let lifted = keyframes::key(&s.keyframes, g, inputs);
    let fused = s.depth_fusion.fusion.enabled.then(|| depth_fusion::key(&s.depth_fusion, lifted, inputs));
    let kf = fused.unwrap_or(lifted);
    let rs = renders::key(&s.renders, g, inputs);
    let retrieval = global::key(&s.retrieval, &[kf, rs]);
    let scr = s.scr.scr.enabled.then(|| scr::key(&s.scr, scr_encoder, [kf, rs]));
    let mut upstream = vec![g, kf, rs, retrieval];
    upstream.extend(scr);
    let write = write::key(&s.write, &cfg.site, &upstream);
    StageKeys {
        gaussians: g,
        keyframes: lifted,
        depth_fusion: fused,
        renders: rs,
        renders_folder: renders::folder_key(&s.renders, g, inputs),
        retrieval,
        scr,
        write,
    }
}

/// The keyframe nearest `p` (by position): what a work-pose render names as its source.
fn nearest(keyframes: &[Pose], p: &Pose) -> usize {
    let d = |k: &Pose| (k.translation.vector - p.translation.vector).norm_squared();
    (0..keyframes.len()).min_by(|&a, &b| d(&keyframes[a]).total_cmp(&d(&keyframes[b]))).unwrap_or(0)
}

/// What to build from.
pub struct BuildArgs {
    pub dataset: PathBuf,
    pub gaussians: Option<PathBuf>,
    pub out: PathBuf,
    /// Where the caller will write the JSON report (checked before any work like `out`).
    pub report: Option<PathBuf>,
    /// The config file read (never overwritten by an output).
    pub config: Option<PathBuf>,
    /// Planned working locations (named pose file): renders around each (`[work_poses]`).
    pub work_poses: Option<PathBuf>,
}

#[derive(Debug, Clone, Serialize)]
pub struct StageTime {
    pub stage: &'static str,
    pub seconds: f64,
    pub outcome: StageOutcome,
    /// The process's peak resident memory during the stage, MiB (None where /proc cannot say).
    pub peak_rss_mib: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SectionSize {
    pub kind: String,
    pub name: String,
    pub count: u64,
    pub bytes: u64,
}

/// The build's summary: printed at the end and stored in the bundle's metadata (`build`).
#[derive(Debug, Clone, Serialize)]
pub struct BuildReport {
    pub out: PathBuf,
    pub renderer: Option<String>,
    pub gaussians: usize,
    /// "ply", "rgbd-init" or "trained".
    pub gaussians_source: &'static str,
    /// What training measured (`[gaussians] source = "train"`): held-out PSNR and depth error
    /// before and after, counts, seconds, the step a resumed run continued from.
    pub gaussians_training: Option<plumb_gs_train::TrainReport>,
    /// The SCR head (`[scr] enabled`): training images, buffer, steps and the head's fit on its
    /// buffer (median error, share within 5 / 10 cm and 10 px). Also in the bundle's `scr` metadata.
    pub scr: Option<scr::ScrReport>,
    pub keyframes: usize,
    pub render_candidates: usize,
    pub renders_accepted: usize,
    pub renders_rejected_inside_geometry: usize,
    pub renders_rejected_low_coverage: usize,
    pub renders_rejected_few_keypoints: usize,
    /// `--work-poses`: the poses read, and of the render candidates / accepted those around them.
    pub work_poses: usize,
    pub work_pose_render_candidates: usize,
    pub work_pose_renders_accepted: usize,
    pub keyframe_lifting: LiftStats,
    /// None when `[depth_fusion]` is off or the dataset has no depth.
    pub depth_fusion: Option<depth_fusion::FusionStats>,
    pub render_lifting: LiftStats,
    pub keypoints: u64,
    pub global_dim: usize,
    pub encoding_cost: write::EncodingCost,
    pub stages: Vec<StageTime>,
    pub total_seconds: f64,
    /// The build's peak resident memory, MiB: the largest of the stages'.
    pub peak_rss_mib: Option<f64>,
    pub bundle_bytes: u64,
    pub bytes_per_view: f64,
    /// Every section but the neural models, SCR head, retrieval model and Gaussians (views,
    /// keypoints, descriptors, codebook, cameras, metadata), per reference view.
    pub view_data_bytes_per_view: f64,
    pub sections: Vec<SectionSize>,
    pub cache_dir: PathBuf,
    /// Damaged cache entries recomputed, and the like.
    pub warnings: Vec<String>,
}

/// The peak resident memory since the last call (the stage just ended), then a new mark.
fn stage_peak_rss() -> Option<f64> {
    let peak = plumb_report::memory::peak_rss_mib();
    plumb_report::memory::reset_peak_rss();
    peak
}

/// Removes temporaries of earlier, killed writes of `out` (their process is gone).
fn remove_stale_temporaries(out: &Path) {
    let (Some(dir), Some(name)) = (out.parent(), out.file_name().and_then(|n| n.to_str())) else { return };
    let dir = if dir.as_os_str().is_empty() { Path::new(".") } else { dir };
    let prefix = format!(".{name}.tmp-");
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let file = e.file_name();
        let Some(pid) = file.to_str().and_then(|f| f.strip_prefix(&prefix)) else { continue };
        if pid.parse::<u32>().is_ok_and(|p| !Path::new(&format!("/proc/{p}")).exists()) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

pub fn run(args: &BuildArgs, cfg: &BuildConfig, log: &Log) -> anyhow::Result<BuildReport> {
    let t_all = Instant::now();
    let mut stages = Vec::new();
    plumb_report::memory::reset_peak_rss();
    let mut timed = |stage: &'static str, t: Instant, outcome: StageOutcome| {
        let seconds = t.elapsed().as_secs_f64();
        let peak_rss_mib = stage_peak_rss();
        let peak = peak_rss_mib.map(|m| format!(", peak {m:.0} MiB")).unwrap_or_default();
        log.line(format!("{stage}: {seconds:.2} s ({outcome:?}{peak})"));
        stages.push(StageTime { stage, seconds, outcome, peak_rss_mib });
    };
    cfg.check()?;
    let source = gaussians::resolve_source(cfg.gaussians.source, args.gaussians.is_some())?;
    // Every output path is checked before any work: a bad one costs seconds, not a build.
    outputs::check(args)?;
    remove_stale_temporaries(&args.out);

    let t = Instant::now();
    let inputs = input::check(&args.dataset, args.gaussians.as_deref(), log)?;
    let mut slices = Slices::of(cfg, source);
    if let Some(path) = &args.work_poses {
        let poses = crate::named_poses::read_named_poses(path).context("--work-poses")?;
        slices.renders.work_poses = poses.into_iter().map(|(name, pose)| renders::WorkPose { name, pose }).collect();
    }
    // Models are needed at the end; a missing one should fail now, not after rendering.
    write::model_files(&slices.write)?;
    timed("check inputs", t, StageOutcome::Computed);
    let cache = cache::Cache::open(cfg.cache.dir.as_deref(), cfg.cache.enabled)?;
    let ctx = StageContext { cache: &cache, log };

    let t = Instant::now();
    let map = gaussians::run(&slices.gaussians, &inputs, &ctx)?;
    timed("gaussians", t, map.outcome);
    let g = &map.gaussians;
    let mut tools = tools::Tools::new(g, slices.tools, log);

    let t = Instant::now();
    let kf = keyframes::run(&slices.keyframes, &inputs, map.key, &mut tools, &ctx)?;
    timed("keyframes", t, kf.outcome);

    let t = Instant::now();
    let (kf, fusion) = depth_fusion::run(&slices.depth_fusion, &inputs, kf, &ctx)?;
    if let Some(f) = &fusion {
        timed("depth fusion", t, kf.outcome);
        log.line(format!(
            "depth fusion: {} of {} keyframe keypoints re-estimated, {:.1} agreeing neighbours each, median depth change {:.1} mm",
            f.fused,
            f.keypoints,
            f.mean_measurements,
            f.median_shift_m * 1e3
        ));
    }

    let t = Instant::now();
    let renders::Renders { views: rs, accepted: samples, view_checked, report: rejection } = renders::run(&slices.renders, &inputs, map.key, &mut tools, &ctx)?;
    timed("renders", t, rs.outcome);
    log.line(format!(
        "renders: {} of {} accepted ({} inside geometry, {} low coverage, {} too few 3D keypoints)",
        rejection.accepted, rejection.candidates, rejection.inside_geometry, rejection.low_coverage, rejection.few_keypoints
    ));
    if rejection.work_candidates > 0 {
        log.line(format!(
            "renders: {} of them around {} work poses, {} accepted",
            rejection.work_candidates,
            slices.renders.work_poses.len(),
            rejection.work_accepted
        ));
    }

    let t = Instant::now();
    let all_files: Vec<PathBuf> = kf.files.iter().chain(&rs.files).cloned().collect();
    let global = global::run(&slices.retrieval, &all_files, kf.files.len(), &[kf.key, rs.key], &ctx)?;
    timed("retrieval", t, global.outcome);

    let t = Instant::now();
    let scr_model = scr::run(&slices.scr, &inputs, [kf.key, rs.key], &view_checked, &mut tools, &ctx)?;
    if let Some(m) = &scr_model {
        timed("scr", t, m.outcome);
    }

    let frames = inputs.dataset.frames();
    let mut entries: Vec<write::ViewEntry> = frames
        .iter()
        .zip(&kf.files)
        .map(|(f, file)| write::ViewEntry { file: file.clone(), kind: view_kind::KEYFRAME, name: f.name.clone(), source_keyframe: 0 })
        .collect();
    for (s, file) in samples.iter().zip(&rs.files) {
        let (name, source_keyframe) = match s.around {
            SampledAround::Keyframe(k) => (format!("{}-r{:03}", frames[k].name, s.index), k),
            SampledAround::WorkPose(w) => (format!("work-{}-r{:03}", slices.renders.work_poses[w].name, s.index), nearest(&inputs.poses, &s.pose)),
        };
        entries.push(write::ViewEntry { file: file.clone(), kind: view_kind::RENDER, name, source_keyframe: source_keyframe as u32 });
    }

    let kf_lift = view_file::total_stats(&kf.files)?;
    let render_lift = view_file::total_stats(&rs.files)?;
    let site =
        if cfg.site.is_empty() { args.out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "site".into()) } else { cfg.site.clone() };
    let mut meta = Metadata::new(site, env!("CARGO_PKG_VERSION"));
    meta.build_config = serde_json::to_value(cfg)?;
    meta.extra.insert(
        "inputs".into(),
        serde_json::json!({
            "dataset": args.dataset.display().to_string(),
            "gaussians": args.gaussians.as_ref().map(|p| p.display().to_string()),
            "inputs_hash": inputs.key.hex(),
        }),
    );

    let t = Instant::now();
    let cost_renderer = tools.renderer()?;
    // The renderer's description is known now (it may have been opened for the cost check only).
    let renderer_name = cost_renderer.describe();
    let first_pose = inputs.poses[0];
    let mut partial = serde_json::json!({
        "renderer": renderer_name,
        "render_candidates": rejection.candidates,
        "renders_accepted": rejection.accepted,
        "renders_rejected_inside_geometry": rejection.inside_geometry,
        "renders_rejected_low_coverage": rejection.low_coverage,
        "renders_rejected_few_keypoints": rejection.few_keypoints,
        "work_poses": slices.renders.work_poses.len(),
        "work_pose_render_candidates": rejection.work_candidates,
        "work_pose_renders_accepted": rejection.work_accepted,
        "keyframe_lifting": kf_lift,
        "depth_fusion": fusion,
        "render_lifting": render_lift,
        "gaussians": g.len(),
        "gaussians_source": map.source,
        "gaussians_training": map.training,
    });
    partial["stages_so_far"] = serde_json::to_value(&stages)?;
    meta.extra.insert("build".into(), partial);
    if let Some(m) = &scr_model {
        meta.extra.insert("scr".into(), serde_json::to_value(&m.report)?);
    }
    let camera = *inputs.dataset.color_camera();
    let cost = write::write_bundle(&args.out, &mut meta, &camera, &entries, &global, g, Some((cost_renderer, first_pose)), scr_model.as_ref(), &slices.write)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let t_write = t.elapsed().as_secs_f64();
    let peak_rss_mib = stage_peak_rss();
    let peak = peak_rss_mib.map(|m| format!(", peak {m:.0} MiB")).unwrap_or_default();
    log.line(format!("write bundle: {t_write:.2} s{peak}"));
    stages.push(StageTime { stage: "write bundle", seconds: t_write, outcome: StageOutcome::Computed, peak_rss_mib });

    let bundle = Bundle::open(&args.out)?;
    let summary = bundle.summary();
    let sections: Vec<SectionSize> =
        summary.sections.iter().map(|s| SectionSize { kind: s.kind.clone(), name: s.name.clone(), count: s.count, bytes: s.bytes }).collect();
    let view_bytes: u64 = summary
        .sections
        .iter()
        // Issue 18's measure: everything but the neural models, SCR head, retrieval model and Gaussians.
        .filter(|s| !["neural_model", "scr_head", "retrieval_model", "gaussians"].contains(&s.kind.as_str()))
        .map(|s| s.bytes)
        .sum();
    let n_views = entries.len().max(1) as f64;
    Ok(BuildReport {
        out: args.out.clone(),
        renderer: tools.renderer_used(),
        gaussians: g.len(),
        gaussians_source: map.source,
        gaussians_training: map.training.clone(),
        scr: scr_model.as_ref().map(|m| m.report.clone()),
        keyframes: frames.len(),
        render_candidates: rejection.candidates,
        renders_accepted: rejection.accepted,
        renders_rejected_inside_geometry: rejection.inside_geometry,
        renders_rejected_low_coverage: rejection.low_coverage,
        renders_rejected_few_keypoints: rejection.few_keypoints,
        work_poses: slices.renders.work_poses.len(),
        work_pose_render_candidates: rejection.work_candidates,
        work_pose_renders_accepted: rejection.work_accepted,
        keyframe_lifting: kf_lift,
        depth_fusion: fusion,
        render_lifting: render_lift,
        keypoints: kf_lift.kept() + render_lift.kept(),
        global_dim: global.model.output_dim(),
        encoding_cost: cost,
        peak_rss_mib: stages.iter().filter_map(|st| st.peak_rss_mib).reduce(f64::max),
        stages,
        total_seconds: t_all.elapsed().as_secs_f64(),
        bundle_bytes: summary.file_bytes,
        bytes_per_view: summary.file_bytes as f64 / n_views,
        view_data_bytes_per_view: view_bytes as f64 / n_views,
        sections,
        cache_dir: cache.root().to_path_buf(),
        warnings: log.warnings(),
    })
}

impl BuildReport {
    /// The end-of-build summary table.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let mb = |b: f64| b / (1024.0 * 1024.0);
        let _ = writeln!(
            s,
            "bundle      {} ({:.2} MiB, {:.1} KiB per reference view, {:.1} KiB of view data per view)",
            self.out.display(),
            mb(self.bundle_bytes as f64),
            self.bytes_per_view / 1024.0,
            self.view_data_bytes_per_view / 1024.0
        );
        let _ = writeln!(s, "renderer    {}", self.renderer.as_deref().unwrap_or("none needed (all views cached)"));
        let _ = writeln!(s, "gaussians   {} ({})", self.gaussians, self.gaussians_source);
        if let Some(t) = &self.gaussians_training {
            let _ = writeln!(s, "training    {}", t.summary());
        }
        let _ = writeln!(
            s,
            "views       {} keyframes + {} renders ({} candidates; rejected: {} inside geometry, {} low coverage, {} too few 3D keypoints)",
            self.keyframes,
            self.renders_accepted,
            self.render_candidates,
            self.renders_rejected_inside_geometry,
            self.renders_rejected_low_coverage,
            self.renders_rejected_few_keypoints
        );
        if self.work_poses > 0 {
            let _ = writeln!(
                s,
                "work poses  {}: {} of {} renders around them accepted (counted in the views above)",
                self.work_poses, self.work_pose_renders_accepted, self.work_pose_render_candidates
            );
        }
        if let Some(r) = &self.scr {
            let t = &r.training;
            let _ = writeln!(
                s,
                "scr         {} keyframe + {} render images, {} cells, {} steps in {:.0} s (buffer {:.0} s); fit on the buffer: median {:.3} m, {:.1} % within 10 cm, {:.1} % within 10 px{}",
                r.keyframe_images,
                r.render_images,
                t.samples,
                t.iterations,
                t.seconds,
                r.buffer_seconds,
                t.median_error_m,
                100.0 * t.within_10cm,
                100.0 * t.reproj_within_10px,
                match (r.regions.len(), r.region_model) {
                    (0, _) => String::new(),
                    (k, plumb_scr_train::RegionModel::Experts) => format!(", {k} region experts"),
                    (k, plumb_scr_train::RegionModel::OneHot) => format!(", {k} region codes"),
                }
            );
        }
        for (what, l) in [("keyframes", &self.keyframe_lifting), ("renders", &self.render_lifting)] {
            let _ = writeln!(
                s,
                "keypoints   {what}: {} detected, {} kept ({} sensor depth, {} rendered depth; {} sensor/render disagreements), dropped {} no depth, {} edge",
                l.detected,
                l.kept(),
                l.from_sensor,
                l.from_render,
                l.sensor_disagrees,
                l.dropped_no_depth,
                l.dropped_edge
            );
        }
        let c = &self.encoding_cost;
        let _ = writeln!(
            s,
            "encodings   local {}: cosine mean {:.6} min {:.6}; global {} (dim {}): cosine {:.6}, top-1 agreement {:.4} (f16 {:.4}, int8 {:.4})",
            c.local_encoding,
            c.local_mean_cosine,
            c.local_min_cosine,
            c.global_encoding,
            self.global_dim,
            c.global_mean_cosine,
            c.global_top1_agreement,
            c.global_top1_agreement_f16,
            c.global_top1_agreement_int8
        );
        let cap = match c.max_keypoints_per_view {
            0 => "no cap".to_string(),
            n => format!("at most {n} per view"),
        };
        let _ = writeln!(s, "            keypoints {}: {} written, {} cut ({cap})", c.keypoint_encoding, c.keypoints_written, c.keypoints_cut);
        let _ = writeln!(
            s,
            "            gaussians SH {} {:.1} B each, max position error {:.2e} m, PSNR {:.1} dB vs f32",
            c.gaussians_sh_degree, c.gaussians_bytes_per_gaussian, c.gaussians_max_position_error_m, c.gaussians_psnr_db
        );
        let _ = writeln!(s, "stages");
        for st in &self.stages {
            let peak = st.peak_rss_mib.map(|m| format!("{m:8.0} MiB peak")).unwrap_or_default();
            let _ = writeln!(s, "  {:14} {:9.2} s  {:9} {peak}", st.stage, st.seconds, format!("{:?}", st.outcome));
        }
        let peak = self.peak_rss_mib.map(|m| format!("{:9} {m:8.0} MiB peak", "")).unwrap_or_default();
        let _ = writeln!(s, "  {:14} {:9.2} s  {peak}", "total", self.total_seconds);
        let _ = writeln!(s, "sections");
        for sec in &self.sections {
            let _ = writeln!(s, "  {:20} {:26} {:>10} x  {:>12} B", sec.kind, sec.name, sec.count, sec.bytes);
        }
        s
    }
}
