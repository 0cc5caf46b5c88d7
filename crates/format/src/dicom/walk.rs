//! A structural check of a DICOM file's element stream, run before the file
//! is handed to dicom-object: every defined length must fit inside its
//! container (the file, a sequence, an item), nesting is bounded, and the
//! pixel data element is found and measured. dicom-object sizes each value
//! buffer by the length in the element header, so this check is what keeps
//! a lying header from allocating more than the file holds.

use crate::error::{invalid, FormatError, Result};
use dicom_core::dictionary::{DataDictionary, DataDictionaryEntry, VirtualVr};
use dicom_core::{Tag, VR};
use dicom_dictionary_std::StandardDataDictionary;
use std::io::Read;

const UNDEFINED: u32 = 0xFFFF_FFFF;
const MAX_DEPTH: usize = 32;
const PIXEL_DATA: (u16, u16) = (0x7FE0, 0x0010);

/// How the data set after the meta group is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Syntax {
    ImplicitLittle,
    ExplicitLittle,
    ExplicitBig,
    DeflatedExplicitLittle,
}

impl Syntax {
    pub(crate) fn of(ts: &str) -> Syntax {
        match ts.trim_end_matches(|c: char| c.is_whitespace() || c == '\0') {
            "1.2.840.10008.1.2" => Syntax::ImplicitLittle,
            "1.2.840.10008.1.2.2" => Syntax::ExplicitBig,
            "1.2.840.10008.1.2.1.99" => Syntax::DeflatedExplicitLittle,
            _ => Syntax::ExplicitLittle,
        }
    }
}

/// What the walk found.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub(crate) struct Found {
    /// The transfer syntax UID of the meta group.
    pub transfer_syntax: String,
    /// The pixel data element: `Some(Some(len))` native, `Some(None)`
    /// encapsulated, `None` absent (or not reached).
    pub pixel_data: Option<Option<u32>>,
    /// Bytes of all fragments of encapsulated pixel data (when walked).
    pub fragment_bytes: u64,
    /// Fragments of encapsulated pixel data, offset table excluded (when walked).
    pub fragments: u64,
    /// Float or double float pixel data is present.
    pub float_pixels: bool,
    /// Where the native pixel data value ends, as a byte offset in the
    /// file (not known for deflated data sets).
    pub pixel_end: Option<u64>,
}

struct Cursor<'a> {
    b: &'a [u8],
    pos: usize,
    big: bool,
}

impl Cursor<'_> {
    fn need(&self, n: usize, end: usize) -> Result<()> {
        if self.pos.checked_add(n).is_none_or(|e| e > end) {
            return Err(truncated(self.pos));
        }
        Ok(())
    }
    fn u16(&mut self) -> u16 {
        let v = [self.b[self.pos], self.b[self.pos + 1]];
        self.pos += 2;
        if self.big {
            u16::from_be_bytes(v)
        } else {
            u16::from_le_bytes(v)
        }
    }
    fn u32(&mut self) -> u32 {
        let mut v = [0u8; 4];
        v.copy_from_slice(&self.b[self.pos..self.pos + 4]);
        self.pos += 4;
        if self.big {
            u32::from_be_bytes(v)
        } else {
            u32::from_le_bytes(v)
        }
    }
}

fn truncated(pos: usize) -> FormatError {
    invalid(format!(
        "DICOM element at byte {pos} is truncated or claims more bytes than its container holds"
    ))
}

/// True for VRs with a 4-byte length: every VR but the short ones of PS3.5
/// 7.1.2, unknown VRs included (dicom-rs reads those as UN).
fn long_length(vr: &[u8; 2]) -> bool {
    !matches!(
        vr,
        b"AE"
            | b"AS"
            | b"AT"
            | b"CS"
            | b"DA"
            | b"DS"
            | b"DT"
            | b"FL"
            | b"FD"
            | b"IS"
            | b"LO"
            | b"LT"
            | b"PN"
            | b"SH"
            | b"SL"
            | b"SS"
            | b"ST"
            | b"TM"
            | b"UI"
            | b"UL"
            | b"US"
    )
}

/// Bytes per value of a binary VR (1 for the others). dicom-rs reads
/// `length / size` values of these, so a length that is not a multiple
/// would put its parser and this walk out of step: such elements are refused.
fn value_size(vr: &[u8; 2]) -> usize {
    match vr {
        b"US" | b"SS" | b"OW" => 2,
        b"AT" | b"FL" | b"OF" | b"SL" | b"UL" | b"OL" => 4,
        b"FD" | b"OD" | b"SV" | b"UV" | b"OV" => 8,
        _ => 1,
    }
}

