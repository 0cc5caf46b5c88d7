//! The SDSC VisTools VOL format, V1 (confirmed) and V2 (the layout this
//! project adopts; see `docs/formats/vol.md`).
//!
//! V1: `magic width height depth data`, dimensions as big-endian `i32`,
//! voxels in X-slowest, Z-fastest order. V2: `magic naxes axis{naxes}
//! chunk{naxes} data`, the chunk grid and the voxels inside a chunk in the
//! listed axis order (first listed slowest), edge chunks padded with zeros.
//!
//! Voxel payloads: VOLS one byte; VOLB R, G, B, A bytes; VOLC two
//! big-endian words, `R10 G12 B10` and `alpha16 beta16`.

use crate::error::{invalid, FormatError, Result};
use crate::util::read_exact_at;
use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use volstream_volume::{Box3, Dims, SourceError, Volume, VoxelSource, VoxelType};

/// The three VOL flavors.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VolFlavor {
    /// 8-bit scalar.
    Vols,
    /// 32-bit RGBA.
    Volb,
    /// 64-bit RGB-alpha-beta.
    Volc,
}

impl VolFlavor {
    /// "vols", "volb" or "volc".
    pub const fn name(self) -> &'static str {
        match self {
            VolFlavor::Vols => "vols",
            VolFlavor::Volb => "volb",
            VolFlavor::Volc => "volc",
        }
    }
    /// The magic written for this flavor.
    pub const fn magic(self) -> &'static [u8; 5] {
        match self {
            VolFlavor::Vols => b"VOLS\n",
            VolFlavor::Volb => b"VOLB\n",
            VolFlavor::Volc => b"VOLC\n",
        }
    }
    /// Bytes per voxel in the file.
    pub const fn file_bytes_per_voxel(self) -> usize {
        match self {
            VolFlavor::Vols => 1,
            VolFlavor::Volb => 4,
            VolFlavor::Volc => 8,
        }
    }
    /// The in-memory voxel type.
    pub const fn voxel(self) -> VoxelType {
        match self {
            VolFlavor::Vols => VoxelType::U8,
            VolFlavor::Volb => VoxelType::Rgba8,
            VolFlavor::Volc => VoxelType::Rgbab64,
        }
    }
    /// The flavor holding a voxel type, if any.
    pub const fn for_voxel(voxel: VoxelType) -> Option<VolFlavor> {
        match voxel {
            VoxelType::U8 => Some(VolFlavor::Vols),
            VoxelType::Rgba8 => Some(VolFlavor::Volb),
            VoxelType::Rgbab64 => Some(VolFlavor::Volc),
            _ => None,
        }
    }
    /// The flavor named by a file extension (`vols`, `volb`, `volc`).
    pub fn from_extension(ext: &str) -> Option<VolFlavor> {
        match ext.to_ascii_lowercase().as_str() {
            "vols" => Some(VolFlavor::Vols),
            "volb" => Some(VolFlavor::Volb),
            "volc" => Some(VolFlavor::Volc),
            _ => None,
        }
    }
}

/// A parsed VOL header.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum VolHeader {
    /// Version 1.
    V1 {
        /// Flavor.
        flavor: VolFlavor,
        /// Dimensions (x = width, y = height, z = depth).
        dims: Dims,
        /// Bytes before the voxel data (17, or 18 after `#VOLC`).
        header_len: usize,
    },
    /// Version 2, adopted layout.
    V2(V2Header),
}

/// The adopted V2 header.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct V2Header {
    /// Flavor.
    pub flavor: VolFlavor,
    /// Dimensions by axis name.
    pub dims: Dims,
    /// Volume axis (0 = x, 1 = y, 2 = z) of each listed axis, slowest first.
    pub order: [usize; 3],
    /// Axis names as written, slowest first.
    pub names: [String; 3],
    /// Chunk extent along x, y, z.
    pub chunk: [usize; 3],
    /// Bytes before the voxel data.
    pub header_len: usize,
}

