//! Criterion benchmarks of the codec, in MB/s of original voxel bytes,
//! with a memcpy of the same buffer as the ceiling.
//!
//! `cargo bench -p volstream-codec --bench codec` (real volumes from
//! `../shared/data` or `$VOLSTREAM_SHARED_DATA`, skipped when missing, and
//! a synthetic 128³ u16 cube). Everything runs on one thread except
//! `extract`, which uses rayon over tiles like the library does. The
//! `packet_*` rows are codec 1 (zstd planes), the `context_*` rows codec
//! 2 (`make bench` sets both beside the peers).

// criterion's macros generate undocumented functions.
#![allow(missing_docs)]

#[path = "../../store/tests/common/nifti.rs"]
mod nifti;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::hint::black_box;
use std::time::Duration;
use volstream_codec::transform::{forward_cycle, forward_cycle_from, half_dims, inverse_cycle};
use volstream_codec::{decode_packet, encode_in_memory, CodecPolicy, EncodeOptions, Reconstructor};
use volstream_volume::{Dims, Volume, VoxelType};

fn synthetic() -> Volume {
    let dims = Dims::new(128, 128, 128);
    let mut data = Vec::with_capacity(128 * 128 * 128 * 2);
    let mut s = 0x9e3779b97f4a7c15u64;
    for z in 0..128usize {
        for y in 0..128usize {
            for x in 0..128usize {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                let r = ((x as f64 - 64.0).powi(2)
                    + (y as f64 - 64.0).powi(2)
                    + (z as f64 - 64.0).powi(2))
                .sqrt();
                let v = if r < 50.0 {
                    1000.0 + 300.0 * (x as f64 / 9.0).sin()
                } else {
                    20.0
                };
                data.extend_from_slice(&((v as u64 + s % 24) as u16).to_le_bytes());
            }
        }
    }
    Volume::new(dims, VoxelType::U16, data).unwrap()
}

fn inputs() -> Vec<(String, Volume)> {
    let mut v: Vec<(String, Volume)> = nifti::shared_volumes()
        .into_iter()
        .filter_map(|p| {
            let name = p
                .file_name()?
                .to_string_lossy()
                .split('_')
                .take(3)
                .collect::<Vec<_>>()
                .join("_");
            nifti::read_nifti(&p).ok().map(|vol| (name, vol))
        })
        .collect();
    v.push(("synthetic_u16_128".into(), synthetic()));
    v
}

fn scalar_band(vol: &Volume) -> Vec<i32> {
    match vol.voxel() {
        VoxelType::U8 => vol.data().iter().map(|&b| i32::from(b)).collect(),
        VoxelType::I16 => vol
            .data()
            .chunks_exact(2)
            .map(|c| i32::from(i16::from_le_bytes([c[0], c[1]])))
            .collect(),
        _ => vol
            .data()
            .chunks_exact(2)
            .map(|c| i32::from(u16::from_le_bytes([c[0], c[1]])))
            .collect(),
    }
}

fn vol_of(n: [usize; 3]) -> usize {
    n[0] * n[1] * n[2]
}

/// Codec-1 packets (each decodes on its own, which the per-packet
/// benchmarks need), canonical order.
fn packets_of(vol: &Volume, zstd_level: i32) -> Vec<Vec<u8>> {
    let opts = EncodeOptions {
        zstd_level,
        codec: CodecPolicy::Zstd,
        ..EncodeOptions::default()
    };
    let (_, packets) = encode_in_memory(vol, &opts).unwrap();
    packets.into_iter().map(|p| p.bytes).collect()
}

