//! `[gaussians] source = "train"` on real RGB-D (kitchen50 frames at 80x60, a few dozen
//! steps): a build killed during training continues from its checkpoint, the bundle and the
//! report say the map was trained and its held-out PSNR beat the initialisation's; damaged
//! checkpoints (flipped bytes, not a checkpoint, another run's) are said and training starts
//! again, never a panic; an intact one is continued from.

mod build_common;

use std::path::{Path, PathBuf};

use build_common::*;
use plumb_offline_builder::build::cache::{Cache, write_entry};
use plumb_offline_builder::build::gaussians::{self, CHECKPOINT_FILE};
use plumb_offline_builder::build::{self, BuildConfig, GaussianSource, Log, Slices, StageContext, StageOutcome};

/// The fast configuration, training: coarse initialisation, 80x60 views, no SCR. No 3D filter:
/// it scales the flat initial discs' opacity down by their thickness over the filter's width,
/// which costs the first ~100 steps here (held-out PSNR 16.2 -> 9.7 dB after 60 steps with it,
/// -> 19.1 dB after 300; without it 16.2 -> 17.5 dB after 60).
fn train_config(dir: &Path, iterations: usize) -> PathBuf {
    let p = fast_config(dir, "train", "");
    let text = std::fs::read_to_string(&p).unwrap();
    let text = text
        .replace("[init]\nvoxel_size = 0.02\n", "[init]\nvoxel_size = 0.05\ntarget_count = 4000\npixel_stride = 4\n")
        .replace("[scr]\n", "[scr]\nenabled = false\n");
    let text = format!(
        "{text}[gaussians]\nsource = \"train\"\n[gaussians.train]\niterations = {iterations}\nholdout = 3\ndownscale = 8\nlog_every = 10\ncheckpoint_every = 5\nfilter3d = false\n\
         [gaussians.train.densify]\nstart = 10\nstop = {}\ninterval = 10\n",
        iterations / 2
    );
    std::fs::write(&p, text).unwrap();
    p
}

