//! NRRD (`.nrrd` attached, `.nhdr` detached), read and write.
//!
//! The header is text: a `NRRD000N` magic line, then `field: value` and
//! `key:=value` lines up to an empty line (attached data follows it) or to
//! the end of the file (a detached header). See
//! <https://teem.sourceforge.net/nrrd/format.html>.
//!
//! Read: `type` (int8 … uint32, float, double), `dimension` 2, 3, or 4
//! with a first component axis (RGB/RGBA `uint8`, volstream's 5-component
//! `rgbab64`), `sizes`, `endian`, `encoding` raw, gzip, ascii (`txt`,
//! `text`) or hex, `byte skip` (-1: the data ends the file), `line skip`,
//! `data file` (one file, resolved relative to the header's folder and
//! refused when it leaves that folder), `space` (RAS, LAS, LPS, and
//! `scanner-xyz`/`3D-right-handed` taken as RAS) or `space dimension: 3`,
//! `space directions`, `space origin`, `spacings`, `kinds`. Key/value pairs
//! `volstream_scl_slope`, `volstream_scl_inter` and `volstream_voxel` are
//! volstream's own.
//!
//! Written: `.nrrd` as attached gzip, `.nhdr` as a detached header plus
//! `NAME.raw` beside it; `space directions` and `space origin` when the
//! volume has an orientation or origin, `spacings` otherwise.

use crate::error::{invalid, FormatError, Result};
use crate::util::{read_up_to, swap_components};
use std::io::{BufRead, Read, Write};
use std::path::{Component, Path, PathBuf};
use volstream_volume::{Dims, Metadata, Orientation, Scaling, Space, Volume, VoxelType};

/// Largest header read (attached or detached).
pub const MAX_HEADER: usize = 1 << 20;

/// How the data is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    /// Raw bytes.
    Raw,
    /// gzip-compressed raw bytes.
    Gzip,
    /// Numbers as text, separated by white space.
    Ascii,
    /// Hexadecimal text, two digits per byte.
    Hex,
}

/// A parsed NRRD header.
#[derive(Clone, Debug, PartialEq)]
pub struct NrrdHeader {
    /// Voxel type of the volume.
    pub voxel: VoxelType,
    /// Dimensions of the volume (x, y, z).
    pub dims: Dims,
    /// Components on the first (fastest) axis, 1 for scalars.
    pub components: usize,
    /// Components as stored (3 for RGB read as rgba8).
    pub stored_components: usize,
    /// Encoding.
    pub encoding: Encoding,
    /// True for big-endian multi-byte data.
    pub big_endian: bool,
    /// Spacing: lengths of the space directions, or `spacings`.
    pub spacing: Option<[f64; 3]>,
    /// `space origin`, in [`NrrdHeader::metadata`]'s space.
    pub origin: Option<[f64; 3]>,
    /// Orientation and scaling.
    pub metadata: Metadata,
    /// `data file`, as written in the header.
    pub data_file: Option<String>,
    /// `line skip`.
    pub line_skip: u64,
    /// `byte skip` (-1: the data ends the file).
    pub byte_skip: i64,
    /// Bytes of the header including the blank line that ends it (where
    /// attached data starts).
    pub header_len: usize,
}

impl NrrdHeader {
    /// Bytes of decoded data the header describes.
    pub fn data_len(&self) -> Option<u64> {
        let per = (self.voxel.component_bytes() * self.stored_components) as u64;
        (self.dims.voxel_count()? as u64).checked_mul(per)
    }
}

fn type_of(name: &str) -> Option<VoxelType> {
    Some(match name {
        "signed char" | "int8" | "int8_t" => VoxelType::I8,
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => VoxelType::U8,
        "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => {
            VoxelType::I16
        }
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => {
            VoxelType::U16
        }
        "int" | "signed int" | "int32" | "int32_t" => VoxelType::I32,
        "uint" | "unsigned int" | "uint32" | "uint32_t" => VoxelType::U32,
        "float" => VoxelType::F32,
        "double" => VoxelType::F64,
        _ => return None,
    })
}

fn type_name(voxel: VoxelType) -> &'static str {
    match voxel {
        VoxelType::I8 => "int8",
        VoxelType::U8 | VoxelType::Rgba8 => "uint8",
        VoxelType::I16 => "int16",
        VoxelType::U16 | VoxelType::Rgbab64 => "uint16",
        VoxelType::I32 => "int32",
        VoxelType::U32 => "uint32",
        VoxelType::F32 => "float",
        _ => "double",
    }
}

fn parse_f64(s: &str, what: &str) -> Result<f64> {
    let t = s.trim();
    match t.to_ascii_lowercase().as_str() {
        "nan" => Ok(f64::NAN),
        _ => t
            .parse::<f64>()
            .map_err(|_| invalid(format!("NRRD {what}: {t:?} is not a number"))),
    }
}

/// A `(x,y,z)` vector or `none`.
fn parse_vector(s: &str, what: &str) -> Result<Option<Vec<f64>>> {
    let t = s.trim();
    if t.eq_ignore_ascii_case("none") {
        return Ok(None);
    }
    let inner = t
        .strip_prefix('(')
        .and_then(|r| r.strip_suffix(')'))
        .ok_or_else(|| invalid(format!("NRRD {what}: {t:?} is not a vector like (1,0,0)")))?;
    inner
        .split(',')
        .map(|p| parse_f64(p, what))
        .collect::<Result<Vec<_>>>()
        .map(Some)
}

/// Splits a list of vectors `(a,b,c) none (d,e,f)`.
fn split_vectors(s: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut rest = s.trim();
    while !rest.is_empty() {
        if rest.starts_with('(') {
            let end = rest.find(')').map_or(rest.len(), |i| i + 1);
            out.push(&rest[..end]);
            rest = rest[end..].trim_start();
        } else {
            let end = rest.find(char::is_whitespace).unwrap_or(rest.len());
            out.push(&rest[..end]);
            rest = rest[end..].trim_start();
        }
    }
    out
}

