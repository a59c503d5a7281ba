//! Checks before any work, called on the library directly (fast): output paths that are folders,
//! unwritable, inputs or each other (D10, D15), keyframe sets that are blank, duplicated or in
//! millimetres (D14); and a build cache with flipped bytes is recomputed, never bundled (D14).

mod build_common;

use std::path::{Path, PathBuf};

use build_common::*;
use plumb_offline_builder::build::{self, BuildArgs, BuildConfig, Log};

fn args(ds: &Path, out: &Path) -> BuildArgs {
    BuildArgs { dataset: ds.to_path_buf(), gaussians: None, out: out.to_path_buf(), report: None, config: None, work_poses: None }
}

fn refused(a: &BuildArgs) -> String {
    let e = build::outputs::check(a).err().unwrap_or_else(|| panic!("out {} / report {:?} accepted", a.out.display(), a.report));
    let e = format!("{e:#}");
    assert_eq!(e.lines().count(), 1, "{e}");
    e
}

#[test]
fn outputs_that_are_folders_unwritable_or_inputs_are_refused_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = kitchen_subset(tmp.path(), &[150]);
    let t = tmp.path();
    let ok = args(&ds, &t.join("site.plumb"));
    build::outputs::check(&BuildArgs { report: Some(t.join("report.json")), ..ok }).unwrap();

    // D15: a folder (trailing slash, existing folder), a missing or unwritable folder.
    let e = refused(&args(&ds, Path::new(&format!("{}/new.plumb/", t.display()))));
    assert!(e.contains("new.plumb") && e.contains("folder"), "{e}");
    std::fs::create_dir(t.join("existing")).unwrap();
    let e = refused(&args(&ds, &t.join("existing")));
    assert!(e.contains("existing") && e.contains("folder"), "{e}");
    let e = refused(&args(&ds, &t.join("nowhere/site.plumb")));
    assert!(e.contains("nowhere") && e.contains("does not exist"), "{e}");
    let e = refused(&args(&ds, Path::new("/proc/site.plumb")));
    assert!(e.contains("/proc") && e.contains("cannot write"), "{e}");
    let e = refused(&BuildArgs { report: Some("/proc/report.json".into()), ..args(&ds, &t.join("site.plumb")) });
    assert!(e.contains("--report") && e.contains("cannot write"), "{e}");
    let e = refused(&BuildArgs { report: Some(t.join("existing/")), ..args(&ds, &t.join("site.plumb")) });
    assert!(e.contains("--report") && e.contains("folder"), "{e}");

    // D10: an input image, any file in the dataset folder (also through `..`), the PLY, the config.
    let image = ds.join("frame-000150.color.png");
    let e = refused(&args(&ds, &image));
    assert!(e.contains("frame-000150.color.png") && e.contains("dataset folder"), "{e}");
    let e = refused(&args(&ds, &ds.join("new.plumb")));
    assert!(e.contains("dataset folder"), "{e}");
    let e = refused(&args(&ds, &ds.join("../dataset/./new.plumb")));
    assert!(e.contains("dataset folder"), "{e}");
    let ply = t.join("map.ply");
    std::fs::write(&ply, "ply\n").unwrap();
    let e = refused(&BuildArgs { gaussians: Some(ply.clone()), ..args(&ds, &ply) });
    assert!(e.contains("map.ply") && e.contains("--gaussians"), "{e}");
    let cfg = t.join("b.toml");
    std::fs::write(&cfg, "").unwrap();
    let e = refused(&BuildArgs { config: Some(cfg.clone()), ..args(&ds, &cfg) });
    assert!(e.contains("b.toml") && e.contains("--config"), "{e}");
    let e = refused(&BuildArgs { report: Some(image.clone()), ..args(&ds, &t.join("site.plumb")) });
    assert!(e.contains("--report") && e.contains("dataset folder"), "{e}");
    let e = refused(&BuildArgs { report: Some(t.join("./site.plumb")), ..args(&ds, &t.join("site.plumb")) });
    assert!(e.contains("--report and --out are the same file"), "{e}");
}

