//! Novel-view pose sampling around keyframes (the render enrichment of Ress et al.).
//!
//! For each keyframe, `per_keyframe` poses: translation uniform within `±along_m` along the
//! driving direction and `±lateral_m` across it (both horizontal), optional `±height_m` along
//! up; yaw uniform within `±yaw_deg` about the world up axis; optional small pitch / roll about
//! the camera's own x / z axes. The driving direction is the horizontal part of the motion
//! between the neighbouring keyframes. Deterministic: keyframe `i` draws from ChaCha8 stream `i`
//! of `seed`, so adding keyframes never changes the samples of earlier ones.
//!
//! Rejection needs a render, so it is a separate step ([`filter_samples`]) that takes a check
//! function: the caller renders depth + alpha at the pose (plumb-render does).

use nalgebra::{Unit, UnitQuaternion, Vector3};
use plumb_geometry::options::{Validated, count, in_range};
use plumb_geometry::{OptionError, Pose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Sampling ranges and rejection bounds (configs/novel-views.toml, builder.toml `[novel_views]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NovelViewOptions {
    pub per_keyframe: usize,
    pub along_m: f64,
    pub lateral_m: f64,
    pub height_m: f64,
    pub yaw_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
    pub seed: u64,
    /// World up; `None` estimates it from the keyframes (cameras held upright: mean of -y axes).
    pub up: Option<[f64; 3]>,
    /// Reject a sample whose near depth (low percentile of rendered depth) is below this: the
    /// camera sits inside or against geometry.
    pub min_near_depth_m: f64,
    /// Reject a sample whose render covers less than this fraction of the image with alpha > 0.5.
    pub min_alpha_coverage: f64,
}

impl Default for NovelViewOptions {
    fn default() -> Self {
        Self {
            per_keyframe: 25,
            along_m: 0.5,
            lateral_m: 2.0,
            height_m: 0.0,
            yaw_deg: 180.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
            seed: 0,
            up: None,
            min_near_depth_m: 0.3,
            min_alpha_coverage: 0.6,
        }
    }
}

impl NovelViewOptions {
    /// Every value in range; keys relative to the table (`[novel_views]`, or novel-views.toml).
    pub fn validate(&self) -> Validated {
        count("per_keyframe", self.per_keyframe, 0, 1000)?;
        Ranges::of_novel_views(self).validate()?;
        if let Some(up) = self.up {
            let norm = up.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(up.iter().all(|v| v.is_finite()) && norm > 1e-6) {
                return Err(OptionError::new("up", format!("{up:?}"), "must be a finite, non-zero vector"));
            }
        }
        in_range("min_near_depth_m", self.min_near_depth_m, 0.0, 100.0)?;
        in_range("min_alpha_coverage", self.min_alpha_coverage, 0.0, 1.0)
    }
}

/// The denser render set around the robot's planned working locations (`plumb-build build
/// --work-poses`, builder.toml `[work_poses]`): a precision fix is asked for there, so views
/// close to those poses are worth more than the keyframes' spread. The same sampling as
/// [`NovelViewOptions`], centred on each work pose and with the camera's own horizontal
/// viewing direction as "along"; rejection uses `[novel_views]`' bounds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorkPoseOptions {
    pub per_pose: usize,
    pub along_m: f64,
    pub lateral_m: f64,
    pub height_m: f64,
    pub yaw_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
    pub seed: u64,
}

impl Default for WorkPoseOptions {
    /// Within the approach error of a robot driving to a planned pose (tens of centimetres, a
    /// few tens of degrees), not the keyframes' ±2 m / ±180°.
    fn default() -> Self {
        Self { per_pose: 20, along_m: 0.5, lateral_m: 0.5, height_m: 0.1, yaw_deg: 30.0, pitch_deg: 5.0, roll_deg: 0.0, seed: 1 }
    }
}

impl WorkPoseOptions {
    /// Keys relative to `[work_poses]`.
    pub fn validate(&self) -> Validated {
        count("per_pose", self.per_pose, 0, 1000)?;
        Ranges::of_work_poses(self).validate()
    }
}

/// What a sampled pose was sampled around.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SampledAround {
    /// The keyframe of this index.
    Keyframe(usize),
    /// The work pose of this index (`--work-poses`).
    WorkPose(usize),
}

/// One sampled pose and where it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampledPose {
    pub around: SampledAround,
    /// Index within the samples of the same keyframe or work pose.
    pub index: usize,
    /// Camera-to-world.
    pub pose: Pose,
}

