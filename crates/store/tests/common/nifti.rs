//! A minimal NIfTI-1 (.nii / .nii.gz) reader for tests and examples: just
//! enough of the header for the integer volumes in `shared/data`.

#![allow(dead_code)]

use std::io::Read;
use std::path::{Path, PathBuf};
use volstream_volume::{Dims, Volume, VoxelType};

/// The shared data folder: `$VOLSTREAM_SHARED_DATA`, else
/// `<workspace>/../shared/data`; `None` (with a printed note) if missing.
pub fn shared_data() -> Option<PathBuf> {
    let dir = std::env::var_os("VOLSTREAM_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "note: {} is missing; skipping the tests on real volumes",
            dir.display()
        );
        None
    }
}

/// The `.nii.gz` files of the shared data folder, sorted.
pub fn shared_volumes() -> Vec<PathBuf> {
    let Some(dir) = shared_data() else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|it| it.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    v.retain(|p| p.to_string_lossy().ends_with(".nii.gz") || p.to_string_lossy().ends_with(".nii"));
    v.sort();
    v
}

/// Reads a 3-D integer NIfTI-1 volume (u8, i16, u16), little- or big-endian.
pub fn read_nifti(path: &Path) -> Result<Volume, String> {
    let raw = std::fs::read(path).map_err(|e| e.to_string())?;
    let bytes = if raw.starts_with(&[0x1f, 0x8b]) {
        let mut out = Vec::new();
        flate2::read::MultiGzDecoder::new(&raw[..])
            .read_to_end(&mut out)
            .map_err(|e| e.to_string())?;
        out
    } else {
        raw
    };
    if bytes.len() < 352 {
        return Err("too short for a NIfTI-1 header".into());
    }
    let le = i32::from_le_bytes(bytes[0..4].try_into().unwrap()) == 348;
    let i16_at = |o: usize| {
        let b = [bytes[o], bytes[o + 1]];
        if le {
            i16::from_le_bytes(b)
        } else {
            i16::from_be_bytes(b)
        }
    };
    let f32_at = |o: usize| {
        let b: [u8; 4] = bytes[o..o + 4].try_into().unwrap();
        if le {
            f32::from_le_bytes(b)
        } else {
            f32::from_be_bytes(b)
        }
    };
    let ndim = i16_at(40);
    let d: Vec<usize> = (1..=3)
        .map(|i| i16_at(40 + 2 * i).max(1) as usize)
        .collect();
    if ndim > 3 && (4..=ndim as usize).any(|i| i16_at(40 + 2 * i) > 1) {
        return Err("not a 3-D volume".into());
    }
    let voxel = match i16_at(70) {
        2 => VoxelType::U8,
        4 => VoxelType::I16,
        512 => VoxelType::U16,
        t => return Err(format!("datatype {t} not handled by the test reader")),
    };
    let offset = f32_at(108) as usize;
    let dims = Dims::new(d[0], d[1], d[2]);
    let n = dims.byte_len(voxel).unwrap();
    let mut data = bytes
        .get(offset..offset + n)
        .ok_or("data cut short")?
        .to_vec();
    if !le && voxel.component_bytes() == 2 {
        data.chunks_exact_mut(2).for_each(|c| c.swap(0, 1));
    }
    let spacing = [f32_at(80) as f64, f32_at(84) as f64, f32_at(88) as f64];
    Ok(Volume::new(dims, voxel, data)
        .map_err(|e| e.to_string())?
        .with_spacing(Some(spacing)))
}
