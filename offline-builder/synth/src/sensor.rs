//! What a real camera and a stereo depth sensor make of the clean render.
//!
//! Colour: auto exposure that drifts and sometimes jumps, partial metering of the scene,
//! analogue gain, vignetting, shot and read noise, sRGB encoding, 8-bit quantisation.
//! Depth: stereo-like error (sigma = k z^2, partly spatially correlated), holes where the
//! image has too little texture to match, invalid bands along depth discontinuities,
//! nothing outside [min, max] range.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::config::{DepthNoiseConfig, PhotometricConfig};
use crate::math::{linear_to_srgb, luma, smoothstep};
use crate::noise::value_noise;
use crate::render::Render;

/// Per-frame camera settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exposure {
    /// Multiplier on scene radiance.
    pub exposure: f32,
    pub gain: f32,
}

/// The auto-exposure controller of one run: a bounded random walk with occasional jumps,
/// plus partial compensation of the scene brightness.
pub struct AutoExposure {
    rng: ChaCha8Rng,
    ev: f64,
    gain_walk: f64,
}

/// Linear mean luminance the metering aims for.
const TARGET_MEAN: f64 = 0.18;

impl AutoExposure {
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        AutoExposure { rng, ev: 0.0, gain_walk: 0.5 }
    }

    /// Settings for the next frame given the clean render's mean luminance.
    pub fn next(&mut self, cfg: &PhotometricConfig, scene_mean: f64) -> Exposure {
        self.ev += normal(&mut self.rng) * cfg.exposure_step_ev;
        if self.rng.random_bool(cfg.exposure_jump_prob.clamp(0.0, 1.0)) {
            self.ev += if self.rng.random_bool(0.5) { cfg.exposure_jump_ev } else { -cfg.exposure_jump_ev };
        }
        self.ev = self.ev.clamp(-cfg.exposure_max_ev, cfg.exposure_max_ev);
        self.gain_walk = (self.gain_walk + 0.05 * normal(&mut self.rng)).clamp(0.0, 1.0);
        let metering = 0.6 * (TARGET_MEAN / scene_mean.max(1e-3)).log2().clamp(-2.0, 2.0);
        let exposure = 2f64.powf(self.ev + metering);
        let gain = cfg.gain[0] + (cfg.gain[1] - cfg.gain[0]) * self.gain_walk;
        Exposure { exposure: exposure as f32, gain: gain as f32 }
    }
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    // Box-Muller; one of the pair is enough here.
    let u1: f64 = rng.random::<f64>().max(1e-12);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn row_rng(seed: u64, row: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(row as u64);
    rng
}

/// Mean linear luminance of a render.
pub fn mean_luma(r: &Render) -> f64 {
    r.radiance.iter().map(|c| luma(*c) as f64).sum::<f64>() / r.radiance.len().max(1) as f64
}

/// The 8-bit sRGB image the camera delivers. Noise is drawn per row from `seed`, so the
/// result does not depend on the thread count.
pub fn develop(r: &Render, e: Exposure, cfg: &PhotometricConfig, seed: u64) -> Vec<u8> {
    let (w, h) = (r.width, r.height);
    let (cx, cy) = ((w as f32 - 1.0) * 0.5, (h as f32 - 1.0) * 0.5);
    let r_corner2 = cx * cx + cy * cy;
    let vig = cfg.vignetting as f32;
    let gain_noise = e.gain / cfg.gain[0] as f32;
    let (read, shot) = (cfg.read_noise as f32, cfg.shot_noise as f32);
    // The gain raises the signal as well as the noise: exposure and gain share the
    // brightness so that a high-gain frame is a noisier, not a brighter, frame.
    let mut out = vec![0u8; w * h * 3];
    out.par_chunks_mut(w * 3).enumerate().for_each(|(py, row)| {
        let mut rng = row_rng(seed, py);
        for px in 0..w {
            let (dx, dy) = (px as f32 - cx, py as f32 - cy);
            let rr = (dx * dx + dy * dy) / r_corner2;
            let v = 1.0 - vig * rr * (0.7 + 0.3 * rr);
            let c = r.radiance[py * w + px];
            for ch in 0..3 {
                let s = (c[ch] * e.exposure * v).max(0.0);
                let sigma = gain_noise * (read * read + shot * s.min(1.0)).sqrt();
                let n = normal(&mut rng) as f32 * sigma;
                let q = (linear_to_srgb(s + n) * 255.0 + rng.random::<f32>() - 0.5).round();
                row[px * 3 + ch] = q.clamp(0.0, 255.0) as u8;
            }
        }
    });
    out
}

