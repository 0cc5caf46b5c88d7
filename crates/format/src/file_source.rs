//! Box-by-box reading of files whose voxels lie uncompressed, x fastest,
//! slice after slice at one offset (raw files, uncompressed NIfTI `.nii`,
//! raw-encoded NRRD) or each slice at an offset of its own (the pages of an
//! uncompressed TIFF stack). The encoder and the server read such a file a
//! block at a time with positioned reads instead of loading it whole, so a
//! volume larger than memory still encodes (as VOL V2 files do through
//! [`crate::V2Reader`]).
//!
//! A volume stored otherwise (gzip-compressed NIfTI and NRRD, compressed
//! TIFF pages, a DICOM series) is read into memory when it is small and,
//! above [`Spill::above`] bytes of voxels, *spilled*: decoded once, in
//! order, into an anonymous temporary file (unlinked from the start, so
//! nothing is left behind whatever happens) that a [`FileSource`] then
//! reads box by box. Memory stays bounded by a slice or a buffer whatever
//! the volume's size; the temporary file takes the volume's bytes of disk.

use crate::error::{invalid, Result};
use crate::util::{read_exact_at, swap_components};
use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use volstream_volume::{
    sub_box_geometry, Box3, Dims, Metadata, Orientation, SourceError, Volume, VoxelSource,
    VoxelType,
};

/// How a voxel is stored in the file, relative to its canonical bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Stored {
    /// Canonical: little-endian components.
    Little,
    /// Big-endian components (reversed on reading).
    Big,
    /// Three bytes R, G, B, read as rgba8 with alpha 255.
    Rgb24,
}

impl Stored {
    /// How a file stores voxels of `voxel`: as three RGB bytes (`rgb24`),
    /// big-endian components (`big_endian`, where a component has more
    /// than one byte), or already canonical.
    pub(crate) fn of(voxel: VoxelType, big_endian: bool, rgb24: bool) -> Stored {
        if rgb24 {
            Stored::Rgb24
        } else if big_endian && voxel.component_bytes() > 1 {
            Stored::Big
        } else {
            Stored::Little
        }
    }

    /// The bytes `dims` voxels of `voxel` take stored this way; an error
    /// when the product overflows.
    fn bytes_of(self, dims: Dims, voxel: VoxelType) -> Result<u64> {
        dims.voxel_count()
            .and_then(|n| (n as u64).checked_mul(self.bytes_per_voxel(voxel) as u64))
            .ok_or_else(|| invalid(format!("dimensions {dims} of {voxel} overflow")))
    }

    fn bytes_per_voxel(self, voxel: VoxelType) -> usize {
        match self {
            Stored::Rgb24 => 3,
            _ => voxel.bytes_per_voxel(),
        }
    }
}

/// Told when a volume starts to spill: the volume's own path and, where
/// its reader knows it beforehand, how many bytes the temporary file will
/// take (a page-by-page reader spills when it passes the threshold, not
/// knowing its total).
pub type SpillNotice = std::sync::Arc<dyn Fn(&Path, Option<u64>) + Send + Sync>;

/// When and where a volume that cannot be read in place is spilled to a
/// temporary file (module docs).
#[derive(Clone)]
pub struct Spill {
    /// Volumes of more than this many bytes of voxels are spilled; smaller
    /// ones are read into memory (faster, and their memory is small).
    pub above: u64,
    /// The folder of the temporary files (the system's temporary folder by
    /// default; point it at a disk with room where that is a RAM disk).
    pub dir: PathBuf,
    /// Called as each volume starts to spill, so that a program can say
    /// that it writes a temporary file of that size, and where.
    pub notice: Option<SpillNotice>,
}

impl std::fmt::Debug for Spill {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Spill")
            .field("above", &self.above)
            .field("dir", &self.dir)
            .field("notice", &self.notice.is_some())
            .finish()
    }
}

impl Spill {
    /// The default threshold: 1 GiB of voxels.
    pub const DEFAULT_ABOVE: u64 = 1 << 30;

    /// Spills volumes of more than `above` bytes into `dir`.
    pub fn new(above: u64, dir: impl Into<PathBuf>) -> Spill {
        Spill {
            above,
            dir: dir.into(),
            notice: None,
        }
    }

