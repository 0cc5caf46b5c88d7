//! NIfTI-1 single-file volumes (`.nii`, `.nii.gz`), read and write.
//!
//! Written by hand rather than with a general NIfTI library so that every
//! header field is checked against the bytes actually present before any
//! buffer is sized by it (a `.nii.gz` buffer grows only as data arrives).
//!
//! Voxel types: `u8` (2), `i16` (4), `u16` (512), `f32` (16), `rgba8`
//! (RGBA32, 2304), RGB24 (128, read as `rgba8` with alpha 255), and
//! `rgbab64` as a 5-component `u16` vector (intent 1007, `dim[5] = 5`,
//! intent name `volstream rgbab64`), so VOLC converts without loss.

use crate::error::{invalid, FormatError, Result};
use std::io::{Read, Write};
use std::path::Path;
use volstream_volume::{Dims, Volume, VoxelType};

/// Size of a NIfTI-1 header.
pub const HEADER_LEN: usize = 348;
const INTENT_VECTOR: i16 = 1007;
const RGBAB64_INTENT_NAME: &[u8] = b"volstream rgbab64";

/// What a NIfTI header says beyond the voxels.
#[derive(Clone, Debug, PartialEq)]
pub struct NiftiHeader {
    /// Dimensions.
    pub dims: Dims,
    /// Voxel type the data becomes.
    pub voxel: VoxelType,
    /// The NIfTI datatype code.
    pub datatype: i16,
    /// Spacing from pixdim, when positive.
    pub spacing: Option<[f64; 3]>,
    /// Origin from qoffset (qform) or the sform translation.
    pub origin: Option<[f64; 3]>,
    /// `scl_slope` and `scl_inter` when they define a scaling (kept as
    /// metadata, never applied to the stored values).
    pub scaling: Option<(f64, f64)>,
    /// Byte offset of the voxel data.
    pub vox_offset: u64,
    /// True for big-endian files.
    pub big_endian: bool,
    /// Components per voxel as stored (planar for the rgbab64 vector).
    planar_components: usize,
}

impl NiftiHeader {
    /// Bytes of voxel data the header describes.
    pub fn data_len(&self) -> Option<u64> {
        let per = match self.datatype {
            128 => 3u64,
            _ => self.voxel.bytes_per_voxel() as u64,
        };
        (self.dims.voxel_count()? as u64).checked_mul(per)
    }
}

fn get<const N: usize>(h: &[u8], at: usize) -> [u8; N] {
    let mut b = [0u8; N];
    b.copy_from_slice(&h[at..at + N]);
    b
}

