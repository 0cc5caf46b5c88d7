//! A check of the image headers inside compressed DICOM pixel data, run
//! before a decoder sees them. The decoders size their buffers by these
//! headers, not by the DICOM ones: OpenJPEG allocates one tile record per
//! tile the SIZ marker declares (tens of KiB each with its coding
//! parameters, so a 256x256 image of 1x1 tiles costs hundreds of MiB before
//! a byte is decoded), and jpeg-decoder and CharLS allocate by the frame
//! header's width, height and components. So every codestream that starts
//! a fragment must describe the image the DICOM header describes (width =
//! Columns, height = Rows, components = SamplesPerPixel), and a JPEG 2000
//! codestream may declare at most [`MAX_TILES`] tiles.

use crate::error::{invalid, Result};

/// Most JPEG 2000 tiles per frame accepted (DICOM's JPEG 2000 images
/// almost always use one).
pub(crate) const MAX_TILES: u64 = 4096;

/// The codestream family of a transfer syntax, when it has image headers
/// this check reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Family {
    /// JPEG 2000 and HTJ2K (SIZ marker; raw codestream or JP2 boxes).
    Jpeg2000,
    /// JPEG (ISO 10918) and JPEG-LS (ISO 14495): SOFn / SOF55.
    Jpeg,
}

impl Family {
    pub(crate) fn of(ts: &str) -> Option<Family> {
        match ts {
            "1.2.840.10008.1.2.4.90"
            | "1.2.840.10008.1.2.4.91"
            | "1.2.840.10008.1.2.4.92"
            | "1.2.840.10008.1.2.4.93"
            | "1.2.840.10008.1.2.4.201"
            | "1.2.840.10008.1.2.4.202"
            | "1.2.840.10008.1.2.4.203" => Some(Family::Jpeg2000),
            "1.2.840.10008.1.2.4.50"
            | "1.2.840.10008.1.2.4.51"
            | "1.2.840.10008.1.2.4.57"
            | "1.2.840.10008.1.2.4.70"
            | "1.2.840.10008.1.2.4.80"
            | "1.2.840.10008.1.2.4.81" => Some(Family::Jpeg),
            _ => None,
        }
    }
}

/// What the DICOM header says a frame is.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Expect {
    pub columns: u32,
    pub rows: u32,
    pub samples: u32,
}

fn be16(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from(u16::from_be_bytes([
        *b.get(at)?,
        *b.get(at + 1)?,
    ])))
}

fn be32(b: &[u8], at: usize) -> Option<u32> {
    let s = b.get(at..at + 4)?;
    Some(u32::from_be_bytes([s[0], s[1], s[2], s[3]]))
}

/// Checks the fragments of one file's encapsulated pixel data: each that
/// starts a codestream (SOI, SOC or a JP2 signature) must match `expect`.
/// Fragments that continue a codestream are not read. At least one
/// codestream must be found.
///
/// # Errors
/// [`FormatError::Invalid`] naming `name` and what does not match.
pub(crate) fn check(
    family: Family,
    fragments: &[Vec<u8>],
    expect: Expect,
    name: &str,
) -> Result<()> {
    let bad = |why: String| {
        invalid(format!(
            "{name}: malformed {} codestream in the DICOM pixel data: {why}",
            match family {
                Family::Jpeg2000 => "JPEG 2000",
                Family::Jpeg => "JPEG",
            }
        ))
    };
    let mut seen = 0usize;
    for frag in fragments {
        let checked = match family {
            Family::Jpeg2000 => j2k(frag, expect).map_err(bad)?,
            Family::Jpeg => jpeg(frag, expect).map_err(bad)?,
        };
        seen += usize::from(checked);
    }
    if seen == 0 {
        return Err(bad("no fragment starts a codestream".into()));
    }
    Ok(())
}

