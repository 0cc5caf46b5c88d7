//! Codec 2 (context modelling + rANS): bit-exact round trips on random and
//! real volumes, packets in any order, damaged packets.

#[path = "../../store/tests/common/nifti.rs"]
mod nifti;

mod common;

use common::{encode_all, pick_roi};
use proptest::prelude::*;
use volstream_codec::packet::PacketHeader;
use volstream_codec::{plan_keys, Codec, CodecPolicy, EncodeOptions, PacketKind, ReconstructError};
use volstream_volume::{Dims, Volume, VoxelType};

fn make_volume(dims: Dims, voxel: VoxelType, seed: u64, style: u8) -> Volume {
    let n = dims.voxel_count().unwrap();
    let mut s = seed | 1;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let mut data = Vec::with_capacity(n * voxel.bytes_per_voxel());
    for i in 0..n {
        let (x, y, z) = (i % dims.x, (i / dims.x) % dims.y, i / (dims.x * dims.y));
        for c in 0..voxel.components() {
            let r = rnd();
            let base: u64 = match style % 4 {
                // Smooth ramp with a little noise.
                0 => (x * 3 + y * 5 + z * 7 + c * 11) as u64 + r % 5,
                // Noise.
                1 => r,
                // Sparse bright spots on zero, clipped like a windowed CT.
                2 => {
                    if r % 17 == 0 {
                        60 + r % 190
                    } else {
                        0
                    }
                }
                // A sphere with an edge and noise inside.
                _ => {
                    let d = (x as i64 - 10).pow(2) + (y as i64 - 9).pow(2) + (z as i64 - 8).pow(2);
                    if d < 60 {
                        900 + r % 40
                    } else {
                        r % 3
                    }
                }
            };
            match voxel {
                VoxelType::U8 | VoxelType::Rgba8 => data.push(base as u8),
                VoxelType::I16 => data.extend_from_slice(&(base as i16).to_le_bytes()),
                VoxelType::U16 => data.extend_from_slice(&(base as u16).to_le_bytes()),
                _ => {
                    let bits = voxel.component_bits(c);
                    let v = (base as u16) & ((1u32 << bits) - 1) as u16;
                    data.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
    Volume::new(dims, voxel, data).unwrap()
}

fn voxel_strategy() -> impl Strategy<Value = VoxelType> {
    prop_oneof![
        4 => Just(VoxelType::U8),
        2 => Just(VoxelType::I16),
        2 => Just(VoxelType::U16),
        1 => Just(VoxelType::Rgba8),
        1 => Just(VoxelType::Rgbab64),
    ]
}

fn shuffled(n: usize, seed: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    let mut s = seed | 1;
    for i in (1..order.len()).rev() {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        order.swap(i, (s >> 33) as usize % (i + 1));
    }
    order
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, .. ProptestConfig::default() })]

    /// Codec 2 alone: every packet uses it (or is all zero), the whole volume
    /// decodes bit for bit from packets in any order, and an ROI at a level
    /// equals the codec-1 decode of the same volume.
    #[test]
    fn codec_two_round_trips_in_any_order(
        nx in 1usize..48, ny in 1usize..48, nz in 1usize..40,
        voxel in voxel_strategy(),
        style in any::<u8>(),
        seed in any::<u64>(),
        brick in prop_oneof![Just(4u32), Just(8), Just(16)],
        level_pick in any::<u32>(), target_pick in any::<u32>(),
        roi_pick in any::<[usize; 6]>(),
        shuffle in any::<u64>(),
        fit in any::<bool>(),
    ) {
        let dims = Dims::new(nx, ny, nz);
        let vol = make_volume(dims, voxel, seed, style);
        let max_levels = volstream_codec::geometry::max_useful_levels(dims);
        let levels = 1 + level_pick % max_levels.min(4);
        let opts = EncodeOptions {
            levels: Some(levels),
            brick,
            zstd_level: 1,
            max_block_edge: (brick as usize) << 1,
            codec: CodecPolicy::Context,
            fit_model: fit,
        };
        let (s, packets) = encode_all(&vol, &opts);
        let g = s.geometry;
        for p in &packets {
            let h = PacketHeader::parse(&p.bytes).unwrap();
            prop_assert!(h.codec == Codec::Context || h.param == 0, "{:?}", h);
        }
        // Everything, scrambled: the original voxels.
        let mut rec = s.reconstructor();
        for i in shuffled(packets.len(), shuffle) {
            rec.push_packet(&packets[i].bytes).unwrap();
        }
        prop_assert_eq!(rec.pending(), 0);
        prop_assert_eq!(rec.received(), packets.len());
        let full = dims.full_box();
        prop_assert_eq!(rec.available_level(&full), Some(0));
        let back = rec.extract(&full, 0).unwrap();
        prop_assert_eq!(back.data(), vol.data());

        // An ROI at a level from its planned packets only, scrambled, equals
        // the codec-1 decode.
        let target = target_pick % (levels + 1);
        let roi = pick_roi(dims, roi_pick);
        let keys = plan_keys(&g, &roi, target, None).unwrap();
        let idx: Vec<usize> = keys.iter().map(|k| g.key_index(k).unwrap()).collect();
        let mut rec = s.reconstructor();
        for j in shuffled(idx.len(), shuffle ^ 0x9e37) {
            rec.push_packet(&packets[idx[j]].bytes).unwrap();
        }
        prop_assert_eq!(rec.pending(), 0);
        let got = rec.extract(&roi, target).unwrap();
        let (s1, p1) = encode_all(&vol, &EncodeOptions { codec: CodecPolicy::Zstd, ..opts.clone() });
        let mut r1 = s1.reconstructor();
        for p in &p1 {
            r1.push_packet(&p.bytes).unwrap();
        }
        prop_assert_eq!(got, r1.extract(&roi, target).unwrap());
    }

    /// A damaged codec-2 packet (with its CRC made valid again) gives an
    /// error or some coefficients, never a panic.
    #[test]
    fn damaged_codec_two_packets_never_panic(
        seed in any::<u64>(),
        style in any::<u8>(),
        flips in proptest::collection::vec((any::<usize>(), 1u8..=255), 1..6),
        pick in any::<usize>(),
    ) {
        let dims = Dims::new(21, 18, 11);
        let vol = make_volume(dims, VoxelType::U16, seed, style);
        let opts = EncodeOptions {
            levels: Some(2),
            brick: 8,
            zstd_level: 1,
            max_block_edge: 16,
            codec: CodecPolicy::Context,
            fit_model: true,
        };
        let (s, packets) = encode_all(&vol, &opts);
        let i = pick % packets.len();
        let mut bytes = packets[i].bytes.clone();
        let body = bytes.len() - 4;
        for &(at, x) in &flips {
            // Payload bytes only: header damage is covered by the parser tests.
            if body > 44 {
                bytes[44 + at % (body - 44)] ^= x;
            }
        }
        let crc = crc32c::crc32c(&bytes[..body]);
        bytes[body..].copy_from_slice(&crc.to_le_bytes());
        let mut rec = s.reconstructor();
        for (j, p) in packets.iter().enumerate() {
            if j != i {
                rec.push_packet(&p.bytes).unwrap();
            }
        }
        match rec.push_packet(&bytes) {
            Ok(_) => {
                let _ = rec.extract(&dims.full_box(), 0);
            }
            Err(ReconstructError::Packet(_)) => {}
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
    }
}

/// The fitted weights, and so the packets, do not depend on the number of
/// threads.
#[test]
fn the_fit_is_deterministic() {
    let dims = Dims::new(70, 66, 41);
    let vol = make_volume(dims, VoxelType::U16, 11, 0);
    let opts = EncodeOptions {
        brick: 8,
        zstd_level: 1,
        ..EncodeOptions::default()
    };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| encode_all(&vol, &opts))
    };
    let (s1, p1) = run(1);
    let (s2, p2) = run(2);
    assert!(!s1.model.is_builtin(), "the volume is big enough to fit");
    assert_eq!(s1.model, s2.model);
    assert_eq!(p1, p2);
    let mut rec = s1.reconstructor();
    for p in &p1 {
        rec.push_packet(&p.bytes).unwrap();
    }
    assert_eq!(rec.extract(&dims.full_box(), 0).unwrap().data(), vol.data());
}