    /// The same policy, telling `notice` as each volume starts to spill.
    pub fn with_notice(
        mut self,
        notice: impl Fn(&Path, Option<u64>) + Send + Sync + 'static,
    ) -> Spill {
        self.notice = Some(std::sync::Arc::new(notice));
        self
    }

    /// Never spills: every volume that cannot be read in place is read
    /// into memory.
    pub fn never() -> Spill {
        Spill::new(u64::MAX, std::env::temp_dir())
    }

    /// Whether a volume of `bytes` bytes of voxels is spilled.
    pub fn wants(&self, bytes: u64) -> bool {
        bytes > self.above
    }

    /// A new anonymous temporary file in [`Spill::dir`] for the voxels of
    /// `input` (`bytes` of them where known), after telling the notice.
    pub(crate) fn file(&self, input: &Path, bytes: Option<u64>) -> Result<File> {
        if let Some(notice) = &self.notice {
            notice(input, bytes);
        }
        tempfile::tempfile_in(&self.dir).map_err(|e| {
            crate::FormatError::Io(std::io::Error::new(
                e.kind(),
                format!(
                    "cannot create a temporary file in {} for the decoded voxels: {e}",
                    self.dir.display()
                ),
            ))
        })
    }
}

impl Default for Spill {
    /// [`Spill::DEFAULT_ABOVE`] in the system's temporary folder.
    fn default() -> Self {
        Spill::new(Spill::DEFAULT_ABOVE, std::env::temp_dir())
    }
}

/// A volume that its reader could not read in place, decoded: into
/// memory, or spilled to a temporary file.
#[derive(Debug)]
pub enum Decoded {
    /// At most [`Spill::above`] bytes: in memory.
    Memory(Volume),
    /// More: in a spill file, read box by box.
    Spilled(FileSource),
}

impl Decoded {
    /// The volume as a box reader, whichever it is.
    pub fn into_source(self) -> Box<dyn VoxelSource + Send> {
        match self {
            Decoded::Memory(v) => Box::new(v),
            Decoded::Spilled(s) => Box::new(s),
        }
    }
}

/// The most bytes a deflate stream expands to per byte (its longest match,
/// 258 bytes, costs at least about two bits), with room to spare.
const GZIP_MAX_RATIO: u64 = 1100;

/// Refuses, before anything is spilled, voxels that a gzip stream of
/// `compressed` bytes cannot hold: a header promising more than that (a
/// damaged or hostile file) would otherwise start a temporary file of the
/// promised size.
pub(crate) fn check_gzip_holds(compressed: u64, need: u64, what: &str) -> Result<()> {
    if need
        > compressed
            .saturating_mul(GZIP_MAX_RATIO)
            .saturating_add(1 << 16)
    {
        return Err(invalid(format!(
            "truncated {what}: {need} bytes of voxels cannot come from {compressed} bytes of gzip data"
        )));
    }
    Ok(())
}

/// Copies exactly `len` bytes of `r` (the voxels of `input`) into a new
/// spill file; a stream that ends sooner is an error naming `what` and the
/// bytes found. `read_error` turns the reader's errors (a corrupt gzip
/// stream) into this crate's. The file is made (and the notice told) once
/// the first MiB has decoded, so that a stream damaged from the start
/// fails with its one error and no temporary file.
pub(crate) fn spill_stream(
    spill: &Spill,
    input: &Path,
    r: &mut dyn Read,
    len: u64,
    what: &str,
    read_error: impl Fn(std::io::Error) -> crate::FormatError,
) -> Result<File> {
    // Read and written a MiB at a time (no buffered writer needed).
    let mut buf = vec![0u8; 1 << 20];
    let mut file: Option<File> = None;
    let mut copied = 0u64;
    while copied < len {
        let want = buf
            .len()
            .min((len - copied).try_into().unwrap_or(usize::MAX));
        let mut got = 0;
        while got < want {
            match r.read(&mut buf[got..want]) {
                Ok(0) => {
                    let found = copied + got as u64;
                    return Err(invalid(format!(
                        "truncated {what}: {len} bytes of voxels expected, the data ends after {found}"
                    )));
                }
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(read_error(e)),
            }
        }
        let out = match &mut file {
            Some(f) => f,
            None => file.insert(spill.file(input, Some(len))?),
        };
        out.write_all(&buf[..want]).map_err(spill_write_error)?;
        copied += want as u64;
    }
    match file {
        Some(f) => Ok(f),
        None => spill.file(input, Some(0)),
    }
}