/// `Ok(true)` when the fragment starts a JPEG 2000 codestream (raw, or in
/// JP2 boxes) that matches; `Ok(false)` when it starts none.
fn j2k(frag: &[u8], e: Expect) -> std::result::Result<bool, String> {
    let cs = if frag.starts_with(&[0xFF, 0x4F]) {
        frag
    } else if frag.starts_with(&[0, 0, 0, 12, b'j', b'P', b' ', b' ']) {
        jp2_codestream(frag).ok_or("JP2 boxes without a contiguous codestream box")?
    } else {
        return Ok(false);
    };
    let short = || "SIZ marker truncated".to_string();
    if be16(cs, 2) != Some(0xFF51) {
        return Err("no SIZ marker after SOC".into());
    }
    let f = |k: usize| be32(cs, 8 + 4 * k).ok_or_else(short);
    let (x, y, xo, yo) = (f(0)?, f(1)?, f(2)?, f(3)?);
    let (xt, yt, xto, yto) = (f(4)?, f(5)?, f(6)?, f(7)?);
    let comps = be16(cs, 40).ok_or_else(short)?;
    if x <= xo || y <= yo {
        return Err(format!("image area {x}x{y} with offset {xo},{yo} is empty"));
    }
    let (w, h) = (x - xo, y - yo);
    if (w, h, comps) != (e.columns, e.rows, e.samples) {
        return Err(format!(
            "the codestream is {w}x{h} with {comps} component(s), the DICOM header says {}x{} with {}",
            e.columns, e.rows, e.samples
        ));
    }
    if xt == 0 || yt == 0 || xto > xo || yto > yo {
        return Err(format!(
            "tile size {xt}x{yt} at offset {xto},{yto} does not cover the image"
        ));
    }
    let tiles =
        u64::from(x - xto).div_ceil(u64::from(xt)) * u64::from(y - yto).div_ceil(u64::from(yt));
    if tiles > MAX_TILES {
        return Err(format!(
            "{tiles} tiles of {xt}x{yt}, at most {MAX_TILES} are read"
        ));
    }
    for c in 0..comps as usize {
        let at = 42 + 3 * c;
        let (dx, dy) = (
            cs.get(at + 1).ok_or_else(short)?,
            cs.get(at + 2).ok_or_else(short)?,
        );
        if *dx == 0 || *dy == 0 {
            return Err(format!("component {c} has a zero subsampling factor"));
        }
    }
    Ok(true)
}

/// The contents of the first `jp2c` box of a JP2 file.
fn jp2_codestream(b: &[u8]) -> Option<&[u8]> {
    let mut at = 0usize;
    while at + 8 <= b.len() {
        let len = be32(b, at)? as usize;
        let kind = &b[at + 4..at + 8];
        let (head, len) = match len {
            0 => (8, b.len() - at),
            1 => {
                let hi = be32(b, at + 8)?;
                let lo = be32(b, at + 12)?;
                (
                    16,
                    usize::try_from((u64::from(hi) << 32) | u64::from(lo)).ok()?,
                )
            }
            n => (8, n),
        };
        if len < head {
            return None;
        }
        let end = at.checked_add(len)?.min(b.len());
        if kind == b"jp2c" {
            return b.get(at + head..end);
        }
        at = at.checked_add(len)?;
    }
    None
}

