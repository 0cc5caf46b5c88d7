//! Reading a volume box by box, so that large volumes need not be in memory.

use crate::{Box3, Dims, Orientation, Volume, VoxelType};

/// The error type of a [`VoxelSource`]: readers wrap their own errors.
pub type SourceError = Box<dyn std::error::Error + Send + Sync>;

/// Anything that can hand out sub-volumes on demand: an in-memory
/// [`Volume`], a chunked VOL V2 file read with positioned reads, a raw file,
/// or a generator. The codec encodes block by block from a source, so its
/// memory stays bounded whatever the volume size.
pub trait VoxelSource: Sync {
    /// Dimensions of the whole volume.
    fn dims(&self) -> Dims;
    /// Voxel type.
    fn voxel(&self) -> VoxelType;
    /// Spacing, where known.
    fn spacing(&self) -> Option<[f64; 3]> {
        None
    }
    /// Position of voxel (0, 0, 0), where known.
    fn origin(&self) -> Option<[f64; 3]> {
        None
    }
    /// Directions of the voxel axes in patient space, where known (so a
    /// viewer can show anterior, superior and the patient's left correctly).
    fn orientation(&self) -> Option<Orientation> {
        None
    }
    /// The voxels inside `roi` (which lies within [`VoxelSource::dims`]),
    /// in the canonical layout.
    ///
    /// # Errors
    /// Whatever the underlying reader reports.
    fn read_box(&self, roi: &Box3) -> Result<Volume, SourceError>;
    /// The whole volume, where the source already holds it in memory in
    /// the canonical layout: a reader can then take boxes in place rather
    /// than through [`VoxelSource::read_box`]'s copy.
    fn in_memory(&self) -> Option<&Volume> {
        None
    }
}

impl VoxelSource for Volume {
    fn dims(&self) -> Dims {
        Volume::dims(self)
    }
    fn voxel(&self) -> VoxelType {
        Volume::voxel(self)
    }
    fn spacing(&self) -> Option<[f64; 3]> {
        Volume::spacing(self)
    }
    fn origin(&self) -> Option<[f64; 3]> {
        Volume::origin(self)
    }
    fn orientation(&self) -> Option<Orientation> {
        self.metadata().orientation
    }
    fn read_box(&self, roi: &Box3) -> Result<Volume, SourceError> {
        Ok(self.crop(roi)?)
    }
    fn in_memory(&self) -> Option<&Volume> {
        Some(self)
    }
}
