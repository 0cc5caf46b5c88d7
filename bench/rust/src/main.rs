//! In-process timings of the volstream codec for `bench/run.py`.
//!
//! Every subcommand reads a raw volume (x fastest, little-endian), runs the
//! real library code (`volstream_store::encode_to_store`, `Store::decode`,
//! the codec's transform and `Reconstructor`), checks the round trip bit
//! for bit and prints one JSON object on stdout. Timings are wall-clock
//! seconds per run; the caller takes medians. `codec` reports per run the
//! median of five decodes that follow two untimed ones in the same process
//! (warm, as the peers' decoders in the long-lived benchmark process are),
//! and all five in `decode_s_each`.
//!
//! ```text
//! volstream-bench codec       RAW X,Y,Z TYPE WORKDIR RUNS THREADS
//! volstream-bench transform   RAW X,Y,Z TYPE RUNS COARSE_OUT
//! volstream-bench progressive RAW X,Y,Z TYPE STORE RUNS ROI...
//! ```
//!
//! THREADS 0 means rayon's default (all cores). `progressive` decodes on
//! one thread, as the peers' decoders in the same table do.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::{json, Value};
use volstream_codec::transform::{forward_cycle, forward_cycle_from, half_dims, inverse_cycle};
use volstream_store::{encode_to_store, EncodeOptions, Store};
use volstream_volume::{Box3, Dims, Volume, VoxelType};

type Res<T> = Result<T, Box<dyn std::error::Error + Send + Sync>>;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = match args.first().map(String::as_str) {
        Some("codec") => codec(&args[1..]),
        Some("transform") => transform(&args[1..]),
        Some("progressive") => progressive(&args[1..]),
        _ => Err("usage: volstream-bench codec|transform|progressive ...".into()),
    };
    match out {
        Ok(v) => println!("{v}"),
        Err(e) => {
            eprintln!("volstream-bench: {e}");
            std::process::exit(1);
        }
    }
}

fn read_volume(raw: &str, dims: &str, voxel: &str) -> Res<Volume> {
    let d: Vec<usize> = dims.split(',').map(str::parse).collect::<Result<_, _>>()?;
    let [x, y, z] = d[..] else {
        return Err(format!("bad dims {dims}").into());
    };
    let voxel: VoxelType = voxel.parse().map_err(|e| format!("{e}"))?;
    let data = std::fs::read(raw)?;
    Ok(Volume::new(Dims::new(x, y, z), voxel, data)?)
}

fn pool(threads: usize) -> Res<rayon::ThreadPool> {
    Ok(rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?)
}

fn secs(t: Instant) -> f64 {
    t.elapsed().as_secs_f64()
}

/// Codec ids found in the packet headers (byte 6), with their counts.
fn packet_codecs(store: &Store) -> Res<Value> {
    let mut counts = std::collections::BTreeMap::<u8, u64>::new();
    for i in 0..store.manifest().packets.len() {
        let p = store.read_packet(i)?;
        *counts.entry(p[6]).or_default() += 1;
    }
    Ok(json!(counts
        .into_iter()
        .map(|(k, v)| (k.to_string(), Value::from(v)))
        .collect::<serde_json::Map<_, _>>()))
}