/// Bytes gathered in order (decoded pages of unknown number): in memory
/// until they pass [`Spill::above`], then moved to a spill file and
/// appended there.
pub(crate) struct SpillBuffer<'a> {
    spill: &'a Spill,
    input: &'a Path,
    mem: Vec<u8>,
    file: Option<std::io::BufWriter<File>>,
    len: u64,
}

impl<'a> SpillBuffer<'a> {
    /// A buffer for the voxels of `input`.
    pub(crate) fn new(spill: &'a Spill, input: &'a Path) -> SpillBuffer<'a> {
        SpillBuffer {
            spill,
            input,
            mem: Vec::new(),
            file: None,
            len: 0,
        }
    }

    /// Appends `bytes`.
    pub(crate) fn push(&mut self, bytes: &[u8]) -> Result<()> {
        let len = self.len + bytes.len() as u64;
        if self.file.is_none() && self.spill.wants(len) {
            let file = self.spill.file(self.input, None)?;
            let mut w = std::io::BufWriter::with_capacity(1 << 20, file);
            w.write_all(&self.mem).map_err(spill_write_error)?;
            self.mem = Vec::new();
            self.file = Some(w);
        }
        match &mut self.file {
            Some(w) => w.write_all(bytes).map_err(spill_write_error)?,
            None => self.mem.extend_from_slice(bytes),
        }
        self.len = len;
        Ok(())
    }

    /// The bytes gathered.
    pub(crate) fn finish(self) -> Result<Gathered> {
        Ok(match self.file {
            None => Gathered::Memory(self.mem),
            Some(w) => Gathered::File(
                w.into_inner()
                    .map_err(|e| spill_write_error(e.into_error()))?,
            ),
        })
    }
}

/// Where a [`SpillBuffer`]'s bytes ended up.
pub(crate) enum Gathered {
    /// Under the threshold: in memory.
    Memory(Vec<u8>),
    /// In a spill file, from its start.
    File(File),
}

impl Gathered {
    /// The volume these canonical bytes hold (`dims` of `voxel`, read from
    /// `path`), in memory or spilled.
    pub(crate) fn into_decoded(
        self,
        path: &Path,
        dims: Dims,
        voxel: VoxelType,
        spacing: Option<[f64; 3]>,
        metadata: Metadata,
    ) -> Result<Decoded> {
        Ok(match self {
            Gathered::Memory(data) => Decoded::Memory(
                Volume::new(dims, voxel, data)?
                    .with_spacing(spacing)
                    .with_metadata(metadata),
            ),
            Gathered::File(file) => Decoded::Spilled(
                FileSource::spilled(path, file, dims, voxel, Stored::Little)?
                    .with_geometry(spacing, None, metadata),
            ),
        })
    }
}

/// Runs `scan` with a buffer that never spills: the bytes it gathers, in
/// memory.
pub(crate) fn gather_in_memory<H>(
    scan: impl FnOnce(&mut SpillBuffer) -> Result<H>,
) -> Result<(H, Vec<u8>)> {
    let never = Spill::never();
    let mut out = SpillBuffer::new(&never, Path::new(""));
    let h = scan(&mut out)?;
    match out.finish()? {
        Gathered::Memory(data) => Ok((h, data)),
        Gathered::File(_) => unreachable!("Spill::never keeps every byte in memory"),
    }
}

/// A failed write of a spill file (typically a full disk), said as such.
pub(crate) fn spill_write_error(e: std::io::Error) -> crate::FormatError {
    crate::FormatError::Io(std::io::Error::new(
        e.kind(),
        format!("cannot write the temporary copy of the voxels: {e}"),
    ))
}

/// The largest span of a slice read at once (bytes), and how many times
/// the box's own bytes it may be.
const SPAN_BYTES: usize = 4 << 20;
const SPAN_WASTE: usize = 8;

/// Where the z slices of a [`FileSource`] start.
#[derive(Debug)]
enum SliceStarts {
    /// One after the other from this offset.
    From(u64),
    /// Slice `z` at offset `z` of the list.
    At(Vec<u64>),
}

