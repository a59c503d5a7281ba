//! `plumb-build eval`: Ress et al.'s protocol in one command. Builds the two bundles of their
//! Table 1, (a) keyframes only and (b) keyframes + renders (sharing the build cache, so (b)
//! computes only what renders change), replays the query run on each with every method through
//! the runtime's own `plumb-run replay` (so latency is the robot process's), and writes the
//! report folder:
//!
//! | file | what |
//! |---|---|
//! | `report.md` | the table of Ress et al. side by side with plumb's, medians, localised share, wrong poses, latency, builds, figures |
//! | `report.json` | every figure of report.md and more: per-stage latency, build stages, effective configs, commit, machine, command |
//! | `cumulative-rotation.png`, `cumulative-translation.png` | share of queries within an error, the four configurations |
//! | `map-<method>.png` | top-down site map: reference views, renders, the query run coloured by the error with renders (b) |
//! | `latency-<method>.png` | latency histograms, (a) and (b) |
//! | `bundles/{a-keyframes,b-renders}.plumb`, `bundles/build-{a,b}.json` | the bundles and their build reports |
//! | `replays/replay-<method>-<a\|b>.json`, `replays/poses-<method>-<a\|b>.txt` | each replay's report and estimated trajectory (`--poses-format`) |

pub mod machine;
pub mod markdown;
pub mod paper;
pub mod plots;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use anyhow::Context;
use plumb_bundle::{Bundle, view_kind};
use plumb_dataset::Dataset;
use plumb_geometry::stats::LatencySummary;
use plumb_hgvl::RenderUse;
use plumb_report::{FrameReport, Method, PosesFormat, ReplayReport};
use serde::{Deserialize, Serialize};

use crate::build::{BuildArgs, BuildConfig, BuildReport, Log};

/// The two bundle configurations of Ress et al.'s Table 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// Keyframes only.
    A,
    /// Keyframes + views rendered from the Gaussians.
    B,
}

impl Variant {
    pub const ALL: [Variant; 2] = [Variant::A, Variant::B];

    pub fn key(self) -> &'static str {
        match self {
            Variant::A => "a",
            Variant::B => "b",
        }
    }

    pub fn label(self, renders_per_keyframe: usize) -> String {
        match self {
            Variant::A => "keyframes only".into(),
            Variant::B => format!("keyframes + {renders_per_keyframe} renders per keyframe"),
        }
    }

    fn bundle_file(self) -> &'static str {
        match self {
            Variant::A => "a-keyframes.plumb",
            Variant::B => "b-renders.plumb",
        }
    }
}

/// Everything one evaluation needs, checked (see `cmd::eval` for the command line).
pub struct EvalOptions {
    pub mapping: PathBuf,
    pub query: PathBuf,
    pub out: PathBuf,
    /// The build configuration of (b); (a) is the same with no renders.
    pub build_config: BuildConfig,
    pub build_config_path: Option<PathBuf>,
    pub runtime_config: Option<PathBuf>,
    pub methods: Vec<Method>,
    /// Replay every n-th query frame, per method.
    pub every: BTreeMap<Method, usize>,
    pub limit: Option<usize>,
    pub poses_format: PosesFormat,
    /// The runtime binary the replays run.
    pub plumb_run: PathBuf,
    pub quiet: bool,
}

impl EvalOptions {
    pub fn renders_per_keyframe(&self) -> usize {
        self.build_config.novel_views.per_keyframe
    }
}

/// One bundle of the evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct BundleEntry {
    pub variant: Variant,
    pub label: String,
    /// Relative to the report folder.
    pub path: PathBuf,
    pub keyframe_views: usize,
    pub render_views: usize,
    pub build: BuildReport,
}