/// Where fitted weights would not save what they cost in the manifest
/// (noise: nothing predicts it), the store keeps the built-in ones.
#[test]
fn the_fit_is_kept_only_where_it_pays() {
    let dims = Dims::new(48, 40, 36);
    let noise = make_volume(dims, VoxelType::U8, 5, 1);
    let (s, _) = encode_all(&noise, &EncodeOptions::default());
    assert!(s.model.is_builtin());
    let fixed = EncodeOptions {
        fit_model: false,
        ..EncodeOptions::default()
    };
    let (s, _) = encode_all(&make_volume(dims, VoxelType::U16, 5, 0), &fixed);
    assert!(s.model.is_builtin());
}

#[test]
fn waiting_packets_decode_when_their_ancestors_arrive() {
    let dims = Dims::new(40, 33, 20);
    let vol = make_volume(dims, VoxelType::U8, 7, 3);
    let opts = EncodeOptions {
        levels: Some(3),
        brick: 4,
        zstd_level: 1,
        max_block_edge: 16,
        codec: CodecPolicy::Context,
        fit_model: true,
    };
    let (s, packets) = encode_all(&vol, &opts);
    let mut rec = s.reconstructor();
    // Finest first: codec-2 detail packets wait for the coarse ones.
    for p in packets.iter().rev() {
        let h = PacketHeader::parse(&p.bytes).unwrap();
        if p.key.kind == PacketKind::Coarse {
            assert!(rec.pending() > 0);
        }
        rec.push_packet(&p.bytes).unwrap();
        assert!(rec.has(&p.key));
        if h.needs_low_band() && p.key.kind == PacketKind::Detail {
            assert!(!rec.is_decoded(&p.key) || rec.first_missing_ancestor(&p.key).is_none());
        }
    }
    assert_eq!(rec.pending(), 0);
    assert_eq!(rec.extract(&dims.full_box(), 0).unwrap().data(), vol.data());
    // `decode` says what a packet waits for.
    let empty = s.reconstructor();
    let last = packets.last().unwrap();
    let h = PacketHeader::parse(&last.bytes).unwrap();
    if h.needs_low_band() {
        assert!(matches!(
            empty.decode(&h, &last.bytes),
            Err(ReconstructError::NotReady { .. })
        ));
    }
}

