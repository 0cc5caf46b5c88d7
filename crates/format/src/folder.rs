//! Folders of numbered 2-D images (PNG, single-page TIFF): one image per z
//! slice, in the natural order of the file names (`img2` before `img10`).
//!
//! When every name carries a number (its last run of digits), the numbers
//! must run without a gap and without a repeat; the error names the files
//! around the problem. Every image must have the first one's size and
//! sample type.
//!
//! PNG: 8- and 16-bit grey (`u8`, `u16`), 8-bit RGB (`rgba8` with alpha
//! 255), RGBA and grey with alpha (`rgba8`); palette and low-bit-depth
//! images are expanded to 8 bits. 16-bit colour is refused. TIFF pages as in
//! [`crate::tiff`]. An image folder has no spacing.

use crate::error::{invalid, FormatError, Result};
use crate::file_source::{gather_in_memory, Decoded, Spill, SpillBuffer};
use crate::util::{last_number, natural_cmp};
use std::path::{Path, PathBuf};
use volstream_volume::{Dims, Metadata, Volume, VoxelType};

/// What an image folder holds.
#[derive(Clone, Debug, PartialEq)]
pub struct FolderHeader {
    /// Dimensions (width, height, images).
    pub dims: Dims,
    /// Voxel type.
    pub voxel: VoxelType,
    /// The image files, in slice order.
    pub files: Vec<PathBuf>,
    /// True for RGB images (no alpha).
    pub rgb: bool,
}

fn is_image(name: &str) -> bool {
    let l = name.to_ascii_lowercase();
    l.ends_with(".png") || l.ends_with(".tif") || l.ends_with(".tiff")
}

/// The image files of a folder in slice order, with the numbering checked.
///
/// # Errors
/// I/O errors, no images, or numbers with a gap or a repeat.
pub fn image_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if !name.starts_with('.') && entry.file_type()?.is_file() && is_image(&name) {
            names.push(name);
        }
    }
    if names.is_empty() {
        return Err(invalid(
            "folder holds no volume: no DICOM files and no .png/.tif/.tiff images",
        ));
    }
    names.sort_by(|a, b| natural_cmp(a, b));
    let stem = |n: &str| {
        Path::new(n)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let numbers: Option<Vec<u64>> = names.iter().map(|n| last_number(&stem(n))).collect();
    if let Some(nums) = numbers {
        for (k, w) in nums.windows(2).enumerate() {
            if w[1] == w[0] {
                return Err(invalid(format!(
                    "image folder: {} and {} have the same number {}",
                    names[k],
                    names[k + 1],
                    w[0]
                )));
            }
            if w[1] > w[0] + 1 {
                let missing = w[1] - w[0] - 1;
                return Err(invalid(format!(
                    "image folder has a gap: {missing} image(s) missing between {} and {} (numbers {} to {})",
                    names[k],
                    names[k + 1],
                    w[0] + 1,
                    w[1] - 1
                )));
            }
        }
    }
    Ok(names.into_iter().map(|n| dir.join(n)).collect())
}

fn png_error(path: &Path, e: png::DecodingError) -> FormatError {
    match e {
        png::DecodingError::IoError(e) if e.kind() != std::io::ErrorKind::UnexpectedEof => {
            FormatError::Io(e)
        }
        other => invalid(format!("{}: malformed PNG: {other}", name_of(path))),
    }
}

fn name_of(path: &Path) -> String {
    path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// Decodes one PNG to canonical bytes.
fn read_png(path: &Path) -> Result<(u32, u32, VoxelType, bool, Vec<u8>)> {
    let file = std::fs::File::open(path)?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND);
    let mut reader = dec.read_info().map_err(|e| png_error(path, e))?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| png_error(path, e))?;
    buf.truncate(info.buffer_size());
    let (w, h) = (info.width, info.height);
    use png::{BitDepth, ColorType};
    let (voxel, rgb, data) = match (info.color_type, info.bit_depth) {
        (ColorType::Grayscale, BitDepth::Sixteen) => (
            VoxelType::U16,
            false,
            buf.chunks_exact(2).flat_map(|c| [c[1], c[0]]).collect(),
        ),
        (ColorType::Grayscale, _) => (VoxelType::U8, false, buf),
        (ColorType::Rgb, BitDepth::Eight) => (
            VoxelType::Rgba8,
            true,
            buf.chunks_exact(3)
                .flat_map(|p| [p[0], p[1], p[2], 255])
                .collect(),
        ),
        (ColorType::Rgba, BitDepth::Eight) => (VoxelType::Rgba8, false, buf),
        (ColorType::GrayscaleAlpha, BitDepth::Eight) => (
            VoxelType::Rgba8,
            false,
            buf.chunks_exact(2)
                .flat_map(|p| [p[0], p[0], p[0], p[1]])
                .collect(),
        ),
        (c, d) => {
            return Err(FormatError::Unsupported(format!(
            "{}: PNG {c:?} at {d:?} bits is not read: supported are 8/16-bit grey and 8-bit colour",
            name_of(path)
        )))
        }
    };
    Ok((w, h, voxel, rgb, data))
}

fn read_image(path: &Path) -> Result<(u32, u32, VoxelType, bool, Vec<u8>)> {
    if path
        .to_string_lossy()
        .to_ascii_lowercase()
        .ends_with(".png")
    {
        read_png(path)
    } else {
        let (h, data) = crate::tiff::read_single(path).map_err(|e| match e {
            FormatError::Invalid(m) => invalid(format!("{}: {m}", name_of(path))),
            other => other,
        })?;
        Ok((h.dims.x as u32, h.dims.y as u32, h.voxel, h.rgb, data))
    }
}