fn space_of(name: &str) -> Result<(Space, [f64; 3])> {
    // The frame volstream keeps, and the signs that take a vector there.
    Ok(match name.to_ascii_lowercase().as_str() {
        "right-anterior-superior" | "ras" => (Space::Ras, [1.0, 1.0, 1.0]),
        "left-anterior-superior" | "las" => (Space::Ras, [-1.0, 1.0, 1.0]),
        "left-posterior-superior" | "lps" => (Space::Lps, [1.0, 1.0, 1.0]),
        "scanner-xyz" | "3d-right-handed" => (Space::Ras, [1.0, 1.0, 1.0]),
        other => {
            return Err(FormatError::Unsupported(format!(
                "NRRD space {other:?} is not read: supported are right-anterior-superior, left-anterior-superior, left-posterior-superior, scanner-xyz, 3D-right-handed"
            )))
        }
    })
}

/// Parses a NRRD header from the start of a file (at most [`MAX_HEADER`]
/// bytes are looked at). A header without the blank line that ends it is
/// accepted as detached (`header_len` is then the whole input).
///
/// # Errors
/// [`FormatError::Invalid`] for malformed headers, [`FormatError::Unsupported`]
/// for valid NRRD this reader does not handle.
pub fn parse_header(bytes: &[u8]) -> Result<NrrdHeader> {
    let bytes = &bytes[..bytes.len().min(MAX_HEADER)];
    if !bytes.starts_with(b"NRRD") {
        return Err(invalid("not a NRRD file: no NRRD magic"));
    }
    let mut pos = 0;
    let mut lines = Vec::new();
    let mut ended = false;
    while pos < bytes.len() {
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| pos + i);
        let mut line = &bytes[pos..end];
        pos = (end + 1).min(bytes.len());
        if line.last() == Some(&b'\r') {
            line = &line[..line.len() - 1];
        }
        if line.is_empty() {
            ended = true;
            break;
        }
        let text = std::str::from_utf8(line)
            .map_err(|_| invalid(format!("NRRD header line {} is not text", lines.len() + 1)))?;
        lines.push(text);
    }
    if !ended && bytes.len() == MAX_HEADER {
        return Err(invalid(format!(
            "NRRD header: no end found in the first {MAX_HEADER} bytes"
        )));
    }
    let magic = lines[0];
    magic
        .strip_prefix("NRRD")
        .and_then(|v| v.parse::<u32>().ok())
        .filter(|v| (1..=5).contains(v))
        .ok_or_else(|| {
            invalid(format!(
                "NRRD magic {magic:?}: expected NRRD0001 to NRRD0005"
            ))
        })?;

    let mut fields: Vec<(String, &str)> = Vec::new();
    let mut keys: Vec<(&str, &str)> = Vec::new();
    for (i, line) in lines.iter().enumerate().skip(1) {
        if line.starts_with('#') {
            continue;
        }
        if let Some(k) = line.find(":=") {
            keys.push((&line[..k], &line[k + 2..]));
            continue;
        }
        let Some(c) = line.find(": ") else {
            return Err(invalid(format!(
                "NRRD header line {}: {line:?} is neither \"field: value\" nor \"key:=value\"",
                i + 1
            )));
        };
        let name = line[..c].trim().to_ascii_lowercase();
        if fields.iter().any(|(n, _)| *n == name) {
            return Err(invalid(format!("NRRD field {name:?} appears twice")));
        }
        fields.push((name, line[c + 2..].trim()));
    }
    let get = |name: &str| fields.iter().find(|(n, _)| n == name).map(|(_, v)| *v);
    let need =
        |name: &str| get(name).ok_or_else(|| invalid(format!("NRRD field {name:?} is missing")));

    let type_text = need("type")?;
    let mut voxel = type_of(&type_text.to_ascii_lowercase()).ok_or_else(|| {
        FormatError::Unsupported(format!(
            "NRRD type {type_text:?} is not read (64-bit integers and block are not)"
        ))
    })?;
    let ndim: usize = need("dimension")?
        .parse()
        .ok()
        .filter(|d| (1..=16).contains(d))
        .ok_or_else(|| invalid("NRRD dimension: expected a number from 1 to 16"))?;
    let sizes: Vec<usize> = need("sizes")?
        .split_whitespace()
        .map(|s| s.parse::<usize>().ok().filter(|&n| n >= 1))
        .collect::<Option<_>>()
        .ok_or_else(|| invalid("NRRD sizes: expected positive integers"))?;
    if sizes.len() != ndim {
        return Err(invalid(format!(
            "NRRD sizes: {} values for dimension {ndim}",
            sizes.len()
        )));
    }
    let kinds: Option<Vec<String>> =
        get("kinds").map(|k| k.split_whitespace().map(str::to_ascii_lowercase).collect());
    if let Some(k) = &kinds {
        if k.len() != ndim {
            return Err(invalid(format!(
                "NRRD kinds: {} values for dimension {ndim}",
                k.len()
            )));
        }
    }
    let key = |name: &str| {
        keys.iter()
            .find(|(k, _)| k.trim() == name)
            .map(|(_, v)| v.trim())
    };

    // Which axes are spatial: a leading component axis is allowed.
    let spatial_kind = |k: &str| matches!(k, "domain" | "space" | "time" | "???" | "none");
    let first_kind_spatial = kinds.as_ref().is_some_and(|k| spatial_kind(&k[0]));
    let component_axis = (ndim == 4 && !first_kind_spatial)
        || (ndim == 3
            && kinds
                .as_ref()
                .is_some_and(|k| !spatial_kind(&k[0]) && k[1..].iter().all(|k| spatial_kind(k))));
    if ndim == 4 && !component_axis {
        return Err(FormatError::Unsupported(
            "NRRD 4-D data (a time series or other non-colour fourth axis) is not read".into(),
        ));
    }
    let (components, spatial): (usize, Vec<usize>) = if component_axis {
        (sizes[0], sizes[1..].to_vec())
    } else {
        (1, sizes.clone())
    };
    if spatial.len() > 3 || ndim > 4 {
        return Err(FormatError::Unsupported(format!(
            "NRRD dimension {ndim}: only 2-D and 3-D volumes (plus a first colour axis) are read"
        )));
    }
    let mut stored_components = components;
    if components > 1 {
        let volstream_voxel = key("volstream_voxel");
        match (voxel, components) {
            (VoxelType::U8, 3 | 4) => voxel = VoxelType::Rgba8,
            (VoxelType::U16, 5) if volstream_voxel == Some("rgbab64") => {
                voxel = VoxelType::Rgbab64
            }
            _ => {
                return Err(FormatError::Unsupported(format!(
                    "NRRD with {components} {type_text} components per voxel is not read: only RGB and RGBA uint8 are"
                )))
            }
        }
    }
    let mut d = [1usize; 3];
    d[..spatial.len()].copy_from_slice(&spatial);
    let dims = Dims::new(d[0], d[1], d[2]);

    let encoding = match need("encoding")?.to_ascii_lowercase().as_str() {
        "raw" => Encoding::Raw,
        "gz" | "gzip" => Encoding::Gzip,
        "txt" | "text" | "ascii" => Encoding::Ascii,
        "hex" => Encoding::Hex,
        other => {
            return Err(FormatError::Unsupported(format!(
                "NRRD encoding {other:?} is not read: supported are raw, gzip, ascii, hex"
            )))
        }
    };
    let big_endian = match get("endian").map(str::to_ascii_lowercase).as_deref() {
        Some("big") => true,
        Some("little") => false,
        None if voxel.component_bytes() == 1 || encoding == Encoding::Ascii => false,
        None => {
            return Err(invalid(
                "NRRD field \"endian\" is missing (needed for multi-byte types)",
            ))
        }
        Some(other) => {
            return Err(invalid(format!(
                "NRRD endian {other:?}: expected little or big"
            )))
        }
    };

    // Geometry.
    let space = match (get("space"), get("space dimension")) {
        (Some(s), _) => Some(space_of(s)?),
        (None, Some(n)) if n.trim() == "3" => Some((Space::Ras, [1.0, 1.0, 1.0])),
        (None, Some(n)) => {
            return Err(FormatError::Unsupported(format!(
                "NRRD space dimension {n}: only 3 is read"
            )))
        }
        (None, None) => None,
    };
    let first_spatial = usize::from(component_axis);
    let mut spacing = None;
    let mut orientation = None;
    if let Some(dirs) = get("space directions") {
        let Some((space, signs)) = space else {
            return Err(invalid("NRRD space directions without a space"));
        };
        let parts = split_vectors(dirs);
        if parts.len() != ndim {
            return Err(invalid(format!(
                "NRRD space directions: {} entries for dimension {ndim}",
                parts.len()
            )));
        }
        let mut s = [1.0; 3];
        let mut dir = Orientation::identity(space).directions;
        for (i, part) in parts.iter().enumerate() {
            let v = parse_vector(part, "space directions")?;
            if i < first_spatial {
                if v.is_some() {
                    return Err(invalid(
                        "NRRD space directions: the component axis must be none",
                    ));
                }
                continue;
            }
            let a = i - first_spatial;
            let v = v.ok_or_else(|| invalid("NRRD space directions: a spatial axis is none"))?;
            if v.len() != 3 {
                return Err(invalid(format!(
                    "NRRD space directions: {part:?} has {} coordinates, expected 3",
                    v.len()
                )));
            }
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if !(n.is_finite() && n > 0.0) {
                return Err(invalid(format!(
                    "NRRD space directions: {part:?} is not a usable direction"
                )));
            }
            s[a] = n;
            dir[a] = [
                v[0] * signs[0] / n,
                v[1] * signs[1] / n,
                v[2] * signs[2] / n,
            ];
        }
        if spatial.len() == 2 {
            // A 2-D image: its normal is the third direction.
            let (u, v) = (dir[0], dir[1]);
            let c = [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ];
            let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
            if n > 0.0 {
                dir[2] = c.map(|x| x / n);
            }
        }
        spacing = Some(s);
        orientation = Some(Orientation {
            space,
            directions: dir,
        });
    } else if let Some(sp) = get("spacings") {
        let v: Vec<f64> = sp
            .split_whitespace()
            .map(|p| parse_f64(p, "spacings"))
            .collect::<Result<_>>()?;
        if v.len() != ndim {
            return Err(invalid(format!(
                "NRRD spacings: {} values for dimension {ndim}",
                v.len()
            )));
        }
        let mut s = [1.0; 3];
        for (a, val) in v[first_spatial..].iter().enumerate() {
            s[a] = *val;
        }
        spacing = s.iter().all(|x| x.is_finite() && *x > 0.0).then_some(s);
    }
    let origin = match get("space origin") {
        Some(o) => {
            let Some((_, signs)) = space else {
                return Err(invalid("NRRD space origin without a space"));
            };
            let v = parse_vector(o, "space origin")?
                .filter(|v| v.len() == 3 && v.iter().all(|x| x.is_finite()))
                .ok_or_else(|| invalid(format!("NRRD space origin {o:?}: expected (x,y,z)")))?;
            Some([v[0] * signs[0], v[1] * signs[1], v[2] * signs[2]])
        }
        None => None,
    };
    if origin.is_some() && orientation.is_none() {
        orientation = space.map(|(s, _)| Orientation::identity(s));
    }
    let scaling = match key("volstream_scl_slope") {
        Some(s) => {
            let slope = parse_f64(s, "volstream_scl_slope")?;
            let inter = key("volstream_scl_inter")
                .map(|v| parse_f64(v, "volstream_scl_inter"))
                .transpose()?
                .unwrap_or(0.0);
            (slope.is_finite() && slope != 0.0).then_some(Scaling { slope, inter })
        }
        None => None,
    };
    if voxel == VoxelType::Rgba8 && components == 3 {
        stored_components = 3;
    }
    let skip_field = |name: &str| -> Result<i64> {
        get(name).map_or(Ok(0), |v| {
            v.parse::<i64>()
                .ok()
                .filter(|&n| n >= -1)
                .ok_or_else(|| invalid(format!("NRRD {name}: {v:?} is not a valid count")))
        })
    };
    let byte_skip = skip_field("byte skip")?;
    let line_skip = skip_field("line skip")?;
    if line_skip < 0 {
        return Err(invalid("NRRD line skip: -1 is only valid for byte skip"));
    }
    if byte_skip == -1 && encoding != Encoding::Raw {
        return Err(invalid("NRRD byte skip -1 needs raw encoding"));
    }
    let data_file = get("data file")
        .or_else(|| get("datafile"))
        .map(str::to_owned);
    if let Some(f) = &data_file {
        if f.starts_with("LIST") || f.split_whitespace().count() > 1 {
            return Err(FormatError::Unsupported(
                "NRRD data file LIST and numbered data file lists are not read; use a single data file".into(),
            ));
        }
    }
    Ok(NrrdHeader {
        voxel,
        dims,
        components,
        stored_components,
        encoding,
        big_endian,
        spacing,
        origin,
        metadata: Metadata {
            orientation,
            scaling,
            nifti: None,
            opaque_rgb: voxel == VoxelType::Rgba8 && components == 3,
        },
        data_file,
        line_skip: line_skip as u64,
        byte_skip,
        header_len: pos,
    })
}

