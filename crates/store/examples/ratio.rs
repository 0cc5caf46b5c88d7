//! Prints the store size against zstd -19 of the raw voxels for volumes
//! (default: the NIfTI files of the shared data folder).
//!
//! `cargo run -p volstream-store --release --example ratio [-- FILE.nii.gz ...]`
//! Environment: `VOLSTREAM_ZSTD_LEVEL` (packet zstd level), `VOLSTREAM_BRICK`,
//! `VOLSTREAM_CODEC` (`zstd`, `context` or `smallest`, the default).

#[path = "../tests/common/nifti.rs"]
mod nifti;

use std::path::PathBuf;
use std::time::Instant;
use volstream_codec::CodecPolicy;
use volstream_store::{encode_to_store, EncodeOptions, Store};

fn main() {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let files = if args.is_empty() {
        nifti::shared_volumes()
    } else {
        args
    };
    let mut opts = EncodeOptions::default();
    if let Some(l) = std::env::var("VOLSTREAM_ZSTD_LEVEL")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        opts.zstd_level = l;
    }
    if let Some(b) = std::env::var("VOLSTREAM_BRICK")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        opts.brick = b;
    }
    match std::env::var("VOLSTREAM_CODEC").as_deref() {
        Ok("zstd") => opts.codec = CodecPolicy::Zstd,
        Ok("context") => opts.codec = CodecPolicy::Context,
        _ => {}
    }
    println!(
        "{:<55} {:>10} {:>9} {:>9} {:>8} {:>8} {:>9} {:>9}",
        "volume", "bytes", "store", "zstd-19", "ratio", "z19", "enc s", "dec s"
    );
    for f in files {
        let vol = match nifti::read_nifti(&f) {
            Ok(v) => v,
            Err(e) => {
                eprintln!("{}: {e}", f.display());
                continue;
            }
        };
        let dir = std::env::temp_dir().join(format!("volstream-ratio-{}", std::process::id()));
        let t = Instant::now();
        let m = encode_to_store(&vol, &dir, &opts, &|_, _| {}).expect("encode");
        let enc = t.elapsed().as_secs_f64();
        let store = Store::open(&dir).expect("open");
        let t = Instant::now();
        let back = store.decode(0, None).expect("decode");
        let dec = t.elapsed().as_secs_f64();
        assert_eq!(back.data(), vol.data(), "round trip of {}", f.display());
        let z19 = zstd::bulk::compress(vol.data(), 19).expect("zstd").len();
        let orig = vol.data().len();
        println!(
            "{:<55} {:>10} {:>9} {:>9} {:>8.3} {:>8.3} {:>9.2} {:>9.3}",
            f.file_name().unwrap().to_string_lossy(),
            orig,
            m.compressed_bytes,
            z19,
            orig as f64 / m.compressed_bytes as f64,
            orig as f64 / z19 as f64,
            enc,
            dec
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
