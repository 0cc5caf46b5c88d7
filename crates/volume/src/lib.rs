//! The volume model of volstream.
//!
//! Every format reader produces, and every writer and the codec consume, one
//! [`Volume`]: dimensions `(x, y, z)`, a [`VoxelType`], optional spacing and
//! origin, and the voxel bytes in **one canonical layout**:
//!
//! * **x varies fastest**, then y, then z (the convention of NIfTI, NRRD and
//!   VTK): `index(x, y, z) = (z * ny + y) * nx + x`;
//! * each voxel is [`VoxelType::bytes_per_voxel`] bytes, its components
//!   interleaved, each component **little-endian**;
//! * `rgba8` is four `u8` (R, G, B, A); `rgbab64` (VOL's VOLC) is five `u16`
//!   (R 10 bits, G 12 bits, B 10 bits, alpha 16 bits, beta 16 bits), so every
//!   component is kept exactly.
//!
//! VOL files store X slowest and Z fastest; [`Volume::to_x_slowest`] and
//! [`Volume::from_x_slowest`] convert between the two orders.

pub mod meta;
mod roi;
mod source;
pub mod vec3;
mod voxel;

pub use meta::{Affine, Metadata, NiftiXforms, Orientation, Scaling, Space};
pub use roi::{Axis, Box3, RoiError};
pub use source::{SourceError, VoxelSource};
pub use voxel::VoxelType;

use std::fmt;

/// Extent of a volume along x, y and z, in voxels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct Dims {
    /// Extent along x (fastest in memory).
    pub x: usize,
    /// Extent along y.
    pub y: usize,
    /// Extent along z (slowest in memory).
    pub z: usize,
}

impl Dims {
    /// Dimensions from x, y, z.
    pub const fn new(x: usize, y: usize, z: usize) -> Self {
        Self { x, y, z }
    }

    /// The extents as an array `[x, y, z]`.
    pub const fn to_array(self) -> [usize; 3] {
        [self.x, self.y, self.z]
    }

    /// Dimensions from an array `[x, y, z]`.
    pub const fn from_array(a: [usize; 3]) -> Self {
        Self::new(a[0], a[1], a[2])
    }

    /// The extent along one axis.
    pub const fn get(self, axis: Axis) -> usize {
        match axis {
            Axis::X => self.x,
            Axis::Y => self.y,
            Axis::Z => self.z,
        }
    }

    /// Number of voxels, or `None` when the product overflows `usize`.
    pub fn voxel_count(self) -> Option<usize> {
        self.x.checked_mul(self.y)?.checked_mul(self.z)
    }

    /// Number of bytes of a volume of this size, or `None` on overflow.
    pub fn byte_len(self, voxel: VoxelType) -> Option<usize> {
        self.voxel_count()?.checked_mul(voxel.bytes_per_voxel())
    }

    /// True when every extent is at least one.
    pub const fn is_valid(self) -> bool {
        self.x > 0 && self.y > 0 && self.z > 0
    }

    /// The whole volume as a box.
    pub const fn full_box(self) -> Box3 {
        Box3 {
            min: [0, 0, 0],
            max: [self.x, self.y, self.z],
        }
    }

    /// The one-voxel-thick box of plane `index` across `axis` (an
    /// axis-aligned cross-section), or `None` when `index` is not below the
    /// extent along `axis`.
    pub fn plane_box(self, axis: Axis, index: usize) -> Option<Box3> {
        if index >= self.get(axis) {
            return None;
        }
        let mut plane = self.full_box();
        plane.min[axis.index()] = index;
        plane.max[axis.index()] = index + 1;
        Some(plane)
    }
}

impl fmt::Display for Dims {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}x{}", self.x, self.y, self.z)
    }
}