/// The data file of a detached header, resolved relative to the header's
/// folder; absolute names, `..`, and links that leave the folder are
/// refused.
///
/// # Errors
/// [`FormatError::Invalid`] when the name leaves the folder.
pub fn resolve_data_file(header_path: &Path, name: &str) -> Result<PathBuf> {
    let rel = Path::new(name);
    if rel.is_absolute()
        || rel
            .components()
            .any(|c| !matches!(c, Component::Normal(_) | Component::CurDir))
    {
        return Err(invalid(format!(
            "NRRD data file {name:?} must be a relative name inside the header's folder (no absolute path, no ..)"
        )));
    }
    let dir = match header_path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let path = dir.join(rel);
    let real_dir = dir.canonicalize()?;
    let real = path
        .canonicalize()
        .map_err(|e| invalid(format!("NRRD data file {name:?} cannot be opened: {e}")))?;
    if !real.starts_with(&real_dir) {
        return Err(invalid(format!(
            "NRRD data file {name:?} leaves the header's folder (through a link)"
        )));
    }
    Ok(path)
}

fn read_header_file(path: &Path) -> Result<(NrrdHeader, u64)> {
    let mut f = std::fs::File::open(path)?;
    let len = f.metadata()?.len();
    let prefix = read_up_to(&mut f, MAX_HEADER as u64)?;
    Ok((parse_header(&prefix)?, len))
}

