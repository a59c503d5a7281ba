//! A look-alike place, end to end: `plumb-build synth` makes ci hall seed 19, whose first query
//! frame shows an orange cabinet that also stands, turned round, in the opposite corner 11 m
//! away. `plumb-build build` maps the keyframes of both corners (39 of the 203, so the build
//! is quick), and `plumb-run replay --method hgvl` localises that frame. The mapping run saw
//! the far cabinet from the frame's own distance and the near one from further back, so the
//! far corner wins on inliers (about 140 against 30): without the appearance check HGVL
//! publishes a pose 177 deg / 11 m off. With it, the map rendered at the two poses shows
//! which corner the whole frame looks like, and the frame is refused as ambiguous.
//!
//! The same map has the opposite case too: query frame 80 wins with 66 inliers against a rival
//! of 20 (8 m away) that the rival test alone refuses for; the render at the rival shows none of
//! the frame (correlation about 0, against 0.8 at the winner), so the renders settle it and
//! the pose (within 1 deg / 7 cm of the truth) is published.

use std::path::Path;
use std::process::{Command, Output};

use plumb_hil_tests::workspace_binary;

/// Keyframes of the start corner (where query frame 0 is), the opposite corner and the pass
/// by it later in the mapping run.
const MAP: [std::ops::RangeInclusive<u32>; 3] = [20..=32, 58..=70, 122..=134];

fn run(bin: &str, args: &[&str]) -> Output {
    Command::new(workspace_binary(bin)).args(args).output().unwrap()
}

fn ok(o: &Output, what: &str) {
    assert!(o.status.success(), "{what} failed: {}", String::from_utf8_lossy(&o.stderr));
}

/// `frames` of dataset folder `from` (every file of each) into the dataset folder `to`.
fn subset(from: &Path, to: &Path, frames: impl IntoIterator<Item = u32>) {
    std::fs::create_dir_all(to).unwrap();
    std::fs::copy(from.join("camera-intrinsics.txt"), to.join("camera-intrinsics.txt")).unwrap();
    // The timestamps file lists every frame of the run; the subset goes without.
    let toml = std::fs::read_to_string(from.join("dataset.toml")).unwrap();
    let toml: String = toml.lines().filter(|l| !l.starts_with("timestamps")).map(|l| format!("{l}\n")).collect();
    std::fs::write(to.join("dataset.toml"), toml).unwrap();
    for n in frames {
        for part in ["color.png", "depth.png", "pose.txt"] {
            let name = format!("frame-{n:06}.{part}");
            std::fs::copy(from.join(&name), to.join(&name)).unwrap();
        }
    }
}

