//! Band-limited procedural noise and patterns.
//!
//! Every pattern takes the pixel footprint `w` (metres covered by one pixel on the surface)
//! and removes detail finer than the pixel grid can hold: noise octaves fade out before
//! they reach Nyquist, stripes are box-filtered analytically. That is the texture half of
//! antialiasing; geometric edges are handled by adaptive supersampling in the caster.

/// `floor` for the coordinate range of a hall, without the libm call `f32::floor` becomes
/// on baseline x86-64 (it showed up at 5% of the render time).
#[inline]
pub fn ffloor(x: f32) -> f32 {
    if x.abs() >= 8_388_608.0 || x.is_nan() {
        return x.floor(); // already integral, or not a number
    }
    let t = x as i32 as f32;
    if t > x { t - 1.0 } else { t }
}

/// A 32-bit integer hash of a lattice point and a seed (avalanching mix).
#[inline]
pub fn hash2(x: i32, y: i32, seed: u32) -> u32 {
    let mut h = (x as u32).wrapping_mul(0x8da6_b343) ^ (y as u32).wrapping_mul(0xd816_3841) ^ seed.wrapping_mul(0xcb1a_b31f).wrapping_add(0x9e37_79b9);
    h ^= h >> 16;
    h = h.wrapping_mul(0x7feb_352d);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846c_a68b);
    h ^= h >> 16;
    h
}

/// Uniform in [0, 1).
#[inline]
pub fn hash_unit(x: i32, y: i32, seed: u32) -> f32 {
    (hash2(x, y, seed) >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// 2D value noise in [-1, 1] with quintic interpolation; unit lattice.
pub fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let (xf, yf) = (ffloor(x), ffloor(y));
    let (ix, iy) = (xf as i32, yf as i32);
    let (fx, fy) = (x - xf, y - yf);
    let q = |t: f32| t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
    let (sx, sy) = (q(fx), q(fy));
    let v00 = hash_unit(ix, iy, seed);
    let v10 = hash_unit(ix + 1, iy, seed);
    let v01 = hash_unit(ix, iy + 1, seed);
    let v11 = hash_unit(ix + 1, iy + 1, seed);
    let a = v00 + (v10 - v00) * sx;
    let b = v01 + (v11 - v01) * sx;
    (a + (b - a) * sy) * 2.0 - 1.0
}

/// Weight of a detail of spatial frequency `freq` (cycles per metre) at footprint `w`:
/// 1 well below Nyquist, fading to 0 at it.
#[inline]
pub fn band_weight(freq: f32, w: f32) -> f32 {
    let nyq = freq * w;
    ((0.5 - nyq) * 4.0).clamp(0.0, 1.0)
}

/// Fractal sum of value-noise octaves from `base_freq` up, each octave `lacunarity` times
/// finer and `gain` times weaker; octaves above the pixel's Nyquist limit are faded out.
/// Roughly in [-1, 1].
pub fn fbm(x: f32, y: f32, seed: u32, base_freq: f32, octaves: u32, gain: f32, w: f32) -> f32 {
    let mut sum = 0.0;
    let mut norm = 0.0;
    let mut freq = base_freq;
    let mut amp = 1.0;
    for o in 0..octaves {
        let bw = band_weight(freq, w);
        norm += amp;
        if bw <= 0.0 {
            break;
        }
        sum += amp * bw * value_noise(x * freq + o as f32 * 17.3, y * freq - o as f32 * 9.1, seed.wrapping_add(o * 101));
        freq *= 2.0;
        amp *= gain;
    }
    if norm > 0.0 { sum / norm * 1.6 } else { 0.0 }
}

/// Integral over [0, x] of the periodic pulse that is 1 on [0, duty) of each unit period.
#[inline]
fn pulse_integral(x: f32, duty: f32) -> f32 {
    let fl = ffloor(x);
    fl * duty + (x - fl).min(duty)
}

/// Coverage in [0, 1] of a periodic stripe (on for the first `duty` fraction of each
/// `period`), box-filtered over the footprint `w`. Exact for any footprint.
pub fn stripes(x: f32, period: f32, duty: f32, w: f32) -> f32 {
    let xs = x / period;
    let ws = (w / period).max(1e-4);
    ((pulse_integral(xs + 0.5 * ws, duty) - pulse_integral(xs - 0.5 * ws, duty)) / ws).clamp(0.0, 1.0)
}

/// Coverage of a single band [lo, hi], box-filtered over `w`.
pub fn band(x: f32, lo: f32, hi: f32, w: f32) -> f32 {
    let w = w.max(1e-5);
    let a = (x - 0.5 * w).max(lo);
    let b = (x + 0.5 * w).min(hi);
    ((b - a) / w).clamp(0.0, 1.0)
}

/// Coverage of the rectangle [x0, x1] x [y0, y1].
pub fn rect(x: f32, y: f32, x0: f32, x1: f32, y0: f32, y1: f32, w: f32) -> f32 {
    band(x, x0, x1, w) * band(y, y0, y1, w)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stripes_average_to_duty_when_footprint_is_large() {
        for x in [0.0, 0.37, 5.2] {
            assert!((stripes(x, 0.1, 0.3, 10.0) - 0.3).abs() < 0.01);
        }
        // Sharp when the footprint is small.
        assert!(stripes(0.01, 0.1, 0.3, 1e-4) > 0.99);
        assert!(stripes(0.05, 0.1, 0.3, 1e-4) < 0.01);
    }

    #[test]
    fn noise_is_deterministic_bounded_and_seed_dependent() {
        let a = value_noise(3.3, -1.7, 7);
        assert_eq!(a, value_noise(3.3, -1.7, 7));
        assert_ne!(a, value_noise(3.3, -1.7, 8));
        for i in 0..1000 {
            let v = fbm(i as f32 * 0.137, i as f32 * -0.071, 3, 1.0, 6, 0.5, 0.0);
            assert!(v.abs() <= 1.7, "{v}");
        }
    }

    #[test]
    fn fast_floor_matches_floor() {
        for x in [-3.5f32, -3.0, -0.2, 0.0, 0.7, 2.0, 1e7, -1e7, 123456.78, -0.0] {
            assert_eq!(ffloor(x), x.floor(), "{x}");
        }
    }

    #[test]
    fn fbm_fades_to_zero_for_huge_footprints() {
        assert_eq!(fbm(1.3, 2.4, 1, 4.0, 5, 0.5, 1.0), 0.0);
    }
}
