//! Fuzzes the TIFF stack reader (the `tiff` crate's IFDs and decoders
//! behind volstream's page checks and spacing parsing) and the box-by-box
//! reader of uncompressed stacks: a stack that reads whole must read the
//! same box by box, and `probe` must agree with `read`.
#![no_main]

#[path = "common/boxes.rs"]
mod boxes;

use libfuzzer_sys::fuzz_target;
use volstream_format::tiff;

fuzz_target!(|data: &[u8]| {
    if data.len() < 8 || !(data.starts_with(b"II") || data.starts_with(b"MM")) {
        return;
    }
    let dir = std::env::temp_dir().join(format!("volstream-fuzz-tiff-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join("in.tif");
    std::fs::write(&path, data).unwrap();
    let read = tiff::read(&path);
    let source = tiff::file_source(&path);
    let Ok((vol, header)) = read else {
        return;
    };
    assert_eq!(tiff::probe(&path).unwrap(), header);
    if let Some(source) = source.unwrap() {
        boxes::same_as_whole(&source, &vol);
    }
});
