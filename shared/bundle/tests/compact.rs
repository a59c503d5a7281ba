//! Format 1.1: compact keypoints decode to the lifted points, 1.0 bundles still open, and a
//! damaged or inconsistent compact section is a one-line error, never a panic.

mod common;
use common::*;
use nalgebra::{Isometry3, Point3, Vector3};
use plumb_bundle::*;
use plumb_geometry::{Camera, Pinhole, Pose};

const K: Pinhole = Pinhole { fx: 525.0, fy: 520.0, cx: 319.5, cy: 239.5 };

fn pose(i: u32) -> Pose {
    Isometry3::new(Vector3::new(i as f64 * 3.0, -20.0, 7.5), Vector3::new(0.3, -1.2, 0.4 + i as f64))
}

/// A keypoint lifted as the builder lifts it: pixel, depth along z, world point in f32.
fn lifted(x: f32, y: f32, depth: f64, pose: &Pose) -> KeypointRecord {
    let pc = Point3::new((x as f64 - K.cx) / K.fx * depth, (y as f64 - K.cy) / K.fy * depth, depth);
    let pw = pose * pc;
    KeypointRecord { x, y, score: 0.73, flags: KeypointRecord::FROM_SENSOR_DEPTH, point: [pw.x as f32, pw.y as f32, pw.z as f32], reserved: 0 }
}

#[test]
fn compact_keypoints_rebuild_the_lifted_points() {
    let p = pose(1);
    for (i, depth) in [0.31, 1.0, 2.7, 5.0, 12.3, 45.0].into_iter().enumerate() {
        let k = lifted(17.37 + 97.1 * i as f32, 403.91 - 61.3 * i as f32, depth, &p);
        let (c, err) = CompactKeypoint::encode(&k, &p, &K).unwrap();
        let back = c.decode(&p, &K);
        assert!((back.x - k.x).abs() <= 1.0 / 32.0 + 1e-4 && (back.y - k.y).abs() <= 1.0 / 32.0 + 1e-4, "{k:?} -> {back:?}");
        // f16 depth: 2^-11 relative; the pixel step adds depth / f / 32 sideways; f32 world points add ~1e-5 m at this offset.
        let bound = depth * (2f64.powi(-11) + 1.0 / 500.0 / 32.0) + 2e-5;
        assert!(err <= bound, "depth {depth}: point error {err} > {bound}");
        let d = ((back.point[0] - k.point[0]).powi(2) + (back.point[1] - k.point[1]).powi(2) + (back.point[2] - k.point[2]).powi(2)).sqrt() as f64;
        assert!((d - err).abs() < 1e-4, "reported error {err} is the decoded one {d}");
        assert_eq!(back.flags, KeypointRecord::FROM_SENSOR_DEPTH);
        assert!((back.score - 0.73).abs() <= 0.5 / 255.0 + 1e-6);
    }
    // What cannot be encoded says why.
    let behind = lifted(100.0, 100.0, -2.0, &p);
    assert!(CompactKeypoint::encode(&behind, &p, &K).unwrap_err().contains("depth"));
    let outside = KeypointRecord { x: 5000.0, ..lifted(1.0, 1.0, 2.0, &p) };
    assert!(CompactKeypoint::encode(&outside, &p, &K).unwrap_err().contains("pixel"));
    let nan = KeypointRecord { y: f32::NAN, ..lifted(1.0, 1.0, 2.0, &p) };
    assert!(CompactKeypoint::encode(&nan, &p, &K).is_err());
    let flags = KeypointRecord { flags: 0x100, ..lifted(1.0, 1.0, 2.0, &p) };
    assert!(CompactKeypoint::encode(&flags, &p, &K).unwrap_err().contains("flags"));
}

/// Two views of three keypoints each; `edit` may change the compact records before writing.
fn compact_bundle(edit: impl Fn(&mut Vec<CompactKeypoint>, &mut Vec<ViewRecord>), also_f32: bool) -> (Vec<u8>, Vec<KeypointRecord>) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("compact.plumb");
    let mut w = BundleWriter::create(&path).unwrap();
    w.add_metadata(&Metadata::new("compact", "0")).unwrap();
    let cam = Camera { width: 640, height: 480, pinhole: K, distortion: None };
    w.add_records(SectionKind::Cameras, contract::CAMERAS, &[CameraRecord::from_camera(0, &cam)]).unwrap();
    let mut views = Vec::new();
    let (mut full, mut compact) = (Vec::new(), Vec::new());
    for i in 0..2u32 {
        let mut v: ViewRecord = bytemuck::Zeroable::zeroed();
        v.id = i;
        v.first_keypoint = full.len() as u64;
        v.keypoint_count = 3;
        v.set_pose(&pose(i));
        for j in 0..3 {
            let k = lifted(50.0 + 100.0 * j as f32, 30.0 + 70.0 * i as f32, 1.5 + j as f64, &v.pose());
            compact.push(CompactKeypoint::encode(&k, &v.pose(), &K).unwrap().0);
            full.push(k);
        }
        views.push(v);
    }
    edit(&mut compact, &mut views);
    w.add_records(SectionKind::ReferenceViews, contract::REFERENCE_VIEWS, &views).unwrap();
    w.add_records(SectionKind::CompactKeypoints, contract::COMPACT_KEYPOINTS, &compact).unwrap();
    if also_f32 {
        w.add_records(SectionKind::Keypoints, contract::KEYPOINTS, &full).unwrap();
    }
    w.add_section(SectionKind::LocalDescriptors, "aliked-n16:pq4", 4, compact.len() as u64, &vec![0u8; 4 * compact.len()]).unwrap();
    w.finish().unwrap();
    (std::fs::read(&path).unwrap(), full)
}