/// One method replayed on one bundle: the figures of a Table 1 row and more.
#[derive(Debug, Clone, Serialize)]
pub struct ResultEntry {
    pub method: Method,
    pub variant: Variant,
    /// Every n-th query frame was replayed.
    pub every: usize,
    pub queries: usize,
    pub localized: usize,
    pub localized_pct: f64,
    /// Published poses more than 10 deg or 1 m off ground truth.
    pub wrong_poses: usize,
    pub scored: usize,
    pub unscored: usize,
    /// % of the scored queries within each threshold (failures count as misses).
    pub recall: BTreeMap<String, f64>,
    /// Medians over the scored queries, failures as infinitely wrong; None when half or more failed.
    pub median_rot_deg: Option<f64>,
    pub median_trans_m: Option<f64>,
    pub latency_ms: LatencySummary,
    pub stages_ms: Vec<(String, LatencySummary)>,
    pub setup_ms: f64,
    /// HGVL: how much of the evidence came from renders (None for SCR).
    pub renders: Option<RenderUseSummary>,
    /// Relative to the report folder.
    pub replay_report: PathBuf,
    pub poses: PathBuf,
}

/// How much HGVL's evidence came from renders, summed over the replayed frames: whether the
/// renders of bundle (b) are matched at all and carry poses (with keyframes only, all zero).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RenderUseSummary {
    /// Candidate views the matcher ran on, and how many of them were renders.
    pub matched_pairs: usize,
    pub render_pairs: usize,
    /// Matches over all those pairs, and over the render pairs.
    pub matches: usize,
    pub render_matches: usize,
    /// Inliers of the solved poses (published or not), and those whose 3D point is a render's.
    pub inliers: usize,
    pub render_inliers: usize,
    /// Frames whose solved pose has at least one render inlier.
    pub frames_with_render_inliers: usize,
}

impl RenderUseSummary {
    /// Sums the per-frame details of an HGVL replay; frames without details (a failed frame)
    /// add nothing, details without the render keys are an error (an older plumb-run).
    pub fn of_frames(frames: &[FrameReport]) -> anyhow::Result<Self> {
        let mut s = Self::default();
        for f in frames.iter().filter(|f| !f.details.is_null()) {
            let u: RenderUse = serde_json::from_value(f.details.clone()).with_context(|| {
                format!("replay frame {}: its HGVL details do not say what renders contributed (a plumb-run older than this plumb-build?)", f.name)
            })?;
            for c in u.candidates {
                let Some(m) = c.matches else { continue };
                s.matched_pairs += 1;
                s.matches += m;
                if c.render {
                    s.render_pairs += 1;
                    s.render_matches += m;
                }
            }
            s.inliers += u.inliers;
            s.render_inliers += u.render_inliers;
            s.frames_with_render_inliers += usize::from(u.render_inliers > 0);
        }
        Ok(s)
    }
}

/// report.json.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub tool: &'static str,
    pub version: &'static str,
    pub commit: &'static str,
    pub machine: machine::Machine,
    /// The command line that made this report.
    pub command: Vec<String>,
    pub started_unix_s: u64,
    pub wall_seconds: f64,
    pub mapping: PathBuf,
    pub query: PathBuf,
    pub query_frames: usize,
    pub renders_per_keyframe: usize,
    pub poses_format: PosesFormat,
    pub bundles: Vec<BundleEntry>,
    pub results: Vec<ResultEntry>,
    /// Ress et al.'s Table 1, the numbers to beat.
    pub reference: Vec<paper::Row>,
    /// The effective build configuration of (b); (a) differs only in novel_views.per_keyframe = 0.
    pub builder_config: BuildConfig,
    /// The effective runtime configuration of the replays (as plumb-run reports it).
    pub runtime_config: serde_json::Value,
    /// The report's own files, relative to the report folder.
    pub files: Vec<String>,
}

impl EvalReport {
    pub fn result(&self, method: Method, variant: Variant) -> Option<&ResultEntry> {
        self.results.iter().find(|r| r.method == method && r.variant == variant)
    }
}

