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