/// Errors of building or cutting a [`Volume`].
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum VolumeError {
    /// A dimension is zero.
    #[error("dimensions {0} are invalid: every extent must be at least 1")]
    ZeroDimension(Dims),
    /// The byte size of the volume does not fit in memory addressing.
    #[error("dimensions {dims} of {voxel} voxels overflow the addressable size")]
    TooLarge {
        /// The dimensions.
        dims: Dims,
        /// The voxel type.
        voxel: VoxelType,
    },
    /// The data buffer does not hold exactly the voxels of the dimensions.
    #[error("voxel data is {got} bytes, expected {expected} for {dims} {voxel} voxels")]
    DataLength {
        /// The dimensions.
        dims: Dims,
        /// The voxel type.
        voxel: VoxelType,
        /// Bytes expected.
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// A box or index does not fit the volume.
    #[error(transparent)]
    Roi(#[from] RoiError),
    /// A slice index beyond the extent.
    #[error("slice index {index} along {axis} is out of range: the extent is {extent}")]
    SliceIndex {
        /// The axis.
        axis: Axis,
        /// The index asked for.
        index: usize,
        /// The extent along that axis.
        extent: usize,
    },
    /// A window whose low end is not below its high end.
    #[error("window {lo},{hi} is empty: LO must be below HI")]
    EmptyWindow {
        /// Low end.
        lo: f64,
        /// High end.
        hi: f64,
    },
}

/// A 3-D volume in the canonical layout (see the crate documentation).
#[derive(Clone, Debug, PartialEq)]
pub struct Volume {
    dims: Dims,
    voxel: VoxelType,
    spacing: Option<[f64; 3]>,
    origin: Option<[f64; 3]>,
    meta: Metadata,
    data: Vec<u8>,
}

/// A 2-D cross-section: `width * height` voxels, row-major (width fastest).
#[derive(Clone, Debug, PartialEq)]
pub struct Image2D {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Voxel type of every pixel.
    pub voxel: VoxelType,
    /// Pixel bytes in the canonical voxel encoding.
    pub data: Vec<u8>,
}

impl Image2D {
    /// [`Volume::window_to_u8`] of the image's pixels.
    ///
    /// # Errors
    /// As [`Volume::window_to_u8`]; [`VolumeError`] where the bytes do not
    /// hold `width * height` pixels.
    pub fn window_to_u8(self, lo: f64, hi: f64) -> Result<Image2D, VolumeError> {
        Volume::new(Dims::new(self.width, self.height, 1), self.voxel, self.data)?
            .window_to_u8(lo, hi)?
            .slice(Axis::Z, 0)
    }
}

/// The origin and metadata of the box that starts at voxel `min` of a
/// volume with these: the origin moved `min` voxels along the axis
/// directions, NIfTI's transforms shifted by `min` (what [`Volume::crop`]
/// gives, for readers that read a box without the whole volume).
pub fn sub_box_geometry(
    origin: Option<[f64; 3]>,
    spacing: Option<[f64; 3]>,
    meta: &Metadata,
    min: [usize; 3],
) -> (Option<[f64; 3]>, Metadata) {
    let origin = match (origin, spacing) {
        (Some(o), Some(s)) => Some(Orientation::moved(
            meta.orientation.as_ref(),
            o,
            std::array::from_fn(|a| s[a] * min[a] as f64),
        )),
        (o, _) => o,
    };
    let mut meta = *meta;
    if let Some(x) = meta.nifti.as_mut() {
        x.qform = x.qform.map(|m| meta::shift_affine(&m, min));
        x.sform = x.sform.map(|m| meta::shift_affine(&m, min));
    }
    (origin, meta)
}

impl Volume {
    /// A volume from canonical bytes; the length must match exactly.
    ///
    /// # Errors
    /// [`VolumeError::ZeroDimension`], [`VolumeError::TooLarge`] or
    /// [`VolumeError::DataLength`].
    pub fn new(dims: Dims, voxel: VoxelType, data: Vec<u8>) -> Result<Self, VolumeError> {
        let expected = checked_len(dims, voxel)?;
        if data.len() != expected {
            return Err(VolumeError::DataLength {
                dims,
                voxel,
                expected,
                got: data.len(),
            });
        }
        Ok(Self {
            dims,
            voxel,
            spacing: None,
            origin: None,
            meta: Metadata::default(),
            data,
        })
    }

    /// A volume of zero voxels.
    ///
    /// # Errors
    /// As [`Volume::new`].
    pub fn zeros(dims: Dims, voxel: VoxelType) -> Result<Self, VolumeError> {
        let len = checked_len(dims, voxel)?;
        Self::new(dims, voxel, vec![0; len])
    }

    /// Sets the voxel spacing (in the file's unit, usually mm).
    #[must_use]
    pub fn with_spacing(mut self, spacing: Option<[f64; 3]>) -> Self {
        self.spacing = spacing;
        self
    }

    /// Sets the position of voxel (0, 0, 0).
    #[must_use]
    pub fn with_origin(mut self, origin: Option<[f64; 3]>) -> Self {
        self.origin = origin;
        self
    }

    /// Sets the metadata (orientation, scaling, NIfTI transforms).
    #[must_use]
    pub fn with_metadata(mut self, meta: Metadata) -> Self {
        self.meta = meta;
        self
    }

    /// Orientation, scaling and the other metadata of the source.
    pub fn metadata(&self) -> &Metadata {
        &self.meta
    }

    /// Mutable metadata.
    pub fn metadata_mut(&mut self) -> &mut Metadata {
        &mut self.meta
    }

    /// The voxel-to-world affine in `space`: directions (axis-aligned in
    /// RAS when unknown) times spacing (1 when unknown), plus the origin
    /// (0 when unknown).
    pub fn affine(&self, space: Space) -> Affine {
        let o = self
            .meta
            .orientation
            .unwrap_or(Orientation::identity(Space::Ras));
        let from = o.space;
        let dirs = o.in_space(space).directions;
        let s = self.spacing.unwrap_or([1.0; 3]);
        let origin = from.convert(space, self.origin.unwrap_or([0.0; 3]));
        std::array::from_fn(|r| {
            [
                dirs[0][r] * s[0],
                dirs[1][r] * s[1],
                dirs[2][r] * s[2],
                origin[r],
            ]
        })
    }

    /// The dimensions.
    pub fn dims(&self) -> Dims {
        self.dims
    }
    /// The voxel type.
    pub fn voxel(&self) -> VoxelType {
        self.voxel
    }
    /// Voxel spacing, where the source knew it.
    pub fn spacing(&self) -> Option<[f64; 3]> {
        self.spacing
    }
    /// Origin, where the source knew it.
    pub fn origin(&self) -> Option<[f64; 3]> {
        self.origin
    }
    /// The voxel bytes in the canonical layout.
    pub fn data(&self) -> &[u8] {
        &self.data
    }
    /// Mutable voxel bytes in the canonical layout.
    pub fn data_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }
    /// Takes the voxel bytes.
    pub fn into_data(self) -> Vec<u8> {
        self.data
    }

    /// Linear voxel index of `(x, y, z)` (x fastest).
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        (z * self.dims.y + y) * self.dims.x + x
    }

    /// The bytes of one voxel.
    pub fn voxel_bytes(&self, x: usize, y: usize, z: usize) -> &[u8] {
        let bpv = self.voxel.bytes_per_voxel();
        let i = self.index(x, y, z) * bpv;
        &self.data[i..i + bpv]
    }

    /// The sub-volume inside the half-open box, keeping spacing and
    /// metadata; the origin (and NIfTI's transforms) move to the box corner
    /// where known, along the axis directions.
    ///
    /// # Errors
    /// [`VolumeError::Roi`] when the box is empty or leaves the volume.
    pub fn crop(&self, roi: &Box3) -> Result<Volume, VolumeError> {
        roi.check_within(self.dims)?;
        let out_dims = roi.dims();
        let bpv = self.voxel.bytes_per_voxel();
        let row = out_dims.x * bpv;
        let mut out = Vec::with_capacity(out_dims.voxel_count().unwrap_or(0) * bpv);
        for z in roi.min[2]..roi.max[2] {
            for y in roi.min[1]..roi.max[1] {
                let start = self.index(roi.min[0], y, z) * bpv;
                out.extend_from_slice(&self.data[start..start + row]);
            }
        }
        let (origin, meta) = sub_box_geometry(self.origin, self.spacing, &self.meta, roi.min);
        Ok(Volume::new(out_dims, self.voxel, out)?
            .with_spacing(self.spacing)
            .with_origin(origin)
            .with_metadata(meta))
    }

    /// The cross-section perpendicular to `axis` at `index`.
    ///
    /// Orientation: for z the image is x by y (rows along y); for y it is
    /// x by z; for x it is y by z. Row 0 is the lowest index.
    ///
    /// # Errors
    /// [`VolumeError::SliceIndex`] when `index` is beyond the extent.
    pub fn slice(&self, axis: Axis, index: usize) -> Result<Image2D, VolumeError> {
        let extent = self.dims.get(axis);
        if index >= extent {
            return Err(VolumeError::SliceIndex {
                axis,
                index,
                extent,
            });
        }
        let bpv = self.voxel.bytes_per_voxel();
        let Dims {
            x: nx,
            y: ny,
            z: nz,
        } = self.dims;
        let (width, height) = match axis {
            Axis::X => (ny, nz),
            Axis::Y => (nx, nz),
            Axis::Z => (nx, ny),
        };
        let mut data = Vec::with_capacity(width * height * bpv);
        match axis {
            Axis::Z => {
                let start = self.index(0, 0, index) * bpv;
                data.extend_from_slice(&self.data[start..start + nx * ny * bpv]);
            }
            Axis::Y => {
                for z in 0..nz {
                    let start = self.index(0, index, z) * bpv;
                    data.extend_from_slice(&self.data[start..start + nx * bpv]);
                }
            }
            Axis::X => {
                for z in 0..nz {
                    for y in 0..ny {
                        data.extend_from_slice(self.voxel_bytes(index, y, z));
                    }
                }
            }
        }
        Ok(Image2D {
            width,
            height,
            voxel: self.voxel,
            data,
        })
    }

    /// The voxel bytes in VOL's order: X slowest, Z fastest
    /// (`index = (x * ny + y) * nz + z`), components as in memory.
    pub fn to_x_slowest(&self) -> Vec<u8> {
        let bpv = self.voxel.bytes_per_voxel();
        let Dims {
            x: nx,
            y: ny,
            z: nz,
        } = self.dims;
        let mut out = vec![0u8; self.data.len()];
        for z in 0..nz {
            for y in 0..ny {
                let src_row = (z * ny + y) * nx;
                for x in 0..nx {
                    let d = ((x * ny + y) * nz + z) * bpv;
                    let s = (src_row + x) * bpv;
                    out[d..d + bpv].copy_from_slice(&self.data[s..s + bpv]);
                }
            }
        }
        out
    }

    /// A volume from bytes in VOL's order (X slowest, Z fastest).
    ///
    /// # Errors
    /// As [`Volume::new`].
    pub fn from_x_slowest(dims: Dims, voxel: VoxelType, data: &[u8]) -> Result<Self, VolumeError> {
        let expected = checked_len(dims, voxel)?;
        if data.len() != expected {
            return Err(VolumeError::DataLength {
                dims,
                voxel,
                expected,
                got: data.len(),
            });
        }
        let bpv = voxel.bytes_per_voxel();
        let Dims {
            x: nx,
            y: ny,
            z: nz,
        } = dims;
        let mut out = vec![0u8; expected];
        for x in 0..nx {
            for y in 0..ny {
                let src_row = (x * ny + y) * nz;
                for z in 0..nz {
                    let s = (src_row + z) * bpv;
                    let d = ((z * ny + y) * nx + x) * bpv;
                    out[d..d + bpv].copy_from_slice(&data[s..s + bpv]);
                }
            }
        }
        Self::new(dims, voxel, out)
    }

    /// Smallest and largest component value over all voxels (all components
    /// of colour types together). NaNs are skipped.
    pub fn value_range(&self) -> (f64, f64) {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        self.voxel.for_each_component(&self.data, |v| {
            if v < lo {
                lo = v;
            }
            if v > hi {
                hi = v;
            }
        });
        if lo > hi {
            (0.0, 0.0)
        } else {
            (lo, hi)
        }
    }

    /// True when every value fits the target type exactly (used to refuse
    /// conversions that would lose information).
    pub fn fits_exactly(&self, target: VoxelType) -> bool {
        if target == self.voxel {
            return true;
        }
        if target.components() != self.voxel.components() {
            return false;
        }
        let (lo, hi) = target.component_range();
        let mut ok = true;
        self.voxel.for_each_component(&self.data, |v| {
            if !(v >= lo && v <= hi && v.fract() == 0.0) {
                ok = false;
            }
        });
        ok
    }

    /// Converts to another scalar or same-shaped type, value for value.
    /// Callers check [`Volume::fits_exactly`] first; values are clamped and
    /// rounded otherwise.
    pub fn convert_exact(&self, target: VoxelType) -> Option<Volume> {
        if target == self.voxel {
            return Some(self.clone());
        }
        if target.components() != self.voxel.components() {
            return None;
        }
        let n = self.dims.voxel_count()? * target.components();
        let mut out = Vec::with_capacity(n * target.component_bytes());
        self.voxel
            .for_each_component(&self.data, |v| target.push_component(&mut out, v));
        Some(
            Volume::new(self.dims, target, out)
                .ok()?
                .with_spacing(self.spacing)
                .with_origin(self.origin)
                .with_metadata(self.meta),
        )
    }

    /// Linear rescale of a scalar volume from `[lo, hi]` to `0..=255` (u8),
    /// clamping outside the window.
    ///
    /// # Errors
    /// [`VolumeError::EmptyWindow`] when `lo >= hi`.
    pub fn window_to_u8(&self, lo: f64, hi: f64) -> Result<Volume, VolumeError> {
        if lo >= hi || !lo.is_finite() || !hi.is_finite() {
            return Err(VolumeError::EmptyWindow { lo, hi });
        }
        let scale = 255.0 / (hi - lo);
        let mut out = Vec::with_capacity(self.data.len() / self.voxel.component_bytes());
        self.voxel.for_each_component(&self.data, |v| {
            let t = ((v - lo) * scale).round();
            out.push(if t.is_nan() {
                0
            } else {
                t.clamp(0.0, 255.0) as u8
            });
        });
        let target = match self.voxel.components() {
            1 => VoxelType::U8,
            _ => VoxelType::Rgba8,
        };
        if target == VoxelType::Rgba8 && self.voxel != VoxelType::Rgba8 {
            // rgbab64 has five components; keep R, G, B and alpha.
            let mut rgba = Vec::with_capacity(out.len() / 5 * 4);
            for px in out.chunks_exact(5) {
                rgba.extend_from_slice(&px[..4]);
            }
            out = rgba;
        }
        // The window replaces the values: a stored-value scaling no longer
        // applies to them.
        let meta = Metadata {
            scaling: None,
            opaque_rgb: self.meta.opaque_rgb && target == VoxelType::Rgba8,
            ..self.meta
        };
        Ok(Volume::new(self.dims, target, out)?
            .with_spacing(self.spacing)
            .with_origin(self.origin)
            .with_metadata(meta))
    }
}