impl VolHeader {
    /// Flavor of the file.
    pub fn flavor(&self) -> VolFlavor {
        match self {
            VolHeader::V1 { flavor, .. } => *flavor,
            VolHeader::V2(h) => h.flavor,
        }
    }
    /// Dimensions of the volume.
    pub fn dims(&self) -> Dims {
        match self {
            VolHeader::V1 { dims, .. } => *dims,
            VolHeader::V2(h) => h.dims,
        }
    }
}

/// Bytes of a file prefix that always hold a complete V2 header
/// (3 axes with names of at most [`MAX_AXIS_NAME`] bytes).
pub const HEADER_PREFIX: usize = 6 + 4 + 3 * (4 + MAX_AXIS_NAME + 4) + 3 * 4;
/// Longest axis name accepted in a V2 header.
pub const MAX_AXIS_NAME: usize = 64;

fn be_i32(buf: &[u8], at: usize) -> Option<i32> {
    buf.get(at..at + 4)
        .map(|b| i32::from_be_bytes([b[0], b[1], b[2], b[3]]))
}

/// Parses a VOL header from the first bytes of a file (at least
/// [`HEADER_PREFIX`] bytes, or the whole file when shorter) and the file's
/// full length, following the V1/V2 detection of `docs/formats/vol.md`.
///
/// # Errors
/// [`FormatError::Invalid`] naming what was found when the bytes are neither
/// V1 nor the adopted V2 layout.
pub fn parse_header(prefix: &[u8], file_len: u64) -> Result<VolHeader> {
    let (flavor, magic_len) = if prefix.starts_with(b"#VOLC\n") {
        (VolFlavor::Volc, 6)
    } else if prefix.starts_with(b"VOLS\n") {
        (VolFlavor::Vols, 5)
    } else if prefix.starts_with(b"VOLB\n") {
        (VolFlavor::Volb, 5)
    } else if prefix.starts_with(b"VOLC\n") {
        (VolFlavor::Volc, 5)
    } else {
        let shown: String = prefix
            .iter()
            .take(6)
            .map(|&b| {
                if b.is_ascii_graphic() {
                    (b as char).to_string()
                } else {
                    format!("\\x{b:02x}")
                }
            })
            .collect();
        return Err(invalid(format!(
            "not a VOL file: magic is {shown:?}, expected VOLS, VOLB, VOLC or #VOLC followed by a newline"
        )));
    };
    let bpv = flavor.file_bytes_per_voxel() as u64;
    let (Some(w), Some(h), Some(d)) = (
        be_i32(prefix, magic_len),
        be_i32(prefix, magic_len + 4),
        be_i32(prefix, magic_len + 8),
    ) else {
        return Err(invalid(format!(
            "truncated VOL header: the file is {file_len} bytes, a header needs {}",
            magic_len + 12
        )));
    };
    let v1_header = (magic_len + 12) as u64;
    let v1_size = if w >= 1 && h >= 1 && d >= 1 {
        (w as u64)
            .checked_mul(h as u64)
            .and_then(|n| n.checked_mul(d as u64))
            .and_then(|n| n.checked_mul(bpv))
            .and_then(|n| n.checked_add(v1_header))
    } else {
        None
    };
    if v1_size == Some(file_len) {
        return Ok(VolHeader::V1 {
            flavor,
            dims: Dims::new(w as usize, h as usize, d as usize),
            header_len: magic_len + 12,
        });
    }
    if magic_len == 6 {
        // `#VOLC` is a V1 legacy alias; there is no V2 with it.
        return Err(v1_mismatch(w, h, d, v1_size, file_len));
    }
    match parse_v2(prefix, flavor, file_len) {
        Ok(h) => Ok(VolHeader::V2(h)),
        Err(v2_problem) => {
            if w >= 1 && h >= 1 && d >= 1 && v1_size.is_some_and(|s| s > file_len) && w != 3 {
                // Looks like a V1 header on a short file.
                return Err(v1_mismatch(w, h, d, v1_size, file_len));
            }
            Err(invalid(format!(
                "not VOL V1 ({}), and its V2 header is not the layout this reader knows ({v2_problem})",
                describe_v1(w, h, d, v1_size, file_len)
            )))
        }
    }
}

