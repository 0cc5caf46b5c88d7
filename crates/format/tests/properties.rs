//! Property tests: random volumes round-trip through every writer, and the
//! header parsers never panic on arbitrary bytes.

use proptest::prelude::*;
use volstream_format::{nifti, read_path, vol, write_path, VolFlavor};
use volstream_volume::{Box3, Dims, Volume, VoxelType};

fn volume(dims: Dims, voxel: VoxelType, seed: u64) -> Volume {
    let n = dims.byte_len(voxel).unwrap();
    let mut x = seed | 1;
    let mut data: Vec<u8> = (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect();
    if voxel == VoxelType::Rgbab64 {
        for px in data.chunks_exact_mut(10) {
            px[1] &= 0x03; // R: 10 bits
            px[3] &= 0x0F; // G: 12 bits
            px[5] &= 0x03; // B: 10 bits
        }
    }
    if voxel == VoxelType::F32 {
        for c in data.chunks_exact_mut(4) {
            c[3] &= 0x3F; // finite
        }
    }
    Volume::new(dims, voxel, data).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn vol_round_trips(x in 1usize..20, y in 1usize..20, z in 1usize..20, f in 0usize..3,
                       chunk in proptest::option::of(1usize..9), seed in any::<u64>()) {
        let flavor = [VolFlavor::Vols, VolFlavor::Volb, VolFlavor::Volc][f];
        let v = volume(Dims::new(x, y, z), flavor.voxel(), seed);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(format!("v.{}", flavor.name()));
        write_path(&v, &p, chunk).unwrap();
        prop_assert_eq!(read_path(&p).unwrap(), v.clone());
        if chunk.is_some() {
            let r = vol::V2Reader::open(&p).unwrap();
            let roi = Box3::new([x / 3, y / 2, z / 4], [x, y.div_ceil(2).max(y / 2 + 1), z]);
            prop_assert_eq!(r.read_region(&roi).unwrap(), v.crop(&roi).unwrap());
        }
    }

    #[test]
    fn nifti_round_trips(x in 1usize..16, y in 1usize..16, z in 1usize..16, t in 0usize..6,
                         gz in any::<bool>(), seed in any::<u64>()) {
        let voxel = VoxelType::ALL[t];
        let v = volume(Dims::new(x, y, z), voxel, seed).with_spacing(Some([0.5, 2.0, 1.25]));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(if gz { "v.nii.gz" } else { "v.nii" });
        nifti::write(&v, &p).unwrap();
        let (back, _) = nifti::read(&p).unwrap();
        prop_assert_eq!(back.data(), v.data());
        prop_assert_eq!(back.dims(), v.dims());
        prop_assert_eq!(back.spacing(), v.spacing());
    }

    #[test]
    fn vol_header_parser_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..120),
                                      len in any::<u64>()) {
        let _ = vol::parse_header(&bytes, len);
        let _ = vol::parse_header(&bytes, bytes.len() as u64);
    }

    #[test]
    fn nifti_header_parser_never_panics(bytes in proptest::collection::vec(any::<u8>(), 340..360)) {
        let _ = nifti::parse_header(&bytes);
    }
}
