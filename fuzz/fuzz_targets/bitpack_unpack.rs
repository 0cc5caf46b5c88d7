//! Fuzz target: codec 3's unpacker (`volstream_codec::bitpack`) on
//! arbitrary payloads and counts, AVX2 and scalar paths alike. Errors are
//! expected; panics, out-of-bounds reads and allocations beyond the count
//! are bugs. An unpacked payload has exactly `count` values, and packing
//! them again gives values that unpack to the same.

#![no_main]

use libfuzzer_sys::fuzz_target;
use volstream_codec::bitpack::{pack, unpack};

fuzz_target!(|data: &[u8]| {
    let Some((head, payload)) = data.split_first_chunk::<2>() else {
        return;
    };
    let count = usize::from(u16::from_le_bytes(*head));
    if let Ok(c) = unpack(payload, count) {
        assert_eq!(c.len(), count);
        let values = c.to_vec();
        let again = unpack(&pack(&values, 1), count).expect("a packed payload unpacks");
        assert_eq!(again.to_vec(), values);
    }
    // The same bytes as coefficients: every packing unpacks to them.
    let values: Vec<i32> = data
        .chunks_exact(4)
        .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let back = unpack(&pack(&values, 1), values.len()).expect("a packed payload unpacks");
    assert_eq!(back.to_vec(), values);
});
