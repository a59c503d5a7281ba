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
//! wide): the untrained Gaussians are blurry anyway, and the cost is then the projection of
//! the Gaussians, about 20-30 ms per render for 0.4 M Gaussians on two cores.

use plumb_gaussians::Gaussians;
use plumb_geometry::options::{OptionError, count, in_range};
use plumb_geometry::{Camera, Pose};
use plumb_render::{RenderCamera, RenderOptions, RenderOutput, render_cpu};
use serde::{Deserialize, Serialize};

use plumb_features::RgbImage;

/// `[hgvl.acceptance.appearance]`: when the check runs and what it takes to refuse.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AppearanceOptions {
    /// false: no renders; the rival test alone judges look-alike places.
    pub enabled: bool,
    /// Width of the renders and of the frame they are compared with, pixels.
    pub width: usize,
    /// A rival with fewer inliers is not rendered (the rival test reports rivals from 10 up).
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
}

impl Default for AppearanceOptions {
    fn default() -> Self {
        Self { enabled: true, width: 160, min_rival_inliers: 20, min_alpha: 0.5, min_covered: 0.3, min_margin: 0.0 }
    }
}

impl AppearanceOptions {
    /// Keys relative to `[hgvl.acceptance.appearance]`.
    pub fn validate(&self) -> Result<(), OptionError> {
        count("width", self.width, 16, 4096)?;
        count("min_rival_inliers", self.min_rival_inliers, 0, crate::options::MAX_COUNT)?;
        in_range("min_alpha", self.min_alpha as f64, 0.0, 1.0)?;
        in_range("min_covered", self.min_covered, 0.0, 1.0)?;
        in_range("min_margin", self.min_margin, -2.0, 2.0)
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
    pub fn resemblance(&self, gaussians: &Gaussians, pose: &Pose, o: &AppearanceOptions) -> Option<f64> {
        let cam = RenderCamera::from_camera(&self.camera, pose).ok()?;
        let render = render_cpu(gaussians, &cam, &RenderOptions::default());
        masked_correlation(&self.rgb, &render, o.min_alpha, o.min_covered)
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
