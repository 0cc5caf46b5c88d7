//! The packet: one independently decodable unit of a coded volume.
//!
//! Byte layout (all integers little-endian; see `docs/codec.md`):
//!
//! | offset | size | field |
//! | --- | --- | --- |
//! | 0 | 4 | magic `VSPK` |
//! | 4 | 1 | format version, 1 |
//! | 5 | 1 | kind: 0 coarse, 1 detail |
//! | 6 | 1 | codec id: 1 zigzag + byte planes + zstd, 2 context modelling + rANS, 3 zigzag bit-packed in groups of eight |
//! | 7 | 1 | components, 1 to 5 |
//! | 8 | 1 | level |
//! | 9 | 1 | odd mask (bit `a`: the last position along axis `a` has no high coefficient) |
//! | 10 | 1 | codec parameter (codec 1: byte planes, 0 to 4; codec 2: 0, 1, or 2 for a detail packet with the extended prediction; codec 3: 0 or 1; 0 means every coefficient is 0) |
//! | 11 | 1 | reserved, 0 |
//! | 12 | 12 | brick coordinates x, y, z (`u32` each) |
//! | 24 | 12 | brick extent x, y, z in positions (`u32` each) |
//! | 36 | 4 | coefficient count (all components, all subbands) |
//! | 40 | 4 | payload length `P` |
//! | 44 | `P` | payload |
//! | 44 + `P` | 4 | CRC32C of bytes `0 .. 44 + P` |
//!
//! Parsing checks every field against the others and against the actual
//! length before anything is allocated, so arbitrary bytes give a
//! [`PacketError`], never a panic, and never an allocation larger than the
//! zstd format allows for the payload at hand.

use crate::ctx::CtxModel;
use crate::geometry::{
    subband_extent, subband_total, PacketKey, PacketKind, MAX_BRICK, MAX_LEVELS,
};

/// The four magic bytes that open every packet.
pub const MAGIC: [u8; 4] = *b"VSPK";
/// The packet format version.
pub const VERSION: u8 = 1;
/// Bytes before the payload.
pub const HEADER_LEN: usize = 44;
/// Bytes after the payload (the CRC32C).
pub const TRAILER_LEN: usize = 4;
/// The largest number of positions one packet may cover (256³).
pub const MAX_POSITIONS: usize = (MAX_BRICK as usize).pow(3);
/// zstd cannot expand a payload by more than this factor (a 128 KiB RLE
/// block costs 4 bytes); a header claiming more is rejected before any
/// allocation.
pub const ZSTD_MAX_RATIO: usize = 1 << 15;

/// A codec-2 payload may describe at most this many positions (cells of a
/// detail packet, band positions of a coarse packet, all components) per
/// payload byte: its adaptive models cannot code a position in less than
/// about 1/180000 of a byte, so a header claiming more is refused before
/// anything is allocated.
pub const CTX_MAX_POSITIONS_PER_BYTE: usize = 1 << 16;

/// The entropy coders a packet may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[non_exhaustive]
pub enum Codec {
    /// Zigzag, byte-plane split, one zstd frame (id 1).
    ZstdPlanes,
    /// Context modelling and adaptive rANS (id 2); detail packets need the
    /// low band of their brick (see [`crate::ctx`]).
    Context,
    /// Zigzag, groups of eight at the width of their largest value, the
    /// widths in a zstd frame (id 3; see [`crate::bitpack`]).
    BitPack,
}

impl Codec {
    /// The id in packet headers and manifests.
    pub const fn id(self) -> u8 {
        match self {
            Codec::ZstdPlanes => 1,
            Codec::Context => 2,
            Codec::BitPack => 3,
        }
    }
    /// The codec of an id.
    pub const fn from_id(id: u8) -> Option<Codec> {
        match id {
            1 => Some(Codec::ZstdPlanes),
            2 => Some(Codec::Context),
            3 => Some(Codec::BitPack),
            _ => None,
        }
    }
    /// The name used in manifests and reports.
    pub const fn name(self) -> &'static str {
        match self {
            Codec::ZstdPlanes => "zstd-planes",
            Codec::Context => "ctx-rans",
            Codec::BitPack => "bitpack-g8",
        }
    }
    /// The largest codec parameter (header byte 10).
    pub const fn max_param(self) -> u8 {
        match self {
            Codec::ZstdPlanes => 4,
            Codec::Context => 2,
            Codec::BitPack => 1,
        }
    }
}

/// Which codec the encoder writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum CodecPolicy {
    /// Codec 1 only (zigzag, byte planes, zstd).
    Zstd,
    /// Codec 2 only (context modelling, rANS).
    Context,
    /// Per packet, the smaller of codec 1 and codec 2.
    #[default]
    Smallest,
    /// The fast tier: per packet codec 3 where it is no larger than codec
    /// 1, or for coefficients of two or more byte planes at most
    /// [`FAST_SIZE_MARGIN`] times codec 1's size (it decodes there several
    /// times faster); else codec 1.
    Fast,
}

