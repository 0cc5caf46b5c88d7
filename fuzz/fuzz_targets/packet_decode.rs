//! Fuzz target: arbitrary bytes through the packet parser, the payload
//! decoders (codec 1 with libzstd, as natively and in WASM; codec 3; codec 2
//! with a made-up low band and with the true one) and reconstructors.
//! Errors are expected; panics, hangs and huge allocations are bugs.
//!
//! Seeds: `fuzz/corpus/packet_decode` holds codec-1, codec-2 and codec-3
//! packets of the reference volume below (`cargo run -p volstream-codec --example
//! fuzz_seeds -- fuzz/corpus/packet_decode` writes them again).

#![no_main]

use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;
use volstream_codec::packet::{
    decode_payload, decode_payload_low, PacketHeader,
};
use volstream_codec::{
    encode_in_memory, CodecPolicy, CtxModel, DetailContext, EncodeOptions, Geometry, PacketError,
    PacketKind, Reconstructor,
};
use volstream_volume::{Box3, Dims, Volume, VoxelType};

/// The volume the reconstructors belong to: 40×24×9 u16, 2 levels, B = 8.
fn reference() -> &'static (Geometry, Reconstructor) {
    static R: OnceLock<(Geometry, Reconstructor)> = OnceLock::new();
    R.get_or_init(|| {
        let dims = Dims::new(40, 24, 9);
        let data: Vec<u8> = (0..dims.voxel_count().unwrap())
            .flat_map(|i| (((i * 37) % 1000 + (i % 40) * 20) as u16).to_le_bytes())
            .collect();
        let vol = Volume::new(dims, VoxelType::U16, data).unwrap();
        let opts = EncodeOptions {
            levels: Some(2),
            brick: 8,
            zstd_level: 1,
            codec: CodecPolicy::Context,
            ..EncodeOptions::default()
        };
        let (s, packets) = encode_in_memory(&vol, &opts).unwrap();
        // Everything but the level-1 bricks: a fuzzed level-1 codec-2
        // packet then decodes with its true low band and weights.
        let mut rec = s.reconstructor();
        for p in packets {
            if !(p.key.kind == PacketKind::Detail && p.key.level == 1) {
                rec.push_packet(&p.bytes).unwrap();
            }
        }
        (s.geometry, rec)
    })
}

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
    // A payload that decodes has the header's shape.
    if let Ok(a) = &a {
        assert_eq!(a.header, h);
        assert_eq!(a.coeffs.len(), h.count as usize);
    }
    if h.needs_low_band() {
        assert!(matches!(a, Err(PacketError::NeedsLowBand { .. })));
        // A made-up low band of the right shape: any outcome but a panic.
        let n = h.extent.iter().map(|&v| v as usize).product::<usize>();
        if n <= 1 << 16 {
            let low: Vec<Vec<i32>> = (0..h.components as usize)
                .map(|c| {
                    (0..n)
                        .map(|i| ((i * 7 + c * 13) % 300) as i32 - 100)
                        .collect()
                })
                .collect();
            let model = CtxModel::default();
            let ctx = DetailContext {
                low: &low,
                model: &model,
            };
            let _ = decode_payload_low(&h, data, Some(ctx));
        }
    }
    // The reference volume's reconstructor takes or refuses it, then extracts.
    let (g, base) = reference();
    let mut rec = base.clone();
    let roi = Box3::new([0, 0, 0], [40, 24, 9]);
    if usize::from(h.components) == g.components && rec.push_packet(data).is_ok() {
        if let Some(level) = rec.available_level(&roi) {
            let _ = rec.extract(&roi, level);
        }
    }
    // An empty one of another component count too (packets wait or decode).
    let g2 = Geometry::with_components(Dims::new(40, 24, 9), usize::from(h.components), Some(2), 8)
        .expect("valid geometry");
    let voxel = match h.components {
        4 => VoxelType::Rgba8,
        5 => VoxelType::Rgbab64,
        _ => VoxelType::U16,
    };
    let mut rec = Reconstructor::from_geometry(g2, voxel);
    if rec.push_packet(data).is_ok() {
        if let Some(level) = rec.available_level(&roi) {
            let _ = rec.extract(&roi, level);
        }
    }
}
