//! TIFF stacks (`.tif`, `.tiff`, BigTIFF too): every full-resolution page
//! is one z slice, read with the `tiff` crate (uncompressed, LZW, Deflate,
//! PackBits, JPEG, CCITT fax).
//!
//! Pages: 8-, 16- and 32-bit grey (unsigned, signed or float as the
//! SampleFormat says; 64-bit float too), 8-bit RGB (read as `rgba8` with
//! alpha 255, written back as RGB where the output can) and 8-bit RGBA.
//! Reduced-resolution pages (NewSubfileType bit 0) are skipped; every other
//! page must have the first page's size and sample type.
//!
//! Spacing, in mm: x and y from XResolution/YResolution with
//! ResolutionUnit inch or centimetre, z from an ImageJ description
//! (`spacing=`, with its `unit=`, which also gives x and y their unit) or
//! from OME-XML PhysicalSizeX/Y/Z. Without a z spacing the volume has no
//! spacing. ImageJ hyperstacks with several channels or frames are refused.

use crate::error::{invalid, FormatError, Result};
use crate::file_source::{gather_in_memory, Decoded, Spill, SpillBuffer};
use crate::util::check_limit;
use std::io::{BufReader, Read, Seek};
use std::path::Path;
use tiff::decoder::{ifd::Value, Decoder, DecodingResult};
use tiff::tags::Tag;
use tiff::ColorType;
use volstream_volume::{Dims, Metadata, Volume, VoxelType};

/// What a TIFF file says.
#[derive(Clone, Debug, PartialEq)]
pub struct TiffHeader {
    /// Dimensions (width, height, pages).
    pub dims: Dims,
    /// Voxel type.
    pub voxel: VoxelType,
    /// Spacing in mm, when x, y and z are all known.
    pub spacing: Option<[f64; 3]>,
    /// True for RGB pages (no alpha).
    pub rgb: bool,
    /// Pages skipped as reduced-resolution copies.
    pub skipped_pages: usize,
}

impl TiffHeader {
    /// The metadata a stack carries (whether its pages are opaque RGB).
    fn metadata(&self) -> Metadata {
        Metadata {
            opaque_rgb: self.rgb,
            ..Metadata::default()
        }
    }
}

pub(crate) fn tiff_error(e: tiff::TiffError) -> FormatError {
    match e {
        tiff::TiffError::IoError(e) if e.kind() != std::io::ErrorKind::UnexpectedEof => {
            FormatError::Io(e)
        }
        tiff::TiffError::UnsupportedError(u) => {
            FormatError::Unsupported(format!("TIFF feature not read: {u}"))
        }
        tiff::TiffError::LimitsExceeded => {
            FormatError::TooLarge("a TIFF page exceeds the decoder limits".into())
        }
        other => invalid(format!("malformed TIFF: {other}")),
    }
}

fn rational(v: Value) -> Option<f64> {
    match v {
        Value::Rational(n, d) if d != 0 => Some(f64::from(n) / f64::from(d)),
        Value::List(mut l) if l.len() == 1 => rational(l.remove(0)),
        Value::Float(f) => Some(f64::from(f)),
        Value::Double(f) => Some(f),
        _ => None,
    }
}

/// Millimetres per unit of an ImageJ or OME length unit.
fn unit_mm(unit: &str) -> Option<f64> {
    Some(match unit.trim() {
        "micron" | "um" | "µm" | "\u{3bc}m" | "microns" => 1e-3,
        "nm" | "nanometer" => 1e-6,
        "mm" | "millimeter" => 1.0,
        "cm" | "centimeter" => 10.0,
        "m" | "meter" => 1000.0,
        "inch" | "in" => 25.4,
        _ => return None,
    })
}

fn key_value<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    text.lines()
        .find_map(|l| l.strip_prefix(key).and_then(|r| r.strip_prefix('=')))
        .map(str::trim)
}

fn xml_attr<'a>(text: &'a str, name: &str) -> Option<&'a str> {
    let pat = format!("{name}=\"");
    let start = text.find(&pat)? + pat.len();
    let end = text[start..].find('"')?;
    Some(&text[start..start + end])
}