/// What the depth sensor reports: metres, 0 where invalid.
pub fn depth_sensor(r: &Render, cfg: &DepthNoiseConfig, seed: u64) -> Vec<f32> {
    let (w, h) = (r.width, r.height);
    // Texture measure for stereo matching: relative luminance gradient, box-averaged.
    let lum: Vec<f32> = r.radiance.iter().map(|c| luma(*c).max(0.0)).collect();
    let mut grad = vec![0.0f64; w * h];
    for y in 0..h {
        for x in 0..w {
            let at = |xx: usize, yy: usize| lum[yy * w + xx];
            let (x0, x1) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let (y0, y1) = (y.saturating_sub(1), (y + 1).min(h - 1));
            let l = at(x, y) + 0.02;
            let g = ((at(x1, y) - at(x0, y)).abs() + (at(x, y1) - at(x, y0)).abs()) / l;
            grad[y * w + x] = g as f64;
        }
    }
    let texture = box_mean(&grad, w, h, 4);
    let edges = discontinuities(&r.depth, w, h, cfg.edge_jump as f32, cfg.edge_hole_px as usize);
    let frame_seed = (seed & 0xffff_ffff) as u32;
    let mut out = vec![0.0f32; w * h];
    let k = cfg.sigma_at_1m as f32;
    let thr = cfg.low_texture_threshold as f32;
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let mut rng = row_rng(seed ^ 0xdead_beef, y);
        #[allow(clippy::needless_range_loop)] // x also indexes the depth image
        for x in 0..w {
            let i = y * w + x;
            let z = r.depth[i];
            let n_pix = normal(&mut rng) as f32;
            if !(z > cfg.min_range_m as f32 && z < cfg.max_range_m as f32) {
                continue;
            }
            // Holes in low texture, blobby through a slowly varying threshold.
            let blob = value_noise(x as f32 / 12.0, y as f32 / 12.0, frame_seed);
            let t = texture[i] as f32;
            if t < thr * (1.0 + 0.6 * blob) {
                continue;
            }
            // Invalid band along depth discontinuities (where inverse depth, linear in the
            // image on any plane, bends sharply).
            if edges[i] {
                continue;
            }
            // Sparse speckle dropouts, more at long range.
            if rng.random::<f32>() < 0.003 + 0.03 * smoothstep(0.5, 1.0, z / cfg.max_range_m as f32) {
                continue;
            }
            let n_low = value_noise(x as f32 / 6.0, y as f32 / 6.0, frame_seed ^ 0x1234);
            let sigma = k * z * z;
            row[x] = (z + sigma * (0.8 * n_pix + 0.9 * n_low)).max(0.0);
        }
    });
    out
}

/// Pixels within `band` of a depth discontinuity: the second difference of inverse depth
/// (zero on planes) exceeds `jump` times the inverse depth, in x or y.
fn discontinuities(depth: &[f32], w: usize, h: usize, jump: f32, band: usize) -> Vec<bool> {
    let inv = |i: usize| if depth[i] > 0.0 { 1.0 / depth[i] } else { 0.0 };
    let mut raw = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let d = inv(i);
            let mut e = false;
            if x > 0 && x + 1 < w {
                e |= (inv(i - 1) + inv(i + 1) - 2.0 * d).abs() > jump * d;
            }
            if y > 0 && y + 1 < h {
                e |= (inv(i - w) + inv(i + w) - 2.0 * d).abs() > jump * d;
            }
            raw[i] = e;
        }
    }
    let mut out = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            if raw[y * w + x] {
                for yy in y.saturating_sub(band)..=(y + band).min(h - 1) {
                    for xx in x.saturating_sub(band)..=(x + band).min(w - 1) {
                        out[yy * w + xx] = true;
                    }
                }
            }
        }
    }
    out
}