/// The value size of an implicit-VR element, from the dictionary; the
/// context-dependent VRs (US or SS, OB or OW) count as 2.
fn implicit_value_size(group: u16, element: u16) -> usize {
    match StandardDataDictionary
        .by_tag(Tag(group, element))
        .map(|e| e.vr())
    {
        Some(VirtualVr::Exact(vr)) => value_size(&vr.to_bytes()),
        Some(VirtualVr::Xs | VirtualVr::Ox | VirtualVr::Px | VirtualVr::Lt) => 2,
        _ => 1,
    }
}

fn dictionary_says_sequence(group: u16, element: u16) -> bool {
    StandardDataDictionary
        .by_tag(Tag(group, element))
        .is_some_and(|e| matches!(e.vr(), VirtualVr::Exact(VR::SQ)))
}

struct Walker<'a> {
    c: Cursor<'a>,
    implicit: bool,
    stop_at_pixels: bool,
    found: Found,
}

impl Walker<'_> {
    /// Walks a data set up to `end`; `Ok(true)` when it stopped at the
    /// pixel data (header-only walks) or at an item delimiter.
    fn dataset(&mut self, end: usize, depth: usize, top: bool) -> Result<bool> {
        if depth > MAX_DEPTH {
            return Err(invalid(format!(
                "DICOM sequences nest deeper than {MAX_DEPTH} levels"
            )));
        }
        while self.c.pos < end {
            let at = self.c.pos;
            self.c.need(8, end)?;
            let group = self.c.u16();
            let element = self.c.u16();
            if group == 0xFFFE {
                self.c.pos += 4; // the delimiter's length
                if element == 0xE00D && !top {
                    return Ok(true); // end of an undefined-length item
                }
                return Err(invalid(format!(
                    "DICOM delimiter ({group:04X},{element:04X}) out of place at byte {at}"
                )));
            }
            let (vr, len) = if self.implicit {
                (None, self.c.u32())
            } else {
                let vr = [self.c.b[self.c.pos], self.c.b[self.c.pos + 1]];
                self.c.pos += 2;
                if long_length(&vr) {
                    self.c.need(6, end)?;
                    self.c.pos += 2;
                    (Some(vr), self.c.u32())
                } else {
                    (Some(vr), u32::from(self.c.u16()))
                }
            };
            if top && matches!((group, element), (0x7FE0, 0x0008) | (0x7FE0, 0x0009)) {
                self.found.float_pixels = true;
            }
            let is_pixels = top && (group, element) == PIXEL_DATA;
            if is_pixels {
                self.found.pixel_data = Some((len != UNDEFINED).then_some(len));
                if len != UNDEFINED {
                    self.found.pixel_end = Some(self.c.pos as u64 + u64::from(len));
                }
                if self.stop_at_pixels {
                    return Ok(true);
                }
            }
            let sequence = match vr {
                Some(v) => &v == b"SQ" || (&v == b"UN" && len == UNDEFINED),
                None => len == UNDEFINED || dictionary_says_sequence(group, element),
            };
            if len == UNDEFINED {
                if is_pixels || (group, element) == PIXEL_DATA {
                    self.fragments(end, is_pixels)?;
                } else if sequence {
                    // An undefined-length UN holds implicit VR little endian.
                    let saved = (self.implicit, self.c.big);
                    if vr == Some(*b"UN") {
                        self.implicit = true;
                        self.c.big = false;
                    }
                    self.sequence(end, None, depth)?;
                    (self.implicit, self.c.big) = saved;
                } else {
                    return Err(invalid(format!(
                        "DICOM element ({group:04X},{element:04X}) at byte {at} has an undefined length"
                    )));
                }
                continue;
            }
            let len = len as usize;
            self.c.need(len, end)?;
            let size = match vr {
                Some(v) => value_size(&v),
                None => implicit_value_size(group, element),
            };
            if !sequence && len % size != 0 {
                return Err(invalid(format!(
                    "DICOM element ({group:04X},{element:04X}) at byte {at} has length {len}, not a multiple of its {size}-byte values"
                )));
            }
            if sequence {
                let stop = self.c.pos + len;
                self.sequence(stop, Some(stop), depth)?;
                self.c.pos = stop;
            } else {
                self.c.pos += len;
            }
        }
        Ok(false)
    }

    /// Items of a sequence, to `end` (defined length) or to the sequence
    /// delimiter.
    fn sequence(&mut self, end: usize, defined: Option<usize>, depth: usize) -> Result<()> {
        loop {
            if defined.is_some_and(|d| self.c.pos >= d) {
                return Ok(());
            }
            let at = self.c.pos;
            self.c.need(8, end)?;
            let group = self.c.u16();
            let element = self.c.u16();
            let len = self.c.u32();
            match (group, element) {
                (0xFFFE, 0xE0DD) if defined.is_none() => return Ok(()),
                (0xFFFE, 0xE000) if len == UNDEFINED => {
                    if !self.dataset(end, depth + 1, false)? {
                        return Err(truncated(at));
                    }
                }
                (0xFFFE, 0xE000) => {
                    let len = len as usize;
                    self.c.need(len, end)?;
                    let stop = self.c.pos + len;
                    self.dataset(stop, depth + 1, false)?;
                    self.c.pos = stop;
                }
                _ => {
                    return Err(invalid(format!(
                        "DICOM sequence holds ({group:04X},{element:04X}) at byte {at}, expected an item"
                    )))
                }
            }
        }
    }

    /// Fragments of encapsulated pixel data, to the sequence delimiter.
    fn fragments(&mut self, end: usize, count: bool) -> Result<()> {
        let mut first = true;
        loop {
            let at = self.c.pos;
            self.c.need(8, end)?;
            let group = self.c.u16();
            let element = self.c.u16();
            let len = self.c.u32();
            match (group, element) {
                (0xFFFE, 0xE0DD) => return Ok(()),
                (0xFFFE, 0xE000) if len != UNDEFINED => {
                    self.c.need(len as usize, end)?;
                    self.c.pos += len as usize;
                    if count && !first {
                        self.found.fragments += 1;
                        self.found.fragment_bytes += u64::from(len);
                    }
                    first = false;
                }
                _ => {
                    return Err(invalid(format!(
                        "DICOM encapsulated pixel data holds ({group:04X},{element:04X}) at byte {at}, expected a fragment"
                    )))
                }
            }
        }
    }
}

