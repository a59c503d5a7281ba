//! `plumb-build build` on a real RGB-D subset (6 kitchen50 frames): keyframes only, then with
//! renders, then a late-stage change; the bundles open, verify, have consistent counts, and
//! every keypoint's 3D point reprojects onto it. An interrupted build leaves no bundle and
//! resumes from the cache.

mod build_common;

use std::path::Path;

use build_common::*;
use plumb_bundle::{Bundle, KeypointRecord, SectionKind, view_kind};

const FRAMES: [u32; 6] = [150, 158, 166, 174, 182, 190];

fn report(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn stage_outcome(r: &serde_json::Value, stage: &str) -> String {
    r["stages"].as_array().unwrap().iter().find(|s| s["stage"] == stage).unwrap()["outcome"].as_str().unwrap().to_string()
}

/// Opens, verifies and checks a bundle; returns (keyframes, renders).
fn check_bundle(path: &Path, keyframes: usize) -> (usize, usize) {
    let b = Bundle::open(path).unwrap();
    b.verify().unwrap();
    let cams = b.cameras().unwrap();
    assert_eq!(cams.len(), 1);
    let cam = cams[0].to_camera();
    assert_eq!((cam.width, cam.height), (640, 480));
    let views = b.views().unwrap();
    // Compact keypoints by default (format 1.1), decoded per view like HGVL reads them.
    assert!(matches!(b.keypoint_store().unwrap(), plumb_bundle::KeypointStore::Compact(_)));
    assert_eq!(b.header().format_minor, 1);
    let kps: Vec<KeypointRecord> = views.iter().flat_map(|v| b.view_keypoints(v).unwrap()).collect();
    let kf = views.iter().filter(|v| v.kind == view_kind::KEYFRAME).count();
    let renders = views.iter().filter(|v| v.kind == view_kind::RENDER).count();
    assert_eq!(kf, keyframes);
    assert_eq!(kf + renders, views.len());
    // Keypoints are grouped by view, in order, covering the section exactly.
    let mut next = 0u64;
    for v in views {
        assert_eq!(v.first_keypoint, next, "view {}", v.id);
        next += v.keypoint_count as u64;
        if v.kind == view_kind::RENDER {
            assert!((v.source_keyframe as usize) < kf, "render {} names keyframe {}", v.id, v.source_keyframe);
        }
        assert!(v.keypoint_count > 20, "view {} ({}) kept only {} keypoints", v.id, v.name_str(), v.keypoint_count);
    }
    assert_eq!(next, kps.len() as u64);
    // Every 3D point lies in front of its view and projects onto its keypoint.
    let mut sensor = 0;
    for v in views {
        let pose = v.pose();
        for k in &kps[v.first_keypoint as usize..(v.first_keypoint + v.keypoint_count as u64) as usize] {
            let pc = pose.inverse() * nalgebra::Point3::new(k.point[0] as f64, k.point[1] as f64, k.point[2] as f64);
            assert!(pc.z > 0.1 && pc.z < 10.0, "view {}: depth {}", v.id, pc.z);
            let u = cam.pinhole.fx * pc.x / pc.z + cam.pinhole.cx;
            let w = cam.pinhole.fy * pc.y / pc.z + cam.pinhole.cy;
            let err = ((u - k.x as f64).powi(2) + (w - k.y as f64).powi(2)).sqrt();
            assert!(err < 0.02, "view {}: point reprojects {err} px from its keypoint", v.id);
            let from_sensor = k.flags & KeypointRecord::FROM_SENSOR_DEPTH != 0;
            // Depth fusion (on by default) keeps only the render keypoints whose depth the
            // keyframes' sensor depth confirms, and flags them so.
            assert!(from_sensor || v.kind == view_kind::KEYFRAME, "render {}: a keypoint no keyframe confirmed", v.id);
            sensor += from_sensor as usize;
        }
    }
    assert!(sensor > kps.len() / 4, "kitchen50 keyframes have depth: {sensor} of {} points from it", kps.len());
    let local = b.section(SectionKind::LocalDescriptors).unwrap();
    assert_eq!(local.element_count(), kps.len() as u64);
    let global = b.section(SectionKind::GlobalDescriptors).unwrap();
    assert_eq!(global.element_count(), views.len() as u64);
    assert!(b.section(SectionKind::RetrievalModel).is_some());
    assert!(b.section(SectionKind::Gaussians).is_some());
    assert!(b.section_named(SectionKind::NeuralModel, "aliked-n16/dense").is_some());
    // The SCR sections open as a localiser (a tiny head here: the fast config trains 60 steps).
    let scr = plumb_scr::Scr::open(&b, &Default::default()).unwrap();
    assert_eq!((scr.geometry().width, scr.geometry().height), (416, 312), "a 4:3 camera keeps the pixels of 480 x 270");
    (kf, renders)
}

#[test]
// The child is waited for on every path but a failed assertion, where the test process ends anyway.
#[allow(clippy::zombie_processes)]
fn builds_resumes_and_reuses_early_stages() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = kitchen_subset(tmp.path(), &FRAMES);
    let cfg = fast_config(tmp.path(), "fast", "");
    let ds_s = ds.to_str().unwrap();
    let cfg_s = cfg.to_str().unwrap();
    let out = tmp.path().join("site.plumb");
    let out_s = out.to_str().unwrap();
    let rep = tmp.path().join("report.json");
    let rep_s = rep.to_str().unwrap();

    // (a) keyframes only.
    let o = plumb_build(&["build", "--dataset", ds_s, "--renders-per-keyframe", "0", "--config", cfg_s, "--out", out_s, "--report", rep_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("stages") && text.contains("sections") && text.contains("per reference view"), "{text}");
    assert_eq!(check_bundle(&out, 6), (6, 0));
    let b = Bundle::open(&out).unwrap();
    let meta = b.metadata().unwrap();
    assert_eq!(meta.build_config["novel_views"]["per_keyframe"], 0);
    assert_eq!(meta.build_config["retrieval"]["pca"]["dimension"], 32);
    assert_eq!(meta.build_config["render"]["batch"], 4, "defaults the file did not name are recorded too");
    let global = b.section(SectionKind::GlobalDescriptors).unwrap();
    assert_eq!((global.name(), global.element_size()), ("vlad:f16", 64));
    let keyframes_only = (b.section(SectionKind::RetrievalModel).unwrap().bytes().to_vec(), global.bytes().to_vec());
    drop(b);

    // (b) with renders: the Gaussians and keyframes come from the cache.
    let o = plumb_build(&["build", "--dataset", ds_s, "--renders-per-keyframe", "2", "--config", cfg_s, "--out", out_s, "--report", rep_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(&rep);
    assert_eq!(stage_outcome(&r, "gaussians"), "cached");
    assert_eq!(stage_outcome(&r, "keyframes"), "cached");
    assert_eq!(stage_outcome(&r, "renders"), "computed");
    let candidates = r["render_candidates"].as_u64().unwrap();
    let accepted = r["renders_accepted"].as_u64().unwrap();
    assert_eq!(candidates, 12);
    assert_eq!(
        accepted
            + r["renders_rejected_inside_geometry"].as_u64().unwrap()
            + r["renders_rejected_low_coverage"].as_u64().unwrap()
            + r["renders_rejected_few_keypoints"].as_u64().unwrap(),
        candidates
    );
    assert!(accepted >= 1, "no render of 12 accepted: {r}");
    assert_eq!(check_bundle(&out, 6), (6, accepted as usize));
    // The retrieval model is learnt from the keyframes alone: renders are described with the
    // model of the same map without them, and the keyframes' global descriptors do not move.
    let b = Bundle::open(&out).unwrap();
    assert_eq!(b.section(SectionKind::RetrievalModel).unwrap().bytes(), &keyframes_only.0[..], "renders changed the retrieval model");
    let global = b.section(SectionKind::GlobalDescriptors).unwrap().bytes();
    assert_eq!(global.len(), (6 + accepted as usize) * 64);
    assert_eq!(&global[..6 * 64], &keyframes_only.1[..], "renders changed the keyframes' global descriptors");
    drop(b);
    // The SCR head's fit is in the report; it trains on every render that passed the view
    // check, including those with too few keypoints to be a reference view.
    let scr = &r["scr"];
    assert_eq!(scr["keyframe_images"].as_u64(), Some(6));
    let view_checked = accepted + r["renders_rejected_few_keypoints"].as_u64().unwrap();
    assert_eq!(scr["render_images"].as_u64(), Some(view_checked), "{scr}");
    let fit = &scr["training"];
    assert!(fit["median_error_m"].as_f64().is_some_and(|m| m.is_finite() && m > 0.0), "{fit}");
    assert!(fit["within_10cm"].as_f64().is_some_and(|w| (0.0..=1.0).contains(&w)), "{fit}");
    assert!(String::from_utf8_lossy(&o.stdout).contains("fit on the buffer: median"));

    // The keypoint floor of renders is judged on the cached renders: raising it to the
    // features' own cap rejects renders without rendering again, and lowering it back brings
    // them back (at site scale, a new floor re-reads 51k cached candidates instead of
    // rendering them for hours).
    let count = |r: &serde_json::Value, key: &str| r[key].as_u64().unwrap();
    let cfg_strict = fast_config(tmp.path(), "strict", "\n[render]\nmin_keypoints = 400");
    let o =
        plumb_build(&["build", "--dataset", ds_s, "--renders-per-keyframe", "2", "--config", cfg_strict.to_str().unwrap(), "--out", out_s, "--report", rep_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let strict = report(&rep);
    assert_eq!(stage_outcome(&strict, "renders"), "cached", "a new keypoint floor renders nothing again");
    assert!(count(&strict, "renders_accepted") < accepted, "no render keeps all 400 keypoints: {strict}");
    assert_eq!(count(&strict, "renders_accepted") + count(&strict, "renders_rejected_few_keypoints"), view_checked);
    assert_eq!(stage_outcome(&strict, "retrieval"), "computed", "the accepted set changed, so its index is built again");
    let o = plumb_build(&["build", "--dataset", ds_s, "--renders-per-keyframe", "2", "--config", cfg_s, "--out", out_s, "--report", rep_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let back = report(&rep);
    assert_eq!(stage_outcome(&back, "renders"), "cached");
    assert_eq!(count(&back, "renders_accepted"), accepted);
    assert_eq!(check_bundle(&out, 6), (6, accepted as usize));

    // A late-stage change (local descriptor encoding) redoes only the bundle writing.
    let cfg_i8 = fast_config(tmp.path(), "int8", "local_descriptors = \"i8\"");
    let o = plumb_build(&["build", "--dataset", ds_s, "--renders-per-keyframe", "2", "--config", cfg_i8.to_str().unwrap(), "--out", out_s, "--report", rep_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(&rep);
    for stage in ["gaussians", "keyframes", "renders", "retrieval"] {
        assert_eq!(stage_outcome(&r, stage), "cached", "{stage}");
    }
    let cos = r["encoding_cost"]["local_mean_cosine"].as_f64().unwrap();
    assert!(cos > 0.99 && cos < 1.0, "int8 local descriptors: mean cosine {cos}");
    let b = Bundle::open(&out).unwrap();
    let local = b.section(SectionKind::LocalDescriptors).unwrap();
    assert_eq!((local.name(), local.element_size()), ("aliked-n16:i8", 128));
    drop(b);

    // Product-quantised descriptors with 1.0 keypoint records: only the write step runs again;
    // the codebook is stored beside the codes and the bundle verifies.
    let cfg_pq = fast_config(tmp.path(), "pq", "local_descriptors = \"pq32\"\nkeypoints = \"f32\"");
    let o = plumb_build(&["build", "--dataset", ds_s, "--renders-per-keyframe", "2", "--config", cfg_pq.to_str().unwrap(), "--out", out_s, "--report", rep_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(&rep);
    let cos = r["encoding_cost"]["local_mean_cosine"].as_f64().unwrap();
    assert!(cos > 0.9 && cos < 0.999, "pq32 local descriptors: mean cosine {cos}");
    let b = Bundle::open(&out).unwrap();
    b.verify().unwrap();
    let local = b.section(SectionKind::LocalDescriptors).unwrap();
    assert_eq!((local.name(), local.element_size()), ("aliked-n16:pq32", 32));
    let book = b.section_named(SectionKind::DescriptorCodebook, "aliked-n16:pq32").unwrap();
    assert_eq!(book.element_count(), 256 * 128);
    // The codebook is learnt from the keyframes' descriptors alone, as the retrieval model.
    let out_a = tmp.path().join("site-a.plumb");
    let o = plumb_build(&["build", "--dataset", ds_s, "--renders-per-keyframe", "0", "--config", cfg_pq.to_str().unwrap(), "--out", out_a.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let a = Bundle::open(&out_a).unwrap();
    assert_eq!(a.section_named(SectionKind::DescriptorCodebook, "aliked-n16:pq32").unwrap().bytes(), book.bytes(), "renders changed the codebook");
    drop(a);
    assert!(matches!(b.keypoint_store().unwrap(), plumb_bundle::KeypointStore::Full(k) if k.len() as u64 == local.element_count()));
    assert_eq!(r["encoding_cost"]["max_keypoints_per_view"].as_u64(), Some(256), "the default cap");
    assert!(b.views().unwrap().iter().all(|v| v.keypoint_count <= 256));
    let uncut: Vec<Vec<KeypointRecord>> = b.views().unwrap().iter().map(|v| b.view_keypoints(v).unwrap()).collect();
    drop(b);

    // A tighter keypoint cap redoes only the write; each view keeps its strongest, in order.
    let cfg_cap = fast_config(tmp.path(), "cap", "local_descriptors = \"pq32\"\nkeypoints = \"f32\"\nmax_keypoints_per_view = 100");
    let o = plumb_build(&["build", "--dataset", ds_s, "--renders-per-keyframe", "2", "--config", cfg_cap.to_str().unwrap(), "--out", out_s, "--report", rep_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(&rep);
    assert_eq!(stage_outcome(&r, "renders"), "cached");
    assert!(String::from_utf8_lossy(&o.stdout).contains("cut (at most 100 per view)"), "the summary names the cap");
    let b = Bundle::open(&out).unwrap();
    b.verify().unwrap();
    let mut cut = 0;
    for (v, before) in b.views().unwrap().iter().zip(&uncut) {
        let kept = b.view_keypoints(v).unwrap();
        let mut by_score = before.clone();
        by_score.sort_by(|a, b| b.score.total_cmp(&a.score));
        let floor = by_score.get(99).map_or(f32::NEG_INFINITY, |k| k.score);
        assert_eq!(kept.len(), before.len().min(100), "view {}", v.id);
        assert!(kept.iter().all(|k| k.score >= floor), "view {}: a weaker keypoint kept", v.id);
        assert!(kept.iter().all(|k| before.contains(k)), "view {}: a keypoint not in the view", v.id);
        assert!(kept.windows(2).all(|w| before.iter().position(|k| k == &w[0]) < before.iter().position(|k| k == &w[1])), "view {}: order", v.id);
        cut += before.len() - kept.len();
    }
    assert!(cut > 0, "kitchen views have more than 100 keypoints");
    assert_eq!(r["encoding_cost"]["keypoints_written"].as_u64(), Some(b.section(SectionKind::LocalDescriptors).unwrap().element_count()));
    drop(b);

    // An interrupted build leaves no bundle at the target, and the next run resumes.
    let out2 = tmp.path().join("interrupted.plumb");
    let cache = tmp.path().join("cache");
    let render_dirs = |c: &Path| -> Vec<std::path::PathBuf> {
        std::fs::read_dir(c).unwrap().flatten().map(|e| e.path()).filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("renders-")).collect()
    };
    let before = render_dirs(&cache);
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_plumb-build"))
        .args(["build", "--dataset", ds_s, "--renders-per-keyframe", "3", "--config", cfg_s, "--out", out2.to_str().unwrap(), "--quiet"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let views_in = |d: &Path| std::fs::read_dir(d).map(|r| r.flatten().filter(|f| f.path().extension().is_some_and(|x| x == "view")).count()).unwrap_or(0);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    let mut killed = false;
    while std::time::Instant::now() < deadline {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        // The new renders stage (per_keyframe = 3) has finished its first view.
        let started = render_dirs(&cache).iter().any(|d| !before.contains(d) && (1..18).contains(&views_in(d)));
        if started {
            child.kill().unwrap();
            child.wait().unwrap();
            killed = true;
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    if !killed {
        let _ = child.kill();
        let _ = child.wait();
    }
    assert!(killed, "the build finished or stalled before it could be interrupted");
    assert!(!out2.exists(), "an interrupted build left a bundle at the target path");
    let o = plumb_build(&["build", "--dataset", ds_s, "--renders-per-keyframe", "3", "--config", cfg_s, "--out", out2.to_str().unwrap(), "--report", rep_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(&rep);
    assert_eq!(stage_outcome(&r, "renders"), "resumed");
    assert_eq!(r["render_candidates"], 18);
    check_bundle(&out2, 6);
}

/// A kitchen50 frame's pose as a `--work-poses` line (TUM order, camera-to-world).
fn work_pose_line(name: &str, frame: u32) -> String {
    let text = std::fs::read_to_string(Path::new(KITCHEN).join(format!("frame-{frame:06}.pose.txt"))).unwrap();
    let v: Vec<f64> = text.split_whitespace().map(|w| w.parse().unwrap()).collect();
    let m = nalgebra::Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
    let q = nalgebra::UnitQuaternion::from_matrix(&m);
    format!("{name} {} {} {} {} {} {} {}\n", v[3], v[7], v[11], q.i, q.j, q.k, q.w)
}

#[test]
fn work_poses_add_renders_around_each_planned_pose_and_a_bad_file_is_refused_naming_its_line() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = kitchen_subset(tmp.path(), &FRAMES);
    let cfg = fast_config(tmp.path(), "fast", "");
    let mut text = std::fs::read_to_string(&cfg).unwrap();
    text.push_str("[work_poses]\nper_pose = 3\n");
    std::fs::write(&cfg, text).unwrap();
    let poses = tmp.path().join("work.txt");
    std::fs::write(&poses, format!("# drill sites\n{}{}", work_pose_line("wall-a", 162), work_pose_line("bench", 178))).unwrap();
    let (ds_s, cfg_s, poses_s) = (ds.to_str().unwrap(), cfg.to_str().unwrap(), poses.to_str().unwrap());
    let out = tmp.path().join("site.plumb");
    let rep = tmp.path().join("report.json");
    let base =
        ["build", "--dataset", ds_s, "--renders-per-keyframe", "1", "--config", cfg_s, "--out", out.to_str().unwrap(), "--report", rep.to_str().unwrap()];
    let o = plumb_build(&base);
    assert!(o.status.success(), "{}", stderr(&o));
    let keyframe_renders = report(&rep)["renders_accepted"].as_u64().unwrap() as usize;
    let args: Vec<&str> = base.iter().copied().chain(["--work-poses", poses_s]).collect();
    let o = plumb_build(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(&rep);
    assert_eq!((r["work_poses"].as_u64(), r["work_pose_render_candidates"].as_u64(), r["render_candidates"].as_u64()), (Some(2), Some(6), Some(12)), "{r}");
    // Only the renders around the work poses were rendered: the keyframes' came from the cache.
    assert_eq!(stage_outcome(&r, "renders"), "resumed");
    let accepted = r["work_pose_renders_accepted"].as_u64().unwrap() as usize;
    assert!(accepted >= 1, "no render around the work poses accepted: {r}");
    assert_eq!(r["renders_accepted"].as_u64(), Some((keyframe_renders + accepted) as u64));
    assert_eq!(check_bundle(&out, 6), (6, keyframe_renders + accepted));
    let b = Bundle::open(&out).unwrap();
    let names: Vec<String> = b.views().unwrap().iter().filter(|v| v.kind == view_kind::RENDER).map(|v| v.name_str().to_string()).collect();
    let work = names.iter().filter(|n| n.starts_with("work-wall-a-r") || n.starts_with("work-bench-r")).count();
    assert_eq!(work, accepted, "{names:?}");
    assert!(String::from_utf8_lossy(&o.stdout).contains("work poses  2:"), "the summary counts them");

    // A line with a missing field: one line naming the flag, the file and the line.
    std::fs::write(&poses, "# drill sites\nwall-a 1 2 3 0 0 0\n").unwrap();
    let o = plumb_build(&args);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("--work-poses") && err.contains("work.txt:2") && err.contains("found 7 fields"), "{err}");
    assert_eq!(err.lines().filter(|l| l.contains("error")).count(), 1, "{err}");
}
