//! ALIKED's differentiable keypoint detection (DKD), inference side, in Rust: non-maximum
//! suppression on the score map, selection by threshold or top-k, and the sub-pixel
//! soft-argmax refinement. Arithmetic follows the reference in f32 step by step (including
//! its round trip through [-1, 1] coordinates) so results agree to float rounding.

/// Detection settings (the reference's defaults).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DkdOptions {
    /// NMS window radius; the window is (2r+1)^2 and the border of width r is ignored.
    pub radius: usize,
    /// Keep NMS peaks with score > threshold (threshold mode, when `top_k` is None).
    pub threshold: f32,
    /// Keep the k best NMS peaks instead of thresholding.
    pub top_k: Option<usize>,
    /// In threshold mode, keep at most this many (the best by score).
    pub max_keypoints: usize,
    /// Refine peaks with the soft-argmax over their window.
    pub subpixel: bool,
}

impl Default for DkdOptions {
    fn default() -> Self {
        Self { radius: 2, threshold: 0.2, top_k: None, max_keypoints: 20_000, subpixel: true }
    }
}

/// Soft-argmax temperature of the reference.
const TEMPERATURE: f32 = 0.1;

/// Detected keypoints of one score map.
#[derive(Debug, Clone, Default)]
pub struct Detections {
    /// Keypoints in [-1, 1] map coordinates (x by (w-1), y by (h-1)), as the reference keeps them.
    pub normalized: Vec<[f32; 2]>,
    /// Score map sampled (bilinear) at each keypoint.
    pub scores: Vec<f32>,
}

/// (2r+1)-window max filter with -inf padding, separable; written as element-wise maxima
/// of shifted rows so the compiler vectorises it.
fn max_filter(x: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    // Horizontal: rows[y][i] = max(x[y][i-r ..= i+r]) (clipped at the borders).
    let mut rows = x.to_vec();
    for y in 0..h {
        let line = &x[y * w..(y + 1) * w];
        let out = &mut rows[y * w..(y + 1) * w];
        for k in 1..=r.min(w - 1) {
            for (o, v) in out[..w - k].iter_mut().zip(&line[k..]) {
                *o = o.max(*v);
            }
            for (o, v) in out[k..].iter_mut().zip(&line[..w - k]) {
                *o = o.max(*v);
            }
        }
    }
    // Vertical: the same over rows.
    let mut out = vec![f32::NEG_INFINITY; w * h];
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        let dst = &mut out[y * w..(y + 1) * w];
        for yy in a..=b {
            for (o, v) in dst.iter_mut().zip(&rows[yy * w..(yy + 1) * w]) {
                *o = o.max(*v);
            }
        }
    }
    out
}

/// The reference's `simple_nms`: maxima, then two rounds recovering maxima outside the
/// suppressed neighbourhoods. Returns the score where kept, 0 elsewhere.
pub fn simple_nms(scores: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let pooled = max_filter(scores, w, h, r);
    let mut max_mask: Vec<bool> = scores.iter().zip(&pooled).map(|(s, p)| s == p).collect();
    for _ in 0..2 {
        let mf: Vec<f32> = max_mask.iter().map(|&m| if m { 1.0 } else { 0.0 }).collect();
        let supp: Vec<bool> = max_filter(&mf, w, h, r).iter().map(|&v| v > 0.0).collect();
        let supp_scores: Vec<f32> = scores.iter().zip(&supp).map(|(&s, &m)| if m { 0.0 } else { s }).collect();
        let pooled = max_filter(&supp_scores, w, h, r);
        for i in 0..w * h {
            let new_max = supp_scores[i] == pooled[i];
            max_mask[i] = max_mask[i] || (new_max && !supp[i]);
        }
    }
    scores.iter().zip(&max_mask).map(|(&s, &m)| if m { s } else { 0.0 }).collect()
}

