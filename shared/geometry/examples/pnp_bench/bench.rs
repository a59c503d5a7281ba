//! The PnP benchmark's generation, file format, solving and summary (shared by the bench
//! binary and its smoke test).
//!
//! Files, in one directory:
//! - `problems.json`: threshold, settings, and per problem its setting, ground-truth T_wc
//!   (`tx ty tz qx qy qz qw`), point count and offset into `problems.bin`.
//! - `problems.bin`: little-endian f64 rows `u v X Y Z` (pixel, world point), problem after
//!   problem.
//! - `plumb.json`: per setting success rate, median errors, time per solve (and per-problem
//!   arrays, so tools/pnp_bench_compare.py can compare problem by problem).

use std::fs;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector2, Vector3};
use plumb_geometry::metrics::pose_errors;
use plumb_geometry::pose::{pose_from_tum, pose_to_tum};
use plumb_geometry::{AbsolutePoseOptions, AbsolutePoseSolver, Camera, Pose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// A query counts as solved within these bounds (the "5deg_0.5m" recall bin).
pub const SUCCESS_ROT_DEG: f64 = 5.0;
pub const SUCCESS_TRANS_M: f64 = 0.5;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Setting {
    pub camera: String,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub points: usize,
    pub outlier_ratio: f64,
    pub noise_px: f64,
}

impl Setting {
    pub fn camera_model(&self) -> Camera {
        let (w, h) = (self.width as f64, self.height as f64);
        Camera::pinhole(self.width, self.height, self.fx, self.fx, (w - 1.0) / 2.0, (h - 1.0) / 2.0)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProblemEntry {
    pub setting: usize,
    pub n: usize,
    /// Offset into problems.bin in f64 values.
    pub offset: usize,
    pub gt_pose_wc_tum: [f64; 7],
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProblemSet {
    pub threshold_px: f64,
    pub success_rot_deg: f64,
    pub success_trans_m: f64,
    pub settings: Vec<Setting>,
    pub problems: Vec<ProblemEntry>,
}

pub struct Problem {
    pub setting: usize,
    pub gt: Pose,
    pub px: Vec<Vector2<f64>>,
    pub xw: Vec<Vector3<f64>>,
}

/// The grid of the issue: 50-2000 points, 0-90 % outliers, 0.5-2 px noise, two cameras.
pub fn full_grid() -> Vec<Setting> {
    // 70 degrees horizontal field of view.
    let f = |w: f64| (w / 2.0) / 35f64.to_radians().tan();
    let mut out = Vec::new();
    for (name, w, h) in [("480x270", 480u32, 270u32), ("1920x1080", 1920, 1080)] {
        for &points in &[50usize, 200, 1000, 2000] {
            for &outlier_ratio in &[0.0, 0.25, 0.5, 0.75, 0.9] {
                for &noise_px in &[0.5, 2.0] {
                    out.push(Setting { camera: name.into(), width: w, height: h, fx: f(w as f64), points, outlier_ratio, noise_px });
                }
            }
        }
    }
    out
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Random camera, points at 1-10 m depth over the whole image, outliers with a uniformly
/// random pixel, Gaussian noise on the inlier pixels.
pub fn generate(settings: &[Setting], per_setting: usize, seed: u64) -> Vec<Problem> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    for (k, s) in settings.iter().enumerate() {
        let cam = s.camera_model();
        for _ in 0..per_setting {
            let q = Quaternion::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng), gauss(&mut rng));
            let gt = Isometry3::from_parts(
                Translation3::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0)),
                UnitQuaternion::from_quaternion(q),
            );
            let n_out = (s.outlier_ratio * s.points as f64).round() as usize;
            let mut px = Vec::with_capacity(s.points);
            let mut xw = Vec::with_capacity(s.points);
            let rand_px = |rng: &mut ChaCha8Rng| Vector2::new(rng.random_range(0.0..(s.width - 1) as f64), rng.random_range(0.0..(s.height - 1) as f64));
            for i in 0..s.points {
                let u = rand_px(&mut rng);
                let xc = cam.unproject(&u).expect("pinhole") * rng.random_range(1.0..10.0);
                xw.push((gt * Point3::from(xc)).coords);
                if i < n_out {
                    px.push(rand_px(&mut rng));
                } else {
                    px.push(u + Vector2::new(gauss(&mut rng), gauss(&mut rng)) * s.noise_px);
                }
            }
            // Shuffle so outliers are not a prefix.
            for i in (1..px.len()).rev() {
                let j = rng.random_range(0..=i);
                px.swap(i, j);
                xw.swap(i, j);
            }
            out.push(Problem { setting: k, gt, px, xw });
        }
    }
    out
}

pub fn write_problems(dir: &Path, settings: &[Setting], problems: &[Problem], threshold_px: f64) -> std::io::Result<()> {
    fs::create_dir_all(dir)?;
    let mut bin = std::io::BufWriter::new(fs::File::create(dir.join("problems.bin"))?);
    let mut entries = Vec::new();
    let mut offset = 0;
    for p in problems {
        for (u, x) in p.px.iter().zip(&p.xw) {
            for v in [u.x, u.y, x.x, x.y, x.z] {
                bin.write_all(&v.to_le_bytes())?;
            }
        }
        entries.push(ProblemEntry { setting: p.setting, n: p.px.len(), offset, gt_pose_wc_tum: pose_to_tum(&p.gt) });
        offset += 5 * p.px.len();
    }
    bin.flush()?;
    let set = ProblemSet { threshold_px, success_rot_deg: SUCCESS_ROT_DEG, success_trans_m: SUCCESS_TRANS_M, settings: settings.to_vec(), problems: entries };
    fs::write(dir.join("problems.json"), serde_json::to_string_pretty(&set)?)
}