/// Reads the header of a `.nrrd` or `.nhdr` file and checks that the data
/// it describes is present (raw data by its length, compressed data by
/// streaming through it without keeping it).
///
/// # Errors
/// As [`parse_header`], plus I/O errors and missing data.
pub fn probe(path: &Path) -> Result<NrrdHeader> {
    let h = read_header_file(path)?.0;
    let mut r = data_reader(path, &h)?;
    let need = h
        .data_len()
        .ok_or_else(|| invalid(format!("NRRD sizes {} overflow", h.dims)))?;
    match h.encoding {
        Encoding::Raw | Encoding::Gzip => {
            let got = std::io::copy(&mut (&mut r).take(need), &mut std::io::sink())
                .map_err(crate::nifti::gz_error)?;
            if got != need {
                return Err(truncated(&h, need, got));
            }
        }
        Encoding::Ascii | Encoding::Hex => {
            decode_text(&h, r)?;
        }
    }
    Ok(h)
}

fn truncated(h: &NrrdHeader, need: u64, got: u64) -> FormatError {
    invalid(format!(
        "truncated NRRD data: {} voxels of {} need {need} bytes, found {got}",
        h.dims, h.voxel
    ))
}

/// The data file (the header's own file or its `data file`), opened, and
/// where its data starts before `line skip` and a positive `byte skip`.
fn data_file_start(path: &Path, h: &NrrdHeader) -> Result<(PathBuf, std::fs::File, u64)> {
    let (file_path, start) = match &h.data_file {
        Some(name) => (resolve_data_file(path, name)?, 0u64),
        None => (path.to_path_buf(), h.header_len as u64),
    };
    let file = std::fs::File::open(&file_path)?;
    let len = file.metadata()?.len();
    let need = h
        .data_len()
        .ok_or_else(|| invalid(format!("NRRD sizes {} overflow", h.dims)))?;
    let start = if h.byte_skip == -1 {
        // Raw data ends the file.
        len.checked_sub(need)
            .filter(|&s| s >= start)
            .ok_or_else(|| truncated(h, need, len.saturating_sub(start)))?
    } else {
        start
    };
    Ok((file_path, file, start))
}

