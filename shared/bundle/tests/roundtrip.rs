//! Property tests: random bundles read back bit-exact; random damage never panics.

mod common;
use plumb_bundle::*;
use proptest::prelude::*;

#[derive(Debug, Clone)]
struct RandomSection {
    kind: u32,
    name: String,
    element_size: u32,
    bytes: Vec<u8>,
}

fn random_section() -> impl Strategy<Value = RandomSection> {
    // Kinds whose element size is free (so any size is legal): known variable-record kinds and
    // unknown ones. Asked of the format itself, so a new fixed-record kind never slips in.
    let kind = (1u32..2000).prop_filter("kind with a free element size", |&k| SectionKind::from_code(k).fixed_element_size().is_none());
    (kind, "[a-z0-9-]{0,24}", 1u32..40, 0usize..50).prop_flat_map(|(kind, name, size, count)| {
        proptest::collection::vec(any::<u8>(), size as usize * count).prop_map(move |bytes| RandomSection {
            kind,
            name: name.clone(),
            element_size: size,
            bytes,
        })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn random_bundles_read_back_bit_exact(sections in proptest::collection::vec(random_section(), 0..12)) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.plumb");
        let mut w = BundleWriter::create(&path).unwrap();
        // One section per kind and name: an index prefix keeps random names apart.
        let sections: Vec<RandomSection> =
            sections.into_iter().enumerate().map(|(i, s)| RandomSection { name: format!("{i:02}{}", &s.name[..s.name.len().min(22)]), ..s }).collect();
        for s in &sections {
            let count = s.bytes.len() as u64 / s.element_size as u64;
            w.add_section(SectionKind::from_code(s.kind), &s.name, s.element_size, count, &s.bytes).unwrap();
        }
        w.finish().unwrap();
        let b = Bundle::open(&path).unwrap();
        let read: Vec<_> = b.sections().collect();
        prop_assert_eq!(read.len(), sections.len());
        for (r, s) in read.iter().zip(&sections) {
            prop_assert_eq!(r.entry.kind, s.kind);
            prop_assert_eq!(r.name(), s.name.as_str());
            prop_assert_eq!(r.element_size(), s.element_size);
            prop_assert_eq!(r.bytes(), &s.bytes[..]);
            prop_assert_eq!(r.entry.offset % 64, 0);
        }
        // Layout and checksums hold (verify wants metadata, which random bundles lack).
        let e = b.verify().unwrap_err();
        prop_assert!(e.to_string().contains("no metadata section"), "{}", e);
    }

    #[test]
    fn random_damage_never_panics(flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8), cut in any::<usize>()) {
        let dir = tempfile::tempdir().unwrap();
        let mut bytes = common::sample_bundle(&dir.path().join("s.plumb"));
        for (at, x) in flips {
            let i = at % bytes.len();
            bytes[i] ^= x | 1;
        }
        let _ = check_bytes(&bytes);
        let _ = check_bytes(&bytes[..cut % (bytes.len() + 1)]);
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let _ = check_bytes(&bytes);
        // Same with a valid magic, to get past the first check.
        let mut b = bytes.clone();
        if b.len() >= 8 { b[..8].copy_from_slice(b"PLUMBMAP"); }
        let _ = check_bytes(&b);
    }
}
