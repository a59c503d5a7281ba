//! Minimal absolute pose from three 2D-3D correspondences: Lambda Twist P3P
//! (M. Persson, K. Nordberg, "Lambda Twist: An Accurate Fast Robust Perspective Three Point
//! (P3P) Solver", ECCV 2018). Written from the paper.
//!
//! Solves for the depths Λ = (λ1, λ2, λ3) of the three points along their unit bearings y_i:
//!
//! ```text
//! λi² + λj² - 2 b_ij λi λj = a_ij,   b_ij = y_i·y_j,  a_ij = |x_i - x_j|²
//! ```
//!
//! Two homogeneous combinations Λᵀ D1 Λ = 0, Λᵀ D2 Λ = 0 share a degenerate member
//! D0 = D1 + γ D2 (γ a real root of the cubic det(D0) = 0). D0 factors into two planes through
//! the origin; on each plane the system reduces to a quadratic. Each root is polished with
//! Gauss-Newton on the three original equations, then R, t follow from the point triangle.
//!
//! Assumptions: bearings need not be unit (they are normalised); the three world points must
//! not be collinear (then no solution is returned). At most four solutions.

use nalgebra::{Matrix3, Vector3};

use crate::pose::CamFromWorld;

/// Up to four world-to-camera poses `X_c = R X_w + t` with all three points in front of the
/// camera are pushed to `out` (no allocation when `out` has room for four more); returns how
/// many were pushed.
pub fn p3p(bearings: &[Vector3<f64>; 3], points: &[Vector3<f64>; 3], out: &mut Vec<CamFromWorld>) -> usize {
    let before = out.len();
    let y = [bearings[0].normalize(), bearings[1].normalize(), bearings[2].normalize()];
    let x = points;
    let (d12, d13) = (x[0] - x[1], x[0] - x[2]);
    let n_world = d12.cross(&d13);
    // World triangle frame; singular when the points are (nearly) collinear.
    let xmat = Matrix3::from_columns(&[d12, d13, n_world]);
    let Some(xinv) = xmat.try_inverse() else {
        return 0;
    };
    if !xinv.iter().all(|v| v.is_finite()) || n_world.norm_squared() < 1e-20 * d12.norm_squared() * d13.norm_squared() {
        return 0;
    }
    let a12 = d12.norm_squared();
    let a13 = d13.norm_squared();
    let a23 = (x[1] - x[2]).norm_squared();
    let b12 = y[0].dot(&y[1]);
    let b13 = y[0].dot(&y[2]);
    let b23 = y[1].dot(&y[2]);
    // cos between bearing pairs, indexed by the unordered pair.
    let b = |i: usize, j: usize| match (i.min(j), i.max(j)) {
        (0, 1) => b12,
        (0, 2) => b13,
        _ => b23,
    };
    let a = |i: usize, j: usize| match (i.min(j), i.max(j)) {
        (0, 1) => a12,
        (0, 2) => a13,
        _ => a23,
    };

    let m12 = Matrix3::new(1.0, -b12, 0.0, -b12, 1.0, 0.0, 0.0, 0.0, 0.0);
    let m13 = Matrix3::new(1.0, 0.0, -b13, 0.0, 0.0, 0.0, -b13, 0.0, 1.0);
    let m23 = Matrix3::new(0.0, 0.0, 0.0, 0.0, 1.0, -b23, 0.0, -b23, 1.0);
    let d1 = m12 * a23 - m23 * a12;
    let d2 = m13 * a23 - m23 * a13;

    // det(D1 + γ D2) = c3 γ³ + c2 γ² + c1 γ + c0, from four exact evaluations.
    let c0 = d1.determinant();
    let c3 = d2.determinant();
    let fp = (d1 + d2).determinant();
    let fm = (d1 - d2).determinant();
    let c2 = 0.5 * (fp + fm) - c0;
    let c1 = 0.5 * (fp - fm) - c3;
    let mut roots = [0.0; 3];
    let n_roots = real_cubic_roots(c3, c2, c1, c0, &mut roots);

    for &gamma in &roots[..n_roots] {
        let d0 = d1 + d2 * gamma;
        let Some((e1, e2, s)) = factor_degenerate_conic(&d0) else {
            continue;
        };
        // On the planes D1 = -γ D2 as quadratic forms; use the larger of the two.
        let q = if gamma.abs() <= 1.0 { d2 } else { d1 };
        for sign in [1.0, -1.0] {
            let n = e1 - e2 * (sign * s);
            // Eliminate the depth with the largest plane coefficient.
            let k = (0..3).max_by(|&p, &r| n[p].abs().total_cmp(&n[r].abs())).unwrap_or(0);
            let (i, j) = match k {
                0 => (1, 2),
                1 => (0, 2),
                _ => (0, 1),
            };
            if n[k].abs() < 1e-300 {
                continue;
            }
            // Λ = ci λi + cj λj.
            let mut ci = Vector3::zeros();
            ci[i] = 1.0;
            ci[k] = -n[i] / n[k];
            let mut cj = Vector3::zeros();
            cj[j] = 1.0;
            cj[k] = -n[j] / n[k];
            let qii = ci.dot(&(q * ci));
            let qij = ci.dot(&(q * cj));
            let qjj = cj.dot(&(q * cj));
            let mut taus = [0.0; 2];
            let n_tau = real_quadratic_roots(qii, 2.0 * qij, qjj, &mut taus);
            for &tau in &taus[..n_tau] {
                if !(tau > 0.0) {
                    continue;
                }
                let denom = tau * tau - 2.0 * b(i, j) * tau + 1.0;
                if !(denom > 0.0) {
                    continue;
                }
                let lj = (a(i, j) / denom).sqrt();
                let lambda = ci * (tau * lj) + cj * lj;
                if !(lambda.iter().all(|l| *l > 0.0)) {
                    continue;
                }
                let lambda = polish_depths(lambda, [a12, a13, a23], [b12, b13, b23]);
                let p = [y[0] * lambda[0], y[1] * lambda[1], y[2] * lambda[2]];
                let (e12, e13) = (p[0] - p[1], p[0] - p[2]);
                let ymat = Matrix3::from_columns(&[e12, e13, e12.cross(&e13)]);
                let r = ymat * xinv;
                let pose = CamFromWorld { r, t: p[0] - r * x[0] };
                if pose.is_finite() && out.len() - before < 4 {
                    out.push(pose);
                }
            }
        }
        // One degenerate member gives every real solution; the others would repeat them.
        break;
    }
    out.len() - before
}

