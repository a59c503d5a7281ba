//! Every kind of damage the issue lists is reported as an error that names the problem;
//! none panics. (The CLI turns these into one stderr line and exit code 2: see robot-runtime's tests.)

mod common;
use common::*;
use plumb_bundle::*;

fn open_err(bytes: &[u8]) -> BundleError {
    match Bundle::from_bytes("damaged.plumb", bytes).and_then(|b| b.verify()) {
        Ok(()) => panic!("damaged bundle accepted"),
        Err(e) => e,
    }
}

fn fresh() -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    sample_bundle(&dir.path().join("site.plumb"))
}

#[test]
fn intact_bundle_opens_and_verifies() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("site.plumb");
    let bytes = sample_bundle(&path);
    let b = Bundle::open(&path).unwrap();
    b.verify().unwrap();
    assert_eq!(b.file_len(), bytes.len() as u64);
    assert_eq!(b.metadata().unwrap().site, "example-site");
    assert_eq!(b.views().unwrap().len(), 3);
    assert_eq!(b.views().unwrap()[2].name_str(), "frame-000002");
    assert!((b.views().unwrap()[1].pose().translation.vector.x - 1.0).abs() < 1e-12);
    let (dim, desc) = b.require(SectionKind::LocalDescriptors).unwrap().as_rows::<f32>().unwrap();
    assert_eq!((dim, desc.len()), (128, 6 * 128));
    assert_eq!(b.section_named(SectionKind::NeuralModel, "example-not-onnx").unwrap().bytes(), b"bytes");
    for s in b.sections() {
        assert_eq!(s.entry.offset % 64, 0, "every section 64-byte aligned");
    }
    // No temporary file is left beside the target.
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, vec![std::ffi::OsString::from("site.plumb")]);
}

#[test]
fn empty_short_and_wrong_magic() {
    assert_eq!(open_err(&[]).damage(), Some(&Damage::Empty));
    assert_eq!(open_err(&fresh()[..40]).damage(), Some(&Damage::TooShortForHeader(40)));
    let mut b = fresh();
    b[0] = b'X';
    assert_eq!(open_err(&b).damage(), Some(&Damage::BadMagic));
    let e = open_err(b"PK\x03\x04 this is a zip file, not a bundle at all, definitely longer than 64 bytes");
    assert_eq!(e.damage(), Some(&Damage::BadMagic));
}

#[test]
fn truncated_anywhere_is_caught() {
    let b = fresh();
    for cut in [64, 65, 100, 200, b.len() / 2, b.len() - 64, b.len() - 1] {
        let e = open_err(&b[..cut]);
        assert!(matches!(e.damage(), Some(Damage::LengthMismatch { .. })), "cut at {cut}: {e}");
    }
    let mut longer = b.clone();
    longer.extend_from_slice(&[0; 10]);
    assert!(matches!(open_err(&longer).damage(), Some(Damage::LengthMismatch { .. })));
}

#[test]
fn flipped_bytes_in_header_table_and_payload() {
    let b = fresh();
    let h = header(&b);
    // Every single-bit flip in the header is detected (magic or header checksum).
    for byte in 0..64 {
        let mut d = b.clone();
        d[byte] ^= 0x10;
        let e = open_err(&d);
        assert!(e.damage().is_some(), "header byte {byte}: {e}");
    }
    // Table bytes: the table checksum.
    for byte in (h.table_offset as usize..b.len()).step_by(7) {
        let mut d = b.clone();
        d[byte] ^= 0x01;
        assert_eq!(open_err(&d).damage(), Some(&Damage::TableChecksum), "table byte {byte}");
    }
    // Payload bytes: open succeeds (no checksum pass at open), verify names the section.
    for byte in (64..h.table_offset as usize).step_by(13) {
        let mut d = b.clone();
        d[byte] ^= 0x80;
        let opened = Bundle::from_bytes("x", &d).unwrap();
        match opened.verify() {
            Err(BundleError::Damaged { problem: Damage::PayloadChecksum { .. }, .. }) => {}
            Ok(()) => {
                // A flip in inter-section padding changes no section; that is the only way to pass.
                let inside = opened.sections().any(|s| (s.entry.offset as usize..(s.entry.offset + s.entry.length) as usize).contains(&byte));
                assert!(!inside, "payload byte {byte} flipped but verify passed");
            }
            Err(e) => panic!("payload byte {byte}: unexpected {e}"),
        }
    }
}

