//! NIfTI-1 and NIfTI-2 single-file volumes (`.nii`, `.nii.gz`), read and
//! write.
//!
//! Written by hand rather than with a general NIfTI library so that every
//! header field is checked against the bytes actually present before any
//! buffer is sized by it (a `.nii.gz` buffer grows only as data arrives).
//!
//! Datatypes: `uint8` (2), `int8` (256), `int16` (4), `uint16` (512),
//! `int32` (8), `uint32` (768), `float32` (16), `float64` (64), RGB24 (128,
//! read as `rgba8` with alpha 255 and written back as RGB24), RGBA32
//! (2304), and volstream's `rgbab64` as a 5-component `u16` vector (intent
//! 1007, `dim[5] = 5`, intent name `volstream rgbab64`), so VOLC converts
//! without loss.
//!
//! Geometry: `pixdim[1..3]` is the spacing; the qform (quaternion, qfac,
//! qoffset) and the sform (`srow_*`) are both kept with their codes
//! ([`volstream_volume::NiftiXforms`]) and written back unchanged; the
//! volume's orientation and origin come from the sform when `sform_code >
//! 0`, else from the qform (the choice nibabel makes). `scl_slope` and
//! `scl_inter` are kept as metadata, never applied to the stored values.
//!
//! The writer writes NIfTI-1 when every extent fits its 16-bit dimensions
//! and NIfTI-2 otherwise.

use crate::error::{invalid, FormatError, Result};
use std::io::{Read, Write};
use std::path::Path;
use volstream_volume::vec3::length;
use volstream_volume::{
    Affine, Dims, Metadata, NiftiXforms, Orientation, Scaling, Space, Volume, VoxelType,
};

/// Size of a NIfTI-1 header.
pub const HEADER_LEN: usize = 348;
/// Size of a NIfTI-2 header.
pub const HEADER2_LEN: usize = 540;
const INTENT_VECTOR: i16 = 1007;
const RGBAB64_INTENT_NAME: &[u8] = b"volstream rgbab64";
const MAGIC2: &[u8; 8] = b"n+2\0\r\n\x1a\n";

/// What a NIfTI header says beyond the voxels.
#[derive(Clone, Debug, PartialEq)]
pub struct NiftiHeader {
    /// 1 for NIfTI-1, 2 for NIfTI-2.
    pub version: u8,
    /// Dimensions.
    pub dims: Dims,
    /// Voxel type the data becomes.
    pub voxel: VoxelType,
    /// The NIfTI datatype code.
    pub datatype: i16,
    /// Spacing from pixdim, when positive.
    pub spacing: Option<[f64; 3]>,
    /// Origin from the sform translation (`sform_code > 0`) or qoffset
    /// (`qform_code > 0`), in RAS.
    pub origin: Option<[f64; 3]>,
    /// `scl_slope` and `scl_inter` when they define a scaling (kept as
    /// metadata, never applied to the stored values).
    pub scaling: Option<(f64, f64)>,
    /// Orientation, scaling and both transforms with their codes.
    pub metadata: Metadata,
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
        (self.dims.voxel_count()? as u64).checked_mul(self.stored_bytes_per_voxel())
    }

    fn stored_bytes_per_voxel(&self) -> u64 {
        match self.datatype {
            128 => 3,
            _ => self.voxel.bytes_per_voxel() as u64,
        }
    }

    fn header_len(&self) -> usize {
        if self.version == 2 {
            HEADER2_LEN
        } else {
            HEADER_LEN
        }
    }
}

/// Little- or big-endian field access to a header.
struct Fields<'a> {
    h: &'a [u8],
    big: bool,
}

impl Fields<'_> {
    fn bytes<const N: usize>(&self, at: usize) -> [u8; N] {
        let mut b = [0u8; N];
        b.copy_from_slice(&self.h[at..at + N]);
        if self.big {
            b.reverse();
        }
        b
    }
    fn i16(&self, at: usize) -> i16 {
        i16::from_le_bytes(self.bytes(at))
    }
    fn i32(&self, at: usize) -> i32 {
        i32::from_le_bytes(self.bytes(at))
    }
    fn i64(&self, at: usize) -> i64 {
        i64::from_le_bytes(self.bytes(at))
    }
    fn f32(&self, at: usize) -> f64 {
        f64::from(f32::from_le_bytes(self.bytes(at)))
    }
    fn f64(&self, at: usize) -> f64 {
        f64::from_le_bytes(self.bytes(at))
    }
}

/// The raw fields both header versions share, before checks.
struct RawHeader {
    version: u8,
    dim: [i64; 8],
    intent: i16,
    datatype: i16,
    bitpix: i16,
    pixdim: [f64; 8],
    vox_offset: f64,
    slope: f64,
    inter: f64,
    qform_code: i16,
    sform_code: i16,
    quatern: [f64; 3],
    qoffset: [f64; 3],
    srow: Affine,
}

fn raw_v1(f: &Fields<'_>) -> Result<RawHeader> {
    let magic = &f.h[344..348];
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
    Ok(RawHeader {
        version: 1,
        dim: std::array::from_fn(|i| i64::from(f.i16(40 + 2 * i))),
        intent: f.i16(68),
        datatype: f.i16(70),
        bitpix: f.i16(72),
        pixdim: std::array::from_fn(|i| f.f32(76 + 4 * i)),
        vox_offset: f.f32(108),
        slope: f.f32(112),
        inter: f.f32(116),
        qform_code: f.i16(252),
        sform_code: f.i16(254),
        quatern: [f.f32(256), f.f32(260), f.f32(264)],
        qoffset: [f.f32(268), f.f32(272), f.f32(276)],
        srow: std::array::from_fn(|r| std::array::from_fn(|c| f.f32(280 + 16 * r + 4 * c))),
    })
}