/// Spacing facts of the first page: x, y and z in mm where known.
fn page_spacing<R: Read + Seek>(d: &mut Decoder<R>) -> Result<[Option<f64>; 3]> {
    let description = d
        .find_tag(Tag::ImageDescription)
        .ok()
        .flatten()
        .and_then(|v| v.into_string().ok())
        .unwrap_or_default();
    let xres = d
        .find_tag(Tag::XResolution)
        .ok()
        .flatten()
        .and_then(rational);
    let yres = d
        .find_tag(Tag::YResolution)
        .ok()
        .flatten()
        .and_then(rational);
    let unit = d
        .find_tag_unsigned::<u16>(Tag::ResolutionUnit)
        .ok()
        .flatten()
        .unwrap_or(2);
    let per = |res: Option<f64>, mm: f64| res.filter(|r| *r > 0.0 && r.is_finite()).map(|r| mm / r);
    if description.starts_with("ImageJ=") {
        for k in ["channels", "frames"] {
            if key_value(&description, k)
                .and_then(|v| v.parse::<u32>().ok())
                .unwrap_or(1)
                > 1
            {
                return Err(FormatError::Unsupported(format!(
                    "ImageJ hyperstacks with several {k} are not read: save one channel and time point per stack"
                )));
            }
        }
        let mm = key_value(&description, "unit").and_then(unit_mm);
        let z = key_value(&description, "spacing").and_then(|v| v.parse::<f64>().ok());
        if let Some(mm) = mm {
            return Ok([
                per(xres, mm),
                per(yres, mm),
                z.filter(|z| *z > 0.0).map(|z| z * mm),
            ]);
        }
    }
    if description.contains("<OME") {
        let size = |axis: &str| {
            let v: f64 = xml_attr(&description, &format!("PhysicalSize{axis}"))?
                .parse()
                .ok()?;
            let mm = xml_attr(&description, &format!("PhysicalSize{axis}Unit"))
                .map_or(Some(1e-3), unit_mm)?;
            (v > 0.0).then_some(v * mm)
        };
        return Ok([size("X"), size("Y"), size("Z")]);
    }
    let mm = match unit {
        2 => Some(25.4),
        3 => Some(10.0),
        _ => None,
    };
    Ok(match mm {
        Some(mm) => [per(xres, mm), per(yres, mm), None],
        None => [None, None, None],
    })
}

fn voxel_of(color: ColorType, sample: &DecodingResult) -> Result<(VoxelType, bool)> {
    // The decoded sample type says what the SampleFormat tag said (and has
    // the colour type's width); 16-bit floats and 64-bit integers are not
    // read (format 0 matches nothing).
    let (format, bits) = match sample {
        DecodingResult::U8(_) => (1, 8),
        DecodingResult::U16(_) => (1, 16),
        DecodingResult::U32(_) => (1, 32),
        DecodingResult::I8(_) => (2, 8),
        DecodingResult::I16(_) => (2, 16),
        DecodingResult::I32(_) => (2, 32),
        DecodingResult::F32(_) => (3, 32),
        DecodingResult::F64(_) => (3, 64),
        _ => (0, 0),
    };
    let width = match color {
        ColorType::Gray(b) | ColorType::RGB(b) | ColorType::RGBA(b) => b,
        _ => 0,
    };
    let format = if bits == width { format } else { 0 };
    plain_voxel(color, format).ok_or_else(|| {
        FormatError::Unsupported(format!(
            "TIFF pages of colour type {color:?} are not read: supported are 8/16/32-bit grey, 64-bit float grey, 8-bit RGB and RGBA"
        ))
    })
}

