//! scene.toml: what was generated, and for every query how far it is from the mapping run
//! (distance and angle to its nearest keyframe), the measure of how hard it is to localise.

use std::collections::BTreeMap;

use plumb_geometry::Pose;
use serde::Serialize;

use crate::config::SynthConfig;
use crate::layout::{Block, Layout};
use crate::trajectory::Motion;
use crate::world::{Aisle, Kind};

#[derive(Debug, Serialize)]
pub struct SceneToml {
    pub generator: String,
    pub preset: String,
    pub seed: u64,
    pub world: WorldSection,
    pub camera: CameraSection,
    pub mapping: RunSection,
    pub query: RunSection,
    pub query_stats: QueryStats,
    /// One entry per query frame, in order.
    pub queries: Vec<QueryEntry>,
    /// The full configuration that produced this scene.
    pub config: SynthConfig,
}

#[derive(Debug, Serialize)]
pub struct WorldSection {
    pub width_m: f64,
    pub depth_m: f64,
    pub height_m: f64,
    pub objects: usize,
    pub floor_marks: usize,
    /// Object counts by kind.
    pub counts: BTreeMap<String, usize>,
    pub aisles: Vec<Aisle>,
    pub blocks: Vec<Block>,
}

#[derive(Debug, Serialize)]
pub struct CameraSection {
    /// The image size the intrinsics were specified for.
    pub full_width: u32,
    pub full_height: u32,
    pub downscale: u32,
    /// What was written.
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

#[derive(Debug, Serialize)]
pub struct RunSection {
    pub dir: String,
    pub frames: usize,
    pub duration_s: f64,
    pub path_length_m: f64,
}

#[derive(Debug, Serialize)]
pub struct QueryStats {
    pub median_distance_m: f64,
    pub p90_distance_m: f64,
    pub max_distance_m: f64,
    pub median_angle_deg: f64,
    pub p90_angle_deg: f64,
    pub max_angle_deg: f64,
    /// The same for the most alike keyframe (see `nearest_view_keyframe`).
    pub median_view_distance_m: f64,
    pub median_view_angle_deg: f64,
    pub p90_view_angle_deg: f64,
    /// Frames per motion kind.
    pub motions: BTreeMap<String, usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct QueryEntry {
    pub frame: String,
    pub t_s: f64,
    pub motion: Motion,
    /// The keyframe whose camera centre is nearest.
    pub nearest_keyframe: String,
    pub distance_m: f64,
    /// Rotation angle between the query and that keyframe.
    pub angle_deg: f64,
    /// The keyframe nearest in a combined measure (metres + radians, 1 m per rad): the one
    /// that sees most alike; with its distance and angle.
    pub nearest_view_keyframe: String,
    pub view_distance_m: f64,
    pub view_angle_deg: f64,
}

/// Rotation angle between two poses, degrees.
pub fn angle_deg(a: &Pose, b: &Pose) -> f64 {
    a.rotation.angle_to(&b.rotation).to_degrees()
}

/// Index of the nearest keyframe (camera centre), its distance and the angle to it.
pub fn nearest_keyframe(q: &Pose, keyframes: &[Pose]) -> (usize, f64, f64) {
    let c = q.translation.vector;
    let (mut best, mut best_d) = (0usize, f64::INFINITY);
    for (i, k) in keyframes.iter().enumerate() {
        let d = (k.translation.vector - c).norm();
        if d < best_d {
            best = i;
            best_d = d;
        }
    }
    (best, best_d, angle_deg(q, &keyframes[best]))
}

/// Index of the keyframe minimising distance (m) + angle (rad), its distance and angle.
pub fn nearest_view(q: &Pose, keyframes: &[Pose]) -> (usize, f64, f64) {
    let c = q.translation.vector;
    let (mut best, mut best_score) = (0usize, f64::INFINITY);
    for (i, k) in keyframes.iter().enumerate() {
        let d = (k.translation.vector - c).norm();
        if d > best_score {
            continue; // the angle term cannot make it better
        }
        let score = d + q.rotation.angle_to(&k.rotation);
        if score < best_score {
            best = i;
            best_score = score;
        }
    }
    let k = &keyframes[best];
    (best, (k.translation.vector - c).norm(), angle_deg(q, k))
}

fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    s[((s.len() - 1) as f64 * p).round() as usize]
}

pub fn world_section(cfg: &SynthConfig, layout: &Layout) -> WorldSection {
    let mut counts = BTreeMap::new();
    for kind in Kind::ALL {
        let n = layout.world.count(kind);
        let name = serde_json_like_name(kind);
        counts.insert(name, n);
    }
    WorldSection {
        width_m: cfg.world.width_m,
        depth_m: cfg.world.depth_m,
        height_m: cfg.world.height_m,
        objects: layout.world.objects.len(),
        floor_marks: layout.world.marks.len(),
        counts,
        aisles: layout.world.aisles.clone(),
        blocks: layout.blocks.clone(),
    }
}

fn serde_json_like_name(kind: Kind) -> String {
    // The snake_case serde name, without pulling in a JSON serialiser.
    toml::Value::try_from(kind).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_else(|| format!("{kind:?}"))
}

pub fn query_stats(entries: &[QueryEntry]) -> QueryStats {
    let d: Vec<f64> = entries.iter().map(|e| e.distance_m).collect();
    let a: Vec<f64> = entries.iter().map(|e| e.angle_deg).collect();
    let vd: Vec<f64> = entries.iter().map(|e| e.view_distance_m).collect();
    let va: Vec<f64> = entries.iter().map(|e| e.view_angle_deg).collect();
    let mut motions = BTreeMap::new();
    for e in entries {
        let name = toml::Value::try_from(e.motion).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default();
        *motions.entry(name).or_insert(0) += 1;
    }
    QueryStats {
        median_distance_m: percentile(&d, 0.5),
        p90_distance_m: percentile(&d, 0.9),
        max_distance_m: percentile(&d, 1.0),
        median_angle_deg: percentile(&a, 0.5),
        p90_angle_deg: percentile(&a, 0.9),
        max_angle_deg: percentile(&a, 1.0),
        median_view_distance_m: percentile(&vd, 0.5),
        median_view_angle_deg: percentile(&va, 0.5),
        p90_view_angle_deg: percentile(&va, 0.9),
        motions,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    #[test]
    fn nearest_keyframe_by_centre_with_its_angle() {
        let k = vec![
            Pose::from_parts(Translation3::new(0.0, 0.0, 0.0), UnitQuaternion::identity()),
            Pose::from_parts(Translation3::new(2.0, 0.0, 0.0), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5)),
        ];
        let q = Pose::from_parts(Translation3::new(1.8, 0.3, 0.0), UnitQuaternion::identity());
        let (i, d, a) = nearest_keyframe(&q, &k);
        assert_eq!(i, 1);
        assert!((d - (0.04f64 + 0.09).sqrt()).abs() < 1e-12);
        assert!((a - 0.5f64.to_degrees()).abs() < 1e-9);
        // By view, the aligned keyframe at the origin wins over the rotated nearer one.
        let q = Pose::from_parts(Translation3::new(1.2, 0.0, 0.0), UnitQuaternion::identity());
        let (i, d, a) = nearest_view(&q, &k);
        assert_eq!(i, 0);
        assert!((d - 1.2).abs() < 1e-12 && a.abs() < 1e-9);
    }
}