fn codec(a: &[String]) -> Res<Value> {
    let (raw, dims, voxel, work, runs, threads, policy, zstd_level) = match a {
        [r, d, v, w, n, t] => (r, d, v, w, n, t, "smallest", None),
        [r, d, v, w, n, t, p] => (r, d, v, w, n, t, p.as_str(), None),
        [r, d, v, w, n, t, p, l] => (r, d, v, w, n, t, p.as_str(), Some(l.parse::<i32>()?)),
        _ => return Err(
            "codec RAW X,Y,Z TYPE WORKDIR RUNS THREADS [smallest|context|zstd|fast [ZSTD_LEVEL]]"
                .into(),
        ),
    };
    let vol = read_volume(raw, dims, voxel)?;
    let runs: usize = runs.parse()?;
    let threads: usize = threads.parse()?;
    let pool = pool(threads)?;
    let dir = PathBuf::from(work).join("store");
    let codec = match policy {
        "smallest" => volstream_codec::CodecPolicy::Smallest,
        "context" => volstream_codec::CodecPolicy::Context,
        "zstd" => volstream_codec::CodecPolicy::Zstd,
        "fast" => volstream_codec::CodecPolicy::Fast,
        other => return Err(format!("unknown codec policy {other}").into()),
    };
    let opts = EncodeOptions {
        codec,
        zstd_level: zstd_level.unwrap_or(volstream_codec::DEFAULT_ZSTD_LEVEL),
        ..EncodeOptions::default()
    };
    let (mut enc, mut dec, mut decode_all) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..runs {
        if dir.exists() {
            std::fs::remove_dir_all(&dir)?;
        }
        let t = Instant::now();
        pool.install(|| encode_to_store(&vol, &dir, &opts, &|_, _| {}))?;
        enc.push(secs(t));
        // Two untimed decodes first: the peers' decoders run in the
        // long-lived benchmark process, with their allocator's memory and
        // the caches warm, and so is this one when it is timed. Two,
        // because of glibc's dynamic mmap threshold: the first decode's
        // multi-MiB output is mapped and given back on free, the second
        // grows the heap. Even the third still faults pages in now and
        // then (glibc trims the heap it gave back), so the run's number is
        // the median of five timed decodes. (A fresh process first-touches
        // every page it allocates, which on these virtual machines costs
        // about as much as the decode itself; the `volstream CLI
        // (process)` row times that case.)
        for _ in 0..2 {
            drop(pool.install(|| Store::open(&dir).and_then(|s| s.decode(0, None)))?);
        }
        let mut timed = Vec::new();
        for _ in 0..5 {
            let t = Instant::now();
            let out = pool.install(|| Store::open(&dir).and_then(|s| s.decode(0, None)))?;
            timed.push(secs(t));
            if out.data() != vol.data() || out.dims() != vol.dims() || out.voxel() != vol.voxel() {
                return Err("the decoded volume differs from the input".into());
            }
        }
        decode_all.push(timed.clone());
        timed.sort_by(f64::total_cmp);
        dec.push(timed[timed.len() / 2]);
    }
    let store = Store::open(&dir)?;
    let m = store.manifest();
    let manifest_bytes = std::fs::metadata(dir.join("manifest.json"))?.len();
    Ok(json!({
        "threads": pool.current_num_threads(),
        "encode_s": enc,
        "decode_s": dec,
        "decode_s_each": decode_all,
        "exact": true,
        "original_bytes": m.original_bytes,
        "compressed_bytes": m.compressed_bytes,
        "manifest_bytes": manifest_bytes,
        "codec": m.codec,
        "codec_name": m.codec_name,
        "packet_codecs": packet_codecs(&store)?,
        "levels": m.levels,
        "brick": m.brick,
        "packets": m.packets.len(),
        "bytes_per_level": m.bytes_per_level,
        "store": dir,
    }))
}

/// Samples of one component as i32, as the encoder's first cycle reads them.
enum Samples {
    U8(Vec<u8>),
    I16(Vec<i16>),
    U16(Vec<u16>),
}

fn samples(vol: &Volume) -> Res<Samples> {
    let d = vol.data();
    Ok(match vol.voxel() {
        VoxelType::U8 => Samples::U8(d.to_vec()),
        VoxelType::I16 => Samples::I16(
            d.chunks_exact(2)
                .map(|c| i16::from_le_bytes([c[0], c[1]]))
                .collect(),
        ),
        VoxelType::U16 => Samples::U16(
            d.chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect(),
        ),
        v => return Err(format!("transform bench: scalar voxels only, got {v}").into()),
    })
}

fn vol_of(n: [usize; 3]) -> usize {
    n[0] * n[1] * n[2]
}