fn describe_v1(w: i32, h: i32, d: i32, v1_size: Option<u64>, file_len: u64) -> String {
    if w < 1 || h < 1 || d < 1 {
        return format!("dimensions {w}x{h}x{d} must each be at least 1");
    }
    match v1_size {
        None => format!("dimensions {w}x{h}x{d} overflow"),
        Some(s) => format!("dimensions {w}x{h}x{d} need {s} bytes, the file has {file_len}"),
    }
}

fn v1_mismatch(w: i32, h: i32, d: i32, v1_size: Option<u64>, file_len: u64) -> FormatError {
    match v1_size {
        Some(s) if s > file_len => invalid(format!(
            "truncated VOL V1 file: dimensions {w}x{h}x{d} need {s} bytes, the file has {file_len}"
        )),
        _ => invalid(format!(
            "bad VOL V1 header: {}",
            describe_v1(w, h, d, v1_size, file_len)
        )),
    }
}

fn parse_v2(
    prefix: &[u8],
    flavor: VolFlavor,
    file_len: u64,
) -> std::result::Result<V2Header, String> {
    let mut at = 5;
    let mut next = |what: &str| -> std::result::Result<i32, String> {
        let v = be_i32(prefix, at).ok_or_else(|| format!("header ends before {what}"))?;
        at += 4;
        Ok(v)
    };
    let naxes = next("the axis count")?;
    if naxes != 3 {
        return Err(format!("axis count is {naxes}, expected 3"));
    }
    let mut names: [String; 3] = Default::default();
    let mut extents = [0usize; 3];
    let mut order = [usize::MAX; 3];
    let mut pos = 9;
    for i in 0..3 {
        let namelen = be_i32(prefix, pos).ok_or("header ends before an axis name length")?;
        pos += 4;
        if namelen < 1 || namelen as usize > MAX_AXIS_NAME {
            return Err(format!(
                "axis {i} name length is {namelen}, expected 1..={MAX_AXIS_NAME}"
            ));
        }
        let name = prefix
            .get(pos..pos + namelen as usize)
            .ok_or("header ends inside an axis name")?;
        pos += namelen as usize;
        let name = String::from_utf8_lossy(name).into_owned();
        let axis = match name.to_ascii_uppercase().as_str() {
            "X" => 0,
            "Y" => 1,
            "Z" => 2,
            _ => return Err(format!("axis {i} is named {name:?}, expected X, Y or Z")),
        };
        if order.contains(&axis) {
            return Err(format!("axis {name:?} is listed twice"));
        }
        let extent = be_i32(prefix, pos).ok_or("header ends before an axis extent")?;
        pos += 4;
        if extent < 1 {
            return Err(format!(
                "axis {name} has extent {extent}, expected at least 1"
            ));
        }
        order[i] = axis;
        names[i] = name;
        extents[axis] = extent as usize;
    }
    let mut chunk = [0usize; 3];
    for &axis in &order {
        let c = be_i32(prefix, pos).ok_or("header ends before the chunk sizes")?;
        pos += 4;
        let extent = extents[axis];
        if c < 1 || c as usize > extent {
            return Err(format!(
                "chunk size {c} along {} is outside 1..={extent}",
                ["X", "Y", "Z"][axis]
            ));
        }
        chunk[axis] = c as usize;
    }
    let _ = &mut next;
    let mut padded: u64 = flavor.file_bytes_per_voxel() as u64;
    for a in 0..3 {
        let n = extents[a].div_ceil(chunk[a]) as u64 * chunk[a] as u64;
        padded = padded
            .checked_mul(n)
            .ok_or("the padded chunk grid overflows")?;
    }
    let expected = padded + pos as u64;
    if expected != file_len {
        return Err(format!(
            "a {}x{}x{} volume in {}x{}x{} chunks needs {expected} bytes, the file has {file_len}",
            extents[0], extents[1], extents[2], chunk[0], chunk[1], chunk[2]
        ));
    }
    Ok(V2Header {
        flavor,
        dims: Dims::from_array(extents),
        order,
        names,
        chunk,
        header_len: pos,
    })
}