/// Bilinear sample at pixel coordinates with zero padding (grid_sample, align_corners).
pub(crate) fn bilinear_zero(map: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (ax, ay) = (x - x0, y - y0);
    let at =
        |xi: f32, yi: f32| -> f32 { if xi < 0.0 || yi < 0.0 || xi > (w - 1) as f32 || yi > (h - 1) as f32 { 0.0 } else { map[yi as usize * w + xi as usize] } };
    at(x0, y0) * (1.0 - ax) * (1.0 - ay) + at(x0 + 1.0, y0) * ax * (1.0 - ay) + at(x0, y0 + 1.0) * (1.0 - ax) * ay + at(x0 + 1.0, y0 + 1.0) * ax * ay
}

/// Indices of the `n` highest `scores` (ties to the lower index), in ascending index order:
/// a keypoint subset that keeps the set's own order (all of them when there are at most `n`).
pub fn strongest(scores: &[f32], n: usize) -> Vec<usize> {
    let mut index: Vec<usize> = (0..scores.len()).collect();
    if scores.len() > n {
        index.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
        index.truncate(n);
        index.sort_unstable();
    }
    index
}

/// Detects keypoints on a `w` x `h` score map (row-major).
pub fn detect(score: &[f32], w: usize, h: usize, opts: &DkdOptions) -> Detections {
    let r = opts.radius;
    if w <= 2 * r || h <= 2 * r || score.len() != w * h {
        return Detections::default();
    }
    let mut nms = simple_nms(score, w, h, r);
    for y in 0..h {
        for x in 0..w {
            if y < r || x < r || y >= h - r || x >= w - r {
                nms[y * w + x] = 0.0;
            }
        }
    }
    let indices: Vec<usize> = match opts.top_k {
        Some(k) => {
            let mut idx: Vec<usize> = (0..w * h).collect();
            let k = k.min(idx.len());
            if k == 0 {
                return Detections::default();
            }
            let cmp = |a: &usize, b: &usize| nms[*b].total_cmp(&nms[*a]).then(a.cmp(b));
            idx.select_nth_unstable_by(k - 1, cmp);
            idx.truncate(k);
            idx.sort_by(cmp);
            idx
        }
        None => {
            let mut th = opts.threshold;
            if th <= 0.0 || !nms.iter().any(|&s| s > th) {
                // No peak passes: the reference falls back to the map's mean.
                th = (score.iter().map(|&s| s as f64).sum::<f64>() / score.len() as f64) as f32;
            }
            let mut idx: Vec<usize> = (0..w * h).filter(|&i| nms[i] > th).collect();
            if idx.len() > opts.max_keypoints {
                idx.sort_by(|a, b| score[*b].total_cmp(&score[*a]).then(a.cmp(b)));
                idx.truncate(opts.max_keypoints);
            }
            idx
        }
    };

    let wh = [(w - 1) as f32, (h - 1) as f32];
    let ks = 2 * r + 1;
    let mut out = Detections { normalized: Vec::with_capacity(indices.len()), scores: Vec::with_capacity(indices.len()) };
    let mut patch = vec![0.0f32; ks * ks];
    for &i in &indices {
        let (ix, iy) = ((i % w) as f32, (i / w) as f32);
        let mut kxy = [ix, iy];
        if opts.subpixel {
            // The window (zero padded), row-major: entry a*ks+b is offset (dx = b-r, dy = a-r).
            for a in 0..ks {
                for b in 0..ks {
                    let (yy, xx) = ((i / w) as isize + a as isize - r as isize, (i % w) as isize + b as isize - r as isize);
                    patch[a * ks + b] = if yy < 0 || xx < 0 || yy >= h as isize || xx >= w as isize { 0.0 } else { score[yy as usize * w + xx as usize] };
                }
            }
            let max_v = patch.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let (mut sx, mut sy, mut s) = (0.0f32, 0.0f32, 0.0f32);
            for a in 0..ks {
                for b in 0..ks {
                    let e = ((patch[a * ks + b] - max_v) / TEMPERATURE).exp();
                    sx += e * (b as f32 - r as f32);
                    sy += e * (a as f32 - r as f32);
                    s += e;
                }
            }
            kxy = [ix + sx / s, iy + sy / s];
        }
        let n = [kxy[0] / wh[0] * 2.0 - 1.0, kxy[1] / wh[1] * 2.0 - 1.0];
        // grid_sample(align_corners=True) un-normalises as ((n + 1) / 2) * (size - 1).
        let px = (n[0] + 1.0) / 2.0 * wh[0];
        let py = (n[1] + 1.0) / 2.0 * wh[1];
        out.normalized.push(n);
        out.scores.push(bilinear_zero(score, w, h, px, py));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob_map(w: usize, h: usize, peaks: &[(f32, f32, f32)]) -> Vec<f32> {
        let mut m = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                for &(px, py, a) in peaks {
                    let d2 = (x as f32 - px).powi(2) + (y as f32 - py).powi(2);
                    m[y * w + x] = m[y * w + x].max(a * (-d2 / 2.0).exp());
                }
            }
        }
        m
    }

    #[test]
    fn finds_separated_peaks_in_raster_order_with_subpixel_offsets() {
        let map = blob_map(40, 30, &[(30.3, 5.0, 0.9), (10.0, 20.6, 0.8)]);
        let d = detect(&map, 40, 30, &DkdOptions::default());
        assert_eq!(d.normalized.len(), 2);
        let px = |n: [f32; 2]| [(n[0] + 1.0) / 2.0 * 39.0, (n[1] + 1.0) / 2.0 * 29.0];
        let (a, b) = (px(d.normalized[0]), px(d.normalized[1]));
        // raster order: the peak in row 5 comes first
        assert!((a[1] - 5.0).abs() < 0.05 && (a[0] - 30.3).abs() < 0.2, "{a:?}");
        assert!((b[1] - 20.6).abs() < 0.2 && (b[0] - 10.0).abs() < 0.05, "{b:?}");
        assert!(d.scores[0] > 0.8 && d.scores[1] > 0.7);
    }

    #[test]
    fn top_k_orders_by_score_and_border_is_ignored() {
        let map = blob_map(40, 30, &[(1.0, 1.0, 1.0), (20.0, 15.0, 0.5), (30.0, 10.0, 0.7)]);
        let d = detect(&map, 40, 30, &DkdOptions { top_k: Some(2), subpixel: false, ..Default::default() });
        assert_eq!(d.normalized.len(), 2);
        assert!(d.scores[0] > d.scores[1]);
        assert!((d.scores[0] - 0.7).abs() < 1e-5, "border peak must be suppressed");
    }

    #[test]
    fn max_filter_matches_the_naive_window_max() {
        let (w, h, r) = (13usize, 7usize, 2usize);
        let x: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 101) as f32).collect();
        let fast = max_filter(&x, w, h, r);
        for y in 0..h {
            for xi in 0..w {
                let mut m = f32::NEG_INFINITY;
                for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                    for xx in xi.saturating_sub(r)..=(xi + r).min(w - 1) {
                        m = m.max(x[yy * w + xx]);
                    }
                }
                assert_eq!(fast[y * w + xi], m, "at ({xi}, {y})");
            }
        }
    }

    #[test]
    fn nms_keeps_one_of_two_adjacent_maxima() {
        let mut map = vec![0.0f32; 100];
        map[5 * 10 + 5] = 0.9;
        map[5 * 10 + 6] = 0.8;
        map[5 * 10 + 9] = 0.0;
        let nms = simple_nms(&map, 10, 10, 2);
        assert_eq!(nms.iter().filter(|&&v| v > 0.0).count(), 1);
    }

    #[test]
    fn tiny_or_mismatched_maps_give_nothing() {
        assert!(detect(&[0.5; 9], 3, 3, &DkdOptions::default()).normalized.is_empty());
        assert!(detect(&[0.5; 10], 5, 5, &DkdOptions::default()).normalized.is_empty());
    }
}