/// Parses a NIfTI-1 header (the first [`HEADER_LEN`] bytes).
///
/// # Errors
/// [`FormatError::Invalid`] for a malformed header, [`FormatError::Unsupported`]
/// for valid headers this reader does not handle (4-D data, other datatypes).
pub fn parse_header(h: &[u8]) -> Result<NiftiHeader> {
    if h.len() < HEADER_LEN {
        return Err(invalid(format!(
            "truncated NIfTI header: {} bytes, expected {HEADER_LEN}",
            h.len()
        )));
    }
    let big_endian = match (i32::from_le_bytes(get(h, 0)), i32::from_be_bytes(get(h, 0))) {
        (348, _) => false,
        (_, 348) => true,
        (n, _) if n == 540 || i32::from_be_bytes(get(h, 0)) == 540 => {
            return Err(FormatError::Unsupported(
                "NIfTI-2 headers are not read yet".into(),
            ))
        }
        (n, _) => {
            return Err(invalid(format!(
                "not a NIfTI-1 file: sizeof_hdr is {n}, expected 348"
            )))
        }
    };
    let i16_at = |at: usize| {
        let b = get::<2>(h, at);
        if big_endian {
            i16::from_be_bytes(b)
        } else {
            i16::from_le_bytes(b)
        }
    };
    let f32_at = |at: usize| {
        let b = get::<4>(h, at);
        f64::from(if big_endian {
            f32::from_be_bytes(b)
        } else {
            f32::from_le_bytes(b)
        })
    };
    let magic = &h[344..348];
    if magic == b"ni1\0" {
        return Err(FormatError::Unsupported(
            "two-file NIfTI (.hdr/.img) is not read; convert it to a single .nii".into(),
        ));
    }
    if magic != b"n+1\0" {
        return Err(invalid(format!(
            "not a NIfTI-1 file: magic is {magic:?}, expected \"n+1\\0\""
        )));
    }
    let dim: [i16; 8] = std::array::from_fn(|i| i16_at(40 + 2 * i));
    let ndim = dim[0];
    if !(1..=7).contains(&ndim) {
        return Err(invalid(format!("dim[0] is {ndim}, expected 1..=7")));
    }
    for (i, &d) in dim.iter().enumerate().take(ndim as usize + 1).skip(1) {
        if d < 1 {
            return Err(invalid(format!("dim[{i}] is {d}, expected at least 1")));
        }
    }
    let extent = |i: usize| {
        if i <= ndim as usize {
            dim[i] as usize
        } else {
            1
        }
    };
    let datatype = i16_at(70);
    let bitpix = i16_at(72);
    let intent = i16_at(68);
    let vector5 = intent == INTENT_VECTOR && extent(4) == 1 && extent(5) == 5 && datatype == 512;
    for i in 4..=7 {
        if extent(i) != 1 && !(vector5 && i == 5) {
            return Err(FormatError::Unsupported(format!(
                "dim[{i}] is {}: only 3-D volumes are read (4-D and vector data are not)",
                extent(i)
            )));
        }
    }
    let (voxel, want_bits) = match datatype {
        2 => (VoxelType::U8, 8),
        4 => (VoxelType::I16, 16),
        512 if vector5 => (VoxelType::Rgbab64, 16),
        512 => (VoxelType::U16, 16),
        16 => (VoxelType::F32, 32),
        128 => (VoxelType::Rgba8, 24),
        2304 => (VoxelType::Rgba8, 32),
        other => {
            return Err(FormatError::Unsupported(format!(
                "NIfTI datatype {other} ({}) is not read yet; supported: uint8, int16, uint16, float32, rgb24, rgba32",
                datatype_name(other)
            )))
        }
    };
    if bitpix != want_bits {
        return Err(invalid(format!(
            "bitpix is {bitpix}, datatype {datatype} needs {want_bits}"
        )));
    }
    let vox_offset = f32_at(108);
    if !vox_offset.is_finite()
        || vox_offset < HEADER_LEN as f64
        || vox_offset > f64::from(1u32 << 30)
    {
        return Err(invalid(format!(
            "vox_offset is {vox_offset}, expected at least {HEADER_LEN}"
        )));
    }
    let pix = [f32_at(80), f32_at(84), f32_at(88)];
    let spacing = pix.iter().all(|p| p.is_finite() && *p > 0.0).then_some(pix);
    let slope = f32_at(112);
    let inter = f32_at(116);
    let scaling = (slope.is_finite() && slope != 0.0 && !(slope == 1.0 && inter == 0.0))
        .then_some((slope, if inter.is_finite() { inter } else { 0.0 }));
    let qform = i16_at(252);
    let sform = i16_at(254);
    let origin = if qform > 0 {
        Some([f32_at(268), f32_at(272), f32_at(276)])
    } else if sform > 0 {
        Some([f32_at(292), f32_at(308), f32_at(324)])
    } else {
        None
    }
    .filter(|o| o.iter().all(|v| v.is_finite()));
    Ok(NiftiHeader {
        dims: Dims::new(extent(1), extent(2), extent(3)),
        voxel,
        datatype,
        spacing,
        origin,
        scaling,
        vox_offset: vox_offset as u64,
        big_endian,
        planar_components: if vector5 { 5 } else { 1 },
    })
}

fn datatype_name(code: i16) -> &'static str {
    match code {
        1 => "binary",
        8 => "int32",
        32 => "complex64",
        64 => "float64",
        256 => "int8",
        768 => "uint32",
        1024 => "int64",
        1280 => "uint64",
        _ => "unknown",
    }
}

/// True when the path names a gzip-compressed NIfTI file.
pub fn is_gz(path: &Path) -> bool {
    path.to_string_lossy().to_ascii_lowercase().ends_with(".gz")
}

