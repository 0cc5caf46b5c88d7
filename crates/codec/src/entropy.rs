//! Entropy coding v1 (codec id 1): zigzag, byte-plane split, one zstd frame.
//!
//! Each coefficient `v` becomes `z = (v << 1) ^ (v >> 31)` (zigzag, as a
//! `u32`). With `p` = the number of bytes the largest `z` of the packet
//! needs (0 when all are zero), the payload is one zstd frame of `p * n`
//! bytes: byte 0 of every `z`, then byte 1 of every `z`, and so on. The
//! frame must record its content size. Both directions use the zstd C
//! library, natively and in the WASM build (compiled for wasm32 by clang),
//! so that the browser accepts and decodes exactly what the server does.

use crate::packet::Coeffs;

/// Zigzag: small magnitudes to small unsigned values.
#[inline(always)]
pub fn zigzag(v: i32) -> u32 {
    ((v << 1) ^ (v >> 31)) as u32
}

/// Inverse of [`zigzag`].
#[inline(always)]
pub fn unzigzag(z: u32) -> i32 {
    ((z >> 1) as i32) ^ -((z & 1) as i32)
}

/// Byte planes needed for the largest zigzag value `max`.
pub fn planes_for(max: u32) -> u8 {
    planes_for_width((u32::BITS - max.leading_zeros()) as u8)
}

/// Byte planes needed for values of `width` bits (0 to 32).
pub fn planes_for_width(width: u8) -> u8 {
    width.div_ceil(8)
}

/// Splits zigzag values into `planes` byte planes.
pub fn split_planes(coeffs: &[i32], planes: u8, out: &mut Vec<u8>) {
    let n = coeffs.len();
    out.clear();
    out.resize(n * planes as usize, 0);
    match planes {
        0 => {}
        1 => out
            .iter_mut()
            .zip(coeffs)
            .for_each(|(o, &c)| *o = zigzag(c) as u8),
        2 => {
            let (p0, p1) = out.split_at_mut(n);
            for ((a, b), &c) in p0.iter_mut().zip(p1.iter_mut()).zip(coeffs) {
                let z = zigzag(c);
                *a = z as u8;
                *b = (z >> 8) as u8;
            }
        }
        _ => {
            for (i, &c) in coeffs.iter().enumerate() {
                let z = zigzag(c);
                for p in 0..planes as usize {
                    out[p * n + i] = (z >> (8 * p)) as u8;
                }
            }
        }
    }
}

/// Joins `planes` byte planes of `count` values back into coefficients.
/// `raw.len()` must be `count * planes`. Compiled for AVX2 too, chosen at
/// run time.
#[multiversion::multiversion(targets("x86_64+avx2"))]
pub fn join_planes(raw: &[u8], count: usize, planes: usize) -> Coeffs {
    debug_assert_eq!(raw.len(), count * planes);
    match planes {
        0 => Coeffs::Zero(count),
        // A zigzag value below 256 is a coefficient in -128..=127.
        1 => Coeffs::I8(
            raw[..count]
                .iter()
                .map(|&b| unzigzag(b.into()) as i8)
                .collect(),
        ),
        2 => {
            let (p0, p1) = raw.split_at(count);
            Coeffs::I16(
                p0.iter()
                    .zip(&p1[..count])
                    .map(|(&a, &b)| unzigzag(u32::from(a) | u32::from(b) << 8) as i16)
                    .collect(),
            )
        }
        _ => {
            let mut out = vec![0i32; count];
            for p in 0..planes {
                let plane = &raw[p * count..(p + 1) * count];
                for (o, &b) in out.iter_mut().zip(plane) {
                    *o |= i32::from(b) << (8 * p);
                }
            }
            for o in &mut out {
                *o = unzigzag(*o as u32);
            }
            Coeffs::I32(out)
        }
    }
}

/// Zigzag + byte planes + zstd: returns the plane count and the payload
/// (empty when every coefficient is zero).
#[cfg(feature = "encode")]
pub fn compress_planes(coeffs: &[i32], level: i32) -> (u8, Vec<u8>) {
    with_planes(coeffs, |planes, bytes| compress_split(planes, bytes, level))
}

/// [`compress_planes`] where the plane count is already known (that of the
/// largest zigzag value).
#[cfg(feature = "encode")]
pub fn compress_known_planes(coeffs: &[i32], planes: u8, level: i32) -> (u8, Vec<u8>) {
    with_known_planes(coeffs, planes, |planes, bytes| {
        compress_split(planes, bytes, level)
    })
}

/// The payload of byte planes already split: empty for no planes.
#[cfg(feature = "encode")]
fn compress_split(planes: u8, bytes: &[u8], level: i32) -> (u8, Vec<u8>) {
    let payload = if planes == 0 {
        Vec::new()
    } else {
        zstd_compress(bytes, level)
    };
    (planes, payload)
}

