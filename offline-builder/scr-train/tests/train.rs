//! Training and export: the exported ONNX head (run by plumb-scr on ONNX Runtime) equals the
//! training-time forward pass (a region-experts graph: the chosen expert's); training on a small
//! synthetic scene fits its coordinates.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use plumb_scr::Head;
use plumb_scr_train::{FeatureBuffer, HeadShape, Regions, SampleRegions, TrainOptions, TrainedHead, experts_to_onnx, normalisation, train, train_experts};

/// A synthetic buffer: 6 cameras looking at a 4 m wall; each sample's "features" are random
/// Fourier features of its true world point (a learnable, ambiguity-free encoder stand-in).
fn synthetic(n_per_cam: usize, dim: usize) -> FeatureBuffer {
    synthetic_at(n_per_cam, dim, &[0.0])
}

/// As [`synthetic`], with the scene repeated at each x offset in `places`: the features are
/// of the point relative to its place, so the places look exactly alike (a hall's repeated bays).
fn synthetic_at(n_per_cam: usize, dim: usize, places: &[f64]) -> FeatureBuffer {
    let mut b = FeatureBuffer { dim, ..Default::default() };
    let freq: Vec<[f32; 3]> =
        (0..dim / 2).map(|i| [((i * 37 % 17) as f32 - 8.0) * 0.25, ((i * 11 % 13) as f32 - 6.0) * 0.3, ((i * 5 % 7) as f32 - 3.0) * 0.4]).collect();
    let f = 275.0f64;
    for (cam, offset) in (0..6).flat_map(|c| places.iter().map(move |o| (c, *o))) {
        let pose = Isometry3::from_parts(
            Translation3::new(cam as f64 * 0.4 - 1.0 + offset, 0.0, 0.0),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.05 * cam as f64, 0.0)),
        );
        let inv = pose.inverse();
        let r = inv.rotation.to_rotation_matrix().into_inner();
        for k in 0..n_per_cam {
            let (u, v) = ((k * 7919 % 480) as f64, (k * 104729 % 270) as f64);
            let (xn, yn) = ((u - 239.5) / f, (v - 134.5) / f);
            let depth = 4.0 + 0.3 * (u / 480.0);
            let p = pose * Point3::new(xn * depth, yn * depth, depth);
            for fr in &freq {
                let a = fr[0] * (p.x - offset) as f32 + fr[1] * p.y as f32 + fr[2] * p.z as f32;
                b.features.push(a.sin());
                b.features.push(a.cos());
            }
            b.ray.push([xn as f32, yn as f32]);
            b.rotation.push(std::array::from_fn(|i| r[(i / 3, i % 3)] as f32));
            let t = inv.translation.vector;
            b.translation.push([t.x as f32, t.y as f32, t.z as f32]);
            b.focal_px.push(f as f32);
            // Every third sample has no depth: only the reprojection loss supervises it.
            b.target.push(if k % 3 == 0 { [f32::NAN; 3] } else { [p.x as f32, p.y as f32, p.z as f32] });
            let q = pose * Point3::new(xn * 10.0, yn * 10.0, 10.0);
            b.pseudo.push([q.x as f32, q.y as f32, q.z as f32]);
        }
        b.images += 1;
    }
    b
}

/// Puts buffer samples 0, `stride`, 2 `stride`, ... on the head's `cells` grid cells (planar
/// [dim, cells] input); returns the sample of each cell.
fn fill_grid(head: &mut Head, buf: &FeatureBuffer, cells: usize, stride: usize) -> Vec<usize> {
    let d = buf.dim;
    let input = head.input_mut();
    let samples: Vec<usize> = (0..cells).map(|cell| cell * stride).collect();
    for (cell, &i) in samples.iter().enumerate() {
        for c in 0..d {
            input[c * cells + cell] = buf.features[i * d + c];
        }
    }
    samples
}

/// The graph's last output equals `want`'s f64 forward pass on every cell's sample.
fn assert_graph_is(head: &Head, want: &TrainedHead, buf: &FeatureBuffer, samples: &[usize], what: &str) {
    let (d, n, out) = (buf.dim, samples.len(), head.output());
    for (cell, &i) in samples.iter().enumerate() {
        let w = want.forward(&buf.features[i * d..(i + 1) * d]);
        for k in 0..3 {
            assert!((out[k * n + cell] - w[k]).abs() < 1e-4 * (1.0 + w[k].abs()), "{what}, cell {cell} channel {k}: {} vs {}", out[k * n + cell], w[k]);
        }
    }
}

#[test]
fn training_fits_a_synthetic_scene_and_the_onnx_head_matches() {
    let buf = synthetic(1500, 64);
    let (centre, scale) = normalisation(&buf);
    let opts = TrainOptions { head: HeadShape { hidden: 64, layers: 2 }, iterations: 600, batch: 1024, ..Default::default() };
    let mut seen = 0;
    let (head, stats) = train(&buf, centre, scale, &opts, None, &mut |_, _| seen += 1).unwrap();
    assert!(seen >= 600 / 25);
    assert!(stats.loss_end < 0.2 * stats.loss_start, "{stats:?}");
    assert!(stats.median_error_m < 0.05 && stats.within_10cm > 0.8, "{stats:?}");
    assert!(stats.reproj_within_10px > 0.8, "{stats:?}");

    // The exported graph on ONNX Runtime vs the f64 forward pass, on a 4 x 5 grid of samples.
    let (rows, cols) = (4, 5);
    let mut ort_head = Head::new(&head.to_onnx(), rows, cols, Default::default()).unwrap();
    assert_eq!(ort_head.dim(), 64);
    let samples = fill_grid(&mut ort_head, &buf, rows * cols, 97);
    ort_head.run().unwrap();
    assert_graph_is(&ort_head, &head, &buf, &samples, "single head");
}

