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
    fn bytes_per_voxel(self, voxel: VoxelType) -> usize {
        match self {
            Stored::Rgb24 => 3,
            _ => voxel.bytes_per_voxel(),
        }
    }
}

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
        // Whole rows of a slice are contiguous in the file: one read per
        // slice then, else one per row.
        let rows_per_read = if w == full[0] { h.max(1) } else { 1 };
        let run = w * rows_per_read * stored_bpv;
        let mut buf = vec![0u8; run];
        let mut dst = 0usize;
        for z in roi.min[2]..roi.max[2] {
            for y in (roi.min[1]..roi.max[1]).step_by(rows_per_read) {
                let (slice_start, row) = match &self.slices {
                    SliceStarts::At(offsets) => (offsets[z], y),
                    SliceStarts::From(offset) => (*offset, z * full[1] + y),
                };
                let offset = slice_start + ((row * full[0] + roi.min[0]) * stored_bpv) as u64;
                read_exact_at(&self.file, &mut buf, offset)?;
                self.bytes_read.fetch_add(run as u64, Ordering::Relaxed);
                let out_run = &mut out[dst..dst + w * rows_per_read * bpv];
                match self.stored {
                    Stored::Little => out_run.copy_from_slice(&buf),
                    Stored::Big => {
                        out_run.copy_from_slice(&buf);
                        swap_components(out_run, self.voxel.component_bytes());
                    }
                    Stored::Rgb24 => {
                        for (o, i) in out_run.chunks_exact_mut(4).zip(buf.chunks_exact(3)) {
                            o.copy_from_slice(&[i[0], i[1], i[2], 255]);
                        }
                    }
                }
                dst += out_run.len();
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
