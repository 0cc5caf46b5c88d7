//! Store round trips, corruption and atomicity.

mod common;

use common::nifti;
use volstream_codec::{EncodeOptions, Reconstructor};
use volstream_store::{encode_to_store, Store, StoreError, MANIFEST_FILE, PACKETS_FILE};
use volstream_volume::{Box3, Dims, SourceError, Volume, VoxelSource, VoxelType};

fn synthetic(dims: Dims, voxel: VoxelType) -> Volume {
    let n = dims.voxel_count().unwrap();
    let bpv = voxel.bytes_per_voxel();
    let mut data = Vec::with_capacity(n * bpv);
    for i in 0..n {
        let (x, y, z) = (i % dims.x, (i / dims.x) % dims.y, i / (dims.x * dims.y));
        let v = ((x * x + 3 * y + z * 7) / 5 + (i * 2654435761) % 7) as u16;
        for c in 0..bpv {
            data.push((v >> (8 * (c % 2))) as u8 ^ (c as u8 * 3));
        }
    }
    Volume::new(dims, voxel, data)
        .unwrap()
        .with_spacing(Some([0.5, 0.75, 2.0]))
        .with_origin(Some([10.0, -5.0, 2.5]))
}

fn small_opts() -> EncodeOptions {
    EncodeOptions {
        levels: Some(3),
        brick: 8,
        zstd_level: 3,
        max_block_edge: 32,
        ..EncodeOptions::default()
    }
}

#[test]
fn encode_open_decode_verify() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("store");
    let vol = synthetic(Dims::new(45, 30, 19), VoxelType::I16);
    let seen = std::sync::atomic::AtomicU64::new(0);
    let m = encode_to_store(&vol, &dir, &small_opts(), &|done, total| {
        // The fit pass reads the source first: half of the work.
        assert_eq!(total, 2 * 45 * 30 * 19);
        assert!(done <= total);
        seen.fetch_max(done, std::sync::atomic::Ordering::Relaxed);
    })
    .unwrap();
    assert_eq!(seen.into_inner(), 2 * 45 * 30 * 19);
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, vec![MANIFEST_FILE, PACKETS_FILE]);
    let store = Store::open(&dir).unwrap();
    assert_eq!(store.manifest(), &m);
    assert_eq!(m.spacing, Some([0.5, 0.75, 2.0]));
    assert_eq!(m.origin, Some([10.0, -5.0, 2.5]));
    assert_eq!(m.original_bytes, 45 * 30 * 19 * 2);
    assert_eq!(m.histogram.counts.iter().sum::<u64>(), 45 * 30 * 19);
    assert_eq!(m.bytes_per_level.iter().sum::<u64>(), m.compressed_bytes);
    assert!(store.verify().unwrap().is_ok());
    assert_eq!(store.decode(0, None).unwrap().data(), vol.data());
    let roi = Box3::new([3, 4, 5], [40, 29, 11]);
    assert_eq!(store.decode(0, Some(roi)).unwrap(), vol.crop(&roi).unwrap());
    let l2 = store.decode(2, Some(roi)).unwrap();
    assert_eq!(l2.dims(), roi.at_level(2).dims());
    assert_eq!(l2.spacing(), Some([2.0, 3.0, 8.0]));
    // The plan reads only what the ROI needs, and agrees with a reconstructor
    // fed the same packets by hand.
    let plan = store.plan(Some(roi), 1, None).unwrap();
    assert!(plan.len() < m.packets.len());
    let mut rec = store.reconstructor();
    for &i in &plan {
        rec.push_packet(&store.read_packet(i).unwrap()).unwrap();
    }
    assert_eq!(
        rec.extract(&roi, 1).unwrap(),
        store.decode(1, Some(roi)).unwrap()
    );
    assert!(matches!(
        store.read_packet(m.packets.len()),
        Err(StoreError::PacketIndex { .. })
    ));
    assert!(matches!(store.decode(4, None), Err(StoreError::Plan(_))));
    // A manifest-built reconstructor agrees too.
    let r2 = Reconstructor::new(store.manifest()).unwrap();
    assert_eq!(r2.geometry(), store.geometry());
}