/// A volume read from one file by positioned reads, a box at a time.
#[derive(Debug)]
pub struct FileSource {
    path: PathBuf,
    file: File,
    slices: SliceStarts,
    dims: Dims,
    voxel: VoxelType,
    stored: Stored,
    spacing: Option<[f64; 3]>,
    origin: Option<[f64; 3]>,
    metadata: Metadata,
    bytes_read: AtomicU64,
}

impl FileSource {
    fn new(
        path: &Path,
        file: File,
        slices: SliceStarts,
        dims: Dims,
        voxel: VoxelType,
        stored: Stored,
    ) -> FileSource {
        FileSource {
            path: path.to_path_buf(),
            file,
            slices,
            dims,
            voxel,
            stored,
            spacing: None,
            origin: None,
            metadata: Metadata::default(),
            bytes_read: AtomicU64::new(0),
        }
    }

    /// Opens `path` whose voxels (`dims` of `voxel`, stored as `stored`)
    /// start at `data_offset`, after checking that the file holds them all.
    pub(crate) fn open(
        path: &Path,
        data_offset: u64,
        dims: Dims,
        voxel: VoxelType,
        stored: Stored,
    ) -> Result<FileSource> {
        let file = File::open(path)?;
        let len = file.metadata()?.len();
        let need = stored
            .bytes_of(dims, voxel)?
            .checked_add(data_offset)
            .ok_or_else(|| invalid(format!("dimensions {dims} of {voxel} overflow")))?;
        if need > len {
            return Err(invalid(format!(
                "the file is {len} bytes; {dims} voxels of {voxel} from offset {data_offset} need {need}"
            )));
        }
        let slices = SliceStarts::From(data_offset);
        Ok(FileSource::new(path, file, slices, dims, voxel, stored))
    }

    /// Opens `path` whose z slice `z` (`dims.x × dims.y` voxels of `voxel`,
    /// stored as `stored`) starts at `slice_offsets[z]`, after checking
    /// that the file holds every slice.
    pub(crate) fn open_slices(
        path: &Path,
        slice_offsets: Vec<u64>,
        dims: Dims,
        voxel: VoxelType,
        stored: Stored,
    ) -> Result<FileSource> {
        if slice_offsets.len() != dims.z {
            return Err(invalid(format!(
                "{} slice offsets for {} slices",
                slice_offsets.len(),
                dims.z
            )));
        }
        let file = File::open(path)?;
        let len = file.metadata()?.len();
        let slice = stored.bytes_of(Dims::new(dims.x, dims.y, 1), voxel)?;
        if let Some((z, &o)) = slice_offsets
            .iter()
            .enumerate()
            .find(|(_, &o)| o.checked_add(slice).is_none_or(|end| end > len))
        {
            return Err(invalid(format!(
                "the file is {len} bytes; slice {z} of {slice} bytes at offset {o} does not fit"
            )));
        }
        let slices = SliceStarts::At(slice_offsets);
        Ok(FileSource::new(path, file, slices, dims, voxel, stored))
    }

    /// A source over a spill file (see [`Spill`]) holding `dims` voxels of
    /// `voxel` stored as `stored` from its start; errors name `path`, the
    /// volume's own file.
    pub(crate) fn spilled(
        path: &Path,
        file: File,
        dims: Dims,
        voxel: VoxelType,
        stored: Stored,
    ) -> Result<FileSource> {
        // The readers wrote exactly the voxels their header describes; a
        // mismatch would be a reader's bug, refused rather than read past.
        let len = file.metadata()?.len();
        let need = stored.bytes_of(dims, voxel)?;
        if need != len {
            return Err(invalid(format!(
                "the decoded voxels are {len} bytes, {dims} voxels of {voxel} need {need}"
            )));
        }
        let slices = SliceStarts::From(0);
        Ok(FileSource::new(path, file, slices, dims, voxel, stored))
    }

    /// Sets the spacing, origin and metadata the file's header gives.
    pub(crate) fn with_geometry(
        mut self,
        spacing: Option<[f64; 3]>,
        origin: Option<[f64; 3]>,
        metadata: Metadata,
    ) -> FileSource {
        self.spacing = spacing;
        self.origin = origin;
        self.metadata = metadata;
        self
    }