/// A decoded page as canonical bytes.
fn page_bytes(result: DecodingResult, rgb: bool) -> Vec<u8> {
    fn le<T: Copy, const N: usize>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
        v.iter().flat_map(|&x| f(x)).collect()
    }
    match result {
        DecodingResult::U8(v) if rgb => v
            .chunks_exact(3)
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect(),
        DecodingResult::U8(v) => v,
        DecodingResult::I8(v) => le(&v, i8::to_le_bytes),
        DecodingResult::U16(v) => le(&v, u16::to_le_bytes),
        DecodingResult::I16(v) => le(&v, i16::to_le_bytes),
        DecodingResult::U32(v) => le(&v, u32::to_le_bytes),
        DecodingResult::I32(v) => le(&v, i32::to_le_bytes),
        DecodingResult::F32(v) => le(&v, f32::to_le_bytes),
        DecodingResult::F64(v) => le(&v, f64::to_le_bytes),
        _ => Vec::new(),
    }
}

/// The spacing when x, y and z are all known.
fn full_spacing(s: [Option<f64>; 3]) -> Option<[f64; 3]> {
    Some([s[0]?, s[1]?, s[2]?])
}

/// Reads every full-resolution page; `keep` false only checks them.
/// Walks every page of a stack, decoding each; with `out`, the pages'
/// canonical bytes are appended there.
fn scan(path: &Path, mut out: Option<&mut SpillBuffer>) -> Result<TiffHeader> {
    let file = std::fs::File::open(path)?;
    let mut d = Decoder::new(BufReader::new(file)).map_err(tiff_error)?;
    let mut first: Option<(u32, u32, ColorType, VoxelType, bool)> = None;
    let mut spacing = [None; 3];
    let mut pages = 0usize;
    let mut skipped = 0usize;
    let mut index = 0usize;
    loop {
        let subfile = d
            .find_tag_unsigned::<u32>(Tag::NewSubfileType)
            .ok()
            .flatten()
            .unwrap_or(0);
        if subfile & 1 == 1 && first.is_some() {
            skipped += 1;
        } else {
            let (w, h) = d.dimensions().map_err(tiff_error)?;
            let color = d.colortype().map_err(tiff_error)?;
            if let Some((w0, h0, c0, _, _)) = first {
                if (w, h, color) != (w0, h0, c0) {
                    return Err(invalid(format!(
                        "TIFF page {} is {w}x{h} {color:?}, page 1 is {w0}x{h0} {c0:?}: a stack needs equal pages",
                        index + 1
                    )));
                }
            } else {
                spacing = page_spacing(&mut d)?;
            }
            let result = d.read_image().map_err(tiff_error)?;
            let (voxel, rgb) = voxel_of(color, &result)?;
            match first {
                Some((_, _, _, v0, _)) if v0 != voxel => {
                    return Err(invalid(format!(
                        "TIFF page {} holds {voxel} samples, page 1 {v0}",
                        index + 1
                    )))
                }
                None => first = Some((w, h, color, voxel, rgb)),
                _ => {}
            }
            let bytes = page_bytes(result, rgb);
            let want = check_limit(
                u128::from(w) * u128::from(h) * voxel.bytes_per_voxel() as u128,
                "TIFF page",
            )?;
            if bytes.len() != want {
                return Err(invalid(format!(
                    "TIFF page {} decoded to {} bytes, {w}x{h} {voxel} needs {want}",
                    index + 1,
                    bytes.len()
                )));
            }
            if let Some(out) = out.as_deref_mut() {
                out.push(&bytes)?;
            }
            pages += 1;
        }
        index += 1;
        if !d.more_images() {
            break;
        }
        d.next_image().map_err(tiff_error)?;
    }
    let (w, h, _, voxel, rgb) =
        first.ok_or_else(|| invalid("TIFF file has no full-resolution page"))?;
    let spacing = full_spacing(spacing);
    Ok(TiffHeader {
        dims: Dims::new(w as usize, h as usize, pages),
        voxel,
        spacing,
        rgb,
        skipped_pages: skipped,
    })
}

/// The pages of a stack decoded with the `tiff` crate, in memory.
fn scan_into_memory(path: &Path) -> Result<(TiffHeader, Vec<u8>)> {
    gather_in_memory(|out| scan(path, Some(out)))
}

