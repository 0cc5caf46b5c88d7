//! Codec 3 (`bitpack-g8`): the fast tier's coder for dense detail.
//!
//! Zigzagged coefficients in groups of eight, each group at the bit width
//! of its largest value, the widths in one zstd frame (docs/codec.md §5).
//! On noisy 16-bit detail, where zstd's matches find nothing and its
//! Huffman literals are most of a codec-1 decode, this is as small as codec
//! 1 and unpacks several times faster: eight values are one load, one byte
//! shuffle, one shift per lane and a mask (AVX2, chosen at run time, or
//! WASM's 128-bit SIMD; a scalar loop elsewhere).

use crate::entropy::unzigzag;
use crate::packet::Coeffs;

/// Coefficients per group.
pub const GROUP: usize = 8;
/// The largest width of a group (a zigzagged `i32`).
pub const MAX_WIDTH: u8 = 32;

/// Bytes of the length field that opens the payload.
const WIDTHS_LEN_BYTES: usize = 4;

/// The bit width of each group of eight of `coeffs` (zigzagged).
#[cfg(feature = "encode")]
pub fn group_widths(coeffs: &[i32]) -> Vec<u8> {
    use crate::entropy::zigzag;
    let width = |g: &[i32]| (32 - g.iter().fold(0, |a, &c| a | zigzag(c)).leading_zeros()) as u8;
    let groups = coeffs.chunks_exact(GROUP);
    let tail = groups.remainder();
    let mut widths: Vec<u8> = groups.map(width).collect();
    if !tail.is_empty() {
        widths.push(width(tail));
    }
    widths
}

/// Bytes of packed values for these widths: a lower bound of the payload,
/// known before packing (and what a payload's widths must account for).
pub fn packed_len(widths: &[u8]) -> usize {
    widths.iter().map(|&w| usize::from(w)).sum()
}

/// Codes `coeffs` (at least one not zero): the payload of a codec-3 packet.
#[cfg(feature = "encode")]
pub fn pack(coeffs: &[i32], zstd_level: i32) -> Vec<u8> {
    pack_with_widths(coeffs, &group_widths(coeffs), zstd_level)
}

/// [`pack`] with the group widths already known ([`group_widths`]).
#[cfg(feature = "encode")]
pub fn pack_with_widths(coeffs: &[i32], widths: &[u8], zstd_level: i32) -> Vec<u8> {
    pack_with_frame(coeffs, widths, &widths_frame(widths, zstd_level))
}

/// The zstd frame of a packet's group widths, as the payload holds it.
#[cfg(feature = "encode")]
pub fn widths_frame(widths: &[u8], zstd_level: i32) -> Vec<u8> {
    crate::entropy::zstd_compress(widths, zstd_level)
}

/// The payload's length for these widths and their frame: known before
/// any value is packed.
#[cfg(feature = "encode")]
pub fn payload_len(widths: &[u8], frame: &[u8]) -> usize {
    WIDTHS_LEN_BYTES + frame.len() + packed_len(widths)
}

/// The payload of `coeffs`, given their widths and the widths' frame.
#[cfg(feature = "encode")]
pub fn pack_with_frame(coeffs: &[i32], widths: &[u8], frame: &[u8]) -> Vec<u8> {
    use crate::entropy::zigzag;
    debug_assert_eq!(widths.len(), coeffs.len().div_ceil(GROUP));
    let mut bits = Vec::with_capacity(packed_len(widths));
    for (g, &w) in coeffs.chunks(GROUP).zip(widths) {
        let w = usize::from(w);
        if w <= 16 {
            // Eight values of at most 16 bits fit one u128.
            let mut acc = 0u128;
            for (j, &c) in g.iter().enumerate() {
                acc |= u128::from(zigzag(c)) << (j * w);
            }
            bits.extend_from_slice(&acc.to_le_bytes()[..w]);
            continue;
        }
        let mut acc = [0u64; 4];
        for (j, &c) in g.iter().enumerate() {
            let v = u64::from(zigzag(c));
            let bit = j * w;
            acc[bit / 64] |= v << (bit % 64);
            if bit % 64 + w > 64 {
                acc[bit / 64 + 1] |= v >> (64 - bit % 64);
            }
        }
        let mut bytes = [0u8; 32];
        for (d, a) in bytes.chunks_exact_mut(8).zip(acc) {
            d.copy_from_slice(&a.to_le_bytes());
        }
        bits.extend_from_slice(&bytes[..w]);
    }
    let mut out = Vec::with_capacity(WIDTHS_LEN_BYTES + frame.len() + bits.len());
    out.extend_from_slice(&(frame.len() as u32).to_le_bytes());
    out.extend_from_slice(frame);
    out.extend_from_slice(&bits);
    out
}