/// Hands `f` the plane count of `coeffs` and their byte planes (empty when
/// every coefficient is zero), split once into a buffer reused per thread:
/// for trying several zstd levels on the same planes.
#[cfg(feature = "encode")]
pub fn with_planes<R>(coeffs: &[i32], f: impl FnOnce(u8, &[u8]) -> R) -> R {
    let max = coeffs.iter().map(|&c| zigzag(c)).max().unwrap_or(0);
    with_known_planes(coeffs, planes_for(max), f)
}

/// [`with_planes`] where the plane count is already known (it must be
/// that of the largest zigzag value).
#[cfg(feature = "encode")]
pub fn with_known_planes<R>(coeffs: &[i32], planes: u8, f: impl FnOnce(u8, &[u8]) -> R) -> R {
    if planes == 0 {
        return f(0, &[]);
    }
    PLANES.with(|buf| {
        let mut buf = buf.borrow_mut();
        split_planes(coeffs, planes, &mut buf);
        f(planes, &buf)
    })
}

/// One zstd frame of `bytes` at `level` (with its content size), with a
/// compression context reused per thread.
#[cfg(feature = "encode")]
pub fn zstd_compress(bytes: &[u8], level: i32) -> Vec<u8> {
    CCTX.with(|c| {
        let mut c = c.borrow_mut();
        let (lvl, cctx) = &mut *c;
        if *lvl != level {
            // A level the library rejects falls back to the default.
            if cctx.set_compression_level(level).is_err() {
                let _ = cctx.set_compression_level(zstd::DEFAULT_COMPRESSION_LEVEL);
            }
            // The slow levels look for matches from 3 bytes on; on byte
            // planes of detail coefficients those short matches cost the
            // decoder more than they save (a sequence each), and from 6
            // bytes on the frames come out no larger and decode up to a
            // quarter faster (docs/codec.md, section 5.8). 0 restores the
            // level's own minimum (6 or 5 at levels up to 6).
            let min_match = if level > 6 { MIN_MATCH_SLOW_LEVELS } else { 0 };
            let _ = cctx.set_parameter(zstd::zstd_safe::CParameter::MinMatch(min_match));
            *lvl = level;
        }
        cctx.compress(bytes)
            .expect("zstd compression into a growable buffer cannot fail")
    })
}

/// The shortest match the slow zstd levels may code (see [`zstd_compress`]).
#[cfg(feature = "encode")]
const MIN_MATCH_SLOW_LEVELS: u32 = 6;

#[cfg(feature = "encode")]
thread_local! {
    static PLANES: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
    static CCTX: std::cell::RefCell<(i32, zstd::bulk::Compressor<'static>)> = std::cell::RefCell::new((
        zstd::DEFAULT_COMPRESSION_LEVEL,
        zstd::bulk::Compressor::new(zstd::DEFAULT_COMPRESSION_LEVEL).expect("zstd context"),
    ));
}

thread_local! {
    static DCTX: std::cell::RefCell<zstd::bulk::Decompressor<'static>> =
        std::cell::RefCell::new(zstd::bulk::Decompressor::new().expect("zstd context"));
}

/// What a zstd frame header says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameInfo {
    /// Window size the decoder must keep.
    pub window: u64,
    /// Declared content size.
    pub content: Option<u64>,
}

/// Reads a zstd frame header without decoding anything (RFC 8878, 3.1.1).
///
/// # Errors
/// A short message when the bytes are not a plain zstd frame header (skippable frames and
/// dictionaries are refused).
pub fn frame_info(b: &[u8]) -> Result<FrameInfo, String> {
    if b.len() < 6 || b[..4] != [0x28, 0xb5, 0x2f, 0xfd] {
        return Err("not a zstd frame".into());
    }
    let fhd = b[4];
    let fcs_flag = fhd >> 6;
    let single = fhd & 0x20 != 0;
    if fhd & 0x08 != 0 {
        return Err("zstd frame header has the reserved bit set".into());
    }
    if fhd & 0x03 != 0 {
        return Err("zstd frame needs a dictionary".into());
    }
    let mut pos = 5;
    let mut window = 0u64;
    if !single {
        let wd = b[pos];
        pos += 1;
        let exp = u64::from(wd >> 3);
        let base = 1u64 << (10 + exp);
        window = base + (base / 8) * u64::from(wd & 7);
    }
    let fcs_len = match (fcs_flag, single) {
        (0, false) => 0,
        (0, true) => 1,
        (1, _) => 2,
        (2, _) => 4,
        _ => 8,
    };
    if b.len() < pos + fcs_len {
        return Err("zstd frame header is cut short".into());
    }
    let mut v = 0u64;
    for (i, &byte) in b[pos..pos + fcs_len].iter().enumerate() {
        v |= u64::from(byte) << (8 * i);
    }
    let content = match fcs_len {
        0 => None,
        2 => Some(v + 256),
        _ => Some(v),
    };
    if single {
        window = content.unwrap_or(0);
    }
    Ok(FrameInfo { window, content })
}

