//! The SCR runtime on the real encoder (ALIKED-n16 backbone from the plumb cache) with a
//! random head: bad input is a clear error, a bundle without SCR sections says so, the bound
//! encoder output equals a plain ONNX Runtime run, and steady-state frames do not allocate
//! in Rust's allocator (a counting allocator in this test binary).
use plumb_bundle::ScrNormalisation;
use plumb_features::SessionOptions;
use plumb_geometry::Camera;
use plumb_model_export::onnx::{Attr, Dim, Elem, Graph};
use plumb_scr::{Scr, ScrError, ScrOptions};

use plumb_alloc_count::allocations;

#[global_allocator]
static GLOBAL: plumb_alloc_count::Counting = plumb_alloc_count::Counting;

fn encoder_bytes() -> Vec<u8> {
    let p = plumb_features::locate::model_file("aliked-n16.backbone.onnx").expect("scripts/setup.sh provisions the ALIKED backbone");
    std::fs::read(p).unwrap()
}

/// A random 1x1-conv head `dim -> 32 -> 3` whose output points roughly 3 m in front of a
/// camera at the origin looking along +z (so RANSAC has something to work on).
fn head_bytes(dim: usize) -> Vec<u8> {
    let mut g = Graph::new();
    let x = g.input("features", Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(dim as i64), Dim::Named("h"), Dim::Named("w")]);
    let w1: Vec<f32> = (0..32 * dim).map(|i| ((i * 7919 % 1000) as f32 / 1000.0 - 0.5) * 0.2).collect();
    let w1 = g.f32s("w1", &[32, dim, 1, 1], &w1);
    let b1 = g.f32s("b1", &[32], &[0.01; 32]);
    let h = g.op("Conv", &[&x, &w1, &b1], vec![("kernel_shape", Attr::Ints(vec![1, 1]))]);
    let h = g.op("Relu", &[&h], vec![]);
    let w2: Vec<f32> = (0..3 * 32).map(|i| ((i * 104729 % 1000) as f32 / 1000.0 - 0.5) * 0.1).collect();
    let w2 = g.f32s("w2", &[3, 32, 1, 1], &w2);
    let b2 = g.f32s("b2", &[3], &[0.0, 0.0, 3.0]);
    let y = g.op("Conv", &[&h, &w2, &b2], vec![("kernel_shape", Attr::Ints(vec![1, 1]))]);
    g.output("coords", &y, Elem::F32, vec![Dim::Fixed(1), Dim::Fixed(3), Dim::Named("h"), Dim::Named("w")]);
    g.to_model_bytes("test-head", "")
}

fn norm() -> ScrNormalisation {
    ScrNormalisation { centre: [0.0; 3], scale: 1.0, input_width: 480, input_height: 270, stride: 8, reserved: 0 }
}

fn frame(w: usize, h: usize, seed: usize) -> Vec<u8> {
    (0..w * h * 3).map(|i| (((i / 3 % w) * 3 + (i / 3 / w) * 5 + seed * 11 + (i % 3) * 40) % 256) as u8).collect()
}