/// What a render at a sampled pose showed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewCheck {
    /// Low-percentile depth over pixels with alpha > 0.5 (metres); `f32::INFINITY` when none.
    pub near_depth: f32,
    /// Fraction of pixels with alpha > 0.5.
    pub alpha_coverage: f32,
}

/// Why a sample was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    InsideGeometry,
    LowCoverage,
}

/// Counts of the filtering step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct RejectionReport {
    pub candidates: usize,
    pub accepted: usize,
    pub inside_geometry: usize,
    pub low_coverage: usize,
}

/// Estimated world up from upright cameras: the mean of their -y axes (OpenCV y is down).
pub fn estimate_up(keyframes: &[Pose]) -> Vector3<f64> {
    let sum: Vector3<f64> = keyframes.iter().map(|p| p.rotation * -Vector3::y()).sum();
    sum.try_normalize(1e-9).unwrap_or(Vector3::z())
}

fn horizontal(v: Vector3<f64>, up: &Vector3<f64>) -> Option<Vector3<f64>> {
    (v - up * v.dot(up)).try_normalize(1e-6)
}

/// Driving direction at keyframe `i`: horizontal motion between its neighbours, else the
/// camera's horizontal viewing direction.
pub fn driving_direction(keyframes: &[Pose], i: usize, up: &Vector3<f64>) -> Vector3<f64> {
    let prev = keyframes[i.saturating_sub(1)].translation.vector;
    let next = keyframes[(i + 1).min(keyframes.len() - 1)].translation.vector;
    let r = keyframes[i].rotation;
    let motion = next - prev;
    let from_motion = if motion.norm() > 1e-3 { horizontal(motion, up) } else { None };
    from_motion
        .or_else(|| horizontal(r * Vector3::z(), up))
        .or_else(|| horizontal(r * Vector3::x(), up).map(|x| up.cross(&x)))
        .unwrap_or_else(|| up.cross(&Vector3::x()).try_normalize(1e-6).unwrap_or(Vector3::y()))
}

fn uniform(rng: &mut ChaCha8Rng, half_range: f64) -> f64 {
    if half_range > 0.0 { rng.random_range(-half_range..=half_range) } else { 0.0 }
}

/// Samples `per_keyframe` poses around every keyframe.
pub fn sample_novel_poses(keyframes: &[Pose], opts: &NovelViewOptions) -> Vec<SampledPose> {
    if keyframes.is_empty() {
        return Vec::new();
    }
    let up = opts.up.and_then(|u| Vector3::from(u).try_normalize(1e-9)).unwrap_or_else(|| estimate_up(keyframes));
    let up_axis = Unit::new_unchecked(up);
    let mut out = Vec::with_capacity(keyframes.len() * opts.per_keyframe);
    for (k, kf) in keyframes.iter().enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        rng.set_stream(k as u64);
        let along = driving_direction(keyframes, k, &up);
        let ranges = Ranges::of_novel_views(opts);
        for index in 0..opts.per_keyframe {
            out.push(SampledPose { around: SampledAround::Keyframe(k), index, pose: ranges.draw(&mut rng, kf, &along, &up_axis) });
        }
    }
    out
}

/// Samples `opts.per_pose` poses around every work pose; `up` is the world up (the keyframes'
/// [`estimate_up`] unless configured). Work pose `i` draws from ChaCha8 stream `i` of `seed`.
pub fn sample_around_work_poses(work: &[Pose], up: Vector3<f64>, opts: &WorkPoseOptions) -> Vec<SampledPose> {
    let up = up.try_normalize(1e-9).unwrap_or(Vector3::z());
    let up_axis = Unit::new_unchecked(up);
    let ranges = Ranges {
        along_m: opts.along_m,
        lateral_m: opts.lateral_m,
        height_m: opts.height_m,
        yaw_deg: opts.yaw_deg,
        pitch_deg: opts.pitch_deg,
        roll_deg: opts.roll_deg,
    };
    let mut out = Vec::with_capacity(work.len() * opts.per_pose);
    for (w, centre) in work.iter().enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        rng.set_stream(w as u64);
        // A lone pose has no motion: its own viewing direction is "along".
        let along = driving_direction(std::slice::from_ref(centre), 0, &up);
        for index in 0..opts.per_pose {
            out.push(SampledPose { around: SampledAround::WorkPose(w), index, pose: ranges.draw(&mut rng, centre, &along, &up_axis) });
        }
    }
    out
}

/// Half-ranges of one sampling (the same keys in `[novel_views]` and `[work_poses]`).
struct Ranges {
    along_m: f64,
    lateral_m: f64,
    height_m: f64,
    yaw_deg: f64,
    pitch_deg: f64,
    roll_deg: f64,
}