fn raw_v2(f: &Fields<'_>) -> Result<RawHeader> {
    let magic = &f.h[4..12];
    if magic != MAGIC2 {
        if &magic[..4] == b"ni2\0" {
            return Err(FormatError::Unsupported(
                "two-file NIfTI-2 (.hdr/.img) is not read; convert it to a single .nii".into(),
            ));
        }
        return Err(invalid(format!(
            "not a NIfTI-2 file: magic is {magic:?}, expected \"n+2\\0\\r\\n\\x1a\\n\""
        )));
    }
    let code = |at: usize| {
        let v = f.i32(at);
        i16::try_from(v).map_err(|_| invalid(format!("transform code {v} is out of range")))
    };
    let intent = f.i32(504);
    Ok(RawHeader {
        version: 2,
        dim: std::array::from_fn(|i| f.i64(16 + 8 * i)),
        intent: i16::try_from(intent).unwrap_or(i16::MAX),
        datatype: f.i16(12),
        bitpix: f.i16(14),
        pixdim: std::array::from_fn(|i| f.f64(104 + 8 * i)),
        vox_offset: f.i64(168) as f64,
        slope: f.f64(176),
        inter: f.f64(184),
        qform_code: code(344)?,
        sform_code: code(348)?,
        quatern: [f.f64(352), f.f64(360), f.f64(368)],
        qoffset: [f.f64(376), f.f64(384), f.f64(392)],
        srow: std::array::from_fn(|r| std::array::from_fn(|c| f.f64(400 + 32 * r + 8 * c))),
    })
}

/// Which header version the first four bytes announce, and its byte order.
fn sniff_version(h: &[u8]) -> Result<(u8, bool)> {
    if h.len() < 4 {
        return Err(invalid(format!(
            "truncated NIfTI header: {} bytes, expected {HEADER_LEN}",
            h.len()
        )));
    }
    let b = [h[0], h[1], h[2], h[3]];
    match (i32::from_le_bytes(b), i32::from_be_bytes(b)) {
        (348, _) => Ok((1, false)),
        (_, 348) => Ok((1, true)),
        (540, _) => Ok((2, false)),
        (_, 540) => Ok((2, true)),
        (n, _) => Err(invalid(format!(
            "not a NIfTI file: sizeof_hdr is {n}, expected 348 (NIfTI-1) or 540 (NIfTI-2)"
        ))),
    }
}

/// Parses a NIfTI-1 (348 bytes) or NIfTI-2 (540 bytes) header.
///
/// # Errors
/// [`FormatError::Invalid`] for a malformed header, [`FormatError::Unsupported`]
/// for valid headers this reader does not handle (4-D data, other datatypes).
pub fn parse_header(h: &[u8]) -> Result<NiftiHeader> {
    let (version, big) = sniff_version(h)?;
    let need = if version == 2 {
        HEADER2_LEN
    } else {
        HEADER_LEN
    };
    if h.len() < need {
        return Err(invalid(format!(
            "truncated NIfTI-{version} header: {} bytes, expected {need}",
            h.len()
        )));
    }
    let f = Fields { h, big };
    let r = if version == 2 {
        raw_v2(&f)?
    } else {
        raw_v1(&f)?
    };
    check(r, big)
}

