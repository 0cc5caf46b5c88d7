//! Fuzzes the NRRD header parser and reader (attached data, every
//! encoding); a volume that reads must round-trip through both writers
//! (attached gzip and detached raw) with its voxels and geometry intact,
//! and read the same box by box (raw encoding, and gzip spilled to a
//! temporary file).
#![no_main]

#[path = "common/boxes.rs"]
mod boxes;

use libfuzzer_sys::fuzz_target;
use volstream_format::{nrrd, Spill};

fuzz_target!(|data: &[u8]| {
    let Ok(h) = nrrd::parse_header(data) else {
        return;
    };
    // Detached headers would read files beside the fuzz input: only
    // attached data is read here (resolve_data_file is covered by tests).
    if h.data_file.is_some() {
        return;
    }
    let dir = std::env::temp_dir().join(format!("volstream-fuzz-nrrd-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join("in.nrrd");
    std::fs::write(&path, data).unwrap();
    let Ok((vol, _)) = nrrd::read(&path) else {
        return;
    };
    if let Some(source) = nrrd::file_source(&path).unwrap() {
        boxes::same_as_whole(&source, &vol);
    }
    if h.encoding == nrrd::Encoding::Gzip {
        let spilled = nrrd::spilled_source(&path, &Spill::new(0, &dir)).unwrap();
        boxes::same_as_whole(&spilled.expect("gzip data spills"), &vol);
    }
    for name in ["out.nrrd", "out.nhdr"] {
        let out = dir.join(name);
        if name.ends_with("nhdr") {
            nrrd::write_detached(&vol, &out).unwrap();
        } else {
            nrrd::write(&vol, &out).unwrap();
        }
        let (back, _) = nrrd::read(&out).unwrap();
        assert_eq!(back.data(), vol.data());
        assert_eq!(back.dims(), vol.dims());
        assert_eq!(back.voxel(), vol.voxel());
        assert_eq!(
            back.metadata().scaling.is_some(),
            vol.metadata().scaling.is_some()
        );
    }
});