/// Skips `line skip` lines; returns the bytes they took.
fn skip_lines(r: &mut dyn BufRead, h: &NrrdHeader) -> Result<u64> {
    let mut bytes = 0u64;
    for _ in 0..h.line_skip {
        let mut line = Vec::new();
        match r.read_until(b'\n', &mut line)? {
            0 => {
                return Err(invalid(format!(
                    "NRRD line skip {}: the data ends first",
                    h.line_skip
                )))
            }
            n => bytes += n as u64,
        }
    }
    Ok(bytes)
}

/// A reader positioned at the first data byte (decompressed for gzip).
fn data_reader(path: &Path, h: &NrrdHeader) -> Result<Box<dyn Read>> {
    let (_, file, start) = data_file_start(path, h)?;
    reader_at(file, start, h)
}

/// A reader of the data file `file` positioned at its first data byte,
/// `start` being where [`data_file_start`] says the data begins.
fn reader_at(mut file: std::fs::File, start: u64, h: &NrrdHeader) -> Result<Box<dyn Read>> {
    use std::io::Seek;
    file.seek(std::io::SeekFrom::Start(start))?;
    let mut r: Box<dyn BufRead> = Box::new(std::io::BufReader::with_capacity(1 << 16, file));
    skip_lines(&mut r, h)?;
    let mut r: Box<dyn Read> = match h.encoding {
        Encoding::Gzip => Box::new(flate2::read::MultiGzDecoder::new(r)),
        _ => r,
    };
    if h.byte_skip > 0 {
        let skip = h.byte_skip as u64;
        let got = std::io::copy(&mut (&mut r).take(skip), &mut std::io::sink())
            .map_err(crate::nifti::gz_error)?;
        if got != skip {
            return Err(invalid(format!(
                "NRRD byte skip {skip}: the data ends first"
            )));
        }
    }
    Ok(r)
}

/// How the data of a raw or decompressed NRRD stores its voxels.
fn stored_as(h: &NrrdHeader) -> crate::file_source::Stored {
    let rgb24 = h.stored_components == 3 && h.voxel == VoxelType::Rgba8;
    crate::file_source::Stored::of(h.voxel, h.big_endian, rgb24)
}

/// A raw-encoded `.nrrd` or `.nhdr` volume opened for box-by-box reading
/// (see [`crate::FileSource`]); `None` for the other encodings, which are
/// read whole.
///
/// # Errors
/// As [`probe`], for the header and the data's extent.
pub fn file_source(path: &Path) -> Result<Option<crate::FileSource>> {
    let h = read_header_file(path)?.0;
    if h.encoding != Encoding::Raw {
        return Ok(None);
    }
    let (file_path, mut file, start) = data_file_start(path, &h)?;
    use std::io::Seek;
    file.seek(std::io::SeekFrom::Start(start))?;
    let skipped = skip_lines(&mut std::io::BufReader::new(file), &h)?;
    let offset = start + skipped + h.byte_skip.max(0) as u64;
    let source = crate::FileSource::open(&file_path, offset, h.dims, h.voxel, stored_as(&h))?;
    Ok(Some(source.with_geometry(h.spacing, h.origin, h.metadata)))
}

/// A gzip-encoded NRRD whose voxels are more than `spill.above` bytes,
/// decompressed once into a temporary file and opened for box-by-box
/// reading (see [`crate::file_source::Spill`]); `None` for raw data (read
/// in place by [`file_source`]), text encodings and smaller volumes.
///
/// # Errors
/// As [`read`]; also a temporary file that cannot be written.
pub fn spilled_source(
    path: &Path,
    spill: &crate::file_source::Spill,
) -> Result<Option<crate::FileSource>> {
    let h = read_header_file(path)?.0;
    let need = h
        .data_len()
        .ok_or_else(|| invalid(format!("NRRD sizes {} overflow", h.dims)))?;
    if h.encoding != Encoding::Gzip || !spill.wants(need) {
        return Ok(None);
    }
    let (_, data_file, start) = data_file_start(path, &h)?;
    let compressed = data_file.metadata()?.len().saturating_sub(start);
    let what = "NRRD data";
    crate::file_source::check_gzip_holds(compressed, need, what)?;
    let mut r = reader_at(data_file, start, &h)?;
    let file =
        crate::file_source::spill_stream(spill, path, &mut r, need, what, crate::nifti::gz_error)?;
    let source = crate::FileSource::spilled(path, file, h.dims, h.voxel, stored_as(&h))?;
    Ok(Some(source.with_geometry(h.spacing, h.origin, h.metadata)))
}

fn decode_text(h: &NrrdHeader, mut r: Box<dyn Read>) -> Result<Vec<u8>> {
    let need = h
        .data_len()
        .ok_or_else(|| invalid(format!("NRRD sizes {} overflow", h.dims)))?;
    let cb = h.voxel.component_bytes();
    let count = need / cb as u64;
    let mut out = Vec::new();
    let mut text = Vec::new();
    // Text is at least one byte per value: more than 32 bytes a value is no
    // NRRD we write or read.
    (&mut r)
        .take(need.saturating_mul(32).saturating_add(64))
        .read_to_end(&mut text)?;
    match h.encoding {
        Encoding::Hex => {
            let digits: Vec<u8> = text
                .into_iter()
                .filter(|c| !c.is_ascii_whitespace())
                .collect();
            if (digits.len() as u64) < need * 2 {
                return Err(truncated(h, need, digits.len() as u64 / 2));
            }
            for pair in digits.chunks_exact(2).take(need as usize) {
                let s = std::str::from_utf8(pair).unwrap_or("zz");
                out.push(
                    u8::from_str_radix(s, 16)
                        .map_err(|_| invalid(format!("NRRD hex data: {s:?} is not hexadecimal")))?,
                );
            }
        }
        _ => {
            let text =
                String::from_utf8(text).map_err(|_| invalid("NRRD ascii data is not text"))?;
            let comp = if h.voxel == VoxelType::Rgba8 {
                VoxelType::U8
            } else if h.voxel == VoxelType::Rgbab64 {
                VoxelType::U16
            } else {
                h.voxel
            };
            let mut n = 0u64;
            for word in text
                .split(|c: char| c.is_whitespace() || c == ',')
                .filter(|w| !w.is_empty())
            {
                if n == count {
                    break;
                }
                let v = parse_f64(word, "ascii data")?;
                let (lo, hi) = comp.component_range();
                if !(comp.is_float() || (v >= lo && v <= hi && v.fract() == 0.0)) {
                    return Err(invalid(format!(
                        "NRRD ascii data: {word} does not fit {}",
                        type_name(comp)
                    )));
                }
                comp.push_component(&mut out, v);
                n += 1;
            }
            if n != count {
                return Err(invalid(format!(
                    "truncated NRRD data: {} voxels of {} need {count} values, found {n}",
                    h.dims, h.voxel
                )));
            }
            return Ok(out);
        }
    }
    if h.big_endian {
        swap_components(&mut out, cb);
    }
    Ok(out)
}