/// The encoder fits codec 2's prediction weights to the volume, writes
/// them into the manifest, and the store decodes with them (and not with
/// A u16 volume of smooth structure and a little noise, whose details
/// codec 2 codes.
fn waves(dims: Dims) -> Volume {
    let mut data = Vec::new();
    let mut r = 0x2545_f491_4f6c_dd1du64;
    let [nx, ny, _] = dims.to_array();
    for i in 0..dims.voxel_count().unwrap() {
        r ^= r << 13;
        r ^= r >> 7;
        r ^= r << 17;
        let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
        let wave = (x as f64 / 7.0).sin() * (y as f64 / 9.0).cos();
        let v = 1000.0 + 300.0 * wave + 20.0 * z as f64 + (r % 9) as f64;
        data.extend_from_slice(&(v as u16).to_le_bytes());
    }
    Volume::new(dims, VoxelType::U16, data).unwrap()
}

/// A small volume whose fit gains less than the extended weights cost in
/// the manifest still gets fitted weights, without them (parameter-1
/// packets), and its store is smaller than with the built-in weights.
#[test]
fn small_volumes_keep_fitted_weights_without_extended_terms() {
    let vol = waves(Dims::new(64, 48, 24));
    let size = |dir: &std::path::Path| {
        [MANIFEST_FILE, PACKETS_FILE]
            .iter()
            .map(|f| std::fs::metadata(dir.join(f)).unwrap().len())
            .sum::<u64>()
    };
    let (fitted, fixed) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let m = encode_to_store(&vol, fitted.path(), &EncodeOptions::default(), &|_, _| {}).unwrap();
    let fixed_opts = EncodeOptions {
        fit_model: false,
        ..EncodeOptions::default()
    };
    encode_to_store(&vol, fixed.path(), &fixed_opts, &|_, _| {}).unwrap();
    let model = m.codec_model.as_ref().expect("fitted weights");
    assert!(model.ext.is_none());
    assert!(size(fitted.path()) < size(fixed.path()));
    let store = Store::open(fitted.path()).unwrap();
    for i in 0..m.packets.len() {
        let h = volstream_codec::PacketHeader::parse(&store.read_packet(i).unwrap()).unwrap();
        assert!(h.codec.id() == 1 || h.param <= 1, "{h:?}");
    }
    assert_eq!(store.decode(0, None).unwrap().data(), vol.data());
}

/// the built-in ones); a malformed `codec_model` is refused.
#[test]
fn fitted_weights_travel_in_the_manifest() {
    let tmp = tempfile::tempdir().unwrap();
    let vol = waves(Dims::new(96, 80, 40));
    let m = encode_to_store(&vol, tmp.path(), &EncodeOptions::default(), &|_, _| {}).unwrap();
    let model = m.codec_model.as_ref().expect("a fitted model");
    assert_eq!(model.pred.len(), volstream_codec::ctx::MODEL_WEIGHTS);
    assert_eq!(model.mag.len(), volstream_codec::ctx::MODEL_MAG_WEIGHTS);
    assert!(!m.ctx_model().is_builtin());
    let store = Store::open(tmp.path()).unwrap();
    assert_eq!(store.decode(0, None).unwrap().data(), vol.data());
    assert!(store.verify().unwrap().is_ok());
    // The weights matter: a reconstructor without them does not give the
    // volume back.
    let mut builtin = Reconstructor::from_geometry(*store.geometry(), m.voxel);
    let mut failed = false;
    for i in 0..m.packets.len() {
        failed |= builtin.push_packet(&store.read_packet(i).unwrap()).is_err();
    }
    let back = builtin.extract(&vol.dims().full_box(), 0);
    assert!(failed || back.map_or(true, |v| v.data() != vol.data()));
    // Without the fit: no field, the built-in weights.
    let fixed = EncodeOptions {
        fit_model: false,
        ..EncodeOptions::default()
    };
    let tmp2 = tempfile::tempdir().unwrap();
    let m2 = encode_to_store(&vol, tmp2.path(), &fixed, &|_, _| {}).unwrap();
    assert!(m2.codec_model.is_none());
    assert_eq!(
        Store::open(tmp2.path())
            .unwrap()
            .decode(0, None)
            .unwrap()
            .data(),
        vol.data()
    );
    // Malformed fields are refused.
    let mut bad = m.clone();
    bad.codec_model.as_mut().unwrap().pred.pop();
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("codec_model"), "{err}");
    let mut bad = m.clone();
    bad.codec_model.as_mut().unwrap().mag[3] = volstream_codec::ctx::MAG_MAX + 1;
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("magnitude weight"), "{err}");
    // The fitted extended weights (parameter-2 packets): 280 numbers,
    // no intra-cell weight for a subband coded at or after the one it
    // predicts.
    use volstream_codec::ctx::{MODEL_EXT_WEIGHTS, NE, NW};
    let ext = model.ext.as_ref().expect("fitted extended weights");
    assert_eq!(ext.len(), MODEL_EXT_WEIGHTS);
    let mut bad = m.clone();
    bad.codec_model
        .as_mut()
        .unwrap()
        .ext
        .as_mut()
        .unwrap()
        .pop();
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("extended prediction weights"), "{err}");
    let mut bad = m.clone();
    // Subband 4 is coded first in a cell: nothing comes before it.
    bad.codec_model.as_mut().unwrap().ext.as_mut().unwrap()[3 * NE + NW] = 5;
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("not coded before"), "{err}");
    let mut bad = m2.clone();
    bad.codec = 1;
    bad.codec_name = "zstd-planes".into();
    bad.codec_model = m.codec_model.clone();
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("codec_model"), "{err}");
}