/// Mean over a (2r+1)^2 window, clamped at the borders (summed-area table).
fn box_mean(v: &[f64], w: usize, h: usize, r: usize) -> Vec<f64> {
    let mut sat = vec![0.0f64; (w + 1) * (h + 1)];
    for y in 0..h {
        let mut row = 0.0;
        for x in 0..w {
            row += v[y * w + x];
            sat[(y + 1) * (w + 1) + x + 1] = sat[y * (w + 1) + x + 1] + row;
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
        for x in 0..w {
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let s = sat[y1 * (w + 1) + x1] - sat[y0 * (w + 1) + x1] - sat[y1 * (w + 1) + x0] + sat[y0 * (w + 1) + x0];
            out[y * w + x] = s / ((y1 - y0) * (x1 - x0)) as f64;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Preset, SynthConfig};

    fn flat_render(w: usize, h: usize, z: f32, textured: bool) -> Render {
        let radiance = (0..w * h)
            .map(|i| {
                let v = if textured { 0.1 + 0.3 * ((i * 7919 % 13) as f32 / 13.0) } else { 0.2 };
                [v; 3]
            })
            .collect();
        Render { width: w, height: h, radiance, depth: vec![z; w * h], ids: vec![0; w * h] }
    }

    #[test]
    fn depth_error_grows_with_the_square_of_distance() {
        let cfg = SynthConfig::preset(Preset::Ci).depth;
        let spread = |z: f32| {
            let d = depth_sensor(&flat_render(200, 100, z, true), &cfg, 3);
            let valid: Vec<f64> = d.iter().filter(|v| **v > 0.0).map(|v| (*v - z) as f64).collect();
            assert!(valid.len() > 10_000);
            (valid.iter().map(|e| e * e).sum::<f64>() / valid.len() as f64).sqrt()
        };
        let (s2, s6) = (spread(2.0), spread(6.0));
        let ratio = s6 / s2;
        assert!((ratio - 9.0).abs() < 2.0, "rms 2 m {s2}, 6 m {s6}, ratio {ratio}");
        assert!((s2 / (cfg.sigma_at_1m * 4.0) - 1.0).abs() < 0.5, "{s2}");
    }

    #[test]
    fn low_texture_and_out_of_range_give_holes() {
        let cfg = SynthConfig::preset(Preset::Ci).depth;
        let flat = depth_sensor(&flat_render(100, 80, 3.0, false), &cfg, 1);
        assert!(flat.iter().all(|v| *v == 0.0), "untextured surface must not give stereo depth");
        let far = depth_sensor(&flat_render(100, 80, cfg.max_range_m as f32 + 1.0, true), &cfg, 1);
        assert!(far.iter().all(|v| *v == 0.0));
        let near = depth_sensor(&flat_render(100, 80, 3.0, true), &cfg, 1);
        assert!(near.iter().filter(|v| **v > 0.0).count() > 7000);
    }

    #[test]
    fn depth_steps_are_invalid_but_slanted_planes_are_not() {
        let cfg = SynthConfig::preset(Preset::Ci).depth;
        let (w, h) = (100usize, 60usize);
        let mut r = flat_render(w, h, 2.0, true);
        // A plane slanted in x: inverse depth linear in the column.
        for y in 0..h {
            for x in 0..w {
                r.depth[y * w + x] = 1.0 / (0.5 - 0.003 * x as f32);
                if x >= 50 && y < 30 {
                    r.depth[y * w + x] = 1.0; // a near box in one quadrant
                }
            }
        }
        let d = depth_sensor(&r, &cfg, 2);
        let valid = |x: usize, y: usize| d[y * w + x] > 0.0;
        assert!(!valid(50, 10) && !valid(49, 10), "step edge must be invalid");
        let slanted_valid = (0..45).filter(|&x| valid(x, 45)).count();
        assert!(slanted_valid > 40, "slanted plane lost {} pixels", 45 - slanted_valid);
    }

    #[test]
    fn develop_applies_vignetting_and_is_seeded() {
        let cfg = SynthConfig::preset(Preset::Ci).photometric;
        let r = flat_render(120, 90, 2.0, false);
        let e = Exposure { exposure: 1.0, gain: 1.0 };
        let a = develop(&r, e, &cfg, 9);
        assert_eq!(a, develop(&r, e, &cfg, 9));
        assert_ne!(a, develop(&r, e, &cfg, 10));
        let px = |x: usize, y: usize| a[(y * 120 + x) * 3] as f32;
        let centre: f32 = (40..80).map(|x| px(x, 45)).sum::<f32>() / 40.0;
        let corner: f32 = (0..10).map(|x| px(x, 0)).sum::<f32>() / 10.0;
        assert!(corner < centre * 0.9, "corner {corner} centre {centre}");
    }
}