/// Decodes the payload of a codec-3 packet of `count` coefficients. Every
/// length is checked against the bytes present before anything is
/// allocated beyond `count` coefficients (which the caller has bounded).
pub fn unpack(payload: &[u8], count: usize) -> Result<Coeffs, String> {
    let groups = count.div_ceil(GROUP);
    let len_field: [u8; WIDTHS_LEN_BYTES] = payload
        .get(..WIDTHS_LEN_BYTES)
        .and_then(|b| b.try_into().ok())
        .ok_or("payload shorter than its widths length field")?;
    let frame_len = u32::from_le_bytes(len_field) as usize;
    let rest = &payload[WIDTHS_LEN_BYTES..];
    if frame_len > rest.len() {
        return Err(format!(
            "widths frame of {frame_len} bytes, but only {} payload bytes follow",
            rest.len()
        ));
    }
    let (frame, bits) = rest.split_at(frame_len);
    if groups > frame_len.saturating_mul(crate::packet::ZSTD_MAX_RATIO) {
        return Err(format!(
            "a widths frame of {frame_len} bytes cannot hold {groups} widths"
        ));
    }
    let mut widths = Vec::new();
    crate::entropy::decompress_into(frame, groups, &mut widths)?;
    // Two plain passes (the compiler vectorises them) rather than one
    // with an early return.
    let widest = widths.iter().copied().max().unwrap_or(0);
    if widest > MAX_WIDTH {
        return Err(format!("group width {widest} above {MAX_WIDTH}"));
    }
    let total = packed_len(&widths);
    if total != bits.len() {
        return Err(format!(
            "the widths need {total} bytes of packed values, the payload has {}",
            bits.len()
        ));
    }
    let coeffs = match widest {
        0 => Coeffs::Zero(count),
        // A zigzag value of 8 bits is a coefficient in -128..=127, of 16
        // bits one in i16.
        1..=16 => {
            // Written once, not zeroed first.
            let mut out = Vec::with_capacity(groups * GROUP);
            unpack_narrow(&widths, bits, &mut out);
            check_padding(&out[count..])?;
            out.truncate(count);
            if widest <= 8 {
                Coeffs::I8(out.into_iter().map(|c| c as i8).collect())
            } else {
                Coeffs::I16(out)
            }
        }
        _ => {
            let mut out = vec![0i32; groups * GROUP];
            let mut off = 0;
            for (g, &w) in out.chunks_exact_mut(GROUP).zip(&widths) {
                let z = group_wide(bits, off, w);
                for (d, v) in g.iter_mut().zip(z) {
                    *d = unzigzag(v);
                }
                off += usize::from(w);
            }
            check_padding(&out[count..])?;
            out.truncate(count);
            Coeffs::I32(out)
        }
    };
    Ok(coeffs)
}

/// The positions after the last coefficient are coded as zeros.
fn check_padding<T: Copy + Default + PartialEq>(tail: &[T]) -> Result<(), String> {
    if tail.iter().any(|&v| v != T::default()) {
        return Err("non-zero padding after the last coefficient".into());
    }
    Ok(())
}

/// The eight zigzag values of the group at byte `off` of width `w` (any
/// width up to 32; the group must lie within `bits`).
fn group_wide(bits: &[u8], off: usize, w: u8) -> [u32; GROUP] {
    let w = usize::from(w);
    // 32 bytes of group and 8 of slack for the last value's window.
    let mut padded = [0u8; 40];
    padded[..w].copy_from_slice(&bits[off..off + w]);
    let mask = if w == 32 { u32::MAX } else { (1u32 << w) - 1 };
    std::array::from_fn(|j| {
        let bit = j * w;
        let window: [u8; 8] = padded[bit / 8..bit / 8 + 8].try_into().expect("8 bytes");
        (u64::from_le_bytes(window) >> (bit % 8)) as u32 & mask
    })
}

/// Appends the `8 · widths.len()` values of groups of width at most 16 to
/// `out`, with AVX2 where the CPU has it.
fn unpack_narrow(widths: &[u8], bits: &[u8], out: &mut Vec<i16>) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            #[allow(unsafe_code)]
            unsafe {
                avx2::unpack(widths, bits, out)
            };
            return;
        }
    }
    #[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
    {
        simd128::unpack(widths, bits, out);
        return;
    }
    #[allow(unreachable_code)]
    unpack_narrow_scalar(widths, bits, out, 0, 0);
}