#[test]
fn the_cli_refuses_a_folder_out_in_a_second_and_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = kitchen_subset(tmp.path(), &[150, 160]);
    let cfg = fast_config(tmp.path(), "fast", "");
    let outdir = tmp.path().join("out");
    std::fs::create_dir(&outdir).unwrap();
    let out = format!("{}/new.plumb/", outdir.display());
    let image = ds.join("frame-000150.color.png");
    let before = std::fs::read(&image).unwrap();
    for (out, report) in [(out.as_str(), None), (image.to_str().unwrap(), None), (outdir.join("a.plumb").to_str().unwrap(), Some(image.to_str().unwrap()))] {
        let mut a = vec!["build", "--dataset", ds.to_str().unwrap(), "--config", cfg.to_str().unwrap(), "--out", out, "--quiet"];
        if let Some(r) = report {
            a.extend(["--report", r]);
        }
        let o = plumb_build(&a);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
    }
    assert_eq!(std::fs::read_dir(&outdir).unwrap().count(), 0, "something was left in the output folder");
    assert_eq!(std::fs::read(&image).unwrap(), before, "the input image was touched");
}

fn check_inputs(ds: &Path) -> anyhow::Result<()> {
    build::input::check(ds, None, &Log::new(true)).map(|_| ())
}

/// Rewrites every pose file of `ds` with its translation scaled by `s`.
fn scale_translations(ds: &Path, s: f64) {
    for e in std::fs::read_dir(ds).unwrap().flatten() {
        let p = e.path();
        if !p.to_string_lossy().ends_with(".pose.txt") {
            continue;
        }
        let text = std::fs::read_to_string(&p).unwrap();
        let rows: Vec<String> = text
            .lines()
            .enumerate()
            .map(|(i, l)| {
                let mut v: Vec<f64> = l.split_whitespace().map(|w| w.parse().unwrap()).collect();
                if i < 3 {
                    v[3] *= s;
                }
                v.iter().map(|x| format!("{x:e}")).collect::<Vec<_>>().join(" ")
            })
            .collect();
        std::fs::write(&p, rows.join("\n") + "\n").unwrap();
    }
}

#[test]
fn blank_frames_duplicate_poses_and_millimetres_are_refused_naming_the_frames() {
    // The real sets pass: a sparse subset and all 50 dense kitchen frames.
    let tmp = tempfile::tempdir().unwrap();
    let ds = kitchen_subset(tmp.path(), &[150, 160, 170]);
    check_inputs(&ds).unwrap();
    check_inputs(Path::new(KITCHEN)).unwrap();

    // A FIFO named like a frame is no keyframe: said, and skipped.
    let fifo = ds.join("frame-000180.color.png");
    assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let log = Log::new(true);
    let inputs = build::input::check(&ds, None, &log).unwrap();
    assert_eq!(inputs.dataset.frames().len(), 3);
    assert!(log.warnings().iter().any(|w| w.contains("frame-000180.color.png")), "{:?}", log.warnings());
    std::fs::remove_file(&fifo).unwrap();

    // An all-black keyframe.
    let color = ds.join("frame-000160.color.png");
    let good = std::fs::read(&color).unwrap();
    image::RgbImage::new(640, 480).save(&color).unwrap();
    let e = format!("{:#}", check_inputs(&ds).unwrap_err());
    assert!(e.contains("frame-000160.color.png") && e.contains("blank"), "{e}");
    std::fs::write(&color, &good).unwrap();

    // Two frames, one pose.
    let pose = ds.join("frame-000170.pose.txt");
    let good = std::fs::read(&pose).unwrap();
    std::fs::copy(ds.join("frame-000150.pose.txt"), &pose).unwrap();
    let e = format!("{:#}", check_inputs(&ds).unwrap_err());
    assert!(e.contains("frame-000150.pose.txt") && e.contains("frame-000170.pose.txt") && e.contains("same pose"), "{e}");
    std::fs::write(&pose, &good).unwrap();
    check_inputs(&ds).unwrap();

    // Millimetres: the sparse subset and the dense set.
    scale_translations(&ds, 1000.0);
    let e = format!("{:#}", check_inputs(&ds).unwrap_err());
    assert!(e.contains("metres") && e.contains("millimetres"), "{e}");
    let dense = tmp.path().join("dense");
    std::fs::create_dir(&dense).unwrap();
    for f in std::fs::read_dir(KITCHEN).unwrap().flatten() {
        std::fs::copy(f.path(), dense.join(f.file_name())).unwrap();
    }
    scale_translations(&dense, 1000.0);
    let e = format!("{:#}", check_inputs(&dense).unwrap_err());
    assert!(e.contains("metres"), "{e}");
}