fn check(r: RawHeader, big_endian: bool) -> Result<NiftiHeader> {
    let dim = r.dim;
    let ndim = dim[0];
    if !(1..=7).contains(&ndim) {
        return Err(invalid(format!("dim[0] is {ndim}, expected 1..=7")));
    }
    for (i, &d) in dim.iter().enumerate().take(ndim as usize + 1).skip(1) {
        if d < 1 {
            return Err(invalid(format!("dim[{i}] is {d}, expected at least 1")));
        }
    }
    let extent = |i: usize| -> Result<usize> {
        if i <= ndim as usize {
            usize::try_from(dim[i]).map_err(|_| invalid(format!("dim[{i}] is too large")))
        } else {
            Ok(1)
        }
    };
    let datatype = r.datatype;
    let vector5 =
        r.intent == INTENT_VECTOR && extent(4)? == 1 && extent(5)? == 5 && datatype == 512;
    for i in 4..=7 {
        let e = extent(i)?;
        if e != 1 && !(vector5 && i == 5) {
            return Err(FormatError::Unsupported(format!(
                "dim[{i}] is {e}: only 3-D volumes are read (4-D and vector data are not)"
            )));
        }
    }
    let (voxel, want_bits) = match datatype {
        2 => (VoxelType::U8, 8),
        256 => (VoxelType::I8, 8),
        4 => (VoxelType::I16, 16),
        512 if vector5 => (VoxelType::Rgbab64, 16),
        512 => (VoxelType::U16, 16),
        8 => (VoxelType::I32, 32),
        768 => (VoxelType::U32, 32),
        16 => (VoxelType::F32, 32),
        64 => (VoxelType::F64, 64),
        128 => (VoxelType::Rgba8, 24),
        2304 => (VoxelType::Rgba8, 32),
        other => {
            return Err(FormatError::Unsupported(format!(
                "NIfTI datatype {other} ({}) is not read; supported: uint8, int8, int16, uint16, int32, uint32, float32, float64, rgb24, rgba32",
                datatype_name(other)
            )))
        }
    };
    if r.bitpix != want_bits {
        return Err(invalid(format!(
            "bitpix is {}, datatype {datatype} needs {want_bits}",
            r.bitpix
        )));
    }
    let min_offset = if r.version == 2 {
        HEADER2_LEN
    } else {
        HEADER_LEN
    };
    let vox_offset = r.vox_offset;
    if !vox_offset.is_finite()
        || vox_offset < min_offset as f64
        || vox_offset > f64::from(1u32 << 30)
    {
        return Err(invalid(format!(
            "vox_offset is {vox_offset}, expected at least {min_offset}"
        )));
    }
    let pix = [r.pixdim[1], r.pixdim[2], r.pixdim[3]];
    let spacing = pix.iter().all(|p| p.is_finite() && *p > 0.0).then_some(pix);
    let (slope, inter) = (r.slope, r.inter);
    let scaling = (slope.is_finite() && slope != 0.0 && !(slope == 1.0 && inter == 0.0))
        .then_some((slope, if inter.is_finite() { inter } else { 0.0 }));
    let finite = |m: &Affine| m.iter().flatten().all(|v| v.is_finite());
    let qform = (r.qform_code > 0)
        .then(|| quatern_to_affine(r.quatern, r.qoffset, r.pixdim))
        .filter(finite);
    let sform = (r.sform_code > 0).then_some(r.srow).filter(finite);
    let primary = sform.or(qform);
    let origin = primary.map(|m| [m[0][3], m[1][3], m[2][3]]);
    let orientation = primary.and_then(|m| {
        let mut directions = [[0.0; 3]; 3];
        for (a, d) in directions.iter_mut().enumerate() {
            let col = [m[0][a], m[1][a], m[2][a]];
            let n = length(col);
            if n <= 0.0 {
                return None;
            }
            *d = col.map(|v| v / n);
        }
        Some(Orientation {
            space: Space::Ras,
            directions,
        })
    });
    let metadata = Metadata {
        orientation,
        scaling: scaling.map(|(slope, inter)| Scaling { slope, inter }),
        nifti: (qform.is_some() || sform.is_some()).then_some(NiftiXforms {
            qform_code: if qform.is_some() { r.qform_code } else { 0 },
            sform_code: if sform.is_some() { r.sform_code } else { 0 },
            qform,
            sform,
        }),
        opaque_rgb: datatype == 128,
    };
    Ok(NiftiHeader {
        version: r.version,
        dims: Dims::new(extent(1)?, extent(2)?, extent(3)?),
        voxel,
        datatype,
        spacing,
        origin,
        scaling,
        metadata,
        vox_offset: vox_offset as u64,
        big_endian,
        planar_components: if vector5 { 5 } else { 1 },
    })
}

/// The qform affine from quaternion `(b, c, d)`, `qoffset` and `pixdim`
/// (with `qfac = pixdim[0]`), as `nifti1_io`'s `quatern_to_mat44`.
pub fn quatern_to_affine(q: [f64; 3], offset: [f64; 3], pixdim: [f64; 8]) -> Affine {
    let [mut b, mut c, mut d] = q;
    let s = b * b + c * c + d * d;
    let a = if 1.0 - s < 1e-7 {
        let n = s.sqrt();
        if n > 0.0 {
            b /= n;
            c /= n;
            d /= n;
        }
        0.0
    } else {
        (1.0 - s).sqrt()
    };
    let r = [
        [
            a * a + b * b - c * c - d * d,
            2.0 * (b * c - a * d),
            2.0 * (b * d + a * c),
        ],
        [
            2.0 * (b * c + a * d),
            a * a + c * c - b * b - d * d,
            2.0 * (c * d - a * b),
        ],
        [
            2.0 * (b * d - a * c),
            2.0 * (c * d + a * b),
            a * a + d * d - c * c - b * b,
        ],
    ];
    let pos = |v: f64| if v > 0.0 && v.is_finite() { v } else { 1.0 };
    let qfac = if pixdim[0] < 0.0 { -1.0 } else { 1.0 };
    let z = [pos(pixdim[1]), pos(pixdim[2]), pos(pixdim[3]) * qfac];
    std::array::from_fn(|row| {
        [
            r[row][0] * z[0],
            r[row][1] * z[1],
            r[row][2] * z[2],
            offset[row],
        ]
    })
}