/// Packets decoded away from the reconstructor that holds their coarser
/// packets (as the browser's decode workers do: the low band goes out,
/// coefficients come back) give the same volume as packets pushed, and a
/// low band that does not fit is refused.
#[test]
fn packets_decoded_elsewhere_with_their_low_band_equal_pushed_ones() {
    for (voxel, style) in [
        (VoxelType::U8, 3),
        (VoxelType::I16, 0),
        (VoxelType::Rgba8, 1),
    ] {
        let dims = Dims::new(37, 30, 19);
        let vol = make_volume(dims, voxel, 11, style);
        let opts = EncodeOptions {
            levels: Some(3),
            brick: 4,
            zstd_level: 1,
            max_block_edge: 16,
            codec: CodecPolicy::Smallest,
            fit_model: true,
        };
        let (s, packets) = encode_all(&vol, &opts);
        let mut main = s.reconstructor();
        let helper = s.reconstructor();
        let mut detached = 0;
        // Coarse to fine, as a stream sends them.
        for p in &packets {
            let h = PacketHeader::parse(&p.bytes).unwrap();
            let low = main.low_band_of(&h).unwrap();
            detached += usize::from(low.is_some());
            let d = helper
                .decode_detached(&h, &p.bytes, low.as_deref())
                .unwrap();
            main.insert(d).unwrap();
        }
        assert!(detached > 0, "{voxel}: no codec-2 detail packet");
        assert_eq!(
            main.extract(&dims.full_box(), 0).unwrap().data(),
            vol.data(),
            "{voxel}"
        );

        // Refusals: no low band yet, a missing one, one of the wrong shape.
        let fresh = s.reconstructor();
        let p = packets
            .iter()
            .find(|p| PacketHeader::parse(&p.bytes).unwrap().needs_low_band())
            .unwrap();
        let h = PacketHeader::parse(&p.bytes).unwrap();
        assert!(matches!(
            fresh.low_band_of(&h),
            Err(ReconstructError::NotReady { .. })
        ));
        assert!(matches!(
            helper.decode_detached(&h, &p.bytes, None),
            Err(ReconstructError::Foreign { .. })
        ));
        let low = main.low_band_of(&h).unwrap().unwrap();
        let mut short = low.clone();
        short[0].pop();
        let err = helper
            .decode_detached(&h, &p.bytes, Some(&short))
            .unwrap_err();
        assert!(err.to_string().contains("low band"), "{err}");
        let coarse = packets
            .iter()
            .find(|p| p.key.kind == PacketKind::Coarse)
            .unwrap();
        let hc = PacketHeader::parse(&coarse.bytes).unwrap();
        assert!(matches!(
            helper.decode_detached(&hc, &coarse.bytes, Some(&low)),
            Err(ReconstructError::Foreign { .. })
        ));
    }
}

