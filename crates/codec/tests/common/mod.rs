//! Helpers shared by the codec's integration tests.

use volstream_codec::{encode_in_memory, EncodeOptions, EncodeSummary, EncodedPacket};
use volstream_volume::{Box3, Dims, Volume};

/// Encodes `vol` in memory; the packets in the canonical order.
pub fn encode_all(vol: &Volume, opts: &EncodeOptions) -> (EncodeSummary, Vec<EncodedPacket>) {
    encode_in_memory(vol, opts).unwrap()
}

/// A non-empty ROI inside `dims` from six random numbers (per axis, two
/// ends taken modulo the extent).
pub fn pick_roi(dims: Dims, pick: [usize; 6]) -> Box3 {
    let d = dims.to_array();
    let mut roi = Box3::new([0; 3], [0; 3]);
    for a in 0..3 {
        let p = pick[a] % d[a];
        let q = pick[a + 3] % d[a];
        roi.min[a] = p.min(q);
        roi.max[a] = p.max(q) + 1;
    }
    roi
}
