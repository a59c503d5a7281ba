//! Faults the robot runtime meets in the field, across real processes:
//! - the map file is rewritten in place (`cp other.plumb site.plumb`) while `replay` localises
//!   against it: the runtime holds a private verified copy, so it never crashes (SIGBUS) and
//!   its poses do not change;
//! - a payload byte of the map is damaged: refused at open (every checksum is checked), never
//!   a fix from damaged data;
//! - the camera delivers frames at a higher resolution than the map was built at: HGVL shrinks
//!   them to the map's working resolution and still localises.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use plumb_hil_tests::{KITCHEN50, build_kitchen_bundle, kitchen_frames, workspace_binary};

const MAP: [u32; 8] = [150, 154, 158, 162, 166, 170, 174, 178];
const QUERIES: [u32; 4] = [152, 160, 168, 176];

fn replay(bundle: &Path, seq: &Path, report: &Path) -> Command {
    let mut c = Command::new(workspace_binary("plumb-run"));
    c.args(["replay", "--method", "hgvl", "--quiet", "--bundle"]).arg(bundle).arg("--sequence").arg(seq).arg("--report").arg(report);
    c
}

fn report(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn a_map_rewritten_in_place_and_oversized_frames_do_not_hurt_the_runtime() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = build_kitchen_bundle(dir.path(), &MAP);
    let seq = dir.path().join("query");
    kitchen_frames(&seq, &QUERIES).unwrap();

    // Reference run on an untouched map.
    let clean = dir.path().join("clean.json");
    let o = replay(&bundle, &seq, &clean).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let clean = report(&clean);
    assert_eq!(clean["localized"], QUERIES.len(), "{}", clean["frames"]);
    assert_eq!(clean["wrong_poses"], 0, "no pose more than 10 deg or 1 m off");

    // The same replay while the map file is rewritten in place, over and over, with another
    // bundle's bytes and back (same inode: what cp, scp and rsync --inplace do).
    let live = dir.path().join("live.plumb");
    std::fs::copy(&bundle, &live).unwrap();
    let original = std::fs::read(&bundle).unwrap();
    let other = dir.path().join("other.plumb");
    assert!(Command::new(workspace_binary("plumb-build")).args(["example-bundle", "--out"]).arg(&other).status().unwrap().success());
    let other = std::fs::read(&other).unwrap();
    let during = dir.path().join("during.json");
    let mut child = replay(&live, &seq, &during).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    // Let it read the map first (a rewrite during the read is refused, which is fine too).
    std::thread::sleep(Duration::from_millis(1500));
    let mut rewrites = 0;
    while child.try_wait().unwrap().is_none() {
        std::fs::write(&live, if rewrites % 2 == 0 { &other } else { &original }).unwrap();
        rewrites += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.code().is_some(), "replay was killed by a signal while its map was rewritten: {:?} {stderr}", o.status);
    if o.status.code() == Some(2) {
        // Only acceptable failure: the rewrite hit the read at start, said in one line.
        assert!(stderr.contains("changed while it was being read") && stderr.lines().count() == 1, "{stderr}");
    } else {
        assert!(o.status.success(), "{stderr}");
        assert!(rewrites > 0);
        let during = report(&during);
        assert_eq!(during["localized"], clean["localized"]);
        for (a, b) in during["frames"].as_array().unwrap().iter().zip(clean["frames"].as_array().unwrap()) {
            assert_eq!(a["trans_err_m"], b["trans_err_m"], "the rewritten file never reached the localiser");
        }
    }

    // One flipped bit inside a payload (a reference view's pose, a LightGlue layer): replay
    // and fix refuse the map at open, naming the file and the damaged section, exit 2.
    let damaged = dir.path().join("damaged.plumb");
    let b = plumb_bundle::Bundle::open(&bundle).unwrap();
    for section in ["views", "lightglue/layer_0"] {
        let s = b.sections().find(|s| s.name() == section).unwrap();
        let mut bytes = original.clone();
        bytes[s.entry.offset as usize + 40] ^= 0x10;
        std::fs::write(&damaged, &bytes).unwrap();
        for cmd in [replay(&damaged, &seq, &dir.path().join("x.json")).output().unwrap(), {
            let mut c = Command::new(workspace_binary("plumb-run"));
            c.args(["fix", "--bundle"]).arg(&damaged).arg("--sequence").arg(&seq).output().unwrap()
        }] {
            let stderr = String::from_utf8_lossy(&cmd.stderr);
            assert_eq!(cmd.status.code(), Some(2), "{section}: {stderr}");
            assert!(stderr.contains("damaged.plumb") && stderr.contains(section) && stderr.contains("checksum"), "{stderr}");
            assert_eq!(stderr.lines().count(), 1, "{stderr}");
        }
    }

    // Frames at twice the map's resolution (the camera's K scaled with them): shrunk to the
    // map's 640x480 and localised like the originals.
    let big = dir.path().join("big");
    std::fs::create_dir_all(&big).unwrap();
    for n in &QUERIES[..2] {
        let name = format!("frame-{n:06}");
        let img = image::open(Path::new(KITCHEN50).join(format!("{name}.color.png"))).unwrap().to_rgb8();
        image::imageops::resize(&img, 1280, 960, image::imageops::FilterType::Triangle).save(big.join(format!("{name}.color.png"))).unwrap();
        std::fs::copy(Path::new(KITCHEN50).join(format!("{name}.pose.txt")), big.join(format!("{name}.pose.txt"))).unwrap();
    }
    // 7-Scenes' K (fx 525, c = 320, 240) at twice the size, in plumb's pixel-centre convention.
    std::fs::write(big.join("camera-intrinsics.txt"), "1050 0 640.5\n0 1050 480.5\n0 0 1\n").unwrap();
    let big_report = dir.path().join("big.json");
    let o = replay(&bundle, &big, &big_report).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = report(&big_report);
    for f in r["frames"].as_array().unwrap() {
        assert_eq!(f["localized"], true, "{f}");
        assert!(f["trans_err_m"].as_f64().unwrap() < 0.1 && f["rot_err_deg"].as_f64().unwrap() < 3.0, "{f}");
        assert_eq!(f["details"]["query_scale"], 0.5, "{f}");
    }
}
