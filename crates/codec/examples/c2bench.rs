//! Codec-2 timing: encode a volume into memory, then decode every packet
//! on one thread (in plan order) and reconstruct.
//!
//! `cargo run -p volstream-codec --release --example c2bench [-- FILE.nii.gz ...]`
#[path = "../../store/tests/common/nifti.rs"]
mod nifti;

use std::time::Instant;
use volstream_codec::{encode_in_memory, CodecPolicy, EncodeOptions};

fn main() {
    let args: Vec<std::path::PathBuf> = std::env::args_os().skip(1).map(Into::into).collect();
    let files = if args.is_empty() {
        nifti::shared_volumes()
    } else {
        args
    };
    let policy = match std::env::var("VOLSTREAM_CODEC").as_deref() {
        Ok("zstd") => CodecPolicy::Zstd,
        Ok("smallest") => CodecPolicy::Smallest,
        _ => CodecPolicy::Context,
    };
    let reps: usize = std::env::var("REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    for f in files {
        let vol = nifti::read_nifti(&f).unwrap();
        let opts = EncodeOptions {
            codec: policy,
            // FIT=0: the built-in prediction weights (no fit pass).
            fit_model: std::env::var("FIT").as_deref() != Ok("0"),
            // ZSTD_LEVEL=N: codec 1's zstd level.
            zstd_level: std::env::var("ZSTD_LEVEL")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(EncodeOptions::default().zstd_level),
            ..EncodeOptions::default()
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let t = Instant::now();
        let (summary, packets) = pool.install(|| encode_in_memory(&vol, &opts)).unwrap();
        let enc = t.elapsed().as_secs_f64();
        let bytes: usize = packets.iter().map(|p| p.bytes.len()).sum();
        let n = vol.data().len();
        let mut best = f64::MAX;
        let mut best_extract = f64::MAX;
        for _ in 0..reps {
            let t = Instant::now();
            let mut rec = summary.reconstructor();
            for p in &packets {
                rec.push_packet(&p.bytes).unwrap();
            }
            let dec = t.elapsed().as_secs_f64();
            best = best.min(dec);
            let t = Instant::now();
            let out = pool
                .install(|| rec.extract(&vol.dims().full_box(), 0))
                .unwrap();
            best_extract = best_extract.min(t.elapsed().as_secs_f64());
            assert_eq!(out.data(), vol.data());
        }
        // EXTRACT_LOOP=N: N more whole extracts, for a profiler.
        if let Some(loops) = std::env::var("EXTRACT_LOOP")
            .ok()
            .and_then(|v| v.parse::<usize>().ok())
        {
            let mut rec = summary.reconstructor();
            for p in &packets {
                rec.push_packet(&p.bytes).unwrap();
            }
            for _ in 0..loops {
                let out = pool
                    .install(|| rec.extract(&vol.dims().full_box(), 0))
                    .unwrap();
                std::hint::black_box(out);
            }
        }
        println!(
            "{:<52} ratio {:>6.3}  encode {:>7.1} MB/s  packet decode {:>7.1} MB/s  extract {:>7.1} MB/s  both {:>7.1} MB/s (1 thread)",
            f.file_name().unwrap().to_string_lossy(),
            n as f64 / bytes as f64,
            n as f64 / enc / 1e6,
            n as f64 / best / 1e6,
            n as f64 / best_extract / 1e6,
            n as f64 / (best + best_extract) / 1e6
        );
    }
}
