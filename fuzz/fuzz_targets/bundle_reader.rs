//! Feeds arbitrary bytes to the bundle reader: header, table and content checks must reject
//! garbage with an error, never panic or read out of bounds.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(bundle) = plumb_bundle::Bundle::from_bytes("fuzz", data) {
        let _ = bundle.verify();
        let _ = bundle.summary();
        for s in bundle.sections() {
            let _ = s.as_rows::<f32>();
            let _ = s.as_slice::<plumb_bundle::ViewRecord>();
        }
    }
});
