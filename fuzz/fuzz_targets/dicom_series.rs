//! Fuzzes DICOM series assembly from files held in memory: the input is cut
//! into up to four files at each `\xff\xd9\xfe\xed` marker, every file gets
//! a preamble and `DICM` when it lacks them, and the series is read (header
//! check, parsing, sorting, consistency checks, pixel decoding). It must
//! never panic nor allocate beyond what the bytes justify; a series that
//! reads must have as many voxel bytes as its dimensions say, and decode
//! the same spilled to a temporary file (slice by slice at each slice's
//! place) as in memory.
#![no_main]

#[path = "../../crates/format/tests/common/dicom_fuzz_input.rs"]
mod dicom_fuzz_input;
#[path = "common/boxes.rs"]
mod boxes;

use libfuzzer_sys::fuzz_target;
use volstream_format::{dicom, Decoded, Spill};

static QUIET: std::sync::Once = std::sync::Once::new();

fuzz_target!(|data: &[u8]| {
    // volstream turns a panic inside a dependency's parser or decoder into
    // an error: let such caught panics pass quietly. A panic that escapes
    // still aborts the run (the harness catches it) and is reported.
    QUIET.call_once(|| std::panic::set_hook(Box::new(|_| {})));
    let files = dicom_fuzz_input::split_files(data);
    if let Ok((vol, header)) = dicom::read_memory(&files) {
        assert_eq!(vol.dims(), header.stack.dims);
        assert_eq!(Some(vol.data().len()), vol.dims().byte_len(vol.voxel()));
        let spill = Spill::new(0, std::env::temp_dir());
        match dicom::open_memory(&files, &spill).unwrap() {
            Decoded::Spilled(source) => boxes::same_as_whole(&source, &vol),
            Decoded::Memory(_) => panic!("threshold 0, not spilled"),
        }
    }
});
