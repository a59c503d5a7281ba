//! `plumb-build eval` end to end on real kitchen frames, through the real binaries: both bundles
//! built, four replays through `plumb-run replay`, and a report folder whose report.md says what
//! report.json says and whose figures are PNGs with the four configurations drawn. Bad input is
//! refused with one line before any work.

use std::path::Path;
use std::process::Command;

use plumb_hil_tests::{kitchen_frames, workspace_binary};

fn eval(args: &[&str]) -> std::process::Output {
    Command::new(workspace_binary("plumb-build")).arg("eval").args(args).output().expect("running plumb-build eval")
}

/// A quick build: small vocabulary, a tiny SCR head trained briefly, the cache in `dir`.
fn fast_config(dir: &Path) -> std::path::PathBuf {
    let cfg = dir.join("fast.toml");
    std::fs::write(
        &cfg,
        format!(
            "[init]\nvoxel_size = 0.02\n[features]\nmax_keypoints = 512\n[retrieval.vocabulary]\nclusters = 4\n[retrieval.pca]\ndimension = 8\n\
             [scr]\nmax_buffer_samples = 8000\n[scr.train]\niterations = 20\nbatch = 256\n[scr.train.head]\nhidden = 16\nlayers = 1\n\
             [cache]\ndir = \"{}\"\n",
            dir.join("cache").display()
        ),
    )
    .unwrap();
    cfg
}