impl CodecPolicy {
    /// Whether the policy writes codec-2 packets (and so needs low bands
    /// and fitted weights).
    pub fn uses_context(self) -> bool {
        matches!(self, CodecPolicy::Context | CodecPolicy::Smallest)
    }
}

/// How much larger than codec 1 a codec-3 packet of the fast tier may be
/// where the coefficients take two or more byte planes: on noisy 16-bit
/// detail codec 3 unpacks about three times faster than codec 1's zstd
/// (docs/codec.md §5.8), which is worth a few per cent. On one plane zstd
/// is fast enough that codec 3 must be no larger.
pub const FAST_SIZE_MARGIN: f64 = 1.05;

/// Errors of parsing or decoding a packet.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[non_exhaustive]
pub enum PacketError {
    /// Fewer bytes than a header and trailer.
    #[error("packet is {0} bytes, shorter than the {min} bytes of header and crc", min = HEADER_LEN + TRAILER_LEN)]
    TooShort(usize),
    /// The magic bytes are wrong.
    #[error("packet magic is {0:02x?}, expected \"VSPK\"")]
    Magic([u8; 4]),
    /// Another format version.
    #[error("packet format version {0} is not supported (expected 1)")]
    Version(u8),
    /// A header field out of range.
    #[error("packet header field {field} at offset {offset} is invalid: {value}")]
    Field {
        /// The field name.
        field: &'static str,
        /// Its byte offset in the packet.
        offset: usize,
        /// The value found.
        value: u64,
    },
    /// An unknown codec id.
    #[error(
        "packet codec {0} is not supported by this decoder (known: 1 zstd-planes, 2 ctx-rans)"
    )]
    UnsupportedCodec(u8),
    /// A codec-2 detail packet decoded without the low band of its brick.
    #[error("packet of level {level} brick {brick:?} (codec 2) needs the level-{level} low band of its brick, reconstructed from coarser packets")]
    NeedsLowBand {
        /// Level.
        level: u32,
        /// Brick coordinates.
        brick: [u32; 3],
    },
    /// The header's coefficient count does not match its geometry.
    #[error("packet of level {level} brick {brick:?} claims {claimed} coefficients, its geometry has {expected}")]
    Count {
        /// Level.
        level: u32,
        /// Brick coordinates.
        brick: [u32; 3],
        /// Count in the header.
        claimed: u64,
        /// Count implied by extent, odd mask and components.
        expected: u64,
    },
    /// The payload length does not match the bytes given.
    #[error("packet payload length {claimed} does not match the {actual} bytes after the header")]
    Length {
        /// Length in the header.
        claimed: u64,
        /// Bytes actually present between header and CRC.
        actual: u64,
    },
    /// The CRC does not match.
    #[error("packet of level {level} brick {brick:?} fails its crc32c: stored {stored:08x}, computed {computed:08x}")]
    Crc {
        /// Level.
        level: u32,
        /// Brick coordinates.
        brick: [u32; 3],
        /// CRC in the packet.
        stored: u32,
        /// CRC of the bytes.
        computed: u32,
    },
    /// The payload is not a valid zstd frame of the expected size.
    #[error("packet of level {level} brick {brick:?}: payload does not decompress to {expected} bytes: {reason}")]
    Payload {
        /// Level.
        level: u32,
        /// Brick coordinates.
        brick: [u32; 3],
        /// Decompressed bytes expected.
        expected: u64,
        /// What went wrong.
        reason: String,
    },
}

/// A parsed, self-consistent packet header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PacketHeader {
    /// Kind, level and brick.
    pub key: PacketKey,
    /// The entropy coder.
    pub codec: Codec,
    /// Components per voxel.
    pub components: u8,
    /// Odd mask (see the module docs).
    pub odd_mask: u8,
    /// Codec parameter (codec 1: byte planes).
    pub param: u8,
    /// Positions covered per axis.
    pub extent: [u32; 3],
    /// Coefficients in the payload.
    pub count: u32,
    /// Payload length in bytes.
    pub payload_len: u32,
}

fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