fn open_reader(path: &Path) -> Result<(Box<dyn Read>, Option<u64>)> {
    let file = std::fs::File::open(path)?;
    let len = file.metadata()?.len();
    let buf = std::io::BufReader::with_capacity(1 << 16, file);
    if is_gz(path) {
        Ok((Box::new(flate2::read::MultiGzDecoder::new(buf)), None))
    } else {
        Ok((Box::new(buf), Some(len)))
    }
}

fn read_header_from(r: &mut dyn Read) -> Result<NiftiHeader> {
    let mut h = Vec::with_capacity(HEADER_LEN);
    r.take(HEADER_LEN as u64)
        .read_to_end(&mut h)
        .map_err(gz_error)?;
    parse_header(&h)
}

fn gz_error(e: std::io::Error) -> FormatError {
    if e.kind() == std::io::ErrorKind::InvalidInput || e.kind() == std::io::ErrorKind::InvalidData {
        invalid(format!("corrupt gzip stream: {e}"))
    } else {
        FormatError::Io(e)
    }
}

/// Reads the header of a `.nii` or `.nii.gz` file.
///
/// # Errors
/// As [`parse_header`], plus I/O errors.
///
/// The voxel data is checked to be present: by the file length for `.nii`,
/// by streaming through the decompressed data (without keeping it) for
/// `.nii.gz`.
pub fn probe(path: &Path) -> Result<NiftiHeader> {
    let (mut r, file_len) = open_reader(path)?;
    let h = read_header_from(&mut r)?;
    let need = h
        .data_len()
        .and_then(|n| n.checked_add(h.vox_offset))
        .ok_or_else(|| invalid(format!("dimensions {} overflow", h.dims)))?;
    let have = match file_len {
        Some(len) => len,
        None => {
            HEADER_LEN as u64
                + std::io::copy(
                    &mut (&mut r).take(need - HEADER_LEN as u64),
                    &mut std::io::sink(),
                )
                .map_err(gz_error)?
        }
    };
    if have < need {
        return Err(invalid(format!(
            "truncated NIfTI file: {} voxels of {} need {need} bytes with the header, found {have}",
            h.dims, h.voxel
        )));
    }
    Ok(h)
}

/// Reads a `.nii` or `.nii.gz` volume.
///
/// # Errors
/// As [`parse_header`]; a file shorter than its header says is truncated.
pub fn read(path: &Path) -> Result<(Volume, NiftiHeader)> {
    let (mut r, file_len) = open_reader(path)?;
    let h = read_header_from(&mut r)?;
    let data_len = h
        .data_len()
        .ok_or_else(|| invalid(format!("dimensions {} overflow", h.dims)))?;
    if let Some(len) = file_len {
        let need = h.vox_offset.checked_add(data_len);
        if need.is_none_or(|n| n > len) {
            return Err(invalid(format!(
                "truncated NIfTI file: {} voxels of {} need {} bytes from offset {}, the file has {len}",
                h.dims,
                h.voxel,
                data_len,
                h.vox_offset
            )));
        }
    }
    // Skip extensions up to vox_offset.
    let skip = h.vox_offset - HEADER_LEN as u64;
    let skipped =
        std::io::copy(&mut (&mut r).take(skip), &mut std::io::sink()).map_err(gz_error)?;
    if skipped != skip {
        return Err(invalid(format!(
            "truncated NIfTI file: ends before vox_offset {}",
            h.vox_offset
        )));
    }
    // Grows with the data actually present, never sized by the header alone.
    let mut raw = Vec::new();
    (&mut r)
        .take(data_len)
        .read_to_end(&mut raw)
        .map_err(gz_error)?;
    if raw.len() as u64 != data_len {
        return Err(invalid(format!(
            "truncated NIfTI data: {} voxels of {} need {data_len} bytes, found {}",
            h.dims,
            h.voxel,
            raw.len()
        )));
    }
    let data = to_canonical(&h, raw);
    let vol = Volume::new(h.dims, h.voxel, data)?
        .with_spacing(h.spacing)
        .with_origin(h.origin);
    Ok((vol, h))
}