/// Quaternion `(b, c, d)`, `qfac` and zooms of an affine, as
/// `nifti1_io`'s `mat44_to_quatern` (a sheared matrix is replaced by the
/// nearest rotation, its polar factor).
pub fn affine_to_quatern(m: &Affine) -> ([f64; 3], f64, [f64; 3]) {
    let mut cols = [[0.0; 3]; 3];
    let mut zooms = [1.0; 3];
    for a in 0..3 {
        let col = [m[0][a], m[1][a], m[2][a]];
        let n = length(col);
        if n > 0.0 && n.is_finite() {
            zooms[a] = n;
            cols[a] = col.map(|v| v / n);
        } else {
            cols[a] = [0.0; 3];
            cols[a][a] = 1.0;
        }
    }
    // r[row][col]
    let mut r: [[f64; 3]; 3] = std::array::from_fn(|row| std::array::from_fn(|c| cols[c][row]));
    r = polar(r);
    let mut qfac = 1.0;
    if det3(&r) < 0.0 {
        qfac = -1.0;
        for row in &mut r {
            row[2] = -row[2];
        }
    }
    let (r11, r12, r13) = (r[0][0], r[0][1], r[0][2]);
    let (r21, r22, r23) = (r[1][0], r[1][1], r[1][2]);
    let (r31, r32, r33) = (r[2][0], r[2][1], r[2][2]);
    let t = r11 + r22 + r33 + 1.0;
    let (a, mut b, mut c, mut d);
    if t > 0.5 {
        a = 0.5 * t.sqrt();
        b = 0.25 * (r32 - r23) / a;
        c = 0.25 * (r13 - r31) / a;
        d = 0.25 * (r21 - r12) / a;
    } else {
        let xd = 1.0 + r11 - (r22 + r33);
        let yd = 1.0 + r22 - (r11 + r33);
        let zd = 1.0 + r33 - (r11 + r22);
        if xd > 1.0 {
            b = 0.5 * xd.sqrt();
            c = 0.25 * (r12 + r21) / b;
            d = 0.25 * (r13 + r31) / b;
            a = 0.25 * (r32 - r23) / b;
        } else if yd > 1.0 {
            c = 0.5 * yd.sqrt();
            b = 0.25 * (r12 + r21) / c;
            d = 0.25 * (r23 + r32) / c;
            a = 0.25 * (r13 - r31) / c;
        } else {
            d = 0.5 * zd.sqrt();
            b = 0.25 * (r13 + r31) / d;
            c = 0.25 * (r23 + r32) / d;
            a = 0.25 * (r21 - r12) / d;
        }
        if a < 0.0 {
            b = -b;
            c = -c;
            d = -d;
        }
    }
    ([b, c, d], qfac, zooms)
}

fn det3(r: &[[f64; 3]; 3]) -> f64 {
    r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
        - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0])
}

/// The orthogonal polar factor of `r` (Newton iteration X = (X + X^-T)/2).
fn polar(mut x: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    for _ in 0..50 {
        let d = det3(&x);
        if d.abs() < 1e-12 {
            break;
        }
        // inverse transpose = cofactor matrix / det
        let cof = |i: usize, j: usize| {
            let (i1, i2) = ((i + 1) % 3, (i + 2) % 3);
            let (j1, j2) = ((j + 1) % 3, (j + 2) % 3);
            x[i1][j1] * x[i2][j2] - x[i1][j2] * x[i2][j1]
        };
        let mut next = [[0.0; 3]; 3];
        let mut delta: f64 = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                next[i][j] = 0.5 * (x[i][j] + cof(i, j) / d);
                delta = delta.max((next[i][j] - x[i][j]).abs());
            }
        }
        x = next;
        if delta < 1e-15 {
            break;
        }
    }
    x
}

fn datatype_name(code: i16) -> &'static str {
    match code {
        1 => "binary",
        32 => "complex64",
        1024 => "int64",
        1280 => "uint64",
        1536 => "float128",
        1792 => "complex128",
        2048 => "complex256",
        _ => "unknown",
    }
}

/// True when the path names a gzip-compressed NIfTI file.
pub fn is_gz(path: &Path) -> bool {
    path.to_string_lossy().to_ascii_lowercase().ends_with(".gz")
}

/// The file's voxel-bearing reader (decompressing `.nii.gz`) and the
/// file's length in bytes (of the file opened, not of a later stat).
fn open_reader(path: &Path) -> Result<(Box<dyn Read>, u64)> {
    let file = std::fs::File::open(path)?;
    let len = file.metadata()?.len();
    let buf = std::io::BufReader::with_capacity(1 << 16, file);
    if is_gz(path) {
        Ok((Box::new(flate2::read::MultiGzDecoder::new(buf)), len))
    } else {
        Ok((Box::new(buf), len))
    }
}

/// The length of the voxel stream's file where it is read as stored
/// (`None` for `.nii.gz`, whose decompressed length is not known ahead).
fn plain_len(path: &Path, file_len: u64) -> Option<u64> {
    (!is_gz(path)).then_some(file_len)
}

fn read_header_from(r: &mut dyn Read) -> Result<NiftiHeader> {
    let mut h = Vec::with_capacity(HEADER2_LEN);
    r.take(4).read_to_end(&mut h).map_err(gz_error)?;
    let (version, _) = sniff_version(&h)?;
    let len = if version == 2 {
        HEADER2_LEN
    } else {
        HEADER_LEN
    };
    r.take(len as u64 - 4)
        .read_to_end(&mut h)
        .map_err(gz_error)?;
    parse_header(&h)
}

/// Skips what lies between the header and `vox_offset` (extensions) in a
/// reader just past the header.
fn skip_to_data(r: &mut dyn Read, h: &NiftiHeader) -> Result<()> {
    let skip = h.vox_offset - h.header_len() as u64;
    let skipped = std::io::copy(&mut r.take(skip), &mut std::io::sink()).map_err(gz_error)?;
    if skipped != skip {
        return Err(invalid(format!(
            "truncated NIfTI file: ends before vox_offset {}",
            h.vox_offset
        )));
    }
    Ok(())
}