impl Ranges {
    fn of_novel_views(o: &NovelViewOptions) -> Self {
        Self { along_m: o.along_m, lateral_m: o.lateral_m, height_m: o.height_m, yaw_deg: o.yaw_deg, pitch_deg: o.pitch_deg, roll_deg: o.roll_deg }
    }

    fn of_work_poses(o: &WorkPoseOptions) -> Self {
        Self { along_m: o.along_m, lateral_m: o.lateral_m, height_m: o.height_m, yaw_deg: o.yaw_deg, pitch_deg: o.pitch_deg, roll_deg: o.roll_deg }
    }

    fn validate(&self) -> Validated {
        in_range("along_m", self.along_m, 0.0, 100.0)?;
        in_range("lateral_m", self.lateral_m, 0.0, 100.0)?;
        in_range("height_m", self.height_m, 0.0, 100.0)?;
        in_range("yaw_deg", self.yaw_deg, 0.0, 180.0)?;
        in_range("pitch_deg", self.pitch_deg, 0.0, 90.0)?;
        in_range("roll_deg", self.roll_deg, 0.0, 180.0)
    }

    /// One pose around `centre`: translation along / across the horizontal `along` and up,
    /// yaw about world up, pitch and roll about the camera's own x and z.
    fn draw(&self, rng: &mut ChaCha8Rng, centre: &Pose, along: &Vector3<f64>, up: &Unit<Vector3<f64>>) -> Pose {
        let lateral = up.cross(along);
        let a = uniform(rng, self.along_m);
        let l = uniform(rng, self.lateral_m);
        let h = uniform(rng, self.height_m);
        let yaw = uniform(rng, self.yaw_deg).to_radians();
        let pitch = uniform(rng, self.pitch_deg).to_radians();
        let roll = uniform(rng, self.roll_deg).to_radians();
        let t = centre.translation.vector + along * a + lateral * l + up.into_inner() * h;
        let r = UnitQuaternion::from_axis_angle(up, yaw)
            * centre.rotation
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll);
        Pose::from_parts(t.into(), r)
    }
}

/// Why `check` rejects a view, if it does.
pub fn judge(check: &ViewCheck, opts: &NovelViewOptions) -> Option<Rejection> {
    if check.near_depth.is_nan() || (check.near_depth as f64) < opts.min_near_depth_m {
        return Some(Rejection::InsideGeometry);
    }
    if check.alpha_coverage.is_nan() || (check.alpha_coverage as f64) < opts.min_alpha_coverage {
        return Some(Rejection::LowCoverage);
    }
    None
}