fn benches(c: &mut Criterion) {
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    for (name, vol) in inputs() {
        let bytes = vol.data().len() as u64;
        let n = vol.dims().to_array();
        let levels = volstream_codec::default_levels(vol.dims());
        let mut g = c.benchmark_group(name.clone());
        g.throughput(Throughput::Bytes(bytes));
        g.sample_size(10);
        g.warm_up_time(Duration::from_millis(500));
        g.measurement_time(Duration::from_secs(2));

        g.bench_function("memcpy", |b| {
            let mut dst = vec![0u8; vol.data().len()];
            b.iter(|| dst.copy_from_slice(black_box(vol.data())))
        });
        let band = scalar_band(&vol);
        // All levels, into buffers allocated once (fresh pages of large
        // allocations would measure the kernel's page zeroing instead).
        let mut dims = vec![n];
        for _ in 0..levels {
            dims.push(half_dims(*dims.last().unwrap()));
        }
        let mut bufs: Vec<Vec<i32>> = (1..=levels as usize)
            .map(|k| vec![0; 8 * vol_of(dims[k])])
            .collect();
        // The first cycle reads the voxels at their own width, as the encoder does.
        let u16s: Vec<u16> = vol
            .data()
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect();
        let i16s: Vec<i16> = u16s.iter().map(|&v| v as i16).collect();
        let voxel = vol.voxel();
        let forward = |bufs: &mut Vec<Vec<i32>>| {
            match voxel {
                VoxelType::U8 => forward_cycle_from(black_box(vol.data()), n, &mut bufs[0]),
                VoxelType::I16 => forward_cycle_from(black_box(&i16s[..]), n, &mut bufs[0]),
                _ => forward_cycle_from(black_box(&u16s[..]), n, &mut bufs[0]),
            }
            for k in 1..levels as usize {
                let (done, rest) = bufs.split_at_mut(k);
                forward_cycle(&done[k - 1][..vol_of(dims[k])], dims[k], &mut rest[0]);
            }
        };
        g.bench_function("forward_transform", |b| b.iter(|| forward(&mut bufs)));
        forward(&mut bufs);
        let saved = bufs.clone();
        let mut outs: Vec<Vec<i32>> = (0..levels as usize)
            .map(|k| vec![0; vol_of(dims[k])])
            .collect();
        let inverse = |bufs: &mut Vec<Vec<i32>>, outs: &mut Vec<Vec<i32>>| {
            for k in (0..levels as usize).rev() {
                if k + 1 < levels as usize {
                    let h = vol_of(dims[k + 1]);
                    bufs[k][..h].copy_from_slice(&outs[k + 1]);
                }
                inverse_cycle(&mut bufs[k], dims[k], &mut outs[k]);
            }
        };
        inverse(&mut bufs, &mut outs);
        assert_eq!(outs[0], band, "inverse of forward");
        // Timing runs on the scratch left behind: same work, any values.
        g.bench_function("inverse_transform", |b| {
            b.iter(|| inverse(&mut bufs, &mut outs))
        });
        bufs.clone_from(&saved);
        g.bench_with_input(
            BenchmarkId::new("packet_encode_1thread", "zstd3"),
            &vol,
            |b, vol| b.iter(|| one.install(|| packets_of(vol, 3))),
        );
        let packets = packets_of(&vol, volstream_codec::DEFAULT_ZSTD_LEVEL);
        let compressed: usize = packets.iter().map(Vec::len).sum();
        println!(
            "{name}: {} packets, {compressed} bytes, ratio {:.3}",
            packets.len(),
            bytes as f64 / compressed as f64
        );
        g.bench_function("packet_decode", |b| {
            b.iter(|| {
                for p in &packets {
                    black_box(decode_packet(p).unwrap());
                }
            })
        });
        // Codec 2, the default where it is smaller: a detail packet decodes
        // after its ancestors, so whole stores in plan order, as
        // `Store::decode` on one core does.
        let context = EncodeOptions {
            codec: CodecPolicy::Context,
            ..EncodeOptions::default()
        };
        g.bench_function("context_encode_1thread", |b| {
            b.iter(|| one.install(|| encode_in_memory(black_box(&vol), &context).unwrap()))
        });
        let (summary, ctx_packets) = one.install(|| encode_in_memory(&vol, &context)).unwrap();
        let ctx_bytes: usize = ctx_packets.iter().map(|p| p.bytes.len()).sum();
        println!(
            "{name}: codec 2 {ctx_bytes} bytes, ratio {:.3}",
            bytes as f64 / ctx_bytes as f64
        );
        g.bench_function("context_decode_1thread", |b| {
            b.iter(|| {
                one.install(|| {
                    let mut rec = summary.reconstructor();
                    for p in &ctx_packets {
                        rec.push_packet(black_box(&p.bytes)).unwrap();
                    }
                    rec
                })
            })
        });
        let g0 = volstream_codec::Geometry::new(vol.dims(), vol.voxel(), None, 32).unwrap();
        let mut rec = Reconstructor::from_geometry(g0, vol.voxel());
        for p in &packets {
            rec.push_packet(p).unwrap();
        }
        let full = vol.dims().full_box();
        g.bench_function("extract_level0", |b| {
            b.iter(|| rec.extract(black_box(&full), 0).unwrap())
        });
        g.finish();
    }
}

criterion_group!(codec, benches);
criterion_main!(codec);