/// A store of another manifest version is refused as such, with what to
/// do, before any field of the other version is looked at.
#[test]
fn another_manifest_version_is_refused_clearly() {
    let tmp = tempfile::tempdir().unwrap();
    let vol = synthetic(Dims::new(20, 20, 20), VoxelType::U8);
    encode_to_store(&vol, tmp.path(), &small_opts(), &|_, _| {}).unwrap();
    let path = tmp.path().join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&path).unwrap();
    let open_with = |json: &str| {
        std::fs::write(&path, json).unwrap();
        Store::open(tmp.path()).unwrap_err().to_string()
    };
    // Version 1 listed every packet in full (`packets`).
    let v1 = text
        .replace("\"version\":2", "\"version\":1")
        .replace("\"packet_lengths\":[", "\"packets\":[");
    assert_ne!(v1, text);
    let err = open_with(&v1);
    assert!(
        err.contains("version 1 is not supported") && err.contains("encode the volume again"),
        "{err}"
    );
    let v3 = text.replace("\"version\":2", "\"version\":3");
    let err = open_with(&v3);
    assert!(err.contains("a newer volstream wrote it"), "{err}");
    // The right version with a field it does not have: named.
    let err = open_with(&text.replace("\"packet_lengths\":[", "\"packets\":["));
    assert!(err.contains("unknown field `packets`"), "{err}");
    // And the store is still as it was once the manifest is.
    std::fs::write(&path, &text).unwrap();
    Store::open(tmp.path()).unwrap();
}

#[test]
fn every_voxel_type_round_trips() {
    for voxel in [
        VoxelType::U8,
        VoxelType::U16,
        VoxelType::Rgba8,
        VoxelType::Rgbab64,
    ] {
        let tmp = tempfile::tempdir().unwrap();
        let vol = synthetic(Dims::new(17, 9, 12), voxel);
        encode_to_store(&vol, tmp.path(), &small_opts(), &|_, _| {}).unwrap();
        let store = Store::open(tmp.path()).unwrap();
        assert_eq!(store.decode(0, None).unwrap().data(), vol.data(), "{voxel}");
    }
}

#[test]
fn reencoding_replaces_a_store() {
    let tmp = tempfile::tempdir().unwrap();
    let a = synthetic(Dims::new(20, 20, 20), VoxelType::U8);
    let b = synthetic(Dims::new(11, 7, 5), VoxelType::U16);
    encode_to_store(&a, tmp.path(), &small_opts(), &|_, _| {}).unwrap();
    encode_to_store(&b, tmp.path(), &EncodeOptions::default(), &|_, _| {}).unwrap();
    let store = Store::open(tmp.path()).unwrap();
    assert_eq!(store.decode(0, None).unwrap().data(), b.data());
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 2);
}

/// A source that fails half way.
struct Failing(Volume);