/// Keeps the samples whose check passes; reports how many were rejected and why.
pub fn filter_samples(
    samples: Vec<SampledPose>,
    mut check: impl FnMut(&SampledPose) -> ViewCheck,
    opts: &NovelViewOptions,
) -> (Vec<SampledPose>, RejectionReport) {
    let mut report = RejectionReport { candidates: samples.len(), ..Default::default() };
    let kept: Vec<SampledPose> = samples
        .into_iter()
        .filter(|s| match judge(&check(s), opts) {
            None => true,
            Some(Rejection::InsideGeometry) => {
                report.inside_geometry += 1;
                false
            }
            Some(Rejection::LowCoverage) => {
                report.low_coverage += 1;
                false
            }
        })
        .collect();
    report.accepted = kept.len();
    (kept, report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    /// Upright cameras (world z up) looking along +x, moving along +x.
    fn track() -> Vec<Pose> {
        // Camera axes in world: x_c = -y_w, y_c = -z_w, z_c = +x_w.
        let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0));
        (0..5).map(|i| Pose::from_parts(Translation3::new(i as f64 * 0.3, 0.0, 1.5), UnitQuaternion::from_rotation_matrix(&r))).collect()
    }

    fn keyframe_of(p: &SampledPose) -> usize {
        match p.around {
            SampledAround::Keyframe(k) => k,
            SampledAround::WorkPose(w) => panic!("a keyframe sample names work pose {w}"),
        }
    }

    #[test]
    fn work_pose_samples_stay_within_their_ranges_around_their_pose() {
        let work = [track()[1], track()[4]];
        let opts = WorkPoseOptions { per_pose: 300, ..Default::default() };
        let s = sample_around_work_poses(&work, Vector3::z(), &opts);
        assert_eq!(s.len(), 600);
        assert_eq!(s, sample_around_work_poses(&work, Vector3::z(), &opts), "deterministic");
        let (mut max_yaw, mut max_l) = (0.0f64, 0.0f64);
        for p in &s {
            let SampledAround::WorkPose(w) = p.around else { panic!("not a work-pose sample") };
            // The cameras look along +x: along is x, lateral y, up z.
            let d = p.pose.translation.vector - work[w].translation.vector;
            assert!(d.x.abs() <= 0.5 + 1e-9 && d.y.abs() <= 0.5 + 1e-9 && d.z.abs() <= 0.1 + 1e-9, "{d:?}");
            max_l = max_l.max(d.y.abs());
            let angle = p.pose.rotation.angle_to(&work[w].rotation).to_degrees();
            assert!(angle <= 30.0 + 5.0 + 1e-6, "{angle}");
            max_yaw = max_yaw.max(angle);
        }
        assert!(max_l > 0.45 && max_yaw > 25.0, "the ranges are used: {max_l} m, {max_yaw} deg");
        let other_seed = sample_around_work_poses(&work, Vector3::z(), &WorkPoseOptions { seed: 2, ..opts });
        assert_ne!(s[0].pose, other_seed[0].pose);
        assert!(WorkPoseOptions { yaw_deg: 200.0, ..opts }.validate().is_err());
    }

    #[test]
    fn ranges_and_determinism() {
        let kfs = track();
        let opts = NovelViewOptions { per_keyframe: 200, ..Default::default() };
        let s = sample_novel_poses(&kfs, &opts);
        assert_eq!(s.len(), 1000);
        assert_eq!(s, sample_novel_poses(&kfs, &opts));
        let up = estimate_up(&kfs);
        assert!((up - Vector3::z()).norm() < 1e-9);
        let (mut max_a, mut max_l, mut max_yaw) = (0.0f64, 0.0f64, 0.0f64);
        for p in &s {
            let d = p.pose.translation.vector - kfs[keyframe_of(p)].translation.vector;
            assert!(d.x.abs() <= 0.5 + 1e-9 && d.y.abs() <= 2.0 + 1e-9 && d.z.abs() < 1e-9);
            max_a = max_a.max(d.x.abs());
            max_l = max_l.max(d.y.abs());
            // Yaw only: the camera stays upright (its y axis stays -up).
            let y = p.pose.rotation * Vector3::y();
            assert!((y + Vector3::z()).norm() < 1e-9);
            let z = p.pose.rotation * Vector3::z();
            max_yaw = max_yaw.max(z.y.atan2(z.x).abs());
        }
        assert!(max_a > 0.45 && max_l > 1.9 && max_yaw > 3.0);
        // A different seed gives different poses; more keyframes keep earlier samples.
        let other = sample_novel_poses(&kfs, &NovelViewOptions { seed: 1, ..opts });
        assert_ne!(other[0].pose, s[0].pose);
        let fewer = sample_novel_poses(&kfs[..3], &opts);
        assert_eq!(fewer[0].pose, s[0].pose);
    }

    #[test]
    fn pitch_and_height_jitter() {
        let kfs = track();
        let opts = NovelViewOptions { per_keyframe: 50, pitch_deg: 5.0, height_m: 0.1, yaw_deg: 0.0, ..Default::default() };
        for p in sample_novel_poses(&kfs, &opts) {
            let z = p.pose.rotation * Vector3::z();
            assert!(z.z.abs() <= 5f64.to_radians().sin() + 1e-9);
            assert!((p.pose.translation.z - 1.5).abs() <= 0.1 + 1e-9);
        }
    }

    #[test]
    fn filter_counts_reasons() {
        let s = sample_novel_poses(&track(), &NovelViewOptions { per_keyframe: 4, ..Default::default() });
        let opts = NovelViewOptions::default();
        let (kept, report) = filter_samples(
            s,
            |p| match p.index {
                0 => ViewCheck { near_depth: 0.1, alpha_coverage: 1.0 },
                1 => ViewCheck { near_depth: 2.0, alpha_coverage: 0.2 },
                2 => ViewCheck { near_depth: f32::INFINITY, alpha_coverage: 0.0 },
                _ => ViewCheck { near_depth: 2.0, alpha_coverage: 0.9 },
            },
            &opts,
        );
        assert_eq!(report, RejectionReport { candidates: 20, accepted: 5, inside_geometry: 5, low_coverage: 10 });
        assert!(kept.iter().all(|p| p.index == 3));
    }

    #[test]
    fn config_file_matches_defaults() {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/novel-views.toml")).unwrap();
        let parsed: NovelViewOptions = toml::from_str(&text).unwrap();
        assert_eq!(parsed, NovelViewOptions::default());
    }
}