/// The scalar unpacking of groups `first..` starting at byte `off`,
/// appended to `out`.
fn unpack_narrow_scalar(
    widths: &[u8],
    bits: &[u8],
    out: &mut Vec<i16>,
    first: usize,
    mut off: usize,
) {
    out.reserve(widths.len().saturating_sub(first) * GROUP);
    for &w in &widths[first.min(widths.len())..] {
        let z = if off + 16 <= bits.len() {
            // One 128-bit window holds the whole group (8 · 16 bits).
            let window: [u8; 16] = bits[off..off + 16].try_into().expect("16 bytes");
            let a = u128::from_le_bytes(window);
            let mask = (1u32 << w) - 1;
            std::array::from_fn(|j| (a >> (j * usize::from(w))) as u32 & mask)
        } else {
            group_wide(bits, off, w)
        };
        out.extend(z.map(|v| unzigzag(v) as i16));
        off += usize::from(w);
    }
}

/// Per width: the byte shuffle that gives each 32-bit lane the three
/// bytes its value starts in (values 0–3 from bytes 0–15, values 4–7 from
/// bytes 16–31, each half indexing the same 16 group bytes), the right
/// shift that aligns it, the same shift as a multiplier (`2^(7 − shift)`,
/// then a right shift by 7: WASM SIMD shifts every lane alike), and the
/// mask.
#[cfg(any(
    target_arch = "x86_64",
    all(target_arch = "wasm32", target_feature = "simd128")
))]
struct Tables {
    shuffle: [[u8; 32]; 17],
    #[cfg(target_arch = "x86_64")]
    shift: [[u32; 8]; 17],
    #[cfg(target_arch = "wasm32")]
    mul: [[u32; 8]; 17],
    mask: [u32; 17],
}

#[cfg(any(
    target_arch = "x86_64",
    all(target_arch = "wasm32", target_feature = "simd128")
))]
static TABLES: Tables = {
    let mut t = Tables {
        shuffle: [[0x80; 32]; 17],
        #[cfg(target_arch = "x86_64")]
        shift: [[0; 8]; 17],
        #[cfg(target_arch = "wasm32")]
        mul: [[0; 8]; 17],
        mask: [0; 17],
    };
    let mut w = 0;
    while w <= 16 {
        t.mask[w] = if w == 0 { 0 } else { (1u32 << w) - 1 };
        let mut j = 0;
        while j < 8 {
            let bit = j * w;
            #[cfg(target_arch = "x86_64")]
            {
                t.shift[w][j] = (bit % 8) as u32;
            }
            #[cfg(target_arch = "wasm32")]
            {
                t.mul[w][j] = 1 << (7 - bit % 8);
            }
            let lane = if j < 4 { j * 4 } else { 16 + (j - 4) * 4 };
            let mut k = 0;
            while k < 3 {
                // Bytes past the 16th are never part of the value
                // (bit / 8 + 2 > 15 only where the value ends sooner).
                let b = bit / 8 + k;
                t.shuffle[w][lane + k] = if b < 16 { b as u8 } else { 0x80 };
                k += 1;
            }
            j += 1;
        }
        w += 1;
    }
    t
};

#[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
#[allow(unsafe_code)]
mod simd128 {
    use super::{GROUP, TABLES};
    use std::arch::wasm32::*;

