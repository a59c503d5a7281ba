//! ALIKED-n16 against the reference implementation's outputs on four kitchen50 frames
//! (../shared/golden/kitchen50, settings in its README): >= 95 % of reference keypoints
//! within 0.5 px, median descriptor cosine >= 0.99 over those.

mod common;

use common::*;
use plumb_features::{Aliked, AlikedOptions, RgbImage};

#[test]
fn aliked_n16_reproduces_the_reference_keypoints_scores_and_descriptors() {
    // The golden run: max_num_keypoints=1024, detection_threshold=0.2, no resize.
    let mut aliked = Aliked::new(AlikedOptions::default().with_limits(0.2, Some(1024))).expect("models provisioned by setup");
    for frame in ["000150", "000160", "000175", "000199"] {
        let g = golden(&format!("aliked-n16_{frame}.json"));
        let img = RgbImage::open(&image_path(&format!("frame-{frame}.color.png"))).unwrap();
        let f = aliked.extract(&img).unwrap();
        assert_eq!((f.width, f.height), (640, 480));
        assert_eq!(f.dim, 128);
        let ref_k = pairs_f32(&g["keypoints"]);
        let ref_s = floats(&g["scores"]);
        let ref_d = rows_f32(&g["descriptors"]);

        let mut within = 0usize;
        let mut max_dist = 0.0f32;
        let mut cosines = Vec::new();
        let mut score_err = Vec::new();
        for (r, rk) in ref_k.iter().enumerate() {
            let (best, d2) = f
                .keypoints
                .iter()
                .enumerate()
                .map(|(i, k)| (i, (k[0] - rk[0]).powi(2) + (k[1] - rk[1]).powi(2)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("some keypoints");
            max_dist = max_dist.max(d2.sqrt());
            if d2.sqrt() <= 0.5 {
                within += 1;
                let rd = &ref_d[r * 128..(r + 1) * 128];
                cosines.push(f.descriptor(best).iter().zip(rd).map(|(a, b)| a * b).sum::<f32>());
                score_err.push((f.scores[best] - ref_s[r]).abs());
            }
        }
        let frac = within as f32 / ref_k.len() as f32;
        let min_cos = cosines.iter().copied().fold(1.0f32, f32::min);
        let med_cos = median(cosines.clone());
        let med_score = median(score_err);
        println!(
            "frame {frame}: {} ours / {} reference keypoints, {:.2} % within 0.5 px, max distance {max_dist:.2e} px, median / min cosine {med_cos:.6} / {min_cos:.6}, median |score diff| {med_score:.2e}",
            f.len(),
            ref_k.len(),
            100.0 * frac
        );
        assert!(frac >= 0.95, "frame {frame}: only {:.1} % of reference keypoints reproduced", 100.0 * frac);
        assert!(med_cos >= 0.99, "frame {frame}: median descriptor cosine {med_cos}");
        assert!(med_score < 1e-3, "frame {frame}: median score difference {med_score}");
        // Not many spurious extras either.
        assert!((f.len() as f32) < ref_k.len() as f32 * 1.05, "frame {frame}: {} keypoints", f.len());
        // Unit descriptors.
        for i in 0..f.len() {
            let n = f.descriptor(i).iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((n - 1.0).abs() < 1e-4, "descriptor {i} has norm {n}");
        }
    }
}

#[test]
fn dense_maps_and_backbone_agree_with_the_sparse_output() {
    use plumb_features::AlikedBackbone;
    let mut aliked = Aliked::new(AlikedOptions::default()).unwrap();
    // 500x300 needs padding on both axes (to 512x320).
    let img = RgbImage::open(&image_path("frame-000150.color.png")).unwrap().resized(500, 300).unwrap();
    let f = aliked.extract(&img).unwrap();
    let dense = aliked.dense_maps(&img).unwrap();
    assert_eq!((dense.width, dense.height, dense.dim()), (500, 300, 128));
    assert_eq!((dense.padded_width, dense.padded_height, dense.pad_left, dense.pad_top), (512, 320, 6, 10));
    assert!(f.len() > 50);
    let mut px = vec![0.0f32; 128];
    for (k, s) in f.keypoints.iter().zip(&f.scores) {
        // The score is the score map sampled at the keypoint.
        let (x0, y0) = (k[0].floor() as usize, k[1].floor() as usize);
        let (ax, ay) = (k[0] - x0 as f32, k[1] - y0 as f32);
        let at = |x: usize, y: usize| dense.score_map[y * 500 + x];
        let bil = at(x0, y0) * (1.0 - ax) * (1.0 - ay) + at(x0 + 1, y0) * ax * (1.0 - ay) + at(x0, y0 + 1) * (1.0 - ax) * ay + at(x0 + 1, y0 + 1) * ax * ay;
        assert!((bil - s).abs() < 1e-5, "score {s} vs map {bil}");
        dense.descriptor_at(x0, y0, &mut px).unwrap();
        let n = px.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((n - 1.0).abs() < 1e-4);
    }
    assert!(dense.descriptor_at(500, 0, &mut px).is_err());

    let mut bb = AlikedBackbone::new("aliked-n16", Default::default()).unwrap();
    let out = bb.run(&RgbImage::open(&image_path("frame-000150.color.png")).unwrap().resized(480, 288).unwrap()).unwrap();
    assert_eq!(out.s8_shape, [64, 36, 60]);
    assert_eq!(out.s32_shape, [128, 9, 15]);
    assert!(out.s8.iter().chain(&out.s32).all(|v| v.is_finite()));
    assert!(bb.run(&img).is_err(), "500x300 is not a multiple of 32");
}

#[test]
fn other_variants_run_and_bad_images_are_rejected() {
    let img = RgbImage::open(&image_path("frame-000150.color.png")).unwrap();
    for (model, dim) in [("aliked-t16", 64), ("aliked-n32", 128)] {
        let mut a = Aliked::new(AlikedOptions { model: model.into(), ..Default::default() }.with_limits(0.0, Some(200))).unwrap();
        let f = a.extract(&img).unwrap();
        assert_eq!((f.len(), f.dim), (200, dim), "{model}: top-200 mode");
        assert!(f.scores[0] > f.scores[f.len() - 1], "{model}: top-k comes best first");
    }
    let mut a = Aliked::new(AlikedOptions::default()).unwrap();
    let mut bad = img.clone();
    bad.data[7] = f32::NAN;
    assert!(a.extract(&bad).is_err());
    assert!(a.extract(&RgbImage { width: 4, height: 4, data: vec![0.5; 48] }).is_err());
    assert!(a.extract(&RgbImage { width: 640, height: 480, data: vec![0.5; 10] }).is_err());
    // A flat grey image has no peaks above the threshold: the reference falls back to the mean.
    let flat = RgbImage { width: 64, height: 64, data: vec![0.5; 3 * 64 * 64] };
    assert!(a.extract(&flat).is_ok());
}

#[test]
fn graphs_from_memory_give_the_same_features() {
    use plumb_features::MemoryStore;
    let img = RgbImage::open(&image_path("frame-000175.color.png")).unwrap().resized(320, 240).unwrap();
    let store = MemoryStore::from_cache(&Aliked::graph_names("aliked-n16")).unwrap();
    let a = Aliked::from_store(AlikedOptions::default(), &store).unwrap().extract(&img).unwrap();
    let b = Aliked::new(AlikedOptions::default()).unwrap().extract(&img).unwrap();
    assert_eq!(a.keypoints, b.keypoints);
    assert_eq!(a.descriptors, b.descriptors);
    let empty = MemoryStore::default();
    let err = Aliked::from_store(AlikedOptions::default(), &empty).err().unwrap();
    assert!(err.to_string().contains("aliked-n16.dense.onnx"), "{err}");
}
