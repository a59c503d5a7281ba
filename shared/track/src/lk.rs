//! Pyramidal Lucas-Kanade for one point (Bouguet's coarse-to-fine scheme), with the window's
//! mean brightness taken out of the residual and the gradients (the camera's exposure drifts
//! between frames), and a forward-backward check: the point tracked back must land where it
//! started, which throws out tracks that slid along an edge or onto an occluder.

use serde::{Deserialize, Serialize};

use crate::pyramid::{Plane, Pyramid, to_level};

/// Largest window radius (the window lives on the stack).
pub const MAX_WINDOW_RADIUS: usize = 10;
const MAX_WINDOW: usize = (2 * MAX_WINDOW_RADIUS + 1) * (2 * MAX_WINDOW_RADIUS + 1);

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LkOptions {
    /// Window half-size in pixels at every level (5: an 11 x 11 window).
    pub window_radius: usize,
    /// Pyramid levels (4 at 480 px wide: a window sees about 16 px per step at the top).
    pub levels: usize,
    /// Gauss-Newton steps per level at most.
    pub iterations: usize,
    /// A step shorter than this (pixels) ends the level.
    pub epsilon_px: f64,
    /// The window's smaller structure-tensor eigenvalue per pixel must reach this (grey in [0, 1]
    /// per pixel squared); below it the window has no texture to track.
    pub min_eigenvalue: f64,
    /// The point tracked back must land within this many pixels of where it started.
    pub max_forward_backward_px: f64,
}

impl Default for LkOptions {
    fn default() -> Self {
        Self { window_radius: 5, levels: 4, iterations: 20, epsilon_px: 0.01, min_eigenvalue: 1e-5, max_forward_backward_px: 0.5 }
    }
}

impl LkOptions {
    pub fn validate(&self) -> plumb_options::Validated {
        use plumb_options::{count, in_range, positive};
        count("window_radius", self.window_radius, 1, MAX_WINDOW_RADIUS)?;
        count("levels", self.levels, 1, 8)?;
        count("iterations", self.iterations, 1, 100)?;
        positive("epsilon_px", self.epsilon_px, 1.0)?;
        in_range("min_eigenvalue", self.min_eigenvalue, 0.0, 1.0)?;
        positive("max_forward_backward_px", self.max_forward_backward_px, 100.0)
    }
}

/// Why a point was not tracked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Lost {
    #[error("the window has too little texture")]
    Textureless,
    #[error("the window left the image")]
    OutOfView,
    #[error("tracked back it does not return to its start")]
    ForwardBackward,
    #[error("the solve did not converge")]
    Diverged,
}

/// Tracks `from` (a level-0 pixel of `prev`) into `next`, starting the search at `guess`.
pub fn track_point(prev: &Pyramid, next: &Pyramid, from: [f32; 2], guess: [f32; 2], opts: &LkOptions) -> Result<[f32; 2], Lost> {
    let to = one_way(prev, next, from, guess, opts)?;
    let back = one_way(next, prev, to, from, opts)?;
    let fb = ((back[0] - from[0]).powi(2) + (back[1] - from[1]).powi(2)).sqrt();
    if fb as f64 > opts.max_forward_backward_px {
        return Err(Lost::ForwardBackward);
    }
    Ok(to)
}

fn one_way(prev: &Pyramid, next: &Pyramid, from: [f32; 2], guess: [f32; 2], opts: &LkOptions) -> Result<[f32; 2], Lost> {
    let levels = prev.levels().len().min(next.levels().len()).min(opts.levels.max(1));
    // The displacement in level-0 pixels, refined from the top level down.
    let mut d = [guess[0] - from[0], guess[1] - from[1]];
    for level in (0..levels).rev() {
        let s = (1u32 << level) as f32;
        let p = [to_level(from[0], level), to_level(from[1], level)];
        let g = [d[0] / s, d[1] / s];
        let g = refine_level(&prev.levels()[level], &next.levels()[level], p, g, opts, level == 0)?;
        d = [g[0] * s, g[1] * s];
    }
    let to = [from[0] + d[0], from[1] + d[1]];
    let base = &next.levels()[0];
    if !base.holds_window(to[0], to[1], 0) {
        return Err(Lost::OutOfView);
    }
    Ok(to)
}