/// Checks a whole DICOM file held in memory (preamble, `DICM`, meta group,
/// data set). With `header_only`, stops at the pixel data element.
///
/// # Errors
/// [`FormatError::Invalid`] naming the first element that does not fit.
pub(crate) fn check(bytes: &[u8], header_only: bool) -> Result<Found> {
    if bytes.len() < 132 || &bytes[128..132] != b"DICM" {
        return Err(invalid("not a DICOM file: no DICM magic at byte 128"));
    }
    // The meta group as dicom-object reads it: (0002,0000) UL of length 4
    // first, then whole elements (explicit VR little endian) until the
    // group length is consumed; the data set starts after the last one.
    let mut c = Cursor {
        b: bytes,
        pos: 132,
        big: false,
    };
    c.need(12, bytes.len())?;
    if bytes[132..140] != [0x02, 0x00, 0x00, 0x00, b'U', b'L', 0x04, 0x00] {
        return Err(invalid(
            "DICOM meta group does not start with its group length (0002,0000) UL",
        ));
    }
    c.pos = 140;
    let group_length = c.u32() as usize;
    let meta_start = c.pos;
    let mut ts = String::new();
    while c.pos - meta_start < group_length {
        let at = c.pos;
        c.need(8, bytes.len())?;
        let g = c.u16();
        let e = c.u16();
        let vr = [bytes[c.pos], bytes[c.pos + 1]];
        c.pos += 2;
        let len = if long_length(&vr) {
            c.need(6, bytes.len())?;
            c.pos += 2;
            c.u32()
        } else {
            u32::from(c.u16())
        };
        if len == UNDEFINED {
            return Err(invalid(format!(
                "DICOM meta element ({g:04X},{e:04X}) at byte {at} has an undefined length"
            )));
        }
        c.need(len as usize, bytes.len())?;
        if (g, e) == (0x0002, 0x0010) {
            ts = String::from_utf8_lossy(&bytes[c.pos..c.pos + len as usize])
                .trim_end_matches(|c: char| c.is_whitespace() || c == '\0')
                .to_owned();
        }
        c.pos += len as usize;
    }
    if ts.is_empty() {
        return Err(invalid(
            "DICOM meta group has no transfer syntax (0002,0010)",
        ));
    }
    let syntax = Syntax::of(&ts);
    let start = c.pos;
    let inflated;
    let body: &[u8] = if syntax == Syntax::DeflatedExplicitLittle {
        // Inflate at most 64 times the compressed size (plus 1 MiB).
        let cap = (bytes.len() as u64 - start as u64)
            .saturating_mul(64)
            .saturating_add(1 << 20);
        let mut out = Vec::new();
        flate2::read::DeflateDecoder::new(&bytes[start..])
            .take(cap)
            .read_to_end(&mut out)
            .map_err(|e| invalid(format!("corrupt deflated DICOM data set: {e}")))?;
        inflated = out;
        &inflated
    } else {
        &bytes[start..]
    };
    let mut w = Walker {
        c: Cursor {
            b: body,
            pos: 0,
            big: syntax == Syntax::ExplicitBig,
        },
        implicit: syntax == Syntax::ImplicitLittle,
        stop_at_pixels: header_only,
        found: Found {
            transfer_syntax: ts,
            ..Found::default()
        },
    };
    w.dataset(body.len(), 0, true)?;
    let mut found = w.found;
    found.pixel_end = match syntax {
        Syntax::DeflatedExplicitLittle => None,
        _ => found.pixel_end.map(|e| e + start as u64),
    };
    Ok(found)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(ts: &str, body: &[u8]) -> Vec<u8> {
        let mut f = vec![0u8; 128];
        f.extend_from_slice(b"DICM");
        let mut uid = ts.as_bytes().to_vec();
        if uid.len() % 2 == 1 {
            uid.push(0);
        }
        f.extend_from_slice(&[0x02, 0x00, 0x00, 0x00, b'U', b'L', 4, 0]);
        f.extend_from_slice(&(8 + uid.len() as u32).to_le_bytes());
        f.extend_from_slice(&[0x02, 0x00, 0x10, 0x00, b'U', b'I']);
        f.extend_from_slice(&(uid.len() as u16).to_le_bytes());
        f.extend_from_slice(&uid);
        f.extend_from_slice(body);
        f
    }

    #[test]
    fn lengths_must_fit() {
        // (0010,0010) PN with length 4 and 4 bytes: fine.
        let ok = file("1.2.840.10008.1.2.1", b"\x10\x00\x10\x00PN\x04\x00ABCD");
        assert_eq!(check(&ok, false).unwrap().pixel_data, None);
        // OB claiming 4 GB.
        let bad = file(
            "1.2.840.10008.1.2.1",
            b"\x09\x00\x10\x00OB\x00\x00\xf0\xff\xff\xff",
        );
        assert!(check(&bad, false)
            .unwrap_err()
            .to_string()
            .contains("claims more"));
        // Implicit VR: a sequence (dictionary) with a defined length whose
        // item claims more than the sequence holds.
        let mut body = b"\x08\x00\x15\x11".to_vec(); // (0008,1115) SQ
        body.extend_from_slice(&16u32.to_le_bytes());
        body.extend_from_slice(b"\xfe\xff\x00\xe0");
        body.extend_from_slice(&8u32.to_le_bytes());
        body.extend_from_slice(b"\x10\x00\x10\x00");
        body.extend_from_slice(&1000u32.to_le_bytes());
        let bad = file("1.2.840.10008.1.2", &body);
        assert!(check(&bad, false).is_err());
        // Native pixel data is measured.
        let mut px = b"\xe0\x7f\x10\x00OW\x00\x00".to_vec();
        px.extend_from_slice(&4u32.to_le_bytes());
        px.extend_from_slice(&[1, 2, 3, 4]);
        let f = file("1.2.840.10008.1.2.1", &px);
        assert_eq!(check(&f, true).unwrap().pixel_data, Some(Some(4)));
        // Encapsulated: offset table, two fragments, delimiter.
        let mut px = b"\xe0\x7f\x10\x00OB\x00\x00\xff\xff\xff\xff".to_vec();
        for frag in [&b""[..], b"ab", b"cdef"] {
            px.extend_from_slice(b"\xfe\xff\x00\xe0");
            px.extend_from_slice(&(frag.len() as u32).to_le_bytes());
            px.extend_from_slice(frag);
        }
        px.extend_from_slice(b"\xfe\xff\xdd\xe0\0\0\0\0");
        let f = file("1.2.840.10008.1.2.4.70", &px);
        let found = check(&f, false).unwrap();
        assert_eq!(found.pixel_data, Some(None));
        assert_eq!((found.fragments, found.fragment_bytes), (2, 6));
        assert!(check(&f[..f.len() - 3], false).is_err());
        assert!(check(b"short", false).is_err());
    }

    #[test]
    fn deep_nesting_is_refused() {
        let mut body = Vec::new();
        for _ in 0..40 {
            body.extend_from_slice(b"\x08\x00\x15\x11SQ\x00\x00\xff\xff\xff\xff");
            body.extend_from_slice(b"\xfe\xff\x00\xe0\xff\xff\xff\xff");
        }
        let f = file("1.2.840.10008.1.2.1", &body);
        assert!(check(&f, false).unwrap_err().to_string().contains("nest"));
    }
}
