//! The appearance check: the map's Gaussians rendered at the winner's pose and at its rival's,
//! each compared with the frame itself.
//!
//! Inlier counts weigh how well the *map's views* resemble the frame, so a look-alike place
//! that the mapping run saw from the frame's own distance can out-count the true place seen
//! from further back (ci seed 19 frame 0: a repeated cabinet, 143 inliers at the wrong corner,
//! 33 at the right one; hall preset seed 2 frames 2825 and 2830: a rotated bay covered by six
//! keyframes against one). What differs between look-alikes is everything around the repeated
//! object: walls, floor marks, what stands next to it. A render at each pose shows the whole
//! frame as the map predicts it, so the pose whose render resembles the frame more is the
//! better-supported place, whatever the keypoints say.
//!
//! The measure is the normalised cross-correlation of colour, per channel, over the pixels the
//! render covers (alpha above `min_alpha`), averaged over the channels: it ignores exposure and
//! white balance (gain and offset) and the unmapped black around the map, which the RGB-D
//! initialised Gaussians of an untrained map show a lot of. Renders are small (`width` pixels
//! wide; the untrained Gaussians are blurry anyway), of the map merged per voxel ([`merged`]),
//! only of the 2 m cells the view can reach, each at the coarsest merge whose voxel spans about
//! a pixel there ([`CellMap`]): the Gaussians drawn are the cost, not the pixels. p50 12 ms per
//! render on ci hall 25, 17 ms on the hall preset, on two cores (examples/appearance_bench.rs).

use plumb_gaussians::Gaussians;
use plumb_geometry::options::{OptionError, count, in_range};
use plumb_geometry::{Camera, Pose};
use plumb_render::{RenderCamera, RenderOptions, RenderOutput, render_cpu};
use serde::{Deserialize, Serialize};

use plumb_features::RgbImage;

/// [`AppearanceOptions::settle_margin`] that settles nothing (correlations differ by 2 at most).
pub const SETTLE_NEVER: f64 = 3.0;

/// `[hgvl.acceptance.appearance]`: when the check runs and what it takes to refuse.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AppearanceOptions {
    /// false: no renders; the rival test alone judges look-alike places.
    pub enabled: bool,
    /// Width of the renders and of the frame they are compared with, pixels.
    pub width: usize,
    /// A rival with fewer inliers is not rendered. 10, the rival search's own floor: ci hall
    /// 22's frame 219 was 4 m off with a true-place rival of 18 (README "The appearance check").
    pub min_rival_inliers: usize,
    /// Pixels whose accumulated opacity is below this are left out of the comparison.
    pub min_alpha: f32,
    /// A render covering less than this share of its pixels says nothing (the map does not
    /// reach that view): no comparison is made for it.
    pub min_covered: f64,
    /// The winner must resemble the frame by more than this (difference of the two
    /// correlations) than its rival, else the frame is refused as ambiguous. 0: a rival that
    /// looks at least as much like the frame refuses it (shared/hgvl/README.md "Appearance
    /// check" has the trade-off); -2: never refused, both correlations recorded.
    pub min_margin: f64,
    /// A rival the rival test finds nearly as strong (`[hgvl.acceptance.rival]`) is settled
    /// for the winner when the winner's render correlates with the frame by at least this
    /// more than the rival's: the whole view tells the places apart where the keypoints could
    /// not (shared/hgvl/README.md "Appearance settles a rival"). Above 2: never settled so.
    pub settle_margin: f64,
    /// Level of detail: a cell of the map is rendered at the coarsest merge whose voxel spans
    /// at most this many pixels at the cell's nearest point (0: the finest merge everywhere).
    pub lod_pixels: f64,
}

impl Default for AppearanceOptions {
    fn default() -> Self {
        Self { enabled: true, width: 160, min_rival_inliers: 10, min_alpha: 0.5, min_covered: 0.3, min_margin: 0.0, settle_margin: 0.3, lod_pixels: 1.0 }
    }
}

impl AppearanceOptions {
    /// The renders may settle a rival the rival test refuses for (`settle_margin` of 2 or less).
    pub fn may_settle(&self) -> bool {
        self.enabled && self.settle_margin <= 2.0
    }

