//! plumb-track: the continuous pose between map fixes, by tracking map points from frame to
//! frame.
//!
//! A fix against the map (HGVL's guided matching) gives 2D-3D correspondences: the frame's
//! keypoints and the map points they see. Those points are then followed into each next frame
//! with pyramidal Lucas-Kanade ([`lk`]) on grey pyramids ([`pyramid`]), started where the
//! predicted pose projects them, and the pose is solved from them again (P3P + LO-RANSAC, the
//! fix's solver). The 3D points stay the map's, so tracking does not build up map drift; the
//! 2D positions drift by LK's sub-pixel error per frame until the next fix replaces them.
//! A frame costs a pyramid, a few hundred small windows and one PnP: milliseconds, not the
//! tens of milliseconds of a feature extractor.

pub mod lk;
pub mod pyramid;

use nalgebra::{Vector2, Vector3};
use plumb_geometry::absolute_pose::{AbsolutePoseOptions, AbsolutePoseSolver, NoPoseReason, PnpInputError, PoseEstimate, PoseOutcome};
use plumb_geometry::metrics::{PoseErrors, pose_errors};
use plumb_geometry::ransac::RansacOptions;
use plumb_geometry::{CamFromWorld, Camera, Pose};
use serde::{Deserialize, Serialize};

pub use lk::{LkOptions, Lost, track_point};
pub use pyramid::Pyramid;

/// A map point and where it is in the last frame (level-0 pixel of the tracking camera).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Track {
    pub pixel: [f32; 2],
    pub point: Vector3<f64>,
}

/// `[track]` of the runtime config.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackOptions {
    /// Track map points between fixes (off: every frame takes the configured localiser path).
    pub enabled: bool,
    /// A fix started on frame t is taken up on frame t + this (it runs beside the frame loop
    /// meanwhile); a fixed lag keeps replays deterministic whatever the machine's speed.
    pub anchor_lag_frames: usize,
    /// How long a frame waits for a fix due on it that is not back yet (ms); past that the
    /// frame goes on without it and a later frame takes it up. Fixes that come back in time
    /// (the usual case) keep a replay deterministic; a large value makes it so always.
    pub max_anchor_wait_ms: f64,
    /// Fewer inliers than this is no tracked pose.
    pub min_inliers: usize,
    /// Share of the tracked points the pose must explain.
    pub min_inlier_ratio: f64,
    /// Inlier threshold on the reprojection error, pixels at the camera's resolution.
    pub max_reproj_px: f64,
    /// A tracked pose further than this from the frame's prior is refused (metres, degrees).
    pub max_shift_m: f64,
    pub max_shift_deg: f64,
    /// A tracked pose whose covariance allows more than this along its worst-constrained
    /// direction (metres) or about its worst-constrained axis (degrees) is refused: a few
    /// points bunched in one part of the image fit a pose turned and shifted together.
    pub max_position_std_m: f64,
    pub max_rotation_std_deg: f64,
    /// Most points followed (the strongest fix inliers first).
    pub max_tracks: usize,
    /// What a frame the tracks cannot localise gets.
    pub recovery: Recovery,
    pub lk: LkOptions,
}

/// What happens on a frame the tracks cannot localise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Recovery {
    /// The localiser's own path takes the frame at once (guided matching at the prior, SCR):
    /// more frames with a pose, but those frames cost a feature extraction.
    Inline,
    /// The frame has no pose at once and the worker runs the guided fix at the last pose; the
    /// tracks resume `anchor_lag_frames` later from its anchors. Without a recent pose the
    /// frame stays lost until a pose comes from elsewhere (the service's HGVL escalation), so
    /// the frame loop never runs more than the tracking: a fixed frame time.
    Worker,
}

impl Default for TrackOptions {
    fn default() -> Self {
        Self {
            enabled: false,
            anchor_lag_frames: 2,
            max_anchor_wait_ms: 10.0,
            min_inliers: 10,
            min_inlier_ratio: 0.6,
            max_reproj_px: 2.0,
            max_shift_m: 0.5,
            max_shift_deg: 10.0,
            // The fix's rotation limit; twice its position limit (the continuous pose, not the
            // fix a robot drills at). On the hall preset they refuse 91 of 2729 tracked poses,
            // 72 of them beyond 3 deg / 10 cm, and the one beyond 10 deg (README "Site scale").
            max_position_std_m: 0.1,
            max_rotation_std_deg: 1.0,
            max_tracks: 400,
            recovery: Recovery::Inline,
            lk: LkOptions::default(),
        }
    }
}