fn text(o: &std::process::Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// The accuracy row report.md must show for one report.json result (the rounding report.md documents).
fn expected_row(r: &serde_json::Value) -> String {
    let label = format!("{} ({})", r["method"].as_str().unwrap().to_uppercase(), r["variant"].as_str().unwrap());
    let mut row = format!("| {label} plumb |");
    for key in ["0.5deg_0.02m", "1.5deg_0.05m", "3deg_0.1m", "5deg_0.5m", "10deg_1m", "5deg_0.05m"] {
        row.push_str(&format!(" {:.1} |", r["recall"][key].as_f64().unwrap()));
    }
    let opt = |v: &serde_json::Value, scale: f64, digits: usize| v.as_f64().map_or("-".to_string(), |x| format!("{:.*}", digits, x * scale));
    row.push_str(&format!(
        " {:.1} | {} | {} | {} |",
        r["localized_pct"].as_f64().unwrap(),
        r["wrong_poses"].as_u64().unwrap(),
        opt(&r["median_rot_deg"], 1.0, 2),
        opt(&r["median_trans_m"], 100.0, 1)
    ));
    row
}

fn count_colour(img: &image::RgbImage, rgb: [u8; 3]) -> usize {
    img.pixels().filter(|p| p.0 == rgb).count()
}

#[test]
fn eval_writes_a_report_whose_markdown_matches_its_json_and_whose_figures_draw_every_configuration() {
    let tmp = tempfile::tempdir().unwrap();
    let (mapping, query, out) = (tmp.path().join("mapping"), tmp.path().join("query"), tmp.path().join("report"));
    kitchen_frames(&mapping, &[150, 152, 154, 156, 158, 160, 162, 164]).unwrap();
    kitchen_frames(&query, &[153, 157, 161]).unwrap();
    let cfg = fast_config(tmp.path());
    let o = eval(&[
        "--mapping",
        mapping.to_str().unwrap(),
        "--query",
        query.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--renders-per-keyframe",
        "2",
        "--config",
        cfg.to_str().unwrap(),
        "--poses-format",
        "tum",
        "--quiet",
    ]);
    assert!(o.status.success(), "eval failed: {}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("report.md") && stdout.contains("HGVL (b)"), "no closing summary: {stdout}");

    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let results = json["results"].as_array().unwrap();
    let configs: Vec<(String, String)> = results.iter().map(|r| (r["method"].as_str().unwrap().into(), r["variant"].as_str().unwrap().into())).collect();
    let want: Vec<(String, String)> = [("hgvl", "a"), ("hgvl", "b"), ("scr", "a"), ("scr", "b")].iter().map(|(m, v)| (m.to_string(), v.to_string())).collect();
    assert_eq!(configs, want);
    for r in results {
        assert_eq!(r["queries"].as_u64(), Some(3), "every query replayed: {r}");
        let row = expected_row(r);
        assert!(md.lines().any(|l| l == row), "report.md lacks the row {row} of report.json:\n{md}");
        // Each replay's own report and trajectory are in the folder, the trajectory in TUM format.
        let replay: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join(r["replay_report"].as_str().unwrap())).unwrap()).unwrap();
        assert_eq!(replay["localized"], r["localized"]);
        let poses = std::fs::read_to_string(out.join(r["poses"].as_str().unwrap())).unwrap();
        assert!(poses.starts_with("# plumb-run replay: timestamp"), "{poses}");
        assert_eq!(poses.lines().count() as u64, 1 + r["localized"].as_u64().unwrap());
    }
    assert!(md.contains("| *HGVL (b) Ress et al.* | *69.3* | *89.8* | *92.3* | *95.3* | *97.4* |"), "{md}");
    // What the renders contributed, from each frame's HGVL details: nothing on (a), a part of
    // what was matched on (b); SCR has no such figures.
    let renders = |v: &str| &results.iter().find(|r| r["method"] == "hgvl" && r["variant"] == v).unwrap()["renders"];
    let (a, b) = (renders("a"), renders("b"));
    assert!(a["matched_pairs"].as_u64() >= Some(3), "every query matched at least one view: {a}");
    assert_eq!((a["render_pairs"].as_u64(), a["render_inliers"].as_u64(), a["frames_with_render_inliers"].as_u64()), (Some(0), Some(0), Some(0)), "{a}");
    assert!(b["render_pairs"].as_u64() <= b["matched_pairs"].as_u64() && b["render_inliers"].as_u64() <= b["inliers"].as_u64(), "{b}");
    assert!(b["frames_with_render_inliers"].as_u64() <= Some(3), "{b}");
    assert!(results.iter().filter(|r| r["method"] == "scr").all(|r| r["renders"].is_null()));
    let inlier_share = if a["inliers"] == 0 { "-" } else { "0.0" };
    let row = format!("| HGVL (a) | 0 of {} | 0.0 | {inlier_share} | 0 of 3 |", a["matched_pairs"]);
    assert!(md.lines().any(|l| l == row), "report.md lacks the renders-in-use row {row}:\n{md}");
    assert_eq!(json["bundles"][1]["render_views"].as_u64(), json["bundles"][1]["build"]["renders_accepted"].as_u64());
    assert_eq!(json["bundles"][0]["render_views"].as_u64(), Some(0));
    assert!(json["commit"].as_str().is_some_and(|c| !c.is_empty()) && json["machine"]["cores"].as_u64() >= Some(1));
    assert_eq!(json["builder_config"]["novel_views"]["per_keyframe"].as_u64(), Some(2));
    assert!(json["runtime_config"]["hgvl"].is_object(), "the replays' effective runtime config is kept");

    // Every figure the report lists is a PNG it embeds.
    let files: Vec<&str> = json["files"].as_array().unwrap().iter().map(|f| f.as_str().unwrap()).collect();
    for f in ["cumulative-rotation.png", "cumulative-translation.png", "map-hgvl.png", "map-scr.png", "latency-hgvl.png", "latency-scr.png"] {
        assert!(files.contains(&f), "{f} not listed in {files:?}");
        assert!(md.contains(&format!("]({f})")), "report.md does not embed {f}");
        image::open(out.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    }
    // The four configurations' colours (eval/plots.rs) in the cumulative curves (curve and
    // legend), and keyframes on the map.
    let curves = image::open(out.join("cumulative-rotation.png")).unwrap().to_rgb8();
    for (name, rgb) in [("HGVL (a)", [110, 160, 230]), ("HGVL (b)", [20, 60, 160]), ("SCR (a)", [245, 170, 80]), ("SCR (b)", [190, 70, 10])] {
        assert!(count_colour(&curves, rgb) >= 60, "{name} is not drawn in cumulative-rotation.png");
    }
    let map = image::open(out.join("map-hgvl.png")).unwrap().to_rgb8();
    assert!(count_colour(&map, [20, 60, 160]) >= 8 * 10, "keyframes missing from the map");

    // Renders are retrieved apart from keyframes: the k best keyframes are candidates whatever
    // the renders score, and at most render_k renders come on top (in one list of k, renders
    // that score high push keyframes out).
    let candidates = |name: &str, retrieval: &str| -> Vec<Vec<bool>> {
        let (cfg, rep) = (tmp.path().join(format!("{name}.toml")), tmp.path().join(format!("{name}.json")));
        std::fs::write(&cfg, format!("[hgvl.retrieval]\nk = 2\n{retrieval}")).unwrap();
        let bundle = out.join("bundles").join("b-renders.plumb");
        let o = Command::new(workspace_binary("plumb-run"))
            .args(["replay", "--method", "hgvl", "--quiet", "--bundle", bundle.to_str().unwrap(), "--sequence", query.to_str().unwrap()])
            .args(["--config", cfg.to_str().unwrap(), "--report", rep.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
        let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&rep).unwrap()).unwrap();
        r["frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["details"]["candidates"].as_array().unwrap().iter().map(|c| c["render"].as_bool().unwrap()).collect())
            .collect()
    };
    for frame in candidates("apart", "render_k = 1\n") {
        assert_eq!(frame.iter().filter(|r| !**r).count(), 2, "the 2 best keyframes are candidates: {frame:?}");
        assert!(frame.iter().filter(|r| **r).count() <= 1, "at most render_k renders besides: {frame:?}");
    }
    for frame in candidates("none", "render_k = 0\n") {
        assert_eq!(frame, vec![false, false], "render_k = 0 retrieves no render");
    }
    for frame in candidates("one-list", "renders_apart = false\n") {
        assert_eq!(frame.len(), 2, "one list of k views of either kind: {frame:?}");
    }
}

#[test]
fn eval_refuses_bad_input_in_one_line_before_building() {
    let tmp = tempfile::tempdir().unwrap();
    let mapping = tmp.path().join("mapping");
    kitchen_frames(&mapping, &[150, 151]).unwrap();
    let out = tmp.path().join("report");
    let m = mapping.to_str().unwrap();

    // A query run that does not exist.
    let o = eval(&["--mapping", m, "--query", tmp.path().join("nope").to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--query") && err.lines().filter(|l| l.contains("error")).count() == 1, "{err}");

    // A query run without ground truth: nothing to score.
    let unposed = tmp.path().join("unposed");
    kitchen_frames(&unposed, &[152]).unwrap();
    std::fs::remove_file(unposed.join("frame-000152.pose.txt")).unwrap();
    let o = eval(&["--mapping", m, "--query", unposed.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("ground truth"), "{}", text(&o));

    // SCR asked for but disabled in the build config; no renders for (b).
    let no_scr = tmp.path().join("no-scr.toml");
    std::fs::write(&no_scr, "[scr]\nenabled = false\n").unwrap();
    let o = eval(&["--mapping", m, "--query", unposed.to_str().unwrap(), "--out", out.to_str().unwrap(), "--config", no_scr.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("enabled = false"), "{}", text(&o));
    let o = eval(&["--mapping", m, "--query", unposed.to_str().unwrap(), "--out", out.to_str().unwrap(), "--renders-per-keyframe", "0"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("needs renders"), "{}", text(&o));
    assert!(!out.join("bundles").exists(), "nothing is built on bad input");
}