impl VoxelSource for Failing {
    fn dims(&self) -> Dims {
        self.0.dims()
    }
    fn voxel(&self) -> VoxelType {
        self.0.voxel()
    }
    fn read_box(&self, roi: &Box3) -> Result<Volume, SourceError> {
        if roi.min[2] > 0 {
            return Err("disk on fire".into());
        }
        Ok(self.0.crop(roi)?)
    }
}

#[test]
fn a_failed_encode_leaves_no_partial_store() {
    let tmp = tempfile::tempdir().unwrap();
    let fresh = tmp.path().join("fresh");
    let src = Failing(synthetic(Dims::new(40, 40, 40), VoxelType::U8));
    let err = encode_to_store(&src, &fresh, &small_opts(), &|_, _| {}).unwrap_err();
    assert!(err.to_string().contains("disk on fire"), "{err}");
    assert!(!fresh.exists(), "the directory it created is gone");
    // Over an existing store: the old one survives intact.
    let old = synthetic(Dims::new(9, 9, 9), VoxelType::U8);
    encode_to_store(&old, tmp.path(), &small_opts(), &|_, _| {}).unwrap();
    assert!(encode_to_store(&src, tmp.path(), &small_opts(), &|_, _| {}).is_err());
    let names = std::fs::read_dir(tmp.path()).unwrap().count();
    assert_eq!(names, 2);
    assert_eq!(
        Store::open(tmp.path())
            .unwrap()
            .decode(0, None)
            .unwrap()
            .data(),
        old.data()
    );
}

#[test]
fn every_corrupted_byte_is_found() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    let vol = synthetic(Dims::new(24, 20, 10), VoxelType::U16);
    encode_to_store(&vol, &dir, &small_opts(), &|_, _| {}).unwrap();
    let mpath = dir.join(MANIFEST_FILE);
    let ppath = dir.join(PACKETS_FILE);
    let manifest = std::fs::read(&mpath).unwrap();
    let packets = std::fs::read(&ppath).unwrap();

    // Every byte of the manifest, two different flips each: open refuses.
    for i in 0..manifest.len() {
        for flip in [0x01u8, 0x20] {
            let mut m = manifest.clone();
            m[i] ^= flip;
            std::fs::write(&mpath, &m).unwrap();
            assert!(
                Store::open(&dir).is_err(),
                "manifest byte {i} flip {flip:#x} went unnoticed"
            );
        }
    }
    std::fs::write(&mpath, &manifest).unwrap();

    // Every byte of the packets (every 3rd byte, all bits in turn): verify
    // names the damaged packet, and a full decode is a crc error, never a panic.
    let store_len = packets.len();
    for i in (0..store_len).step_by(3) {
        let mut p = packets.clone();
        p[i] ^= 1 << (i % 8);
        std::fs::write(&ppath, &p).unwrap();
        let store = Store::open(&dir).unwrap();
        let report = store.verify().unwrap();
        let d = report
            .first_damaged()
            .unwrap_or_else(|| panic!("packet byte {i} went unnoticed"));
        let e = store.manifest().packets[d.index];
        assert!(e.offset <= i as u64 && (i as u64) < e.offset + u64::from(e.length));
        match store.decode(0, None) {
            Err(StoreError::Packet { index, .. }) => assert_eq!(index, d.index),
            other => panic!("byte {i}: decode gave {other:?}"),
        }
    }
    // Truncated or extended packet files are refused at open.
    std::fs::write(&ppath, &packets[..store_len - 1]).unwrap();
    assert!(matches!(Store::open(&dir), Err(StoreError::Length { .. })));
    let mut longer = packets.clone();
    longer.push(0);
    std::fs::write(&ppath, &longer).unwrap();
    assert!(matches!(Store::open(&dir), Err(StoreError::Length { .. })));
}