impl TrackOptions {
    pub fn validate(&self) -> plumb_options::Validated {
        use plumb_options::{count, in_range, positive};
        count("anchor_lag_frames", self.anchor_lag_frames, 1, 30)?;
        in_range("max_anchor_wait_ms", self.max_anchor_wait_ms, 0.0, 60_000.0)?;
        count("min_inliers", self.min_inliers, 6, 10_000)?;
        in_range("min_inlier_ratio", self.min_inlier_ratio, 0.0, 1.0)?;
        positive("max_reproj_px", self.max_reproj_px, 100.0)?;
        positive("max_shift_m", self.max_shift_m, 100.0)?;
        positive("max_shift_deg", self.max_shift_deg, 180.0)?;
        positive("max_position_std_m", self.max_position_std_m, MAX_STD_M)?;
        positive("max_rotation_std_deg", self.max_rotation_std_deg, MAX_STD_DEG)?;
        count("max_tracks", self.max_tracks, 6, 100_000)?;
        self.lk.validate().map_err(|e| e.under("lk"))
    }

    fn pnp(&self) -> AbsolutePoseOptions {
        // Tracked points are mostly inliers: a short adaptive RANSAC suffices.
        let ransac = RansacOptions { min_iterations: 20, max_iterations: 2_000, ..Default::default() };
        AbsolutePoseOptions { max_reproj_px: self.max_reproj_px, min_inliers: self.min_inliers, ransac, ..Default::default() }
    }
}

/// Largest `max_position_std_m` / `max_rotation_std_deg` (at them the test is off).
pub const MAX_STD_M: f64 = 100.0;
pub const MAX_STD_DEG: f64 = 180.0;

/// Why a frame has no tracked pose.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackFailure {
    #[error("{tracked} map points tracked, {needed} needed")]
    FewTracks { tracked: usize, needed: usize },
    #[error("tracked points: {0}")]
    Input(PnpInputError),
    #[error("tracked points: {0}")]
    Solver(NoPoseReason),
    #[error("the tracked pose explains {inliers} of {tracked} points, {ratio:.2} of them needed")]
    Inconsistent { inliers: usize, tracked: usize, ratio: f64 },
    #[error("the tracked pose is {apart_m:.2} m / {apart_deg:.1} deg from its prior, {max_m} m / {max_deg} deg allowed")]
    FarFromPrior { apart_m: f64, apart_deg: f64, max_m: f64, max_deg: f64 },
    #[error("the tracked pose is loose: std {position_std_m:.3} m / {rotation_std_deg:.2} deg, {max_m} m / {max_deg} deg allowed")]
    Loose { position_std_m: f64, rotation_std_deg: f64, max_m: f64, max_deg: f64 },
}

/// Follows map points from frame to frame and solves the pose from them; all per-frame
/// memory lives here.
#[derive(Default)]
pub struct Tracker {
    solver: AbsolutePoseSolver,
    points2d: Vec<Vector2<f64>>,
    points3d: Vec<Vector3<f64>>,
    kept: Vec<Track>,
}

/// What one frame's tracking did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Followed {
    /// Points given to LK.
    pub tried: usize,
    /// Points LK followed (the forward-backward check included).
    pub tracked: usize,
}

impl Tracker {
    /// Moves `tracks` from `prev` into `next`, each started where `predicted` projects its map
    /// point; points LK loses are dropped.
    pub fn follow(&mut self, prev: &Pyramid, next: &Pyramid, tracks: &mut Vec<Track>, camera: &Camera, predicted: &Pose, opts: &LkOptions) -> Followed {
        let to_cam = CamFromWorld::from_pose(predicted);
        let tried = tracks.len();
        tracks.retain_mut(|t| {
            let guess = camera.project(&to_cam.transform(&t.point)).map_or(t.pixel, |p| [p.x as f32, p.y as f32]);
            match track_point(prev, next, t.pixel, guess, opts) {
                Ok(to) => {
                    t.pixel = to;
                    true
                }
                Err(_) => false,
            }
        });
        Followed { tried, tracked: tracks.len() }
    }

