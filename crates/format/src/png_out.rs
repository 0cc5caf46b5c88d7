//! Cross-sections as PNG: 8-bit grey for u8 and i8 (negatives clamp to 0),
//! 16-bit grey for 16-bit types (i16 negatives clamp to 0) and for f32, f64,
//! u32 and i32 (rescaled from a value range), RGBA for colour (rgbab64 from
//! the top 8 bits of R, G, B and alpha).

use crate::error::{FormatError, Result};
use std::io::Write;
use std::path::Path;
use volstream_volume::{Image2D, VoxelType};

/// Encodes a cross-section as PNG bytes. `range` maps f32 values to 16 bits
/// (usually the volume's value range).
///
/// # Errors
/// PNG encoder failures.
pub fn encode(img: &Image2D, range: (f64, f64), w: &mut dyn Write) -> Result<()> {
    let (color, depth, bytes) = pixels(img, range);
    let mut enc = png::Encoder::new(w, img.width as u32, img.height as u32);
    enc.set_color(color);
    enc.set_depth(depth);
    enc.set_compression(png::Compression::Fast);
    let mut writer = enc.write_header().map_err(png_error)?;
    writer.write_image_data(&bytes).map_err(png_error)?;
    writer.finish().map_err(png_error)?;
    Ok(())
}

fn png_error(e: png::EncodingError) -> FormatError {
    match e {
        png::EncodingError::IoError(e) => FormatError::Io(e),
        other => FormatError::Invalid(format!("PNG encoding failed: {other}")),
    }
}

/// Converts pixels into PNG sample bytes (big-endian for 16 bits).
fn pixels(img: &Image2D, range: (f64, f64)) -> (png::ColorType, png::BitDepth, Vec<u8>) {
    let d = &img.data;
    match img.voxel {
        VoxelType::U8 => (png::ColorType::Grayscale, png::BitDepth::Eight, d.clone()),
        VoxelType::U16 => (
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            d.chunks_exact(2).flat_map(|c| [c[1], c[0]]).collect(),
        ),
        VoxelType::I16 => (
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            d.chunks_exact(2)
                .flat_map(|c| (i16::from_le_bytes([c[0], c[1]]).max(0) as u16).to_be_bytes())
                .collect(),
        ),
        VoxelType::I8 => (
            png::ColorType::Grayscale,
            png::BitDepth::Eight,
            d.iter().map(|&b| (b as i8).max(0) as u8).collect(),
        ),
        VoxelType::F32 | VoxelType::F64 | VoxelType::U32 | VoxelType::I32 => {
            let (lo, hi) = range;
            let scale = if hi > lo { 65535.0 / (hi - lo) } else { 0.0 };
            let mut out = Vec::with_capacity(d.len() / img.voxel.component_bytes() * 2);
            // NaNs are skipped by for_each_component: map them to 0 first.
            let cb = img.voxel.component_bytes();
            for c in d.chunks_exact(cb) {
                let mut v = f64::NAN;
                img.voxel.for_each_component(c, |x| v = x);
                let t = ((v - lo) * scale).round();
                let g = if t.is_nan() {
                    0.0
                } else {
                    t.clamp(0.0, 65535.0)
                } as u16;
                out.extend_from_slice(&g.to_be_bytes());
            }
            (png::ColorType::Grayscale, png::BitDepth::Sixteen, out)
        }
        VoxelType::Rgba8 => (png::ColorType::Rgba, png::BitDepth::Eight, d.clone()),
        _ => (
            png::ColorType::Rgba,
            png::BitDepth::Eight,
            d.chunks_exact(10)
                .flat_map(|c| {
                    let comp = |i: usize| u16::from_le_bytes([c[2 * i], c[2 * i + 1]]);
                    [
                        (comp(0) >> 2) as u8,
                        (comp(1) >> 4) as u8,
                        (comp(2) >> 2) as u8,
                        (comp(3) >> 8) as u8,
                    ]
                })
                .collect(),
        ),
    }
}

/// Writes a cross-section as a PNG file atomically.
///
/// # Errors
/// I/O or encoder failures.
pub fn write(img: &Image2D, range: (f64, f64), path: &Path) -> Result<()> {
    crate::vol::write_atomic_with(path, |w| encode(img, range, w))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(bytes: &[u8]) -> (png::OutputInfo, Vec<u8>) {
        let mut r = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .unwrap();
        let mut buf = vec![0; r.output_buffer_size()];
        let info = r.next_frame(&mut buf).unwrap();
        buf.truncate(info.buffer_size());
        (info, buf)
    }

    #[test]
    fn sixteen_bit_and_volc_pixels() {
        let img = Image2D {
            width: 2,
            height: 1,
            voxel: VoxelType::U16,
            data: vec![0x34, 0x12, 0xff, 0xff],
        };
        let mut out = Vec::new();
        encode(&img, (0.0, 0.0), &mut out).unwrap();
        let (info, px) = decode(&out);
        assert_eq!(info.bit_depth, png::BitDepth::Sixteen);
        assert_eq!(px, vec![0x12, 0x34, 0xff, 0xff]);

        let comps: [u16; 5] = [1023, 2048, 512, 0xFFFF, 0x1234];
        let data = comps.iter().flat_map(|c| c.to_le_bytes()).collect();
        let img = Image2D {
            width: 1,
            height: 1,
            voxel: VoxelType::Rgbab64,
            data,
        };
        let mut out = Vec::new();
        encode(&img, (0.0, 0.0), &mut out).unwrap();
        let (info, px) = decode(&out);
        assert_eq!(info.color_type, png::ColorType::Rgba);
        assert_eq!(px, vec![255, 128, 128, 255]);
    }
}
