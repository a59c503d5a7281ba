//! One reference view's result in the build cache: its pose, its lifted keypoints and their
//! f32 descriptors, or the reason a render was rejected. Little-endian, bytemuck records.

use std::path::{Path, PathBuf};

use anyhow::Context;
use bytemuck::{Pod, Zeroable};
use plumb_bundle::KeypointRecord;
use plumb_geometry::{Camera, Pose};
use plumb_render::RenderOutput;

use super::cache::{Key, read_usable};
use super::config::LiftOptions;
use super::lift::{LiftStats, SensorDepth, lift};
use super::{Log, StageOutcome};

/// One view stage's views, in order, and where their files are.
pub struct ViewSet {
    pub key: Key,
    pub files: Vec<PathBuf>,
    pub outcome: StageOutcome,
}

pub fn view_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.view"))
}

/// Indices of the views without a usable cache file; damaged ones are reported and removed.
pub fn missing_views(files: &[PathBuf], log: &Log) -> Vec<usize> {
    (0..files.len()).filter(|&i| read_usable(&files[i], log, |b| ViewData::from_bytes(b).map(|_| ())).is_none()).collect()
}

/// A view's record from its features and depth: keypoints lifted, descriptors of the kept ones.
pub fn view_from(
    features: &plumb_features::Features,
    cam: &Camera,
    pose: &Pose,
    rendered: &RenderOutput,
    sensor: Option<&SensorDepth>,
    opts: &LiftOptions,
) -> ViewData {
    let (keypoints, kept, stats) = lift(&features.keypoints, &features.scores, &cam.pinhole, pose, rendered, sensor, opts);
    let mut descriptors = Vec::with_capacity(kept.len() * features.dim);
    for &i in &kept {
        descriptors.extend_from_slice(features.descriptor(i));
    }
    ViewData { status: ACCEPTED, pose: *pose, keypoints, descriptors, dim: features.dim, stats }
}

/// A view's keypoints and descriptor rows (`dim` per keypoint), cut to the `cap` best by
/// detection score when it has more (ties by index; the kept ones in their original order).
/// The bundle writer and `plumb-build recode` cut the same way.
pub fn strongest_keypoints(kps: Vec<KeypointRecord>, desc: Vec<f32>, dim: usize, cap: Option<usize>) -> (Vec<KeypointRecord>, Vec<f32>) {
    let Some(cap) = cap.filter(|&c| kps.len() > c) else { return (kps, desc) };
    let scores: Vec<f32> = kps.iter().map(|k| k.score).collect();
    let index = plumb_features::dkd::strongest(&scores, cap);
    (index.iter().map(|&i| kps[i]).collect(), index.iter().flat_map(|&i| desc[i * dim..(i + 1) * dim].iter().copied()).collect())
}

/// Lifting totals over view files.
pub fn total_stats(files: &[PathBuf]) -> anyhow::Result<LiftStats> {
    let mut s = LiftStats::default();
    for f in files {
        s.add(&ViewData::read(f)?.stats);
    }
    Ok(s)
}

const MAGIC: [u8; 4] = *b"PBV1";

/// Status codes.
pub const ACCEPTED: u32 = 0;
pub const INSIDE_GEOMETRY: u32 = 1;
pub const LOW_COVERAGE: u32 = 2;
// 3 was "too few keypoints" (renders cache version 3); that is now judged after the cache.

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Header {
    magic: [u8; 4],
    status: u32,
    count: u32,
    dim: u32,
    /// tx ty tz qx qy qz qw
    pose: [f64; 7],
    stats: [u64; 6],
}

/// A view as cached.
#[derive(Debug, Clone)]
pub struct ViewData {
    pub status: u32,
    pub pose: Pose,
    pub keypoints: Vec<KeypointRecord>,
    /// Row-major, `dim` per keypoint.
    pub descriptors: Vec<f32>,
    pub dim: usize,
    pub stats: LiftStats,
}

fn pose_to(p: &Pose) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    [t.x, t.y, t.z, q.i, q.j, q.k, q.w]
}