    /// Appends every group of width at most 16 to `out` with 128-bit WASM
    /// SIMD, one group at a time (the caller checked the widths and that
    /// they sum to `bits.len()`).
    pub(super) fn unpack(widths: &[u8], bits: &[u8], out: &mut Vec<i16>) {
        out.reserve(widths.len() * GROUP);
        let start = out.len();
        let one = u32x4_splat(1);
        let zero = u32x4_splat(0);
        let mut off = 0usize;
        let mut g = 0usize;
        // While the group's 16-byte window lies in `bits`.
        while g < widths.len() && off + 16 <= bits.len() {
            let w = usize::from(widths[g]);
            let window = &bits[off..off + 16];
            // SAFETY: `window` is 16 readable bytes (bounds-checked slice)
            // and the table rows are 32 and 8·4 bytes; v128 loads need no
            // alignment.
            let (v, lo, hi, mul_lo, mul_hi) = unsafe {
                (
                    v128_load(window.as_ptr().cast()),
                    v128_load(TABLES.shuffle[w].as_ptr().cast()),
                    v128_load(TABLES.shuffle[w][16..].as_ptr().cast()),
                    v128_load(TABLES.mul[w].as_ptr().cast()),
                    v128_load(TABLES.mul[w][4..].as_ptr().cast()),
                )
            };
            let mask = u32x4_splat(TABLES.mask[w]);
            let lane = |shuffle: v128, mul: v128| {
                // Three bytes per lane (< 2^24), times 2^(7 - shift) < 2^31.
                let x = i32x4_mul(i8x16_swizzle(v, shuffle), mul);
                let x = v128_and(u32x4_shr(x, 7), mask);
                // Unzigzag: (z >> 1) ^ -(z & 1).
                v128_xor(u32x4_shr(x, 1), i32x4_sub(zero, v128_and(x, one)))
            };
            // Saturation never bites: the values fit i16.
            let packed = i16x8_narrow_i32x4(lane(lo, mul_lo), lane(hi, mul_hi));
            let dst = &mut out.spare_capacity_mut()[g * GROUP..(g + 1) * GROUP];
            // SAFETY: `dst` is 8 i16 of reserved capacity (bounds-checked
            // slice); v128 stores need no alignment.
            unsafe { v128_store(dst.as_mut_ptr().cast(), packed) };
            off += w;
            g += 1;
        }
        // SAFETY: the loop wrote values `start .. start + 8 · g`, all
        // within the reserved capacity.
        unsafe { out.set_len(start + g * GROUP) };
        super::unpack_narrow_scalar(widths, bits, out, g, off);
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use super::{GROUP, TABLES};
    use std::arch::x86_64::*;

    /// Appends every group of width at most 16 to `out` (the caller
    /// checked the widths and that they sum to `bits.len()`).
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn unpack(widths: &[u8], bits: &[u8], out: &mut Vec<i16>) {
        out.reserve(widths.len() * GROUP);
        let start = out.len();
        let one = _mm256_set1_epi32(1);
        let zero = _mm256_setzero_si256();
        let mut off = 0usize;
        let mut g = 0usize;
        // Two groups at a time, while both 16-byte windows lie in `bits`.
        while g + 2 <= widths.len() && off + usize::from(widths[g]) + 16 <= bits.len() {
            let mut lanes = [zero; 2];
            for (h, lane) in lanes.iter_mut().enumerate() {
                let w = usize::from(widths[g + h]);
                let window = &bits[off..off + 16];
                // SAFETY: `window` is 16 readable bytes (bounds-checked
                // slice); the table rows are 32 and 8·4 bytes; unaligned
                // loads.
                let (v, shuffle, shift) = unsafe {
                    (
                        _mm256_broadcastsi128_si256(_mm_loadu_si128(window.as_ptr().cast())),
                        _mm256_loadu_si256(TABLES.shuffle[w].as_ptr().cast()),
                        _mm256_loadu_si256(TABLES.shift[w].as_ptr().cast()),
                    )
                };
                let x = _mm256_shuffle_epi8(v, shuffle);
                let x = _mm256_srlv_epi32(x, shift);
                let x = _mm256_and_si256(x, _mm256_set1_epi32(TABLES.mask[w] as i32));
                // Unzigzag: (z >> 1) ^ -(z & 1).
                *lane = _mm256_xor_si256(
                    _mm256_srli_epi32(x, 1),
                    _mm256_sub_epi32(zero, _mm256_and_si256(x, one)),
                );
                off += w;
            }
            // Saturation never bites: the values fit i16.
            let packed =
                _mm256_permute4x64_epi64(_mm256_packs_epi32(lanes[0], lanes[1]), 0b11_01_10_00);
            let dst = &mut out.spare_capacity_mut()[g * GROUP..(g + 2) * GROUP];
            // SAFETY: `dst` is 16 i16 of reserved capacity (bounds-checked
            // slice); unaligned store.
            unsafe { _mm256_storeu_si256(dst.as_mut_ptr().cast(), packed) };
            g += 2;
        }
        // SAFETY: the loop wrote values `start .. start + 8 · g` (each pair
        // of groups stored 16), all within the reserved capacity.
        unsafe { out.set_len(start + g * GROUP) };
        super::unpack_narrow_scalar(widths, bits, out, g, off);
    }
}

#[cfg(all(test, feature = "encode"))]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn round_trip(c: &[i32]) -> Vec<i32> {
        unpack(&pack(c, 3), c.len()).expect("decodes").to_vec()
    }

    #[test]
    fn every_width_round_trips() {
        for w in 1..=32u32 {
            let top = if w == 32 { u32::MAX } else { (1u32 << w) - 1 };
            // Values whose zigzag spans the width: ±(top / 2).
            let c: Vec<i32> = (0..77)
                .map(|i| unzigzag(top - (i as u32 % 5).min(top)))
                .collect();
            assert_eq!(round_trip(&c), c, "width {w}");
        }
    }

    #[test]
    fn the_output_is_the_narrowest_type() {
        let p = |c: &[i32]| unpack(&pack(c, 3), c.len()).expect("decodes");
        assert!(matches!(p(&[1, -128, 127]), Coeffs::I8(_)));
        assert!(matches!(p(&[1, -129, 5]), Coeffs::I16(_)));
        assert!(matches!(p(&[i16::MIN.into(), 0]), Coeffs::I16(_)));
        assert!(matches!(p(&[i32::from(i16::MAX) + 1]), Coeffs::I32(_)));
    }

    #[test]
    fn the_vector_and_scalar_paths_agree() {
        // Mixed widths over many groups, so that the AVX2 loop (where
        // present) and the scalar tail both run.
        let c: Vec<i32> = (0..4099i32)
            .map(|i| ((i * 7919) % 4001 - 2000) >> (i / 8 % 12))
            .collect();
        let payload = pack(&c, 3);
        let frame_len = u32::from_le_bytes(payload[..4].try_into().unwrap()) as usize;
        let widths = zstd::bulk::decompress(&payload[4..4 + frame_len], 1 << 20).unwrap();
        let bits = &payload[4 + frame_len..];
        let mut scalar = Vec::new();
        unpack_narrow_scalar(&widths, bits, &mut scalar, 0, 0);
        let mut chosen = Vec::new();
        unpack_narrow(&widths, bits, &mut chosen);
        assert_eq!(scalar.len(), widths.len() * GROUP);
        assert_eq!(scalar, chosen);
        assert_eq!(
            scalar[..c.len()]
                .iter()
                .map(|&v| i32::from(v))
                .collect::<Vec<_>>(),
            c
        );
    }

    #[test]
    fn damaged_payloads_are_errors() {
        let c: Vec<i32> = (0..100).map(|i| i * 37 % 300 - 150).collect();
        let good = pack(&c, 3);
        assert!(unpack(&good[..good.len() - 1], c.len()).is_err());
        let mut long = good.clone();
        long.push(0);
        assert!(unpack(&long, c.len()).is_err());
        assert!(unpack(&good[..3], c.len()).is_err());
        let mut big_len = good.clone();
        big_len[..4].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(unpack(&big_len, c.len()).is_err());
        // A count the widths do not describe.
        assert!(unpack(&good, c.len() + 8).is_err());
        // Non-zero padding: 100 coefficients leave four padding positions
        // in the last group; code 104 with a non-zero last one.
        let mut padded = c.clone();
        padded.extend([0, 0, 0, 9]);
        assert!(unpack(&pack(&padded, 3), c.len()).is_err());
    }

    proptest! {
        #[test]
        fn random_coefficients_round_trip(
            c in prop::collection::vec(any::<i32>(), 1..600),
            shift in 0u32..32,
        ) {
            let c: Vec<i32> = c.into_iter().map(|v| v >> shift).collect();
            prop_assert_eq!(round_trip(&c), c);
        }

        /// The fast policy skips packing where the packed values alone
        /// are too many bytes: they must bound the payload from below.
        #[test]
        fn the_packed_values_bound_the_payload(
            c in prop::collection::vec(any::<i32>(), 1..600),
            shift in 0u32..32,
        ) {
            let c: Vec<i32> = c.into_iter().map(|v| v >> shift).collect();
            let widths = group_widths(&c);
            let payload = pack(&c, 3);
            prop_assert_eq!(&payload, &pack_with_widths(&c, &widths, 3));
            prop_assert!(packed_len(&widths) + WIDTHS_LEN_BYTES < payload.len());
        }

        #[test]
        fn arbitrary_payloads_never_panic(
            bytes in prop::collection::vec(any::<u8>(), 0..300),
            count in 0usize..2000,
        ) {
            let _ = unpack(&bytes, count);
        }
    }
}