impl PacketHeader {
    /// Parses and checks a whole packet (header, length and CRC). The
    /// payload is not decompressed.
    ///
    /// # Errors
    /// Any [`PacketError`] but [`PacketError::Payload`].
    pub fn parse(bytes: &[u8]) -> Result<PacketHeader, PacketError> {
        if bytes.len() < HEADER_LEN + TRAILER_LEN {
            return Err(PacketError::TooShort(bytes.len()));
        }
        let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
        if magic != MAGIC {
            return Err(PacketError::Magic(magic));
        }
        if bytes[4] != VERSION {
            return Err(PacketError::Version(bytes[4]));
        }
        let field = |field, offset: usize, value: u64| PacketError::Field {
            field,
            offset,
            value,
        };
        let kind = match bytes[5] {
            0 => PacketKind::Coarse,
            1 => PacketKind::Detail,
            v => return Err(field("kind", 5, v.into())),
        };
        let codec = Codec::from_id(bytes[6]).ok_or(PacketError::UnsupportedCodec(bytes[6]))?;
        let components = bytes[7];
        if !(1..=5).contains(&components) {
            return Err(field("components", 7, components.into()));
        }
        let level = u32::from(bytes[8]);
        if !(1..=MAX_LEVELS).contains(&level) {
            return Err(field("level", 8, level.into()));
        }
        let odd_mask = bytes[9];
        if odd_mask > 7 || (kind == PacketKind::Coarse && odd_mask != 0) {
            return Err(field("odd mask", 9, odd_mask.into()));
        }
        let param = bytes[10];
        // The extended prediction (codec 2, parameter 2) is for details only.
        if param > codec.max_param()
            || (codec == Codec::Context && kind == PacketKind::Coarse && param > 1)
        {
            return Err(field("codec parameter", 10, param.into()));
        }
        if bytes[11] != 0 {
            return Err(field("reserved", 11, bytes[11].into()));
        }
        let brick = [u32_at(bytes, 12), u32_at(bytes, 16), u32_at(bytes, 20)];
        let extent = [u32_at(bytes, 24), u32_at(bytes, 28), u32_at(bytes, 32)];
        let mut positions: u64 = 1;
        for (a, &e) in extent.iter().enumerate() {
            if e == 0 || (kind == PacketKind::Detail && e > MAX_BRICK) {
                return Err(field("extent", 24 + 4 * a, e.into()));
            }
            positions = positions.saturating_mul(e.into());
        }
        if positions > MAX_POSITIONS as u64 {
            return Err(field("extent", 24, positions));
        }
        let e = extent.map(|v| v as usize);
        let expected = components as u64 * subband_total(kind, e, odd_mask) as u64;
        let count = u32_at(bytes, 36);
        let key = PacketKey { kind, level, brick };
        if u64::from(count) != expected {
            return Err(PacketError::Count {
                level,
                brick,
                claimed: count.into(),
                expected,
            });
        }
        let payload_len = u32_at(bytes, 40);
        let actual = (bytes.len() - HEADER_LEN - TRAILER_LEN) as u64;
        if u64::from(payload_len) != actual {
            return Err(PacketError::Length {
                claimed: payload_len.into(),
                actual,
            });
        }
        let body = bytes.len() - TRAILER_LEN;
        let stored = u32_at(bytes, body);
        let computed = crc32c::crc32c(&bytes[..body]);
        if stored != computed {
            return Err(PacketError::Crc {
                level,
                brick,
                stored,
                computed,
            });
        }
        // Both codecs: parameter 0 iff no payload iff all zero.
        if (param == 0) != (payload_len == 0) || (count == 0 && param != 0) {
            return Err(field("codec parameter", 10, param.into()));
        }
        Ok(PacketHeader {
            key,
            codec,
            components,
            odd_mask,
            param,
            extent,
            count,
            payload_len,
        })
    }

    /// True when decoding the payload needs the low band of the packet's
    /// brick at its level: a codec-2 detail packet that is not all zero.
    pub fn needs_low_band(&self) -> bool {
        self.codec == Codec::Context && self.key.kind == PacketKind::Detail && self.param != 0
    }

    /// The subband extents of this packet, in payload order (one entry for
    /// a coarse packet, seven for a detail packet).
    pub fn subbands(&self) -> Vec<(usize, [usize; 3])> {
        let e = self.extent.map(|v| v as usize);
        match self.key.kind {
            PacketKind::Coarse => vec![(0, e)],
            PacketKind::Detail => (1..8)
                .map(|s| (s, subband_extent(e, self.odd_mask, s)))
                .collect(),
        }
    }
}

/// Decoded coefficients of one packet, in payload order: component by
/// component, subband by subband, each subband in x-fastest order over its
/// extent.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Coeffs {
    /// Every coefficient is zero (nothing is stored).
    Zero(usize),
    /// Coefficients that fit 8 bits: most detail packets of 8-bit data,
    /// which so take half the memory and half the reading of 16 bits.
    I8(Vec<i8>),
    /// Coefficients that fit 16 bits (at most two byte planes).
    I16(Vec<i16>),
    /// Full 32-bit coefficients.
    I32(Vec<i32>),
}

