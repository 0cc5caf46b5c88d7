//! Inputs the `packet_decode` fuzz target found, kept so that they stay
//! handled: each parses or fails cleanly, and where both zstd decoders
//! (native libzstd and the pure-Rust ruzstd of the WASM build) accept a
//! codec-1 payload they give the shape its header states.
//!
//! `zstd-decoders-differ.bin`: a forged codec-1 packet (its CRC fixed up)
//! whose zstd frame libzstd 1.6 and ruzstd 0.8/0.9 both accept and decode
//! differently from byte 407 on. No encoder writes such a frame, and
//! neither decoder reads out of bounds; it is why the fuzz target compares
//! shapes rather than bytes.

use std::path::Path;
use volstream_codec::packet::{decode_payload, decode_payload_pure, PacketHeader};

#[test]
fn packet_decode_regressions_fail_or_agree_in_shape() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions/packet_decode");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let data = std::fs::read(&path).unwrap();
        seen += 1;
        let Ok(h) = PacketHeader::parse(&data) else {
            continue;
        };
        let (a, b) = (decode_payload(&h, &data), decode_payload_pure(&h, &data));
        if let (Ok(a), Ok(b)) = (&a, &b) {
            assert_eq!(a.header, b.header, "{}", path.display());
            assert_eq!(a.coeffs.len(), b.coeffs.len(), "{}", path.display());
            assert_eq!(a.coeffs.len(), h.count as usize, "{}", path.display());
        }
    }
    assert!(seen > 0, "no regression inputs in {}", dir.display());
}
