//! Decoding in slabs holds about one slab's packets, not the volume's.
//!
//! The only test of this binary, so that the counting allocator sees the
//! decode alone.

#[path = "../../codec/tests/common/counting_alloc.rs"]
mod counting_alloc;

use volstream_codec::EncodeOptions;
use volstream_store::{encode_to_store, Store, StoreError};
use volstream_volume::{Dims, Volume, VoxelType};

#[test]
fn slab_decode_memory_is_a_fraction_of_the_whole_decode() {
    let dims = Dims::new(96, 80, 256);
    let n = dims.voxel_count().unwrap();
    // A noisy ramp: coefficients of every width, no all-zero packets.
    let mut s = 0x9e37_79b9_7f4a_7c15u64;
    let data: Vec<u8> = (0..n)
        .flat_map(|i| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let (x, z) = (i % dims.x, i / (dims.x * dims.y));
            ((x * 40 + z * 9) as u16 + (s % 300) as u16).to_le_bytes()
        })
        .collect();
    let vol = Volume::new(dims, VoxelType::U16, data).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("store");
    let opts = EncodeOptions {
        levels: Some(3),
        brick: 16,
        ..EncodeOptions::default()
    };
    encode_to_store(&vol, &dir, &opts, &|_, _| {}).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let store = Store::open(&dir).unwrap();
    let (whole, whole_peak) =
        counting_alloc::peak_during(|| pool.install(|| store.decode(0, None)));
    assert_eq!(whole.unwrap().data(), vol.data());
    let mut pos = 0;
    let (slabs, slab_peak) = counting_alloc::peak_during(|| {
        pool.install(|| {
            store.decode_slabs(0, None, 16, |slab| {
                assert_eq!(slab.data(), &vol.data()[pos..pos + slab.data().len()]);
                pos += slab.data().len();
                Ok::<(), StoreError>(())
            })
        })
    });
    slabs.unwrap();
    assert_eq!(pos, vol.data().len());
    println!("whole decode peak {whole_peak} bytes, 16-plane slabs peak {slab_peak} bytes");
    assert!(
        slab_peak * 4 < whole_peak,
        "slabs peaked at {slab_peak} bytes against {whole_peak} for the whole"
    );
}
