//! Fuzzes DICOM series assembly from files held in memory: the input is cut
//! into up to four files at each `\xff\xd9\xfe\xed` marker, every file gets
//! a preamble and `DICM` when it lacks them, and the series is read (header
//! check, parsing, sorting, consistency checks, pixel decoding). It must
//! never panic nor allocate beyond what the bytes justify; a series that
//! reads must have as many voxel bytes as its dimensions say.
#![no_main]

use libfuzzer_sys::fuzz_target;
use volstream_format::dicom;

static QUIET: std::sync::Once = std::sync::Once::new();

fuzz_target!(|data: &[u8]| {
    // volstream turns a panic inside a dependency's parser or decoder into
    // an error: let such caught panics pass quietly. A panic that escapes
    // still aborts the run (the harness catches it) and is reported.
    QUIET.call_once(|| std::panic::set_hook(Box::new(|_| {})));
    let mut files = Vec::new();
    let mut rest = data;
    while files.len() < 4 {
        let cut = rest
            .windows(4)
            .position(|w| w == b"\xff\xd9\xfe\xed")
            .unwrap_or(rest.len());
        let mut f = rest[..cut].to_vec();
        if f.len() < 132 || &f[128..132] != b"DICM" {
            let mut g = vec![0u8; 128];
            g.extend_from_slice(b"DICM");
            g.extend_from_slice(&f);
            f = g;
        }
        files.push((format!("f{}", files.len()), f));
        if cut + 4 > rest.len() {
            break;
        }
        rest = &rest[cut + 4..];
    }
    if let Ok((vol, header)) = dicom::read_memory(&files) {
        assert_eq!(vol.dims(), header.stack.dims);
        assert_eq!(Some(vol.data().len()), vol.dims().byte_len(vol.voxel()));
    }
});
