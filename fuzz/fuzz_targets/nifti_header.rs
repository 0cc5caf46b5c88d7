//! Fuzzes the NIfTI-1 header parser and reader; a volume that reads must
//! read the same box by box, the same gzipped and spilled to a temporary
//! file, and round-trip through the writer.
#![no_main]

#[path = "common/boxes.rs"]
mod boxes;

use libfuzzer_sys::fuzz_target;
use std::io::Write;
use volstream_format::{nifti, Spill};

fuzz_target!(|data: &[u8]| {
    if nifti::parse_header(data).is_err() {
        return;
    }
    let dir = std::env::temp_dir().join(format!("volstream-fuzz-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join("in.nii");
    std::fs::write(&path, data).unwrap();
    let Ok((vol, _)) = nifti::read(&path) else {
        return;
    };
    if let Some(source) = nifti::file_source(&path).unwrap() {
        boxes::same_as_whole(&source, &vol);
        let gz = dir.join("in.nii.gz");
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        enc.write_all(data).unwrap();
        std::fs::write(&gz, enc.finish().unwrap()).unwrap();
        let spilled = nifti::spilled_source(&gz, &Spill::new(0, &dir)).unwrap();
        boxes::same_as_whole(&spilled.expect("a .nii.gz spills"), &vol);
    }
    let out = dir.join("out.nii");
    nifti::write(&vol, &out).unwrap();
    let (back, _) = nifti::read(&out).unwrap();
    assert_eq!(back.data(), vol.data());
});
