//! Synthetic volumes of noise (tests and the WASM fixture).

use volstream_volume::{Dims, Volume, VoxelType};

/// `i16` voxels of uniform 12-bit noise (xorshift64, fixed seed): detail
/// that byte planes compress badly and codec 3's packed groups do not.
pub fn noise_i16(dims: Dims) -> Volume {
    let mut r = 0x9e37_79b9_7f4a_7c15u64;
    let data: Vec<u8> = (0..dims.voxel_count().expect("small dims"))
        .flat_map(|_| {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            ((r % 4096) as i16 - 2048).to_le_bytes()
        })
        .collect();
    Volume::new(dims, VoxelType::I16, data).expect("consistent volume")
}
