//! Render outputs and the measures on them.

use plumb_gaussians::ViewCheck;

/// Colour, expected depth and alpha of one view, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOutput {
    pub width: u32,
    pub height: u32,
    /// Linear RGB composited over black, not clamped.
    pub color: Vec<[f32; 3]>,
    /// Expected view depth (z, metres) of the visible Gaussians, normalised by alpha; 0 where
    /// alpha is 0.
    pub depth: Vec<f32>,
    /// Accumulated opacity, 1 - transmittance.
    pub alpha: Vec<f32>,
}

impl RenderOutput {
    pub fn new(width: u32, height: u32) -> Self {
        let n = (width * height) as usize;
        Self { width, height, color: vec![[0.0; 3]; n], depth: vec![0.0; n], alpha: vec![0.0; n] }
    }

    /// Colour as RGB8 (clamped to [0, 1]).
    pub fn color_rgb8(&self) -> Vec<u8> {
        self.color.iter().flat_map(|c| c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)).collect()
    }

    /// Depth as uint16 millimetres, 0 where alpha is below `min_alpha` or depth is out of range.
    pub fn depth_mm(&self, min_alpha: f32) -> Vec<u16> {
        self.depth
            .iter()
            .zip(&self.alpha)
            .map(|(&d, &a)| if a >= min_alpha && d > 0.0 && d * 1000.0 < 65535.0 { (d * 1000.0).round() as u16 } else { 0 })
            .collect()
    }
}

/// PSNR in dB of `a` against `b` over RGB clamped to [0, 1] (peak 1); infinite when equal.
pub fn psnr(a: &RenderOutput, b: &RenderOutput) -> f64 {
    psnr_colours(&a.color, &b.color)
}

/// [`psnr`] of two lists of RGB pixels, pair by pair (e.g. a part of an image).
pub fn psnr_colours(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let mut se = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        for c in 0..3 {
            let d = x[c].clamp(0.0, 1.0) as f64 - y[c].clamp(0.0, 1.0) as f64;
            se += d * d;
        }
    }
    let mse = se / (a.len() * 3).max(1) as f64;
    if mse == 0.0 { f64::INFINITY } else { -10.0 * mse.log10() }
}

/// The numbers novel-view rejection needs: alpha coverage and the 5th-percentile depth of the
/// covered pixels.
pub fn view_check(out: &RenderOutput) -> ViewCheck {
    let mut d: Vec<f32> = out.depth.iter().zip(&out.alpha).filter(|(_, a)| **a > 0.5).map(|(d, _)| *d).collect();
    let coverage = d.len() as f32 / out.alpha.len().max(1) as f32;
    if d.is_empty() {
        return ViewCheck { near_depth: f32::INFINITY, alpha_coverage: 0.0 };
    }
    let k = d.len() / 20;
    let (_, near, _) = d.select_nth_unstable_by(k, f32::total_cmp);
    ViewCheck { near_depth: *near, alpha_coverage: coverage }
}