/// What the plots draw besides the summary: every replayed frame, and the site.
pub struct Evidence {
    pub replays: Vec<(Method, Variant, ReplayReport)>,
    pub site: plots::Site,
}

/// Runs the evaluation and writes the report folder; returns the report.
pub fn run(opts: &EvalOptions, log: &Log) -> anyhow::Result<EvalReport> {
    let started = Instant::now();
    let started_unix_s = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let query = Dataset::open(&opts.query).with_context(|| format!("--query {}", opts.query.display()))?;
    anyhow::ensure!(query.has_poses(), "--query {}: the query run has no frame-XXXXXX.pose.txt: eval needs ground truth to score", opts.query.display());
    for dir in ["bundles", "replays"] {
        std::fs::create_dir_all(opts.out.join(dir)).with_context(|| format!("{}", opts.out.join(dir).display()))?;
    }

    let steps = 2 + opts.methods.len() * 2 + 1;
    let mut step = 0;
    let mut next = |what: String| {
        step += 1;
        log.line(format!("eval [{step}/{steps}] {what}"));
    };

    let mut bundles = Vec::new();
    for variant in Variant::ALL {
        next(format!("build ({}) {}", variant.key(), variant.label(opts.renders_per_keyframe())));
        bundles.push(build_variant(opts, variant, log)?);
    }

    let mut results = Vec::new();
    let mut replays = Vec::new();
    let mut runtime_config = serde_json::Value::Null;
    for &method in &opts.methods {
        for bundle in &bundles {
            let every = opts.every.get(&method).copied().unwrap_or(1);
            let which = if every == 1 { "every frame".to_string() } else { format!("every {} frame", ordinal(every)) };
            next(format!("replay {} on ({}), {which}", method.label(), bundle.variant.key()));
            let (entry, report) = replay(opts, method, bundle, every)?;
            runtime_config = report.config.clone();
            results.push(entry);
            replays.push((method, bundle.variant, report));
        }
    }

    next("report.md, report.json and plots".into());
    let site = plots::Site::of(&opts.out.join(&bundles[1].path), &query)?;
    let evidence = Evidence { replays, site };
    let mut report = EvalReport {
        tool: "plumb-build eval",
        version: env!("CARGO_PKG_VERSION"),
        commit: machine::COMMIT,
        machine: machine::Machine::this(),
        command: std::env::args().collect(),
        started_unix_s,
        wall_seconds: 0.0,
        mapping: opts.mapping.clone(),
        query: opts.query.clone(),
        query_frames: query.frames().len(),
        renders_per_keyframe: opts.renders_per_keyframe(),
        poses_format: opts.poses_format,
        bundles,
        results,
        reference: paper::RESS_ET_AL.to_vec(),
        builder_config: opts.build_config.clone(),
        runtime_config,
        files: Vec::new(),
    };
    let mut files = plots::draw_all(&evidence, &opts.out)?;
    files.extend(["report.md".to_string(), "report.json".to_string()]);
    report.files = files;
    report.wall_seconds = started.elapsed().as_secs_f64();
    let json = opts.out.join("report.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report)?).with_context(|| format!("{}", json.display()))?;
    let md = opts.out.join("report.md");
    std::fs::write(&md, markdown::render(&report)).with_context(|| format!("{}", md.display()))?;
    Ok(report)
}

/// Builds one bundle of the evaluation through the builder library (progress as `build`).
fn build_variant(opts: &EvalOptions, variant: Variant, log: &Log) -> anyhow::Result<BundleEntry> {
    let mut cfg = opts.build_config.clone();
    if variant == Variant::A {
        cfg.novel_views.per_keyframe = 0;
    }
    let rel = Path::new("bundles").join(variant.bundle_file());
    let report_rel = Path::new("bundles").join(format!("build-{}.json", variant.key()));
    let args = BuildArgs {
        dataset: opts.mapping.clone(),
        gaussians: None,
        out: opts.out.join(&rel),
        report: Some(opts.out.join(&report_rel)),
        config: opts.build_config_path.clone(),
        work_poses: None,
    };
    let build = crate::build::run(&args, &cfg, log).with_context(|| format!("building ({})", variant.key()))?;
    let path = opts.out.join(&report_rel);
    std::fs::write(&path, serde_json::to_string_pretty(&build)?).with_context(|| format!("{}", path.display()))?;
    let bundle = Bundle::open(opts.out.join(&rel))?;
    let views = bundle.views()?;
    let keyframe_views = views.iter().filter(|v| v.kind == view_kind::KEYFRAME).count();
    Ok(BundleEntry { variant, label: variant.label(opts.renders_per_keyframe()), path: rel, keyframe_views, render_views: views.len() - keyframe_views, build })
}

/// Replays the query run with `method` on `bundle` through `plumb-run replay`; its progress
/// bar and errors go to this process's stderr, its table is not repeated.
fn replay(opts: &EvalOptions, method: Method, bundle: &BundleEntry, every: usize) -> anyhow::Result<(ResultEntry, ReplayReport)> {
    let tag = format!("{}-{}", method.key(), bundle.variant.key());
    let report_rel = Path::new("replays").join(format!("replay-{tag}.json"));
    let poses_rel = Path::new("replays").join(format!("poses-{tag}.txt"));
    let mut cmd = Command::new(&opts.plumb_run);
    cmd.arg("replay").arg("--bundle").arg(opts.out.join(&bundle.path)).arg("--sequence").arg(&opts.query);
    cmd.args(["--method", method.key(), "--every", &every.to_string(), "--poses-format", opts.poses_format.key()]);
    cmd.arg("--report").arg(opts.out.join(&report_rel)).arg("--poses-out").arg(opts.out.join(&poses_rel));
    if let Some(c) = &opts.runtime_config {
        cmd.arg("--config").arg(c);
    }
    if let Some(n) = opts.limit {
        cmd.args(["--limit", &n.to_string()]);
    }
    if opts.quiet {
        cmd.arg("--quiet");
    }
    let out =
        cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::inherit()).output().with_context(|| format!("running {}", opts.plumb_run.display()))?;
    anyhow::ensure!(
        out.status.success(),
        "plumb-run replay --method {} on ({}) failed ({}); its error is above",
        method.key(),
        bundle.variant.key(),
        out.status
    );
    let report = ReplayReport::read(&opts.out.join(&report_rel)).map_err(anyhow::Error::msg)?;
    let renders = if method == Method::Hgvl { Some(RenderUseSummary::of_frames(&report.frames).context(report_rel.display().to_string())?) } else { None };
    let entry = ResultEntry {
        method,
        variant: bundle.variant,
        every,
        queries: report.queries,
        localized: report.localized,
        localized_pct: 100.0 * report.localized as f64 / report.queries.max(1) as f64,
        wrong_poses: report.wrong_poses,
        scored: report.scored,
        unscored: report.unscored,
        recall: report.recall.clone().unwrap_or_default(),
        median_rot_deg: report.median_rot_deg.flatten(),
        median_trans_m: report.median_trans_m.flatten(),
        latency_ms: report.latency_ms,
        stages_ms: report.stages_ms.clone(),
        setup_ms: report.setup_ms,
        renders,
        replay_report: report_rel,
        poses: poses_rel,
    };
    Ok((entry, report))
}