fn to_canonical(h: &NiftiHeader, mut raw: Vec<u8>) -> Vec<u8> {
    let cb = h.voxel.component_bytes();
    if h.big_endian && cb > 1 {
        for c in raw.chunks_exact_mut(cb) {
            c.reverse();
        }
    }
    if h.datatype == 128 {
        let mut out = Vec::with_capacity(raw.len() / 3 * 4);
        for px in raw.chunks_exact(3) {
            out.extend_from_slice(&[px[0], px[1], px[2], 255]);
        }
        return out;
    }
    if h.planar_components > 1 {
        // Component planes (NIfTI's dim[5] is slowest) to interleaved.
        let k = h.planar_components;
        let n = raw.len() / (k * cb);
        let mut out = vec![0u8; raw.len()];
        for c in 0..k {
            for i in 0..n {
                let s = (c * n + i) * cb;
                let d = (i * k + c) * cb;
                out[d..d + cb].copy_from_slice(&raw[s..s + cb]);
            }
        }
        return out;
    }
    raw
}

/// Builds a NIfTI-1 header (little-endian, `vox_offset` 352) for a volume.
pub fn build_header(vol: &Volume) -> Result<[u8; 352]> {
    let mut h = [0u8; 352];
    let dims = vol.dims();
    let to_i16 = |n: usize| {
        i16::try_from(n).map_err(|_| {
            FormatError::Usage(format!(
                "extent {n} does not fit NIfTI-1's 16-bit dimensions"
            ))
        })
    };
    let (datatype, bitpix, intent, ndim, vec5) = match vol.voxel() {
        VoxelType::U8 => (2i16, 8i16, 0i16, 3i16, false),
        VoxelType::I16 => (4, 16, 0, 3, false),
        VoxelType::U16 => (512, 16, 0, 3, false),
        VoxelType::F32 => (16, 32, 0, 3, false),
        VoxelType::Rgba8 => (2304, 32, 0, 3, false),
        VoxelType::Rgbab64 => (512, 16, INTENT_VECTOR, 5, true),
        other => {
            return Err(FormatError::IncompatibleVoxel {
                format: "NIfTI",
                voxel: other,
                hint: String::new(),
            })
        }
    };
    let put_i16 =
        |h: &mut [u8; 352], at: usize, v: i16| h[at..at + 2].copy_from_slice(&v.to_le_bytes());
    let put_f32 = |h: &mut [u8; 352], at: usize, v: f64| {
        h[at..at + 4].copy_from_slice(&(v as f32).to_le_bytes())
    };
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    h[38] = b'r';
    let dim = [
        ndim,
        to_i16(dims.x)?,
        to_i16(dims.y)?,
        to_i16(dims.z)?,
        1,
        if vec5 { 5 } else { 1 },
        1,
        1,
    ];
    for (i, d) in dim.iter().enumerate() {
        put_i16(&mut h, 40 + 2 * i, *d);
    }
    put_i16(&mut h, 68, intent);
    put_i16(&mut h, 70, datatype);
    put_i16(&mut h, 72, bitpix);
    let spacing = vol.spacing().unwrap_or([1.0; 3]);
    let origin = vol.origin().unwrap_or([0.0; 3]);
    put_f32(&mut h, 76, 1.0); // qfac
    for (i, s) in spacing.iter().enumerate() {
        put_f32(&mut h, 80 + 4 * i, *s);
    }
    for i in 4..8 {
        put_f32(&mut h, 76 + 4 * i, 1.0);
    }
    put_f32(&mut h, 108, 352.0);
    h[123] = 2 | 8; // mm, seconds
    let descrip = b"volstream";
    h[148..148 + descrip.len()].copy_from_slice(descrip);
    put_i16(&mut h, 252, 1); // qform: scanner, identity rotation
    put_i16(&mut h, 254, 1); // sform: diagonal spacing plus origin
    for (i, o) in origin.iter().enumerate() {
        put_f32(&mut h, 268 + 4 * i, *o);
    }
    for row in 0..3 {
        put_f32(&mut h, 280 + 16 * row + 4 * row, spacing[row]);
        put_f32(&mut h, 280 + 16 * row + 12, origin[row]);
    }
    if vec5 {
        h[328..328 + RGBAB64_INTENT_NAME.len()].copy_from_slice(RGBAB64_INTENT_NAME);
    }
    h[344..348].copy_from_slice(b"n+1\0");
    Ok(h)
}