#[test]
fn real_volumes_round_trip_and_beat_raw() {
    let files = nifti::shared_volumes();
    if files.is_empty() {
        eprintln!("note: no real volumes found; skipping");
        return;
    }
    println!(
        "{:<55} {:>9} {:>9} {:>9}",
        "volume", "raw", "store", "zstd-19"
    );
    for f in files {
        let vol = match nifti::read_nifti(&f) {
            Ok(v) => v,
            Err(e) => {
                eprintln!("note: skipping {}: {e}", f.display());
                continue;
            }
        };
        let tmp = tempfile::tempdir().unwrap();
        let m = encode_to_store(&vol, tmp.path(), &EncodeOptions::default(), &|_, _| {}).unwrap();
        let store = Store::open(tmp.path()).unwrap();
        assert!(store.verify().unwrap().is_ok());
        let back = store.decode(0, None).unwrap();
        assert_eq!(back.data(), vol.data(), "{}", f.display());
        let d = vol.dims();
        let roi = Box3::new(
            [d.x / 5, d.y / 3, d.z / 4],
            [d.x - d.x / 7, d.y / 3 + d.y / 2, d.z - 1],
        );
        assert_eq!(
            store.decode(0, Some(roi)).unwrap(),
            vol.crop(&roi).unwrap().with_origin(None)
        );
        for t in 1..=m.levels {
            assert_eq!(
                store.decode(t, None).unwrap().dims(),
                d.full_box().at_level(t).dims()
            );
        }
        let z19 = zstd::bulk::compress(vol.data(), 19).unwrap().len() as u64;
        println!(
            "{:<55} {:>9} {:>9} {:>9}  store/zstd-19 = {:.3}",
            f.file_name().unwrap().to_string_lossy(),
            vol.data().len(),
            m.compressed_bytes,
            z19,
            m.compressed_bytes as f64 / z19 as f64
        );
        assert!(m.compressed_bytes < vol.data().len() as u64);
        // Issue 02: the store is smaller than zstd -19 of the raw voxels.
        assert!(
            m.compressed_bytes < z19,
            "{}: store {} is not smaller than zstd-19 {z19}",
            f.display(),
            m.compressed_bytes
        );
        assert_eq!(m.codec, 2, "codec 2 wins somewhere on a real volume");
    }
}

/// Decoding in slabs gives the same voxels as one decode, for every slab
/// thickness, level and ROI tried, and holds the packets of about a slab:
/// the reconstructor drops what no later slab needs.
#[test]
fn slabs_decode_like_the_whole_and_drop_what_they_no_longer_need() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("store");
    let vol = synthetic(Dims::new(37, 29, 70), VoxelType::U16);
    encode_to_store(&vol, &dir, &small_opts(), &|_, _| {}).unwrap();
    let store = Store::open(&dir).unwrap();
    let rois = [
        None,
        Some(Box3::new([3, 0, 5], [30, 21, 66])),
        Some(Box3::new([0, 4, 17], [37, 5, 18])),
    ];
    for roi in rois {
        for level in 0..=3 {
            let whole = store.decode(level, roi).unwrap();
            for planes in [1, 3, 8, 64] {
                let mut data = Vec::new();
                let mut slabs = 0;
                store
                    .decode_slabs(level, roi, planes, |slab: Volume| {
                        let d = slab.dims();
                        assert_eq!((d.x, d.y), (whole.dims().x, whole.dims().y));
                        assert!(d.z <= planes);
                        if slabs == 0 {
                            assert_eq!(slab.origin(), whole.origin());
                            assert_eq!(slab.spacing(), whole.spacing());
                        }
                        slabs += 1;
                        data.extend_from_slice(slab.data());
                        Ok::<(), StoreError>(())
                    })
                    .unwrap();
                assert_eq!(
                    data,
                    whole.data(),
                    "roi {roi:?} level {level} planes {planes}"
                );
                // Slabs end at multiples of `planes` (level-`level` z).
                let z = roi.unwrap_or(vol.dims().full_box()).at_level(level);
                assert_eq!(slabs, (z.max[2] - 1) / planes - z.min[2] / planes + 1);
            }
        }
    }
    // A sink's error stops the decode at once.
    let mut calls = 0;
    let err = store
        .decode_slabs(0, None, 4, |_| {
            calls += 1;
            Err(StoreError::PacketIndex { index: 7, count: 0 })
        })
        .unwrap_err();
    assert!(matches!(err, StoreError::PacketIndex { index: 7, .. }));
    assert_eq!(calls, 1);
    // A bad ROI is refused before any slab.
    let bad = Box3::new([0, 0, 0], [38, 29, 70]);
    assert!(store
        .decode_slabs(0, Some(bad), 4, |_| -> Result<(), StoreError> {
            panic!("no slab for a bad roi")
        })
        .is_err());
}