#[test]
fn a_compact_bundle_verifies_and_decodes_each_view() {
    let (bytes, full) = compact_bundle(|_, _| {}, false);
    let b = Bundle::from_bytes("compact.plumb", &bytes).unwrap();
    b.verify().unwrap();
    assert_eq!((b.header().format_major, b.header().format_minor), (1, 1));
    assert!(matches!(b.keypoint_store().unwrap(), KeypointStore::Compact(k) if k.len() == 6));
    assert!(b.keypoints().unwrap().is_empty(), "no 1.0 records in a compact bundle");
    for v in b.views().unwrap() {
        let got = b.view_keypoints(v).unwrap();
        let want = &full[v.first_keypoint as usize..][..3];
        for (g, w) in got.iter().zip(want) {
            let d = (0..3).map(|i| (g.point[i] - w.point[i]).powi(2)).sum::<f32>().sqrt();
            assert!(d < 3e-3 && (g.x - w.x).abs() < 0.04, "{g:?} vs {w:?}");
        }
    }
}

#[test]
fn a_format_1_0_bundle_still_opens_and_reads_its_records() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = sample_bundle(&dir.path().join("old.plumb"));
    bytes[10..12].copy_from_slice(&0u16.to_le_bytes());
    reseal_header(&mut bytes);
    let b = Bundle::from_bytes("old.plumb", &bytes).unwrap();
    b.verify().unwrap();
    assert_eq!(b.header().format_minor, 0);
    let v = b.views().unwrap()[1];
    let k = b.view_keypoints(&v).unwrap();
    assert_eq!(k, b.keypoints().unwrap()[2..4].to_vec());
}

fn one_line_error(bytes: &[u8]) -> String {
    let e = Bundle::from_bytes("damaged.plumb", bytes).and_then(|b| b.verify()).expect_err("damaged bundle accepted").to_string();
    assert!(!e.contains('\n') && e.starts_with("damaged.plumb: "), "{e}");
    e
}

#[test]
fn damaged_compact_sections_are_one_line_errors() {
    let (bad_depth, _) = compact_bundle(|c, _| c[4].depth_f16 = half::f16::NAN.to_bits(), false);
    assert!(one_line_error(&bad_depth).contains("compact keypoint 4 has depth NaN"));
    let (negative, _) = compact_bundle(|c, _| c[1].depth_f16 = half::f16::from_f32(-1.0).to_bits(), false);
    assert!(one_line_error(&negative).contains("compact keypoint 1"));
    let (range, _) = compact_bundle(|_, v| v[1].keypoint_count = 4, false);
    assert!(one_line_error(&range).contains("exceed the 6 keypoints"));
    let (both, _) = compact_bundle(|_, _| {}, true);
    assert!(one_line_error(&both).contains("both keypoints and compact_keypoints"));

    let (good, _) = compact_bundle(|_, _| {}, false);
    let b = Bundle::from_bytes("x", &good).unwrap();
    let index = b.sections().find(|s| s.kind() == SectionKind::CompactKeypoints).unwrap().index;
    let offset = b.sections().nth(index).unwrap().entry.offset as usize;
    let mut flipped = good.clone();
    flipped[offset + 3] ^= 0x10;
    assert!(one_line_error(&flipped).contains("checksum mismatch"));
    let mut resized = good.clone();
    let at = entry_offset(&resized, index);
    let mut e: format::SectionEntry = bytemuck::pod_read_unaligned(&resized[at..at + 64]);
    (e.element_size, e.element_count) = (16, 3);
    resized[at..at + 64].copy_from_slice(bytemuck::bytes_of(&e));
    reseal_table(&mut resized);
    assert!(one_line_error(&resized).contains("element size 16, expected 8"));
    // Arbitrary bytes in the compact section (checksums recomputed) never panic.
    for seed in 0..64u8 {
        let mut d = good.clone();
        for (i, byte) in d[offset..offset + 48].iter_mut().enumerate() {
            *byte = byte.wrapping_mul(31).wrapping_add(seed ^ i as u8);
        }
        let mut e: format::SectionEntry = bytemuck::pod_read_unaligned(&d[at..at + 64]);
        e.checksum = format::checksum(&d[offset..offset + e.length as usize]);
        d[at..at + 64].copy_from_slice(bytemuck::bytes_of(&e));
        reseal_table(&mut d);
        if let Ok(b) = Bundle::from_bytes("fuzzed", &d) {
            let _ = b.verify();
            for v in b.views().unwrap_or(&[]) {
                let _ = b.view_keypoints(v);
            }
        }
    }
}