/// A TIFF stack whose full-resolution pages are all uncompressed, in one
/// run of strips each, opened for box-by-box reading (see
/// [`crate::FileSource`]): ImageJ, tifffile and most microscopes write
/// such stacks. `None` for anything else (compression, tiles, a predictor,
/// planar samples, white-is-zero, strips out of order) and for a file this
/// walk finds anything wrong with: [`read`] then reads it whole, or says
/// what is wrong in its own words.
///
/// # Errors
/// Only when the file cannot be opened.
pub fn file_source(path: &Path) -> Result<Option<crate::FileSource>> {
    // Only an unreadable file is an error here; anything else falls back.
    std::fs::metadata(path)?;
    Ok(plain_stack(path).ok().flatten().map(|(_, source)| source))
}

/// The header and box reader of an uncompressed stack (see [`file_source`]),
/// found from the page directories alone.
fn plain_stack(path: &Path) -> Result<Option<(TiffHeader, crate::FileSource)>> {
    let mut file = std::fs::File::open(path)?;
    let mut magic = [0u8; 2];
    file.read_exact(&mut magic)?;
    let big_endian = match &magic {
        b"II" => false,
        b"MM" => true,
        _ => return Ok(None),
    };
    file.rewind()?;
    let mut d = Decoder::new(BufReader::new(file)).map_err(tiff_error)?;
    let mut offsets = Vec::new();
    let mut first: Option<(u32, u32, ColorType, VoxelType, bool)> = None;
    let mut spacing = [None; 3];
    let mut skipped = 0usize;
    loop {
        // The first value of a tag (SampleFormat has one per sample).
        let tag = |d: &mut Decoder<BufReader<std::fs::File>>, t: Tag, default: u32| {
            Ok::<u32, FormatError>(match d.find_tag(t).map_err(tiff_error)? {
                None => default,
                Some(v) => v
                    .into_u32_vec()
                    .map_err(tiff_error)?
                    .first()
                    .copied()
                    .unwrap_or(default),
            })
        };
        let subfile = tag(&mut d, Tag::NewSubfileType, 0)?;
        if subfile & 1 == 1 && first.is_some() {
            skipped += 1;
        } else {
            let (w, h) = d.dimensions().map_err(tiff_error)?;
            let color = d.colortype().map_err(tiff_error)?;
            let sample_format = tag(&mut d, Tag::SampleFormat, 1)?;
            let Some((voxel, rgb)) = plain_voxel(color, sample_format) else {
                return Ok(None);
            };
            let photometric = tag(&mut d, Tag::PhotometricInterpretation, u32::MAX)?;
            let plain = tag(&mut d, Tag::Compression, 1)? == 1
                && tag(&mut d, Tag::Predictor, 1)? == 1
                && tag(&mut d, Tag::FillOrder, 1)? == 1
                && (tag(&mut d, Tag::PlanarConfiguration, 1)? == 1
                    || matches!(color, ColorType::Gray(_)))
                && photometric
                    == if matches!(color, ColorType::Gray(_)) {
                        1
                    } else {
                        2
                    }
                && d.find_tag(Tag::TileOffsets).map_err(tiff_error)?.is_none();
            if !plain {
                return Ok(None);
            }
            match first {
                Some((w0, h0, c0, v0, _)) if (w, h, color, voxel) != (w0, h0, c0, v0) => {
                    return Err(invalid(format!(
                        "TIFF page {} is {w}x{h} {color:?}, page 1 is {w0}x{h0} {c0:?}: a stack needs equal pages",
                        offsets.len() + 1
                    )));
                }
                Some(_) => {}
                None => {
                    spacing = page_spacing(&mut d)?;
                    first = Some((w, h, color, voxel, rgb));
                }
            }
            let starts = d.get_tag_u64_vec(Tag::StripOffsets).map_err(tiff_error)?;
            let counts = d
                .get_tag_u64_vec(Tag::StripByteCounts)
                .map_err(tiff_error)?;
            let per_pixel = if rgb {
                3
            } else {
                voxel.bytes_per_voxel() as u64
            };
            let page = u64::from(w) * u64::from(h) * per_pixel;
            // One run: each strip starts where the one before it ends, and
            // together they hold exactly the page.
            let run = starts.len() == counts.len()
                && !starts.is_empty()
                && starts
                    .windows(2)
                    .zip(&counts)
                    .all(|(s, &c)| s[0].checked_add(c) == Some(s[1]))
                && counts.iter().try_fold(0u64, |a, &c| a.checked_add(c)) == Some(page);
            if !run {
                return Ok(None);
            }
            offsets.push(starts[0]);
        }
        if !d.more_images() {
            break;
        }
        d.next_image().map_err(tiff_error)?;
    }
    let (w, h, _, voxel, rgb) =
        first.ok_or_else(|| invalid("TIFF file has no full-resolution page"))?;
    let stored = crate::file_source::Stored::of(voxel, big_endian, rgb);
    let dims = Dims::new(w as usize, h as usize, offsets.len());
    let spacing = full_spacing(spacing);
    let source = crate::FileSource::open_slices(path, offsets, dims, voxel, stored)?;
    let header = TiffHeader {
        dims,
        voxel,
        spacing,
        rgb,
        skipped_pages: skipped,
    };
    let source = source.with_geometry(spacing, None, header.metadata());
    Ok(Some((header, source)))
}