#[test]
fn newer_versions_are_refused_and_unknown_kinds_of_this_version_open() {
    let mut b = fresh();
    b[8..10].copy_from_slice(&2u16.to_le_bytes());
    reseal_header(&mut b);
    let e = open_err(&b);
    let msg = e.to_string();
    assert!(matches!(e, BundleError::UnsupportedVersion { found_major: 2, .. }), "{msg}");
    assert!(msg.contains("newer plumb-build"), "{msg}"); // A section kind this reader does not know, in this format version, opens and verifies
    // (readers skip it) ...
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("newer.plumb");
    let mut w = BundleWriter::create(&path).unwrap();
    w.add_metadata(&Metadata::new("s", "9.9")).unwrap();
    w.add_section(SectionKind::Unknown(999), "future", 3, 2, b"abcdef").unwrap();
    w.finish().unwrap();
    let mut b = std::fs::read(&path).unwrap();
    let opened = Bundle::from_bytes("same", &b).unwrap();
    opened.verify().unwrap();
    assert_eq!(opened.section(SectionKind::Unknown(999)).unwrap().bytes(), b"abcdef");
    // ... but a newer minor may hold encodings this reader would misread: refused by name.
    b[10..12].copy_from_slice(&(FORMAT_MINOR + 99).to_le_bytes());
    reseal_header(&mut b);
    let e = Bundle::from_bytes("newer", &b).err().expect("a newer minor is refused");
    let msg = e.to_string();
    assert!(matches!(e, BundleError::UnsupportedVersion { found_minor, .. } if found_minor == FORMAT_MINOR + 99), "{msg}");
    assert!(msg.contains("update plumb"), "{msg}");
}

#[test]
fn duplicate_sections_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dup.plumb");
    let mut w = BundleWriter::create(&path).unwrap();
    w.add_section(SectionKind::NeuralModel, "a", 1, 1, b"x").unwrap();
    w.add_section(SectionKind::NeuralModel, "b", 1, 1, b"y").unwrap();
    assert!(w.add_section(SectionKind::NeuralModel, "b", 1, 1, b"z").is_err(), "the writer refuses a second section of one kind and name");
    w.add_metadata(&Metadata::new("s", "0")).unwrap();
    assert!(w.add_metadata(&Metadata::new("s", "0")).is_err(), "metadata twice");
    w.finish().unwrap();
    let b = std::fs::read(&path).unwrap();
    // Rename section 1 to section 0's name (table resealed): which one would a reader get?
    let d = edit_entry(&b, 1, |e| e.name[0] = b'a');
    assert!(matches!(open_err(&d).damage(), Some(Damage::DuplicateSection { first: 0, second: 1, .. })));
    // Two metadata sections, whatever their names.
    let d = edit_entry(&b, 0, |e| e.kind = SectionKind::Metadata.code());
    assert!(matches!(open_err(&d).damage(), Some(Damage::DuplicateSection { .. })), "{}", open_err(&d));
}

