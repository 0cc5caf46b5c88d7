//! Encodes NIfTI volumes into stores (one directory each), for timing the
//! decoders outside Rust (e.g. the WASM one under Node).
//!
//! `cargo run -p volstream-store --release --example encode_dir -- OUTDIR [FILE.nii.gz ...]`
//! Environment: `VOLSTREAM_CODEC` (`zstd`, `context`, `fast` or `smallest`,
//! the default), `VOLSTREAM_ZSTD_LEVEL` (zstd's level, default 19).

#[path = "../tests/common/nifti.rs"]
mod nifti;

use std::path::PathBuf;
use volstream_codec::CodecPolicy;
use volstream_store::{encode_to_store, EncodeOptions};

fn main() {
    let mut args = std::env::args_os().skip(1);
    let out = PathBuf::from(args.next().expect("usage: encode_dir OUTDIR [FILE ...]"));
    let files: Vec<PathBuf> = args.map(PathBuf::from).collect();
    let files = if files.is_empty() {
        nifti::shared_volumes()
    } else {
        files
    };
    let mut opts = EncodeOptions::default();
    match std::env::var("VOLSTREAM_CODEC").as_deref() {
        Ok("zstd") => opts.codec = CodecPolicy::Zstd,
        Ok("context") => opts.codec = CodecPolicy::Context,
        Ok("fast") => opts.codec = CodecPolicy::Fast,
        _ => {}
    }
    if let Ok(level) = std::env::var("VOLSTREAM_ZSTD_LEVEL") {
        opts.zstd_level = level.parse().expect("VOLSTREAM_ZSTD_LEVEL: an integer");
    }
    for f in files {
        let vol = nifti::read_nifti(&f).expect("read");
        let name = f
            .file_name()
            .unwrap()
            .to_string_lossy()
            .replace(".nii.gz", "");
        let start = std::time::Instant::now();
        let m = encode_to_store(&vol, &out.join(&name), &opts, &|_, _| {}).expect("encode");
        let secs = start.elapsed().as_secs_f64();
        println!(
            "{name}: {} -> {} bytes in {secs:.3} s ({:.1} MB/s)",
            m.original_bytes,
            m.compressed_bytes,
            m.original_bytes as f64 / secs / 1e6
        );
    }
}