/// Reads a `.nrrd` or `.nhdr` volume.
///
/// # Errors
/// As [`probe`].
pub fn read(path: &Path) -> Result<(Volume, NrrdHeader)> {
    let h = read_header_file(path)?.0;
    let need = h
        .data_len()
        .ok_or_else(|| invalid(format!("NRRD sizes {} overflow", h.dims)))?;
    let mut r = data_reader(path, &h)?;
    let mut data = match h.encoding {
        Encoding::Raw | Encoding::Gzip => {
            let mut d = read_up_to(&mut r, need).map_err(crate::nifti::gz_error)?;
            if d.len() as u64 != need {
                return Err(truncated(&h, need, d.len() as u64));
            }
            if h.big_endian {
                swap_components(&mut d, h.voxel.component_bytes());
            }
            d
        }
        Encoding::Ascii | Encoding::Hex => decode_text(&h, r)?,
    };
    if h.stored_components == 3 && h.voxel == VoxelType::Rgba8 {
        data = data
            .chunks_exact(3)
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect();
    }
    let vol = Volume::new(h.dims, h.voxel, data)?
        .with_spacing(h.spacing)
        .with_origin(h.origin)
        .with_metadata(h.metadata);
    Ok((vol, h))
}

fn fmt_f(v: f64) -> String {
    if v.is_nan() {
        "nan".into()
    } else {
        format!("{v}")
    }
}

/// The transform a volume read from NIfTI maps voxels to RAS with: the
/// sform when its code is set, else the qform.
fn nifti_primary(meta: &Metadata) -> Option<volstream_volume::Affine> {
    let x = meta.nifti?;
    x.sform
        .filter(|_| x.sform_code > 0)
        .or(x.qform.filter(|_| x.qform_code > 0))
}

/// The header text for a volume; `data_file` names a detached data file.
///
/// # Errors
/// Voxel types NRRD cannot hold (none at present).
pub fn header_text(vol: &Volume, encoding: Encoding, data_file: Option<&str>) -> Result<String> {
    header_text_for(vol, vol.dims(), encoding, data_file)
}

/// [`header_text`] for a file of `dims` whose other fields are `vol`'s (a
/// volume written slab by slab takes them from its first slab; an
/// `rgba8` volume is written as RGB only where `vol`'s alpha is all
/// opaque, so such a volume is not written in slabs).
pub(crate) fn header_text_for(
    vol: &Volume,
    dims: Dims,
    encoding: Encoding,
    data_file: Option<&str>,
) -> Result<String> {
    let meta = vol.metadata();
    let rgb = vol.voxel() == VoxelType::Rgba8
        && meta.opaque_rgb
        && vol.data().chunks_exact(4).all(|p| p[3] == 255);
    let comps = match vol.voxel() {
        VoxelType::Rgba8 if rgb => 3,
        v => v.components(),
    };
    let mut h = String::from("NRRD0005\n# written by volstream\n");
    h += &format!("type: {}\n", type_name(vol.voxel()));
    let ndim = if comps > 1 { 4 } else { 3 };
    h += &format!("dimension: {ndim}\n");
    let sizes = format!("{} {} {}", dims.x, dims.y, dims.z);
    let kind = match (vol.voxel(), comps) {
        (VoxelType::Rgba8, 3) => Some("RGB-color"),
        (VoxelType::Rgba8, _) => Some("RGBA-color"),
        (VoxelType::Rgbab64, _) => Some("vector"),
        _ => None,
    };
    match kind {
        Some(_) => h += &format!("sizes: {comps} {sizes}\n"),
        None => h += &format!("sizes: {sizes}\n"),
    }
    let geometry = meta.orientation.is_some() || vol.origin().is_some();
    if geometry {
        let o = meta
            .orientation
            .unwrap_or(Orientation::identity(Space::Ras));
        let space = match o.space {
            Space::Ras => "right-anterior-superior",
            Space::Lps => "left-posterior-superior",
        };
        let s = vol.spacing().unwrap_or([1.0; 3]);
        // A NIfTI source's own transform (the sform when its code is set,
        // else the qform) is the voxel-to-world map readers use: its
        // columns may be longer or shorter than pixdim (an sform with
        // shear or scaling), so they are written as they are.
        let primary = nifti_primary(meta).filter(|_| o.space == Space::Ras);
        let axis = |a: usize| -> [f64; 3] {
            match primary {
                Some(m) => [m[0][a], m[1][a], m[2][a]],
                None => o.directions[a].map(|d| d * s[a]),
            }
        };
        let dirs: Vec<String> = (0..3)
            .map(|a| {
                let d = axis(a);
                format!("({},{},{})", fmt_f(d[0]), fmt_f(d[1]), fmt_f(d[2]))
            })
            .collect();
        h += &format!("space: {space}\n");
        let none = if kind.is_some() { "none " } else { "" };
        h += &format!("space directions: {none}{}\n", dirs.join(" "));
        let org = primary.map_or_else(
            || vol.origin().unwrap_or([0.0; 3]),
            |m| [m[0][3], m[1][3], m[2][3]],
        );
        h += &format!(
            "space origin: ({},{},{})\n",
            fmt_f(org[0]),
            fmt_f(org[1]),
            fmt_f(org[2])
        );
    } else if let Some(s) = vol.spacing() {
        let nan = if kind.is_some() { "nan " } else { "" };
        h += &format!(
            "spacings: {nan}{} {} {}\n",
            fmt_f(s[0]),
            fmt_f(s[1]),
            fmt_f(s[2])
        );
    }
    match kind {
        Some(k) => h += &format!("kinds: {k} domain domain domain\n"),
        None => h += "kinds: domain domain domain\n",
    }
    if vol.voxel().component_bytes() > 1 {
        h += "endian: little\n";
    }
    h += match encoding {
        Encoding::Raw => "encoding: raw\n",
        Encoding::Gzip => "encoding: gzip\n",
        Encoding::Ascii => "encoding: ascii\n",
        Encoding::Hex => "encoding: hex\n",
    };
    if let Some(sc) = meta.scaling {
        h += &format!(
            "volstream_scl_slope:={}\nvolstream_scl_inter:={}\n",
            fmt_f(sc.slope),
            fmt_f(sc.inter)
        );
    }
    if vol.voxel() == VoxelType::Rgbab64 {
        h += "volstream_voxel:=rgbab64\n";
    }
    if let Some(f) = data_file {
        h += &format!("data file: {f}\n");
    }
    Ok(h)
}

