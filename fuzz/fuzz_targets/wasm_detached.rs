//! Fuzz target: the byte forms a decode worker and the decode worker
//! exchange through the WASM decoder (`vs_decode_detached`,
//! `vs_insert_decoded`): arbitrary bytes as a low band of 1–5 components
//! and as coefficients of each width. Errors are expected; panics and
//! allocations beyond the input's size are bugs, and what is accepted
//! comes back to the same bytes.

#![no_main]

use libfuzzer_sys::fuzz_target;
use volstream_wasm::detached::{coeff_bytes, coeffs_from, low_band};

fuzz_target!(|data: &[u8]| {
    let Some((&head, rest)) = data.split_first() else {
        return;
    };
    let components = usize::from(head % 5) + 1;
    if let Ok(Some(parts)) = low_band(rest, components) {
        assert_eq!(parts.len(), components);
        let back: Vec<u8> = parts.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(back, rest);
    }
    let width = u32::from(head >> 4) % 6;
    // The count a header would claim: the input's, or one off it.
    for count in [rest.len() / width.max(1) as usize, usize::from(head)] {
        if let Ok(c) = coeffs_from(rest, width, count) {
            assert_eq!(c.len(), count);
            let (w, bytes) = coeff_bytes(&c);
            if width != 0 {
                assert_eq!((w, bytes.as_slice()), (width, rest));
            }
        }
    }
});
