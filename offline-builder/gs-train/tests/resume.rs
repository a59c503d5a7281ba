//! Checkpoints on real RGB-D (five kitchen50 frames at 40x30): a run saved after N steps, read
//! back from bytes and resumed to 2N is the run that went straight to 2N, bit for bit (SH
//! raised, densification with its random splits and an opacity reset on both sides of the
//! cut); a checkpoint of other settings is refused.

use std::path::Path;

use plumb_dataset::Dataset;
use plumb_gaussians::InitOptions;
use plumb_gs_train::densify::DensifyOptions;
use plumb_gs_train::exposure::ExposureGauge;
use plumb_gs_train::{Checkpoint, CheckpointError, Progress, Setup, TrainError, TrainOptions, Trainer};

const KITCHEN: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/kitchen50");

fn dataset(dir: &Path) -> Dataset {
    for n in [150, 154, 158, 162, 166] {
        for part in ["color.png", "depth.png", "pose.txt"] {
            let name = format!("frame-{n:06}.{part}");
            std::fs::copy(Path::new(KITCHEN).join(&name), dir.join(&name)).unwrap();
        }
    }
    for f in ["camera-intrinsics.txt", "depth-intrinsics.txt"] {
        std::fs::copy(Path::new(KITCHEN).join(f), dir.join(f)).unwrap();
    }
    Dataset::open(dir).unwrap()
}

fn setup() -> Setup {
    Setup { init: InitOptions { voxel_size: 0.05, target_count: 3000, pixel_stride: 8, ..Default::default() }, ..Setup::default() }
}

fn options() -> TrainOptions {
    TrainOptions {
        iterations: 24,
        holdout: 4,
        downscale: 16,
        sh_interval: 8,
        densify: DensifyOptions { start: 4, stop: 20, interval: 5, grad_threshold: 1e-5, opacity_reset_interval: 16, ..Default::default() },
        log_every: 4,
        ..Default::default()
    }
}

fn run_to_end(t: &mut Trainer, lines: &mut Vec<(usize, u64, u64)>) {
    while !t.is_done() {
        if let Some(Progress { iteration, loss, train_psnr, .. }) = t.step().unwrap() {
            lines.push((iteration, loss.to_bits(), train_psnr.to_bits()));
        }
    }
}

#[test]
fn a_resumed_run_continues_bit_for_bit() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset(tmp.path());
    let (setup, opts) = (setup(), options());

    let mut straight = Trainer::start(&ds, &setup, &opts).unwrap();
    let mut straight_lines = Vec::new();
    run_to_end(&mut straight, &mut straight_lines);
    let (g_straight, r_straight) = straight.finish();

    let mut first = Trainer::start(&ds, &setup, &opts).unwrap();
    let mut lines = Vec::new();
    while first.step_count() < 12 {
        if let Some(Progress { iteration, loss, train_psnr, .. }) = first.step().unwrap() {
            lines.push((iteration, loss.to_bits(), train_psnr.to_bits()));
        }
    }
    let bytes = first.checkpoint().to_bytes();
    drop(first);
    let mut resumed = Trainer::resume(&ds, &setup, &opts, Checkpoint::from_bytes(&bytes).unwrap()).unwrap();
    assert_eq!(resumed.step_count(), 12);
    run_to_end(&mut resumed, &mut lines);
    let (g_resumed, r_resumed) = resumed.finish();

    assert_eq!(lines, straight_lines, "progress lines (step, loss, PSNR bits)");
    assert_eq!(g_resumed, g_straight, "trained Gaussians");
    assert_eq!(r_resumed.iterations, 24);
    assert_eq!(r_resumed.resumed_from_step, Some(12));
    assert_eq!(r_straight.resumed_from_step, None);
    assert_eq!(r_resumed.densify, r_straight.densify);
    assert!(r_straight.densify.iter().any(|(it, r)| *it < 12 && r.cloned + r.split > 0), "{:?}", r_straight.densify);
    assert!(r_straight.densify.iter().any(|(it, r)| *it > 12 && r.cloned + r.split > 0), "{:?}", r_straight.densify);
    assert_eq!(r_resumed.heldout_psnr.map(f64::to_bits), r_straight.heldout_psnr.map(f64::to_bits));
    assert_eq!(r_resumed.heldout_psnr_init, r_straight.heldout_psnr_init);
    assert_eq!(r_resumed.heldout_ssim.map(f64::to_bits), r_straight.heldout_ssim.map(f64::to_bits));

    // Other settings: the checkpoint is of another run.
    let other = TrainOptions { seed: 2, ..opts };
    let e = Trainer::resume(&ds, &setup, &other, Checkpoint::from_bytes(&bytes).unwrap()).err().unwrap();
    assert!(matches!(e, TrainError::Checkpoint(CheckpointError::OtherRun)), "{e}");
    // How often lines and checkpoints are written is no other run.
    let chatty = TrainOptions { log_every: 1, checkpoint_every: 3, ..opts };
    assert!(Trainer::resume(&ds, &setup, &chatty, Checkpoint::from_bytes(&bytes).unwrap()).is_ok());
}

/// The colour gauge. With the anchor, the first training view's transform stays the identity
/// while the others move (the map is pinned to that camera). With the mean gauge the
/// transforms' mean stays the identity while each of them moves. Free, neither holds.
#[test]
fn the_exposure_gauge_pins_the_first_view_or_the_mean() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = dataset(tmp.path());
    let identity = plumb_gs_train::exposure::Exposure::identity().affine;
    for (gauge, anchor) in [(ExposureGauge::FirstView, false), (ExposureGauge::Mean, true), (ExposureGauge::Mean, false), (ExposureGauge::Free, false)] {
        let opts = TrainOptions { exposure_gauge: gauge, exposure_anchor: anchor, ..options() };
        let mut t = Trainer::start(&ds, &setup(), &opts).unwrap();
        while !t.is_done() {
            t.step().unwrap();
        }
        let ex = t.checkpoint().exposure;
        let pinned_first = opts.gauge() == ExposureGauge::FirstView;
        assert_eq!(ex[0].affine == identity, pinned_first, "{gauge:?} anchor {anchor}: {:?}", ex[0].affine);
        assert!(ex[1..].iter().all(|e| e.affine != identity), "{gauge:?} anchor {anchor}: another view's transform did not move");
        let off_mean = (0..12).map(|i| (ex.iter().map(|e| e.affine[i]).sum::<f32>() / ex.len() as f32 - identity[i]).abs()).fold(0.0f32, f32::max);
        assert_eq!(off_mean < 1e-6, opts.gauge() == ExposureGauge::Mean, "{gauge:?} anchor {anchor}: mean off the identity by {off_mean}");
    }
}
