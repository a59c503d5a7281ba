//! One conformance suite for every LocalMatcher (LightGlue, mutual NN) on real ALIKED
//! features of kitchen50 frames.

mod common;

use common::*;
use plumb_features::{
    Aliked, AlikedOptions, Features, LightGlue, LightGlueOptions, LocalFeatureExtractor, LocalMatcher, MatchInput, NnMatcher, RgbImage, SparseFallback,
};

fn features(ex: &mut dyn LocalFeatureExtractor, frame: &str) -> Features {
    ex.extract(&RgbImage::open(&image_path(&format!("frame-{frame}.color.png"))).unwrap()).unwrap()
}

fn check_matcher(name: &str, m: &mut dyn LocalMatcher, a: &Features, b: &Features) {
    let (ia, ib) = (MatchInput::from(a), MatchInput::from(b));
    // An image against itself: (almost) every keypoint matches itself.
    let own = m.match_pair(&ia, &ia).unwrap();
    let identity = own.matches.iter().filter(|p| p[0] == p[1]).count();
    assert!(identity as f32 >= 0.9 * a.len() as f32, "{name}: {identity} of {} self-matches", a.len());
    assert_eq!(identity, own.matches.len(), "{name}: self-matching pairs a point with another");

    // Neighbouring frames: many matches, valid and one-to-one, ascending in A.
    let ab = m.match_pair(&ia, &ib).unwrap();
    assert!(ab.matches.len() > 100, "{name}: {} matches", ab.matches.len());
    assert_eq!(ab.matches.len(), ab.scores.len());
    assert!(ab.matches.windows(2).all(|w| w[0][0] < w[1][0]), "{name}: ascending in A");
    let mut used = vec![false; b.len()];
    for p in &ab.matches {
        assert!(p[0] < a.len() && p[1] < b.len(), "{name}: index out of range");
        assert!(!std::mem::replace(&mut used[p[1]], true), "{name}: B point {} matched twice", p[1]);
    }
    // Symmetry: B->A finds mostly the same pairs.
    let ba = m.match_pair(&ib, &ia).unwrap();
    let common = ba.matches.iter().filter(|p| ab.matches.contains(&[p[1], p[0]])).count();
    assert!(common as f32 >= 0.8 * ab.matches.len() as f32, "{name}: only {common} of {} symmetric", ab.matches.len());

    // Empty sides give no matches, broken input an error.
    let none = MatchInput { keypoints: &[], descriptors: &[], width: a.width, height: a.height };
    assert!(m.match_pair(&ia, &none).unwrap().matches.is_empty());
    assert!(m.match_pair(&none, &ib).unwrap().matches.is_empty());
    let short = MatchInput { descriptors: &a.descriptors[..a.descriptors.len() - 1], ..ia };
    assert!(m.match_pair(&short, &ib).is_err(), "{name}: truncated descriptors accepted");
}

#[test]
fn every_matcher_conforms() {
    let mut aliked = Aliked::new(AlikedOptions::default().with_limits(0.2, Some(512))).unwrap();
    let a = features(&mut aliked, "000150");
    let b = features(&mut aliked, "000160");
    let mut lg = LightGlue::new(LightGlueOptions::default()).unwrap();
    let mut nn = NnMatcher::default();
    let matchers: [(&str, &mut dyn LocalMatcher); 2] = [("lightglue", &mut lg), ("nn", &mut nn)];
    for (name, m) in matchers {
        check_matcher(name, m, &a, &b);
    }
}

#[test]
fn a_sparse_image_is_detected_again_lower_and_a_rich_one_is_untouched() {
    let with = |sparse| {
        let mut opts = AlikedOptions::default().with_limits(0.2, Some(4096));
        opts.sparse = sparse;
        features(&mut Aliked::new(opts).unwrap(), "000150")
    };
    let plain = with(None);
    let n = plain.len();
    assert!(n > 50 && !plain.sparse_fallback, "{n} keypoints");
    // Exactly enough keypoints: nothing changes (the reference's output stays exact).
    let enough = with(Some(SparseFallback { min_keypoints: n, threshold: 0.05 }));
    assert!(!enough.sparse_fallback);
    assert_eq!((enough.keypoints, enough.descriptors), (plain.keypoints.clone(), plain.descriptors.clone()));
    // One short: detected again at the lower threshold, a superset of the first detection.
    let lower = with(Some(SparseFallback { min_keypoints: n + 1, threshold: 0.05 }));
    assert!(lower.sparse_fallback && lower.len() > n, "{} keypoints after the fallback, {n} before", lower.len());
    assert!(plain.keypoints.iter().all(|k| lower.keypoints.contains(k)), "the fallback lost a keypoint of the first detection");
}

#[test]
fn plumbs_selu_kernel_gives_onnx_runtimes_features() {
    let with = |plumb_selu| {
        let mut opts = AlikedOptions::default().with_limits(0.2, Some(4096));
        opts.session.plumb_selu = plumb_selu;
        features(&mut Aliked::new(opts).unwrap(), "000150")
    };
    let (ours, theirs) = (with(true), with(false));
    assert_eq!(ours.len(), theirs.len(), "the kernels detect different keypoint counts");
    let worst_px = ours.keypoints.iter().zip(&theirs.keypoints).map(|(a, b)| (a[0] - b[0]).abs().max((a[1] - b[1]).abs())).fold(0.0, f32::max);
    let worst_desc = ours.descriptors.iter().zip(&theirs.descriptors).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    let worst_score = ours.scores.iter().zip(&theirs.scores).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(worst_px < 1e-3 && worst_desc < 1e-4 && worst_score < 1e-5, "keypoints {worst_px} px, descriptors {worst_desc}, scores {worst_score} apart");
}

#[test]
fn without_the_memory_arena_the_features_and_matches_are_the_same() {
    let run = |memory_arena| {
        let mut aliked = AlikedOptions::default().with_limits(0.2, Some(1024));
        aliked.session.memory_arena = memory_arena;
        let mut ex = Aliked::new(aliked).unwrap();
        let (a, b) = (features(&mut ex, "000150"), features(&mut ex, "000155"));
        let mut glue = LightGlueOptions::default();
        glue.session.memory_arena = memory_arena;
        let m = LightGlue::new(glue).unwrap().match_pair(&MatchInput::from(&a), &MatchInput::from(&b)).unwrap();
        (a, m.matches)
    };
    let ((with, with_matches), (without, without_matches)) = (run(true), run(false));
    assert_eq!(with.keypoints, without.keypoints, "the arena changed the keypoints");
    assert_eq!(with.descriptors, without.descriptors, "the arena changed the descriptors");
    assert!(!with_matches.is_empty());
    assert_eq!(with_matches, without_matches, "the arena changed LightGlue's matches");
}
