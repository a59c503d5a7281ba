//! Coarse step: the query's global descriptor against the bundle's index (exact search over
//! contiguous memory), optionally restricted to views that see what a pose prior sees.

use nalgebra::{Vector2, Vector3};
use plumb_geometry::{Camera, Pose};
use plumb_retrieval::{Hit, top_k_per_class};
use rayon::prelude::*;

use crate::error::HgvlError;
use crate::map::ReferenceMap;
use crate::options::{PriorMode, RetrievalOptions};

/// One retrieved reference view.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Candidate {
    pub view: usize,
    /// Dot product of the global descriptors (1 = identical).
    pub global_score: f32,
    /// Frustum overlap with the prior, when a prior restricted the search.
    pub overlap: Option<f32>,
}

/// Probe depths (metres) of the frustum-overlap test: near, working and far range of an
/// indoor site camera.
const PROBE_DEPTHS: [f64; 3] = [1.0, 2.5, 5.0];
/// Probe pixels as fractions of the image size (a 3x3 grid inside the borders).
const PROBE_FRACTIONS: [f64; 3] = [0.2, 0.5, 0.8];

/// World points a camera at `prior` sees: a 3x3 pixel grid at [`PROBE_DEPTHS`].
pub fn probe_points(prior: &Pose, camera: &Camera) -> Vec<Vector3<f64>> {
    let mut out = Vec::with_capacity(27);
    for fy in PROBE_FRACTIONS {
        for fx in PROBE_FRACTIONS {
            let px = Vector2::new(fx * (camera.width as f64 - 1.0), fy * (camera.height as f64 - 1.0));
            let Some(ray) = camera.unproject(&px) else { continue };
            let ray = ray / ray.z;
            for d in PROBE_DEPTHS {
                out.push((prior * nalgebra::Point3::from(ray * d)).coords);
            }
        }
    }
    out
}

/// Fraction of `probes` that project inside view `view` of `map`, in front of it.
pub fn frustum_overlap(map: &ReferenceMap, view: usize, probes: &[Vector3<f64>]) -> f32 {
    if probes.is_empty() {
        return 0.0;
    }
    let cam = map.camera();
    let t = map.world_to_cam(view);
    let seen = probes
        .iter()
        .filter(|x| {
            let xc = t.transform(x);
            xc.z > 0.05 && cam.project(&xc).is_some_and(|p| p.x >= 0.0 && p.y >= 0.0 && p.x <= cam.width as f64 - 1.0 && p.y <= cam.height as f64 - 1.0)
        })
        .count();
    seen as f32 / probes.len() as f32
}

/// What retrieval produced.
#[derive(Debug, Clone, Default)]
pub struct Retrieved {
    pub candidates: Vec<Candidate>,
    /// A prior was given but no view overlapped it, so every view was searched.
    pub prior_ignored: bool,
    /// Views the prior allowed (all views without a prior).
    pub eligible: usize,
}

/// The `opts.k` best views for global descriptor `query` (keyframes, and `opts.render_k`
/// renders besides with `opts.renders_apart`).
pub fn retrieve(map: &ReferenceMap, query: &[f32], prior: Option<(&Pose, &Camera)>, opts: &RetrievalOptions) -> Result<Retrieved, HgvlError> {
    let (db, enc, dim) = map.global_index()?;
    if query.len() != dim {
        return Err(HgvlError::Internal(format!("query descriptor has {} values, the index {dim}", query.len())));
    }
    // The views `keep` allows: one list, or keyframes and renders apart (renders add
    // candidates and never push a keyframe out), ranked in one scan (a site's 29k
    // descriptors read once), merged best score first.
    let apart = opts.renders_apart && map.has_renders();
    let ks = if apart { [opts.k, opts.render_k] } else { [opts.k, 0] };
    let search = |keep: &(dyn Fn(usize) -> bool + Sync)| -> Result<Vec<Hit>, HgvlError> {
        let class = |i: usize| keep(i).then(|| usize::from(apart && map.is_render(i)));
        let [mut hits, renders] = top_k_per_class(db, enc, query, ks, class).map_err(|e| HgvlError::Internal(format!("global index: {e}")))?;
        hits.extend(renders);
        hits.sort_by(|a, b| b.score.total_cmp(&a.score).then(a.index.cmp(&b.index)));
        Ok(hits)
    };
    if let (Some((pose, camera)), PriorMode::Restrict) = (prior, opts.prior_mode) {
        let probes = probe_points(pose, camera);
        // Every view is tested (29k at site scale): in parallel, the same values in view order.
        let overlap: Vec<f32> = (0..map.len()).into_par_iter().map(|v| frustum_overlap(map, v, &probes)).collect();
        let eligible = overlap.iter().filter(|&&o| o >= opts.min_overlap).count();
        if eligible > 0 {
            let hits = search(&|i| overlap[i] >= opts.min_overlap)?;
            let candidates = hits.iter().map(|h| Candidate { view: h.index, global_score: h.score, overlap: Some(overlap[h.index]) }).collect();
            return Ok(Retrieved { candidates, prior_ignored: false, eligible });
        }
        let hits = search(&|_| true)?;
        let candidates = hits.iter().map(|h| Candidate { view: h.index, global_score: h.score, overlap: Some(overlap[h.index]) }).collect();
        return Ok(Retrieved { candidates, prior_ignored: true, eligible: map.len() });
    }
    let hits = search(&|_| true)?;
    let candidates = hits.iter().map(|h| Candidate { view: h.index, global_score: h.score, overlap: None }).collect();
    Ok(Retrieved { candidates, prior_ignored: false, eligible: map.len() })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn probes_lie_in_front_of_the_prior_and_inside_its_image() {
        let cam = Camera::pinhole(480, 270, 275.0, 275.0, 239.5, 134.5);
        let prior = Pose::from_parts(Translation3::new(1.0, -2.0, 0.5), UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1));
        let probes = probe_points(&prior, &cam);
        assert_eq!(probes.len(), 27);
        let to_cam = plumb_geometry::CamFromWorld::from_pose(&prior);
        for p in &probes {
            let c = to_cam.transform(p);
            assert!(PROBE_DEPTHS.iter().any(|d| (c.z - d).abs() < 1e-9), "depth {}", c.z);
            let px = cam.project(&c).unwrap();
            assert!(px.x > 0.0 && px.x < 479.0 && px.y > 0.0 && px.y < 269.0, "{px:?}");
        }
    }
}
