//! Fuzzes the VOL V1/V2 header parser and, where a header parses, the full
//! reader plus a write/re-read round trip.
#![no_main]

use libfuzzer_sys::fuzz_target;
use volstream_format::{read_path, vol, write_path, VolHeader};

fuzz_target!(|data: &[u8]| {
    let Ok(header) = vol::parse_header(data, data.len() as u64) else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("volstream-fuzz-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let ext = header.flavor().name();
    let path = dir.join(format!("in.{ext}"));
    std::fs::write(&path, data).unwrap();
    let vol = read_path(&path).expect("a file whose header parses must read");
    let chunk = match &header {
        VolHeader::V1 { .. } => None,
        VolHeader::V2(h) => Some(h.chunk[0]),
    };
    let out = dir.join(format!("out.{ext}"));
    write_path(&vol, &out, chunk).unwrap();
    assert_eq!(read_path(&out).unwrap(), vol);
});