fn checked_len(dims: Dims, voxel: VoxelType) -> Result<usize, VolumeError> {
    if !dims.is_valid() {
        return Err(VolumeError::ZeroDimension(dims));
    }
    dims.byte_len(voxel)
        .filter(|&n| n <= isize::MAX as usize)
        .ok_or(VolumeError::TooLarge { dims, voxel })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ramp(dims: Dims, voxel: VoxelType) -> Volume {
        let n = dims.byte_len(voxel).unwrap();
        Volume::new(dims, voxel, (0..n).map(|i| (i * 7 % 251) as u8).collect()).unwrap()
    }

    #[test]
    fn length_is_checked() {
        let err = Volume::new(Dims::new(2, 2, 2), VoxelType::I16, vec![0; 15]).unwrap_err();
        assert!(matches!(
            err,
            VolumeError::DataLength {
                expected: 16,
                got: 15,
                ..
            }
        ));
        assert!(matches!(
            Volume::zeros(Dims::new(0, 2, 2), VoxelType::U8),
            Err(VolumeError::ZeroDimension(_))
        ));
        assert!(matches!(
            Volume::zeros(Dims::new(usize::MAX, 2, 2), VoxelType::U8),
            Err(VolumeError::TooLarge { .. })
        ));
    }

    #[test]
    fn plane_boxes_are_one_voxel_thick_and_end_at_the_extent() {
        let d = Dims::new(4, 3, 2);
        assert_eq!(
            d.plane_box(Axis::Y, 2),
            Some(Box3::new([0, 2, 0], [4, 3, 2]))
        );
        assert_eq!(
            d.plane_box(Axis::Z, 0),
            Some(Box3::new([0, 0, 0], [4, 3, 1]))
        );
        assert_eq!(d.plane_box(Axis::X, 4), None);
        assert_eq!(d.plane_box(Axis::Z, 2), None);
    }

    #[test]
    fn slices_have_documented_orientation() {
        let dims = Dims::new(3, 4, 5);
        let v = ramp(dims, VoxelType::U8);
        let s = v.slice(Axis::X, 2).unwrap();
        assert_eq!((s.width, s.height), (4, 5));
        assert_eq!(s.data[3 * 4 + 1], v.voxel_bytes(2, 1, 3)[0]);
        let s = v.slice(Axis::Y, 1).unwrap();
        assert_eq!((s.width, s.height), (3, 5));
        assert_eq!(s.data[4 * 3 + 2], v.voxel_bytes(2, 1, 4)[0]);
        let s = v.slice(Axis::Z, 4).unwrap();
        assert_eq!((s.width, s.height), (3, 4));
        assert_eq!(s.data[3 * 3 + 1], v.voxel_bytes(1, 3, 4)[0]);
        assert!(matches!(
            v.slice(Axis::Z, 5),
            Err(VolumeError::SliceIndex { extent: 5, .. })
        ));
    }

    #[test]
    fn window_rescales_and_clamps() {
        let mut bytes = Vec::new();
        for v in [-100i16, 0, 50, 100, 300] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let v = Volume::new(Dims::new(5, 1, 1), VoxelType::I16, bytes).unwrap();
        assert!(!v.fits_exactly(VoxelType::U8));
        let w = v.window_to_u8(-100.0, 155.0).unwrap();
        assert_eq!(w.data(), &[0, 100, 150, 200, 255]);
        let w = v.window_to_u8(0.0, 100.0).unwrap();
        assert_eq!(w.data(), &[0, 0, 127, 255, 255]);
        assert!(v.window_to_u8(5.0, 5.0).is_err());
    }

    #[test]
    fn crop_moves_origin_along_directions() {
        let v = ramp(Dims::new(4, 4, 4), VoxelType::U8)
            .with_spacing(Some([2.0, 3.0, 4.0]))
            .with_origin(Some([10.0, 20.0, 30.0]))
            .with_metadata(Metadata {
                orientation: Some(Orientation {
                    space: Space::Lps,
                    directions: [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
                }),
                ..Metadata::default()
            });
        let c = v.crop(&Box3::new([1, 2, 3], [4, 4, 4])).unwrap();
        // x steps along +y (2 mm), y along -x (3 mm), z along +z (4 mm).
        assert_eq!(c.origin(), Some([10.0 - 6.0, 20.0 + 2.0, 30.0 + 12.0]));
        assert_eq!(c.metadata(), v.metadata());
        let a = c.affine(Space::Ras);
        assert_eq!([a[0][3], a[1][3], a[2][3]], [-4.0, -22.0, 42.0]);
        assert_eq!([a[0][0], a[1][0], a[2][0]], [0.0, -2.0, 0.0]);
    }

    proptest! {
        #[test]
        fn x_slowest_round_trips(x in 1usize..9, y in 1usize..9, z in 1usize..9, t in 0usize..10) {
            let voxel = VoxelType::ALL[t];
            let v = ramp(Dims::new(x, y, z), voxel);
            let vol = v.to_x_slowest();
            // (x, y, z) lands at (x * ny + y) * nz + z.
            let bpv = voxel.bytes_per_voxel();
            let (px, py, pz) = (x - 1, y / 2, z - 1);
            let d = ((px * y + py) * z + pz) * bpv;
            prop_assert_eq!(&vol[d..d + bpv], v.voxel_bytes(px, py, pz));
            let back = Volume::from_x_slowest(v.dims(), voxel, &vol).unwrap();
            prop_assert_eq!(back, v);
        }

        #[test]
        fn crop_matches_voxels(x in 1usize..9, y in 1usize..9, z in 1usize..9,
                               a in 0usize..8, b in 0usize..8, c in 0usize..8) {
            let v = ramp(Dims::new(x, y, z), VoxelType::U16);
            let min = [a % x, b % y, c % z];
            let roi = Box3 { min, max: [x, y, z] };
            let cut = v.crop(&roi).unwrap();
            prop_assert_eq!(cut.dims(), roi.dims());
            prop_assert_eq!(cut.voxel_bytes(0, 0, 0), v.voxel_bytes(min[0], min[1], min[2]));
            let last = cut.dims();
            prop_assert_eq!(cut.voxel_bytes(last.x - 1, last.y - 1, last.z - 1), v.voxel_bytes(x - 1, y - 1, z - 1));
        }
    }
}