/// Stores written before codec 2 had parameter 2 (by volstream at
/// d2b6c45, of one 64×48×24 u16 volume: `param1` with fitted weights
/// without `ext`, `param1-builtin` with `--fixed-model`; their detail
/// packets parameter 1) still decode to the same voxels. The voxels are
/// too many to keep beside them; their FNV-1a hash is.
#[test]
fn stores_written_before_parameter_two_still_decode() {
    for (name, fitted) in [("param1", true), ("param1-builtin", false)] {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures")
            .join(name);
        decodes_to_the_fixture_volume(&dir, fitted);
    }
}

fn decodes_to_the_fixture_volume(dir: &std::path::Path, fitted: bool) {
    let store = Store::open(dir).unwrap();
    let m = store.manifest();
    assert_eq!(m.codec_model.is_some(), fitted, "{}", dir.display());
    assert!(m.codec_model.as_ref().is_none_or(|c| c.ext.is_none()));
    let mut params = Vec::new();
    for i in 0..m.packets.len() {
        let p = store.read_packet(i).unwrap();
        let h = volstream_codec::PacketHeader::parse(&p).unwrap();
        params.push((h.codec.id(), h.param));
    }
    assert!(params.contains(&(2, 1)), "{params:?}");
    assert!(store.verify().unwrap().is_ok());
    let v = store.decode(0, None).unwrap();
    assert_eq!(v.dims(), Dims::new(64, 48, 24));
    let fnv = v.data().iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    assert_eq!(fnv, 0x93a1_edb4_b954_dc96);
}

/// A store with a decoded cache takes the packets a decode needs from it
/// when it holds them (codec-2 packets decode on cached ancestors), gives
/// the same voxels as without one, keeps within the budget, and two stores
/// sharing a cache never see each other's packets.
#[test]
fn a_decoded_cache_serves_later_decodes_alike() {
    use std::sync::Arc;
    use volstream_store::DecodedCache;
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let opts = EncodeOptions {
        codec: volstream_codec::CodecPolicy::Context,
        ..small_opts()
    };
    encode_to_store(&waves(Dims::new(40, 33, 21)), &a, &opts, &|_, _| {}).unwrap();
    encode_to_store(
        &synthetic(Dims::new(40, 33, 21), VoxelType::U16),
        &b,
        &opts,
        &|_, _| {},
    )
    .unwrap();
    let cache = Arc::new(DecodedCache::new(64 << 20));
    let plain = Store::open(&a).unwrap();
    let cached = Store::open(&a).unwrap().with_decoded_cache(cache.clone());
    let other = Store::open(&b).unwrap().with_decoded_cache(cache.clone());
    let plane = Box3::new([0, 0, 9], [40, 33, 10]);
    let first = cached.decode(0, Some(plane)).unwrap();
    let s = cache.stats();
    let planned = cached.plan(Some(plane), 0, None).unwrap().len();
    assert_eq!((s.hits, s.misses, s.entries), (0, planned as u64, planned));
    // The same plane again, and a neighbouring one: every packet from the cache.
    assert_eq!(cached.decode(0, Some(plane)).unwrap(), first);
    assert_eq!(first, plain.decode(0, Some(plane)).unwrap());
    let next = Box3::new([0, 0, 10], [40, 33, 11]);
    assert_eq!(
        cached.decode(0, Some(next)).unwrap(),
        plain.decode(0, Some(next)).unwrap()
    );
    let s2 = cache.stats();
    assert!(s2.hits >= 2 * planned as u64 - 1, "{s2:?}");
    // The other store's packets are its own, whatever their indices.
    assert_eq!(
        other.decode(0, Some(plane)).unwrap(),
        Store::open(&b).unwrap().decode(0, Some(plane)).unwrap()
    );
    assert_eq!(cache.stats().hits, s2.hits);
    // The whole volume, in slabs and at once, through the cache.
    assert_eq!(
        cached.decode(0, None).unwrap(),
        plain.decode(0, None).unwrap()
    );
    let mut data = Vec::new();
    cached
        .decode_slabs(0, None, 4, |slab: Volume| {
            data.extend_from_slice(slab.data());
            Ok::<(), StoreError>(())
        })
        .unwrap();
    assert_eq!(data, plain.decode(0, None).unwrap().data());
    // Decodes of the same plane at once decode each packet once: the
    // later ones wait for the first (or find its packets in the cache).
    let fresh = Arc::new(DecodedCache::new(64 << 20));
    let shared = Store::open(&a).unwrap().with_decoded_cache(fresh.clone());
    std::thread::scope(|s| {
        let runs: Vec<_> = (0..4)
            .map(|_| s.spawn(|| shared.decode(0, Some(plane)).unwrap()))
            .collect();
        for r in runs {
            assert_eq!(r.join().unwrap(), first);
        }
    });
    let s = fresh.stats();
    assert_eq!(s.misses, planned as u64, "{s:?}");
    assert_eq!(s.hits + s.waits, 3 * planned as u64, "{s:?}");
    // A small budget holds what fits, no more.
    let small = Arc::new(DecodedCache::new(20_000));
    let tight = Store::open(&a).unwrap().with_decoded_cache(small.clone());
    for _ in 0..2 {
        assert_eq!(
            tight.decode(0, None).unwrap(),
            plain.decode(0, None).unwrap()
        );
        let s = small.stats();
        assert!(s.bytes <= 20_000 && s.entries > 0, "{s:?}");
    }
}

