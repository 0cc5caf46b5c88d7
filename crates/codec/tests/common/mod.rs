//! Helpers shared by the codec's integration tests.

use volstream_codec::{encode_in_memory, EncodeOptions, EncodeSummary, EncodedPacket};
use volstream_volume::Volume;

/// Encodes `vol` in memory; the packets in the canonical order.
pub fn encode_all(vol: &Volume, opts: &EncodeOptions) -> (EncodeSummary, Vec<EncodedPacket>) {
    encode_in_memory(vol, opts).unwrap()
}
