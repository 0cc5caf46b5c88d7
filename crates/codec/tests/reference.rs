//! Property tests against a plain reference implementation of the low band.

mod common;

use common::{encode_all, pick_roi};
use proptest::prelude::*;
use std::sync::{Arc, Mutex};
use volstream_codec::{
    decode_packet, encode, plan_keys, CodecPolicy, Coeffs, EncodeOptions, Geometry, PacketHeader,
    PacketKey, PacketKind, ReconstructError, Reconstructor,
};
use volstream_volume::{Box3, Dims, SourceError, Volume, VoxelSource, VoxelType};

/// The level-`k` low band of one component by the definition, with naive
/// loops: halve along x, then y, then z, `k` times; a pair `(a, b)` gives
/// `floor((a + b) / 2)`, an odd last sample passes unchanged.
fn reference_low_band(mut v: Vec<i64>, mut n: [usize; 3], k: u32) -> (Vec<i64>, [usize; 3]) {
    for _ in 0..k {
        for axis in 0..3 {
            let mut m = n;
            m[axis] = n[axis].div_ceil(2);
            let mut out = vec![0i64; m[0] * m[1] * m[2]];
            for z in 0..m[2] {
                for y in 0..m[1] {
                    for x in 0..m[0] {
                        let p = [x, y, z];
                        let mut a = p;
                        a[axis] = 2 * p[axis];
                        let mut b = a;
                        b[axis] += 1;
                        let at = |q: [usize; 3]| v[(q[2] * n[1] + q[1]) * n[0] + q[0]];
                        let val = if b[axis] < n[axis] {
                            (at(a) + at(b)).div_euclid(2)
                        } else {
                            at(a)
                        };
                        out[(z * m[1] + y) * m[0] + x] = val;
                    }
                }
            }
            v = out;
            n = m;
        }
    }
    (v, n)
}

fn components(vol: &Volume) -> Vec<Vec<i64>> {
    let voxel = vol.voxel();
    let c = voxel.components();
    let cb = voxel.component_bytes();
    let n = vol.dims().voxel_count().unwrap();
    (0..c)
        .map(|k| {
            (0..n)
                .map(|i| {
                    let o = (i * c + k) * cb;
                    let d = vol.data();
                    match voxel {
                        VoxelType::U8 | VoxelType::Rgba8 => i64::from(d[o]),
                        VoxelType::I8 => i64::from(d[o] as i8),
                        VoxelType::I16 => i64::from(i16::from_le_bytes([d[o], d[o + 1]])),
                        VoxelType::U32 => {
                            i64::from(u32::from_le_bytes([d[o], d[o + 1], d[o + 2], d[o + 3]]))
                        }
                        VoxelType::I32 => {
                            i64::from(i32::from_le_bytes([d[o], d[o + 1], d[o + 2], d[o + 3]]))
                        }
                        _ => i64::from(u16::from_le_bytes([d[o], d[o + 1]])),
                    }
                })
                .collect()
        })
        .collect()
}

/// The expected volume: reference low band of every component, cropped.
fn expected(vol: &Volume, level: u32, roi: &Box3) -> Vec<Vec<i64>> {
    let r = roi.at_level(level);
    components(vol)
        .into_iter()
        .map(|c| {
            let (band, n) = reference_low_band(c, vol.dims().to_array(), level);
            let mut out = Vec::new();
            for z in r.min[2]..r.max[2] {
                for y in r.min[1]..r.max[1] {
                    for x in r.min[0]..r.max[0] {
                        out.push(band[(z * n[1] + y) * n[0] + x]);
                    }
                }
            }
            out
        })
        .collect()
}