/// The runtime binary: `explicit`, else `plumb-run` beside this executable (a cargo target
/// folder, an install prefix), else on PATH.
pub fn find_plumb_run(explicit: Option<&Path>) -> anyhow::Result<PathBuf> {
    if let Some(p) = explicit {
        anyhow::ensure!(p.is_file(), "--plumb-run {}: no such file", p.display());
        return Ok(p.to_path_buf());
    }
    let beside = std::env::current_exe().ok().and_then(|e| e.parent().map(|d| d.join("plumb-run")));
    if let Some(p) = beside.as_ref().filter(|p| p.is_file()) {
        return Ok(p.clone());
    }
    if let Some(p) = std::env::var_os("PATH").and_then(|path| std::env::split_paths(&path).map(|d| d.join("plumb-run")).find(|p| p.is_file())) {
        return Ok(p);
    }
    anyhow::bail!(
        "plumb-run not found beside plumb-build ({}) or on PATH: build it (cargo build --release -p plumb-robot-runtime) or pass --plumb-run",
        beside.map_or_else(|| "?".into(), |p| p.display().to_string())
    )
}

/// The closing lines: each configuration's headline figures and the report's files.
pub fn summary(report: &EvalReport, out: &Path) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "eval: {} queries of {}; recall in % of all replayed queries", report.query_frames, report.query.display());
    let _ = writeln!(s, "{:10} {:>9} {:>9} {:>9} {:>10} {:>6} {:>9} {:>9}", "", "0.5°/2cm", "1.5°/5cm", "10°/1m", "localised", "wrong", "p50 ms", "p95 ms");
    for r in &report.results {
        let at = |k: &str| r.recall.get(k).copied().unwrap_or(0.0);
        let _ = writeln!(
            s,
            "{:10} {:9.1} {:9.1} {:9.1} {:9.1}% {:6} {:9.1} {:9.1}",
            markdown::row_label(r.method, r.variant),
            at("0.5deg_0.02m"),
            at("1.5deg_0.05m"),
            at("10deg_1m"),
            r.localized_pct,
            r.wrong_poses,
            r.latency_ms.p50,
            r.latency_ms.p95
        );
    }
    let _ = writeln!(s, "report: {}", out.join("report.md").display());
    let _ = writeln!(s, "files:  {}", report.files.join(", "));
    s
}