fn pose_from(a: &[f64; 7]) -> Pose {
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(a[6], a[3], a[4], a[5]));
    Pose::from_parts(nalgebra::Translation3::new(a[0], a[1], a[2]), q)
}

impl ViewData {
    pub fn rejected(status: u32, pose: Pose) -> Self {
        Self { status, pose, keypoints: Vec::new(), descriptors: Vec::new(), dim: 0, stats: LiftStats::default() }
    }

    /// The view as the bundle stores it: at most `cap` keypoints, the strongest (None: all).
    pub fn read_capped(path: &Path, cap: Option<usize>) -> anyhow::Result<Self> {
        Ok(Self::read(path)?.capped(cap))
    }

    /// This view with at most `cap` keypoints, its strongest (None: all).
    pub fn capped(mut self, cap: Option<usize>) -> Self {
        let (k, d) = strongest_keypoints(std::mem::take(&mut self.keypoints), std::mem::take(&mut self.descriptors), self.dim, cap);
        self.keypoints = k;
        self.descriptors = d;
        self
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let s = &self.stats;
        let h = Header {
            magic: MAGIC,
            status: self.status,
            count: self.keypoints.len() as u32,
            dim: self.dim as u32,
            pose: pose_to(&self.pose),
            stats: [s.detected, s.from_sensor, s.from_render, s.sensor_disagrees, s.dropped_no_depth, s.dropped_edge],
        };
        let mut out = bytemuck::bytes_of(&h).to_vec();
        out.extend_from_slice(bytemuck::cast_slice(&self.keypoints));
        out.extend_from_slice(bytemuck::cast_slice(&self.descriptors));
        out
    }

    /// Reads a view written in this build (checksum checked; damage is an error here, the
    /// stages check their files before and recompute damaged ones).
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let bytes = super::cache::read_required(path)?;
        Self::from_bytes(&bytes).with_context(|| format!("{}: damaged build-cache file (delete it to rebuild)", path.display()))
    }

    pub fn from_bytes(bytes: &[u8]) -> anyhow::Result<Self> {
        let hs = size_of::<Header>();
        anyhow::ensure!(bytes.len() >= hs, "too short");
        let h: Header = bytemuck::pod_read_unaligned(&bytes[..hs]);
        anyhow::ensure!(h.magic == MAGIC, "wrong magic");
        let (n, dim) = (h.count as usize, h.dim as usize);
        let kb = n * size_of::<KeypointRecord>();
        anyhow::ensure!(bytes.len() == hs + kb + n * dim * 4, "length does not match its counts");
        let keypoints = bytes[hs..hs + kb].chunks_exact(size_of::<KeypointRecord>()).map(bytemuck::pod_read_unaligned).collect();
        let descriptors = bytes[hs + kb..].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        let s = h.stats;
        Ok(Self {
            status: h.status,
            pose: pose_from(&h.pose),
            keypoints,
            descriptors,
            dim,
            stats: LiftStats { detected: s[0], from_sensor: s[1], from_render: s[2], sensor_disagrees: s[3], dropped_no_depth: s[4], dropped_edge: s[5] },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_strongest_keypoints_keep_their_order_and_their_descriptors() {
        let kps: Vec<KeypointRecord> =
            [0.3f32, 0.9, 0.1, 0.5].iter().enumerate().map(|(i, &score)| KeypointRecord { x: i as f32, score, ..bytemuck::Zeroable::zeroed() }).collect();
        let desc: Vec<f32> = (0..8).map(|v| v as f32).collect(); // dim 2
        let (k, d) = strongest_keypoints(kps.clone(), desc.clone(), 2, Some(2));
        assert_eq!(k.iter().map(|k| k.x).collect::<Vec<_>>(), vec![1.0, 3.0]);
        assert_eq!(d, vec![2.0, 3.0, 6.0, 7.0]);
        let (k, d) = strongest_keypoints(kps.clone(), desc.clone(), 2, None);
        assert_eq!((k.len(), d), (4, desc.clone()));
        assert_eq!(strongest_keypoints(kps, desc, 2, Some(10)).0.len(), 4, "under the cap nothing is dropped");
    }
}