    /// The pose from the tracked points, checked against `prior`; on success only the inliers
    /// stay in `tracks`.
    pub fn solve(&mut self, tracks: &mut Vec<Track>, camera: &Camera, prior: &Pose, opts: &TrackOptions) -> Result<PoseEstimate, TrackFailure> {
        if tracks.len() < opts.min_inliers {
            return Err(TrackFailure::FewTracks { tracked: tracks.len(), needed: opts.min_inliers });
        }
        self.points2d.clear();
        self.points3d.clear();
        for t in tracks.iter() {
            self.points2d.push(Vector2::new(t.pixel[0] as f64, t.pixel[1] as f64));
            self.points3d.push(t.point);
        }
        let e = match self.solver.solve(&self.points2d, &self.points3d, camera, &opts.pnp()) {
            Err(e) => return Err(TrackFailure::Input(e)),
            Ok(PoseOutcome::NoPose { reason, .. }) => return Err(TrackFailure::Solver(reason)),
            Ok(PoseOutcome::Found(e)) => e,
        };
        if (e.num_inliers as f64) < opts.min_inlier_ratio * tracks.len() as f64 {
            return Err(TrackFailure::Inconsistent { inliers: e.num_inliers, tracked: tracks.len(), ratio: opts.min_inlier_ratio });
        }
        let (position_std_m, rotation_std_deg) = e.weakest_std();
        if !(position_std_m <= opts.max_position_std_m && rotation_std_deg <= opts.max_rotation_std_deg) {
            return Err(TrackFailure::Loose { position_std_m, rotation_std_deg, max_m: opts.max_position_std_m, max_deg: opts.max_rotation_std_deg });
        }
        let PoseErrors { rot_deg: apart_deg, trans_m: apart_m } = pose_errors(&e.pose, prior);
        if !(apart_m <= opts.max_shift_m && apart_deg <= opts.max_shift_deg) {
            return Err(TrackFailure::FarFromPrior { apart_m, apart_deg, max_m: opts.max_shift_m, max_deg: opts.max_shift_deg });
        }
        self.kept.clear();
        self.kept.extend(tracks.iter().zip(self.solver.inlier_mask()).filter(|(_, inlier)| **inlier).map(|(t, _)| *t));
        std::mem::swap(tracks, &mut self.kept);
        Ok(e)
    }
}

/// The pose one frame on at the motion from `before` to `last` (constant velocity in the
/// camera frame).
pub fn predict(before: &Pose, last: &Pose) -> Pose {
    last * (before.inverse() * last)
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion};

    use super::*;

    #[test]
    fn constant_velocity_repeats_the_last_step() {
        let a = Pose::from_parts(Translation3::new(0.0, 0.0, 0.0), UnitQuaternion::from_euler_angles(0.0, 0.1, 0.0));
        let step = Pose::from_parts(Translation3::new(0.05, 0.0, 0.01), UnitQuaternion::from_euler_angles(0.0, 0.02, 0.0));
        let b = a * step;
        let c = predict(&a, &b);
        let e = pose_errors(&c, &(b * step));
        assert!(e.trans_m < 1e-12 && e.rot_deg < 1e-6, "{e:?}");
    }

    #[test]
    fn options_are_range_checked_by_their_dotted_name() {
        assert!(TrackOptions::default().validate().is_ok());
        let e = TrackOptions { lk: LkOptions { levels: 0, ..Default::default() }, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.key, "lk.levels");
        let e = TrackOptions { min_inlier_ratio: 1.5, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.key, "min_inlier_ratio");
    }
}

#[cfg(test)]
mod solve_tests {
    use nalgebra::{Translation3, UnitQuaternion};

    use super::*;

    /// A camera looking down +z at a grid of points 3-5 m away, and the tracks where it sees them.
    fn scene(pose: &Pose, n: usize) -> (Camera, Vec<Track>) {
        let camera = Camera::pinhole(480, 270, 275.0, 275.0, 239.5, 134.5);
        let to_cam = CamFromWorld::from_pose(pose);
        let tracks = (0..n)
            .map(|i| {
                let (u, v) = ((i % 10) as f64 / 9.0 - 0.5, (i / 10) as f64 / 9.0 - 0.5);
                let cam_point = Vector3::new(3.0 * u, 1.6 * v, 3.0 + (i % 3) as f64);
                let point = pose * nalgebra::Point3::from(cam_point);
                let px = camera.project(&to_cam.transform(&point.coords)).unwrap();
                Track { pixel: [px.x as f32, px.y as f32], point: point.coords }
            })
            .collect();
        (camera, tracks)
    }

