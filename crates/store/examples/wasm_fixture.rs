//! Writes stores and the native decodes of a few ROIs and levels, for the
//! Node test of the WASM decoder (`crates/wasm/js/decoder.test.mjs`).
//!
//! `cargo run -p volstream-store --example wasm_fixture -- OUTDIR`
//!
//! OUTDIR/cases.json lists every case: store directory, ROI (level-0
//! voxels), level, context, the native plan (packet indices), the output
//! dimensions and voxel type, and the file holding the native decode.

#[path = "../tests/common/nifti.rs"]
mod nifti;
#[path = "../tests/common/noise.rs"]
mod noise;

use std::path::PathBuf;
use volstream_store::{encode_to_store, EncodeOptions, Store};
use volstream_volume::{Box3, Dims, Volume, VoxelType};

fn synthetic(dims: Dims, voxel: VoxelType) -> Volume {
    let n = dims.voxel_count().unwrap();
    let bpv = voxel.bytes_per_voxel();
    let mut data = Vec::with_capacity(n * bpv);
    for i in 0..n {
        let (x, y, z) = (i % dims.x, (i / dims.x) % dims.y, i / (dims.x * dims.y));
        let v = (x * 7 + y * y + 3 * z + (i * 2654435761) % 13) as u32;
        for c in 0..bpv {
            data.push((v >> (3 * (c % 3))) as u8);
        }
    }
    Volume::new(dims, voxel, data).unwrap()
}

fn main() {
    let out = PathBuf::from(
        std::env::args_os()
            .nth(1)
            .expect("usage: wasm_fixture OUTDIR"),
    );
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).unwrap();
    let mut stores: Vec<(String, Volume, EncodeOptions)> = vec![
        (
            "u16".into(),
            synthetic(Dims::new(70, 45, 33), VoxelType::U16),
            EncodeOptions {
                levels: Some(3),
                brick: 8,
                zstd_level: 3,
                max_block_edge: 32,
                ..EncodeOptions::default()
            },
        ),
        (
            "rgba8".into(),
            synthetic(Dims::new(19, 23, 9), VoxelType::Rgba8),
            EncodeOptions::default(),
        ),
        (
            "u8".into(),
            synthetic(Dims::new(130, 20, 7), VoxelType::U8),
            EncodeOptions::default(),
        ),
    ];
    // The fast tier on 12-bit noise: codec-3 packets (checked below), which
    // the WASM build unpacks with its simd128 kernel.
    stores.push((
        "i16-fast".into(),
        noise::noise_i16(Dims::new(41, 30, 17)),
        EncodeOptions {
            levels: Some(2),
            brick: 8,
            codec: volstream_store::CodecPolicy::Fast,
            ..EncodeOptions::default()
        },
    ));
    // A real CT, from the repository's bundled samples (always present).
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data/samples/ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let head = nifti::read_nifti(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    stores.push(("ct_head".into(), head, EncodeOptions::default()));
    let mut cases = Vec::new();
    for (name, vol, opts) in &stores {
        let dir = out.join(name);
        let m = encode_to_store(vol, &dir, opts, &|_, _| {}).unwrap();
        let store = Store::open(&dir).unwrap();
        if opts.codec == volstream_store::CodecPolicy::Fast {
            assert_eq!(m.codec, 3, "{name}: the fast tier wrote no codec-3 packet");
        }
        let d = vol.dims();
        let full = d.full_box();
        let roi = Box3::new(
            [d.x / 4, d.y / 3, d.z / 5],
            [d.x - d.x / 5, d.y - 1, d.z / 2 + 1],
        );
        let mut list = vec![
            (full, 0, None),
            (roi, 0, None),
            (roi, 1.min(m.levels), None),
            (full, m.levels, None),
        ];
        if m.levels >= 2 {
            list.push((roi, 0, Some(2)));
        }
        for (i, (r, level, context)) in list.into_iter().enumerate() {
            let plan = store.plan(Some(r), level, context).unwrap();
            let v = store.decode(level, Some(r)).unwrap();
            let file = format!("{name}-{i}.bin");
            std::fs::write(out.join(&file), v.data()).unwrap();
            cases.push(serde_json::json!({
                "store": name,
                "roi": { "min": r.min, "max": r.max },
                "level": level,
                "context": context,
                "plan": plan,
                "dims": v.dims().to_array(),
                "voxel": v.voxel().name(),
                "expected": file,
            }));
        }
    }
    std::fs::write(
        out.join("cases.json"),
        serde_json::to_vec_pretty(&cases).unwrap(),
    )
    .unwrap();
    println!("wrote {} cases to {}", cases.len(), out.display());
}
