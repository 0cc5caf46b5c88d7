//! `encode`, `decode`, `verify` and `info STORE`.

use crate::args::RawArgs;
use crate::commands::{prepare_for_output, prepare_slab, raw_spec, Progress};
use crate::failure::{Failure, WithPath};
use serde_json::json;
use std::path::Path;
use volstream_format::SlabWriter;
use volstream_store::{EncodeOptions, Store};
use volstream_volume::Box3;

/// True when `path` is a store folder.
pub fn is_store(path: &Path) -> bool {
    path.is_dir() && path.join("manifest.json").is_file()
}

/// Damage, a bad request or a bad input is exit 2; I/O failures exit 1.
fn store_failure(path: &Path, e: volstream_store::StoreError) -> Failure {
    use volstream_store::StoreError;
    let msg = format!("{}: {e}", path.display());
    match &e {
        StoreError::Io { source, .. } if source.kind() != std::io::ErrorKind::NotFound => {
            Failure::runtime(msg)
        }
        _ => Failure::usage(msg),
    }
}

/// What `volstream encode` was asked for, beyond its input and output.
pub struct EncodeChoices {
    /// Levels (`None`: the default).
    pub levels: Option<u32>,
    /// Brick edge.
    pub brick: u32,
    /// Packet codec policy.
    pub codec: volstream_store::CodecPolicy,
    /// Fit codec 2's weights to the volume.
    pub fit_model: bool,
    /// zstd's level.
    pub zstd_level: i32,
}

/// `volstream encode`.
pub fn encode(
    input: &Path,
    output: &Path,
    choices: EncodeChoices,
    raw: &RawArgs,
) -> Result<(), Failure> {
    let spec = raw_spec(raw)?;
    let source = crate::commands::open_input(input, spec.as_ref())?;
    let options = EncodeOptions {
        levels: choices.levels,
        brick: choices.brick,
        codec: choices.codec,
        fit_model: choices.fit_model,
        zstd_level: choices.zstd_level,
        ..EncodeOptions::default()
    };
    let bar = Progress::bar(format!("encoding {}", input.display()));
    let progress = |done: u64, total: u64| bar.update(done, total);
    let manifest = volstream_store::encode_to_store(source.as_ref(), output, &options, &progress)
        .map_err(|e| store_failure(input, e))?;
    drop(bar);
    eprintln!(
        "{}: {} levels, {} packets, {} -> {} bytes ({:.2}:1)",
        output.display(),
        manifest.levels,
        manifest.packets.len(),
        manifest.original_bytes,
        manifest.compressed_bytes,
        manifest.original_bytes as f64 / manifest.compressed_bytes.max(1) as f64
    );
    Ok(())
}

/// `volstream decode`.
pub fn decode(
    store_path: &Path,
    output: &Path,
    level: u32,
    roi: Option<Box3>,
    window: Option<(f64, f64)>,
) -> Result<(), Failure> {
    let store = Store::open(store_path).map_err(|e| store_failure(store_path, e))?;
    let m = store.manifest();
    if level > m.levels {
        return Err(Failure::usage(format!(
            "{}: level {level} is beyond the coarsest level {}",
            store_path.display(),
            m.levels
        )));
    }
    if let Some(r) = roi {
        r.check_within(m.dims)
            .map_err(|e| Failure::usage(format!("{}: roi: {e}", store_path.display())))?;
    }
    // Formats that can be written slab by slab are: memory then holds the
    // packets of about one slab, whatever the volume's size.
    let out_dims = roi
        .unwrap_or_else(|| m.dims.full_box())
        .at_level(level)
        .dims();
    let out_voxel = crate::commands::output_voxel(m.voxel, window);
    if let Some(mut writer) = SlabWriter::create(output, out_dims, out_voxel).at(output)? {
        let plane = out_dims.x * out_dims.y * out_voxel.bytes_per_voxel();
        let planes = store_slab_planes(plane, m.brick);
        let mut first = true;
        store
            .decode_slabs(level, roi, planes, |slab| -> Result<(), SlabFailure> {
                let slab = prepare_slab(slab, first, store_path, output, window)?;
                first = false;
                Ok(writer.write_slab(&slab).at(output)?)
            })
            .map_err(|e| match e {
                SlabFailure::Store(e) => store_failure(store_path, e),
                SlabFailure::Out(f) => f,
            })?;
        return writer.finish().at(output);
    }
    let vol = store
        .decode(level, roi)
        .map_err(|e| store_failure(store_path, e))?;
    let vol = prepare_for_output(vol, store_path, output, window)?;
    volstream_format::write_path(&vol, output, None).at(output)
}

/// Planes per slab of a conversion or extraction written in slabs: about
/// 16 MiB of output, in whole layers of `layer` planes where that many fit.
pub(crate) fn slab_planes(plane_bytes: usize, layer: usize) -> usize {
    let planes = ((16 << 20) / plane_bytes.max(1)).max(1);
    let layer = layer.max(1);
    if planes >= layer {
        planes / layer * layer
    } else {
        planes
    }
}

/// The most a slab of a store's decode grows to, to be a whole layer of
/// the finest bricks.
const MAX_LAYER_BYTES: usize = 256 << 20;

