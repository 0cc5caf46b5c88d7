//! The encoder's memory stays under the documented bound on a procedurally
//! generated source several times larger than that bound.
//!
//! The only test of this binary, so that the counting allocator sees the
//! encoder alone.

#[path = "common/counting_alloc.rs"]
mod counting_alloc;

use std::sync::atomic::{AtomicUsize, Ordering};
use volstream_codec::{encode, memory_bound, EncodeOptions, Geometry};
use volstream_volume::{Box3, Dims, SourceError, Volume, VoxelSource, VoxelType};

/// A smooth field with noise, generated per box: never held whole.
struct Generated {
    dims: Dims,
}

impl VoxelSource for Generated {
    fn dims(&self) -> Dims {
        self.dims
    }
    fn voxel(&self) -> VoxelType {
        VoxelType::U16
    }
    fn read_box(&self, roi: &Box3) -> Result<Volume, SourceError> {
        let d = roi.dims();
        let mut data = Vec::with_capacity(d.voxel_count().unwrap() * 2);
        for z in roi.min[2]..roi.max[2] {
            for y in roi.min[1]..roi.max[1] {
                for x in roi.min[0]..roi.max[0] {
                    let h = (x.wrapping_mul(73856093)
                        ^ y.wrapping_mul(19349663)
                        ^ z.wrapping_mul(83492791))
                        % 17;
                    let v = ((x * 5 + y * 3 + z * 2) % 3000 + h) as u16;
                    data.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        Ok(Volume::new(d, VoxelType::U16, data)?)
    }
}

#[test]
fn encoder_memory_is_bounded() {
    // Without the fit pass the bound is far below the source; the fit's
    // sample adds a constant (at most FIT_CELLS cells), whatever the volume.
    for fit_model in [false, true] {
        check_memory(fit_model);
    }
}

fn check_memory(fit_model: bool) {
    let dims = Dims::new(256, 256, 160);
    let source_bytes = dims.byte_len(VoxelType::U16).unwrap();
    let opts = EncodeOptions {
        levels: Some(5),
        brick: 8,
        zstd_level: 1,
        max_block_edge: 32,
        fit_model,
        ..EncodeOptions::default()
    };
    let g = Geometry::new(dims, VoxelType::U16, opts.levels, opts.brick).unwrap();
    let threads = 2;
    let bound = memory_bound(&g, VoxelType::U16, &opts, threads) as usize;
    assert!(
        fit_model || bound * 2 < source_bytes,
        "the bound {bound} must be well below the source's {source_bytes} bytes"
    );

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let packets = AtomicUsize::new(0);
    let bytes = AtomicUsize::new(0);
    let (summary, peak) = counting_alloc::peak_during(|| {
        pool.install(|| {
            encode(
                &Generated { dims },
                &opts,
                &|p| {
                    packets.fetch_add(1, Ordering::Relaxed);
                    bytes.fetch_add(p.bytes.len(), Ordering::Relaxed);
                    Ok(())
                },
                &|_, _| {},
            )
            .unwrap()
        })
    });
    println!(
        "fit {fit_model}: source {source_bytes} bytes, bound {bound}, measured peak {peak}, {} packets, {} compressed bytes",
        packets.load(Ordering::Relaxed),
        bytes.load(Ordering::Relaxed)
    );
    assert_eq!(packets.load(Ordering::Relaxed), summary.packets);
    assert!(peak <= bound, "peak {peak} exceeds the bound {bound}");
    assert!(
        fit_model || peak * 4 < source_bytes,
        "peak {peak} is not small against the source {source_bytes}"
    );
}
