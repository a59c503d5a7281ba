//! Latency and sample statistics: one nearest-rank percentile definition for every report,
//! bench and table in plumb.
//!
//! **Nearest rank**: the q-th percentile of n sorted samples is the smallest sample x such that
//! at least q % of the samples are <= x, i.e. the sample of rank ceil(q/100 · n) (1-based,
//! at least 1). It is always a value that really occurred (a reported p99 latency is one some
//! frame had), and p100 is the maximum. No interpolation.

use serde::{Deserialize, Serialize};

/// The nearest-rank `q`-th percentile (`q` in percent, 0..=100) of `sorted` (ascending, no NaN).
/// 0 for an empty slice; `q` outside 0..=100 is clamped.
///
/// ```
/// use plumb_geometry::stats::percentile;
/// let v = [1.0, 2.0, 3.0, 4.0];
/// assert_eq!(percentile(&v, 50.0), 2.0); // 2 of 4 samples (50 %) are <= 2
/// assert_eq!(percentile(&v, 51.0), 3.0);
/// assert_eq!(percentile(&v, 100.0), 4.0);
/// ```
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let n = sorted.len();
    let q = if q.is_nan() { 100.0 } else { q.clamp(0.0, 100.0) };
    // The rank in exact arithmetic where it matters: q / 100 * n computed as q * n / 100 keeps
    // 95 % of 20 at 19, not 19.000000000000004 (which would round up to 20).
    let rank = (q * n as f64 / 100.0).ceil() as usize;
    sorted[rank.clamp(1, n) - 1]
}

/// p50 / p90 / p95 / p99 / max / mean of a set of latencies (milliseconds by convention), nearest-rank
/// percentiles as [`percentile`]. The report key set `latency_ms {p50, p90, p95, p99, max, mean}`
/// (plus `count`) of replay, fix and the benches.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LatencySummary {
    pub p50: f64,
    /// Added for the live-service benchmark (capture-to-publish p50/p90/p99/max).
    #[serde(default)]
    pub p90: f64,
    pub p95: f64,
    pub p99: f64,
    pub max: f64,
    pub mean: f64,
    /// Samples summarised (non-finite ones are left out).
    pub count: usize,
}

impl LatencySummary {
    /// Summary of `samples` in any order; NaN and infinite samples are left out. All zero when
    /// nothing is left.
    pub fn from_samples(samples: &[f64]) -> Self {
        let mut v: Vec<f64> = samples.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f64::total_cmp);
        Self::from_sorted(&v)
    }

    /// Summary of samples already sorted ascending and finite.
    pub fn from_sorted(sorted: &[f64]) -> Self {
        if sorted.is_empty() {
            return Self::default();
        }
        Self {
            p50: percentile(sorted, 50.0),
            p90: percentile(sorted, 90.0),
            p95: percentile(sorted, 95.0),
            p99: percentile(sorted, 99.0),
            max: sorted[sorted.len() - 1],
            mean: sorted.iter().sum::<f64>() / sorted.len() as f64,
            count: sorted.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_is_the_smallest_sample_with_q_percent_at_or_below_it() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 50.0), 50.0);
        assert_eq!(percentile(&v, 95.0), 95.0);
        assert_eq!(percentile(&v, 99.0), 99.0);
        assert_eq!(percentile(&v, 99.5), 100.0);
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert_eq!(percentile(&v, 100.0), 100.0);
        // The definition itself, for every q and several sizes.
        for n in [1usize, 2, 3, 7, 20, 101] {
            let v: Vec<f64> = (0..n).map(|i| (i * i) as f64).collect();
            for q10 in 0..=1000 {
                let q = q10 as f64 / 10.0;
                let p = percentile(&v, q);
                let at_or_below = v.iter().filter(|&&x| x <= p).count() as f64;
                assert!(at_or_below * 100.0 >= q * n as f64, "n {n} q {q}: {p}");
                // ... and no smaller sample qualifies.
                if let Some(&smaller) = v.iter().rev().find(|&&x| x < p) {
                    let below = v.iter().filter(|&&x| x <= smaller).count() as f64;
                    assert!(below * 100.0 < q * n as f64, "n {n} q {q}: {smaller} also qualifies");
                }
            }
        }
    }

    #[test]
    fn percentiles_of_twenty_samples_are_real_samples() {
        // 95 % of 20 is exactly rank 19; floating-point rounding must not push it to 20.
        let v: Vec<f64> = (1..=20).map(f64::from).collect();
        assert_eq!(percentile(&v, 95.0), 19.0);
        assert_eq!(percentile(&v, 99.0), 20.0);
        assert_eq!(percentile(&v, 5.0), 1.0);
        assert_eq!(percentile(&[], 50.0), 0.0);
        assert_eq!(percentile(&[3.0], 1.0), 3.0);
        assert_eq!(percentile(&v, 250.0), 20.0);
        assert_eq!(percentile(&v, -3.0), 1.0);
    }

    #[test]
    fn summary_leaves_out_non_finite_samples_and_counts() {
        let s = LatencySummary::from_samples(&[4.0, f64::NAN, 1.0, 3.0, f64::INFINITY, 2.0]);
        assert_eq!(s, LatencySummary { p50: 2.0, p90: 4.0, p95: 4.0, p99: 4.0, max: 4.0, mean: 2.5, count: 4 });
        assert_eq!(LatencySummary::from_samples(&[]), LatencySummary::default());
        assert_eq!(LatencySummary::from_samples(&[f64::NAN]).count, 0);
        let keys: Vec<String> = match serde_json::to_value(s).unwrap() {
            serde_json::Value::Object(m) => m.keys().cloned().collect(),
            _ => unreachable!(),
        };
        for k in ["p50", "p95", "p99", "max", "mean", "count"] {
            assert!(keys.iter().any(|x| x == k), "{k} missing from {keys:?}");
        }
    }
}