    /// Keys relative to `[hgvl.acceptance.appearance]`.
    pub fn validate(&self) -> Result<(), OptionError> {
        count("width", self.width, 16, 4096)?;
        count("min_rival_inliers", self.min_rival_inliers, 0, crate::options::MAX_COUNT)?;
        in_range("min_alpha", self.min_alpha as f64, 0.0, 1.0)?;
        in_range("min_covered", self.min_covered, 0.0, 1.0)?;
        in_range("min_margin", self.min_margin, -2.0, 2.0)?;
        in_range("settle_margin", self.settle_margin, 0.0, SETTLE_NEVER)?;
        in_range("lod_pixels", self.lod_pixels, 0.0, 64.0)
    }
}

/// How much the map rendered at the winner's and the rival's pose resembles the frame: the
/// mean per-channel correlation (-1..1) over the covered pixels. None where the render
/// covered too little of the view, or the camera has lens distortion (the renderer is pinhole).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AppearanceCheck {
    pub winner_ncc: Option<f64>,
    pub rival_ncc: Option<f64>,
    /// Both renders and comparisons.
    pub ms: f64,
}

impl AppearanceCheck {
    /// The rival resembles the frame as much as the winner, up to `min_margin`. Without both
    /// correlations there is nothing to weigh and the check does not refuse.
    pub fn rival_looks_alike(&self, o: &AppearanceOptions) -> bool {
        match (self.winner_ncc, self.rival_ncc) {
            (Some(w), Some(r)) => w - r <= o.min_margin,
            _ => false,
        }
    }

    /// The winner resembles the frame by `settle_margin` more than its rival: a strong rival
    /// is no reason to refuse. Without both correlations nothing is settled.
    pub fn settles_for_winner(&self, o: &AppearanceOptions) -> bool {
        match (self.winner_ncc, self.rival_ncc) {
            (Some(w), Some(r)) => o.may_settle() && w - r >= o.settle_margin,
            _ => false,
        }
    }
}

/// The frame shrunk to the check's width, interleaved RGB in 0..1, with its camera.
pub struct AppearanceFrame {
    camera: Camera,
    rgb: Vec<[f32; 3]>,
}

impl AppearanceFrame {
    /// None when the frame cannot be compared with pinhole renders (lens distortion) or shrunk.
    pub fn new(image: &RgbImage, camera: &Camera, width: usize) -> Option<Self> {
        if camera.distortion.is_some_and(|d| !d.is_zero()) || image.width == 0 {
            return None;
        }
        let width = width.min(image.width);
        let height = ((image.height as f64 * width as f64 / image.width as f64).round() as usize).max(1);
        let small = image.resized(width, height).ok()?;
        let plane = width * height;
        let rgb = (0..plane).map(|i| [small.data[i], small.data[plane + i], small.data[2 * plane + i]]).collect();
        Some(Self { camera: camera.resized(width as u32, height as u32), rgb })
    }

    /// The correlation of the map rendered at `pose` (camera-to-world) with the frame.
    pub fn resemblance(&self, map: &CellMap, pose: &Pose, o: &AppearanceOptions) -> Option<f64> {
        let cam = RenderCamera::from_camera(&self.camera, pose).ok()?;
        let render_opts = RenderOptions::default();
        let render = render_cpu(&map.visible(&cam, render_opts.near, o.lod_pixels as f32), &cam, &render_opts);
        masked_correlation(&self.rgb, &render, o.min_alpha, o.min_covered)
    }

    /// The Gaussians a render at `pose` projects (None: no render camera for the pose).
    pub fn visible(&self, map: &CellMap, pose: &Pose, o: &AppearanceOptions) -> Option<Gaussians> {
        let cam = RenderCamera::from_camera(&self.camera, pose).ok()?;
        Some(map.visible(&cam, RenderOptions::default().near, o.lod_pixels as f32))
    }
}

/// The map's Gaussians sorted into cubic cells, so that a render projects only the cells its
/// view can reach, at levels of detail: projecting every Gaussian is the render's cost, a view
/// of a 50 x 50 m hall sees a small part of it, and what it sees far away spans few pixels.
pub struct CellMap {
    /// Finest first; each level's Gaussians are sorted cell by cell.
    levels: Vec<Level>,
    cells: Vec<Cell>,
    size_m: f32,
}

