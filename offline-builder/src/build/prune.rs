//! Leave-one-out keypoint pruning (the site-scale issue's "dropping keypoints no query ever
//! matches in the builder's own leave-one-out check"). Every reference view stands in for a
//! query against its nearest views of the same place: a keypoint that none of them matches
//! (mutual nearest neighbour on the descriptors, confirmed by its 3D point reprojecting onto
//! the match in both views) is one the detector fired on once, on noise, a specular spot or an
//! edge that moves with the viewpoint, and a query is unlikely to match it either. Dropping it
//! saves its 72 bytes; a view keeps at least `min_keep` keypoints, its strongest among the rest
//! filling up to that, so a view alone in its part of the site is never emptied.

use nalgebra::Vector3;
use plumb_bundle::KeypointRecord;
use plumb_features::{NnOptions, match_nn};
use plumb_geometry::{Camera, Pose};
use rayon::prelude::*;

/// How views are paired and matches confirmed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PruneOptions {
    /// Views each view is matched against, nearest camera centre first.
    pub neighbours: usize,
    /// A neighbour's camera centre is at most this far (metres)...
    pub max_distance_m: f64,
    /// ...and its optical axis at most this far from the view's (degrees).
    pub max_angle_deg: f64,
    /// A mutual match is confirmed when each keypoint's 3D point lands this close (pixels) to
    /// the other keypoint in its view.
    pub max_reproj_px: f64,
    /// A keypoint is kept when this many other views confirm it.
    pub min_confirmations: usize,
    /// Fewest keypoints a view keeps (its strongest unconfirmed ones fill up to this).
    pub min_keep: usize,
}

impl Default for PruneOptions {
    fn default() -> Self {
        Self { neighbours: 8, max_distance_m: 4.0, max_angle_deg: 60.0, max_reproj_px: 4.0, min_confirmations: 1, min_keep: 64 }
    }
}

/// One reference view's decoded data.
pub struct PruneView<'a> {
    /// Camera-to-world.
    pub pose: Pose,
    pub keypoints: &'a [KeypointRecord],
    /// `keypoints.len()` rows of `dim`.
    pub descriptors: &'a [f32],
}

/// Per view, the indices of the keypoints to keep (ascending): those confirmed by a
/// neighbour, filled up to `min_keep` with the strongest others.
pub fn keypoints_to_keep(views: &[PruneView], camera: &Camera, dim: usize, o: &PruneOptions) -> anyhow::Result<Vec<Vec<usize>>> {
    let pairs = neighbour_pairs(views, o);
    let nn = NnOptions { ratio: 0.9, min_similarity: 0.0, mutual: true };
    let confirmed: Vec<Vec<[usize; 2]>> = pairs
        .par_iter()
        .map(|&(a, b)| -> anyhow::Result<Vec<[usize; 2]>> {
            let m = match_nn(views[a].descriptors, views[b].descriptors, dim, &nn)?;
            Ok(m.matches.into_iter().filter(|&[i, j]| agrees(&views[a], i, &views[b], j, camera, o.max_reproj_px)).collect())
        })
        .collect::<anyhow::Result<_>>()?;
    let mut confirmations: Vec<Vec<usize>> = views.iter().map(|v| vec![0; v.keypoints.len()]).collect();
    for (&(a, b), pairs) in pairs.iter().zip(&confirmed) {
        for &[i, j] in pairs {
            confirmations[a][i] += 1;
            confirmations[b][j] += 1;
        }
    }
    let min = o.min_confirmations.max(1);
    Ok(views.iter().zip(confirmations).map(|(v, c)| kept(v.keypoints, &c.iter().map(|&n| n >= min).collect::<Vec<_>>(), o.min_keep)).collect())
}

/// Each view with its `neighbours` nearest views within reach (distance and axis angle), as
/// pairs (a < b), each once.
fn neighbour_pairs(views: &[PruneView], o: &PruneOptions) -> Vec<(usize, usize)> {
    let axis = |p: &Pose| p.rotation * Vector3::z();
    let cos_max = o.max_angle_deg.to_radians().cos();
    let mut pairs: Vec<(usize, usize)> = (0..views.len())
        .into_par_iter()
        .flat_map_iter(|a| {
            let (ca, za) = (views[a].pose.translation.vector, axis(&views[a].pose));
            let mut near: Vec<(f64, usize)> = (0..views.len())
                .filter(|&b| b != a)
                .filter_map(|b| {
                    let d = (views[b].pose.translation.vector - ca).norm();
                    (d <= o.max_distance_m && axis(&views[b].pose).dot(&za) >= cos_max).then_some((d, b))
                })
                .collect();
            near.sort_by(|x, y| x.0.total_cmp(&y.0));
            near.into_iter().take(o.neighbours).map(move |(_, b)| (a.min(b), a.max(b)))
        })
        .collect();
    pairs.sort_unstable();
    pairs.dedup();
    pairs
}