/// Flips one byte in the middle of `path`.
fn flip(path: &Path) {
    let mut b = std::fs::read(path).unwrap();
    let i = b.len() / 2;
    b[i] ^= 0x5a;
    std::fs::write(path, b).unwrap();
}

fn cache_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for d in std::fs::read_dir(dir).unwrap().flatten() {
        for f in std::fs::read_dir(d.path()).unwrap().flatten() {
            out.push(f.path());
        }
    }
    out.sort();
    out
}

#[test]
fn flipped_bytes_in_the_build_cache_are_recomputed_not_bundled() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = kitchen_subset(tmp.path(), &[150, 160, 170]);
    let mut cfg = BuildConfig::load(&fast_config(tmp.path(), "fast", "")).unwrap();
    cfg.novel_views.per_keyframe = 0;
    cfg.scr.enabled = false;
    cfg.render.backend = build::config::Backend::Cpu;
    let first = tmp.path().join("first.plumb");
    let r1 = build::run(&args(&ds, &first), &cfg, &Log::new(true)).unwrap();
    assert!(r1.warnings.is_empty(), "{:?}", r1.warnings);
    // The stages ran under exactly the keys `stage_keys` derives from the config and the inputs.
    let inputs = build::input::check(&ds, None, &Log::new(true)).unwrap();
    let keys = build::stage_keys(&cfg, inputs.key, build::GaussianSource::Rgbd, inputs.key);
    let mut dirs: Vec<String> = std::fs::read_dir(tmp.path().join("cache")).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    dirs.sort();
    let fused = keys.depth_fusion.expect("depth fusion is on by default");
    let stages = [
        ("gaussians", keys.gaussians),
        ("keyframes", keys.keyframes),
        ("depth-fusion", fused),
        ("renders", keys.renders_folder),
        ("retrieval", keys.retrieval),
    ];
    let mut want: Vec<String> = stages.iter().map(|(s, k)| format!("{s}-{}", &k.hex()[..20])).collect();
    want.sort();
    assert_eq!(dirs, want);
    let files = cache_files(&tmp.path().join("cache"));
    // Gaussians, three keyframe views, their three fused views and the fusion totals, the
    // retrieval model and descriptors.
    assert_eq!(files.len(), 10, "{files:?}");
    for f in &files {
        flip(f);
    }
    let second = tmp.path().join("second.plumb");
    let r2 = build::run(&args(&ds, &second), &cfg, &Log::new(true)).unwrap();
    assert_eq!(r2.warnings.len(), files.len(), "{:?}", r2.warnings);
    for f in &files {
        let name = f.file_name().unwrap().to_string_lossy().into_owned();
        assert!(r2.warnings.iter().any(|w| w.contains(&name) && w.contains("recomputing")), "{name}: {:?}", r2.warnings);
    }
    let outcome = |r: &build::BuildReport, s: &str| r.stages.iter().find(|t| t.stage == s).unwrap().outcome;
    assert_eq!(outcome(&r2, "gaussians"), build::StageOutcome::Computed);
    assert_eq!(outcome(&r2, "keyframes"), build::StageOutcome::Computed);
    assert_eq!(outcome(&r2, "depth fusion"), build::StageOutcome::Computed);
    assert_eq!(outcome(&r2, "retrieval"), build::StageOutcome::Computed);
    // The rebuilt bundle verifies and holds what the undamaged cache gave.
    let (a, b) = (plumb_bundle::Bundle::open(&first).unwrap(), plumb_bundle::Bundle::open(&second).unwrap());
    b.verify().unwrap();
    // The typed contract: the extractor's settings as the features stage ran them.
    assert_eq!(b.metadata().unwrap().features, Some(cfg.features.extraction()));
    for kind in [plumb_bundle::SectionKind::CompactKeypoints, plumb_bundle::SectionKind::LocalDescriptors, plumb_bundle::SectionKind::GlobalDescriptors] {
        assert_eq!(a.section(kind).unwrap().bytes(), b.section(kind).unwrap().bytes(), "{kind:?}");
    }
    // And a third build finds everything intact.
    let r3 = build::run(&args(&ds, &tmp.path().join("third.plumb")), &cfg, &Log::new(true)).unwrap();
    assert!(r3.warnings.is_empty(), "{:?}", r3.warnings);
    assert_eq!(outcome(&r3, "keyframes"), build::StageOutcome::Cached);
}