fn write_data(vol: &Volume, w: &mut dyn Write) -> Result<()> {
    let rgb = vol.voxel() == VoxelType::Rgba8
        && vol.metadata().opaque_rgb
        && vol.data().chunks_exact(4).all(|p| p[3] == 255);
    if rgb {
        for block in vol.data().chunks(4 << 16) {
            let b: Vec<u8> = block
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect();
            w.write_all(&b)?;
        }
    } else {
        w.write_all(vol.data())?;
    }
    Ok(())
}

/// Writes a volume as an attached, gzip-encoded `.nrrd` file atomically.
///
/// # Errors
/// I/O errors.
pub fn write(vol: &Volume, path: &Path) -> Result<()> {
    let header = header_text(vol, Encoding::Gzip, None)?;
    crate::vol::write_atomic_with(path, |w| {
        w.write_all(header.as_bytes())?;
        w.write_all(b"\n")?;
        let mut enc = flate2::write::GzEncoder::new(w, flate2::Compression::new(6));
        write_data(vol, &mut enc)?;
        enc.finish()?;
        Ok(())
    })
}

/// The raw data file `NAME.raw` beside a detached header `NAME.nhdr`: its
/// path and the name the header gives it.
///
/// # Errors
/// [`FormatError::Usage`] for a header path without a usable file name.
pub(crate) fn detached_data_file(path: &Path) -> Result<(PathBuf, String)> {
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .ok_or_else(|| FormatError::Usage(format!("{} has no usable file name", path.display())))?;
    let name = format!("{stem}.raw");
    Ok((path.with_file_name(&name), name))
}