/// The forward transform through all default levels on one thread, into
/// buffers allocated once (as the criterion bench of crates/codec does).
fn transform(a: &[String]) -> Res<Value> {
    let [raw, dims, voxel, runs, coarse_out] = a else {
        return Err("transform RAW X,Y,Z TYPE RUNS COARSE_OUT".into());
    };
    let vol = read_volume(raw, dims, voxel)?;
    let runs: usize = runs.parse()?;
    let n = vol.dims().to_array();
    let levels = volstream_codec::default_levels(vol.dims()) as usize;
    let mut ext = vec![n];
    for _ in 0..levels {
        ext.push(half_dims(*ext.last().expect("one")));
    }
    let mut bufs: Vec<Vec<i32>> = (1..=levels).map(|k| vec![0; 8 * vol_of(ext[k])]).collect();
    let s = samples(&vol)?;
    let forward = |bufs: &mut Vec<Vec<i32>>| {
        match &s {
            Samples::U8(v) => forward_cycle_from(std::hint::black_box(&v[..]), n, &mut bufs[0]),
            Samples::I16(v) => forward_cycle_from(std::hint::black_box(&v[..]), n, &mut bufs[0]),
            Samples::U16(v) => forward_cycle_from(std::hint::black_box(&v[..]), n, &mut bufs[0]),
        }
        for k in 1..levels {
            let (done, rest) = bufs.split_at_mut(k);
            forward_cycle(&done[k - 1][..vol_of(ext[k])], ext[k], &mut rest[0]);
        }
    };
    forward(&mut bufs); // warm-up: first touch of the buffers
    let mut fwd = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        forward(&mut bufs);
        fwd.push(secs(t));
    }
    // The coarse band, for the caller's check of its own S-transform.
    let coarse = &bufs[levels - 1][..vol_of(ext[levels])];
    let bytes: Vec<u8> = coarse.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(coarse_out, bytes)?;
    // Inverse, and the lossless check.
    let saved = bufs.clone();
    let mut outs: Vec<Vec<i32>> = (0..levels).map(|k| vec![0; vol_of(ext[k])]).collect();
    let inverse = |bufs: &mut Vec<Vec<i32>>, outs: &mut Vec<Vec<i32>>| {
        for k in (0..levels).rev() {
            if k + 1 < levels {
                let h = vol_of(ext[k + 1]);
                bufs[k][..h].copy_from_slice(&outs[k + 1]);
            }
            inverse_cycle(&mut bufs[k], ext[k], &mut outs[k]);
        }
    };
    inverse(&mut bufs, &mut outs);
    let exact = match &s {
        Samples::U8(v) => v.iter().zip(&outs[0]).all(|(&a, &b)| i32::from(a) == b),
        Samples::I16(v) => v.iter().zip(&outs[0]).all(|(&a, &b)| i32::from(a) == b),
        Samples::U16(v) => v.iter().zip(&outs[0]).all(|(&a, &b)| i32::from(a) == b),
    };
    if !exact {
        return Err("inverse(forward(x)) != x".into());
    }
    let mut inv = Vec::new();
    for _ in 0..runs {
        bufs.clone_from(&saved);
        let t = Instant::now();
        inverse(&mut bufs, &mut outs);
        inv.push(secs(t));
    }
    Ok(json!({
        "levels": levels,
        "voxels": vol_of(n),
        "coarse_dims": ext[levels],
        "forward_s": fwd,
        "inverse_s": inv,
        "exact": true,
        "threads": 1,
    }))
}

fn parse_box(s: &str) -> Res<Box3> {
    s.parse::<Box3>()
        .map_err(|e| format!("roi {s}: {e}").into())
}

/// One stage of a progressive session: the packets of `plan(roi, level)`,
/// their bytes, and the time to decode them and extract the image, on one
/// thread, from bytes already in memory.
fn stage(
    store: &Store,
    pool: &rayon::ThreadPool,
    roi: Box3,
    level: u32,
    runs: usize,
    check: Option<&Volume>,
) -> Res<Value> {
    let plan = store.plan(Some(roi), level, None)?;
    let packets: Vec<Vec<u8>> = plan
        .iter()
        .map(|&i| store.read_packet(i))
        .collect::<Result<_, _>>()?;
    let bytes: u64 = packets.iter().map(|p| p.len() as u64).sum();
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..runs {
        let t = Instant::now();
        let img = pool.install(|| -> Res<Volume> {
            let mut rec = store.reconstructor();
            for p in &packets {
                rec.push_packet(p)?;
            }
            Ok(rec.extract(&roi, level)?)
        })?;
        times.push(secs(t));
        last = Some(img);
    }
    let img = last.ok_or("no run")?;
    if let Some(orig) = check {
        let want = orig.crop(&roi)?;
        if img.data() != want.data() {
            return Err(format!("lossless ROI {roi} differs from the input").into());
        }
    }
    Ok(json!({
        "level": level,
        "roi": [roi.min, roi.max],
        "packets": plan.len(),
        "packet_bytes": bytes,
        "image_dims": img.dims().to_array(),
        "decode_s": times,
        "exact": check.is_some(),
    }))
}

fn progressive(a: &[String]) -> Res<Value> {
    if a.len() < 6 {
        return Err("progressive RAW X,Y,Z TYPE STORE RUNS ROI...".into());
    }
    let vol = read_volume(&a[0], &a[1], &a[2])?;
    let store = Store::open(Path::new(&a[3]))?;
    let runs: usize = a[4].parse()?;
    let pool = pool(1)?;
    let full = vol.dims().full_box();
    let levels = store.manifest().levels;
    let first = stage(&store, &pool, full, levels, runs, None)?;
    let mut rois = Vec::new();
    for r in &a[5..] {
        let roi = parse_box(r)?;
        rois.push(json!({
            "roi": [roi.min, roi.max],
            "half": stage(&store, &pool, roi, 1.min(levels), runs, None)?,
            "lossless": stage(&store, &pool, roi, 0, runs, Some(&vol))?,
        }));
    }
    Ok(json!({
        "levels": levels,
        "codec": store.manifest().codec,
        "codec_name": store.manifest().codec_name,
        "manifest_bytes": std::fs::metadata(Path::new(&a[3]).join("manifest.json"))?.len(),
        "first": first,
        "rois": rois,
    }))
}