/// Voxels that are each `lo` or `hi` at random: details as large as a
/// range allows (`±R`, `±2R`, `±4R`), the worst case of the last inverse
/// cycle's 16-bit lanes.
fn two_valued(dims: Dims, voxel: VoxelType, lo: i32, hi: i32, seed: u64) -> Volume {
    let mut s = seed | 1;
    let mut data = Vec::new();
    for _ in 0..dims.voxel_count().unwrap() {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        let v = if s & 1 == 0 { lo } else { hi };
        match voxel {
            VoxelType::U8 | VoxelType::I8 => data.push(v as u8),
            _ => data.extend_from_slice(&(v as u16).to_le_bytes()),
        }
    }
    Volume::new(dims, voxel, data).unwrap()
}

#[test]
fn ranges_at_the_bound_of_16_bit_lanes_decode_exactly() {
    // (voxel, lo, hi): the 16-bit ones span 8191 (16-bit lanes) or 8192
    // (32-bit lanes), at both ends of the type.
    let cases = [
        (VoxelType::U8, 0, 255),
        (VoxelType::I8, -128, 127),
        (VoxelType::U16, 0, 8191),
        (VoxelType::U16, 24576, 32767),
        (VoxelType::U16, 0, 8192),
        (VoxelType::U16, 57344, 65535),
        (VoxelType::I16, -32768, -24577),
        (VoxelType::I16, -4096, 4095),
        (VoxelType::I16, 24575, 32767),
    ];
    for (i, &(voxel, lo, hi)) in cases.iter().enumerate() {
        let tmp = tempfile::tempdir().unwrap();
        let vol = two_valued(Dims::new(37, 21, 19), voxel, lo, hi, i as u64 + 7);
        encode_to_store(&vol, tmp.path(), &small_opts(), &|_, _| {}).unwrap();
        let store = Store::open(tmp.path()).unwrap();
        let what = format!("{voxel} in [{lo}, {hi}]");
        // (assert!, not assert_eq!: a mismatch would print 30 KB of voxels)
        assert!(
            store.decode(0, None).unwrap().data() == vol.data(),
            "{what}"
        );
        // Coarser levels and a box, against a reconstructor built from the
        // bare geometry (32-bit lanes for 16-bit voxels).
        let m = store.manifest();
        let mut wide =
            Reconstructor::from_geometry(*store.geometry(), m.voxel).with_model(m.ctx_model());
        for p in 0..m.packets.len() {
            wide.push_packet(&store.read_packet(p).unwrap()).unwrap();
        }
        let roi = Box3::new([3, 5, 2], [30, 20, 17]);
        for level in 0..=2 {
            assert!(
                store.decode(level, Some(roi)).unwrap().data()
                    == wide.extract(&roi, level).unwrap().data(),
                "{what}, level {level}"
            );
        }
    }
}