/// `Ok(true)` when the fragment starts a JPEG / JPEG-LS stream whose frame
/// header matches; `Ok(false)` when it starts none.
fn jpeg(frag: &[u8], e: Expect) -> std::result::Result<bool, String> {
    if !frag.starts_with(&[0xFF, 0xD8]) {
        return Ok(false);
    }
    let mut at = 2usize;
    loop {
        // Fill bytes before a marker.
        while frag.get(at) == Some(&0xFF) && frag.get(at + 1) == Some(&0xFF) {
            at += 1;
        }
        let (Some(&0xFF), Some(&m)) = (frag.get(at), frag.get(at + 1)) else {
            return Err(format!("no marker at byte {at} before the frame header"));
        };
        let len = be16(frag, at + 2)
            .ok_or_else(|| format!("marker segment at byte {at} truncated"))?
            as usize;
        let sof = matches!(m, 0xC0..=0xCF if !matches!(m, 0xC4 | 0xC8 | 0xCC)) || m == 0xF7;
        if sof {
            let p = at + 4;
            let get = |k: usize| frag.get(p + k).copied().map(u32::from);
            let (Some(_), Some(h), Some(w), Some(n)) =
                (get(0), be16(frag, p + 1), be16(frag, p + 3), get(5))
            else {
                return Err("frame header truncated".into());
            };
            if (w, h, n) != (e.columns, e.rows, e.samples) {
                return Err(format!(
                    "the frame header is {w}x{h} with {n} component(s), the DICOM header says {}x{} with {}",
                    e.columns, e.rows, e.samples
                ));
            }
            return Ok(true);
        }
        if matches!(m, 0xD8..=0xDA) || len < 2 {
            return Err(format!(
                "marker FF{m:02X} at byte {at} before the frame header"
            ));
        }
        at += 2 + len;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn siz(w: u32, h: u32, tile: u32, comps: u16) -> Vec<u8> {
        let mut b = vec![0xFF, 0x4F, 0xFF, 0x51];
        b.extend_from_slice(&(38 + 3 * comps).to_be_bytes());
        b.extend_from_slice(&0u16.to_be_bytes());
        for v in [w, h, 0, 0, tile, tile, 0, 0] {
            b.extend_from_slice(&v.to_be_bytes());
        }
        b.extend_from_slice(&comps.to_be_bytes());
        for _ in 0..comps {
            b.extend_from_slice(&[7, 1, 1]);
        }
        b
    }

    const E: Expect = Expect {
        columns: 256,
        rows: 255,
        samples: 1,
    };

    #[test]
    fn jpeg2000_siz_must_match_and_tiles_are_bounded() {
        let ok = vec![siz(256, 255, 256, 1), vec![1, 2, 3]];
        check(Family::Jpeg2000, &ok, E, "a.dcm").unwrap();
        // 1x1 tiles: 65280 tile records in OpenJPEG.
        let e = check(Family::Jpeg2000, &[siz(256, 255, 1, 1)], E, "a.dcm")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("a.dcm: ") && e.contains("65280 tiles"), "{e}");
        let e = check(Family::Jpeg2000, &[siz(65535, 65535, 65535, 1)], E, "a.dcm")
            .unwrap_err()
            .to_string();
        assert!(e.contains("65535x65535"), "{e}");
        let e = check(Family::Jpeg2000, &[siz(256, 255, 256, 3)], E, "a.dcm")
            .unwrap_err()
            .to_string();
        assert!(e.contains("3 component"), "{e}");
        assert!(check(Family::Jpeg2000, &[siz(256, 255, 0, 1)], E, "a").is_err());
        assert!(check(
            Family::Jpeg2000,
            &[siz(256, 255, 256, 1)[..20].to_vec()],
            E,
            "a"
        )
        .is_err());
        assert!(check(Family::Jpeg2000, &[vec![9, 9, 9]], E, "a").is_err());
        // In JP2 boxes.
        let mut jp2 = vec![0, 0, 0, 12, b'j', b'P', b' ', b' ', 13, 10, 0x87, 10];
        let cs = siz(256, 255, 1, 1);
        jp2.extend_from_slice(&(8 + cs.len() as u32).to_be_bytes());
        jp2.extend_from_slice(b"jp2c");
        jp2.extend_from_slice(&cs);
        assert!(check(Family::Jpeg2000, &[jp2], E, "a").is_err());
    }

    #[test]
    fn jpeg_frame_header_must_match() {
        let sof = |w: u16, h: u16, n: u8| {
            let mut b = vec![0xFF, 0xD8, 0xFF, 0xE0, 0, 4, 0, 0, 0xFF, 0xC3, 0, 11, 16];
            b.extend_from_slice(&h.to_be_bytes());
            b.extend_from_slice(&w.to_be_bytes());
            b.extend_from_slice(&[n, 1, 0x11, 0]);
            b
        };
        check(Family::Jpeg, &[sof(256, 255, 1)], E, "a").unwrap();
        let e = check(Family::Jpeg, &[sof(65535, 65535, 1)], E, "b.dcm")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("b.dcm: ") && e.contains("65535x65535"), "{e}");
        assert!(check(Family::Jpeg, &[sof(256, 255, 1)[..12].to_vec()], E, "a").is_err());
        assert!(check(Family::Jpeg, &[vec![0xFF, 0xD8, 0xFF, 0xDA, 0, 2]], E, "a").is_err());
    }
}