pub(crate) fn gz_error(e: std::io::Error) -> FormatError {
    if e.kind() == std::io::ErrorKind::InvalidInput || e.kind() == std::io::ErrorKind::InvalidData {
        invalid(format!("corrupt gzip stream: {e}"))
    } else if e.kind() == std::io::ErrorKind::UnexpectedEof {
        invalid(format!("truncated gzip stream: {e}"))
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
    let file_len = plain_len(path, file_len);
    let h = read_header_from(&mut r)?;
    let hl = h.header_len() as u64;
    let need = h
        .data_len()
        .and_then(|n| n.checked_add(h.vox_offset))
        .ok_or_else(|| invalid(format!("dimensions {} overflow", h.dims)))?;
    let have = match file_len {
        Some(len) => len,
        None => {
            hl + std::io::copy(&mut (&mut r).take(need - hl), &mut std::io::sink())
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
    let file_len = plain_len(path, file_len);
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
    skip_to_data(&mut r, &h)?;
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
        .with_origin(h.origin)
        .with_metadata(h.metadata);
    Ok((vol, h))
}

/// How a NIfTI file stores its (single-plane) voxels.
fn stored_as(h: &NiftiHeader) -> crate::file_source::Stored {
    crate::file_source::Stored::of(h.voxel, h.big_endian, h.datatype == 128)
}

/// An uncompressed `.nii` opened for box-by-box reading (see
/// [`crate::FileSource`]); `None` for `.nii.gz` and for component planes
/// (the rgbab64 vector), which are read whole.
///
/// # Errors
/// As [`read`], for the header and the data's extent.
pub fn file_source(path: &Path) -> Result<Option<crate::FileSource>> {
    if is_gz(path) {
        return Ok(None);
    }
    let (mut r, _) = open_reader(path)?;
    let h = read_header_from(&mut r)?;
    if h.planar_components > 1 {
        return Ok(None);
    }
    let stored = stored_as(&h);
    let source = crate::FileSource::open(path, h.vox_offset, h.dims, h.voxel, stored)?;
    Ok(Some(source.with_geometry(h.spacing, h.origin, h.metadata)))
}

/// A `.nii.gz` whose voxels are more than `spill.above` bytes, decompressed
/// once into a temporary file and opened for box-by-box reading (see
/// [`crate::file_source::Spill`]); `None` for `.nii` (read in place by
/// [`file_source`]), for smaller volumes and for component planes, which
/// are read whole.
///
/// # Errors
/// As [`read`]; also a temporary file that cannot be written.
pub fn spilled_source(
    path: &Path,
    spill: &crate::file_source::Spill,
) -> Result<Option<crate::FileSource>> {
    if !is_gz(path) {
        return Ok(None);
    }
    let (mut r, compressed) = open_reader(path)?;
    let h = read_header_from(&mut r)?;
    let data_len = h
        .data_len()
        .ok_or_else(|| invalid(format!("dimensions {} overflow", h.dims)))?;
    if h.planar_components > 1 || !spill.wants(data_len) {
        return Ok(None);
    }
    crate::file_source::check_gzip_holds(compressed, data_len, "NIfTI data")?;
    skip_to_data(&mut r, &h)?;
    let file =
        crate::file_source::spill_stream(spill, path, &mut r, data_len, "NIfTI data", gz_error)?;
    let stored = stored_as(&h);
    let source = crate::FileSource::spilled(path, file, h.dims, h.voxel, stored)?;
    Ok(Some(source.with_geometry(h.spacing, h.origin, h.metadata)))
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

/// The datatype code, bitpix, intent and vector length NIfTI uses for a
/// volume's voxels.
fn datatype_for(vol: &Volume) -> Result<(i16, i16, i16, bool)> {
    Ok(match vol.voxel() {
        VoxelType::U8 => (2, 8, 0, false),
        VoxelType::I8 => (256, 8, 0, false),
        VoxelType::I16 => (4, 16, 0, false),
        VoxelType::U16 => (512, 16, 0, false),
        VoxelType::I32 => (8, 32, 0, false),
        VoxelType::U32 => (768, 32, 0, false),
        VoxelType::F32 => (16, 32, 0, false),
        VoxelType::F64 => (64, 64, 0, false),
        VoxelType::Rgba8 if rgb24(vol) => (128, 24, 0, false),
        VoxelType::Rgba8 => (2304, 32, 0, false),
        VoxelType::Rgbab64 => (512, 16, INTENT_VECTOR, true),
        other => {
            return Err(FormatError::IncompatibleVoxel {
                format: "NIfTI",
                voxel: other,
                hint: String::new(),
            })
        }
    })
}

/// True when an rgba8 volume is written as RGB24: its source had no alpha
/// and every alpha is still 255.
fn rgb24(vol: &Volume) -> bool {
    vol.metadata().opaque_rgb && vol.data().chunks_exact(4).all(|p| p[3] == 255)
}

/// The qform and sform (with codes) a volume is written with: NIfTI's own
/// when it came from NIfTI, else both built from its spacing, origin and
/// orientation (code 1, scanner-anatomical).
fn xforms_for(vol: &Volume) -> NiftiXforms {
    if let Some(x) = vol.metadata().nifti {
        return x;
    }
    let a = vol.affine(Space::Ras);
    NiftiXforms {
        qform_code: 1,
        sform_code: 1,
        qform: Some(a),
        sform: Some(a),
    }
}

/// Header values shared by the two versions' writers.
struct Out {
    dim: [i64; 8],
    datatype: i16,
    bitpix: i16,
    intent: i16,
    pixdim: [f64; 8],
    slope: f64,
    inter: f64,
    x: NiftiXforms,
    quatern: [f64; 3],
    qoffset: [f64; 3],
    srow: Affine,
    vec5: bool,
}

/// The header fields of `vol` as if its extents were `dims` (a volume
/// written slab by slab takes its fields from its first slab).
fn header_values(vol: &Volume, dims: Dims) -> Result<Out> {
    let (datatype, bitpix, intent, vec5) = datatype_for(vol)?;
    let to_i64 = |n: usize| {
        i64::try_from(n).map_err(|_| FormatError::Usage(format!("extent {n} is too large")))
    };
    let dim = [
        if vec5 { 5 } else { 3 },
        to_i64(dims.x)?,
        to_i64(dims.y)?,
        to_i64(dims.z)?,
        1,
        if vec5 { 5 } else { 1 },
        1,
        1,
    ];
    let spacing = vol.spacing().unwrap_or([1.0; 3]);
    let x = xforms_for(vol);
    let (quatern, qfac, qoffset) = match x.qform {
        Some(q) => {
            let (quatern, qfac, _) = affine_to_quatern(&q);
            (quatern, qfac, [q[0][3], q[1][3], q[2][3]])
        }
        None => ([0.0; 3], 1.0, [0.0; 3]),
    };
    let srow = x.sform.unwrap_or([[0.0; 4]; 3]);
    let (slope, inter) = vol
        .metadata()
        .scaling
        .map_or((0.0, 0.0), |s| (s.slope, s.inter));
    Ok(Out {
        dim,
        datatype,
        bitpix,
        intent,
        pixdim: [qfac, spacing[0], spacing[1], spacing[2], 1.0, 1.0, 1.0, 1.0],
        slope,
        inter,
        x,
        quatern,
        qoffset,
        srow,
        vec5,
    })
}

/// True when a volume needs NIfTI-2 (an extent beyond 32767).
pub fn needs_nifti2(vol: &Volume) -> bool {
    dims_need_nifti2(vol.dims())
}

fn dims_need_nifti2(dims: Dims) -> bool {
    dims.to_array().iter().any(|&n| n > i16::MAX as usize)
}

/// The header of a NIfTI file of `dims` whose other fields (voxel type,
/// spacing, placement, scaling) are `vol`'s: NIfTI-1 when every extent
/// fits 16 bits, NIfTI-2 otherwise.
///
/// # Errors
/// Unsupported voxel types.
pub(crate) fn header_for(vol: &Volume, dims: Dims) -> Result<Vec<u8>> {
    Ok(if dims_need_nifti2(dims) {
        header2(vol, dims)?.to_vec()
    } else {
        header1(vol, dims)?.to_vec()
    })
}

/// Builds a NIfTI-1 header (little-endian, `vox_offset` 352) for a volume.
///
/// # Errors
/// Unsupported voxel types or extents beyond NIfTI-1's 16-bit dimensions.
pub fn build_header(vol: &Volume) -> Result<[u8; 352]> {
    header1(vol, vol.dims())
}

fn header1(vol: &Volume, dims: Dims) -> Result<[u8; 352]> {
    let o = header_values(vol, dims)?;
    let mut h = [0u8; 352];
    let mut dim16 = [0i16; 8];
    for (d, &v) in dim16.iter_mut().zip(&o.dim) {
        *d = i16::try_from(v).map_err(|_| {
            FormatError::Usage(format!(
                "extent {v} does not fit NIfTI-1's 16-bit dimensions"
            ))
        })?;
    }
    let put_i16 =
        |h: &mut [u8; 352], at: usize, v: i16| h[at..at + 2].copy_from_slice(&v.to_le_bytes());
    let put_f32 = |h: &mut [u8; 352], at: usize, v: f64| {
        h[at..at + 4].copy_from_slice(&(v as f32).to_le_bytes())
    };
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    h[38] = b'r';
    for (i, d) in dim16.iter().enumerate() {
        put_i16(&mut h, 40 + 2 * i, *d);
    }
    put_i16(&mut h, 68, o.intent);
    put_i16(&mut h, 70, o.datatype);
    put_i16(&mut h, 72, o.bitpix);
    for (i, p) in o.pixdim.iter().enumerate() {
        put_f32(&mut h, 76 + 4 * i, *p);
    }
    put_f32(&mut h, 108, 352.0);
    put_f32(&mut h, 112, o.slope);
    put_f32(&mut h, 116, o.inter);
    h[123] = 2 | 8; // mm, seconds
    let descrip = b"volstream";
    h[148..148 + descrip.len()].copy_from_slice(descrip);
    put_i16(&mut h, 252, o.x.qform_code);
    put_i16(&mut h, 254, o.x.sform_code);
    for i in 0..3 {
        put_f32(&mut h, 256 + 4 * i, o.quatern[i]);
        put_f32(&mut h, 268 + 4 * i, o.qoffset[i]);
    }
    for (r, row) in o.srow.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            put_f32(&mut h, 280 + 16 * r + 4 * c, *v);
        }
    }
    if o.vec5 {
        h[328..328 + RGBAB64_INTENT_NAME.len()].copy_from_slice(RGBAB64_INTENT_NAME);
    }
    h[344..348].copy_from_slice(b"n+1\0");
    Ok(h)
}

/// Builds a NIfTI-2 header (little-endian, `vox_offset` 544) for a volume.
///
/// # Errors
/// Unsupported voxel types.
pub fn build_header2(vol: &Volume) -> Result<[u8; 544]> {
    header2(vol, vol.dims())
}

fn header2(vol: &Volume, dims: Dims) -> Result<[u8; 544]> {
    let o = header_values(vol, dims)?;
    let mut h = [0u8; 544];
    fn put<const N: usize>(h: &mut [u8; 544], at: usize, b: [u8; N]) {
        h[at..at + N].copy_from_slice(&b);
    }
    put(&mut h, 0, 540i32.to_le_bytes());
    h[4..12].copy_from_slice(MAGIC2);
    put(&mut h, 12, o.datatype.to_le_bytes());
    put(&mut h, 14, o.bitpix.to_le_bytes());
    for (i, d) in o.dim.iter().enumerate() {
        put(&mut h, 16 + 8 * i, d.to_le_bytes());
    }
    for (i, p) in o.pixdim.iter().enumerate() {
        put(&mut h, 104 + 8 * i, p.to_le_bytes());
    }
    put(&mut h, 168, 544i64.to_le_bytes());
    put(&mut h, 176, o.slope.to_le_bytes());
    put(&mut h, 184, o.inter.to_le_bytes());
    let descrip = b"volstream";
    h[240..240 + descrip.len()].copy_from_slice(descrip);
    put(&mut h, 344, i32::from(o.x.qform_code).to_le_bytes());
    put(&mut h, 348, i32::from(o.x.sform_code).to_le_bytes());
    for i in 0..3 {
        put(&mut h, 352 + 8 * i, o.quatern[i].to_le_bytes());
        put(&mut h, 376 + 8 * i, o.qoffset[i].to_le_bytes());
    }
    for (r, row) in o.srow.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            put(&mut h, 400 + 32 * r + 8 * c, v.to_le_bytes());
        }
    }
    put(&mut h, 500, 10i32.to_le_bytes()); // mm, seconds
    put(&mut h, 504, i32::from(o.intent).to_le_bytes());
    if o.vec5 {
        h[508..508 + RGBAB64_INTENT_NAME.len()].copy_from_slice(RGBAB64_INTENT_NAME);
    }
    Ok(h)
}