/// Decodes `n` file voxels of `flavor` into canonical bytes, appending.
fn decode_voxels(flavor: VolFlavor, file: &[u8], out: &mut Vec<u8>) {
    match flavor {
        VolFlavor::Vols | VolFlavor::Volb => out.extend_from_slice(file),
        VolFlavor::Volc => {
            for v in file.chunks_exact(8) {
                let w0 = u32::from_be_bytes([v[0], v[1], v[2], v[3]]);
                let w1 = u32::from_be_bytes([v[4], v[5], v[6], v[7]]);
                for c in [
                    (w0 >> 22) as u16,
                    ((w0 >> 10) & 0xFFF) as u16,
                    (w0 & 0x3FF) as u16,
                    (w1 >> 16) as u16,
                    (w1 & 0xFFFF) as u16,
                ] {
                    out.extend_from_slice(&c.to_le_bytes());
                }
            }
        }
    }
}

/// Encodes canonical voxel bytes into the file encoding of `flavor`.
fn encode_voxels(flavor: VolFlavor, canon: &[u8], out: &mut Vec<u8>) -> Result<()> {
    match flavor {
        VolFlavor::Vols | VolFlavor::Volb => out.extend_from_slice(canon),
        VolFlavor::Volc => {
            for v in canon.chunks_exact(10) {
                let c: [u32; 5] = std::array::from_fn(|i| {
                    u32::from(u16::from_le_bytes([v[2 * i], v[2 * i + 1]]))
                });
                if c[0] > 0x3FF || c[1] > 0xFFF || c[2] > 0x3FF {
                    return Err(FormatError::Usage(format!(
                        "VOLC holds R and B in 10 bits and G in 12 bits; got R={} G={} B={}",
                        c[0], c[1], c[2]
                    )));
                }
                out.extend_from_slice(&((c[0] << 22) | (c[1] << 10) | c[2]).to_be_bytes());
                out.extend_from_slice(&((c[3] << 16) | c[4]).to_be_bytes());
            }
        }
    }
    Ok(())
}

/// Reads the header of an open file.
fn read_header(file: &File) -> Result<VolHeader> {
    let len = file.metadata()?.len();
    let mut prefix = vec![0u8; (HEADER_PREFIX as u64).min(len) as usize];
    read_exact_at(file, &mut prefix, 0)?;
    parse_header(&prefix, len)
}

/// Reads the header of a VOL file.
///
/// # Errors
/// I/O errors, or [`FormatError::Invalid`] for a header that is not VOL.
pub fn probe(path: &Path) -> Result<VolHeader> {
    read_header(&File::open(path)?)
}

/// Reads a whole VOL file (V1 or V2) into the canonical layout.
///
/// # Errors
/// I/O errors or an invalid header.
pub fn read(path: &Path) -> Result<Volume> {
    let file = File::open(path)?;
    match read_header(&file)? {
        VolHeader::V1 {
            flavor,
            dims,
            header_len,
        } => {
            // The header check made the data length equal to the file's.
            let n = dims
                .voxel_count()
                .ok_or_else(|| invalid("dimensions overflow"))?;
            let mut raw = vec![0u8; n * flavor.file_bytes_per_voxel()];
            read_exact_at(&file, &mut raw, header_len as u64)?;
            let mut canon = Vec::with_capacity(n * flavor.voxel().bytes_per_voxel());
            decode_voxels(flavor, &raw, &mut canon);
            drop(raw);
            Ok(Volume::from_x_slowest(dims, flavor.voxel(), &canon)?)
        }
        VolHeader::V2(header) => {
            let reader = V2Reader {
                file,
                header,
                bytes_read: AtomicU64::new(0),
            };
            reader.read_region(&reader.header.dims.full_box())
        }
    }
}