fn make_volume(dims: Dims, voxel: VoxelType, seed: u64, smooth: bool) -> Volume {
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
            let base = if smooth {
                (x * 3 + y * 5 + z * 7 + c * 11) as u64 + (r % 5)
            } else {
                r
            };
            match voxel {
                VoxelType::U8 | VoxelType::Rgba8 => data.push(base as u8),
                VoxelType::I16 => data.extend_from_slice(&(base as i16).to_le_bytes()),
                VoxelType::U16 => data.extend_from_slice(&(base as u16).to_le_bytes()),
                VoxelType::I8 => data.push(base as i8 as u8),
                // 32-bit values span less than 2^31 (the range over which
                // the low bands are exact averages, docs/codec.md 2.1),
                // placed high in the type's range.
                VoxelType::U32 => data.extend_from_slice(
                    &(0xb000_0000u32.wrapping_add((base as u32) >> 2)).to_le_bytes(),
                ),
                VoxelType::I32 => data
                    .extend_from_slice(&(((base as u32) >> 2) as i32 - 0x3000_0000).to_le_bytes()),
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

fn as_i64(vol: &Volume) -> Vec<Vec<i64>> {
    components(vol)
}

fn voxel_strategy() -> impl Strategy<Value = VoxelType> {
    prop_oneof![
        4 => Just(VoxelType::U8),
        2 => Just(VoxelType::I16),
        2 => Just(VoxelType::U16),
        1 => Just(VoxelType::I8),
        1 => Just(VoxelType::U32),
        1 => Just(VoxelType::I32),
        1 => Just(VoxelType::Rgba8),
        1 => Just(VoxelType::Rgbab64),
    ]
}

/// One random ROI decode: parameters of [`check_roi_decode`].
#[derive(Clone, Copy, Debug)]
struct RoiCase {
    dims: Dims,
    voxel: VoxelType,
    smooth: bool,
    seed: u64,
    brick: u32,
    block_shift: u32,
    level_pick: u32,
    target_pick: u32,
    roi_pick: [usize; 6],
    shuffle: u64,
}

/// Encodes a generated volume, decodes a random ROI at a random level from
/// its planned packets pushed in a scrambled order, and compares it with
/// the reference low band; then the whole volume at level 0.
fn check_roi_decode(case: &RoiCase) -> Result<(), TestCaseError> {
    let RoiCase {
        dims,
        voxel,
        smooth,
        seed,
        brick,
        block_shift,
        level_pick,
        target_pick,
        roi_pick,
        shuffle,
    } = *case;
    let vol = make_volume(dims, voxel, seed, smooth);
    let max_levels = volstream_codec::geometry::max_useful_levels(dims);
    let levels = 1 + level_pick % max_levels;
    let opts = EncodeOptions {
        levels: Some(levels),
        brick,
        zstd_level: 1,
        max_block_edge: (brick as usize) << block_shift,
        ..EncodeOptions::default()
    };
    let (s, packets) = encode_all(&vol, &opts);
    let g = s.geometry;
    prop_assert_eq!(packets.len(), g.packet_count());
    let target = target_pick % (levels + 1);
    let roi = pick_roi(dims, roi_pick);

    // Only the planned packets, in a scrambled order.
    let keys = plan_keys(&g, &roi, target, None).unwrap();
    let mut order: Vec<usize> = keys.iter().map(|k| g.key_index(k).unwrap()).collect();
    let mut h = shuffle | 1;
    for i in (1..order.len()).rev() {
        h = h
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        order.swap(i, (h >> 33) as usize % (i + 1));
    }
    let mut rec = s.reconstructor();
    prop_assert_eq!(rec.available_level(&roi), None);
    for &i in &order {
        rec.push_packet(&packets[i].bytes).unwrap();
    }
    let avail = rec.available_level(&roi).unwrap();
    prop_assert!(avail <= target);
    let got = rec.extract(&roi, target).unwrap();
    prop_assert_eq!(got.dims(), roi.at_level(target).dims());
    prop_assert_eq!(as_i64(&got), expected(&vol, target, &roi));

    // The same box with the finest level fetched tile by tile: each of
    // those packets once, the same voxels.
    let finest = |k: &PacketKey| k.kind == PacketKind::Detail && k.level == target + 1;
    let mut held = s.reconstructor();
    for &i in &order {
        if !finest(&packets[i].key) {
            held.push_packet(&packets[i].bytes).unwrap();
        }
    }
    let fetched = Mutex::new(Vec::new());
    let fetch = |key: &PacketKey| -> Result<Arc<Coeffs>, ReconstructError> {
        fetched.lock().unwrap().push(*key);
        let bytes = &packets[g.key_index(key).unwrap()].bytes;
        let h = PacketHeader::parse(bytes)?;
        Ok(Arc::new(held.decode(&h, bytes)?.coeffs))
    };
    let streamed = held.extract_fetching(&roi, target, &fetch).unwrap();
    prop_assert_eq!(&streamed, &got);
    let mut fetched = fetched.into_inner().unwrap();
    fetched.sort();
    let mut wanted: Vec<PacketKey> = keys.iter().copied().filter(|k| finest(k)).collect();
    wanted.sort();
    prop_assert_eq!(fetched, wanted);

    // Everything: level 0 of the whole volume is the original.
    for p in &packets {
        rec.push_packet(&p.bytes).unwrap();
    }
    prop_assert_eq!(rec.available_level(&dims.full_box()), Some(0));
    let full = rec.extract(&dims.full_box(), 0).unwrap();
    prop_assert_eq!(full.data(), vol.data());
    prop_assert_eq!(rec.extract(&roi, 0).unwrap(), vol.crop(&roi).unwrap());
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 40, .. ProptestConfig::default() })]

    #[test]
    fn roi_decodes_equal_the_reference_low_band(
        nx in 1usize..70, ny in 1usize..70, nz in 1usize..70,
        voxel in voxel_strategy(),
        smooth in any::<bool>(),
        seed in any::<u64>(),
        brick in prop_oneof![Just(4u32), Just(8), Just(16), Just(32)],
        block_shift in 0u32..4,
        level_pick in any::<u32>(), target_pick in any::<u32>(),
        roi_pick in any::<[usize; 6]>(),
        shuffle in any::<u64>(),
    ) {
        let case = RoiCase { dims: Dims::new(nx, ny, nz), voxel, smooth, seed, brick, block_shift, level_pick, target_pick, roi_pick, shuffle };
        check_roi_decode(&case)?;
    }

    /// Volumes wider than an extraction tile along x (reconstruction
    /// tiles are longer along x than along y and z).
    #[test]
    fn wide_roi_decodes_equal_the_reference_low_band(
        nx in 250usize..700, ny in 1usize..10, nz in 1usize..10,
        voxel in voxel_strategy(),
        smooth in any::<bool>(),
        seed in any::<u64>(),
        brick in prop_oneof![Just(8u32), Just(32)],
        level_pick in any::<u32>(), target_pick in any::<u32>(),
        roi_pick in any::<[usize; 6]>(),
        shuffle in any::<u64>(),
    ) {
        let case = RoiCase { dims: Dims::new(nx, ny, nz), voxel, smooth, seed, brick, block_shift: 1, level_pick, target_pick, roi_pick, shuffle };
        check_roi_decode(&case)?;
    }

    #[test]
    fn context_plans_give_the_whole_volume_at_the_context_level(
        nx in 1usize..50, ny in 1usize..50, nz in 1usize..50,
        seed in any::<u64>(), pick in any::<[u32; 2]>(), roi_pick in any::<[usize; 6]>(),
    ) {
        let dims = Dims::new(nx, ny, nz);
        let vol = make_volume(dims, VoxelType::U8, seed, true);
        let levels = 1 + pick[0] % volstream_codec::geometry::max_useful_levels(dims);
        let opts = EncodeOptions { levels: Some(levels), brick: 4, zstd_level: 1, max_block_edge: 16, ..EncodeOptions::default() };
        let (s, packets) = encode_all(&vol, &opts);
        let g = s.geometry;
        let target = pick[1] % (levels + 1);
        let context = target + (pick[1] / 7) % (levels - target + 1);
        let d = dims.to_array();
        let mut roi = Box3::new([0; 3], [0; 3]);
        for a in 0..3 {
            roi.min[a] = roi_pick[a] % d[a];
            roi.max[a] = roi.min[a] + 1 + roi_pick[a + 3] % (d[a] - roi.min[a]);
        }
        let keys = plan_keys(&g, &roi, target, Some(context)).unwrap();
        let mut seen = std::collections::HashSet::new();
        prop_assert!(keys.iter().all(|k| seen.insert(*k)));
        let mut rec = s.reconstructor();
        for k in &keys {
            rec.push_packet(&packets[g.key_index(k).unwrap()].bytes).unwrap();
        }
        prop_assert!(rec.available_level(&dims.full_box()).unwrap() <= context);
        let whole = rec.extract(&dims.full_box(), context).unwrap();
        prop_assert_eq!(as_i64(&whole), expected(&vol, context, &dims.full_box()));
        prop_assert_eq!(as_i64(&rec.extract(&roi, target).unwrap()), expected(&vol, target, &roi));
    }

    #[test]
    fn block_size_does_not_change_the_packets(
        nx in 1usize..60, ny in 1usize..60, nz in 1usize..40, seed in any::<u64>(),
        voxel in voxel_strategy(), level_pick in any::<u32>(),
    ) {
        // Blocks aligned to B·2^k are independent: any leaf size gives the
        // same packets, byte for byte.
        let dims = Dims::new(nx, ny, nz);
        let vol = make_volume(dims, voxel, seed, true);
        let levels = 1 + level_pick % volstream_codec::geometry::max_useful_levels(dims);
        let mut all = Vec::new();
        for edge in [4usize, 8, 16, 1024] {
            let opts = EncodeOptions { levels: Some(levels), brick: 4, zstd_level: 1, max_block_edge: edge, ..EncodeOptions::default() };
            let (_, packets) = encode_all(&vol, &opts);
            all.push(packets);
        }
        for other in &all[1..] {
            prop_assert_eq!(other, &all[0]);
        }
        // A volume in memory is read in place (8-bit leaves) or through
        // copies of its boxes: the same packets and statistics.
        let opts = EncodeOptions { levels: Some(levels), brick: 4, zstd_level: 1, max_block_edge: 8, ..EncodeOptions::default() };
        let (direct, packets) = encode_all(&vol, &opts);
        let (copied, copied_packets) = volstream_codec::encode_in_memory(&Copying(&vol), &opts).unwrap();
        prop_assert_eq!(copied_packets, packets);
        prop_assert_eq!(copied.histogram, direct.histogram);
        prop_assert_eq!(copied.value_range, direct.value_range);
    }

    #[test]
    fn packet_parsing_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
        let _ = decode_packet(&bytes);
    }
}

