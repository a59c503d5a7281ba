//! The runtime's real-time loop reuses one solver: after a warm-up solve, fixed-budget solves
//! must not touch the heap. A counting global allocator (this test binary only) shows it.
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use plumb_geometry::ransac::{RansacMode, RansacOptions, SplitMix64};
use plumb_geometry::{AbsolutePoseOptions, AbsolutePoseSolver, Camera};

use plumb_alloc_count::allocations;

#[global_allocator]
static GLOBAL: plumb_alloc_count::Counting = plumb_alloc_count::Counting;

fn problem(seed: u64, n: usize, outliers: f64) -> (Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
    let mut rng = SplitMix64::new(seed);
    let mut uni = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    let cam = camera();
    let pose = Isometry3::from_parts(Translation3::new(0.5, -0.2, 1.0), UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -1.2, 0.4)));
    let (mut px, mut xw) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for i in 0..n {
        let u = Vector2::new(uni() * 479.0, uni() * 269.0);
        let xc = cam.unproject(&u).unwrap() * (1.0 + 7.0 * uni());
        xw.push((pose * Point3::from(xc)).coords);
        let noise = Vector2::new(uni() - 0.5, uni() - 0.5) * 2.0;
        px.push(if (i as f64) < outliers * n as f64 { Vector2::new(uni() * 479.0, uni() * 269.0) } else { u + noise });
    }
    (px, xw)
}

fn camera() -> Camera {
    Camera::pinhole(480, 270, 343.0, 343.0, 239.5, 134.5)
}

#[test]
fn fixed_budget_solves_do_not_allocate() {
    let opts = AbsolutePoseOptions {
        max_reproj_px: 5.0,
        ransac: RansacOptions { mode: RansacMode::Fixed, fixed_iterations: 150, ..Default::default() },
        ..Default::default()
    };
    let problems: Vec<_> = (0..5).map(|s| problem(s, 600 - 50 * s as usize, 0.1 * s as f64)).collect();
    let mut solver = AbsolutePoseSolver::with_capacity(600);
    // Warm-up: the one solve that may size buffers.
    solver.solve(&problems[0].0, &problems[0].1, &camera(), &opts).unwrap();

    let before = allocations();
    let mut found = 0;
    for (px, xw) in &problems {
        let out = solver.solve(px, xw, &camera(), &opts).unwrap();
        found += out.estimate().is_some() as usize;
    }
    let during = allocations() - before;
    assert_eq!(found, problems.len());
    assert_eq!(during, 0, "{during} heap allocations in {} steady-state solves", problems.len());

    // The counter does see allocations (the test would be vacuous otherwise).
    let v: Vec<u8> = Vec::with_capacity(16);
    assert!(allocations() > before && v.capacity() == 16);
}
