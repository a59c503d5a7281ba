#![allow(dead_code)]
//! A small but complete bundle used by the damage and round-trip tests.

use std::path::Path;

use plumb_bundle::*;

pub fn sample_bundle(path: &Path) -> Vec<u8> {
    let mut w = BundleWriter::create(path).unwrap();
    let mut meta = Metadata::new("test-site", "0.1.0");
    meta.build_config = serde_json::json!({"renders_per_keyframe": 25});
    w.add_metadata(&meta).unwrap();
    let cam = plumb_geometry::Camera {
        width: 640,
        height: 480,
        pinhole: plumb_geometry::Pinhole { fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 },
        distortion: None,
    };
    w.add_records(SectionKind::Cameras, "cameras", &[CameraRecord::from_camera(0, &cam)]).unwrap();
    let mut views = Vec::new();
    for i in 0..3u32 {
        let mut v: ViewRecord = bytemuck::Zeroable::zeroed();
        v.id = i;
        v.kind = if i == 0 { view_kind::KEYFRAME } else { view_kind::RENDER };
        v.source_keyframe = if i == 0 { NONE_U32 } else { 0 };
        v.first_keypoint = i as u64 * 2;
        v.keypoint_count = 2;
        v.set_pose(&nalgebra::Isometry3::new(nalgebra::Vector3::new(i as f64, 0.5, -1.0), nalgebra::Vector3::new(0.1, 0.2, 0.3)));
        v.set_name(&format!("frame-{i:06}"));
        views.push(v);
    }
    w.add_records(SectionKind::ReferenceViews, "views", &views).unwrap();
    let kps: Vec<KeypointRecord> = (0..6)
        .map(|i| KeypointRecord { x: i as f32, y: 2.0 * i as f32, score: 0.5, flags: 0, point: [1.0, 2.0, i as f32], reserved: 0 })
        .collect();
    w.add_records(SectionKind::Keypoints, "keypoints", &kps).unwrap();
    let desc: Vec<f32> = (0..6 * 128).map(|i| (i % 7) as f32 / 7.0).collect();
    w.add_section(SectionKind::LocalDescriptors, "aliked-f32", 128 * 4, 6, bytemuck::cast_slice(&desc)).unwrap();
    let glob: Vec<f32> = (0..3 * 64).map(|i| i as f32).collect();
    w.add_section(SectionKind::GlobalDescriptors, "vlad-f32", 64 * 4, 3, bytemuck::cast_slice(&glob)).unwrap();
    w.add_section(SectionKind::NeuralModel, "aliked-n16", 1, 5, b"onnx!").unwrap();
    w.finish().unwrap();
    std::fs::read(path).unwrap()
}

/// Rewrites the header checksum so a deliberately edited header is "consistent" and the
/// reader must catch the edit by its meaning, not by the checksum.
pub fn reseal_header(bytes: &mut [u8]) {
    let mut h: format::Header = bytemuck::pod_read_unaligned(&bytes[..64]);
    h.header_checksum = h.compute_checksum();
    bytes[..64].copy_from_slice(bytemuck::bytes_of(&h));
}

/// Rewrites the table checksum (and then the header) after a deliberate table edit.
pub fn reseal_table(bytes: &mut [u8]) {
    let mut h: format::Header = bytemuck::pod_read_unaligned(&bytes[..64]);
    let start = h.table_offset as usize;
    let end = start + h.section_count as usize * 64;
    h.table_checksum = format::checksum(&bytes[start..end]);
    bytes[..64].copy_from_slice(bytemuck::bytes_of(&h));
    reseal_header(bytes);
}

pub fn header(bytes: &[u8]) -> format::Header {
    bytemuck::pod_read_unaligned(&bytes[..64])
}

/// Byte offset of table entry `i`.
pub fn entry_offset(bytes: &[u8], i: usize) -> usize {
    header(bytes).table_offset as usize + i * 64
}