#[test]
fn a_section_swapped_in_from_another_bundle_is_refused_by_verify() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, payload: &[u8]| {
        let path = dir.path().join(name);
        let mut w = BundleWriter::create(&path).unwrap();
        w.add_metadata(&Metadata::new(name, "0")).unwrap();
        w.add_section(SectionKind::ScrHead, "scr/head", 1, payload.len() as u64, payload).unwrap();
        w.finish().unwrap();
        std::fs::read(path).unwrap()
    };
    let a = write("a.plumb", b"head of site A..");
    let b = write("b.plumb", b"head of site B..");
    let ma = Bundle::from_bytes("a", &a).unwrap().metadata().unwrap();
    assert_eq!(ma.sections.len(), 1, "the manifest lists the other sections");
    assert_eq!(ma.map_id.len(), 16);
    assert_ne!(ma.map_id, Bundle::from_bytes("b", &b).unwrap().map_id().unwrap(), "different maps, different ids");
    // B's head into A (same length), with A's table checksums recomputed: layout-sound.
    let head = |bytes: &[u8]| {
        let bundle = Bundle::from_bytes("x", bytes).unwrap();
        let s = bundle.section(SectionKind::ScrHead).unwrap();
        (s.entry.offset as usize, s.entry.length as usize, s.index)
    };
    let (off_a, len, index) = head(&a);
    let (off_b, _, _) = head(&b);
    let mut swapped = a.clone();
    swapped[off_a..off_a + len].copy_from_slice(&b[off_b..off_b + len]);
    let swapped = edit_entry(&swapped, index, |e| e.checksum = format::checksum(&b[off_b..off_b + len]));
    let opened = Bundle::from_bytes("swapped", &swapped).unwrap();
    let e = opened.verify().unwrap_err().to_string();
    assert!(e.contains("scr/head") && e.contains("manifest"), "{e}");
}

#[test]
fn a_loaded_bundle_is_immune_to_the_file_being_overwritten_in_place() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("site.plumb");
    let valid = sample_bundle(&path);
    let loaded = Bundle::load(&path).unwrap();
    assert!(!loaded.source_changed());
    // `cp other site.plumb` rewrites the same inode: truncate, then write other bytes.
    std::fs::write(&path, b"short").unwrap();
    assert!(loaded.source_changed(), "the service can see that a new map was deployed");
    loaded.verify().unwrap();
    let views = loaded.views().unwrap();
    assert_eq!(views.len(), 3);
    let total: usize = loaded.sections().map(|s| s.bytes().len()).sum();
    assert!(total > 0 && total < valid.len());
    // Loading a damaged file fails with the file named, like verify.
    let e = Bundle::load(&path).err().unwrap().to_string();
    assert!(e.contains("site.plumb"), "{e}");
}

/// Edits table entry `i` with `edit`, then reseals checksums so the semantic check must catch it.
fn edit_entry(b: &[u8], i: usize, edit: impl Fn(&mut format::SectionEntry)) -> Vec<u8> {
    let mut d = b.to_vec();
    let off = entry_offset(&d, i);
    let mut e: format::SectionEntry = bytemuck::pod_read_unaligned(&d[off..off + 64]);
    edit(&mut e);
    d[off..off + 64].copy_from_slice(bytemuck::bytes_of(&e));
    reseal_table(&mut d);
    d
}

#[test]
fn sections_out_of_range_overlapping_misaligned_or_miscounted() {
    let b = fresh();
    let h = header(&b);
    let e = open_err(&edit_entry(&b, 1, |e| e.offset = h.table_offset));
    assert!(matches!(e.damage(), Some(Damage::SectionOutOfRange { .. })), "{e}");
    let e = open_err(&edit_entry(&b, 1, |e| e.offset = u64::MAX - 63));
    assert!(matches!(e.damage(), Some(Damage::SectionOutOfRange { .. })), "{e}");
    let e = open_err(&edit_entry(&b, 1, |e| e.offset = 0));
    assert!(matches!(e.damage(), Some(Damage::SectionOutOfRange { .. })), "header is not payload: {e}");
    let e = open_err(&edit_entry(&b, 2, |e| e.offset -= 64));
    assert!(matches!(e.damage(), Some(Damage::SectionsOverlap { .. })), "{e}");
    let e = open_err(&edit_entry(&b, 2, |e| e.offset += 8));
    assert!(matches!(e.damage(), Some(Damage::SectionMisaligned { .. })), "{e}");
    let e = open_err(&edit_entry(&b, 4, |e| e.element_count += 1));
    assert!(matches!(e.damage(), Some(Damage::CountMismatch { .. })), "{e}");
    let e = open_err(&edit_entry(&b, 4, |e| e.element_count = u64::MAX));
    assert!(matches!(e.damage(), Some(Damage::CountMismatch { .. })), "{e}");
    let e = open_err(&edit_entry(&b, 1, |e| e.element_size = 7));
    assert!(matches!(e.damage(), Some(Damage::CountMismatch { .. } | Damage::ElementSize { .. })), "{e}");

    // Table pointing outside the file, or misaligned.
    let mut d = b.clone();
    d[24..32].copy_from_slice(&(b.len() as u64 + 64).to_le_bytes());
    reseal_header(&mut d);
    assert!(matches!(open_err(&d).damage(), Some(Damage::TableOutOfRange { .. })));
    let mut d = b.clone();
    d[24..32].copy_from_slice(&(h.table_offset + 4).to_le_bytes());
    reseal_header(&mut d);
    assert!(matches!(open_err(&d).damage(), Some(Damage::TableMisaligned(_))));
    let mut d = b.clone();
    d[16..20].copy_from_slice(&u32::MAX.to_le_bytes());
    reseal_header(&mut d);
    assert!(matches!(open_err(&d).damage(), Some(Damage::TableOutOfRange { .. })));
}