/// Writes a volume as NIfTI to `w` (`.nii` bytes; the caller gzips):
/// NIfTI-1 when every extent fits 16 bits, NIfTI-2 otherwise.
///
/// # Errors
/// Unsupported voxel types.
pub fn write_to(vol: &Volume, w: &mut dyn Write) -> Result<()> {
    if needs_nifti2(vol) {
        w.write_all(&build_header2(vol)?)?;
    } else {
        w.write_all(&build_header(vol)?)?;
    }
    let data = vol.data();
    match vol.voxel() {
        VoxelType::Rgbab64 => {
            // Interleaved to component planes.
            let n = data.len() / 10;
            let mut plane = Vec::with_capacity(n * 2);
            for c in 0..5 {
                plane.clear();
                for i in 0..n {
                    plane.extend_from_slice(&data[i * 10 + 2 * c..i * 10 + 2 * c + 2]);
                }
                w.write_all(&plane)?;
            }
        }
        VoxelType::Rgba8 if rgb24(vol) => {
            for block in data.chunks(4 << 16) {
                let rgb: Vec<u8> = block
                    .chunks_exact(4)
                    .flat_map(|p| [p[0], p[1], p[2]])
                    .collect();
                w.write_all(&rgb)?;
            }
        }
        _ => w.write_all(data)?,
    }
    Ok(())
}