    /// The file the voxels are read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Stored bytes to canonical bytes.
    fn convert(&self, src: &[u8], dst: &mut [u8]) {
        match self.stored {
            Stored::Little => dst.copy_from_slice(src),
            Stored::Big => {
                dst.copy_from_slice(src);
                swap_components(dst, self.voxel.component_bytes());
            }
            Stored::Rgb24 => {
                for (o, i) in dst.chunks_exact_mut(4).zip(src.chunks_exact(3)) {
                    o.copy_from_slice(&[i[0], i[1], i[2], 255]);
                }
            }
        }
    }

    /// Bytes read from the file so far (all boxes together).
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read.load(Ordering::Relaxed)
    }

    /// The voxels of `roi` (inside the volume, not empty) in the canonical
    /// layout, with the origin and metadata [`Volume::crop`] would give.
    ///
    /// # Errors
    /// I/O errors, or a box that is empty or outside the volume.
    pub fn read_region(&self, roi: &Box3) -> Result<Volume> {
        roi.check_within(self.dims)
            .map_err(|e| invalid(format!("{}: {e}", self.path.display())))?;
        let full = self.dims.to_array();
        let out_dims = roi.dims();
        let [w, h, d] = out_dims.to_array();
        let stored_bpv = self.stored.bytes_per_voxel(self.voxel);
        let bpv = self.voxel.bytes_per_voxel();
        let mut out = vec![0u8; out_dims.voxel_count().unwrap_or(0) * bpv];
        // The rows of the box in one slice lie in one span of the file:
        // read it at once where it is not much more than the rows (fewer
        // reads: a narrow box would take one per row), else row by row.
        let row_stride = full[0] * stored_bpv;
        let row_len = w * stored_bpv;
        let span = (h - 1) * row_stride + row_len;
        let one_span = span <= SPAN_BYTES && span <= SPAN_WASTE * h * row_len;
        let mut buf = vec![0u8; if one_span { span } else { row_len }];
        let out_row = w * bpv;
        let mut dst = 0usize;
        for z in roi.min[2]..roi.max[2] {
            let (slice_start, first_row) = match &self.slices {
                SliceStarts::At(offsets) => (offsets[z], 0),
                SliceStarts::From(offset) => (*offset, z * full[1]),
            };
            let row_offset = |y: usize| {
                slice_start + (((first_row + y) * full[0] + roi.min[0]) * stored_bpv) as u64
            };
            if one_span {
                read_exact_at(&self.file, &mut buf, row_offset(roi.min[1]))?;
                self.bytes_read.fetch_add(span as u64, Ordering::Relaxed);
                for r in 0..h {
                    let src = &buf[r * row_stride..r * row_stride + row_len];
                    self.convert(src, &mut out[dst..dst + out_row]);
                    dst += out_row;
                }
            } else {
                for y in roi.min[1]..roi.max[1] {
                    read_exact_at(&self.file, &mut buf, row_offset(y))?;
                    self.bytes_read.fetch_add(row_len as u64, Ordering::Relaxed);
                    self.convert(&buf, &mut out[dst..dst + out_row]);
                    dst += out_row;
                }
            }
        }
        debug_assert_eq!(dst, out.len());
        debug_assert_eq!(d * h * w * bpv, out.len());
        let (origin, metadata) =
            sub_box_geometry(self.origin, self.spacing, &self.metadata, roi.min);
        Ok(Volume::new(out_dims, self.voxel, out)?
            .with_spacing(self.spacing)
            .with_origin(origin)
            .with_metadata(metadata))
    }
}

impl VoxelSource for FileSource {
    fn dims(&self) -> Dims {
        self.dims
    }
    fn voxel(&self) -> VoxelType {
        self.voxel
    }
    fn spacing(&self) -> Option<[f64; 3]> {
        self.spacing
    }
    fn origin(&self) -> Option<[f64; 3]> {
        self.origin
    }
    fn orientation(&self) -> Option<Orientation> {
        self.metadata.orientation
    }
    fn read_box(&self, roi: &Box3) -> std::result::Result<Volume, SourceError> {
        Ok(self.read_region(roi)?)
    }
}
