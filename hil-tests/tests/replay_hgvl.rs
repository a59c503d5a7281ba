//! `plumb-run replay --method hgvl` end to end, as separate processes: `plumb-build build` maps
//! 12 real kitchen50 frames (even numbers), the odd frames in between are localised. Garbage
//! and wrong-size frames in the sequence are flagged and skipped without ending the replay;
//! the report and the poses file keep their documented keys and format. `replay --method scr
//! --escalate-after N` hands the frame to HGVL after N frames without an SCR pose, as the live
//! service escalates.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;

use plumb_hil_tests::{KITCHEN50 as KITCHEN, build_kitchen_bundle, build_kitchen_bundle_with_scr, kitchen_frames, workspace_binary};

const MAP: [u32; 12] = [150, 152, 154, 156, 158, 160, 162, 164, 166, 168, 170, 172];
const QUERIES: [u32; 6] = [151, 155, 159, 163, 167, 171];
/// Every frame between the keyframes, 151 to 173: denser, for the tracking between fixes.
const ODD_QUERIES: [u32; 12] = [151, 153, 155, 157, 159, 161, 163, 165, 167, 169, 171, 173];

fn copy_frames(ds: &Path, numbers: &[u32]) {
    kitchen_frames(ds, numbers).unwrap();
}

fn run(bin: &str, args: &[&str]) -> Output {
    Command::new(workspace_binary(bin)).args(args).output().unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Maps the even frames (keyframes only, no SCR: this test is about HGVL).
fn bundle(dir: &Path) -> PathBuf {
    build_kitchen_bundle(dir, &MAP)
}

#[test]
fn replay_hgvl_localises_real_frames_and_flags_garbage() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = bundle(dir.path());
    let seq = dir.path().join("query");
    copy_frames(&seq, &QUERIES);
    // Garbage: random bytes named as a PNG, and a readable PNG of the wrong size. Both carry a
    // pose so they count as queries (misses).
    std::fs::write(seq.join("frame-000901.color.png"), (0..5000u32).map(|i| (i.wrapping_mul(2654435761) >> 24) as u8).collect::<Vec<_>>()).unwrap();
    image::RgbImage::from_pixel(64, 48, image::Rgb([90, 90, 90])).save(seq.join("frame-000903.color.png")).unwrap();
    for n in [901, 903] {
        std::fs::copy(Path::new(KITCHEN).join("frame-000151.pose.txt"), seq.join(format!("frame-{n:06}.pose.txt"))).unwrap();
    }
    let report = dir.path().join("r.json");
    let poses = dir.path().join("poses.txt");
    let replay = |extra: &[&str]| {
        let mut args = vec!["replay", "--bundle", bundle.to_str().unwrap(), "--sequence", seq.to_str().unwrap(), "--method", "hgvl", "--quiet"];
        args.extend_from_slice(extra);
        run("plumb-run", &args)
    };
    let o = replay(&["--report", report.to_str().unwrap(), "--poses-out", poses.to_str().unwrap()]);
    assert!(o.status.success(), "replay failed: {}", text(&o.stderr));
    let table = text(&o.stdout);
    assert!(table.contains("recall") && table.contains("0.5deg_0.02m") && table.contains("p95"), "{table}");

    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(r["queries"], 8);
    assert_eq!(r["wrong_poses"], 0, "no published pose more than 10 deg or 1 m off");
    for key in ["0.5deg_0.02m", "1.5deg_0.05m", "3deg_0.1m", "5deg_0.5m", "10deg_1m", "5deg_0.05m"] {
        assert!(r["recall"][key].is_f64(), "recall lacks {key}: {}", r["recall"]);
    }
    for key in ["p50", "p95", "p99", "max"] {
        assert!(r["latency_ms"][key].as_f64().unwrap() > 0.0, "latency_ms.{key}");
    }
    let frames = r["frames"].as_array().unwrap();
    let by_name = |n: u32| frames.iter().find(|f| f["name"] == format!("frame-{n:06}")).unwrap();
    assert!(by_name(901)["failure"].as_str().unwrap().contains("unreadable"), "{}", by_name(901));
    assert!(by_name(903)["failure"].as_str().unwrap().contains("64x48"), "{}", by_name(903));
    assert_eq!(by_name(901)["confidence"].as_f64(), Some(0.0), "no pose, no confidence");
    // The six real frames sit between mapped frames 2 cm - 5 cm apart: every one is localised
    // well, and recall counts the two garbage frames as misses (6 of 8 = 75 %).
    let localized = r["localized"].as_u64().unwrap();
    assert_eq!(localized, 6, "{}", serde_json::to_string_pretty(frames).unwrap());
    assert!(r["recall"]["3deg_0.1m"].as_f64().unwrap() >= 74.9, "{}", r["recall"]);
    assert!(r["recall"]["1.5deg_0.05m"].as_f64().unwrap() >= 62.4, "{}", r["recall"]);
    assert!(r["median_trans_m"].as_f64().unwrap() < 0.05, "{}", r["median_trans_m"]);
    for n in QUERIES {
        let f = by_name(n);
        assert!(f["inliers"].as_u64().unwrap() >= 15, "{f}");
        // Confidence is [hgvl.confidence]'s P(within 1.5° / 5 cm): these poses are tight and
        // well spread, so it is high, and the report carries HGVL's own number.
        let confidence = f["confidence"].as_f64().unwrap();
        assert!(confidence > 0.5 && confidence <= 1.0, "{f}");
        assert_eq!(f["details"]["confidence"].as_f64(), Some(confidence), "{f}");
        assert!(f["rot_err_deg"].as_f64().unwrap() < 3.0 && f["trans_err_m"].as_f64().unwrap() < 0.1, "{f}");
        // The accepted pose was refined against the views that see it (guided matching and
        // the depth-noise-weighted solve), within the bounds of configs/runtime.toml.
        let refinement = &f["details"]["refinement"];
        assert!(refinement["views"].as_u64().unwrap() >= 1 && refinement["applied"] == true, "{f}");
        assert!(refinement["inliers"].as_u64().unwrap() >= 15, "{refinement}");
        assert!(refinement["shift_deg"].as_f64().unwrap() <= 1.0 && refinement["shift_m"].as_f64().unwrap() <= 0.1, "{refinement}");
    }
    assert!(frames.iter().all(|f| f["localized"] == true || f["details"]["refinement"].is_null()), "only accepted poses are refined");

    // Poses file: one `name tx ty tz qx qy qz qw` line per localised frame, unit quaternions.
    let lines: Vec<String> = std::fs::read_to_string(&poses).unwrap().lines().map(str::to_string).collect();
    assert_eq!(lines.len(), 6);
    for (line, n) in lines.iter().zip(QUERIES) {
        let parts: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(parts.len(), 8, "{line}");
        assert_eq!(parts[0], format!("frame-{n:06}"));
        let v: Vec<f64> = parts[1..].iter().map(|p| p.parse().unwrap()).collect();
        let qn = (v[3] * v[3] + v[4] * v[4] + v[5] * v[5] + v[6] * v[6]).sqrt();
        assert!((qn - 1.0).abs() < 1e-6, "{line}");
    }

    // Candidates matched two at a time, on two threads: the same poses as one at a time.
    let parallel = dir.path().join("parallel.toml");
    std::fs::write(&parallel, "[hgvl.lightglue]\nparallel_pairs = 2\n").unwrap();
    let parallel_poses = dir.path().join("parallel-poses.txt");
    let o = replay(&["--config", parallel.to_str().unwrap(), "--poses-out", parallel_poses.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert_eq!(std::fs::read_to_string(&parallel_poses).unwrap().lines().collect::<Vec<_>>(), lines, "parallel_pairs = 2 changed a pose");

    // The same trajectory for TUM's tools (header, frame index as timestamp: the folder has
    // no timestamps) and as COLMAP images.txt (world-to-camera, name, empty points line).
    let tum = dir.path().join("poses.tum");
    let colmap = dir.path().join("images.txt");
    for (file, format) in [(&tum, "tum"), (&colmap, "colmap")] {
        let o = replay(&["--poses-out", file.to_str().unwrap(), "--poses-format", format]);
        assert!(o.status.success(), "{}", text(&o.stderr));
    }
    let tum = std::fs::read_to_string(&tum).unwrap();
    let tum: Vec<&str> = tum.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(tum.len(), 6);
    for (t, plumb) in tum.iter().zip(&lines) {
        assert_eq!(t.split_whitespace().skip(1).collect::<Vec<_>>(), plumb.split_whitespace().skip(1).collect::<Vec<_>>(), "same pose: {t} / {plumb}");
    }
    let colmap = std::fs::read_to_string(&colmap).unwrap();
    let records: Vec<&str> = colmap.lines().filter(|l| !l.starts_with('#') && !l.is_empty()).collect();
    assert_eq!(records.len(), 6);
    for (rec, n) in records.iter().zip(QUERIES) {
        let parts: Vec<&str> = rec.split_whitespace().collect();
        assert_eq!((parts.len(), parts[8], parts[9].to_string()), (10, "1", format!("frame-{n:06}.color.png")), "{rec}");
    }

    // A noisy prior restricts retrieval to overlapping views and still localises.
    let o = replay(&["--prior", "gt-noise", "--report", report.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(r["localized"], 6);
    let f = &r["frames"][0]["details"]["candidates"][0];
    assert!(f["overlap"].as_f64().unwrap() >= 0.25, "{f}");

    // The tracking prior is the previous frame's own result, never ground truth: the first frame
    // has none (no overlap score), the next ones the pose just published.
    let o = replay(&["--prior", "track", "--report", report.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!((r["prior"].as_str(), r["localized"].as_u64()), (Some("track"), Some(6)), "{}", r["frames"]);
    assert!(r["frames"][0]["details"]["candidates"][0]["overlap"].is_null(), "{}", r["frames"][0]);
    assert!(r["frames"][1]["details"]["candidates"][0]["overlap"].as_f64().is_some(), "{}", r["frames"][1]);

    // Multi-frame fix: two captures of the same view (frame-000951 is a copy of frame-000151; one
    // frame named twice is refused) agree; a frame taken 9 cm and 12 deg away is rejected as not
    // stationary; two disagreeing frames give no fix (exit 1).
    for part in ["color.png", "pose.txt"] {
        std::fs::copy(seq.join(format!("frame-000151.{part}")), seq.join(format!("frame-000951.{part}"))).unwrap();
    }
    let fix =
        |frames: &str| run("plumb-run", &["fix", "--bundle", bundle.to_str().unwrap(), "--sequence", seq.to_str().unwrap(), "--frames", frames, "--json"]);
    let o = fix("frame-000151,frame-000151,frame-000171");
    assert_eq!(o.status.code(), Some(2), "one frame named twice is not a fix: {}", text(&o.stdout));
    let o = fix("frame-000151,frame-000951,frame-000171");
    assert!(o.status.success(), "{}", text(&o.stderr));
    let f: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(f["fix"], true);
    assert_eq!(f["rejected"], serde_json::json!(["frame-000171"]), "{f}");
    assert!(f["spread_trans_m"].as_f64().unwrap() < 1e-9, "{f}");
    let o = fix("frame-000151,frame-000171");
    assert_eq!(o.status.code(), Some(1), "{}", text(&o.stdout));
    let f: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(f["fix"], false);
    assert!(f["reason"].as_str().unwrap().contains("agree"), "{f}");

    // The library refuses bad frames with a clear error instead of guessing.
    let mut hgvl = plumb_hgvl::Hgvl::open(&std::sync::Arc::new(plumb_bundle::Bundle::load(&bundle).unwrap()), &Default::default()).unwrap();
    let cam = plumb_geometry::Camera::pinhole(640, 480, 525.0, 525.0, 320.0, 240.0);
    let grey = plumb_features::RgbImage::from_rgb8(640, 480, &vec![128u8; 640 * 480 * 3]).unwrap();
    let small = plumb_features::RgbImage::from_rgb8(64, 48, &vec![128u8; 64 * 48 * 3]).unwrap();
    let e = hgvl.localise(&small, &cam, None).unwrap_err().to_string();
    assert!(e.contains("64x48") && e.contains("640x480"), "{e}");
    let mut nan = grey.clone();
    nan.data[7] = f32::NAN;
    assert!(hgvl.localise(&nan, &cam, None).unwrap_err().to_string().contains("non-finite"));
    let mut bad_prior = plumb_geometry::Pose::identity();
    bad_prior.translation.vector.x = f64::INFINITY;
    assert!(hgvl.localise(&grey, &cam, Some(&bad_prior)).unwrap_err().to_string().contains("prior"));
    // A uniform grey frame matches nothing: no pose, with the reason, not an error.
    let r = hgvl.localise(&grey, &cam, None).unwrap();
    assert!(r.pose().is_none() && r.outcome.no_pose().is_some(), "{:?}", r.outcome);

    // Bad invocations: one line on stderr naming the problem, exit 2.
    let damaged = dir.path().join("damaged.plumb");
    let mut bytes = std::fs::read(&bundle).unwrap();
    bytes.truncate(bytes.len() / 2);
    std::fs::write(&damaged, bytes).unwrap();
    for (args, want) in [
        (vec!["--bundle", damaged.to_str().unwrap(), "--sequence", seq.to_str().unwrap()], "damaged.plumb"),
        (vec!["--bundle", bundle.to_str().unwrap(), "--sequence", "/nonexistent/seq"], "/nonexistent/seq"),
    ] {
        let mut a = vec!["replay", "--method", "hgvl"];
        a.extend(args);
        let o = run("plumb-run", &a);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains(want), "{err}");
        assert!(o.stdout.is_empty());
    }
}

#[test]
fn replay_scr_escalates_to_hgvl_after_lost_frames_as_the_live_service_does() {
    let dir = tempfile::tempdir().unwrap();
    // A head of 30 steps: SCR gives (almost) no pose, so the replay has to escalate.
    let bundle = build_kitchen_bundle_with_scr(dir.path(), &MAP, 30);
    let seq = dir.path().join("query");
    copy_frames(&seq, &QUERIES);
    let report = dir.path().join("r.json");
    let args = |n: &str| {
        let a = ["replay", "--bundle", bundle.to_str().unwrap(), "--sequence", seq.to_str().unwrap(), "--method", "scr", "--prior", "track", "--quiet"];
        let mut a: Vec<String> = a.iter().map(|s| s.to_string()).collect();
        a.extend(["--escalate-after".into(), n.into(), "--report".into(), report.to_str().unwrap().into()]);
        a
    };
    let o = Command::new(workspace_binary("plumb-run")).args(args("1")).output().unwrap();
    assert!(o.status.success(), "replay failed: {}", text(&o.stderr));
    assert!(text(&o.stdout).contains("escalated"), "{}", text(&o.stdout));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let frames = r["frames"].as_array().unwrap();
    let escalated: Vec<&serde_json::Value> = frames.iter().filter(|f| f["escalated"] == true).collect();
    assert_eq!(r["escalations"].as_u64().unwrap() as usize, escalated.len());
    assert!(!escalated.is_empty(), "a lost SCR escalates: {}", r["frames"]);
    // The first frame cannot escalate (nothing was lost yet); every escalated frame follows a
    // frame without a pose, and HGVL localises these real frames (its details, not SCR's).
    assert_ne!(frames[0]["escalated"], true);
    for (i, f) in frames.iter().enumerate().filter(|(_, f)| f["escalated"] == true) {
        assert_eq!(frames[i - 1]["localized"], false, "frame {i} escalated after a localised frame");
        assert_eq!(f["localized"], true, "HGVL localises kitchen frame {i}: {f}");
        assert!(f["details"].is_object() && f["details"].get("soft_inliers").is_none(), "HGVL's details, not SCR's: {f}");
    }
    assert_eq!(r["wrong_poses"], 0);
    // Without --escalate-after nothing escalates and the report says so.
    let mut plain = args("1");
    plain.truncate(plain.len() - 4);
    plain.extend(["--report".into(), report.to_str().unwrap().into()]);
    assert!(Command::new(workspace_binary("plumb-run")).args(&plain).output().unwrap().status.success());
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(r["escalations"], 0);
    assert!(r["frames"].as_array().unwrap().iter().all(|f| f.get("escalated").is_none()));
    // Escalation is SCR's: with --method hgvl it is refused with a clear error.
    let o =
        run("plumb-run", &["replay", "--bundle", bundle.to_str().unwrap(), "--sequence", seq.to_str().unwrap(), "--method", "hgvl", "--escalate-after", "3"]);
    assert!(!o.status.success() && text(&o.stderr).contains("--escalate-after"), "{}", text(&o.stderr));
}

#[test]
fn guided_tracking_holds_the_pose_at_the_prior_without_scr_after_the_first_pose() {
    // `[hgvl.guided] refine_scr` with `at_prior` (configs/scr-guided.toml): after the first pose
    // every frame is localised by guided matching at the previous frame's pose, SCR is not
    // run, and nothing escalates, with a head too weak to give a pose by itself.
    let data = TrackedReplay::new(&QUERIES);
    let replay = |config: &str, name: &str| data.run(name, config, "1", "0");
    let tracked = replay("[hgvl.guided]\nrefine_scr = true\n", "at-prior");
    let frames = tracked["frames"].as_array().unwrap();
    assert_eq!(tracked["wrong_poses"], 0);
    // The first pose comes from SCR's pose refined, or from HGVL after a lost frame.
    let first = frames.iter().position(|f| f["localized"] == true).expect("a first pose");
    assert!(first <= 1 && tracked["escalations"].as_u64().unwrap() <= 1, "the pose is never lost again: {}", tracked["frames"]);
    for f in &frames[first + 1..] {
        assert_eq!(f["localized"], true, "{f}");
        assert_eq!(f["details"]["guided"]["seed"], "prior", "{f}");
        assert!(f["details"].get("soft_inliers").is_none(), "SCR did not run: {f}");
        assert!(f["trans_err_m"].as_f64().unwrap() < 0.05 && f["rot_err_deg"].as_f64().unwrap() < 1.5, "{f}");
        let stages: Vec<&str> = f["stages_ms"].as_array().unwrap().iter().map(|s| s[0].as_str().unwrap()).collect();
        assert_eq!(stages, ["features", "matching", "pnp", "refine"], "{f}");
    }
    // Without `at_prior` every guided try starts from SCR's pose.
    let scr_seeded = replay("[hgvl.guided]\nrefine_scr = true\nat_prior = false\n", "scr-seeded");
    for f in scr_seeded["frames"].as_array().unwrap().iter().filter(|f| f["escalated"] != true) {
        if let Some(seed) = f["details"]["guided"].get("seed") {
            assert_eq!(seed, "scr", "{f}");
        }
    }
}

/// Kitchen50 frame `n`: the image, the camera and the ground-truth pose (camera-to-world).
fn kitchen_frame(n: u32) -> (plumb_features::RgbImage, plumb_geometry::Camera, plumb_geometry::Pose) {
    let img = image::open(Path::new(KITCHEN).join(format!("frame-{n:06}.color.png"))).unwrap().to_rgb8();
    let rgb = plumb_features::RgbImage::from_rgb8(img.width() as usize, img.height() as usize, img.as_raw()).unwrap();
    let camera = plumb_geometry::Camera::pinhole(img.width(), img.height(), 525.0, 525.0, 320.0, 240.0);
    let text = std::fs::read_to_string(Path::new(KITCHEN).join(format!("frame-{n:06}.pose.txt"))).unwrap();
    let v: Vec<f64> = text.split_whitespace().map(|t| t.parse().unwrap()).collect();
    let pose = plumb_geometry::pose::pose_from_matrix(&nalgebra::Matrix4::from_row_slice(&v)).unwrap();
    (rgb, camera, pose)
}

#[test]
fn guided_localisation_turns_a_rough_pose_into_a_centimetre_one_and_refuses_a_wrong_one() {
    // What the continuous loop's guided refinement ([hgvl.guided] refine_scr) does with SCR's
    // pose: a seed 6 cm and 2 degrees off (about 35 px at the kitchen's 1-2 m, as 0.4 m / 4
    // degrees are at a hall's 3-10 m) comes back within centimetres; a seed in another place
    // gives no pose, never a confident wrong one.
    let dir = tempfile::tempdir().unwrap();
    let bundle = Arc::new(plumb_bundle::Bundle::load(bundle(dir.path())).unwrap());
    let mut hgvl = plumb_hgvl::Hgvl::open(&bundle, &plumb_hgvl::HgvlOptions::default()).unwrap();
    let turn = nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::new(0.0, 2f64.to_radians(), 0.0));
    for n in [155, 163] {
        let (rgb, camera, truth) = kitchen_frame(n);
        let mut seed = truth;
        seed.translation.vector += nalgebra::Vector3::new(0.04, -0.02, 0.04);
        seed.rotation = turn * seed.rotation;
        let r = hgvl.localise_at(&rgb, &camera, &seed).unwrap();
        let pose = r.pose().unwrap_or_else(|| panic!("frame {n}: no pose from a seed 6 cm / 2 deg off: {:?}", r.outcome));
        let e = plumb_geometry::metrics::pose_errors(&pose, &truth);
        assert!(e.trans_m < 0.05 && e.rot_deg < 1.5, "frame {n}: {e:?}");
        assert!(r.candidates.is_empty() && r.matched_candidates >= 1, "guided: views searched, no retrieval");
        // Two metres back and turned half round: the views that see that pose do not show this
        // frame, so nothing passes the acceptance.
        let mut elsewhere = truth;
        elsewhere.translation.vector += nalgebra::Vector3::new(0.0, 0.0, -2.0);
        elsewhere.rotation = nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::new(0.0, std::f64::consts::PI, 0.0)) * elsewhere.rotation;
        let r = hgvl.localise_at(&rgb, &camera, &elsewhere).unwrap();
        if let Some(p) = r.pose() {
            let e = plumb_geometry::metrics::pose_errors(&p, &truth);
            assert!(!e.is_wrong(), "frame {n}: a wrong pose from a wrong seed: {e:?}");
        }
    }
    // A non-finite seed is a bad input, not a pose.
    let (rgb, camera, mut bad) = kitchen_frame(155);
    bad.translation.vector.x = f64::NAN;
    assert!(hgvl.localise_at(&rgb, &camera, &bad).is_err());
}

#[test]
fn the_ransac_budget_publishes_the_same_poses_and_nothing_from_noise() {
    // `[hgvl.ransac_budget]` stops PnP's sampling once a publishable pose would have been
    // found: every pose the fix publishes must be the one the full search gives, to the bit,
    // and a frame of noise (no publishable pose) still gives none.
    let dir = tempfile::tempdir().unwrap();
    let bundle = Arc::new(plumb_bundle::Bundle::load(bundle(dir.path())).unwrap());
    let full = plumb_hgvl::HgvlOptions { ransac_budget: plumb_hgvl::RansacBudgetOptions { enabled: false, ..Default::default() }, ..Default::default() };
    let mut searched = plumb_hgvl::Hgvl::open(&bundle, &full).unwrap();
    let mut budgeted = plumb_hgvl::Hgvl::open(&bundle, &plumb_hgvl::HgvlOptions::default()).unwrap();
    for n in QUERIES {
        let (rgb, camera, truth) = kitchen_frame(n);
        let a = searched.localise(&rgb, &camera, None).unwrap();
        let b = budgeted.localise(&rgb, &camera, None).unwrap();
        let pose = b.pose().unwrap_or_else(|| panic!("frame {n}: no pose: {:?}", b.outcome));
        assert_eq!(a.pose(), Some(pose), "frame {n}");
        assert_eq!((a.inliers, a.correspondences, a.confidence), (b.inliers, b.correspondences, b.confidence), "frame {n}");
        assert!(!plumb_geometry::metrics::pose_errors(&pose, &truth).is_wrong());
    }
    let (_, camera, _) = kitchen_frame(151);
    let (w, h) = (camera.width as usize, camera.height as usize);
    let noise = plumb_features::RgbImage::from_rgb8(w, h, &plumb_hil_tests::noise_bytes(w * h * 3)).unwrap();
    for hgvl in [&mut searched, &mut budgeted] {
        let r = hgvl.localise(&noise, &camera, None).unwrap();
        assert!(r.pose().is_none() && r.confidence == 0.0, "noise localised: {:?}", r.outcome);
    }
}

#[test]
fn a_tracked_pose_is_refused_when_it_moved_further_from_the_prior_than_a_frame_can() {
    // localise_tracked is localise_at with a motion gate: the pose it finds from a prior 6 cm
    // off is published under the default 0.5 m / 10 deg, and refused when the gate is 1 cm, with
    // the distance in the reason. One extraction serves both tries.
    let dir = tempfile::tempdir().unwrap();
    let bundle = Arc::new(plumb_bundle::Bundle::load(bundle(dir.path())).unwrap());
    let (rgb, camera, truth) = kitchen_frame(159);
    let mut prior = truth;
    prior.translation.vector += nalgebra::Vector3::new(0.04, -0.02, 0.04);
    let mut loose = plumb_hgvl::Hgvl::open(&bundle, &plumb_hgvl::HgvlOptions::default()).unwrap();
    let query = loose.guided_query(&rgb, &camera).unwrap();
    let r = loose.localise_tracked(&query, &prior).unwrap();
    let pose = r.pose().unwrap_or_else(|| panic!("no pose 6 cm from the prior: {:?}", r.outcome));
    assert!(plumb_geometry::metrics::pose_errors(&pose, &truth).trans_m < 0.05);
    assert!(r.timings.features_ms > 0.0 && r.timings.total_ms >= r.timings.features_ms);
    let mut opts = plumb_hgvl::HgvlOptions::default();
    opts.guided.max_shift_m = 0.01;
    let mut strict = plumb_hgvl::Hgvl::open(&bundle, &opts).unwrap();
    let query = strict.guided_query(&rgb, &camera).unwrap();
    let r = strict.localise_tracked(&query, &prior).unwrap();
    assert!(r.pose().is_none() && r.confidence() == 0.0, "{:?}", r.outcome);
    let reason = r.outcome.no_pose().unwrap().to_string();
    assert!(reason.contains("from the prior it was tracked from") && reason.contains("0.01 m"), "{reason}");
    // The same frame and prior without the gate: found.
    assert!(strict.localise_guided(&query, &prior).unwrap().pose().is_some());
}

/// A kitchen50 bundle with a weak SCR head and query frames between its keyframes, replayed
/// with `--method scr --prior track` under a config: what the tracking tests share.
struct TrackedReplay {
    dir: tempfile::TempDir,
    bundle: PathBuf,
    seq: PathBuf,
}

impl TrackedReplay {
    fn new(queries: &[u32]) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let bundle = build_kitchen_bundle_with_scr(dir.path(), &MAP, 30);
        let seq = dir.path().join("query");
        copy_frames(&seq, queries);
        Self { dir, bundle, seq }
    }

    /// The report of replay `name` with `config` (TOML text), escalating after `escalate_after`
    /// lost frames, frames handed over at `pace` fps.
    fn run(&self, name: &str, config: &str, escalate_after: &str, pace: &str) -> serde_json::Value {
        let (cfg, report) = (self.dir.path().join(format!("{name}.toml")), self.dir.path().join(format!("{name}.json")));
        std::fs::write(&cfg, config).unwrap();
        let (b, q, c, r) = (self.bundle.to_str().unwrap(), self.seq.to_str().unwrap(), cfg.to_str().unwrap(), report.to_str().unwrap());
        let args = [
            "replay",
            "--bundle",
            b,
            "--sequence",
            q,
            "--method",
            "scr",
            "--prior",
            "track",
            "--escalate-after",
            escalate_after,
            "--quiet",
            "--config",
            c,
            "--pace-fps",
            pace,
            "--report",
            r,
        ];
        let o = run("plumb-run", &args);
        assert!(o.status.success(), "replay failed: {}", text(&o.stderr));
        serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap()
    }
}

fn stage_names(f: &serde_json::Value) -> Vec<String> {
    f["stages_ms"].as_array().unwrap().iter().map(|s| s[0].as_str().unwrap().to_string()).collect()
}

#[test]
fn tracking_between_fixes_localises_frames_without_aliked_and_gives_the_same_poses_at_any_pace() {
    // `[track] enabled` (configs/scr-tracked.toml): once a guided pose seeds the tracks, frames
    // are localised from map points followed by Lucas-Kanade, and the worker's fixes renew them
    // `anchor_lag_frames` later. The lag is counted in frames, so a replay handed its frames
    // at a camera's pace gives exactly the poses of one that waits for the worker.
    let data = TrackedReplay::new(&ODD_QUERIES);
    // An unbounded wait for a due fix: the poses cannot depend on the machine's speed.
    let config = "[hgvl.guided]\nrefine_scr = true\n[track]\nenabled = true\nmax_anchor_wait_ms = 60000\n";
    let replay = |pace: &str| data.run(&format!("pace-{pace}"), config, "1", pace);
    let unpaced = replay("0");
    assert_eq!(unpaced["wrong_poses"], 0);
    let frames = unpaced["frames"].as_array().unwrap();
    let tracked: Vec<&serde_json::Value> = frames.iter().filter(|f| stage_names(f) == ["pyramid", "anchor_wait", "follow", "pnp"]).collect();
    assert!(tracked.len() * 2 >= frames.len(), "{} of {} frames tracked: {}", tracked.len(), frames.len(), unpaced["frames"]);
    for f in &tracked {
        assert_eq!(f["localized"], true, "{f}");
        assert!(f["details"]["flow"]["inliers"].as_u64().unwrap() >= 10, "{f}");
        assert!(f["trans_err_m"].as_f64().unwrap() < 0.05 && f["rot_err_deg"].as_f64().unwrap() < 1.5, "{f}");
    }
    // The worker's fixes came back and renewed the tracks.
    assert!(tracked.iter().any(|f| f["details"]["flow"]["anchors_taken"].as_u64().is_some_and(|n| n > 0)), "{}", unpaced["frames"]);
    // At a camera's pace: the same poses, frame for frame.
    let paced = replay("15");
    let errors = |r: &serde_json::Value| -> Vec<(serde_json::Value, serde_json::Value)> {
        r["frames"].as_array().unwrap().iter().map(|f| (f["trans_err_m"].clone(), f["rot_err_deg"].clone())).collect()
    };
    assert_eq!(errors(&unpaced), errors(&paced));
}

#[test]
fn with_recovery_on_the_worker_the_frame_loop_only_tracks_and_hgvl_restarts_the_tracks() {
    // `[track] recovery = "worker"` (configs/scr-tracked-worker.toml): a frame either has a
    // tracked pose or is answered at once with a TRACK_* reason; neither ALIKED nor SCR runs
    // in the frame's path. The first pose comes from the replay's HGVL escalation, whose anchors
    // the tracks take up on the next frame.
    // An unbounded wait for a due fix, so a loaded machine cannot change which frames are
    // tracked (the frame times are the benches' business).
    let report = TrackedReplay::new(&ODD_QUERIES).run(
        "worker",
        "[hgvl.guided]\nrefine_scr = true\n[track]\nenabled = true\nrecovery = \"worker\"\nmax_anchor_wait_ms = 60000\n",
        "2",
        "0",
    );
    assert_eq!(report["wrong_poses"], 0);
    let frames = report["frames"].as_array().unwrap();
    let mut tracked = 0;
    for f in frames {
        if f["escalated"] == true {
            continue;
        }
        assert_eq!(stage_names(f), ["pyramid", "anchor_wait", "follow", "pnp"], "only the tracking ran: {f}");
        if f["localized"] == true {
            tracked += 1;
            assert!(f["trans_err_m"].as_f64().unwrap() < 0.05 && f["rot_err_deg"].as_f64().unwrap() < 1.5, "{f}");
        } else {
            assert!(f["failure"].as_str().unwrap().contains("track"), "a tracking reason: {f}");
        }
    }
    // The first frames wait for HGVL; from its fix on the tracks hold.
    let first_escalation = frames.iter().position(|f| f["escalated"] == true && f["localized"] == true).expect("HGVL found the first pose");
    assert!(first_escalation <= 2, "{}", report["frames"]);
    assert_eq!(frames[first_escalation + 1]["localized"], true, "the tracks took up HGVL's anchors: {}", frames[first_escalation + 1]);
    assert!(tracked * 2 >= frames.len(), "{tracked} of {} frames tracked: {}", frames.len(), report["frames"]);
}

/// Kitchen frame `n` zoomed `zoom` times about its centre (crop, then upscale to the full
/// size): the scale at which a camera much closer to the surfaces than the mapping run would
/// see their texture. Same pose; the camera's focal length grows by `zoom`.
fn zoomed_kitchen_frame(n: u32, zoom: f64) -> (plumb_features::RgbImage, plumb_geometry::Camera, plumb_geometry::Pose) {
    let (_, _, truth) = kitchen_frame(n);
    let img = image::open(Path::new(KITCHEN).join(format!("frame-{n:06}.color.png"))).unwrap().to_rgb8();
    let (w, h) = ((img.width() as f64 / zoom).round() as u32, (img.height() as f64 / zoom).round() as u32);
    let (x0, y0) = ((img.width() - w) / 2, (img.height() - h) / 2);
    let crop = image::imageops::crop_imm(&img, x0, y0, w, h).to_image();
    let big = image::imageops::resize(&crop, img.width(), img.height(), image::imageops::FilterType::CatmullRom);
    let rgb = plumb_features::RgbImage::from_rgb8(big.width() as usize, big.height() as usize, big.as_raw()).unwrap();
    let (sx, sy) = (img.width() as f64 / w as f64, img.height() as f64 / h as f64);
    // Pixel centres: x' + 0.5 = (x - x0 + 0.5) sx.
    // kitchen_frame's camera: f 525 px, principal point (320, 240).
    let (cx, cy) = ((320.0 - x0 as f64 + 0.5) * sx - 0.5, (240.0 - y0 as f64 + 0.5) * sy - 0.5);
    (rgb, plumb_geometry::Camera::pinhole(img.width(), img.height(), 525.0 * sx, 525.0 * sy, cx, cy), truth)
}

#[test]
fn a_frame_seen_three_times_larger_than_the_map_is_localised_by_a_coarser_try() {
    // `[hgvl.query] coarse_levels`: ALIKED is not scale invariant, so a frame whose texture is
    // three times the size the map saw it at (zoomed 3x: a camera that close to the surfaces)
    // has no pose at the working resolution. Shrunk by 0.71 and then 0.5 it is back near the
    // views' scale. Every frame the coarse tries publish is within 10 deg / 1 m, and each
    // names its tries; without them no frame is localised.
    let dir = tempfile::tempdir().unwrap();
    let bundle = Arc::new(plumb_bundle::Bundle::load(bundle(dir.path())).unwrap());
    let off = plumb_hgvl::HgvlOptions { query: plumb_hgvl::QueryOptions { coarse_levels: 0, ..Default::default() }, ..Default::default() };
    let mut full_only = plumb_hgvl::Hgvl::open(&bundle, &off).unwrap();
    let mut coarser = plumb_hgvl::Hgvl::open(&bundle, &plumb_hgvl::HgvlOptions::default()).unwrap();
    let mut localised = 0;
    for n in QUERIES {
        let (rgb, camera, truth) = zoomed_kitchen_frame(n, 3.0);
        let refused = full_only.localise(&rgb, &camera, None).unwrap();
        assert!(refused.pose().is_none() && refused.coarse.is_empty(), "frame {n}: {:?}", refused.outcome);
        let r = coarser.localise(&rgb, &camera, None).unwrap();
        assert!(!r.coarse.is_empty() && r.coarse.len() <= 2, "frame {n}: a refused frame is tried coarser: {:?}", r.coarse);
        // `coarse_needs_pose`: the 0.5 try follows only a 0.71 try that solved a pose.
        assert!(r.coarse.len() < 2 || r.coarse[0].inliers > 0, "frame {n}: {:?}", r.coarse);
        if let Some(pose) = r.pose() {
            localised += 1;
            assert!(!plumb_geometry::metrics::pose_errors(&pose, &truth).is_wrong(), "frame {n}: {:?}", plumb_geometry::metrics::pose_errors(&pose, &truth));
            let last = r.coarse.last().unwrap();
            assert!(last.failure.is_none() && (r.query_scale - last.scale).abs() < 1e-9, "the result is the publishing try's: {:?}", r.coarse);
            assert!(r.confidence > 0.0 && r.confidence <= 1.0);
        } else {
            assert!(r.coarse.iter().all(|t| t.failure.is_some()), "{:?}", r.coarse);
        }
        let total = r.timings;
        assert!(total.features_ms > refused.timings.features_ms * 0.5, "every try's time counts: {total:?}");
    }
    assert!(localised >= 4, "{localised} of {} zoomed frames localised by a coarser try", QUERIES.len());
}
