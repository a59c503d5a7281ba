//! The replay report: one JSON document per `plumb-run replay --report FILE`, the contract
//! between the runtime that measures and the tools that read the measurements
//! (`plumb-build eval`, users' scripts). Keys are only ever added; readers of an older report
//! get the added keys' defaults.
//!
//! `config` is generic: the runtime writes its typed `RuntimeConfig`, a reader that only passes
//! the effective settings on reads them as [`serde_json::Value`].

pub mod memory;
pub mod stdout;

use std::collections::BTreeMap;
use std::path::PathBuf;

use plumb_geometry::stats::LatencySummary;
use serde::{Deserialize, Serialize};

/// The localisation method a replay ran.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Hierarchical geometry-based localisation: the precision fix.
    Hgvl,
    /// Scene coordinate regression: the continuous pose.
    Scr,
}

impl Method {
    pub const ALL: [Method; 2] = [Method::Hgvl, Method::Scr];

    /// The command-line and report name (`hgvl`, `scr`).
    pub fn key(self) -> &'static str {
        match self {
            Method::Hgvl => "hgvl",
            Method::Scr => "scr",
        }
    }

    /// The name in tables (`HGVL`, `SCR`).
    pub fn label(self) -> &'static str {
        match self {
            Method::Hgvl => "HGVL",
            Method::Scr => "SCR",
        }
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Method::ALL.into_iter().find(|m| m.key() == s).ok_or_else(|| format!("unknown method `{s}` (hgvl | scr)"))
    }
}

/// The pose prior a replay gave the localiser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum PriorKind {
    /// No pose prior.
    None,
    /// Ground truth perturbed by Gaussian noise (--prior-noise-m, --prior-noise-deg): a stand-in
    /// for the prediction of a motion model or the last published pose.
    GtNoise,
    /// The previous frame's own result (none after a frame without a pose): what the live
    /// loop gives SCR, never ground truth.
    Track,
}

/// The trajectory file format of `replay --poses-out` (and of `plumb-build eval`):
/// `plumb` (`name tx ty tz qx qy qz qw`, camera-to-world), `tum` (`timestamp tx ty tz qx qy qz
/// qw`, camera-to-world, the dataset's timestamps else the frame index) or `colmap` (an
/// `images.txt`, world-to-camera).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum PosesFormat {
    #[default]
    Plumb,
    Tum,
    Colmap,
}

impl PosesFormat {
    /// The command-line name.
    pub fn key(self) -> &'static str {
        match self {
            PosesFormat::Plumb => "plumb",
            PosesFormat::Tum => "tum",
            PosesFormat::Colmap => "colmap",
        }
    }
}

/// One frame's line of the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameReport {
    pub name: String,
    pub localized: bool,
    pub latency_ms: f64,
    pub inliers: usize,
    pub confidence: f64,
    pub failure: Option<String>,
    pub rot_err_deg: Option<f64>,
    pub trans_err_m: Option<f64>,
    /// Why the frame is not scored (no pose.txt, or an unreadable one); absent when scored.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unscored: Option<String>,
    /// Per-stage wall time, in the order the stages ran.
    pub stages_ms: Vec<(String, f64)>,
    /// The localiser's own per-frame details (method-specific).
    #[serde(default)]
    pub details: serde_json::Value,
    /// SCR had given no pose for `--escalate-after` frames in a row, so HGVL localised this
    /// frame (as `plumb-run serve` escalates): pose, failure, latency and details are HGVL's.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub escalated: bool,
}

impl FrameReport {
    /// Published and more than 10 deg or 1 m off ground truth.
    pub fn is_wrong(&self) -> bool {
        match (self.rot_err_deg, self.trans_err_m) {
            (Some(r), Some(t)) => plumb_geometry::metrics::PoseErrors { rot_deg: r, trans_m: t }.is_wrong(),
            _ => false,
        }
    }
}