/// Splits a rank-2 indefinite symmetric D0 = σ1 e1e1ᵀ + σ2 e2e2ᵀ (σ1 > 0 > σ2) into the plane
/// pair (e1 ± s e2)·Λ = 0 with s = sqrt(-σ2/σ1). `None` if D0 is definite or rank < 2.
fn factor_degenerate_conic(d0: &Matrix3<f64>) -> Option<(Vector3<f64>, Vector3<f64>, f64)> {
    let e3 = largest_cross(d0)?;
    let trace = d0.trace();
    let minors = d0[(0, 0)] * d0[(1, 1)] - d0[(0, 1)] * d0[(1, 0)] + d0[(0, 0)] * d0[(2, 2)] - d0[(0, 2)] * d0[(2, 0)] + d0[(1, 1)] * d0[(2, 2)]
        - d0[(1, 2)] * d0[(2, 1)];
    // σ1 σ2 = minors (σ3 = 0); indefinite means minors < 0.
    if !(minors < 0.0) {
        return None;
    }
    let root = (0.25 * trace * trace - minors).sqrt();
    let sigma1 = 0.5 * trace + root;
    let sigma2 = 0.5 * trace - root;
    let e1 = largest_cross(&(d0 - Matrix3::identity() * sigma1)).unwrap_or_else(|| {
        // Fall back to any unit vector orthogonal to e3.
        let helper = if e3.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        e3.cross(&helper).normalize()
    });
    let e2 = e3.cross(&e1);
    Some((e1, e2, (-sigma2 / sigma1).sqrt()))
}

/// Unit null vector of a rank-2 symmetric matrix: the largest cross product of two rows.
fn largest_cross(m: &Matrix3<f64>) -> Option<Vector3<f64>> {
    let r = [m.row(0).transpose(), m.row(1).transpose(), m.row(2).transpose()];
    let c = [r[0].cross(&r[1]), r[0].cross(&r[2]), r[1].cross(&r[2])];
    let best = c.iter().max_by(|p, q| p.norm_squared().total_cmp(&q.norm_squared()))?;
    let n = best.norm();
    (n > 1e-300 && n.is_finite()).then(|| best / n)
}