/// A V2 file open for sub-volume reads that touch only the chunks they need.
#[derive(Debug)]
pub struct V2Reader {
    file: File,
    header: V2Header,
    bytes_read: AtomicU64,
}

impl V2Reader {
    /// Opens a V2 file.
    ///
    /// # Errors
    /// I/O errors, an invalid header, or a V1 file.
    pub fn open(path: &Path) -> Result<Self> {
        let file = File::open(path)?;
        match read_header(&file)? {
            VolHeader::V2(header) => Ok(Self {
                file,
                header,
                bytes_read: AtomicU64::new(0),
            }),
            VolHeader::V1 { .. } => Err(FormatError::Usage("this is a VOL V1 file, not V2".into())),
        }
    }

    /// The header.
    pub fn header(&self) -> &V2Header {
        &self.header
    }

    /// Voxel data bytes read from the file so far.
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read.load(Ordering::Relaxed)
    }

    /// Reads the voxels inside `roi`, touching only the chunks it overlaps.
    ///
    /// # Errors
    /// A box outside the volume, or I/O errors.
    pub fn read_region(&self, roi: &Box3) -> Result<Volume> {
        let h = &self.header;
        roi.check_within(h.dims)
            .map_err(volstream_volume::VolumeError::from)?;
        let flavor = h.flavor;
        let voxel = flavor.voxel();
        let fbpv = flavor.file_bytes_per_voxel();
        let cbpv = voxel.bytes_per_voxel();
        let out_dims = roi.dims();
        let mut out = vec![
            0u8;
            out_dims
                .byte_len(voxel)
                .ok_or_else(|| invalid("region too large"))?
        ];
        let grid: [usize; 3] = std::array::from_fn(|a| h.dims.to_array()[a].div_ceil(h.chunk[a]));
        let chunk_voxels = h.chunk[0] * h.chunk[1] * h.chunk[2];
        let mut raw = vec![0u8; chunk_voxels * fbpv];
        let mut canon = Vec::with_capacity(chunk_voxels * cbpv);
        let (o0, o1, o2) = (h.order[0], h.order[1], h.order[2]);
        let first: [usize; 3] = std::array::from_fn(|a| roi.min[a] / h.chunk[a]);
        let last: [usize; 3] = std::array::from_fn(|a| (roi.max[a] - 1) / h.chunk[a]);
        for gz in first[2]..=last[2] {
            for gy in first[1]..=last[1] {
                for gx in first[0]..=last[0] {
                    let g = [gx, gy, gz];
                    let chunk_index = (g[o0] * grid[o1] + g[o1]) * grid[o2] + g[o2];
                    let offset = h.header_len as u64 + (chunk_index * chunk_voxels * fbpv) as u64;
                    read_exact_at(&self.file, &mut raw, offset)?;
                    self.bytes_read
                        .fetch_add(raw.len() as u64, Ordering::Relaxed);
                    canon.clear();
                    decode_voxels(flavor, &raw, &mut canon);
                    // Copy the overlap of this chunk and the box.
                    let lo: [usize; 3] =
                        std::array::from_fn(|a| (g[a] * h.chunk[a]).max(roi.min[a]));
                    let hi: [usize; 3] =
                        std::array::from_fn(|a| ((g[a] + 1) * h.chunk[a]).min(roi.max[a]));
                    let stride = [
                        h.chunk[o1] * h.chunk[o2], // of listed axis 0
                        h.chunk[o2],
                        1,
                    ];
                    let mut axis_stride = [0usize; 3];
                    for (k, &a) in h.order.iter().enumerate() {
                        axis_stride[a] = stride[k];
                    }
                    for z in lo[2]..hi[2] {
                        for y in lo[1]..hi[1] {
                            for x in lo[0]..hi[0] {
                                let local = (x - g[0] * h.chunk[0]) * axis_stride[0]
                                    + (y - g[1] * h.chunk[1]) * axis_stride[1]
                                    + (z - g[2] * h.chunk[2]) * axis_stride[2];
                                let d = (((z - roi.min[2]) * out_dims.y + (y - roi.min[1]))
                                    * out_dims.x
                                    + (x - roi.min[0]))
                                    * cbpv;
                                out[d..d + cbpv]
                                    .copy_from_slice(&canon[local * cbpv..(local + 1) * cbpv]);
                            }
                        }
                    }
                }
            }
        }
        Ok(Volume::new(out_dims, voxel, out)?)
    }
}

