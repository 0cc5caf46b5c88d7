//! The lossless 3-D integer Haar codec of volstream.
//!
//! Pure computation, no file I/O; builds for `wasm32-unknown-unknown`
//! without default features. `docs/codec.md` is the exact definition; in
//! short:
//!
//! * [`transform`]: the integer S-transform (`d = b - a`,
//!   `s = a + floor(d / 2)`) along x, then y, then z on each 2×2×2 cell,
//!   repeated on the low band: level `k` is the low band after `k` cycles.
//!   Odd extents pass their last sample to the low band.
//! * [`Geometry`]: levels, bands, bricks of `B³` positions and the
//!   canonical packet order.
//! * [`packet`]: one packet per brick: header, payload, CRC32C. Codec 1
//!   ([`entropy`]): zigzag + byte planes + zstd, decodable on its own.
//!   Codec 2 ([`ctx`], [`rans`]): context modelling and adaptive rANS;
//!   a detail packet also needs the low band of its brick, which coarser
//!   packets give. Codec 3 ([`bitpack`]): zigzag in groups of eight at
//!   their bit width, the fast tier's coder for dense detail. Parsing
//!   never panics on arbitrary bytes.
//! * [`Manifest`]: the serde description of a coded volume and its packet
//!   index.
//! * [`plan_keys`] / [`plan()`]: the packets an ROI at a level needs, coarse to
//!   fine, with an optional whole-volume context level.
//! * [`Reconstructor`]: takes packets in any order (holding codec-2
//!   packets until the coarser packets they need arrive), tells which level
//!   is available for a box and extracts the exact low band there.
//! * [`encode`] (feature `encode`): block-by-block encoding from a
//!   [`volstream_volume::VoxelSource`] in bounded memory.
//!
//! Features: `encode` (default) brings the encoder; `parallel` (default)
//! runs blocks and tiles on rayon. Codec-1 packets go through the zstd C
//! library in both directions, in the WASM build too.

pub mod bitpack;
pub mod ctx;
#[cfg(feature = "encode")]
pub mod encoder;
pub mod entropy;
#[cfg(feature = "encode")]
pub mod fit;
pub mod geometry;
pub mod manifest;
pub mod packet;
pub mod plan;
pub mod rans;
pub mod reconstruct;
pub mod transform;
pub mod voxels;

pub use ctx::CtxModel;
#[cfg(feature = "encode")]
pub use encoder::{
    encode, encode_in_memory, leaf_levels, memory_bound, EncodeError, EncodeOptions, EncodeSummary,
    EncodedPacket, SinkError, DEFAULT_ZSTD_LEVEL, ZSTD_LEVELS,
};
pub use geometry::{default_levels, supports, Geometry, PacketKey, PacketKind, DEFAULT_BRICK};
pub use manifest::{CodecModel, Histogram, HistogramSource, Manifest, ManifestError, PacketEntry};
pub use packet::{
    decode_packet, decode_payload, decode_payload_low, Codec, CodecPolicy, Coeffs, DecodedPacket,
    DetailContext, PacketError, PacketHeader,
};
#[cfg(feature = "encode")]
pub use packet::{encode_packet, encode_packet_with};
pub use plan::{plan, plan_keys, PlanError};
pub use reconstruct::{ReconstructError, Reconstructor};

use volstream_volume::{Dims, VoxelType};

/// Errors of options and geometry.
#[derive(Debug, thiserror::Error, PartialEq, Eq, Clone)]
#[non_exhaustive]
pub enum CodecError {
    /// A voxel type the codec does not code (floats).
    #[error("voxel type {0} is not supported by the lossless codec: it codes integer types only (u8, i8, u16, i16, u32, i32, rgba8, rgbab64)")]
    UnsupportedVoxel(VoxelType),
    /// Zero or too large dimensions.
    #[error("dimensions {0} cannot be coded: every extent must be 1 to 2^31")]
    Dims(Dims),
    /// A component count other than 1 to 5.
    #[error("{0} components cannot be coded: 1 to 5 are")]
    Components(usize),
    /// A brick edge outside 4..=256.
    #[error("brick edge {0} is out of range: 4 to 256")]
    Brick(u32),
    /// Levels outside `1..=max`.
    #[error("{levels} levels are out of range for {dims}: 1 to {max}")]
    Levels {
        /// Levels asked for.
        levels: u32,
        /// The most that still do work.
        max: u32,
        /// The dimensions.
        dims: Dims,
    },
    /// Blocks smaller than a brick.
    #[error("max block edge {max_block_edge} is below the brick edge {brick}")]
    BlockEdge {
        /// The option.
        max_block_edge: usize,
        /// The brick edge.
        brick: u32,
    },
}