#[test]
fn inconsistent_contents_are_caught_by_verify() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.plumb");
    let mut w = BundleWriter::create(&path).unwrap();
    w.add_metadata(&Metadata::new("s", "0")).unwrap();
    let mut v: ViewRecord = bytemuck::Zeroable::zeroed();
    v.camera_id = 5;
    w.add_records(SectionKind::ReferenceViews, "views", &[v]).unwrap();
    w.finish().unwrap();
    let e = Bundle::open(&path).unwrap().verify().unwrap_err().to_string();
    assert!(e.contains("camera 5"), "{e}");

    let mut w = BundleWriter::create(&path).unwrap();
    w.add_section(SectionKind::Metadata, "metadata", 1, 3, b"{{{").unwrap();
    w.finish().unwrap();
    let e = Bundle::open(&path).unwrap().verify().unwrap_err().to_string();
    assert!(e.contains("not valid JSON"), "{e}");
}

#[test]
fn directory_and_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    assert!(matches!(Bundle::open(dir.path()), Err(BundleError::IsDirectory(_))));
    let e = Bundle::open(dir.path().join("none.plumb")).err().unwrap().to_string();
    assert!(e.contains("none.plumb"), "{e}");
    let empty = dir.path().join("empty.plumb");
    std::fs::write(&empty, b"").unwrap();
    assert_eq!(Bundle::open(&empty).err().unwrap().damage(), Some(&Damage::Empty));
}

#[test]
fn interrupted_writer_leaves_no_bundle_and_keeps_the_old_one() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("site.plumb");
    let old = sample_bundle(&path);
    {
        let mut w = BundleWriter::create(&path).unwrap();
        w.add_metadata(&Metadata::new("half", "0")).unwrap();
        // Dropped without finish: an interrupted build.
    }
    assert_eq!(std::fs::read(&path).unwrap(), old, "old bundle untouched");
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names.len(), 1, "temporary removed: {names:?}");
    let fresh_path = dir.path().join("new.plumb");
    drop(BundleWriter::create(&fresh_path).unwrap());
    assert!(!fresh_path.exists());
}

#[test]
fn writer_refuses_inconsistent_sections() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = BundleWriter::create(dir.path().join("x.plumb")).unwrap();
    assert!(w.add_section(SectionKind::NeuralModel, "m", 4, 3, b"12345").is_err());
    assert!(w.add_section(SectionKind::Cameras, "c", 8, 1, &[0; 8]).is_err(), "wrong record size for a known kind");
    assert!(w.add_section(SectionKind::NeuralModel, "a-name-that-is-far-too-long-for-the-table", 1, 1, b"x").is_err());
}

#[test]
fn every_listed_damage_kind_is_an_error() {
    let b = fresh();
    for (label, bytes) in example::damaged_variants(&b) {
        let e = open_err(&bytes);
        let msg = e.to_string();
        assert!(!msg.contains('\n'), "{label}: one line: {msg}");
        assert!(msg.starts_with("damaged.plumb: "), "{label}: names the file: {msg}");
    }
}