/// The replay report; the accuracy keys exist when at least one frame has ground truth, and
/// are over the frames that have it (`scored`); the others are counted as `unscored`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ReplayReport<C = serde_json::Value> {
    pub method: Method,
    pub bundle: PathBuf,
    pub sequence: PathBuf,
    pub prior: PriorKind,
    pub queries: usize,
    pub localized: usize,
    /// Scored poses more than 10 deg or 1 m off ground truth: published and wrong.
    pub wrong_poses: usize,
    /// Frames HGVL localised because SCR was lost (`--escalate-after`; 0 without it).
    #[serde(default)]
    pub escalations: usize,
    /// Frames with a readable pose.txt: the ones recall and medians are over.
    pub scored: usize,
    /// Frames without one (missing or unreadable pose.txt; see each frame's `unscored`).
    pub unscored: usize,
    /// Files named like frames that are not regular files (FIFOs, folders): skipped, never opened.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub skipped: Vec<String>,
    /// Percent of the scored queries within each threshold pair (keys of
    /// `plumb_geometry::metrics::RECALL_THRESHOLDS`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recall: Option<BTreeMap<String, f64>>,
    /// Median errors, failures counted as infinitely wrong: absent without ground truth, null
    /// when half or more failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub median_rot_deg: Option<Option<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub median_trans_m: Option<Option<f64>>,
    pub latency_ms: LatencySummary,
    /// Per-stage latency, in the order the stages run.
    pub stages_ms: Vec<(String, LatencySummary)>,
    /// Bundle open + localiser set-up (sessions from the bundle's graphs).
    pub setup_ms: f64,
    /// Of `setup_ms`: reading and checking the bundle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bundle_open_ms: Option<f64>,
    /// Resident memory of the replaying process after set-up, and its peak over the whole
    /// replay, MiB (Linux; absent where /proc cannot say).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub setup_rss_mib: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_rss_mib: Option<f64>,
    /// The effective runtime settings (defaults with --config applied).
    pub config: C,
    pub frames: Vec<FrameReport>,
}

impl ReplayReport<serde_json::Value> {
    /// Reads a report file, naming the file in the error.
    pub fn read(path: &std::path::Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("{}: not a replay report: {e}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_reads_back_and_flags_wrong_frames() {
        let frame = |name: &str, r: Option<f64>, t: Option<f64>| FrameReport {
            name: name.into(),
            localized: r.is_some(),
            latency_ms: 12.5,
            inliers: 40,
            confidence: 0.9,
            failure: None,
            rot_err_deg: r,
            trans_err_m: t,
            unscored: None,
            stages_ms: vec![("pnp".into(), 1.0)],
            details: serde_json::Value::Null,
            escalated: false,
        };
        let report = ReplayReport {
            method: Method::Scr,
            bundle: "site.plumb".into(),
            sequence: "query".into(),
            prior: PriorKind::None,
            queries: 3,
            localized: 2,
            wrong_poses: 1,
            escalations: 0,
            scored: 3,
            unscored: 0,
            skipped: vec![],
            recall: Some(BTreeMap::from([("10deg_1m".to_string(), 33.3)])),
            median_rot_deg: Some(None),
            median_trans_m: Some(Some(0.5)),
            latency_ms: LatencySummary::from_samples(&[12.5, 12.5]),
            stages_ms: vec![],
            setup_ms: 3.0,
            bundle_open_ms: Some(1.5),
            setup_rss_mib: None,
            peak_rss_mib: Some(120.0),
            config: serde_json::json!({"scr": {"iterations": 1}}),
            frames: vec![frame("a", Some(0.1), Some(0.01)), frame("b", Some(12.0), Some(0.2)), frame("c", None, None)],
        };
        let text = serde_json::to_string(&report).unwrap();
        let back: ReplayReport = serde_json::from_str(&text).unwrap();
        assert_eq!(back.frames, report.frames);
        assert_eq!(back.method, Method::Scr);
        assert_eq!(back.median_trans_m, Some(Some(0.5)));
        assert_eq!(back.frames.iter().filter(|f| f.is_wrong()).count(), 1);
        assert!(text.contains("\"method\":\"scr\"") && text.contains("\"prior\":\"none\""));
    }

    #[test]
    fn methods_parse_by_their_report_names() {
        assert_eq!("hgvl".parse::<Method>(), Ok(Method::Hgvl));
        assert!("dsac".parse::<Method>().unwrap_err().contains("hgvl | scr"));
    }
}