    #[test]
    fn tracked_points_give_the_pose_and_outliers_leave_the_tracks() {
        let truth = Pose::from_parts(Translation3::new(1.0, 2.0, 0.5), UnitQuaternion::from_euler_angles(0.05, -0.1, 0.3));
        let (camera, mut tracks) = scene(&truth, 60);
        // Ten tracks slid 15 px off their point (an edge, an occluder).
        for t in tracks.iter_mut().take(10) {
            t.pixel[0] += 15.0;
        }
        let prior = truth * Pose::from_parts(Translation3::new(0.05, 0.0, 0.0), UnitQuaternion::identity());
        let e = Tracker::default().solve(&mut tracks, &camera, &prior, &TrackOptions::default()).unwrap();
        let err = pose_errors(&e.pose, &truth);
        assert!(err.trans_m < 1e-3 && err.rot_deg < 0.05, "{err:?}");
        assert_eq!(tracks.len(), 50, "only the inliers are followed on");
    }

    #[test]
    fn a_pose_from_points_bunched_far_away_in_one_corner_is_refused_as_loose() {
        // 20 points with half a pixel of noise: spread over the image at 3-5 m they fix the
        // pose to a fraction of a degree; squeezed into a 30 x 20 px patch 20 m away they fit
        // a pose turned and shifted together (the hall preset's one wrong tracked pose had
        // 19 points and a rotation std of 4.9 deg).
        let truth = Pose::from_parts(Translation3::new(1.0, 2.0, 0.5), UnitQuaternion::from_euler_angles(0.0, 0.2, 0.0));
        let noisy = |tracks: &mut Vec<Track>| {
            for (i, t) in tracks.iter_mut().enumerate() {
                t.pixel[0] += if i % 2 == 0 { 0.5 } else { -0.5 };
                t.pixel[1] += if i % 3 == 0 { 0.5 } else { -0.25 };
            }
        };
        let (camera, mut spread) = scene(&truth, 20);
        noisy(&mut spread);
        let opts = TrackOptions::default();
        let e = Tracker::default().solve(&mut spread, &camera, &truth, &opts).unwrap();
        let (m, deg) = e.weakest_std();
        assert!(m < opts.max_position_std_m && deg < opts.max_rotation_std_deg, "{m} m {deg} deg");
        let to_cam = CamFromWorld::from_pose(&truth);
        let mut bunched: Vec<Track> = (0..20)
            .map(|i| {
                let px = nalgebra::Vector2::new(400.0 + (i % 5) as f64 * 7.5, 30.0 + (i / 5) as f64 * 6.5);
                let ray = camera.unproject(&px).unwrap();
                let point = truth * nalgebra::Point3::from(ray / ray.z * (20.0 + (i % 3) as f64));
                let p = camera.project(&to_cam.transform(&point.coords)).unwrap();
                Track { pixel: [p.x as f32, p.y as f32], point: point.coords }
            })
            .collect();
        noisy(&mut bunched);
        let e = Tracker::default().solve(&mut bunched, &camera, &truth, &opts).unwrap_err();
        assert!(matches!(e, TrackFailure::Loose { .. }), "{e}");
        // With the test (and the motion gate) off, the same points give a pose half a metre off.
        let off = TrackOptions { max_position_std_m: MAX_STD_M, max_rotation_std_deg: MAX_STD_DEG, max_shift_m: 100.0, ..opts };
        let e = Tracker::default().solve(&mut bunched, &camera, &truth, &off).unwrap();
        assert!(pose_errors(&e.pose, &truth).trans_m > 0.2, "{:?}", pose_errors(&e.pose, &truth));
    }

    #[test]
    fn a_pose_far_from_its_prior_or_from_too_few_points_is_refused() {
        let truth = Pose::from_parts(Translation3::new(1.0, 2.0, 0.5), UnitQuaternion::identity());
        let (camera, tracks) = scene(&truth, 40);
        let far = truth * Pose::from_parts(Translation3::new(0.8, 0.0, 0.0), UnitQuaternion::identity());
        let opts = TrackOptions::default();
        let e = Tracker::default().solve(&mut tracks.clone(), &camera, &far, &opts).unwrap_err();
        assert!(matches!(e, TrackFailure::FarFromPrior { .. }), "{e}");
        let mut few = tracks[..opts.min_inliers - 1].to_vec();
        let e = Tracker::default().solve(&mut few, &camera, &truth, &opts).unwrap_err();
        assert_eq!(e, TrackFailure::FewTracks { tracked: opts.min_inliers - 1, needed: opts.min_inliers });
        // Points that agree on no pose: most of them do not fit the best one.
        let mut scrambled = tracks.clone();
        for (i, t) in scrambled.iter_mut().enumerate() {
            t.pixel = [((i * 97) % 480) as f32, ((i * 61) % 270) as f32];
        }
        assert!(Tracker::default().solve(&mut scrambled, &camera, &truth, &opts).is_err());
    }
}