/// The map merged per `voxel_m` cube (0: as it is).
struct Level {
    voxel_m: f32,
    gaussians: Gaussians,
}

/// One cell: its cube's lowest corner, and its run of each level (None: nothing there).
struct Cell {
    cube_min: [f32; 3],
    levels: Vec<Option<CellRun>>,
}

/// A run of a level's Gaussians and a box holding every Gaussian of it to 3 sigma.
#[derive(Clone)]
struct CellRun {
    range: std::ops::Range<usize>,
    min: [f32; 3],
    max: [f32; 3],
}

/// The map at a coarser level of detail: the Gaussians of each `voxel_m` cube merged into one
/// by their opacity-weighted moments (mean, covariance of the mixture, base colour), opacity
/// `1 - prod(1 - alpha)`. A 160-pixel render sees 2-5 cm per pixel at 2-5 m, so 5 cm voxels
/// keep what it shows and project several times fewer Gaussians (the projection and the tile
/// lists are the render's cost). View-dependent colour (SH above degree 0) is dropped.
pub fn merged(g: &Gaussians, voxel_m: f32) -> Gaussians {
    use rayon::prelude::*;
    let mut keyed: Vec<([i64; 3], usize)> = (0..g.len()).map(|i| (g.positions[i].map(|v| (v / voxel_m).floor() as i64), i)).collect();
    keyed.par_sort_unstable();
    // Runs of one voxel, each merged on its own.
    let mut runs: Vec<std::ops::Range<usize>> = Vec::new();
    for (at, (key, _)) in keyed.iter().enumerate() {
        match runs.last_mut() {
            Some(run) if keyed[run.start].0 == *key => run.end = at + 1,
            _ => runs.push(at..at + 1),
        }
    }
    let k = g.coeffs();
    let merged: Vec<Option<MergedGaussian>> = runs.par_iter().map(|run| merge_voxel(g, k, &keyed[run.clone()])).collect();
    let mut out = Gaussians { sh_degree: 0, ..Default::default() };
    for m in merged.into_iter().flatten() {
        out.positions.push(m.position);
        out.rotations.push(m.rotation);
        out.log_scales.push(m.log_scale);
        out.opacity_logits.push(m.opacity_logit);
        out.sh.push(m.dc);
    }
    out
}

/// One Gaussian of a merged map, degree-0 colour.
struct MergedGaussian {
    position: [f32; 3],
    rotation: [f32; 4],
    log_scale: [f32; 3],
    opacity_logit: f32,
    dc: [f32; 3],
}

/// The Gaussians `members` (keyed indices) of one voxel as one (None: all transparent); one
/// alone is kept as it is.
fn merge_voxel(g: &Gaussians, k: usize, members: &[([i64; 3], usize)]) -> Option<MergedGaussian> {
    use nalgebra::{Matrix3, Quaternion, SymmetricEigen, UnitQuaternion, Vector3};
    if let [(_, i)] = *members {
        let dc = g.sh[i * k];
        return Some(MergedGaussian { position: g.positions[i], rotation: g.rotations[i], log_scale: g.log_scales[i], opacity_logit: g.opacity_logits[i], dc });
    }
    let (mut weight, mut mean, mut second, mut dc, mut transmittance) = (0.0f64, Vector3::<f64>::zeros(), Matrix3::<f64>::zeros(), [0.0f64; 3], 1.0f64);
    for &(_, i) in members {
        let alpha = g.opacity(i) as f64;
        let [w, x, y, z] = g.rotations[i].map(|v| v as f64);
        let r = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)).to_rotation_matrix().into_inner();
        let s = Vector3::from(g.log_scales[i].map(|v| (2.0 * v as f64).exp()));
        let mu = Vector3::from(g.positions[i].map(|v| v as f64));
        weight += alpha;
        mean += alpha * mu;
        second += alpha * (r * Matrix3::from_diagonal(&s) * r.transpose() + mu * mu.transpose());
        for (acc, c) in dc.iter_mut().zip(g.sh[i * k]) {
            *acc += alpha * c as f64;
        }
        transmittance *= 1.0 - alpha;
    }
    if weight <= 0.0 {
        return None;
    }
    let mean = mean / weight;
    let cov = second / weight - mean * mean.transpose();
    let eig = SymmetricEigen::new(cov);
    let mut axes = eig.eigenvectors;
    if axes.determinant() < 0.0 {
        axes.column_mut(2).neg_mut();
    }
    let q = UnitQuaternion::from_matrix(&axes);
    let q: &Quaternion<f64> = q.as_ref();
    Some(MergedGaussian {
        position: [mean.x as f32, mean.y as f32, mean.z as f32],
        rotation: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        log_scale: eig.eigenvalues.map(|l| (l.max(1e-10).sqrt().ln()) as f32).into(),
        opacity_logit: plumb_gaussians::logit((1.0 - transmittance) as f32),
        dc: dc.map(|c| (c / weight) as f32),
    })
}

