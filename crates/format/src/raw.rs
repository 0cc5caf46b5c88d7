//! Headerless raw voxel files, read with explicit dimensions, voxel type,
//! byte order and offset; written in the canonical layout (x fastest,
//! little-endian components).

use crate::error::{invalid, Result};
use std::fs::File;
use std::io::Read;
use std::path::Path;
use volstream_volume::{Dims, Volume, VoxelType};

/// Byte order of multi-byte components.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Endian {
    /// Least significant byte first.
    #[default]
    Little,
    /// Most significant byte first.
    Big,
}

impl std::str::FromStr for Endian {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "little" | "le" => Ok(Endian::Little),
            "big" | "be" => Ok(Endian::Big),
            _ => Err(format!("unknown byte order {s:?}: expected little or big")),
        }
    }
}

/// How to read a raw file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawSpec {
    /// Dimensions, x fastest in the file.
    pub dims: Dims,
    /// Voxel type (components interleaved).
    pub voxel: VoxelType,
    /// Byte order of components.
    pub endian: Endian,
    /// Bytes to skip before the voxels.
    pub offset: u64,
}

/// The length a raw file must have: `offset` plus the voxels.
fn expected_len(spec: &RawSpec) -> Result<u64> {
    if !spec.dims.is_valid() {
        return Err(invalid(format!(
            "dimensions {} must each be at least 1",
            spec.dims
        )));
    }
    spec.dims
        .byte_len(spec.voxel)
        .and_then(|n| (n as u64).checked_add(spec.offset))
        .ok_or_else(|| {
            invalid(format!(
                "dimensions {} of {} overflow",
                spec.dims, spec.voxel
            ))
        })
}

fn check_len(spec: &RawSpec, len: u64) -> Result<u64> {
    let need = expected_len(spec)?;
    if need != len {
        return Err(invalid(format!(
            "raw file is {len} bytes; {} {} voxels from offset {} need {need}",
            spec.dims, spec.voxel, spec.offset
        )));
    }
    Ok(need)
}

/// Reads a raw file; its length must be exactly `offset` plus the voxels.
///
/// # Errors
/// [`crate::FormatError::Invalid`] when the length does not match.
pub fn read(path: &Path, spec: &RawSpec) -> Result<Volume> {
    let mut file = File::open(path)?;
    let need = check_len(spec, file.metadata()?.len())?;
    std::io::copy(&mut (&mut file).take(spec.offset), &mut std::io::sink())?;
    let mut data = Vec::with_capacity((need - spec.offset) as usize);
    file.read_to_end(&mut data)?;
    let cb = spec.voxel.component_bytes();
    if spec.endian == Endian::Big && cb > 1 {
        for c in data.chunks_exact_mut(cb) {
            c.reverse();
        }
    }
    Ok(Volume::new(spec.dims, spec.voxel, data)?)
}

/// A raw file opened for box-by-box reading (see [`crate::FileSource`]),
/// after the same length check as [`read`].
///
/// # Errors
/// [`crate::FormatError::Invalid`] when the length does not match.
pub fn file_source(path: &Path, spec: &RawSpec) -> Result<crate::FileSource> {
    check_len(spec, std::fs::metadata(path)?.len())?;
    let stored = crate::file_source::Stored::of(spec.voxel, spec.endian == Endian::Big, false);
    crate::FileSource::open(path, spec.offset, spec.dims, spec.voxel, stored)
}

/// Writes the canonical bytes (x fastest, little-endian) atomically.
///
/// # Errors
/// I/O errors.
pub fn write(vol: &Volume, path: &Path) -> Result<()> {
    crate::vol::write_atomic(path, vol.data())
}
