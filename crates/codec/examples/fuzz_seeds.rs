//! Writes seed packets for `fuzz/fuzz_targets/packet_decode.rs`: every packet
//! of the fuzz target's reference volume (40×24×9 u16, 2 levels, B = 8) with
//! codec 1, with codec 2, and of the same volume with 12-bit noise added
//! with the fast tier (codec-3 packets).
//!
//! `cargo run -p volstream-codec --example fuzz_seeds -- fuzz/corpus/packet_decode`

use volstream_codec::{encode_in_memory, CodecPolicy, EncodeOptions};
use volstream_volume::{Dims, Volume, VoxelType};

fn main() {
    let out = std::path::PathBuf::from(std::env::args_os().nth(1).expect("usage: fuzz_seeds DIR"));
    std::fs::create_dir_all(&out).unwrap();
    let dims = Dims::new(40, 24, 9);
    let data: Vec<u8> = (0..dims.voxel_count().unwrap())
        .flat_map(|i| (((i * 37) % 1000 + (i % 40) * 20) as u16).to_le_bytes())
        .collect();
    let mut r = 0x9e37_79b9_7f4a_7c15u64;
    let noisy: Vec<u8> = data
        .chunks_exact(2)
        .flat_map(|v| {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            (u16::from_le_bytes([v[0], v[1]]) + (r % 4096) as u16).to_le_bytes()
        })
        .collect();
    let vol = Volume::new(dims, VoxelType::U16, data).unwrap();
    let noisy = Volume::new(dims, VoxelType::U16, noisy).unwrap();
    let mut n = 0;
    for (tag, codec) in [
        ("zstd", CodecPolicy::Zstd),
        ("ctx", CodecPolicy::Context),
        ("fast", CodecPolicy::Fast),
    ] {
        let opts = EncodeOptions {
            levels: Some(2),
            brick: 8,
            zstd_level: 1,
            codec,
            ..EncodeOptions::default()
        };
        // The fuzz target's reconstructor uses the built-in weights.
        let opts = EncodeOptions {
            fit_model: false,
            ..opts
        };
        let source = if codec == CodecPolicy::Fast {
            &noisy
        } else {
            &vol
        };
        let (_, packets) = encode_in_memory(source, &opts).unwrap();
        for p in packets {
            let k = p.key;
            let name = format!(
                "seed-{tag}-{:?}-l{}-{}-{}-{}",
                k.kind, k.level, k.brick[0], k.brick[1], k.brick[2]
            );
            std::fs::write(out.join(name), &p.bytes).unwrap();
            n += 1;
        }
    }
    println!("wrote {n} seeds to {}", out.display());
}