/// The fast tier (`CodecPolicy::Fast`): codec-3 packets where the detail is
/// dense, codec 1 elsewhere; every store decodes exactly, at every level
/// and in a box, widest details included.
#[test]
fn the_fast_tier_is_lossless_and_bit_packs_dense_detail() {
    let opts = EncodeOptions {
        codec: volstream_codec::CodecPolicy::Fast,
        ..small_opts()
    };
    let noisy = common::noise::noise_i16(Dims::new(37, 21, 19));
    let two = |voxel, lo, hi, seed| {
        (
            two_valued(Dims::new(37, 21, 19), voxel, lo, hi, seed),
            false,
        )
    };
    let vols = vec![
        (noisy, true),
        (waves(Dims::new(45, 38, 21)), false),
        two(VoxelType::U16, 0, 8192, 3),
        two(VoxelType::I16, -32768, 32767, 4),
        two(VoxelType::U8, 0, 255, 5),
        (synthetic(Dims::new(30, 20, 17), VoxelType::I32), false),
    ];
    for (vol, dense) in vols {
        let tmp = tempfile::tempdir().unwrap();
        let m = encode_to_store(&vol, tmp.path(), &opts, &|_, _| {}).unwrap();
        let what = format!("{} {:?}", vol.voxel(), vol.dims());
        let store = Store::open(tmp.path()).unwrap();
        let codecs: Vec<u8> = (0..m.packets.len())
            .map(|i| store.read_packet(i).unwrap()[6])
            .collect();
        assert!(
            codecs.iter().all(|&c| c == 1 || c == 3),
            "{what}: {codecs:?}"
        );
        if dense {
            assert!(codecs.contains(&3), "{what}: no codec-3 packet");
            assert_eq!(
                (m.codec, m.codec_name.as_str()),
                (3, "bitpack-g8"),
                "{what}"
            );
        }
        assert!(m.codec_model.is_none(), "{what}: no codec-2 weights");
        assert!(store.verify().unwrap().is_ok(), "{what}");
        assert!(
            store.decode(0, None).unwrap().data() == vol.data(),
            "{what}"
        );
        let roi = Box3::new([3, 5, 2], [28, 19, 16]);
        for level in 0..=2 {
            let whole = store.decode(level, None).unwrap();
            let part = store.decode(level, Some(roi)).unwrap();
            assert!(
                part.data() == whole.crop(&roi.at_level(level)).unwrap().data(),
                "{what}, level {level}"
            );
        }
    }
}

/// A decode asks `stop` before each level and each finest packet, and ends
/// with `Cancelled` at the first yes; a decoded cache is left usable.
#[test]
fn a_stopped_decode_is_cancelled_and_leaves_the_cache_usable() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Arc;
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("store");
    let vol = synthetic(Dims::new(45, 30, 19), VoxelType::I16);
    encode_to_store(&vol, &dir, &small_opts(), &|_, _| {}).unwrap();
    let plain = Store::open(&dir).unwrap();
    let cache = Arc::new(volstream_store::DecodedCache::new(64 << 20));
    let cached = Store::open(&dir).unwrap().with_decoded_cache(cache);
    let stopped_at = |store: &Store, at: usize| {
        let asked = AtomicUsize::new(0);
        let stop = || asked.fetch_add(1, Ordering::Relaxed) + 1 >= at;
        let cancelled = matches!(
            store.decode_until(0, None, &stop),
            Err(StoreError::Cancelled)
        );
        (cancelled, asked.into_inner())
    };
    let levels = plain.manifest().levels as usize;
    for (store, name) in [(&plain, "plain"), (&cached, "cached")] {
        // The cached store's first tries stop with its cache still empty.
        for at in [1, 2] {
            assert_eq!(stopped_at(store, at), (true, at), "{name}: stop at {at}");
        }
        let asked = AtomicUsize::new(0);
        let count = || {
            asked.fetch_add(1, Ordering::Relaxed);
            false
        };
        assert_eq!(store.decode_until(0, None, &count).unwrap(), vol, "{name}");
        let asks = asked.into_inner();
        // Plain: the level groups and the finest packets; cached: the
        // finest level goes through the cache, so only the groups.
        if name == "plain" {
            assert!(asks > levels + 1, "{name}: asked {asks} times");
        } else {
            assert_eq!(asks, levels + 1, "{name}");
        }
        assert_eq!(
            stopped_at(store, asks),
            (true, asks),
            "{name}: the last ask"
        );
        assert_eq!(store.decode(0, None).unwrap(), vol, "{name}: after");
    }
}