/// Planes per slab of a store's decode: as [`slab_planes`] in layers of
/// the finest detail bricks (`2·brick` planes at the output's level), and
/// at least one such layer where it is at most [`MAX_LAYER_BYTES`]. Each
/// of those bricks' packets is decoded once per slab that reaches into it,
/// so a thinner slab decodes them again (at 16 planes for bricks of 32,
/// the MR head's default store took 3.4 times as long as whole).
fn store_slab_planes(plane_bytes: usize, brick: u32) -> usize {
    let layer = 2 * brick as usize;
    let planes = slab_planes(plane_bytes, layer);
    if planes < layer && layer.saturating_mul(plane_bytes) <= MAX_LAYER_BYTES {
        layer
    } else {
        planes
    }
}

/// An error of a decode written in slabs: the store's or the output's.
enum SlabFailure {
    Store(volstream_store::StoreError),
    Out(Failure),
}

impl From<volstream_store::StoreError> for SlabFailure {
    fn from(e: volstream_store::StoreError) -> Self {
        SlabFailure::Store(e)
    }
}

impl From<Failure> for SlabFailure {
    fn from(f: Failure) -> Self {
        SlabFailure::Out(f)
    }
}

/// `volstream oblique`.
pub fn oblique(
    store_path: &Path,
    plane: &volstream_store::Plane,
    level: u32,
    interp: &str,
    window: Option<(f64, f64)>,
    output: &Path,
) -> Result<(), Failure> {
    let interpolation: volstream_store::Interpolation = interp
        .parse()
        .map_err(|e| Failure::usage(format!("--interp: {e}")))?;
    plane
        .check()
        .map_err(|e| Failure::usage(format!("--size: {e}")))?;
    let store = Store::open(store_path).map_err(|e| store_failure(store_path, e))?;
    let mut image = store
        .oblique(plane, level, interpolation)
        .map_err(|e| store_failure(store_path, e))?;
    if let Some((lo, hi)) = window {
        image = image
            .window_to_u8(lo, hi)
            .map_err(|e| Failure::usage(format!("{}: {e}", store_path.display())))?;
    }
    let [lo, hi] = store.manifest().value_range;
    volstream_format::png_out::write(&image, (lo, hi), output).at(output)
}

/// `volstream verify`.
pub fn verify(store_path: &Path) -> Result<(), Failure> {
    let store = Store::open(store_path).map_err(|e| store_failure(store_path, e))?;
    let report = store.verify().map_err(|e| store_failure(store_path, e))?;
    if let Some(d) = report.first_damaged() {
        return Err(Failure::usage(format!(
            "{}: packet {} ({}) at offset {} is damaged: {} ({} damaged packets in all)",
            store_path.display(),
            d.index,
            d.key,
            d.offset,
            d.error,
            report.damaged.len()
        )));
    }
    outln!(
        "{}: ok, {} packets, {} bytes checked",
        store_path.display(),
        report.packets,
        report.bytes
    );
    Ok(())
}

/// `volstream info STORE`.
pub fn info(store_path: &Path, as_json: bool) -> Result<(), Failure> {
    let store = Store::open(store_path).map_err(|e| store_failure(store_path, e))?;
    let m = store.manifest();
    if as_json {
        let v = json!({
            "format": "store",
            "variant": null,
            "flavor": null,
            "dims": m.dims.to_array(),
            "voxel": m.voxel.name(),
            "spacing": m.spacing,
            "origin": m.origin,
            "chunk": null,
            "levels": m.levels,
            "brick": m.brick,
            "codec": m.codec_name,
            "value_range": m.value_range,
            "bytes_per_level": m.bytes_per_level,
            "compressed_bytes": m.compressed_bytes,
            "original_bytes": m.original_bytes,
            "packets": m.packets.len(),
        });
        outln!(
            "{}",
            serde_json::to_string_pretty(&v).map_err(Failure::runtime)?
        );
    } else {
        outln!("store    {}", store_path.display());
        outln!("dims     {} x {} x {}", m.dims.x, m.dims.y, m.dims.z);
        outln!("voxel    {}", m.voxel);
        outln!(
            "levels   {} (brick {}, codec {})",
            m.levels,
            m.brick,
            m.codec_name
        );
        outln!("packets  {}", m.packets.len());
        outln!(
            "bytes    {} original, {} compressed ({:.2}:1)",
            m.original_bytes,
            m.compressed_bytes,
            m.original_bytes as f64 / m.compressed_bytes.max(1) as f64
        );
        for (k, b) in m.bytes_per_level.iter().enumerate() {
            outln!("level {k:<2} {b} bytes");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A store's slabs are whole layers of its finest bricks (2·brick
    /// planes), at least one where that layer is at most 256 MiB, else
    /// about 16 MiB.
    #[test]
    fn store_slabs_are_whole_brick_layers() {
        // 256×256 u8: 256 planes of 64 KiB make 16 MiB, four layers.
        assert_eq!(store_slab_planes(64 << 10, 32), 256);
        // 300 planes fit: rounded down to whole layers.
        assert_eq!(store_slab_planes((16 << 20) / 300, 32), 256);
        // 512×512 i16 (512 KiB planes): 32 planes would split each layer
        // in two; one layer of 64 planes is 32 MiB.
        assert_eq!(store_slab_planes(512 << 10, 32), 64);
        assert_eq!(store_slab_planes(512 << 10, 16), 32);
        // 2048×2048 u16 (8 MiB planes): a layer would be 512 MiB, so the
        // slab stays at 16 MiB.
        assert_eq!(store_slab_planes(8 << 20, 32), 2);
        // Files: about 16 MiB, in whole layers of the given planes.
        assert_eq!(slab_planes(512 << 10, 64), 32);
        assert_eq!(slab_planes(64 << 10, 64), 256);
        assert_eq!(slab_planes(64 << 10, 1), 256);
    }
}
