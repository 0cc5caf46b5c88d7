//! Fuzz target: arbitrary bytes as `manifest.json` through the parser (the
//! packet index rebuilt from `packet_lengths`, `codec_model` checked),
//! validation, a reconstructor and an ROI plan — what a store opening a
//! damaged folder, or the browser's decoder given a hostile manifest, does.
//! Errors are expected; panics, hangs and huge allocations are bugs.
//!
//! Seeds: `fuzz/seeds/manifest_parse` (manifests of small stores, from
//! `make wasm-test`'s fixtures).

#![no_main]

use libfuzzer_sys::fuzz_target;
use volstream_codec::{plan, Manifest, Reconstructor};
use volstream_volume::Box3;

fuzz_target!(|data: &[u8]| {
    // The reader's own path (version, fields, checksum) ...
    let _ = Manifest::from_json(data);
    // ... and, past the checksum that mutated inputs rarely keep, the
    // fields and everything built on them.
    let Ok(m) = serde_json::from_slice::<Manifest>(data) else {
        return;
    };
    if m.validate().is_err() {
        return;
    }
    let _ = m.ctx_model();
    let Ok(rec) = Reconstructor::new(&m) else {
        return;
    };
    let d = m.dims;
    let roi = Box3::new([0, 0, 0], [d.x.min(17), d.y.min(9), d.z.min(5)]);
    if let Ok(p) = plan(&m, &roi, 0, None) {
        assert!(p.iter().all(|&i| i < m.packets.len()));
    }
    assert_eq!(rec.geometry().packet_count(), m.packets.len());
});