#[test]
fn bad_input_and_bad_parts_are_clear_errors() {
    let enc = encoder_bytes();
    let e = Scr::from_parts(&enc, &head_bytes(100), norm(), Vec::new(), ScrOptions::default()).err().expect("a 100-channel head does not fit");
    assert!(e.to_string().contains("100 channels"), "{e}");
    let e = Scr::from_parts(&enc, b"not onnx", norm(), Vec::new(), ScrOptions::default()).err().unwrap();
    assert!(e.to_string().contains("scr/head"), "{e}");
    let e = Scr::from_parts(&enc, &head_bytes(192), ScrNormalisation { scale: f32::NAN, ..norm() }, Vec::new(), ScrOptions::default()).err().unwrap();
    assert!(matches!(e, ScrError::BadOptions(_)), "{e}");

    let mut scr = Scr::from_parts(&enc, &head_bytes(192), norm(), Vec::new(), ScrOptions::default()).unwrap();
    assert!(scr.uses_s32());
    let cam = Camera::pinhole(640, 360, 500.0, 500.0, 319.5, 179.5);
    let e = scr.localise(&frame(640, 359, 0), &cam).unwrap_err();
    assert!(e.to_string().contains("640x360"), "{e}");
    let bad = Camera::pinhole(640, 360, f64::NAN, 500.0, 319.5, 179.5);
    let e = scr.localise(&frame(640, 360, 0), &bad).unwrap_err();
    assert!(e.to_string().contains("camera"), "{e}");
    // A well-formed frame gives a result (pose or a reason), never a panic.
    let out = scr.localise(&frame(640, 360, 0), &cam).unwrap();
    assert!(matches!(out.outcome, plumb_scr::ScrOutcome::Found(_) | plumb_scr::ScrOutcome::NoPose(_)));
    assert_eq!(out.cells, 60 * 34);
}

#[test]
fn a_bundle_without_scr_sections_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let p = plumb_bundle::example::write_example(&dir.path().join("x.plumb")).unwrap();
    let b = plumb_bundle::Bundle::open(&p).unwrap();
    let e = Scr::open(&b, &ScrOptions::default()).err().unwrap();
    let msg = e.to_string();
    assert!(msg.contains("x.plumb") && msg.contains("scr/encoder") && msg.contains("without SCR"), "{msg}");
}

#[test]
fn steady_state_frames_do_not_allocate() {
    let per_frame = |plumb_selu: bool| {
        let opts = ScrOptions { session: SessionOptions { plumb_selu, ..Default::default() }, ..ScrOptions::default() };
        let mut scr = Scr::from_parts(&encoder_bytes(), &head_bytes(192), norm(), Vec::new(), opts).unwrap();
        let cam = Camera::pinhole(960, 540, 700.0, 700.0, 479.5, 269.5);
        let frames: Vec<Vec<u8>> = (0..4).map(|s| frame(960, 540, s)).collect();
        scr.localise(&frames[0], &cam).unwrap();
        let mut counts = Vec::new();
        for f in &frames {
            let before = allocations();
            let out = scr.localise(f, &cam).unwrap();
            counts.push(allocations() - before);
            assert_eq!(out.cells, 60 * 34);
        }
        counts
    };
    // ort's run_binding returns an outputs map (a few small Rust allocations per session run);
    // everything plumb-scr does itself is allocation-free. Report what the run costs.
    let plain = per_frame(false);
    eprintln!("Rust heap allocations per frame (two ort runs included): {plain:?}");
    assert!(plain.iter().all(|&n| n <= 16), "allocations per frame: {plain:?}");
    // plumb's SELU kernel (the default) runs through ort's custom-operator wrapper, which makes
    // a handle for the input and the output of each call: 8 calls in the encoder, a fixed count.
    let with_selu = per_frame(true);
    eprintln!("... with plumb's SELU kernel: {with_selu:?}");
    assert!(with_selu.iter().zip(&plain).all(|(&n, &p)| n <= p + 2 * 8), "allocations per frame: {with_selu:?} against {plain:?}");
}

