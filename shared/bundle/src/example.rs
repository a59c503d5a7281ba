//! A small, complete, valid bundle for tests, tools and documentation: one camera, a keyframe
//! and two renders with keypoints, descriptors and a (fake, clearly named) model blob.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};

use crate::*;

/// Writes the example bundle to `path` and returns the path.
pub fn write_example(path: &Path) -> Result<PathBuf, BundleError> {
    let mut w = BundleWriter::create(path)?;
    let mut meta = Metadata::new("example-site", env!("CARGO_PKG_VERSION"));
    meta.build_config = serde_json::json!({"renders_per_keyframe": 2, "note": "plumb_bundle::example"});
    w.add_metadata(&meta)?;
    let cam =
        plumb_geometry::Camera { width: 640, height: 480, pinhole: plumb_geometry::Pinhole { fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 }, distortion: None };
    w.add_records(SectionKind::Cameras, "cameras", &[CameraRecord::from_camera(0, &cam)])?;
    let views: Vec<ViewRecord> = (0..3u32)
        .map(|i| {
            let mut v: ViewRecord = bytemuck::Zeroable::zeroed();
            v.id = i;
            v.kind = if i == 0 { view_kind::KEYFRAME } else { view_kind::RENDER };
            v.source_keyframe = if i == 0 { NONE_U32 } else { 0 };
            v.first_keypoint = i as u64 * 2;
            v.keypoint_count = 2;
            v.set_pose(&Isometry3::new(Vector3::new(i as f64, 0.5, -1.0), Vector3::new(0.1, 0.2, 0.3)));
            v.set_name(&format!("frame-{i:06}"));
            v
        })
        .collect();
    w.add_records(SectionKind::ReferenceViews, "views", &views)?;
    let kps: Vec<KeypointRecord> =
        (0..6).map(|i| KeypointRecord { x: i as f32, y: 2.0 * i as f32, score: 0.5, flags: 0, point: [1.0, 2.0, i as f32], reserved: 0 }).collect();
    w.add_records(SectionKind::Keypoints, "keypoints", &kps)?;
    let desc: Vec<f32> = (0..6 * 128).map(|i| (i % 7) as f32 / 7.0).collect();
    w.add_section(SectionKind::LocalDescriptors, "aliked-f32", 128 * 4, 6, bytemuck::cast_slice(&desc))?;
    let glob: Vec<f32> = (0..3 * 64).map(|i| i as f32).collect();
    w.add_section(SectionKind::GlobalDescriptors, "vlad-f32", 64 * 4, 3, bytemuck::cast_slice(&glob))?;
    w.add_section(SectionKind::NeuralModel, "example-not-onnx", 1, 5, b"bytes")?;
    w.finish()
}

/// Damaged copies of a valid bundle, one per kind of damage `plumb-run verify` must report:
/// `(label, bytes)`. Edits to the header or table are resealed (checksums recomputed) where
/// the point is to test the meaning of a field rather than the checksum.
pub fn damaged_variants(valid: &[u8]) -> Vec<(&'static str, Vec<u8>)> {
    use crate::format::*;
    let header: Header = bytemuck::pod_read_unaligned(&valid[..HEADER_SIZE]);
    let table = header.table_offset as usize;
    let with = |f: &dyn Fn(&mut Vec<u8>)| {
        let mut b = valid.to_vec();
        f(&mut b);
        b
    };
    let edit_header = |f: &dyn Fn(&mut Header)| {
        with(&|b: &mut Vec<u8>| {
            let mut h: Header = bytemuck::pod_read_unaligned(&b[..HEADER_SIZE]);
            f(&mut h);
            reseal_header(b, h);
        })
    };
    let edit_entry = |i: usize, f: &dyn Fn(&mut SectionEntry)| {
        with(&|b: &mut Vec<u8>| {
            let at = table + i * ENTRY_SIZE;
            let mut e: SectionEntry = bytemuck::pod_read_unaligned(&b[at..at + ENTRY_SIZE]);
            f(&mut e);
            b[at..at + ENTRY_SIZE].copy_from_slice(bytemuck::bytes_of(&e));
            let mut h: Header = bytemuck::pod_read_unaligned(&b[..HEADER_SIZE]);
            h.table_checksum = checksum(&b[table..table + h.section_count as usize * ENTRY_SIZE]);
            reseal_header(b, h);
        })
    };
    let first_payload = HEADER_SIZE + 3;
    vec![
        ("empty", Vec::new()),
        ("truncated-in-header", valid[..40].to_vec()),
        ("truncated-after-header", valid[..HEADER_SIZE + 1].to_vec()),
        ("truncated-in-payload", valid[..table / 2].to_vec()),
        ("truncated-in-table", valid[..valid.len() - 10].to_vec()),
        ("wrong-magic", with(&|b: &mut Vec<u8>| b[..8].copy_from_slice(b"NOTPLUMB"))),
        ("flipped-header-byte", with(&|b: &mut Vec<u8>| b[20] ^= 0x04)),
        ("flipped-table-byte", with(&|b: &mut Vec<u8>| b[table + 9] ^= 0x40)),
        ("flipped-payload-byte", with(&|b: &mut Vec<u8>| b[first_payload] ^= 0x01)),
        ("newer-major-version", edit_header(&|h: &mut Header| h.format_major = FORMAT_MAJOR + 1)),
        ("table-out-of-range", edit_header(&|h: &mut Header| h.section_count += 1000)),
        ("section-out-of-range", edit_entry(1, &|e: &mut SectionEntry| e.offset = header.table_offset)),
        ("sections-overlap", edit_entry(2, &|e: &mut SectionEntry| e.offset -= ALIGN)),
        ("section-misaligned", edit_entry(1, &|e: &mut SectionEntry| e.offset += 8)),
        ("count-does-not-fit", edit_entry(4, &|e: &mut SectionEntry| e.element_count = u64::MAX / 3)),
    ]
}

fn reseal_header(bytes: &mut [u8], mut h: crate::format::Header) {
    h.header_checksum = h.compute_checksum();
    bytes[..crate::format::HEADER_SIZE].copy_from_slice(bytemuck::bytes_of(&h));
}
