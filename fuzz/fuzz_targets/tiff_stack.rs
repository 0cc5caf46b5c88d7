//! Fuzzes the TIFF stack reader (the `tiff` crate's IFDs and decoders
//! behind volstream's page checks and spacing parsing) and the box-by-box
//! reader of uncompressed stacks: where the `tiff` crate decodes a stack,
//! `read`, `probe`, box-by-box reads and the pages spilled to a temporary
//! file agree with it.
#![no_main]

#[path = "common/boxes.rs"]
mod boxes;

use libfuzzer_sys::fuzz_target;
use volstream_format::{tiff, Decoded, Spill};

fuzz_target!(|data: &[u8]| {
    if data.len() < 8 || !(data.starts_with(b"II") || data.starts_with(b"MM")) {
        return;
    }
    let dir = std::env::temp_dir().join(format!("volstream-fuzz-tiff-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join("in.tif");
    std::fs::write(&path, data).unwrap();
    let decoded = tiff::read_decoded(&path);
    let source = tiff::file_source(&path).unwrap();
    match (&decoded, tiff::read(&path)) {
        // Where the tiff crate decodes the stack, an uncompressed one read
        // from its page directories is the same.
        (Ok((vol, header)), Ok((fast, fast_header))) => {
            assert_eq!(&fast, vol);
            assert_eq!(&fast_header, header);
            assert_eq!(&tiff::probe(&path).unwrap(), header);
            if let Some(source) = &source {
                boxes::same_as_whole(source, vol);
            }
            match tiff::decoded_source(&path, &Spill::new(0, &dir)).unwrap() {
                Decoded::Spilled(spilled) => boxes::same_as_whole(&spilled, vol),
                Decoded::Memory(_) => panic!("threshold 0, not spilled"),
            }
        }
        (Ok(_), Err(e)) => panic!("decoded, but read fails: {e}"),
        // The page directories alone may accept an uncompressed stack the
        // tiff crate refuses; never the other way round.
        (Err(_), _) => {}
    }
});
