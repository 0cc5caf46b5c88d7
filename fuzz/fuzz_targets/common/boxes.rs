//! What the fuzz targets of the box-by-box readers check: a file that
//! reads whole reads the same box by box.

use volstream_volume::{Box3, Volume, VoxelSource};

/// The whole volume and an inner box read through `source` equal `vol`
/// and its crop (voxels, geometry and metadata).
pub fn same_as_whole(source: &dyn VoxelSource, vol: &Volume) {
    let d = vol.dims();
    assert_eq!(source.dims(), d);
    assert_eq!(source.voxel(), vol.voxel());
    assert_eq!(source.read_box(&d.full_box()).unwrap(), *vol);
    let inner = Box3::new([d.x / 3, d.y / 2, d.z / 2], [d.x, d.y, d.z]);
    assert_eq!(source.read_box(&inner).unwrap(), vol.crop(&inner).unwrap());
}
