//! Fuzz target: arbitrary bytes through the packet parser, the payload
//! decoders (native zstd and pure-Rust ruzstd) and a reconstructor.
//! Errors are expected; panics, hangs and huge allocations are bugs.

#![no_main]

use libfuzzer_sys::fuzz_target;
use volstream_codec::packet::{decode_payload, decode_payload_pure, PacketHeader};
use volstream_codec::{Geometry, Reconstructor};
use volstream_volume::{Box3, Dims, VoxelType};

fuzz_target!(|data: &[u8]| {
    check(data);
    // Most inputs fail the CRC; also try each with a correct CRC so that
    // the fuzzer reaches the payload decoders.
    if data.len() >= 48 {
        let mut fixed = data.to_vec();
        let body = fixed.len() - 4;
        let crc = crc32c::crc32c(&fixed[..body]);
        fixed[body..].copy_from_slice(&crc.to_le_bytes());
        check(&fixed);
    }
});

fn check(data: &[u8]) {
    let Ok(h) = PacketHeader::parse(data) else {
        return;
    };
    let a = decode_payload(&h, data);
    let b = decode_payload_pure(&h, data);
    // Both zstd decoders agree on what they accept.
    assert_eq!(a.is_ok(), b.is_ok(), "zstd and ruzstd disagree: {a:?} vs {b:?}");
    if let (Ok(a), Ok(b)) = (&a, &b) {
        assert_eq!(a, b);
    }
    // A reconstructor of a small volume takes or refuses it, then extracts.
    let g = Geometry::with_components(Dims::new(40, 24, 9), usize::from(h.components), Some(2), 8)
        .expect("valid geometry");
    let voxel = match h.components {
        4 => VoxelType::Rgba8,
        5 => VoxelType::Rgbab64,
        _ => VoxelType::U16,
    };
    let mut rec = Reconstructor::from_geometry(g, voxel);
    if rec.push_packet(data).is_ok() {
        let roi = Box3::new([0, 0, 0], [40, 24, 9]);
        if let Some(level) = rec.available_level(&roi) {
            let _ = rec.extract(&roi, level);
        }
    }
}