fn report(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn stage_outcome(r: &serde_json::Value, stage: &str) -> String {
    r["stages"].as_array().unwrap().iter().find(|s| s["stage"] == stage).unwrap()["outcome"].as_str().unwrap().to_string()
}

fn checkpoints(cache: &Path) -> Vec<PathBuf> {
    let Ok(dirs) = std::fs::read_dir(cache) else { return Vec::new() };
    dirs.flatten().map(|d| d.path().join(CHECKPOINT_FILE)).filter(|p| p.is_file()).collect()
}

#[test]
// The child is waited for on every path but a failed assertion, where the test process ends anyway.
#[allow(clippy::zombie_processes)]
fn a_killed_training_build_resumes_and_the_bundle_says_trained() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = kitchen_subset(tmp.path(), &[150, 154, 158, 162, 166, 170]);
    let cfg = train_config(tmp.path(), 60);
    let (ds_s, cfg_s) = (ds.to_str().unwrap(), cfg.to_str().unwrap());
    let out = tmp.path().join("site.plumb");
    let rep = tmp.path().join("report.json");
    let cache = tmp.path().join("cache");
    let args = ["build", "--dataset", ds_s, "--renders-per-keyframe", "0", "--config", cfg_s, "--out", out.to_str().unwrap()];

    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_plumb-build"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    let mut killed = false;
    while std::time::Instant::now() < deadline {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if !checkpoints(&cache).is_empty() {
            child.kill().unwrap();
            child.wait().unwrap();
            killed = true;
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    if !killed {
        let _ = child.kill();
        let _ = child.wait();
    }
    assert!(killed, "the build finished or stalled before a checkpoint was written");
    assert!(!out.exists(), "a killed build left a bundle");

    let o = plumb_build(&[&args[..], &["--report", rep.to_str().unwrap()]].concat());
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("training resumed at step"), "{err}");
    let r = report(&rep);
    assert_eq!(stage_outcome(&r, "gaussians"), "resumed");
    assert_eq!(r["gaussians_source"], "trained");
    let t = &r["gaussians_training"];
    let from = t["resumed_from_step"].as_u64().unwrap();
    assert!((5..60).contains(&from) && from.is_multiple_of(5), "resumed from step {from}");
    assert_eq!(t["iterations"], 60);
    assert_eq!((t["train_views"].as_u64(), t["heldout_views"].as_u64(), t["width"].as_u64()), (Some(4), Some(2), Some(80)));
    let (before, after) = (t["heldout_psnr_init"].as_f64().unwrap(), t["heldout_psnr"].as_f64().unwrap());
    eprintln!("held-out PSNR {before:.2} -> {after:.2} dB, depth L1 {} -> {} m", t["heldout_depth_l1_init"], t["heldout_depth_l1"]);
    assert!(after > before + 0.5, "held-out PSNR {before:.2} -> {after:.2} dB");
    let ssim = t["heldout_ssim"].as_f64().unwrap();
    assert!(ssim > 0.0 && ssim < 1.0, "held-out SSIM {ssim}");
    assert!(checkpoints(&cache).is_empty(), "the checkpoint outlived the finished map");
    let b = plumb_bundle::Bundle::open(&out).unwrap();
    b.verify().unwrap();
    let meta = b.metadata().unwrap();
    assert_eq!(meta.extra["build"]["gaussians_source"], "trained");
    assert_eq!(meta.extra["build"]["gaussians_training"]["heldout_psnr"], t["heldout_psnr"]);
    assert_eq!(meta.build_config["gaussians"]["source"], "train");
    drop(b);

    // From the cache, the map keeps its training report.
    let o = plumb_build(&[&args[..], &["--report", rep.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(&rep);
    assert_eq!(stage_outcome(&r, "gaussians"), "cached");
    assert_eq!(r["gaussians_training"], *t);
    assert!(String::from_utf8_lossy(&o.stdout).contains("training    4 train / 2 held-out views at 80x60"));
}

#[test]
fn damaged_checkpoints_are_said_and_ignored_an_intact_one_is_continued() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = kitchen_subset(tmp.path(), &[150, 158, 166, 174]);
    let cfg = BuildConfig::load(&train_config(tmp.path(), 12)).unwrap();
    let quiet = Log::new(true);
    let inputs = build::input::check(&ds, None, &quiet).unwrap();

    // `--gaussians` with training is refused before any work.
    let ply = tmp.path().join("map.ply");
    let args = build::BuildArgs { dataset: ds.clone(), gaussians: Some(ply), out: tmp.path().join("x.plumb"), report: None, config: None, work_poses: None };
    let e = format!("{:#}", build::run(&args, &cfg, &quiet).err().unwrap());
    assert!(e.contains("--gaussians") && e.contains("source = \"train\""), "{e}");

    let slices = Slices::of(&cfg, GaussianSource::Train);
    let train_cfg = slices.gaussians.train.as_ref().unwrap();
    let init_cfg = slices.gaussians.init.as_ref().unwrap();
    let setup = plumb_gs_train::Setup { init: init_cfg.options, init_max_frames: init_cfg.max_frames, render: train_cfg.render };
    let cache = Cache::open(Some(&tmp.path().join("cache")), true).unwrap();
    let dir = cache.stage_dir("gaussians", gaussians::key(&slices.gaussians, inputs.key)).unwrap();
    let ck_path = dir.join(CHECKPOINT_FILE);
    // A checkpoint after 5 steps of this run, and one of another run (another seed).
    let checkpoint = |opts: &plumb_gs_train::TrainOptions| {
        let mut t = plumb_gs_train::Trainer::start(&inputs.dataset, &setup, opts).unwrap();
        for _ in 0..5 {
            t.step().unwrap();
        }
        t.checkpoint().to_bytes()
    };
    let ours = checkpoint(&train_cfg.options);
    let theirs = checkpoint(&plumb_gs_train::TrainOptions { seed: 7, ..train_cfg.options });

    let plant = |bytes: &[u8]| write_entry(&ck_path, bytes).unwrap();
    let cases: [(&str, &dyn Fn()); 4] = [
        ("flipped bytes (checksum mismatch)", &|| {
            plant(&ours);
            let mut b = std::fs::read(&ck_path).unwrap();
            b[ours.len() / 2] ^= 0x40;
            std::fs::write(&ck_path, b).unwrap();
        }),
        ("truncated", &|| {
            plant(&ours);
            let b = std::fs::read(&ck_path).unwrap();
            std::fs::write(&ck_path, &b[..b.len() / 3]).unwrap();
        }),
        ("not a checkpoint, valid checksum", &|| plant(b"PLUMBGSC but not really")),
        ("another run's", &|| plant(&theirs)),
    ];
    for (what, damage) in cases {
        damage();
        let log = Log::new(true);
        let map = gaussians::run(&slices.gaussians, &inputs, &StageContext { cache: &cache, log: &log }).unwrap_or_else(|e| panic!("{what}: {e:#}"));
        assert_eq!(map.outcome, StageOutcome::Computed, "{what}");
        assert_eq!(map.source, "trained");
        let t = map.training.unwrap();
        assert_eq!((t.iterations, t.resumed_from_step), (12, None), "{what}");
        let w = log.warnings();
        assert!(w.len() == 1 && w[0].contains(CHECKPOINT_FILE), "{what}: {w:?}");
        assert!(!ck_path.exists(), "{what}: the checkpoint outlived the finished map");
        std::fs::remove_file(dir.join("gaussians.ply")).unwrap();
    }

    // An intact checkpoint of this run is continued from.
    plant(&ours);
    let log = Log::new(true);
    let map = gaussians::run(&slices.gaussians, &inputs, &StageContext { cache: &cache, log: &log }).unwrap();
    assert_eq!(map.outcome, StageOutcome::Resumed);
    assert_eq!(map.training.unwrap().resumed_from_step, Some(5));
    assert!(log.warnings().is_empty(), "{:?}", log.warnings());

    // A damaged training report is recomputed with the map, not left out of the bundle.
    let report = dir.join("training.json");
    let mut b = std::fs::read(&report).unwrap();
    b[3] ^= 1;
    std::fs::write(&report, b).unwrap();
    let log = Log::new(true);
    let map = gaussians::run(&slices.gaussians, &inputs, &StageContext { cache: &cache, log: &log }).unwrap();
    assert_eq!(map.outcome, StageOutcome::Computed);
    assert!(map.training.is_some());
    assert!(log.warnings().iter().any(|w| w.contains("training.json")), "{:?}", log.warnings());
}