impl Coeffs {
    /// Number of coefficients.
    pub fn len(&self) -> usize {
        match self {
            Coeffs::Zero(n) => *n,
            Coeffs::I8(v) => v.len(),
            Coeffs::I16(v) => v.len(),
            Coeffs::I32(v) => v.len(),
        }
    }
    /// True when there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Coefficient `i` (0 beyond the end).
    pub fn get(&self, i: usize) -> i32 {
        match self {
            Coeffs::Zero(_) => 0,
            Coeffs::I8(v) => v.get(i).map_or(0, |&c| c.into()),
            Coeffs::I16(v) => v.get(i).map_or(0, |&c| c.into()),
            Coeffs::I32(v) => v.get(i).copied().unwrap_or(0),
        }
    }
    /// Bytes of memory the coefficients take.
    pub fn heap_bytes(&self) -> usize {
        match self {
            Coeffs::Zero(_) => 0,
            Coeffs::I8(v) => v.len(),
            Coeffs::I16(v) => v.len() * 2,
            Coeffs::I32(v) => v.len() * 4,
        }
    }
    /// Copies coefficients `start .. start + dst.len()` into `dst`.
    #[inline(always)]
    pub fn copy_to(&self, start: usize, dst: &mut [i32]) {
        self.copy_to_lanes(start, dst);
    }
    /// [`Coeffs::copy_to`] into the lanes of an inverse kernel (narrowing,
    /// wrapping, to `i16` where the caller knows the values fit).
    #[inline(always)]
    pub(crate) fn copy_to_lanes<T: crate::transform::Lane>(&self, start: usize, dst: &mut [T]) {
        let end = start + dst.len();
        match self {
            Coeffs::Zero(_) => dst.fill(T::default()),
            Coeffs::I8(v) => dst
                .iter_mut()
                .zip(&v[start..end])
                .for_each(|(d, &s)| *d = T::from_i8(s)),
            Coeffs::I16(v) => dst
                .iter_mut()
                .zip(&v[start..end])
                .for_each(|(d, &s)| *d = T::from_i16(s)),
            Coeffs::I32(v) => dst
                .iter_mut()
                .zip(&v[start..end])
                .for_each(|(d, &s)| *d = T::from_i32(s)),
        }
    }
    /// The narrowest representation of `v`.
    pub fn from_i32(v: Vec<i32>) -> Coeffs {
        let (lo, hi) = v
            .iter()
            .fold((0i32, 0i32), |(lo, hi), &c| (lo.min(c), hi.max(c)));
        if lo == 0 && hi == 0 {
            Coeffs::Zero(v.len())
        } else if lo >= i8::MIN.into() && hi <= i8::MAX.into() {
            Coeffs::I8(v.into_iter().map(|c| c as i8).collect())
        } else if lo >= i16::MIN.into() && hi <= i16::MAX.into() {
            Coeffs::I16(v.into_iter().map(|c| c as i16).collect())
        } else {
            Coeffs::I32(v)
        }
    }
    /// All coefficients as `i32`.
    pub fn to_vec(&self) -> Vec<i32> {
        let mut out = vec![0; self.len()];
        self.copy_to(0, &mut out);
        out
    }
}

/// A decoded packet.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DecodedPacket {
    /// Its header.
    pub header: PacketHeader,
    /// Its coefficients.
    pub coeffs: Coeffs,
}

/// Parses, checks and decodes a packet.
///
/// # Errors
/// Any [`PacketError`].
pub fn decode_packet(bytes: &[u8]) -> Result<DecodedPacket, PacketError> {
    let header = PacketHeader::parse(bytes)?;
    decode_payload(&header, bytes)
}

/// Decodes the payload of a packet whose header [`PacketHeader::parse`]
/// accepted (`bytes` is the whole packet).
///
/// # Errors
/// [`PacketError::Payload`] when the payload is not a zstd frame of
/// `planes * count` bytes; [`PacketError::Length`] when `bytes` is not the
/// packet the header came from.
pub fn decode_payload(header: &PacketHeader, bytes: &[u8]) -> Result<DecodedPacket, PacketError> {
    decode_payload_low(header, bytes, None)
}

/// What a codec-2 detail packet ([`PacketHeader::needs_low_band`]) is
/// decoded with besides its bytes.
#[derive(Clone, Copy, Debug)]
pub struct DetailContext<'a> {
    /// The level-`k` low band of the packet's brick per component
    /// (x-fastest over the brick's extent).
    pub low: &'a [Vec<i32>],
    /// The store's prediction weights (the manifest's `codec_model`, or
    /// the built-in ones).
    pub model: &'a CtxModel,
}