/// Gauss-Newton on the three distance equations (the paper's root polishing).
fn polish_depths(mut l: Vector3<f64>, a: [f64; 3], b: [f64; 3]) -> Vector3<f64> {
    let [a12, a13, a23] = a;
    let [b12, b13, b23] = b;
    let residual = |l: &Vector3<f64>| {
        Vector3::new(
            l[0] * l[0] + l[1] * l[1] - 2.0 * b12 * l[0] * l[1] - a12,
            l[0] * l[0] + l[2] * l[2] - 2.0 * b13 * l[0] * l[2] - a13,
            l[1] * l[1] + l[2] * l[2] - 2.0 * b23 * l[1] * l[2] - a23,
        )
    };
    let mut r = residual(&l);
    for _ in 0..5 {
        if r.amax() < 1e-14 * (a12 + a13 + a23) {
            break;
        }
        let j = Matrix3::new(
            2.0 * (l[0] - b12 * l[1]),
            2.0 * (l[1] - b12 * l[0]),
            0.0,
            2.0 * (l[0] - b13 * l[2]),
            0.0,
            2.0 * (l[2] - b13 * l[0]),
            0.0,
            2.0 * (l[1] - b23 * l[2]),
            2.0 * (l[2] - b23 * l[1]),
        );
        let Some(ji) = j.try_inverse() else { break };
        let next = l - ji * r;
        let rn = residual(&next);
        if !(rn.norm_squared() < r.norm_squared()) {
            break;
        }
        l = next;
        r = rn;
    }
    l
}

/// Real roots of c2 x² + c1 x + c0 (lower degree when leading terms vanish).
fn real_quadratic_roots(c2: f64, c1: f64, c0: f64, out: &mut [f64; 2]) -> usize {
    let scale = c2.abs().max(c1.abs()).max(c0.abs());
    if !(scale > 0.0) || !scale.is_finite() {
        return 0;
    }
    if c2.abs() <= 1e-14 * scale {
        if c1.abs() <= 1e-14 * scale {
            return 0;
        }
        out[0] = -c0 / c1;
        return 1;
    }
    let disc = c1 * c1 - 4.0 * c2 * c0;
    if disc < 0.0 {
        return 0;
    }
    // Numerically stable form (no cancellation).
    let q = -0.5 * (c1 + c1.signum() * disc.sqrt());
    if q == 0.0 {
        out[0] = 0.0;
        return 1;
    }
    out[0] = q / c2;
    out[1] = c0 / q;
    2
}