impl CellMap {
    /// One level: `g` as it is, in cells of `size_m` (metres) a side.
    pub fn new(g: &Gaussians, size_m: f32) -> Self {
        Self::with_levels(vec![(0.0, g.clone())], size_m)
    }

    /// Levels of detail: `g` merged per voxel of each of `voxels_m` (finest first; each must
    /// divide `size_m`, so that a merged Gaussian stays in the cell its members were in), each
    /// level merged from the one before (the set-up's cost falls with every level).
    pub fn detailed(g: &Gaussians, size_m: f32, voxels_m: &[f32]) -> Self {
        let mut levels: Vec<(f32, Gaussians)> = Vec::with_capacity(voxels_m.len());
        for &voxel in voxels_m {
            let finer = levels.last().map_or(g, |(_, l)| l);
            let level = merged(finer, voxel);
            levels.push((voxel, level));
        }
        Self::with_levels(levels, size_m)
    }

    fn with_levels(levels: Vec<(f32, Gaussians)>, size_m: f32) -> Self {
        let key = |p: &[f32; 3]| p.map(|v| (v / size_m).floor() as i64);
        let mut cells: std::collections::BTreeMap<[i64; 3], Cell> = std::collections::BTreeMap::new();
        let n_levels = levels.len();
        let mut sorted_levels = Vec::with_capacity(n_levels);
        for (level, (voxel_m, g)) in levels.into_iter().enumerate() {
            let mut order: Vec<usize> = (0..g.len()).collect();
            order.sort_by_cached_key(|&i| key(&g.positions[i]));
            let sorted = g.gather(&order);
            for at in 0..sorted.len() {
                let p = sorted.positions[at];
                let reach = 3.0 * sorted.log_scales[at].iter().copied().fold(f32::MIN, f32::max).exp();
                let cell_key = key(&p);
                let cell = cells.entry(cell_key).or_insert_with(|| Cell { cube_min: cell_key.map(|c| c as f32 * size_m), levels: vec![None; n_levels] });
                let run = cell.levels[level].get_or_insert(CellRun { range: at..at, min: [f32::MAX; 3], max: [f32::MIN; 3] });
                run.range.end = at + 1;
                for ((lo, hi), v) in run.min.iter_mut().zip(run.max.iter_mut()).zip(p) {
                    *lo = lo.min(v - reach);
                    *hi = hi.max(v + reach);
                }
            }
            sorted_levels.push(Level { voxel_m, gaussians: sorted });
        }
        Self { levels: sorted_levels, cells: cells.into_values().collect(), size_m }
    }