/// 2 -> "2nd", 3 -> "3rd", 11 -> "11th", 21 -> "21st".
fn ordinal(n: usize) -> String {
    let suffix = match (n % 10, n % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ordinals_read_as_english() {
        let got: Vec<String> = [1, 2, 3, 4, 10, 11, 12, 13, 21, 22, 103, 111].into_iter().map(ordinal).collect();
        assert_eq!(got, ["1st", "2nd", "3rd", "4th", "10th", "11th", "12th", "13th", "21st", "22nd", "103rd", "111th"]);
    }

    fn frame(details: serde_json::Value) -> FrameReport {
        FrameReport {
            name: "frame-000001".into(),
            localized: true,
            latency_ms: 1.0,
            inliers: 0,
            confidence: 0.0,
            failure: None,
            rot_err_deg: None,
            trans_err_m: None,
            unscored: None,
            stages_ms: Vec::new(),
            details,
            escalated: false,
        }
    }

    #[test]
    fn render_use_sums_matched_renders_and_refuses_details_without_it() {
        let details = |render_inliers: usize| {
            serde_json::json!({
                "inliers": 50, "render_inliers": render_inliers, "failure": null,
                "candidates": [
                    {"view": 0, "render": false, "matches": 40},
                    {"view": 9, "render": true, "matches": 20},
                    {"view": 4, "render": true, "matches": null},
                ]
            })
        };
        let frames = [frame(details(10)), frame(details(0)), frame(serde_json::Value::Null)];
        let u = RenderUseSummary::of_frames(&frames).unwrap();
        let want = RenderUseSummary {
            matched_pairs: 4,
            render_pairs: 2,
            matches: 120,
            render_matches: 40,
            inliers: 100,
            render_inliers: 10,
            frames_with_render_inliers: 1,
        };
        assert_eq!(u, want, "a candidate the matcher did not run on and a failed frame add nothing");
        let old = frame(serde_json::json!({"inliers": 50, "candidates": []}));
        let e = RenderUseSummary::of_frames(&[old]).unwrap_err();
        assert!(format!("{e:#}").contains("frame-000001"), "{e:#}");
    }
}
