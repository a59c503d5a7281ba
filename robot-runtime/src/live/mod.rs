//! The live service (`plumb-run serve`): a frame loop that publishes a pose for every camera
//! frame it takes (SCR), a fix worker that answers precision-fix requests and re-localises
//! with HGVL when SCR is lost, and the status heartbeat. See ARCHITECTURE.md "Live service".
//!
//! Threads: the frame loop (its own iceoryx2 node and ports, the WaitSet), the fix worker (its
//! own node: the fix server and a second frame subscriber), and HGVL's thread (no ports: it
//! only computes, so the worker can answer TIMEOUT or BUSY while HGVL runs). They share only
//! [`Shared`] (atomics and one mutex-guarded pose) and two fixed-capacity queues.

pub mod frame;
pub mod frame_loop;
pub mod json;
pub mod options;
pub mod status;
pub mod worker;

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use crossbeam::queue::ArrayQueue;
use nalgebra::{Matrix3, Matrix6};
use plumb_geometry::Pose;
use plumb_messages::Method;

/// A pose the worker found for the loop to publish (a fix or a re-localisation).
#[derive(Debug, Clone)]
pub struct WorkerPose {
    pub method: Method,
    pub pose: Pose,
    /// ROS order, map frame.
    pub covariance: Option<[f64; 36]>,
    pub inliers: u32,
    pub confidence: f64,
    pub frame_seq: u64,
    pub stamp_ns: u64,
    pub capture_mono_ns: u64,
    pub compute_ms: f64,
    /// A re-localisation's pose tied to map points (HGVL's anchors at `anchor_scale` times the
    /// frame's resolution): the loop's tracking takes them up from that frame (`[track]`).
    pub anchors: Vec<plumb_hgvl::Anchor>,
    pub anchor_scale: f64,
}

/// State the threads share. No allocation on any access.
pub struct Shared {
    /// The last pose the loop published with a valid pose (a fix's LAST_PUBLISHED prior).
    pub last_pose: Mutex<Option<Pose>>,
    /// Set by the loop when SCR has been lost for `lost_frames_to_escalate` frames; cleared by
    /// the worker when it has taken the job.
    pub escalate: AtomicBool,
    /// A fix is running (status FIXING).
    pub fixing: AtomicBool,
    pub fixes_ok: AtomicU64,
    pub fixes_failed: AtomicU64,
    pub escalations: AtomicU64,
    /// Worker -> loop: poses to publish.
    pub poses: ArrayQueue<WorkerPose>,
}

impl Shared {
    pub fn new() -> Self {
        Self {
            last_pose: Mutex::new(None),
            escalate: AtomicBool::new(false),
            fixing: AtomicBool::new(false),
            fixes_ok: AtomicU64::new(0),
            fixes_failed: AtomicU64::new(0),
            escalations: AtomicU64::new(0),
            poses: ArrayQueue::new(8),
        }
    }

    pub fn last_pose(&self) -> Option<Pose> {
        *self.last_pose.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn set_last_pose(&self, pose: Pose) {
        *self.last_pose.lock().unwrap_or_else(|e| e.into_inner()) = Some(pose);
    }

    pub fn count(counter: &AtomicU64) -> u64 {
        counter.load(Ordering::Relaxed)
    }
}

impl Default for Shared {
    fn default() -> Self {
        Self::new()
    }
}

/// plumb's solver covariance (rotation first, camera frame, right perturbation of
/// camera-to-world: `T_true = T · Exp(ω, v)`) in ROS order (x y z rotX rotY rotZ, map frame):
/// the world position moves by `R v` and the world rotation by `R ω`, so `G S Gᵀ` with
/// `G = [[0, R], [R, 0]]`.
pub fn ros_covariance(pose: &Pose, solver: &Matrix6<f64>) -> [f64; 36] {
    let r: Matrix3<f64> = pose.rotation.to_rotation_matrix().into_inner();
    let mut g = Matrix6::zeros();
    g.fixed_view_mut::<3, 3>(0, 3).copy_from(&r);
    g.fixed_view_mut::<3, 3>(3, 0).copy_from(&r);
    let c = g * solver * g.transpose();
    let mut out = [0.0; 36];
    for i in 0..6 {
        for j in 0..6 {
            out[i * 6 + j] = c[(i, j)];
        }
    }
    out
}

/// Position and xyzw orientation of a pose.
pub fn pose_parts(pose: &Pose) -> ([f64; 3], [f64; 4]) {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion();
    ([t.x, t.y, t.z], [q.i, q.j, q.k, q.w])
}

/// Rotation (degrees) and translation (metres) between two poses.
pub fn pose_distance(a: &Pose, b: &Pose) -> (f64, f64) {
    (a.rotation.angle_to(&b.rotation).to_degrees(), (a.translation.vector - b.translation.vector).norm())
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
    use rand::{Rng, SeedableRng};

    use super::*;

    /// The ROS covariance is the spread of sampled poses measured in the map frame.
    #[test]
    fn ros_covariance_matches_sampled_perturbations_in_the_map_frame() {
        let pose = Isometry3::from_parts(Translation3::new(1.0, -2.0, 0.5), UnitQuaternion::from_euler_angles(0.3, -0.7, 1.9));
        // A solver covariance with distinct variances and a rotation-translation correlation.
        let l = nalgebra::Matrix6::from_fn(|i, j| {
            if i == j {
                0.01 * (i + 1) as f64
            } else if i > j {
                0.002 * ((i * 3 + j) % 5) as f64
            } else {
                0.0
            }
        });
        let solver = l * l.transpose();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 40_000;
        let mut acc = Matrix6::zeros();
        for _ in 0..n {
            let z = Vector6::from_fn(|_, _| {
                // Box-Muller
                let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
                (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
            });
            let d = l * z; // (ω, v), camera frame
            let exp = Isometry3::new(Vector3::new(d[3], d[4], d[5]), Vector3::new(d[0], d[1], d[2]));
            let sampled = pose * exp;
            let dp = sampled.translation.vector - pose.translation.vector;
            let dr = (sampled.rotation * pose.rotation.inverse()).scaled_axis();
            let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            acc += e * e.transpose();
        }
        let empirical = acc / n as f64;
        let ros = ros_covariance(&pose, &solver);
        for i in 0..6 {
            for j in 0..6 {
                let (want, got) = (empirical[(i, j)], ros[i * 6 + j]);
                let scale = (empirical[(i, i)] * empirical[(j, j)]).sqrt();
                assert!((want - got).abs() < 0.05 * scale + 1e-7, "[{i}][{j}] sampled {want:.3e} vs {got:.3e}");
            }
        }
    }
}
