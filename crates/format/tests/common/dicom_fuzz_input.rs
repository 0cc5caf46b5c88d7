//! How the `dicom_series` fuzz target turns its input into files, shared
//! with the regression test that replays what it found (so a saved input
//! is read exactly as the fuzzer read it).

/// Cuts `data` into up to four files at each `\xff\xd9\xfe\xed` marker;
/// every file gets a preamble and `DICM` when it lacks them.
pub fn split_files(data: &[u8]) -> Vec<(String, Vec<u8>)> {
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
    files
}