#[test]
fn real_volumes_round_trip_with_codec_two() {
    let files = nifti::shared_volumes();
    if files.is_empty() {
        eprintln!("note: no real volumes found; skipping");
        return;
    }
    for f in files {
        let vol = match nifti::read_nifti(&f) {
            Ok(v) => v,
            Err(e) => {
                eprintln!("note: skipping {}: {e}", f.display());
                continue;
            }
        };
        let opts = EncodeOptions {
            codec: CodecPolicy::Context,
            ..EncodeOptions::default()
        };
        let (s, packets) = encode_all(&vol, &opts);
        let bytes: usize = packets.iter().map(|p| p.bytes.len()).sum();
        let mut rec = s.reconstructor();
        for i in shuffled(packets.len(), 5) {
            rec.push_packet(&packets[i].bytes).unwrap();
        }
        let back = rec.extract(&vol.dims().full_box(), 0).unwrap();
        assert_eq!(back.data(), vol.data(), "{}", f.display());
        println!(
            "{:<55} {:>9} -> {:>9} codec-2 bytes (ratio {:.3})",
            f.file_name().unwrap().to_string_lossy(),
            vol.data().len(),
            bytes,
            vol.data().len() as f64 / bytes as f64
        );
        assert!(bytes * 2 < vol.data().len());
    }
}

/// `Smallest` keeps, per packet, the smaller of codec 2 and codec 1 at the
/// configured level: on a texture of one random block repeated (exact
/// repeats that zstd finds and a context model cannot), codec 1 wins and
/// every packet is at most the zstd-19 packet and the codec-2 packet; on a
/// smooth ramp codec 2 wins every non-empty packet.
#[test]
fn smallest_keeps_the_smaller_codec_per_packet() {
    let dims = Dims::new(40, 36, 34);
    let mut s = 0x2545_f491_4f6c_dd1du64;
    let block: Vec<u16> = (0..8 * 8 * 8)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as u16
        })
        .collect();
    let tiled: Vec<u8> = (0..dims.voxel_count().unwrap())
        .flat_map(|i| {
            let (x, y, z) = (i % dims.x, (i / dims.x) % dims.y, i / (dims.x * dims.y));
            block[((z % 8) * 8 + y % 8) * 8 + x % 8].to_le_bytes()
        })
        .collect();
    let texture = Volume::new(dims, VoxelType::U16, tiled).unwrap();
    let ramp = make_volume(dims, VoxelType::U16, 7, 0);
    let packets = |vol: &Volume, codec: CodecPolicy| {
        let opts = EncodeOptions {
            brick: 8,
            codec,
            fit_model: false,
            ..EncodeOptions::default()
        };
        encode_all(vol, &opts).1
    };
    for (vol, codec1_wins) in [(&texture, true), (&ramp, false)] {
        let smallest = packets(vol, CodecPolicy::Smallest);
        let zstd = packets(vol, CodecPolicy::Zstd);
        let context = packets(vol, CodecPolicy::Context);
        let mut codec1 = 0;
        for ((a, z), c) in smallest.iter().zip(&zstd).zip(&context) {
            assert_eq!((a.key, z.key), (c.key, c.key));
            assert!(
                a.bytes.len() <= z.bytes.len().min(c.bytes.len()),
                "{}",
                a.key
            );
            let h = PacketHeader::parse(&a.bytes).unwrap();
            if h.codec == Codec::ZstdPlanes && h.param != 0 {
                codec1 += 1;
            }
        }
        assert_eq!(codec1 > 0, codec1_wins, "codec-1 packets: {codec1}");
    }
}

/// Progress runs once from 0 to its total and never goes back, with the
/// fit pass (which reads the source a first time: the first half) and
/// without it.
#[test]
fn progress_moves_forward_through_the_fit_and_the_encode() {
    let vol = make_volume(Dims::new(70, 66, 40), VoxelType::U16, 3, 0);
    for fit_model in [true, false] {
        let opts = EncodeOptions {
            brick: 8,
            max_block_edge: 16,
            fit_model,
            ..EncodeOptions::default()
        };
        let seen = std::sync::Mutex::new(Vec::new());
        volstream_codec::encode(&vol, &opts, &|_| Ok(()), &|done, total| {
            seen.lock().unwrap().push((done, total))
        })
        .unwrap();
        let seen = seen.into_inner().unwrap();
        let total = seen[0].1;
        let voxels = vol.dims().voxel_count().unwrap() as u64;
        assert_eq!(total, if fit_model { 2 * voxels } else { voxels });
        assert!(seen.iter().all(|&(_, t)| t == total), "fit {fit_model}");
        // Reports come from several threads: sorted, they must climb to
        // the total, and the halves must not overlap.
        let mut done: Vec<u64> = seen.iter().map(|&(d, _)| d).collect();
        done.sort_unstable();
        done.dedup();
        assert_eq!(
            done.len(),
            seen.len(),
            "fit {fit_model}: a value reported twice"
        );
        assert_eq!(*done.last().unwrap(), total);
        if fit_model {
            assert!(done.contains(&voxels), "the fit pass ends at half");
        }
    }
}