/// Writes a volume to a `.nii` or `.nii.gz` path atomically.
///
/// # Errors
/// As [`write_to`], plus I/O errors.
pub fn write(vol: &Volume, path: &Path) -> Result<()> {
    let gz = is_gz(path);
    header_values(vol, vol.dims())?; // fail before creating anything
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

    fn sample(voxel: VoxelType, dims: Dims) -> Volume {
        let n = dims.byte_len(voxel).unwrap();
        let mut data: Vec<u8> = (0..n).map(|i| (i * 31 % 256) as u8).collect();
        let cb = voxel.component_bytes();
        if voxel.is_float() {
            for c in data.chunks_exact_mut(cb) {
                c[cb - 1] = 0x40; // finite floats
            }
        }
        Volume::new(dims, voxel, data)
            .unwrap()
            .with_spacing(Some([0.5, 1.25, 3.0]))
            .with_origin(Some([-10.0, 2.5, 7.0]))
    }

    #[test]
    fn round_trips_every_type() {
        let dir = tempfile::tempdir().unwrap();
        for voxel in VoxelType::ALL {
            let v = sample(voxel, Dims::new(3, 5, 2));
            for name in ["a.nii", "a.nii.gz"] {
                let p = dir.path().join(format!("{voxel}-{name}"));
                write(&v, &p).unwrap();
                let (back, h) = read(&p).unwrap();
                assert_eq!(back.data(), v.data(), "{voxel} {name}");
                assert_eq!(back.spacing(), v.spacing());
                assert_eq!(back.origin(), v.origin());
                assert_eq!(h.scaling, None);
                assert_eq!(h.version, 1);
                // Written again, the transforms are unchanged.
                let p2 = dir.path().join(format!("{voxel}-again-{name}"));
                write(&back, &p2).unwrap();
                assert_eq!(read(&p2).unwrap().0, back);
            }
        }
    }

    #[test]
    fn oblique_geometry_and_scaling_survive() {
        let c = std::f64::consts::FRAC_1_SQRT_2;
        let v = sample(VoxelType::I16, Dims::new(4, 3, 2)).with_metadata(Metadata {
            orientation: Some(Orientation {
                space: Space::Lps,
                directions: [[c, c, 0.0], [-c, c, 0.0], [0.0, 0.0, -1.0]],
            }),
            scaling: Some(Scaling {
                slope: 2.0,
                inter: -1024.0,
            }),
            ..Metadata::default()
        });
        let mut bytes = Vec::new();
        write_to(&v, &mut bytes).unwrap();
        let h = parse_header(&bytes).unwrap();
        assert_eq!(h.scaling, Some((2.0, -1024.0)));
        let want = v.affine(Space::Ras);
        let x = h.metadata.nifti.unwrap();
        for m in [x.qform.unwrap(), x.sform.unwrap()] {
            for (a, b) in m.iter().flatten().zip(want.iter().flatten()) {
                assert!((a - b).abs() < 1e-5, "{m:?} vs {want:?}");
            }
        }
        // LPS origin (-10, 2.5, 7) is RAS (10, -2.5, 7).
        assert_eq!(h.origin, Some([10.0, -2.5, 7.0]));
    }

    #[test]
    fn quaternions_round_trip() {
        for q in [
            [0.0, 0.0, 0.0],
            [0.5, -0.5, 0.5],
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 0.0],
            [0.1, 0.2, 0.3],
        ] {
            for qfac in [1.0, -1.0] {
                let pix = [qfac, 0.7, 1.1, 2.5, 1.0, 1.0, 1.0, 1.0];
                let m = quatern_to_affine(q, [1.0, 2.0, 3.0], pix);
                let (q2, qfac2, z) = affine_to_quatern(&m);
                let m2 = quatern_to_affine(
                    q2,
                    [1.0, 2.0, 3.0],
                    [qfac2, z[0], z[1], z[2], 1.0, 1.0, 1.0, 1.0],
                );
                for (a, b) in m.iter().flatten().zip(m2.iter().flatten()) {
                    assert!((a - b).abs() < 1e-9, "{q:?} {qfac}: {m:?} vs {m2:?}");
                }
            }
        }
    }

    #[test]
    fn nifti2_is_written_for_long_axes_and_read_back() {
        let v = sample(VoxelType::U8, Dims::new(40_000, 1, 1));
        let mut bytes = Vec::new();
        write_to(&v, &mut bytes).unwrap();
        assert_eq!(&bytes[0..4], &540i32.to_le_bytes());
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("long.nii");
        std::fs::write(&p, &bytes).unwrap();
        let (back, h) = read(&p).unwrap();
        assert_eq!(h.version, 2);
        assert_eq!(back.data(), v.data());
        assert_eq!(back.spacing(), v.spacing());
        // Big-endian NIfTI-2: the same header byte-swapped field by field
        // is hard to build by hand; swap the fields we read.
        let mut be = bytes.clone();
        be[0..4].copy_from_slice(&540i32.to_be_bytes());
        be[12..14].copy_from_slice(&2i16.to_be_bytes());
        be[14..16].copy_from_slice(&8i16.to_be_bytes());
        for i in 0..8 {
            let d = i64::from_le_bytes(bytes[16 + 8 * i..24 + 8 * i].try_into().unwrap());
            be[16 + 8 * i..24 + 8 * i].copy_from_slice(&d.to_be_bytes());
            let p = f64::from_le_bytes(bytes[104 + 8 * i..112 + 8 * i].try_into().unwrap());
            be[104 + 8 * i..112 + 8 * i].copy_from_slice(&p.to_be_bytes());
        }
        be[168..176].copy_from_slice(&544i64.to_be_bytes());
        be[344..352].fill(0); // no transforms
        let h = parse_header(&be).unwrap();
        assert!(h.big_endian);
        assert_eq!(h.dims, v.dims());
        assert_eq!(h.spacing, v.spacing());
    }

    #[test]
    fn rgb24_stays_rgb24() {
        let mut v = sample(VoxelType::Rgba8, Dims::new(2, 2, 1));
        for p in v.data_mut().chunks_exact_mut(4) {
            p[3] = 255;
        }
        v.metadata_mut().opaque_rgb = true;
        let mut bytes = Vec::new();
        write_to(&v, &mut bytes).unwrap();
        assert_eq!(bytes.len(), 352 + 12);
        let h = parse_header(&bytes).unwrap();
        assert_eq!(h.datatype, 128);
        assert!(h.metadata.opaque_rgb);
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
        let mut dt = bytes.clone();
        dt[70..72].copy_from_slice(&1024i16.to_le_bytes());
        dt[72..74].copy_from_slice(&64i16.to_le_bytes());
        assert!(matches!(
            parse_header(&dt),
            Err(FormatError::Unsupported(_))
        ));
        // NIfTI-2 with absurd dims: refused by the length check, not allocated.
        let big = sample(VoxelType::U8, Dims::new(40_000, 1, 1));
        let mut b2 = Vec::new();
        write_to(&big, &mut b2).unwrap();
        b2[24..32].copy_from_slice(&(1i64 << 40).to_le_bytes());
        b2.truncate(600);
        std::fs::write(&p, &b2).unwrap();
        assert!(read(&p).unwrap_err().to_string().contains("truncated"));
        b2[24..32].copy_from_slice(&i64::MAX.to_le_bytes());
        b2[32..40].copy_from_slice(&i64::MAX.to_le_bytes());
        std::fs::write(&p, &b2).unwrap();
        assert!(read(&p).is_err());
        assert!(parse_header(&b2[..500])
            .unwrap_err()
            .to_string()
            .contains("truncated"));
    }
}