/// Writes a detached `.nhdr` header and its raw data file `NAME.raw`
/// beside it (data first, each file atomically).
///
/// # Errors
/// I/O errors or a header path without a file name.
pub fn write_detached(vol: &Volume, path: &Path) -> Result<()> {
    let (data_path, data_name) = detached_data_file(path)?;
    crate::vol::write_atomic_with(&data_path, |w| write_data(vol, w))?;
    let header = header_text(vol, Encoding::Raw, Some(&data_name))?;
    crate::vol::write_atomic(path, header.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(dims: Dims, voxel: VoxelType) -> Volume {
        let n = dims.byte_len(voxel).unwrap();
        let mut d: Vec<u8> = (0..n).map(|i| (i * 13 % 251) as u8).collect();
        if voxel.is_float() {
            let cb = voxel.component_bytes();
            for c in d.chunks_exact_mut(cb) {
                c[cb - 1] = 0x3f;
            }
        }
        Volume::new(dims, voxel, d).unwrap()
    }

    #[test]
    fn every_type_round_trips_attached_and_detached() {
        let dir = tempfile::tempdir().unwrap();
        for voxel in VoxelType::ALL {
            let v = ramp(Dims::new(3, 4, 5), voxel)
                .with_spacing(Some([0.5, 0.75, 2.0]))
                .with_origin(Some([1.0, -2.0, 3.5]))
                .with_metadata(Metadata {
                    orientation: Some(Orientation {
                        space: Space::Lps,
                        directions: [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]],
                    }),
                    scaling: Some(Scaling {
                        slope: 0.5,
                        inter: 3.0,
                    }),
                    ..Metadata::default()
                });
            let p = dir.path().join(format!("{voxel}.nrrd"));
            write(&v, &p).unwrap();
            assert_eq!(read(&p).unwrap().0, v, "{voxel} attached");
            let p = dir.path().join(format!("{voxel}.nhdr"));
            write_detached(&v, &p).unwrap();
            assert_eq!(read(&p).unwrap().0, v, "{voxel} detached");
        }
    }

    #[test]
    fn big_endian_ascii_hex_and_skips() {
        let dir = tempfile::tempdir().unwrap();
        let mut f = b"NRRD0004\ntype: short\ndimension: 3\nsizes: 2 1 2\nendian: big\nencoding: raw\nspacings: 1 2 3\n\n".to_vec();
        for v in [1i16, -2, 300, -32768] {
            f.extend_from_slice(&v.to_be_bytes());
        }
        let p = dir.path().join("be.nrrd");
        std::fs::write(&p, &f).unwrap();
        let (v, h) = read(&p).unwrap();
        assert_eq!(h.spacing, Some([1.0, 2.0, 3.0]));
        let vals: Vec<i16> = v
            .data()
            .chunks_exact(2)
            .map(|c| i16::from_le_bytes([c[0], c[1]]))
            .collect();
        assert_eq!(vals, [1, -2, 300, -32768]);

        let p = dir.path().join("a.nrrd");
        std::fs::write(
            &p,
            b"NRRD0001\ntype: float\ndimension: 2\nsizes: 3 1\nencoding: ascii\n\n1.5 -2\n 3e2\n",
        )
        .unwrap();
        let (v, _) = read(&p).unwrap();
        assert_eq!(v.dims(), Dims::new(3, 1, 1));
        let mut got = Vec::new();
        v.voxel().for_each_component(v.data(), |x| got.push(x));
        assert_eq!(got, [1.5, -2.0, 300.0]);

        // Detached with line skip and byte skip -1, hex.
        std::fs::write(dir.path().join("d.raw"), b"junk line\nxxABCD").unwrap();
        let p = dir.path().join("d.nhdr");
        std::fs::write(&p, b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 1 1\nencoding: raw\nbyte skip: -1\ndata file: d.raw\n").unwrap();
        assert_eq!(read(&p).unwrap().0.data(), b"CD");
        std::fs::write(&p, b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 1 1\nencoding: raw\nline skip: 1\nbyte skip: 2\ndata file: ./d.raw\n").unwrap();
        assert_eq!(read(&p).unwrap().0.data(), b"AB");
        std::fs::write(dir.path().join("h.txt"), b"0aff").unwrap();
        std::fs::write(
            &p,
            b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 1 1\nencoding: hex\ndata file: h.txt\n",
        )
        .unwrap();
        assert_eq!(read(&p).unwrap().0.data(), &[0x0a, 0xff]);
    }

    #[test]
    fn data_file_stays_in_the_folder() {
        let dir = tempfile::tempdir().unwrap();
        let inner = dir.path().join("in");
        std::fs::create_dir(&inner).unwrap();
        std::fs::write(dir.path().join("secret.raw"), [1u8, 2]).unwrap();
        let p = inner.join("x.nhdr");
        for name in ["../secret.raw", "/etc/passwd", "a/../../secret.raw"] {
            std::fs::write(
                &p,
                format!("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 1 1\nencoding: raw\ndata file: {name}\n"),
            )
            .unwrap();
            let e = read(&p).unwrap_err().to_string();
            assert!(e.contains("inside the header's folder"), "{name}: {e}");
        }
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(dir.path().join("secret.raw"), inner.join("link.raw"))
                .unwrap();
            std::fs::write(
                &p,
                "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 1 1\nencoding: raw\ndata file: link.raw\n",
            )
            .unwrap();
            assert!(read(&p).unwrap_err().to_string().contains("leaves"));
        }
    }

    #[test]
    fn malformed_headers_fail_cleanly() {
        for (text, want) in [
            (&b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 99999 99999 99999\nencoding: raw\n\nxx"[..], "truncated"),
            (b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2\nencoding: raw\n\n", "2 values"),
            (b"NRRD0004\ntype: short\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n", "endian"),
            (b"NRRD0004\ntype: long\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n", "not read"),
            (b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: bzip2\n\n", "encoding"),
            (b"NRRD0009\n", "magic"),
            (b"NRRD0004\ntype uchar\n\n", "neither"),
            (b"NRRD0004\ntype: uchar\ntype: uchar\n\n", "twice"),
            (b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 1 1 1\nencoding: raw\nspace directions: (1,0,0) (0,1,0) (0,0,1)\n\nx", "without a space"),
            (b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 1 1 1\nencoding: raw\nspace: RAS\nspace directions: (1,0,0) (0,1,0) (0,0,0)\n\nx", "usable"),
            (b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 18446744073709551615 18446744073709551615 2\nencoding: gzip\n\n", "overflow"),
        ] {
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("bad.nrrd");
            std::fs::write(&p, text).unwrap();
            let e = read(&p).unwrap_err().to_string();
            assert!(e.contains(want), "{}: {e}", String::from_utf8_lossy(text));
            assert!(!e.contains('\n'));
        }
    }

    #[test]
    fn las_and_rgb_are_understood() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.nrrd");
        let mut f = b"NRRD0004\ntype: uint8\ndimension: 4\nsizes: 3 2 1 1\nkinds: RGB-color domain domain domain\nspace: left-anterior-superior\nspace directions: none (2,0,0) (0,3,0) (0,0,4)\nspace origin: (10,20,30)\nencoding: raw\n\n".to_vec();
        f.extend_from_slice(&[1, 2, 3, 4, 5, 6]);
        std::fs::write(&p, &f).unwrap();
        let (v, h) = read(&p).unwrap();
        assert_eq!(v.voxel(), VoxelType::Rgba8);
        assert_eq!(v.data(), &[1, 2, 3, 255, 4, 5, 6, 255]);
        assert_eq!(h.spacing, Some([2.0, 3.0, 4.0]));
        assert_eq!(h.origin, Some([-10.0, 20.0, 30.0]));
        let o = h.metadata.orientation.unwrap();
        assert_eq!(o.space, Space::Ras);
        assert_eq!(o.directions[0], [-1.0, 0.0, 0.0]);
        // RGB is written back as RGB.
        let q = dir.path().join("c2.nrrd");
        write(&v, &q).unwrap();
        let (w, h2) = read(&q).unwrap();
        assert_eq!(h2.stored_components, 3);
        assert_eq!(w, v);
    }
}