    /// Gaussians at the finest level.
    pub fn len(&self) -> usize {
        self.levels.first().map_or(0, |l| l.gaussians.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The Gaussians of the cells whose box may be seen by `cam` (conservatively: a box
    /// entirely behind the near plane or beyond one side of a frustum widened by half the
    /// image each way is left out), each cell at the coarsest level whose voxel spans at most
    /// `lod_pixels` pixels at the cell's nearest point (0: the finest level everywhere).
    pub fn visible(&self, cam: &RenderCamera, near: f32, lod_pixels: f32) -> Gaussians {
        let (w, h) = (cam.width as f32, cam.height as f32);
        // Side planes through the camera centre, as n . (x, y, z) >= 0 inside.
        let (lo_u, hi_u, lo_v, hi_v) = (-0.5 * w, 1.5 * w, -0.5 * h, 1.5 * h);
        let planes = [[cam.fx, 0.0, cam.cx - lo_u], [-cam.fx, 0.0, hi_u - cam.cx], [0.0, cam.fy, cam.cy - lo_v], [0.0, -cam.fy, hi_v - cam.cy]];
        // Metres a pixel spans per metre of distance, at the image centre (the finer axis).
        let pixel_per_m = 1.0 / cam.fx.max(cam.fy);
        let mut runs: Vec<(usize, std::ops::Range<usize>)> = Vec::new();
        for cell in &self.cells {
            let distance = self.distance_to_cube(cell, cam.position);
            let footprint = lod_pixels * distance * pixel_per_m;
            let level = (0..self.levels.len()).rev().find(|&l| l == 0 || (self.levels[l].voxel_m <= footprint && cell.levels[l].is_some())).unwrap_or(0);
            let Some(run) = &cell.levels[level] else { continue };
            let corners: [[f32; 3]; 8] = std::array::from_fn(|i| {
                let p = [0, 1, 2].map(|a| if i >> a & 1 == 0 { run.min[a] } else { run.max[a] });
                cam.to_camera(p)
            });
            let behind = corners.iter().all(|x| x[2] <= near);
            let outside = planes.iter().any(|n| corners.iter().all(|x| n[0] * x[0] + n[1] * x[1] + n[2] * x[2] < 0.0));
            if !(behind || outside) {
                runs.push((level, run.range.clone()));
            }
        }
        // Copied once, into storage sized for it: no regrowth of a list of 100k Gaussians.
        let finest = &self.levels[0].gaussians;
        let (n, k) = (runs.iter().map(|(_, r)| r.len()).sum::<usize>(), finest.coeffs());
        let mut out = Gaussians {
            sh_degree: finest.sh_degree,
            positions: Vec::with_capacity(n),
            rotations: Vec::with_capacity(n),
            log_scales: Vec::with_capacity(n),
            opacity_logits: Vec::with_capacity(n),
            sh: Vec::with_capacity(n * k),
        };
        for (level, r) in runs {
            let g = &self.levels[level].gaussians;
            out.positions.extend_from_slice(&g.positions[r.clone()]);
            out.rotations.extend_from_slice(&g.rotations[r.clone()]);
            out.log_scales.extend_from_slice(&g.log_scales[r.clone()]);
            out.opacity_logits.extend_from_slice(&g.opacity_logits[r.clone()]);
            out.sh.extend_from_slice(&g.sh[r.start * k..r.end * k]);
        }
        out
    }

    /// Distance from `p` to the cell's cube (0 inside it).
    fn distance_to_cube(&self, cell: &Cell, p: [f32; 3]) -> f32 {
        let gap = |a: usize| (cell.cube_min[a] - p[a]).max(p[a] - (cell.cube_min[a] + self.size_m)).max(0.0);
        (gap(0).powi(2) + gap(1).powi(2) + gap(2).powi(2)).sqrt()
    }
}

/// Mean over the colour channels of the correlation between `frame` and `render` on the
/// pixels the render covers; None when it covers less than `min_covered` of them or no
/// channel varies on both sides.
pub fn masked_correlation(frame: &[[f32; 3]], render: &RenderOutput, min_alpha: f32, min_covered: f64) -> Option<f64> {
    let covered: Vec<usize> = (0..frame.len().min(render.alpha.len())).filter(|&i| render.alpha[i] >= min_alpha).collect();
    if frame.is_empty() || (covered.len() as f64) < min_covered * frame.len() as f64 || covered.len() < 2 {
        return None;
    }
    let per_channel: Vec<f64> = (0..3)
        .filter_map(|channel: usize| {
            let a = covered.iter().map(|&i| frame[i][channel] as f64);
            let b = covered.iter().map(|&i| render.color[i][channel].clamp(0.0, 1.0) as f64);
            correlation(a, b)
        })
        .collect();
    (!per_channel.is_empty()).then(|| per_channel.iter().sum::<f64>() / per_channel.len() as f64)
}

/// Pearson correlation of two equally long series; None when either is (nearly) constant.
fn correlation(a: impl Iterator<Item = f64> + Clone, b: impl Iterator<Item = f64> + Clone) -> Option<f64> {
    let n = a.clone().count() as f64;
    let (ma, mb) = (a.clone().sum::<f64>() / n, b.clone().sum::<f64>() / n);
    let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
    for (x, y) in a.zip(b) {
        ab += (x - ma) * (y - mb);
        aa += (x - ma) * (x - ma);
        bb += (y - mb) * (y - mb);
    }
    // Below about 1/255 of standard deviation a channel is flat: its correlation is noise.
    let floor = n * 1e-5;
    (aa > floor && bb > floor).then(|| ab / (aa * bb).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn render_of(color: Vec<[f32; 3]>, alpha: Vec<f32>) -> RenderOutput {
        let n = color.len();
        RenderOutput { width: n as u32, height: 1, color, depth: vec![1.0; n], alpha }
    }

    #[test]
    fn correlation_ignores_gain_offset_and_uncovered_pixels() {
        let frame: Vec<[f32; 3]> = (0..100).map(|i| [i as f32 / 100.0, ((i * 7) % 100) as f32 / 100.0, 0.5]).collect();
        // The render: the frame darker and shifted, black where the map does not reach.
        let color: Vec<[f32; 3]> = frame.iter().enumerate().map(|(i, c)| if i < 20 { [0.0; 3] } else { c.map(|v| 0.5 * v + 0.1) }).collect();
        let alpha: Vec<f32> = (0..100).map(|i| if i < 20 { 0.0 } else { 1.0 }).collect();
        let r = masked_correlation(&frame, &render_of(color.clone(), alpha.clone()), 0.5, 0.3).unwrap();
        assert!((r - 1.0).abs() < 1e-9, "the flat blue channel is left out, the others correlate exactly: {r}");
        // Counting the black pixels would spoil it.
        let spoiled = masked_correlation(&frame, &render_of(color, vec![1.0; 100]), 0.5, 0.3).unwrap();
        assert!(spoiled < 0.95, "{spoiled}");
    }

    #[test]
    fn a_render_that_covers_too_little_or_nothing_varies_says_nothing() {
        let frame: Vec<[f32; 3]> = (0..100).map(|i| [i as f32 / 100.0; 3]).collect();
        let alpha: Vec<f32> = (0..100).map(|i| if i < 80 { 0.0 } else { 1.0 }).collect();
        assert_eq!(masked_correlation(&frame, &render_of(frame.clone(), alpha), 0.5, 0.3), None);
        assert_eq!(masked_correlation(&frame, &render_of(vec![[0.4; 3]; 100], vec![1.0; 100]), 0.5, 0.3), None);
        assert_eq!(masked_correlation(&[], &render_of(Vec::new(), Vec::new()), 0.5, 0.3), None);
    }

    /// The frame as the renderer would show the map at `pose`: the check's own input path
    /// (planar RGB, resized to the check's width) and camera conventions, end to end.
    #[test]
    fn the_map_rendered_at_the_frames_own_pose_resembles_it_and_elsewhere_does_not() {
        let g = plumb_render::synthetic::random_cloud(3000, 7, 3.0, (3.0, 8.0), (0.05, 0.3), 0);
        let camera = Camera::pinhole(320, 180, 260.0, 260.0, 159.5, 89.5);
        let at = |x: f64, yaw: f64| Pose::from_parts(nalgebra::Translation3::new(x, 0.0, 0.0), nalgebra::UnitQuaternion::from_euler_angles(0.0, yaw, 0.0));
        let truth = at(0.0, 0.0);
        let render = render_cpu(&g, &RenderCamera::from_camera(&camera, &truth).unwrap(), &RenderOptions::default());
        let rgb8 = render.color_rgb8();
        let frame = RgbImage::from_rgb8(320, 180, &rgb8).unwrap();
        let o = AppearanceOptions::default();
        let check = AppearanceFrame::new(&frame, &camera, o.width).expect("a pinhole frame");
        let g = CellMap::new(&g, 2.0);
        let same = check.resemblance(&g, &truth, &o).unwrap();
        assert!(same > 0.95, "{same}");
        let beside = check.resemblance(&g, &at(1.0, 0.3), &o).unwrap();
        assert!(same - beside > 0.1, "a pose 1 m / 17 deg away renders another view: {same} vs {beside}");
        // Looking away from the cloud, nothing is rendered: no comparison, no refusal.
        assert_eq!(check.resemblance(&g, &at(0.0, std::f64::consts::PI), &o), None);
        let distorted = Camera { distortion: Some(plumb_geometry::OpenCvDistortion { k1: 0.1, k2: 0.0, p1: 0.0, p2: 0.0, k3: 0.0 }), ..camera };
        assert!(AppearanceFrame::new(&frame, &distorted, o.width).is_none(), "pinhole renders only");
    }

    #[test]
    fn culling_by_cells_leaves_the_render_as_it_was() {
        // A cloud wider than any one view, seen from inside, looking several ways.
        let g = plumb_render::synthetic::random_cloud(4000, 3, 12.0, (-12.0, 12.0), (0.05, 0.5), 1);
        let cells = CellMap::new(&g, 2.0);
        assert_eq!(cells.len(), g.len());
        let camera = Camera::pinhole(160, 90, 130.0, 130.0, 79.5, 44.5);
        let opts = RenderOptions::default();
        for (i, yaw) in [0.0f64, 1.3, 2.9, -2.0].into_iter().enumerate() {
            let pose = Pose::from_parts(nalgebra::Translation3::new(i as f64 - 1.5, 0.5, 0.0), nalgebra::UnitQuaternion::from_euler_angles(0.2, yaw, 0.0));
            let cam = RenderCamera::from_camera(&camera, &pose).unwrap();
            let seen = cells.visible(&cam, opts.near, 0.0);
            assert!(seen.len() < g.len(), "view {i}: some cells are out of sight ({} of {})", seen.len(), g.len());
            let (full, culled) = (render_cpu(&g, &cam, &opts), render_cpu(&seen, &cam, &opts));
            let worst = full.color.iter().zip(&culled.color).flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs())).fold(0.0f32, f32::max);
            assert!(worst < 1e-3, "view {i}: culled render differs by {worst}");
        }
    }

    #[test]
    fn merging_per_voxel_keeps_a_lone_gaussian_and_the_look_of_a_dense_cloud() {
        // A slab 5 cm thick, 2 x 2 m, 5 m away: a surface as RGB-D initialisation places them.
        let mut g = plumb_render::synthetic::random_cloud(20000, 11, 1.0, (5.0, 5.05), (0.01, 0.03), 0);
        // Colour that varies over the surface, as a site's does (not per Gaussian at random).
        for (sh, p) in g.sh.iter_mut().zip(&g.positions) {
            *sh = [(3.0 * p[0]).sin(), (3.0 * p[1]).cos(), (2.0 * (p[0] + p[1])).sin()];
        }
        // 5 cm voxels merge about 12 each; voxels far smaller keep every Gaussian.
        let coarse = merged(&g, 0.05);
        assert!(coarse.len() < g.len() / 4, "{} of {}", coarse.len(), g.len());
        let fine = merged(&g, 1e-4);
        assert_eq!(fine.len(), g.len());
        let camera = Camera::pinhole(160, 90, 70.0, 70.0, 79.5, 44.5);
        let cam = RenderCamera::from_camera(&camera, &Pose::identity()).unwrap();
        let opts = RenderOptions::default();
        let (original, lone, merged_render) = (render_cpu(&g, &cam, &opts), render_cpu(&fine, &cam, &opts), render_cpu(&coarse, &cam, &opts));
        // As before (a voxel of one Gaussian keeps it), up to the order of equal depths.
        let diffs: Vec<f32> = original.color.iter().zip(&lone.color).flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs())).collect();
        let (worst, mean) = (diffs.iter().copied().fold(0.0f32, f32::max), diffs.iter().sum::<f32>() / diffs.len() as f32);
        assert!(worst < 1e-3 && mean < 1e-5, "one Gaussian per voxel renders as before: worst {worst}, mean {mean}");
        let frame: Vec<[f32; 3]> = original.color.iter().map(|c| c.map(|v| v.clamp(0.0, 1.0))).collect();
        let r = masked_correlation(&frame, &merged_render, 0.5, 0.05).expect("the slab covers a tenth of the view");
        assert!(r > 0.8, "the merged cloud looks like the original: {r}");
    }