/// Reads the problem files back (the solver runs on what was written, like the Python side).
pub fn read_problems(dir: &Path) -> std::io::Result<(ProblemSet, Vec<Problem>)> {
    let set: ProblemSet = serde_json::from_str(&fs::read_to_string(dir.join("problems.json"))?)?;
    let raw = fs::read(dir.join("problems.bin"))?;
    let vals: Vec<f64> = raw.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect();
    let mut problems = Vec::new();
    for e in &set.problems {
        let rows = vals.get(e.offset..e.offset + 5 * e.n).ok_or_else(|| std::io::Error::other("problems.bin is shorter than problems.json says"))?;
        let px = rows.chunks_exact(5).map(|r| Vector2::new(r[0], r[1])).collect();
        let xw = rows.chunks_exact(5).map(|r| Vector3::new(r[2], r[3], r[4])).collect();
        let gt = pose_from_tum(&e.gt_pose_wc_tum).ok_or_else(|| std::io::Error::other("bad ground-truth pose"))?;
        problems.push(Problem { setting: e.setting, gt, px, xw });
    }
    Ok((set, problems))
}

#[derive(Debug, Clone, Serialize)]
pub struct SettingResult {
    #[serde(flatten)]
    pub setting: Setting,
    pub problems: usize,
    pub success_rate: f64,
    pub median_rot_deg: Option<f64>,
    pub median_trans_m: Option<f64>,
    pub median_time_ms: f64,
    pub p90_time_ms: f64,
    /// Per problem; a failure (no pose) is null.
    pub rot_deg: Vec<Option<f64>>,
    pub trans_m: Vec<Option<f64>>,
    pub time_ms: Vec<f64>,
    /// Estimated T_wc per problem (`tx ty tz qx qy qz qw`), null on failure.
    pub pose_tum: Vec<Option<[f64; 7]>>,
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub method: String,
    pub threshold_px: f64,
    pub repeats: usize,
    pub settings: Vec<SettingResult>,
}

/// Nearest-rank quantile (`q` in 0..=1) of `v`, as every plumb report computes it
/// ([`plumb_geometry::stats::percentile`]); NaN for no samples.
fn quantile(v: &[f64], q: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    if s.is_empty() {
        return f64::NAN;
    }
    plumb_geometry::stats::percentile(&s, q * 100.0)
}

/// Solves every problem `repeats` times with one reused solver; the time of a problem is its
/// fastest repeat.
pub fn solve_all(set: &ProblemSet, problems: &[Problem], opts: &AbsolutePoseOptions, repeats: usize) -> BenchReport {
    let max_n = problems.iter().map(|p| p.px.len()).max().unwrap_or(0);
    let mut solver = AbsolutePoseSolver::with_capacity(max_n);
    type Columns = (Vec<Option<f64>>, Vec<Option<f64>>, Vec<f64>, Vec<Option<[f64; 7]>>);
    let mut per_setting: Vec<Columns> = vec![(Vec::new(), Vec::new(), Vec::new(), Vec::new()); set.settings.len()];
    for p in problems {
        let cam = set.settings[p.setting].camera_model();
        let mut best_ms = f64::INFINITY;
        let mut pose = None;
        for _ in 0..repeats.max(1) {
            let t0 = Instant::now();
            let out = solver.solve(&p.px, &p.xw, &cam, opts);
            best_ms = best_ms.min(t0.elapsed().as_secs_f64() * 1e3);
            pose = out.ok().and_then(|o| o.pose());
        }
        let e = pose.map(|est| pose_errors(&est, &p.gt));
        let slot = &mut per_setting[p.setting];
        slot.0.push(e.map(|e| e.rot_deg));
        slot.1.push(e.map(|e| e.trans_m));
        slot.2.push(best_ms);
        slot.3.push(pose.map(|p| pose_to_tum(&p)));
    }
    let settings = set
        .settings
        .iter()
        .zip(per_setting)
        .map(|(s, (rot, trans, time, poses))| {
            let ok = rot.iter().zip(&trans).filter(|(r, t)| r.is_some_and(|r| r <= SUCCESS_ROT_DEG) && t.is_some_and(|t| t <= SUCCESS_TRANS_M)).count();
            SettingResult {
                setting: s.clone(),
                problems: rot.len(),
                success_rate: ok as f64 / rot.len().max(1) as f64,
                median_rot_deg: plumb_geometry::metrics::median_with_failures(rot.iter().copied()),
                median_trans_m: plumb_geometry::metrics::median_with_failures(trans.iter().copied()),
                median_time_ms: quantile(&time, 0.5),
                p90_time_ms: quantile(&time, 0.9),
                rot_deg: rot,
                trans_m: trans,
                time_ms: time,
                pose_tum: poses,
            }
        })
        .collect();
    BenchReport { method: "plumb".into(), threshold_px: set.threshold_px, repeats, settings }
}
