//! LightGlue (ALIKED) against the reference's matches on three kitchen50 pairs, with the
//! reference's adaptive depth/width (early stopping, pruning) and without: >= 90 % of the
//! reference matches reproduced, and few extra ones.

mod common;

use common::*;
use plumb_features::{LightGlue, LightGlueOptions, MatchInput};

const PAIRS: [(&str, &str); 3] = [("000150", "000160"), ("000150", "000175"), ("000175", "000199")];

fn check(opts: LightGlueOptions, prefix: &str) {
    let mut lg = LightGlue::new(opts).expect("models provisioned by setup");
    for (a, b) in PAIRS {
        let ga = golden(&format!("aliked-n16_{a}.json"));
        let gb = golden(&format!("aliked-n16_{b}.json"));
        let gm = golden(&format!("{prefix}_{a}_{b}.json"));
        let (ka, da) = (pairs_f32(&ga["keypoints"]), rows_f32(&ga["descriptors"]));
        let (kb, db) = (pairs_f32(&gb["keypoints"]), rows_f32(&gb["descriptors"]));
        let ia = MatchInput { keypoints: &ka, descriptors: &da, width: 640, height: 480 };
        let ib = MatchInput { keypoints: &kb, descriptors: &db, width: 640, height: 480 };
        let m = lg.match_pair(&ia, &ib).unwrap();
        let ref_m = index_pairs(&gm["matches"]);
        let ref_s = floats(&gm["scores"]);
        let mut found = 0;
        let mut score_err: f32 = 0.0;
        for (r, rm) in ref_m.iter().enumerate() {
            if let Some(k) = m.matches.iter().position(|x| x == rm) {
                found += 1;
                score_err = score_err.max((m.scores[k] - ref_s[r]).abs());
            }
        }
        let frac = found as f32 / ref_m.len() as f32;
        let extra = m.matches.len() - found;
        let stop = gm["stop_layer"].as_u64().unwrap() as usize;
        println!(
            "{prefix} {a}-{b}: {} ours / {} reference matches, {:.2} % reproduced, {extra} extra, max |score diff| {score_err:.2e}, layers {} (reference {stop})",
            m.matches.len(),
            ref_m.len(),
            100.0 * frac,
            m.layers_run
        );
        assert!(frac >= 0.90, "{prefix} {a}-{b}: only {:.1} % of reference matches", 100.0 * frac);
        assert!(extra as f32 <= 0.1 * ref_m.len() as f32, "{prefix} {a}-{b}: {extra} extra matches");
        assert!(m.matches.windows(2).all(|w| w[0][0] < w[1][0]), "matches ordered by ascending index in A");
        assert!(m.scores.iter().all(|&s| s > 0.1 && s <= 1.0));
        assert!(m.layers_run.abs_diff(stop) <= 1, "{prefix} {a}-{b}: ran {} layers, reference {stop}", m.layers_run);
    }
}

#[test]
fn lightglue_adaptive_reproduces_the_reference_matches() {
    check(LightGlueOptions::default(), "lightglue");
}

#[test]
fn lightglue_all_layers_reproduces_the_reference_matches() {
    check(LightGlueOptions::non_adaptive(), "lightglue-nonadaptive");
}

#[test]
fn lightglue_handles_empty_and_bad_input() {
    let mut lg = LightGlue::new(LightGlueOptions::default()).unwrap();
    let k = [[10.0f32, 20.0]];
    let d = vec![0.1f32; 128];
    let one = MatchInput { keypoints: &k, descriptors: &d, width: 640, height: 480 };
    let none = MatchInput { keypoints: &[], descriptors: &[], width: 640, height: 480 };
    assert!(lg.match_pair(&one, &none).unwrap().matches.is_empty());
    let short = MatchInput { keypoints: &k, descriptors: &d[..64], width: 640, height: 480 };
    assert!(lg.match_pair(&one, &short).is_err());
    let nan = [[f32::NAN, 1.0f32]];
    let bad = MatchInput { keypoints: &nan, descriptors: &d, width: 640, height: 480 };
    assert!(lg.match_pair(&bad, &one).is_err());
}

#[test]
fn a_shorter_fixed_stack_runs_exactly_its_layers() {
    let ga = golden("aliked-n16_000150.json");
    let gb = golden("aliked-n16_000160.json");
    let (ka, da) = (pairs_f32(&ga["keypoints"]), rows_f32(&ga["descriptors"]));
    let (kb, db) = (pairs_f32(&gb["keypoints"]), rows_f32(&gb["descriptors"]));
    let ia = MatchInput { keypoints: &ka, descriptors: &da, width: 640, height: 480 };
    let ib = MatchInput { keypoints: &kb, descriptors: &db, width: 640, height: 480 };
    let mut lg = LightGlue::new(LightGlueOptions { n_layers: 3, ..LightGlueOptions::non_adaptive() }).unwrap();
    let m = lg.match_pair(&ia, &ib).unwrap();
    assert_eq!(m.layers_run, 3);
    // Fewer layers, still mostly the full model's matches.
    let full = index_pairs(&golden("lightglue-nonadaptive_000150_000160.json")["matches"]);
    let common = m.matches.iter().filter(|p| full.contains(p)).count();
    println!("3 layers: {} matches, {common} shared with the 9-layer reference ({})", m.matches.len(), full.len());
    assert!(common as f32 >= 0.7 * full.len() as f32);
    assert!(LightGlue::new(LightGlueOptions { n_layers: 0, ..Default::default() }).is_err());
}
