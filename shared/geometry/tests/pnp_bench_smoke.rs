//! Smoke test of the PnP bench's code path (generate -> write -> read -> solve -> summarise)
//! on a tiny grid, so the bench keeps working; the real bench runs outside `cargo test`.

#[allow(dead_code)]
#[path = "../examples/pnp_bench/bench.rs"]
mod bench;

use plumb_geometry::AbsolutePoseOptions;

#[test]
fn bench_round_trips_its_problem_files_and_solves_them() {
    let mut settings = bench::full_grid();
    assert_eq!(settings.len(), 80);
    settings.retain(|s| s.points == 200 && s.noise_px == 2.0 && (s.outlier_ratio == 0.0 || s.outlier_ratio == 0.5));
    let problems = bench::generate(&settings, 2, 1);
    let dir = std::env::temp_dir().join(format!("plumb-pnp-bench-smoke-{}", std::process::id()));
    bench::write_problems(&dir, &settings, &problems, 5.0).unwrap();
    let (set, read) = bench::read_problems(&dir).unwrap();
    assert_eq!(read.len(), problems.len());
    assert_eq!(read[3].px, problems[3].px);
    assert_eq!(read[3].xw, problems[3].xw);
    let opts = AbsolutePoseOptions { max_reproj_px: set.threshold_px, ..Default::default() };
    let report = bench::solve_all(&set, &read, &opts, 1);
    for r in &report.settings {
        assert_eq!(r.problems, 2);
        assert_eq!(r.success_rate, 1.0, "{:?}", r.setting);
        assert!(r.median_rot_deg.unwrap() < 0.5);
    }
    let json = serde_json::to_value(&report).unwrap();
    assert!(json["settings"][0]["median_time_ms"].as_f64().unwrap() > 0.0);
    std::fs::remove_dir_all(&dir).ok();
}
