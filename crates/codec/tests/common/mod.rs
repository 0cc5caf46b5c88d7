//! Helpers shared by the codec's integration tests.

use std::sync::Mutex;
use volstream_codec::{encode, EncodeOptions, EncodedPacket, Geometry};
use volstream_volume::Volume;

/// Encodes `vol` in memory; the packets in the canonical order.
pub fn encode_all(vol: &Volume, opts: &EncodeOptions) -> (Geometry, Vec<EncodedPacket>) {
    let packets = Mutex::new(Vec::new());
    let summary = encode(
        vol,
        opts,
        &|p| {
            packets.lock().unwrap().push(p);
            Ok(())
        },
        &|_, _| {},
    )
    .unwrap();
    let mut packets = packets.into_inner().unwrap();
    packets.sort_by_key(|p| summary.geometry.key_index(&p.key).unwrap());
    (summary.geometry, packets)
}