/// Keypoint `i` of `a` and `j` of `b` see one point: each one's 3D point reprojects within
/// `max_px` of the other in the other's view.
fn agrees(a: &PruneView, i: usize, b: &PruneView, j: usize, camera: &Camera, max_px: f64) -> bool {
    let lands_on = |from: &KeypointRecord, view: &PruneView, at: &KeypointRecord| {
        let world = Vector3::new(from.point[0] as f64, from.point[1] as f64, from.point[2] as f64);
        let in_cam = view.pose.inverse_transform_point(&world.into()).coords;
        camera.project(&in_cam).is_some_and(|px| (px.x - at.x as f64).hypot(px.y - at.y as f64) <= max_px)
    };
    let (ki, kj) = (&a.keypoints[i], &b.keypoints[j]);
    lands_on(ki, b, kj) && lands_on(kj, a, ki)
}

/// The matched keypoints, and the strongest unmatched ones up to `min_keep`, ascending.
fn kept(keypoints: &[KeypointRecord], matched: &[bool], min_keep: usize) -> Vec<usize> {
    let mut keep: Vec<usize> = (0..keypoints.len()).filter(|&i| matched[i]).collect();
    if keep.len() < min_keep {
        let mut rest: Vec<usize> = (0..keypoints.len()).filter(|&i| !matched[i]).collect();
        rest.sort_by(|&x, &y| keypoints[y].score.total_cmp(&keypoints[x].score).then(x.cmp(&y)));
        keep.extend(rest.into_iter().take(min_keep - keep.len()));
        keep.sort_unstable();
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn record(camera: &Camera, pose: &Pose, world: [f64; 3], score: f32) -> KeypointRecord {
        let c = pose.inverse_transform_point(&Vector3::from(world).into()).coords;
        let px = camera.project(&c).unwrap();
        KeypointRecord { x: px.x as f32, y: px.y as f32, score, flags: 0, point: world.map(|v| v as f32), reserved: 0 }
    }

    fn unit(seed: usize, dim: usize) -> Vec<f32> {
        let v: Vec<f32> = (0..dim).map(|k| (((seed * 31 + k * 17) % 23) as f32 - 11.0) + if k == seed % dim { 40.0 } else { 0.0 }).collect();
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.into_iter().map(|x| x / n).collect()
    }

    #[test]
    fn a_keypoint_seen_again_from_a_neighbour_is_kept_and_a_lone_or_misplaced_one_is_dropped() {
        let dim = 16;
        let camera = Camera::pinhole(320, 240, 250.0, 250.0, 159.5, 119.5);
        let a = Pose::identity();
        let b = Pose::from_parts(Translation3::new(0.3, 0.0, 0.0), UnitQuaternion::identity());
        // Points 0-3 seen by both views; view a also sees point 4 alone; point 5's descriptor
        // matches across the views but its 3D points are 1.5 m apart (a repeated texture).
        let points = [[0.0, 0.0, 3.0], [0.5, 0.2, 3.5], [-0.4, -0.3, 2.5], [0.2, 0.4, 4.0], [-0.6, 0.1, 3.0]];
        let mut kps_a: Vec<KeypointRecord> = points.iter().map(|&p| record(&camera, &a, p, 0.5)).collect();
        let mut kps_b: Vec<KeypointRecord> = points[..4].iter().map(|&p| record(&camera, &b, p, 0.5)).collect();
        kps_a.push(record(&camera, &a, [0.6, -0.2, 3.0], 0.9));
        kps_b.push(record(&camera, &b, [0.6, -0.2, 4.5], 0.9));
        let desc_a: Vec<f32> = [0, 1, 2, 3, 4, 5].iter().flat_map(|&s| unit(s, dim)).collect();
        let desc_b: Vec<f32> = [0, 1, 2, 3, 5].iter().flat_map(|&s| unit(s, dim)).collect();
        let views = [PruneView { pose: a, keypoints: &kps_a, descriptors: &desc_a }, PruneView { pose: b, keypoints: &kps_b, descriptors: &desc_b }];
        let o = PruneOptions { min_keep: 0, ..Default::default() };
        let keep = keypoints_to_keep(&views, &camera, dim, &o).unwrap();
        assert_eq!(keep, vec![vec![0, 1, 2, 3], vec![0, 1, 2, 3]]);
        // A view's strongest others fill up to min_keep: the misplaced point (score 0.9) first.
        let keep = keypoints_to_keep(&views, &camera, dim, &PruneOptions { min_keep: 5, ..o }).unwrap();
        assert_eq!(keep, vec![vec![0, 1, 2, 3, 5], vec![0, 1, 2, 3, 4]]);
        // Too far apart to be neighbours: nothing is confirmed.
        let far = PruneOptions { max_distance_m: 0.2, ..o };
        assert_eq!(keypoints_to_keep(&views, &camera, dim, &far).unwrap(), vec![Vec::<usize>::new(), Vec::new()]);
    }
}