impl VoxelSource for V2Reader {
    fn dims(&self) -> Dims {
        self.header.dims
    }
    fn voxel(&self) -> VoxelType {
        self.header.flavor.voxel()
    }
    fn read_box(&self, roi: &Box3) -> std::result::Result<Volume, SourceError> {
        Ok(self.read_region(roi)?)
    }
}

/// Encodes a volume as VOL bytes: V1 when `chunk` is `None`, else V2 with
/// axes X, Y, Z (X slowest, as in V1) and chunks of `chunk` voxels a side
/// (clamped to each extent).
///
/// # Errors
/// [`FormatError::IncompatibleVoxel`] when the flavor does not hold the
/// volume's voxel type.
pub fn encode(
    volume: &Volume,
    flavor: VolFlavor,
    chunk: Option<usize>,
    out: &mut Vec<u8>,
) -> Result<()> {
    if flavor.voxel() != volume.voxel() {
        return Err(FormatError::IncompatibleVoxel {
            format: flavor.name(),
            voxel: volume.voxel(),
            hint: format!(
                "; it holds {} (use --window LO,HI to rescale scalars to u8)",
                flavor.voxel()
            ),
        });
    }
    let dims = volume.dims();
    let to_i32 = |n: usize| -> Result<i32> {
        i32::try_from(n)
            .map_err(|_| FormatError::Usage(format!("extent {n} does not fit VOL's 32-bit header")))
    };
    out.extend_from_slice(flavor.magic());
    let Some(c) = chunk else {
        for n in dims.to_array() {
            out.extend_from_slice(&to_i32(n)?.to_be_bytes());
        }
        return encode_voxels(flavor, &volume.to_x_slowest(), out);
    };
    if c == 0 {
        return Err(FormatError::Usage("chunk size must be at least 1".into()));
    }
    let chunk: [usize; 3] = std::array::from_fn(|a| c.min(dims.to_array()[a]));
    out.extend_from_slice(&3i32.to_be_bytes());
    for (name, n) in [(b'X', dims.x), (b'Y', dims.y), (b'Z', dims.z)] {
        out.extend_from_slice(&1i32.to_be_bytes());
        out.push(name);
        out.extend_from_slice(&to_i32(n)?.to_be_bytes());
    }
    for c in chunk {
        out.extend_from_slice(&to_i32(c)?.to_be_bytes());
    }
    let bpv = volume.voxel().bytes_per_voxel();
    let grid: [usize; 3] = std::array::from_fn(|a| dims.to_array()[a].div_ceil(chunk[a]));
    let mut canon = vec![0u8; chunk[0] * chunk[1] * chunk[2] * bpv];
    // Chunk grid and voxels inside a chunk both X slowest, Z fastest.
    for gx in 0..grid[0] {
        for gy in 0..grid[1] {
            for gz in 0..grid[2] {
                canon.fill(0);
                for lx in 0..chunk[0] {
                    let x = gx * chunk[0] + lx;
                    for ly in 0..chunk[1] {
                        let y = gy * chunk[1] + ly;
                        for lz in 0..chunk[2] {
                            let z = gz * chunk[2] + lz;
                            if x < dims.x && y < dims.y && z < dims.z {
                                let d = ((lx * chunk[1] + ly) * chunk[2] + lz) * bpv;
                                canon[d..d + bpv].copy_from_slice(volume.voxel_bytes(x, y, z));
                            }
                        }
                    }
                }
                encode_voxels(flavor, &canon, out)?;
            }
        }
    }
    Ok(())
}