/// A source that gives copies of boxes only, as a file reader does.
struct Copying<'a>(&'a Volume);

impl VoxelSource for Copying<'_> {
    fn dims(&self) -> Dims {
        self.0.dims()
    }
    fn voxel(&self) -> VoxelType {
        self.0.voxel()
    }
    fn read_box(&self, roi: &Box3) -> Result<Volume, SourceError> {
        self.0.read_box(roi)
    }
}

#[test]
fn missing_packets_are_named_and_levels_degrade() {
    let dims = Dims::new(40, 33, 20);
    let vol = make_volume(dims, VoxelType::U16, 7, true);
    let opts = EncodeOptions {
        levels: Some(2),
        brick: 8,
        zstd_level: 1,
        max_block_edge: 32,
        ..EncodeOptions::default()
    };
    let (s, packets) = encode_all(&vol, &opts);
    let mut rec = s.reconstructor();
    let full = dims.full_box();
    assert!(matches!(
        rec.extract(&full, 2),
        Err(volstream_codec::ReconstructError::Missing { .. })
    ));
    for p in packets
        .iter()
        .filter(|p| p.key.kind == PacketKind::Coarse || p.key.level == 2)
    {
        rec.push_packet(&p.bytes).unwrap();
    }
    assert_eq!(rec.available_level(&full), Some(1));
    let (t, v) = rec.extract_best(&full).unwrap();
    assert_eq!(t, 1);
    assert_eq!(v.dims(), Dims::new(20, 17, 10));
    let err = rec.extract(&full, 0).unwrap_err();
    assert!(
        err.to_string().contains("detail packet of level 1"),
        "{err}"
    );
    // Packets of another geometry are refused.
    let other = Geometry::with_components(Dims::new(8, 8, 8), 1, Some(1), 8).unwrap();
    let mut r2 = Reconstructor::from_geometry(other, VoxelType::U16);
    assert!(r2.push_packet(&packets[1].bytes).is_err());
}