/// The voxel type of pages of `color` with `SampleFormat` `format` (1
/// unsigned, 2 signed, 3 float), and whether the pages are RGB; `None` for
/// anything else (for decoded pages, [`voxel_of`]).
fn plain_voxel(color: ColorType, format: u32) -> Option<(VoxelType, bool)> {
    Some(match (color, format) {
        (ColorType::Gray(8), 1) => (VoxelType::U8, false),
        (ColorType::Gray(8), 2) => (VoxelType::I8, false),
        (ColorType::Gray(16), 1) => (VoxelType::U16, false),
        (ColorType::Gray(16), 2) => (VoxelType::I16, false),
        (ColorType::Gray(32), 1) => (VoxelType::U32, false),
        (ColorType::Gray(32), 2) => (VoxelType::I32, false),
        (ColorType::Gray(32), 3) => (VoxelType::F32, false),
        (ColorType::Gray(64), 3) => (VoxelType::F64, false),
        (ColorType::RGB(8), 1) => (VoxelType::Rgba8, true),
        (ColorType::RGBA(8), 1) => (VoxelType::Rgba8, false),
        _ => return None,
    })
}

/// The header facts of a TIFF file, with every page checked to decode
/// (decoded without keeping it; an uncompressed stack from its page
/// directories alone).
///
/// # Errors
/// Malformed or unsupported TIFF, pages of different sizes or types.
pub fn probe(path: &Path) -> Result<TiffHeader> {
    // An uncompressed stack needs no decoding: its page directories say
    // everything, and that its pages lie inside the file is checked.
    if let Ok(Some((header, _))) = plain_stack(path) {
        return Ok(header);
    }
    scan(path, None)
}

/// Reads a TIFF stack.
///
/// # Errors
/// As [`probe`].
pub fn read(path: &Path) -> Result<(Volume, TiffHeader)> {
    // An uncompressed stack is read as `encode` and `serve` read it, so
    // that every command sees the same voxels.
    if let Ok(Some((header, source))) = plain_stack(path) {
        let vol = source.read_region(&header.dims.full_box())?;
        return Ok((vol, header));
    }
    read_decoded(path)
}

/// Reads a TIFF stack by decoding every page with the `tiff` crate (what
/// [`read`] does for all but uncompressed stacks; the fuzz target compares
/// the two).
///
/// # Errors
/// As [`probe`].
pub fn read_decoded(path: &Path) -> Result<(Volume, TiffHeader)> {
    let (h, data) = scan_into_memory(path)?;
    let vol = Volume::new(h.dims, h.voxel, data)?
        .with_spacing(h.spacing)
        .with_metadata(h.metadata());
    Ok((vol, h))
}

/// A stack that [`file_source`] does not read in place (compressed pages,
/// tiles ...), decoded page by page with the `tiff` crate: into memory, or,
/// once the pages pass `spill.above` bytes, into a temporary file read box
/// by box (see [`Spill`]), so that memory stays bounded by a page.
///
/// # Errors
/// As [`read_decoded`]; also a temporary file that cannot be written.
pub fn decoded_source(path: &Path, spill: &Spill) -> Result<Decoded> {
    let mut out = SpillBuffer::new(spill, path);
    let h = scan(path, Some(&mut out))?;
    out.finish()?
        .into_decoded(path, h.dims, h.voxel, h.spacing, h.metadata())
}

