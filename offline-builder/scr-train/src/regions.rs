//! Site regions for a region-coded head: a k-means of the training cameras' positions. The
//! head gets the one-hot code of the region its camera is in as extra input channels, or each
//! region gets an expert head of its own ([`RegionModel`]), so cells that look alike in
//! different parts of a hall (repeated columns, shelving, signs) are told apart by the region
//! instead of being pulled to the average of their look-alikes.
//!
//! At run time plumb-scr tries a few codes per frame (the regions nearest the prior, or a
//! round over all of them when there is none) and keeps the one whose pose has most inliers.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};

use crate::buffer::FeatureBuffer;

/// How a head tells its regions apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegionModel {
    /// One head; the region's one-hot code as extra input channels.
    OneHot,
    /// One expert head per region, trained on its region's cells (ESAC); exported as one
    /// graph that gathers the chosen expert's weights.
    Experts,
}

/// Region centres (camera positions, world metres).
#[derive(Debug, Clone, PartialEq)]
pub struct Regions {
    pub centres: Vec<Vector3<f64>>,
}

impl Regions {
    /// k-means++ then Lloyd iterations on `positions`, deterministic for `seed`; fewer regions
    /// than `k` when there are fewer distinct positions.
    pub fn fit(positions: &[Vector3<f64>], k: usize, seed: u64) -> Self {
        let k = k.min(positions.len()).max(1);
        if positions.is_empty() {
            return Self { centres: vec![Vector3::zeros()] };
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5e610);
        let mut centres = vec![positions[rng.random_range(0..positions.len())]];
        while centres.len() < k {
            let d2: Vec<f64> = positions.iter().map(|p| centres.iter().map(|c| (p - c).norm_squared()).fold(f64::INFINITY, f64::min)).collect();
            let total: f64 = d2.iter().sum();
            if total <= 1e-12 {
                break;
            }
            let mut pick = rng.random_range(0.0..total);
            let mut chosen = positions.len() - 1;
            for (i, d) in d2.iter().enumerate() {
                if pick < *d {
                    chosen = i;
                    break;
                }
                pick -= d;
            }
            centres.push(positions[chosen]);
        }
        let mut regions = Self { centres };
        for _ in 0..50 {
            let mut sum = vec![Vector3::zeros(); regions.len()];
            let mut count = vec![0usize; regions.len()];
            for p in positions {
                let r = regions.nearest(p);
                sum[r] += p;
                count[r] += 1;
            }
            let next: Vec<Vector3<f64>> = regions.centres.iter().enumerate().map(|(r, c)| if count[r] > 0 { sum[r] / count[r] as f64 } else { *c }).collect();
            let moved = next.iter().zip(&regions.centres).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
            regions.centres = next;
            if moved < 1e-6 {
                break;
            }
        }
        regions
    }

    pub fn len(&self) -> usize {
        self.centres.len()
    }

    pub fn is_empty(&self) -> bool {
        self.centres.is_empty()
    }

    /// Index of the centre nearest `p`.
    pub fn nearest(&self, p: &Vector3<f64>) -> usize {
        let mut best = (0, f64::INFINITY);
        for (i, c) in self.centres.iter().enumerate() {
            let d = (p - c).norm_squared();
            if d < best.1 {
                best = (i, d);
            }
        }
        best.0
    }

    /// The region of every buffer sample: the one its camera is in.
    pub fn of_samples(&self, buf: &FeatureBuffer) -> Vec<u16> {
        (0..buf.len()).map(|i| self.nearest(&buf.camera_centre(i)) as u16).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_clusters_are_found_and_assigned() {
        let mut pts = Vec::new();
        for i in 0..20 {
            let e = (i as f64) * 0.01;
            pts.push(Vector3::new(e, 0.0, 0.0));
            pts.push(Vector3::new(10.0 + e, 0.0, 0.0));
        }
        let r = Regions::fit(&pts, 2, 0);
        assert_eq!(r.len(), 2);
        let a = r.nearest(&Vector3::new(0.1, 0.0, 0.0));
        let b = r.nearest(&Vector3::new(9.9, 0.0, 0.0));
        assert_ne!(a, b);
        assert!((r.centres[a].x - 0.095).abs() < 1e-9 && (r.centres[b].x - 10.095).abs() < 1e-9);
        // More regions asked than distinct positions: one per position at most.
        assert_eq!(Regions::fit(&pts[..1], 8, 0).len(), 1);
    }
}