    /// A slab of surface Gaussians `z` metres away, 16 x 16 m, its colour varying over it.
    fn wall(z: f32, seed: u64) -> Gaussians {
        let mut g = plumb_render::synthetic::random_cloud(40000, seed, 8.0, (z, z + 0.05), (0.01, 0.03), 0);
        for (sh, p) in g.sh.iter_mut().zip(&g.positions) {
            *sh = [(0.8 * p[0]).sin(), (0.8 * p[1]).cos(), (0.5 * (p[0] + p[1])).sin()];
        }
        g
    }

    #[test]
    fn the_shipped_levels_grow_and_each_voxel_divides_the_cell() {
        use crate::map::{APPEARANCE_VOXELS_M, GAUSSIAN_CELL_M};
        assert!(APPEARANCE_VOXELS_M.windows(2).all(|w| w[0] < w[1]), "finest first");
        for v in APPEARANCE_VOXELS_M {
            let per_cell = GAUSSIAN_CELL_M / v;
            assert!((per_cell - per_cell.round()).abs() < 1e-4, "{v} m voxels do not tile a {GAUSSIAN_CELL_M} m cell");
        }
    }

    #[test]
    fn far_cells_are_drawn_coarser_and_look_the_same_near_ones_at_the_finest_level() {
        let voxels = [0.1, 0.2, 0.4, 1.0];
        let camera = Camera::pinhole(160, 90, 92.0, 92.0, 79.5, 44.5);
        let cam = RenderCamera::from_camera(&camera, &Pose::identity()).unwrap();
        let opts = RenderOptions::default();
        // 30 m away a pixel spans 0.33 m: the 0.2 m merge is drawn there.
        let far = CellMap::detailed(&wall(30.0, 3), 2.0, &voxels);
        let (fine, coarse) = (far.visible(&cam, opts.near, 0.0), far.visible(&cam, opts.near, 1.0));
        assert!(coarse.len() * 2 < fine.len(), "{} of {} Gaussians", coarse.len(), fine.len());
        let frame: Vec<[f32; 3]> = render_cpu(&fine, &cam, &opts).color.iter().map(|c| c.map(|v| v.clamp(0.0, 1.0))).collect();
        let r = masked_correlation(&frame, &render_cpu(&coarse, &cam, &opts), 0.5, 0.1).expect("the wall fills a sixth of the view");
        assert!(r > 0.95, "the coarser wall looks like the finer one: {r}");
        // 3 m away a pixel spans 3 cm: every cell at the finest merge, as without levels.
        let near = CellMap::detailed(&wall(3.0, 4), 2.0, &voxels);
        assert_eq!(near.visible(&cam, opts.near, 1.0).len(), near.visible(&cam, opts.near, 0.0).len());
        assert_eq!(near.len(), merged(&wall(3.0, 4), 0.1).len());
    }

    #[test]
    fn a_rival_is_refused_only_when_it_looks_as_much_like_the_frame() {
        let o = AppearanceOptions::default();
        let check = |w, r| AppearanceCheck { winner_ncc: w, rival_ncc: r, ms: 0.0 };
        assert!(check(Some(0.66), Some(0.86)).rival_looks_alike(&o), "ci seed 19 frame 0: the rival is the true place");
        assert!(check(Some(0.70), Some(0.70)).rival_looks_alike(&o), "a tie: two places");
        assert!(!check(Some(0.70), Some(0.65)).rival_looks_alike(&o));
        let wider = AppearanceOptions { min_margin: 0.1, ..o };
        assert!(check(Some(0.70), Some(0.65)).rival_looks_alike(&wider), "within a wider margin: two places");
        assert!(!check(Some(0.86), Some(0.66)).rival_looks_alike(&o));
        assert!(!check(None, Some(0.9)).rival_looks_alike(&o), "no winner render: nothing to weigh");
        assert!(!check(Some(0.2), None).rival_looks_alike(&o));
    }
}