/// Writes `bytes` to `path` atomically: a temporary file in the same
/// folder, fsync, then rename. Nothing is left behind on failure.
///
/// # Errors
/// I/O errors.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes).map_err(FormatError::from))
}

/// The temporary file an atomic write of `path` fills: in the same folder,
/// so that the final rename stays on one file system; removed when dropped.
///
/// # Errors
/// I/O errors.
pub(crate) fn temp_beside(path: &Path) -> Result<tempfile::NamedTempFile> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    Ok(tempfile::Builder::new()
        .prefix(".volstream-")
        .suffix(".tmp")
        .tempfile_in(dir)?)
}

/// Like [`write_atomic`], with the content produced by a writer callback.
///
/// # Errors
/// I/O errors or the callback's error.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> Result<()>,
) -> Result<()> {
    let mut tmp = temp_beside(path)?;
    {
        let mut w = std::io::BufWriter::new(tmp.as_file_mut());
        fill(&mut w)?;
        w.flush()?;
    }
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| FormatError::Io(e.error))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).unwrap())
            .collect()
    }

    fn write_tmp(bytes: &[u8]) -> tempfile::NamedTempFile {
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(bytes).unwrap();
        f
    }

    #[test]
    fn golden_vols_header() {
        let h = hex("56 4F 4C 53 0A  00 00 01 00  00 00 01 00  00 00 00 71");
        let parsed = parse_header(&h, 17 + 256 * 256 * 113).unwrap();
        assert_eq!(
            parsed,
            VolHeader::V1 {
                flavor: VolFlavor::Vols,
                dims: Dims::new(256, 256, 113),
                header_len: 17
            }
        );
        assert!(parse_header(&h, 17 + 256 * 256 * 113 - 1)
            .unwrap_err()
            .to_string()
            .contains("truncated"));
    }

    #[test]
    fn golden_volb() {
        let bytes =
            hex("56 4F 4C 42 0A  00 00 00 01  00 00 00 01  00 00 00 02  FF 00 00 80  00 FF 00 FF");
        let f = write_tmp(&bytes);
        let v = read(f.path()).unwrap();
        assert_eq!(v.dims(), Dims::new(1, 1, 2));
        assert_eq!(v.voxel(), VoxelType::Rgba8);
        assert_eq!(v.voxel_bytes(0, 0, 0), &[255, 0, 0, 128]);
        assert_eq!(v.voxel_bytes(0, 0, 1), &[0, 255, 0, 255]);
        let mut out = Vec::new();
        encode(&v, VolFlavor::Volb, None, &mut out).unwrap();
        assert_eq!(out, bytes);
    }

    #[test]
    fn golden_volc_and_legacy_magic() {
        let bytes =
            hex("56 4F 4C 43 0A  00 00 00 01  00 00 00 01  00 00 00 01  FF E0 02 00  FF FF 12 34");
        let legacy = hex(
            "23 56 4F 4C 43 0A  00 00 00 01  00 00 00 01  00 00 00 01  FF E0 02 00  FF FF 12 34",
        );
        for b in [&bytes, &legacy] {
            let f = write_tmp(b);
            let v = read(f.path()).unwrap();
            let c: Vec<u16> = v
                .data()
                .chunks(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect();
            assert_eq!(c, vec![1023, 2048, 512, 0xFFFF, 0x1234]);
            let mut out = Vec::new();
            encode(&v, VolFlavor::Volc, None, &mut out).unwrap();
            assert_eq!(out, bytes, "written with the VOLC magic, never #VOLC");
        }
    }

    #[test]
    fn golden_v2_header() {
        let h = hex("56 4F 4C 53 0A   00 00 00 03
             00 00 00 01 58 00 00 01 00    00 00 00 01 59 00 00 01 00    00 00 00 01 5A 00 00 00 71
             00 00 00 20 00 00 00 20 00 00 00 20");
        assert_eq!(h.len(), 48);
        let VolHeader::V2(v2) = parse_header(&h, 48 + 8_388_608).unwrap() else {
            panic!("not V2")
        };
        assert_eq!(v2.dims, Dims::new(256, 256, 113));
        assert_eq!(v2.chunk, [32, 32, 32]);
        assert_eq!(v2.order, [0, 1, 2]);
        assert_eq!(v2.header_len, 48);
        let err = parse_header(&h, 48 + 8_388_607).unwrap_err().to_string();
        assert!(
            err.contains("not VOL V1") && err.contains("V2 header"),
            "{err}"
        );
    }

    #[test]
    fn v2_encode_matches_golden_header_and_round_trips() {
        let dims = Dims::new(5, 3, 7);
        let data: Vec<u8> = (0..dims.voxel_count().unwrap())
            .map(|i| (i * 13 % 256) as u8)
            .collect();
        let v = Volume::new(dims, VoxelType::U8, data).unwrap();
        let mut out = Vec::new();
        encode(&v, VolFlavor::Vols, Some(2), &mut out).unwrap();
        // 3 x 2 x 4 chunks of 8 voxels.
        assert_eq!(out.len(), 48 + 3 * 2 * 4 * 8);
        let f = write_tmp(&out);
        assert_eq!(read(f.path()).unwrap(), v);
        let r = V2Reader::open(f.path()).unwrap();
        let roi = Box3::new([1, 0, 2], [4, 3, 3]);
        assert_eq!(r.read_region(&roi).unwrap(), v.crop(&roi).unwrap());
    }

    #[test]
    fn v2_axis_order_is_respected() {
        // Axes listed Z, X, Y with 1x1x1 chunks: the file holds voxels with
        // Z slowest and Y fastest.
        let mut b = b"VOLS\n".to_vec();
        b.extend_from_slice(&3i32.to_be_bytes());
        for (n, e) in [(b'Z', 2i32), (b'X', 2), (b'Y', 3)] {
            b.extend_from_slice(&1i32.to_be_bytes());
            b.push(n);
            b.extend_from_slice(&e.to_be_bytes());
        }
        for _ in 0..3 {
            b.extend_from_slice(&1i32.to_be_bytes());
        }
        b.extend((0u8..12).collect::<Vec<_>>());
        let f = write_tmp(&b);
        let v = read(f.path()).unwrap();
        assert_eq!(v.dims(), Dims::new(2, 3, 2));
        for z in 0..2 {
            for x in 0..2 {
                for y in 0..3 {
                    assert_eq!(v.voxel_bytes(x, y, z)[0] as usize, (z * 2 + x) * 3 + y);
                }
            }
        }
    }

    #[test]
    fn bad_headers_fail_cleanly() {
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (b"VOLX\n".to_vec(), "not a VOL file"),
            (b"VOLS\n\0\0".to_vec(), "truncated"),
            (
                [
                    b"VOLS\n".as_slice(),
                    &0i32.to_be_bytes(),
                    &1i32.to_be_bytes(),
                    &1i32.to_be_bytes(),
                ]
                .concat(),
                "at least 1",
            ),
            (
                [
                    b"VOLS\n".as_slice(),
                    &(-5i32).to_be_bytes(),
                    &1i32.to_be_bytes(),
                    &1i32.to_be_bytes(),
                ]
                .concat(),
                "at least 1",
            ),
            (
                [
                    b"VOLS\n".as_slice(),
                    &i32::MAX.to_be_bytes(),
                    &i32::MAX.to_be_bytes(),
                    &i32::MAX.to_be_bytes(),
                ]
                .concat(),
                "not VOL V1",
            ),
        ];
        for (bytes, want) in cases {
            let err = parse_header(&bytes, bytes.len() as u64)
                .unwrap_err()
                .to_string();
            assert!(err.contains(want), "{err:?} should contain {want:?}");
        }
    }
}