/// Reads one single-page TIFF image (for image folders).
pub(crate) fn read_single(path: &Path) -> Result<(TiffHeader, Vec<u8>)> {
    let (h, data) = scan_into_memory(path)?;
    if h.dims.z != 1 {
        return Err(invalid(format!(
            "{}: a TIFF in an image folder must have one page, it has {}",
            path.display(),
            h.dims.z
        )));
    }
    Ok((h, data))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tiff::encoder::{colortype, TiffEncoder};

    #[test]
    fn stacks_of_every_sample_type_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.tif");
        {
            let mut enc = TiffEncoder::new(std::fs::File::create(&p).unwrap()).unwrap();
            for z in 0..3u16 {
                let page: Vec<u16> = (0..6).map(|i| i * 1000 + z).collect();
                enc.write_image::<colortype::Gray16>(3, 2, &page).unwrap();
            }
        }
        let (v, h) = read(&p).unwrap();
        assert_eq!(h.dims, Dims::new(3, 2, 3));
        assert_eq!(v.voxel(), VoxelType::U16);
        assert_eq!(v.voxel_bytes(1, 1, 2), &(4002u16).to_le_bytes());
        let p = dir.path().join("c.tif");
        {
            let mut enc = TiffEncoder::new(std::fs::File::create(&p).unwrap()).unwrap();
            enc.write_image::<colortype::RGB8>(2, 1, &[1, 2, 3, 4, 5, 6])
                .unwrap();
            enc.write_image::<colortype::RGB8>(2, 1, &[7, 8, 9, 10, 11, 12])
                .unwrap();
        }
        let (v, _) = read(&p).unwrap();
        assert_eq!(v.voxel(), VoxelType::Rgba8);
        assert!(v.metadata().opaque_rgb);
        assert_eq!(v.voxel_bytes(1, 0, 1), &[10, 11, 12, 255]);
        let p = dir.path().join("f.tif");
        {
            let mut enc = TiffEncoder::new(std::fs::File::create(&p).unwrap()).unwrap();
            enc.write_image::<colortype::Gray32Float>(1, 1, &[1.5])
                .unwrap();
            enc.write_image::<colortype::Gray32Float>(2, 1, &[1.5, 2.5])
                .unwrap();
        }
        let e = read(&p).unwrap_err().to_string();
        assert!(e.contains("page 2 is 2x1"), "{e}");
    }

    #[test]
    fn imagej_spacing_is_read() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("ij.tif");
        {
            let mut enc = TiffEncoder::new(std::fs::File::create(&p).unwrap()).unwrap();
            for _ in 0..2 {
                let mut img = enc.new_image::<colortype::Gray8>(2, 2).unwrap();
                img.encoder()
                    .write_tag(
                        Tag::ImageDescription,
                        "ImageJ=1.53t\nimages=2\nslices=2\nunit=micron\nspacing=2.5\n",
                    )
                    .unwrap();
                img.resolution(
                    tiff::tags::ResolutionUnit::None,
                    tiff::encoder::Rational { n: 4, d: 1 },
                );
                img.write_data(&[1, 2, 3, 4]).unwrap();
            }
        }
        let (_, h) = read(&p).unwrap();
        let s = h.spacing.unwrap();
        assert!(
            (s[0] - 0.25e-3).abs() < 1e-12 && (s[2] - 2.5e-3).abs() < 1e-12,
            "{s:?}"
        );
    }

    #[test]
    fn garbage_fails_cleanly() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("g.tif");
        for bytes in [
            &b"II*\0\xff\xff\xff\x7f"[..],
            b"MM\0*\0\0\0\x08\0\x01",
            b"not a tiff",
        ] {
            std::fs::write(&p, bytes).unwrap();
            let e = read(&p).unwrap_err().to_string();
            assert!(!e.contains('\n'), "{e}");
        }
    }
}