#[test]
fn bad_buffers_and_options_are_errors() {
    let mut buf = synthetic(10, 8);
    let (c, s) = normalisation(&buf);
    let e = train(&buf, c, s, &TrainOptions { iterations: 0, ..Default::default() }, None, &mut |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("options"), "{e}");
    buf.features[3] = f32::NAN;
    let e = train(&buf, c, s, &TrainOptions { iterations: 5, ..Default::default() }, None, &mut |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("non-finite"), "{e}");
    let empty = FeatureBuffer { dim: 8, ..Default::default() };
    assert!(train(&empty, c, s, &TrainOptions::default(), None, &mut |_, _| {}).is_err());
}

#[test]
fn a_region_code_tells_look_alike_places_apart() {
    // Two identical bays 10 m apart: from features alone the head can only predict their
    // average; with the one-hot code of the camera's region it fits both.
    let buf = synthetic_at(800, 64, &[0.0, 10.0]);
    let (centre, scale) = normalisation(&buf);
    let opts = TrainOptions { head: HeadShape { hidden: 64, layers: 2 }, iterations: 600, batch: 1024, ..Default::default() };
    let (_, plain) = train(&buf, centre, scale, &opts, None, &mut |_, _| {}).unwrap();
    let cameras: Vec<_> = (0..buf.len()).map(|i| buf.camera_centre(i)).collect();
    let regions = Regions::fit(&cameras, 2, 0);
    assert_eq!(regions.len(), 2);
    let of_sample = regions.of_samples(&buf);
    let codes = SampleRegions { of_sample: &of_sample, count: regions.len() };
    let (head, coded) = train(&buf, centre, scale, &opts, Some(codes), &mut |_, _| {}).unwrap();
    assert!(plain.median_error_m > 2.0, "without a code the bays are confused: {plain:?}");
    assert!(coded.median_error_m < 0.15 && coded.within_10cm > 0.4, "with the code each bay fits: {coded:?}");

    // The exported graph takes the code channels after the features.
    assert_eq!(head.input_dim(), 66);
    let ort_head = Head::new(&head.to_onnx(), 2, 3, Default::default()).unwrap();
    assert_eq!(ort_head.dim(), 66);
    // A code out of range is refused, not trained on.
    let bad = vec![2u16; buf.len()];
    let e = train(&buf, centre, scale, &opts, Some(SampleRegions { of_sample: &bad, count: 2 }), &mut |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("region codes"), "{e}");
}

#[test]
fn region_experts_tell_look_alike_places_apart_and_their_graph_runs_the_chosen_expert() {
    // The two identical bays again: one expert per bay fits each.
    let buf = synthetic_at(800, 64, &[0.0, 10.0]);
    let (centre, scale) = normalisation(&buf);
    let opts = TrainOptions { head: HeadShape { hidden: 64, layers: 2 }, iterations: 600, batch: 1024, ..Default::default() };
    let cameras: Vec<_> = (0..buf.len()).map(|i| buf.camera_centre(i)).collect();
    let regions = Regions::fit(&cameras, 2, 0);
    let of_sample = regions.of_samples(&buf);
    let codes = SampleRegions { of_sample: &of_sample, count: regions.len() };
    let mut last_step = 0;
    let (experts, stats) = train_experts(&buf, centre, scale, &opts, codes, &mut |step, _| last_step = step).unwrap();
    assert_eq!(experts.len(), 2);
    assert!(last_step >= 600, "progress counts the steps of every expert: {last_step}");
    assert!(stats.median_error_m < 0.15 && stats.within_10cm > 0.4, "each bay fits its expert: {stats:?}");

    // The graph gathers the chosen expert: on ONNX Runtime it equals that expert's forward pass.
    let (rows, cols) = (2, 3);
    let mut ort_head = Head::new(&experts_to_onnx(&experts).unwrap(), rows, cols, Default::default()).unwrap();
    assert!(ort_head.has_experts());
    assert_eq!(ort_head.dim(), 64);
    let samples = fill_grid(&mut ort_head, &buf, rows * cols, 131);
    for (e, expert) in experts.iter().enumerate() {
        ort_head.set_expert(e as u16);
        ort_head.run().unwrap();
        assert_graph_is(&ort_head, expert, &buf, &samples, &format!("expert {e}"));
    }
    // An expert the graph does not hold is a run error, not a silent wrong answer.
    ort_head.set_expert(2);
    assert!(ort_head.run().is_err());
    // Experts of different shapes cannot share a graph.
    let mut odd = experts.clone();
    odd[1].layers.pop();
    assert!(experts_to_onnx(&odd).is_err());
}
