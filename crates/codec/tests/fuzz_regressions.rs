//! Inputs the `packet_decode` fuzz target found, kept so that they stay
//! handled: each parses or fails cleanly, and where a payload decodes it
//! has the shape its header states.
//!
//! `zstd-decoders-differ.bin`: a forged codec-1 packet (its CRC fixed up)
//! whose zstd frame libzstd 1.6 and ruzstd 0.8/0.9 (the pure-Rust decoder
//! the WASM build used until libzstd was built for it) both accepted and
//! decoded differently from byte 407 on; with one decoder everywhere the
//! browser now decodes it as the server does.

use std::path::Path;
use volstream_codec::packet::{decode_payload, PacketHeader};

#[test]
fn packet_decode_regressions_fail_or_have_their_shape() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions/packet_decode");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let data = std::fs::read(&path).unwrap();
        seen += 1;
        let Ok(h) = PacketHeader::parse(&data) else {
            continue;
        };
        if let Ok(a) = decode_payload(&h, &data) {
            assert_eq!(a.header, h, "{}", path.display());
            assert_eq!(a.coeffs.len(), h.count as usize, "{}", path.display());
        }
    }
    assert!(seen > 0, "no regression inputs in {}", dir.display());
}
