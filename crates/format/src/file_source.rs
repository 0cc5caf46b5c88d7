//! Box-by-box reading of files whose voxels lie uncompressed, x fastest,
//! slice after slice at one offset (raw files, uncompressed NIfTI `.nii`,
//! raw-encoded NRRD) or each slice at an offset of its own (the pages of an
//! uncompressed TIFF stack). The encoder and the server read such a file a
//! block at a time with positioned reads instead of loading it whole, so a
//! volume larger than memory still encodes (as VOL V2 files do through
//! [`crate::V2Reader`]).

use crate::error::{invalid, Result};
use crate::util::{read_exact_at, swap_components};
use std::fs::File;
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

    fn bytes_per_voxel(self, voxel: VoxelType) -> usize {
        match self {
            Stored::Rgb24 => 3,
            _ => voxel.bytes_per_voxel(),
        }
    }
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
        let need = dims
            .voxel_count()
            .and_then(|n| (n as u64).checked_mul(stored.bytes_per_voxel(voxel) as u64))
            .and_then(|n| n.checked_add(data_offset))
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
        let slice = Dims::new(dims.x, dims.y, 1)
            .voxel_count()
            .and_then(|n| (n as u64).checked_mul(stored.bytes_per_voxel(voxel) as u64))
            .ok_or_else(|| invalid(format!("dimensions {dims} of {voxel} overflow")))?;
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