/// As [`decode_payload`], with the low band and prediction weights that
/// codec-2 detail packets need.
///
/// # Errors
/// As [`decode_payload`]; [`PacketError::NeedsLowBand`] when the packet
/// needs a low band and `low` is `None`, [`PacketError::Field`] when the
/// low band does not match the packet's components and extent.
pub fn decode_payload_low(
    header: &PacketHeader,
    bytes: &[u8],
    low: Option<DetailContext<'_>>,
) -> Result<DecodedPacket, PacketError> {
    let count = header.count as usize;
    let planes = header.param as usize;
    let payload_len = header.payload_len as usize;
    if bytes.len() != HEADER_LEN + payload_len + TRAILER_LEN {
        return Err(PacketError::Length {
            claimed: header.payload_len.into(),
            actual: bytes.len().saturating_sub(HEADER_LEN + TRAILER_LEN) as u64,
        });
    }
    if planes == 0 {
        return Ok(DecodedPacket {
            header: *header,
            coeffs: Coeffs::Zero(count),
        });
    }
    if header.codec == Codec::Context {
        return decode_context(header, &bytes[HEADER_LEN..HEADER_LEN + payload_len], low);
    }
    if header.codec == Codec::BitPack {
        let coeffs = crate::bitpack::unpack(&bytes[HEADER_LEN..HEADER_LEN + payload_len], count)
            .map_err(|reason| PacketError::Payload {
                level: header.key.level,
                brick: header.key.brick,
                expected: count as u64,
                reason,
            })?;
        return Ok(DecodedPacket {
            header: *header,
            coeffs,
        });
    }
    let expected = count * planes;
    let fail = |reason: String| PacketError::Payload {
        level: header.key.level,
        brick: header.key.brick,
        expected: expected as u64,
        reason,
    };
    if expected > payload_len.saturating_mul(ZSTD_MAX_RATIO) {
        return Err(fail(format!(
            "{payload_len} payload bytes cannot hold that much (zstd expands at most {ZSTD_MAX_RATIO} times)"
        )));
    }
    let payload = &bytes[HEADER_LEN..HEADER_LEN + payload_len];
    // The byte planes go through one buffer per thread, reused packet
    // after packet, so that only the coefficients are allocated.
    thread_local! {
        static PLANES: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    let coeffs = PLANES.with(|buf| {
        let mut raw = buf.borrow_mut();
        crate::entropy::decompress_into(payload, expected, &mut raw).map_err(fail)?;
        let coeffs = crate::entropy::join_planes(&raw, count, planes);
        // Do not keep a large buffer alive for a small packet's sake.
        if raw.capacity() > 64 << 20 {
            *raw = Vec::new();
        }
        Ok::<_, PacketError>(coeffs)
    })?;
    Ok(DecodedPacket {
        header: *header,
        coeffs,
    })
}

fn decode_context(
    header: &PacketHeader,
    payload: &[u8],
    low: Option<DetailContext<'_>>,
) -> Result<DecodedPacket, PacketError> {
    let key = header.key;
    let count = header.count as usize;
    let comps = usize::from(header.components);
    let e = header.extent.map(|v| v as usize);
    let positions = e[0] * e[1] * e[2] * comps;
    let fail = |reason: String| PacketError::Payload {
        level: key.level,
        brick: key.brick,
        expected: count as u64,
        reason,
    };
    if positions > payload.len().saturating_mul(CTX_MAX_POSITIONS_PER_BYTE) {
        return Err(fail(format!(
            "{} payload bytes cannot code {positions} positions",
            payload.len()
        )));
    }
    let mut out = vec![0i32; count];
    match key.kind {
        PacketKind::Coarse => {
            crate::ctx::decode_coarse(e, comps, payload, &mut out).map_err(fail)?
        }
        PacketKind::Detail => {
            let DetailContext { low, model } = low.ok_or(PacketError::NeedsLowBand {
                level: key.level,
                brick: key.brick,
            })?;
            let n = e[0] * e[1] * e[2];
            if low.len() != comps || low.iter().any(|l| l.len() != n) {
                return Err(PacketError::Field {
                    field: "low band",
                    offset: 0,
                    value: low.len() as u64,
                });
            }
            let lows: Vec<&[i32]> = low.iter().map(Vec::as_slice).collect();
            let ext = header.param == 2;
            crate::ctx::decode_detail(e, header.odd_mask, &lows, payload, &mut out, model, ext)
                .map_err(fail)?;
        }
    }
    Ok(DecodedPacket {
        header: *header,
        coeffs: Coeffs::from_i32(out),
    })
}

/// Builds a packet with the codec `policy` chooses. `low` is the level-`k`
/// low band of the brick per component (needed for codec 2 on detail
/// packets; without it detail packets use codec 1); `model` the store's
/// prediction weights.
///
/// # Panics
/// When `coeffs.len()` or `low` do not match the geometry: the encoder's own
/// bug, never input data.
#[cfg(feature = "encode")]
#[allow(clippy::too_many_arguments)]
pub fn encode_packet_with(
    key: PacketKey,
    components: u8,
    odd_mask: u8,
    extent: [u32; 3],
    coeffs: &[i32],
    low: Option<&[&[i32]]>,
    model: &CtxModel,
    policy: CodecPolicy,
    zstd_level: i32,
) -> Vec<u8> {
    let e = extent.map(|v| v as usize);
    assert_eq!(
        coeffs.len(),
        components as usize * subband_total(key.kind, e, odd_mask),
        "encode_packet: coefficient count for {key}"
    );
    if policy == CodecPolicy::Fast {
        // One pass gives the group widths, and from the widest the byte
        // planes of codec 1.
        let widths = crate::bitpack::group_widths(coeffs);
        let widest = widths.iter().copied().max().unwrap_or(0);
        let planes = crate::entropy::planes_for_width(widest);
        let (planes, payload) = crate::entropy::compress_known_planes(coeffs, planes, zstd_level);
        let zstd = zstd_packet(
            key,
            components,
            odd_mask,
            extent,
            coeffs.len(),
            planes,
            &payload,
        );
        if planes == 0 {
            return zstd;
        }
        let margin = if planes >= 2 { FAST_SIZE_MARGIN } else { 1.0 };
        let fits =
            |len: usize| (HEADER_LEN + len + TRAILER_LEN) as f64 <= margin * zstd.len() as f64;
        // The packed values alone bound codec 3's size from below: sparse
        // packets, where codec 1 wins by far, are not packed at all.
        if !fits(crate::bitpack::packed_len(&widths)) {
            return zstd;
        }
        // The widths' frame gives the payload's exact length before any
        // value is packed.
        let frame = crate::bitpack::widths_frame(&widths, zstd_level);
        return if fits(crate::bitpack::payload_len(&widths, &frame)) {
            let payload = crate::bitpack::pack_with_frame(coeffs, &widths, &frame);
            assemble(
                key,
                Codec::BitPack,
                components,
                odd_mask,
                1,
                extent,
                coeffs.len(),
                &payload,
            )
        } else {
            zstd
        };
    }
    let ctx_ok = key.kind == PacketKind::Coarse || low.is_some();
    let policy = if ctx_ok { policy } else { CodecPolicy::Zstd };
    if coeffs.iter().all(|&c| c == 0) || policy == CodecPolicy::Zstd {
        return encode_packet(key, components, odd_mask, extent, coeffs, zstd_level);
    }
    let param = match key.kind {
        PacketKind::Coarse => 1,
        PacketKind::Detail => crate::ctx::detail_param(model),
    };
    let payload = match key.kind {
        PacketKind::Coarse => crate::ctx::encode_coarse(e, components as usize, coeffs),
        PacketKind::Detail => {
            let low = low.expect("checked");
            assert_eq!(
                low.len(),
                components as usize,
                "encode_packet: low band components"
            );
            crate::ctx::encode_detail(e, odd_mask, low, coeffs, model)
        }
    };
    let positions = e[0] * e[1] * e[2] * components as usize;
    let ctx_fits = positions <= payload.len() * CTX_MAX_POSITIONS_PER_BYTE;
    let ctx = ctx_fits.then(|| {
        assemble(
            key,
            Codec::Context,
            components,
            odd_mask,
            param,
            extent,
            coeffs.len(),
            &payload,
        )
    });
    match (policy, ctx) {
        (CodecPolicy::Context, Some(p)) => p,
        (CodecPolicy::Smallest, Some(p)) => {
            // Trials of rising cost, each only where codec 1 can still win:
            // zstd-1 first, zstd-6 where that comes within 25 % of codec
            // 2, the configured level (above 6) where zstd-6 comes within
            // 12 %; the smallest codec-1 packet is kept. (On
            // the volumes of `make bench` the configured level 19 was at
            // least 0.92 × zstd-1 and 0.94 × zstd-6; zstd-19 costs about
            // 15 times zstd-6, and was a fifth of the encode time when
            // every packet within 25 % got it.)
            let stages: &[(i32, f64)] = match zstd_level {
                ..=1 => &[],
                2..=6 => &[(zstd_level, 1.25)],
                _ => &[(6, 1.25), (zstd_level, 1.12)],
            };
            // The byte planes are split once for all the trials; a
            // packet's length is its payload's plus a fixed frame.
            let frame = HEADER_LEN + TRAILER_LEN;
            let (planes, payload) = crate::entropy::with_planes(coeffs, |planes, bytes| {
                if planes == 0 {
                    return (0, Vec::new());
                }
                let mut z = crate::entropy::zstd_compress(bytes, 1);
                for &(level, margin) in stages {
                    if (z.len() + frame) as f64 >= margin * p.len() as f64 {
                        break;
                    }
                    let better = crate::entropy::zstd_compress(bytes, level);
                    if better.len() < z.len() {
                        z = better;
                    }
                }
                (planes, z)
            });
            if payload.len() + frame < p.len() {
                zstd_packet(
                    key,
                    components,
                    odd_mask,
                    extent,
                    coeffs.len(),
                    planes,
                    &payload,
                )
            } else {
                p
            }
        }
        _ => encode_packet(key, components, odd_mask, extent, coeffs, zstd_level),
    }
}

#[cfg(feature = "encode")]
#[allow(clippy::too_many_arguments)]
fn assemble(
    key: PacketKey,
    codec: Codec,
    components: u8,
    odd_mask: u8,
    param: u8,
    extent: [u32; 3],
    count: usize,
    payload: &[u8],
) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len() + TRAILER_LEN);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&[
        VERSION,
        key.kind.code(),
        codec.id(),
        components,
        key.level as u8,
        odd_mask,
        param,
        0,
    ]);
    for v in key.brick.iter().chain(extent.iter()) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&(count as u32).to_le_bytes());
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(payload);
    let crc = crc32c::crc32c(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// Builds a codec-1 packet from its coefficients in payload order.
///
/// # Panics
/// When `coeffs.len()` does not match the geometry (`extent`, `odd_mask`,
/// `components`): the encoder's own bug, never input data.
#[cfg(feature = "encode")]
pub fn encode_packet(
    key: PacketKey,
    components: u8,
    odd_mask: u8,
    extent: [u32; 3],
    coeffs: &[i32],
    zstd_level: i32,
) -> Vec<u8> {
    let e = extent.map(|v| v as usize);
    assert_eq!(
        coeffs.len(),
        components as usize * subband_total(key.kind, e, odd_mask),
        "encode_packet: coefficient count for {key}"
    );
    let (planes, payload) = crate::entropy::compress_planes(coeffs, zstd_level);
    zstd_packet(
        key,
        components,
        odd_mask,
        extent,
        coeffs.len(),
        planes,
        &payload,
    )
}

/// A codec-1 packet around a payload of `planes` byte planes.
#[cfg(feature = "encode")]
fn zstd_packet(
    key: PacketKey,
    components: u8,
    odd_mask: u8,
    extent: [u32; 3],
    count: usize,
    planes: u8,
    payload: &[u8],
) -> Vec<u8> {
    let codec = Codec::ZstdPlanes;
    assemble(
        key, codec, components, odd_mask, planes, extent, count, payload,
    )
}

#[cfg(all(test, feature = "encode"))]
mod tests {
    use super::*;

    fn sample() -> Vec<u8> {
        let key = PacketKey {
            kind: PacketKind::Detail,
            level: 2,
            brick: [1, 0, 3],
        };
        let n = subband_total(PacketKind::Detail, [3, 2, 2], 0b001);
        let coeffs: Vec<i32> = (0..n as i32).map(|i| (i * 7919 % 601) - 300).collect();
        encode_packet(key, 1, 0b001, [3, 2, 2], &coeffs, 3)
    }

    #[test]
    fn round_trip() {
        let p = sample();
        let h = PacketHeader::parse(&p).unwrap();
        let a = decode_payload(&h, &p).unwrap();
        let n = a.coeffs.len() as i32;
        assert_eq!(
            a.coeffs.to_vec(),
            (0..n).map(|i| (i * 7919 % 601) - 300).collect::<Vec<_>>()
        );
    }

    #[test]
    fn coefficients_take_the_narrowest_width() {
        let cases: [(Vec<i32>, usize); 5] = [
            (vec![0, 0, 0], 0),
            (vec![-128, 0, 127], 1),
            (vec![-128, 128], 2),
            (vec![-32768, 32767], 2),
            (vec![-32769, 5], 4),
        ];
        for (v, width) in cases {
            let c = Coeffs::from_i32(v.clone());
            assert_eq!(c.heap_bytes(), width * v.len(), "{v:?}");
            assert_eq!(c.to_vec(), v);
            let mut part = vec![7; 1];
            c.copy_to(1, &mut part);
            assert_eq!(part[0], v[1]);
        }
    }

    #[test]
    fn zero_packets_have_no_payload() {
        let key = PacketKey {
            kind: PacketKind::Coarse,
            level: 1,
            brick: [0; 3],
        };
        let p = encode_packet(key, 2, 0, [2, 2, 2], &[0; 16], 3);
        assert_eq!(p.len(), HEADER_LEN + TRAILER_LEN);
        let d = decode_packet(&p).unwrap();
        assert_eq!(d.coeffs, Coeffs::Zero(16));
    }

    #[test]
    fn every_flipped_byte_is_an_error() {
        let p = sample();
        for i in 0..p.len() {
            for bit in [1u8, 0x80] {
                let mut q = p.clone();
                q[i] ^= bit;
                assert!(decode_packet(&q).is_err(), "byte {i} bit {bit}");
            }
        }
        for cut in 0..p.len() {
            assert!(decode_packet(&p[..cut]).is_err());
        }
    }

    #[test]
    fn unknown_codecs_are_named() {
        let mut p = sample();
        p[6] = 4;
        assert_eq!(decode_packet(&p), Err(PacketError::UnsupportedCodec(4)));
    }

    fn sample_ctx(kind: PacketKind) -> (Vec<u8>, Vec<i32>, Vec<Vec<i32>>) {
        sample_ctx_with(kind, &CtxModel::default())
    }

    /// A codec-2 packet of `kind` coded with `model`, its coefficients and
    /// low band.
    fn sample_ctx_with(kind: PacketKind, model: &CtxModel) -> (Vec<u8>, Vec<i32>, Vec<Vec<i32>>) {
        let key = PacketKey {
            kind,
            level: 2,
            brick: [1, 0, 3],
        };
        let (e, odd) = (
            [3usize, 2, 2],
            if kind == PacketKind::Detail { 0b001 } else { 0 },
        );
        let n = subband_total(kind, e, odd);
        let coeffs: Vec<i32> = (0..n as i32).map(|i| (i * 7919 % 601) - 300).collect();
        let low = vec![(0..12).map(|i| i * 3).collect::<Vec<i32>>()];
        let lows: Vec<&[i32]> = low.iter().map(Vec::as_slice).collect();
        let p = encode_packet_with(
            key,
            1,
            odd,
            [3, 2, 2],
            &coeffs,
            Some(&lows),
            model,
            CodecPolicy::Context,
            3,
        );
        (p, coeffs, low)
    }

    #[test]
    fn codec_two_round_trips_and_needs_its_low_band() {
        for kind in [PacketKind::Detail, PacketKind::Coarse] {
            let (p, coeffs, low) = sample_ctx(kind);
            let h = PacketHeader::parse(&p).unwrap();
            assert_eq!(h.codec, Codec::Context);
            assert_eq!(h.needs_low_band(), kind == PacketKind::Detail);
            let model = CtxModel::default();
            let ctx = |low| Some(DetailContext { low, model: &model });
            let d = decode_payload_low(&h, &p, ctx(&low)).unwrap();
            assert_eq!(d.coeffs.to_vec(), coeffs);
            if kind == PacketKind::Detail {
                assert!(matches!(
                    decode_packet(&p),
                    Err(PacketError::NeedsLowBand { level: 2, .. })
                ));
                let short = [vec![0; 11]];
                let with_short = Some(DetailContext {
                    low: &short,
                    model: &model,
                });
                assert!(decode_payload_low(&h, &p, with_short).is_err());
            } else {
                assert_eq!(decode_packet(&p).unwrap().coeffs.to_vec(), coeffs);
            }
            for i in 0..p.len() {
                let mut q = p.clone();
                q[i] ^= 0x10;
                if let Ok(h) = PacketHeader::parse(&q) {
                    let _ = decode_payload_low(&h, &q, ctx(&low));
                }
            }
        }
    }

    #[test]
    fn parameter_one_packets_keep_their_meaning() {
        // A store written before the extended prediction: parameter-1
        // detail packets, decoded with today's model (which has extended
        // weights) exactly as before.
        let plain = CtxModel::new(crate::ctx::PRED_W, crate::ctx::MAG_W).unwrap();
        let today = CtxModel::default();
        assert!(today.has_ext() && !plain.has_ext());
        let (old, coeffs, low) = sample_ctx_with(PacketKind::Detail, &plain);
        let (new, _, _) = sample_ctx_with(PacketKind::Detail, &today);
        let (h_old, h_new) = (
            PacketHeader::parse(&old).unwrap(),
            PacketHeader::parse(&new).unwrap(),
        );
        assert_eq!((h_old.param, h_new.param), (1, 2));
        for (p, h) in [(&old, &h_old), (&new, &h_new)] {
            let ctx = Some(DetailContext {
                low: &low,
                model: &today,
            });
            assert_eq!(
                decode_payload_low(h, p, ctx).unwrap().coeffs.to_vec(),
                coeffs
            );
        }
        // Parameter 2 is for detail packets only.
        let (mut coarse, _, _) = sample_ctx(PacketKind::Coarse);
        coarse[10] = 2;
        let body = coarse.len() - TRAILER_LEN;
        let crc = crc32c::crc32c(&coarse[..body]);
        coarse[body..].copy_from_slice(&crc.to_le_bytes());
        assert!(matches!(
            PacketHeader::parse(&coarse),
            Err(PacketError::Field {
                field: "codec parameter",
                ..
            })
        ));
    }

    /// The fast policy: codec 3 on dense 16-bit detail (smaller there and
    /// several times faster to decode), codec 1 where zstd wins by more
    /// than the margin (sparse detail) and for empty packets.
    #[test]
    fn fast_policy_packs_dense_detail_and_leaves_sparse_to_zstd() {
        let key = PacketKey {
            kind: PacketKind::Detail,
            level: 1,
            brick: [0, 0, 0],
        };
        let e = [16u32, 16, 16];
        let n = subband_total(PacketKind::Detail, e.map(|v| v as usize), 0);
        let mut rng = 0x2545_f491_4f6c_dd1du64;
        let mut noise = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            rng
        };
        let dense: Vec<i32> = (0..n).map(|_| (noise() % 3000) as i32 - 1500).collect();
        let sparse: Vec<i32> = (0..n)
            .map(|i| {
                if i % 97 == 0 {
                    (noise() % 600) as i32 - 300
                } else {
                    0
                }
            })
            .collect();
        let zero = vec![0i32; n];
        let model = CtxModel::default();
        for (coeffs, want, param) in [
            (&dense, Codec::BitPack, 1),
            (&sparse, Codec::ZstdPlanes, 2),
            (&zero, Codec::ZstdPlanes, 0),
        ] {
            let p = encode_packet_with(key, 1, 0, e, coeffs, None, &model, CodecPolicy::Fast, 3);
            let d = decode_packet(&p).unwrap();
            assert_eq!((d.header.codec, d.header.param), (want, param));
            assert_eq!(&d.coeffs.to_vec(), coeffs);
            let zstd = encode_packet(key, 1, 0, e, coeffs, 3);
            let limit = if zstd[10] >= 2 { FAST_SIZE_MARGIN } else { 1.0 };
            assert!(p.len() as f64 <= limit * zstd.len() as f64);
        }
        // Dense 12-bit noise packs to about 12 bits a value, below zstd.
        let packed = encode_packet_with(key, 1, 0, e, &dense, None, &model, CodecPolicy::Fast, 3);
        assert!(packed.len() < encode_packet(key, 1, 0, e, &dense, 3).len());
    }
}