/// Writes a volume as NIfTI-1 to `w` (`.nii` bytes; the caller gzips).
///
/// # Errors
/// Unsupported voxel types or extents beyond NIfTI-1's 16-bit dimensions.
pub fn write_to(vol: &Volume, w: &mut dyn Write) -> Result<()> {
    w.write_all(&build_header(vol)?)?;
    if vol.voxel() == VoxelType::Rgbab64 {
        // Interleaved to component planes.
        let data = vol.data();
        let n = data.len() / 10;
        let mut plane = Vec::with_capacity(n * 2);
        for c in 0..5 {
            plane.clear();
            for i in 0..n {
                plane.extend_from_slice(&data[i * 10 + 2 * c..i * 10 + 2 * c + 2]);
            }
            w.write_all(&plane)?;
        }
    } else {
        w.write_all(vol.data())?;
    }
    Ok(())
}

/// Writes a volume to a `.nii` or `.nii.gz` path atomically.
///
/// # Errors
/// As [`write_to`], plus I/O errors.
pub fn write(vol: &Volume, path: &Path) -> Result<()> {
    let gz = is_gz(path);
    build_header(vol)?; // fail before creating anything
    crate::vol::write_atomic_with(path, |w| {
        if gz {
            let mut enc = flate2::write::GzEncoder::new(w, flate2::Compression::new(6));
            write_to(vol, &mut enc)?;
            enc.finish()?;
            Ok(())
        } else {
            write_to(vol, w)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_every_type() {
        let dir = tempfile::tempdir().unwrap();
        for voxel in [
            VoxelType::U8,
            VoxelType::I16,
            VoxelType::U16,
            VoxelType::F32,
            VoxelType::Rgba8,
            VoxelType::Rgbab64,
        ] {
            let dims = Dims::new(3, 5, 2);
            let n = dims.byte_len(voxel).unwrap();
            let mut data: Vec<u8> = (0..n).map(|i| (i * 31 % 256) as u8).collect();
            if voxel == VoxelType::F32 {
                for c in data.chunks_exact_mut(4) {
                    c[3] = 0x40; // finite floats
                }
            }
            let v = Volume::new(dims, voxel, data)
                .unwrap()
                .with_spacing(Some([0.5, 1.25, 3.0]))
                .with_origin(Some([-10.0, 2.5, 7.0]));
            for name in ["a.nii", "a.nii.gz"] {
                let p = dir.path().join(format!("{voxel}-{name}"));
                write(&v, &p).unwrap();
                let (back, h) = read(&p).unwrap();
                assert_eq!(back, v, "{voxel} {name}");
                assert_eq!(h.scaling, None);
            }
        }
    }

    #[test]
    fn truncated_and_absurd_headers_fail() {
        let v = Volume::zeros(Dims::new(4, 4, 4), VoxelType::U8).unwrap();
        let mut bytes = Vec::new();
        write_to(&v, &mut bytes).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.nii");
        std::fs::write(&p, &bytes[..bytes.len() - 1]).unwrap();
        assert!(read(&p).unwrap_err().to_string().contains("truncated"));
        let mut huge = bytes.clone();
        for i in 1..4 {
            huge[40 + 2 * i..42 + 2 * i].copy_from_slice(&i16::MAX.to_le_bytes());
        }
        std::fs::write(&p, &huge).unwrap();
        assert!(read(&p).unwrap_err().to_string().contains("truncated"));
        let mut neg = bytes.clone();
        neg[42..44].copy_from_slice(&(-3i16).to_le_bytes());
        assert!(parse_header(&neg)
            .unwrap_err()
            .to_string()
            .contains("dim[1] is -3"));
        let mut dt = bytes;
        dt[70..72].copy_from_slice(&64i16.to_le_bytes());
        assert!(matches!(
            parse_header(&dt),
            Err(FormatError::Unsupported(_))
        ));
    }
}