#[test]
fn a_look_alike_corner_that_wins_on_inliers_is_refused_by_how_the_map_looks_there() {
    let dir = tempfile::tempdir().unwrap();
    let hall = dir.path().join("hall");
    ok(&run("plumb-build", &["synth", "--preset", "ci", "--seed", "19", "--out", hall.to_str().unwrap()]), "synth");
    let mapping = dir.path().join("mapping");
    subset(&hall.join("mapping"), &mapping, MAP.iter().cloned().flatten());
    let query = dir.path().join("query");
    subset(&hall.join("query"), &query, [0, 80]);
    let noscr = dir.path().join("noscr.toml");
    std::fs::write(&noscr, "[scr]\nenabled = false\n").unwrap();
    let bundle = dir.path().join("twins.plumb");
    let args = ["build", "--renders-per-keyframe", "0", "--quiet", "--dataset", mapping.to_str().unwrap(), "--config", noscr.to_str().unwrap()];
    ok(&run("plumb-build", &[&args[..], &["--out", bundle.to_str().unwrap()]].concat()), "build");

    let replay = |name: &str, config: &str| -> Vec<serde_json::Value> {
        let cfg = dir.path().join(format!("{name}.toml"));
        std::fs::write(&cfg, config).unwrap();
        let report = dir.path().join(format!("{name}.json"));
        let o = run(
            "plumb-run",
            &[
                "replay",
                "--bundle",
                bundle.to_str().unwrap(),
                "--sequence",
                query.to_str().unwrap(),
                "--method",
                "hgvl",
                "--quiet",
                "--config",
                cfg.to_str().unwrap(),
                "--report",
                report.to_str().unwrap(),
            ],
        );
        ok(&o, "replay");
        let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
        r["frames"].as_array().unwrap().clone()
    };

    // Without the check: the far corner's cabinet wins, and the pose is the wrong corner's.
    let unchecked_frames = replay("unchecked", "[hgvl.acceptance.appearance]\nenabled = false\n");
    let unchecked = &unchecked_frames[0];
    assert_eq!(unchecked["localized"], true, "{unchecked}");
    assert!(unchecked["rot_err_deg"].as_f64().unwrap() > 90.0 && unchecked["trans_err_m"].as_f64().unwrap() > 5.0, "{unchecked}");
    let rival = &unchecked["details"]["quality"]["rival"];
    assert!(rival["apart_m"].as_f64().unwrap() > 5.0, "the true corner is the rival: {rival}");
    assert!(unchecked["details"]["quality"]["appearance"].is_null(), "{unchecked}");

    // With it (the default): the rival's render is the frame's view, the winner's is not.
    // Frame 80 is a weak fix under `[hgvl.acceptance.weak]`'s confidence floor (its render
    // vouches for it, below); the settling is seen with that floor off.
    const WEAK_OFF: &str = "[hgvl.acceptance.weak]\nmin_confidence = 0.0\n";
    let checked_frames = replay("checked", WEAK_OFF);
    let checked = &checked_frames[0];
    assert_eq!(checked["localized"], false, "{checked}");
    let failure = checked["failure"].as_str().unwrap();
    assert!(failure.contains("ambiguous") && failure.contains("looks as much like the frame"), "{failure}");
    let seen = &checked["details"]["quality"]["appearance"];
    let (winner, rival) = (seen["winner_ncc"].as_f64().unwrap(), seen["rival_ncc"].as_f64().unwrap());
    assert!(rival > winner + 0.1, "the true corner resembles the frame clearly more: {seen}");
    assert!(checked["confidence"].as_f64() == Some(0.0), "no pose, no confidence: {checked}");

    // Frame 80: the rival test alone refuses, the renders settle it for the winner.
    let (refused, settled) = (&unchecked_frames[1], &checked_frames[1]);
    assert_eq!(refused["localized"], false, "{refused}");
    assert!(refused["failure"].as_str().unwrap().contains("ambiguous: a second pose"), "{refused}");
    let never = replay("never", &format!("{WEAK_OFF}[hgvl.acceptance.appearance]\nsettle_margin = 3.0\n"));
    assert_eq!(never[1]["localized"], false, "the check on but settling nothing: {}", never[1]);
    assert_eq!(settled["localized"], true, "{settled}");
    assert!(settled["rot_err_deg"].as_f64().unwrap() < 2.0 && settled["trans_err_m"].as_f64().unwrap() < 0.1, "{settled}");
    let seen = &settled["details"]["quality"]["appearance"];
    let (winner, rival) = (seen["winner_ncc"].as_f64().unwrap(), seen["rival_ncc"].as_f64().unwrap());
    assert!(winner - rival >= 0.3, "settled by the renders: {seen}");

    // With every default the frame is still localised, and frame 0 refused: the map rendered
    // at frame 80's weak fix looks like the frame, which vouches for it at the working
    // resolution; without that vouch a coarser try publishes it.
    let defaults = replay("defaults", "");
    assert_eq!(defaults[0]["localized"], false, "{}", defaults[0]);
    let at_80 = &defaults[1];
    assert_eq!(at_80["localized"], true, "{at_80}");
    assert!(at_80["rot_err_deg"].as_f64().unwrap() < 2.0 && at_80["trans_err_m"].as_f64().unwrap() < 0.1, "{at_80}");
    assert_eq!(at_80["details"]["quality"]["vouched_by_render"], true, "{at_80}");
    assert!(at_80["confidence"].as_f64().unwrap() < 0.9, "under the floor, published by its render: {at_80}");
    assert!(at_80["details"]["coarse"].as_array().is_some_and(|c| c.is_empty()), "at the working resolution: {at_80}");
    let unvouched = replay("unvouched", "[hgvl.acceptance.weak]\nvouch_ncc = 2.0\n");
    let (coarse, at_80) = (&unvouched[1]["details"]["coarse"], &unvouched[1]);
    assert_eq!(at_80["localized"], true, "{at_80}");
    assert!(at_80["rot_err_deg"].as_f64().unwrap() < 2.0 && at_80["trans_err_m"].as_f64().unwrap() < 0.1, "{at_80}");
    assert!(coarse[0]["failure"].is_null() && coarse[0]["scale"].as_f64().unwrap() < 1.0, "published by a coarser try: {coarse}");
    assert!(settled["details"]["coarse"].as_array().is_some_and(|c| c.is_empty()), "without the floor, at the working resolution: {settled}");
}