#[test]
fn f32_is_refused() {
    let vol = Volume::zeros(Dims::new(4, 4, 4), VoxelType::F32).unwrap();
    let err = encode(&vol, &EncodeOptions::default(), &|_| Ok(()), &|_, _| {}).unwrap_err();
    assert!(err.to_string().contains("f32"), "{err}");
}

/// 32-bit volumes spanning their whole type range (random bits) still round
/// trip exactly at level 0 with every codec: the transform wraps, and its
/// lifting steps invert in wrapping arithmetic.
#[test]
fn full_range_32_bit_volumes_round_trip() {
    for voxel in [VoxelType::U32, VoxelType::I32] {
        for codec in [
            CodecPolicy::Zstd,
            CodecPolicy::Context,
            CodecPolicy::Smallest,
        ] {
            let dims = Dims::new(19, 11, 9);
            let mut s = 0x9e37_79b9_7f4a_7c15u64;
            let data: Vec<u8> = (0..dims.voxel_count().unwrap() * 4)
                .map(|_| {
                    s ^= s << 13;
                    s ^= s >> 7;
                    s ^= s << 17;
                    s as u8
                })
                .collect();
            let vol = Volume::new(dims, voxel, data).unwrap();
            let opts = EncodeOptions {
                brick: 4,
                zstd_level: 1,
                codec,
                ..EncodeOptions::default()
            };
            let (s, packets) = encode_all(&vol, &opts);
            let mut rec = s.reconstructor();
            for p in &packets {
                rec.push_packet(&p.bytes).unwrap();
            }
            let back = rec.extract(&dims.full_box(), 0).unwrap();
            assert_eq!(back.data(), vol.data(), "{voxel} {codec:?}");
        }
    }
}