/// Checks that a frame declares exactly `expected` bytes and a window no
/// larger than such a frame needs, so that decoders allocate only that.
fn check_frame(payload: &[u8], expected: usize) -> Result<(), String> {
    let info = frame_info(payload)?;
    if info.content != Some(expected as u64) {
        return Err(format!("zstd frame declares {:?} bytes", info.content));
    }
    let max_window = (2 * expected as u64).max(1 << 10);
    if info.window > max_window {
        return Err(format!(
            "zstd frame window {} is larger than its content needs",
            info.window
        ));
    }
    Ok(())
}

/// Decompresses a zstd frame that must hold exactly `expected` bytes into
/// `out` (cleared first, its allocation reused), with a decompression
/// context reused per thread.
///
/// # Errors
/// A message when the frame is malformed, declares another size or a window
/// larger than the data needs.
pub fn decompress_into(payload: &[u8], expected: usize, out: &mut Vec<u8>) -> Result<(), String> {
    check_frame(payload, expected)?;
    out.clear();
    out.reserve(expected);
    let n = DCTX
        .with(|d| d.borrow_mut().decompress_to_buffer(payload, out))
        .map_err(|e| e.to_string())?;
    if n != expected || out.len() != expected {
        return Err(format!("zstd frame decompressed to {n} bytes"));
    }
    Ok(())
}

/// [`decompress_into`] into a new buffer.
///
/// # Errors
/// As [`decompress_into`].
pub fn decompress(payload: &[u8], expected: usize) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    decompress_into(payload, expected, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_counts_follow_the_largest_value() {
        for (max, planes) in [
            (0, 0),
            (1, 1),
            (0xff, 1),
            (0x100, 2),
            (0xffff, 2),
            (0x1_0000, 3),
            (0xff_ffff, 3),
            (0x100_0000, 4),
            (u32::MAX, 4),
        ] {
            assert_eq!(planes_for(max), planes, "{max:#x}");
        }
    }

    #[test]
    fn zigzag_round_trips() {
        for v in [
            0,
            1,
            -1,
            2,
            -2,
            127,
            -128,
            i32::MAX,
            i32::MIN,
            65535,
            -65536,
        ] {
            assert_eq!(unzigzag(zigzag(v)), v);
        }
        assert_eq!(zigzag(-1), 1);
        assert_eq!(zigzag(1), 2);
    }

    #[test]
    fn planes_round_trip() {
        for vals in [
            vec![0, 0, 0],
            vec![1, -3, 100],
            vec![-40000, 3, 7],
            vec![i32::MIN, i32::MAX, 0],
        ] {
            let max = vals.iter().map(|&c| zigzag(c)).max().unwrap();
            let p = planes_for(max);
            let mut buf = Vec::new();
            split_planes(&vals, p, &mut buf);
            assert_eq!(join_planes(&buf, vals.len(), p as usize).to_vec(), vals);
        }
    }

    /// Planes of noisy detail-like coefficients: a low plane of small
    /// values, a sparse high plane (a fixed pseudo-random sequence).
    #[cfg(feature = "encode")]
    fn detail_like_planes(n: usize) -> Vec<u8> {
        let mut x = 0x2545_f491_u32;
        let coeffs: Vec<i32> = (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                let small = (x % 23) as i32 - 11;
                if x % 97 == 0 {
                    small * 40
                } else {
                    small
                }
            })
            .collect();
        let max = coeffs.iter().map(|&c| zigzag(c)).max().unwrap();
        let mut buf = Vec::new();
        split_planes(&coeffs, planes_for(max), &mut buf);
        buf
    }

    #[cfg(feature = "encode")]
    #[test]
    fn the_slow_levels_code_no_match_shorter_than_six_bytes() {
        let planes = detail_like_planes(40_000);
        let with = |level: i32, min_match: u32| {
            let mut c = zstd::bulk::Compressor::new(level).unwrap();
            c.set_parameter(zstd::zstd_safe::CParameter::MinMatch(min_match))
                .unwrap();
            c.compress(&planes).unwrap()
        };
        let slow = zstd_compress(&planes, 19);
        assert_eq!(slow, with(19, MIN_MATCH_SLOW_LEVELS));
        assert_ne!(slow, with(19, 0), "level 19's own minimum is 3");
        assert_eq!(decompress(&slow, planes.len()).unwrap(), planes);
        // The parameter does not stick to the thread's context: a fast
        // level afterwards codes as a fresh context of that level does.
        assert_eq!(zstd_compress(&planes, 1), with(1, 0));
        assert_eq!(zstd_compress(&planes, 6), with(6, 0));
        assert_eq!(zstd_compress(&planes, 19), slow);
    }

    #[test]
    fn frame_headers_are_read() {
        assert!(frame_info(b"nope!!").is_err());
        let data = vec![7u8; 5000];
        let c = zstd::bulk::compress(&data, 3).unwrap();
        let info = frame_info(&c).unwrap();
        assert_eq!(info.content, Some(5000));
        assert_eq!(decompress(&c, 5000).unwrap(), data);
        assert!(decompress(&c, 4999).is_err());
        assert!(decompress(&c, 5001).is_err());
    }
}