#[test]
fn resampling_and_ransac_alone_do_not_allocate_and_the_bound_encoder_matches_a_plain_run() {
    use plumb_scr::{Affine, Encoder, InputGeometry, Photometric, RansacOptions, ScrRansac, resample};
    let geom = InputGeometry::new(480, 270).unwrap();
    let mut enc = Encoder::new(&encoder_bytes(), geom, Default::default()).unwrap();
    let src = frame(640, 360, 3);
    let map = Affine::resize(640, 360, &geom);
    resample(&src, 640, 360, &map, Photometric::IDENTITY, &geom, enc.input_mut()).unwrap();
    let padded = enc.input_mut().to_vec();
    enc.run().unwrap();
    let (rows, cols) = enc.grid();
    let mut s8 = vec![0.0; enc.feature_dim(false) * rows * cols];
    enc.assemble(false, &mut s8).unwrap();
    let mut plain = plumb_features::AlikedBackbone::new("aliked-n16", Default::default()).unwrap();
    let img = plumb_features::RgbImage { width: geom.padded_width, height: geom.padded_height, data: padded };
    let reference = plain.run(&img).unwrap();
    assert_eq!(reference.s8.len(), s8.len());
    let max = reference.s8.iter().zip(&s8).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(max < 1e-5, "bound output differs from a plain run by {max}");

    // Resampling and RANSAC on the grid: no heap allocation after construction.
    let mut scr = Scr::from_parts(&encoder_bytes(), &head_bytes(192), norm(), Vec::new(), ScrOptions::default()).unwrap();
    let cam = Camera::pinhole(640, 360, 500.0, 500.0, 319.5, 179.5);
    scr.localise(&src, &cam).unwrap();
    let (px, xw) = (scr.cell_centres().to_vec(), scr.coordinates().to_vec());
    let mut ransac = ScrRansac::new(RansacOptions::default(), px.len()).unwrap();
    let small = geom.scale_camera(&cam);
    ransac.solve(&px, &xw, &small, None).unwrap();
    let mut buf = vec![0.0; geom.tensor_len()];
    let before = allocations();
    for _ in 0..3 {
        resample(&src, 640, 360, &map, Photometric::IDENTITY, &geom, &mut buf).unwrap();
        ransac.solve(&px, &xw, &small, None).unwrap();
    }
    assert_eq!(allocations() - before, 0);
}

#[test]
fn a_region_coded_head_tries_the_codes_near_the_prior_or_all_in_turns_without_allocating() {
    use nalgebra::Vector3;
    use plumb_geometry::Pose;
    use plumb_scr::RegionOptions;
    let enc = encoder_bytes();
    let centres: Vec<Vector3<f64>> = (0..6).map(|i| Vector3::new(2.0 * i as f64, 0.0, 0.0)).collect();
    // A head without the code channels does not fit a bundle with regions, and says why.
    let e = Scr::from_parts(&enc, &head_bytes(192), norm(), centres.clone(), ScrOptions::default()).err().unwrap();
    assert!(e.to_string().contains("6 region codes"), "{e}");
    let opts = ScrOptions { regions: RegionOptions { with_prior: 2, without_prior: 4, ..Default::default() }, ..Default::default() };
    let mut scr = Scr::from_parts(&enc, &head_bytes(192 + 6), norm(), centres, opts).unwrap();
    assert_eq!(scr.region_count(), 6);
    let cam = Camera::pinhole(640, 360, 500.0, 500.0, 319.5, 179.5);
    let f = frame(640, 360, 1);
    let out = scr.localise(&f, &cam).unwrap();
    assert_eq!(out.codes_tried, 4);
    assert!(out.region.is_some_and(|r| r < 4), "{:?}", out.region);
    let prior = Pose::translation(6.1, 0.0, 0.0);
    let before = allocations();
    let out = scr.localise_near(&f, &cam, Some(&prior)).unwrap();
    let allocated = allocations() - before;
    assert_eq!(out.codes_tried, 2);
    assert!(out.region.is_some_and(|r| r == 3 || r == 4), "the regions nearest x = 6.1 m are 3 (6 m) and 4 (8 m): {:?}", out.region);
    // ort's outputs map per head run (2 codes) and the encoder run; nothing of plumb-scr's own.
    assert!(allocated <= 24, "allocations: {allocated}");
    let bad = Pose::translation(f64::NAN, 0.0, 0.0);
    let e = scr.localise_near(&f, &cam, Some(&bad)).unwrap_err();
    assert!(e.to_string().contains("prior"), "{e}");
}