/// Decodes every image of a folder; with `out`, their canonical bytes are
/// appended there.
fn scan(dir: &Path, mut out: Option<&mut SpillBuffer>) -> Result<FolderHeader> {
    let files = image_files(dir)?;
    let mut first: Option<(u32, u32, VoxelType, bool, String)> = None;
    for p in &files {
        let (w, h, voxel, rgb, data) = read_image(p)?;
        match &first {
            Some((w0, h0, v0, _, n0)) if (w, h, voxel) != (*w0, *h0, *v0) => {
                return Err(invalid(format!(
                    "image folder: {} is {w}x{h} {voxel}, {n0} is {w0}x{h0} {v0}: every image must match",
                    name_of(p)
                )))
            }
            Some(_) => {}
            None => first = Some((w, h, voxel, rgb, name_of(p))),
        }
        if let Some(out) = out.as_deref_mut() {
            out.push(&data)?;
        }
    }
    let (w, h, voxel, rgb, _) = first.ok_or_else(|| invalid("image folder is empty"))?;
    Ok(FolderHeader {
        dims: Dims::new(w as usize, h as usize, files.len()),
        voxel,
        files,
        rgb,
    })
}

impl FolderHeader {
    /// The metadata a folder's images carry (whether they are opaque RGB).
    fn metadata(&self) -> Metadata {
        Metadata {
            opaque_rgb: self.rgb,
            ..Metadata::default()
        }
    }
}

/// Checks every image of a folder (decoding without keeping).
///
/// # Errors
/// As [`image_files`], plus images that do not decode or do not match.
pub fn probe(dir: &Path) -> Result<FolderHeader> {
    scan(dir, None)
}

/// Reads a folder of images as a volume.
///
/// # Errors
/// As [`probe`].
pub fn read(dir: &Path) -> Result<(Volume, FolderHeader)> {
    let (h, data) = gather_in_memory(|out| scan(dir, Some(out)))?;
    let vol = Volume::new(h.dims, h.voxel, data)?.with_metadata(h.metadata());
    Ok((vol, h))
}

/// A folder of images decoded image by image: into memory, or, once they
/// pass `spill.above` bytes, into a temporary file read box by box (see
/// [`Spill`]), so that memory stays bounded by an image.
///
/// # Errors
/// As [`read`]; also a temporary file that cannot be written.
pub fn decoded_source(dir: &Path, spill: &Spill) -> Result<Decoded> {
    let mut out = SpillBuffer::new(spill, dir);
    let h = scan(dir, Some(&mut out))?;
    out.finish()?
        .into_decoded(dir, h.dims, h.voxel, None, h.metadata())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(path: &Path, w: u32, h: u32, color: png::ColorType, depth: png::BitDepth, data: &[u8]) {
        let f = std::fs::File::create(path).unwrap();
        let mut e = png::Encoder::new(f, w, h);
        e.set_color(color);
        e.set_depth(depth);
        e.write_header().unwrap().write_image_data(data).unwrap();
    }

    #[test]
    fn numbered_pngs_stack_in_natural_order() {
        let dir = tempfile::tempdir().unwrap();
        for k in [1u8, 2, 10, 3, 4, 5, 6, 7, 8, 9] {
            png(
                &dir.path().join(format!("slice{k}.png")),
                2,
                1,
                png::ColorType::Grayscale,
                png::BitDepth::Sixteen,
                &[0, k, 1, k],
            );
        }
        let (v, h) = read(dir.path()).unwrap();
        assert_eq!(h.dims, Dims::new(2, 1, 10));
        assert_eq!(v.voxel(), VoxelType::U16);
        assert_eq!(v.voxel_bytes(0, 0, 9), &[10, 0]);
        assert_eq!(v.voxel_bytes(1, 0, 1), &[2, 1]);
        std::fs::remove_file(dir.path().join("slice5.png")).unwrap();
        let e = read(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("1 image(s) missing between slice4.png and slice6.png"),
            "{e}"
        );
        png(
            &dir.path().join("slice05.png"),
            2,
            1,
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &[0; 4],
        );
        png(
            &dir.path().join("slice005.png"),
            2,
            1,
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &[0; 4],
        );
        let e = read(dir.path()).unwrap_err().to_string();
        assert!(e.contains("same number 5"), "{e}");
    }

    #[test]
    fn mismatched_images_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        png(
            &dir.path().join("a1.png"),
            1,
            1,
            png::ColorType::Rgb,
            png::BitDepth::Eight,
            &[1, 2, 3],
        );
        png(
            &dir.path().join("a2.png"),
            1,
            1,
            png::ColorType::Rgb,
            png::BitDepth::Eight,
            &[4, 5, 6],
        );
        let (v, _) = read(dir.path()).unwrap();
        assert_eq!(v.data(), &[1, 2, 3, 255, 4, 5, 6, 255]);
        assert!(v.metadata().opaque_rgb);
        png(
            &dir.path().join("a3.png"),
            2,
            1,
            png::ColorType::Rgb,
            png::BitDepth::Eight,
            &[0; 6],
        );
        assert!(read(dir.path())
            .unwrap_err()
            .to_string()
            .contains("every image must match"));
        std::fs::write(dir.path().join("a3.png"), b"\x89PNG broken").unwrap();
        let e = read(dir.path()).unwrap_err().to_string();
        assert!(e.contains("a3.png") && !e.contains('\n'), "{e}");
    }
}