/// Real roots of c3 x³ + c2 x² + c1 x + c0, each polished by Newton steps.
fn real_cubic_roots(c3: f64, c2: f64, c1: f64, c0: f64, out: &mut [f64; 3]) -> usize {
    let scale = c3.abs().max(c2.abs()).max(c1.abs()).max(c0.abs());
    if !(scale > 0.0) || !scale.is_finite() {
        return 0;
    }
    if c3.abs() <= 1e-12 * scale {
        let mut q = [0.0; 2];
        let n = real_quadratic_roots(c2, c1, c0, &mut q);
        out[..n].copy_from_slice(&q[..n]);
        return n;
    }
    // Monic x³ + a x² + b x + c, depressed with x = t - a/3: t³ + p t + q.
    let (a, b, c) = (c2 / c3, c1 / c3, c0 / c3);
    let p = b - a * a / 3.0;
    let q = 2.0 * a * a * a / 27.0 - a * b / 3.0 + c;
    let shift = -a / 3.0;
    let disc = q * q / 4.0 + p * p * p / 27.0;
    let n = if disc > 0.0 {
        // One real root (Cardano).
        let s = disc.sqrt();
        out[0] = (-q / 2.0 + s).cbrt() + (-q / 2.0 - s).cbrt() + shift;
        1
    } else {
        // Three real roots (trigonometric form); p <= 0 here.
        let m = 2.0 * (-p / 3.0).max(0.0).sqrt();
        let arg = if m > 0.0 { (3.0 * q / (p * m)).clamp(-1.0, 1.0) } else { 0.0 };
        let theta = arg.acos() / 3.0;
        for (k, o) in out.iter_mut().enumerate() {
            *o = m * (theta - 2.0 * std::f64::consts::PI * k as f64 / 3.0).cos() + shift;
        }
        3
    };
    for x in out[..n].iter_mut() {
        for _ in 0..2 {
            let f = ((*x + a) * *x + b) * *x + c;
            let df = (3.0 * *x + 2.0 * a) * *x + b;
            if df.abs() > 1e-300 {
                let next = *x - f / df;
                if next.is_finite() {
                    *x = next;
                }
            }
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    /// Tiny deterministic generator for test data (no rand dependency in the library).
    struct Lcg(u64);
    impl Lcg {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.uniform()
        }
    }

    fn random_problem(rng: &mut Lcg) -> (CamFromWorld, [Vector3<f64>; 3], [Vector3<f64>; 3]) {
        let r = Rotation3::new(Vector3::new(rng.range(-3.0, 3.0), rng.range(-3.0, 3.0), rng.range(-3.0, 3.0)));
        let gt = CamFromWorld { r: r.into_inner(), t: Vector3::new(rng.range(-2.0, 2.0), rng.range(-2.0, 2.0), rng.range(-2.0, 2.0)) };
        let mut xw = [Vector3::zeros(); 3];
        let mut yb = [Vector3::zeros(); 3];
        for k in 0..3 {
            let xc = Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), 1.0) * rng.range(0.5, 8.0);
            xw[k] = gt.r.transpose() * (xc - gt.t);
            yb[k] = xc;
        }
        (gt, yb, xw)
    }

    #[test]
    fn recovers_the_true_pose_among_its_solutions() {
        let mut rng = Lcg(7);
        let mut out = Vec::with_capacity(4);
        let mut worst: f64 = 0.0;
        let mut misses = 0;
        for _ in 0..2000 {
            let (gt, y, x) = random_problem(&mut rng);
            out.clear();
            let n = p3p(&y, &x, &mut out);
            assert!(n <= 4 && n == out.len());
            let best = out.iter().map(|s| (s.r - gt.r).abs().max() + (s.t - gt.t).abs().max()).fold(f64::INFINITY, f64::min);
            if best > 1e-6 {
                misses += 1;
            } else {
                worst = worst.max(best);
            }
            // Every solution reproduces the bearings.
            for s in &out {
                for k in 0..3 {
                    let p = s.transform(&x[k]);
                    assert!(p.z > 0.0);
                    assert!((p.normalize() - y[k].normalize()).norm() < 1e-6);
                }
            }
        }
        // Near-degenerate random triangles may lose precision; they must be rare.
        assert!(misses <= 4, "{misses} of 2000 problems without the true pose");
        assert!(worst < 1e-6);
    }

    #[test]
    fn collinear_points_give_no_solution() {
        let y = [Vector3::new(0.0, 0.0, 1.0), Vector3::new(0.1, 0.0, 1.0), Vector3::new(0.2, 0.0, 1.0)];
        let x = [Vector3::new(0.0, 0.0, 5.0), Vector3::new(0.5, 0.0, 5.0), Vector3::new(1.0, 0.0, 5.0)];
        let mut out = Vec::new();
        assert_eq!(p3p(&y, &x, &mut out), 0);
        let nan = [Vector3::new(f64::NAN, 0.0, 1.0), y[1], y[2]];
        let x2 = [Vector3::new(0.0, 0.0, 5.0), Vector3::new(0.5, 0.1, 5.0), Vector3::new(1.0, 0.3, 4.0)];
        assert_eq!(p3p(&nan, &x2, &mut out), 0);
    }

    #[test]
    fn cubic_roots() {
        let mut r = [0.0; 3];
        // (x - 1)(x + 2)(x - 3) = x³ - 2x² - 5x + 6
        assert_eq!(real_cubic_roots(1.0, -2.0, -5.0, 6.0, &mut r), 3);
        let mut s = r;
        s.sort_by(f64::total_cmp);
        assert!((s[0] + 2.0).abs() < 1e-12 && (s[1] - 1.0).abs() < 1e-12 && (s[2] - 3.0).abs() < 1e-12);
        // x³ + x + 1 has one real root near -0.6823.
        assert_eq!(real_cubic_roots(2.0, 0.0, 2.0, 2.0, &mut r), 1);
        assert!((r[0] + 0.682_327_803_828_019_3).abs() < 1e-12);
    }
}