/// Gauss-Newton on one level: the displacement `g` of the window around `p` in `prev` that
/// best matches `next`, brightness offset removed. Coarse levels pass on whatever they reach;
/// only the finest level must hold its window and have texture.
fn refine_level(prev: &Plane, next: &Plane, p: [f32; 2], mut g: [f32; 2], opts: &LkOptions, finest: bool) -> Result<[f32; 2], Lost> {
    let r = opts.window_radius.min(MAX_WINDOW_RADIUS) as i32;
    if !prev.holds_window(p[0], p[1], r as usize) {
        return if finest { Err(Lost::OutOfView) } else { Ok(g) };
    }
    let mut tmpl = [0f32; MAX_WINDOW];
    let mut gx = [0f32; MAX_WINDOW];
    let mut gy = [0f32; MAX_WINDOW];
    let mut n = 0;
    for dy in -r..=r {
        for dx in -r..=r {
            let (x, y) = (p[0] + dx as f32, p[1] + dy as f32);
            tmpl[n] = prev.sample(x, y);
            gx[n] = 0.5 * (prev.sample(x + 1.0, y) - prev.sample(x - 1.0, y));
            gy[n] = 0.5 * (prev.sample(x, y + 1.0) - prev.sample(x, y - 1.0));
            n += 1;
        }
    }
    let inv_n = 1.0 / n as f32;
    let mean = |v: &[f32]| v.iter().sum::<f32>() * inv_n;
    let (mt, mgx, mgy) = (mean(&tmpl[..n]), mean(&gx[..n]), mean(&gy[..n]));
    let (mut a, mut b, mut c) = (0f64, 0f64, 0f64);
    for i in 0..n {
        tmpl[i] -= mt;
        gx[i] -= mgx;
        gy[i] -= mgy;
        a += (gx[i] * gx[i]) as f64;
        b += (gx[i] * gy[i]) as f64;
        c += (gy[i] * gy[i]) as f64;
    }
    // Smaller eigenvalue of [[a, b], [b, c]], per pixel.
    let min_eig = 0.5 * (a + c - ((a - c).powi(2) + 4.0 * b * b).sqrt()) / n as f64;
    if min_eig < opts.min_eigenvalue || min_eig <= 0.0 {
        return if finest { Err(Lost::Textureless) } else { Ok(g) };
    }
    let det = a * c - b * b;
    let mut warped = [0f32; MAX_WINDOW];
    for _ in 0..opts.iterations {
        let q = [p[0] + g[0], p[1] + g[1]];
        if !next.holds_window(q[0], q[1], r as usize) {
            return if finest { Err(Lost::OutOfView) } else { Ok(g) };
        }
        let mut k = 0;
        for dy in -r..=r {
            for dx in -r..=r {
                warped[k] = next.sample(q[0] + dx as f32, q[1] + dy as f32);
                k += 1;
            }
        }
        let mw = mean(&warped[..n]);
        let (mut ex, mut ey) = (0f64, 0f64);
        for i in 0..n {
            let e = tmpl[i] - (warped[i] - mw);
            ex += (e * gx[i]) as f64;
            ey += (e * gy[i]) as f64;
        }
        let step = [(c * ex - b * ey) / det, (a * ey - b * ex) / det];
        if !step[0].is_finite() || !step[1].is_finite() {
            return Err(Lost::Diverged);
        }
        g = [g[0] + step[0] as f32, g[1] + step[1] as f32];
        if step[0].hypot(step[1]) < opts.epsilon_px {
            break;
        }
    }
    Ok(g)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth, textured test image: sums of sines, shifted by (sx, sy) pixels.
    fn textured(w: usize, h: usize, sx: f32, sy: f32, gain: f32, bias: f32) -> Vec<u8> {
        (0..w * h)
            .flat_map(|i| {
                let (x, y) = ((i % w) as f32 - sx, (i / w) as f32 - sy);
                let v = 0.5 + 0.2 * (x * 0.21).sin() * (y * 0.17).cos() + 0.15 * ((x + 2.0 * y) * 0.07).sin() + 0.1 * ((x - y) * 0.31).cos();
                let v = ((v * gain + bias) * 255.0).clamp(0.0, 255.0) as u8;
                [v, v, v]
            })
            .collect()
    }

    fn pyramid(rgb: &[u8], w: usize, h: usize) -> Pyramid {
        let mut p = Pyramid::default();
        p.build_from_rgb(rgb, w, h, 4);
        p
    }

    #[test]
    fn a_shift_of_many_pixels_is_recovered_to_a_tenth_of_a_pixel() {
        let (w, h) = (320, 200);
        let prev = pyramid(&textured(w, h, 0.0, 0.0, 1.0, 0.0), w, h);
        // 13.4 px right and 6.7 px down, found from a guess at the start (no prediction).
        let next = pyramid(&textured(w, h, 13.4, 6.7, 1.0, 0.0), w, h);
        for from in [[100.0, 80.0], [160.5, 100.25], [220.0, 120.0]] {
            let to = track_point(&prev, &next, from, from, &LkOptions::default()).unwrap();
            assert!((to[0] - from[0] - 13.4).abs() < 0.1 && (to[1] - from[1] - 6.7).abs() < 0.1, "{from:?} -> {to:?}");
        }
    }

    #[test]
    fn a_brightness_offset_between_frames_does_not_move_the_track() {
        let (w, h) = (320, 200);
        let prev = pyramid(&textured(w, h, 0.0, 0.0, 1.0, 0.0), w, h);
        let next = pyramid(&textured(w, h, 2.0, -3.0, 1.0, 0.08), w, h);
        let to = track_point(&prev, &next, [150.0, 100.0], [150.0, 100.0], &LkOptions::default()).unwrap();
        assert!((to[0] - 152.0).abs() < 0.1 && (to[1] - 97.0).abs() < 0.1, "{to:?}");
    }

    #[test]
    fn a_blank_window_an_exit_and_a_changed_scene_are_lost_not_guessed() {
        let (w, h) = (320, 200);
        let flat = vec![128u8; w * h * 3];
        let tex = textured(w, h, 0.0, 0.0, 1.0, 0.0);
        let opts = LkOptions::default();
        let (p_flat, p_tex) = (pyramid(&flat, w, h), pyramid(&tex, w, h));
        assert_eq!(track_point(&p_flat, &p_flat, [100.0, 100.0], [100.0, 100.0], &opts), Err(Lost::Textureless));
        // Near the border the window does not fit.
        assert_eq!(track_point(&p_tex, &p_tex, [2.0, 100.0], [2.0, 100.0], &opts), Err(Lost::OutOfView));
        // A different texture: whatever the forward solve finds, the way back does not agree.
        let other: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                let v = ((i * 2654435761usize) >> 13) as u8;
                [v, v, v]
            })
            .collect();
        let p_other = pyramid(&other, w, h);
        let lost = (0..20).filter(|k| track_point(&p_tex, &p_other, [60.0 + 10.0 * *k as f32, 90.0], [60.0 + 10.0 * *k as f32, 90.0], &opts).is_err()).count();
        assert!(lost >= 18, "only {lost} of 20 points on a changed scene were lost");
    }

    #[test]
    fn options_out_of_range_are_refused_by_name() {
        let e = LkOptions { window_radius: 11, ..Default::default() }.validate().unwrap_err();
        assert_eq!(e.key, "window_radius");
        assert!(LkOptions::default().validate().is_ok());
    }
}
