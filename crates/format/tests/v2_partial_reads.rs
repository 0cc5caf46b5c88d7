//! A slice or sub-volume read from a VOL V2 file reads only the chunks it
//! touches: proven by counting the bytes read.

use volstream_format::{vol, V2Reader, VolFlavor};
use volstream_volume::{Axis, Box3, Dims, Volume, VoxelSource, VoxelType};

fn phantom(dims: Dims) -> Volume {
    let n = dims.voxel_count().unwrap();
    Volume::new(
        dims,
        VoxelType::U8,
        (0..n).map(|i| (i * 37 % 253) as u8).collect(),
    )
    .unwrap()
}

#[test]
fn slices_and_boxes_read_only_their_chunks() {
    let dims = Dims::new(100, 70, 45);
    let v = phantom(dims);
    let mut bytes = Vec::new();
    vol::encode(&v, VolFlavor::Vols, Some(16), &mut bytes).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v2.vols");
    std::fs::write(&path, &bytes).unwrap();
    let file_len = bytes.len() as u64;
    let chunk_bytes = 16u64 * 16 * 16;
    // grid: 7 x 5 x 3 chunks.
    let cases = [
        (Axis::Z, 20usize, 7u64 * 5),
        (Axis::X, 99, 5 * 3),
        (Axis::Y, 0, 7 * 3),
    ];
    for (axis, index, chunks) in cases {
        let r = V2Reader::open(&path).unwrap();
        let plane = dims.plane_box(axis, index).unwrap();
        let got = r.read_box(&plane).unwrap();
        assert_eq!(got, v.crop(&plane).unwrap());
        assert_eq!(r.bytes_read(), chunks * chunk_bytes, "{axis} slice");
        assert!(r.bytes_read() < file_len / 2);
    }
    // A box inside one chunk reads one chunk.
    let r = V2Reader::open(&path).unwrap();
    let roi = Box3::new([33, 17, 2], [40, 30, 15]);
    assert_eq!(r.read_region(&roi).unwrap(), v.crop(&roi).unwrap());
    assert_eq!(r.bytes_read(), chunk_bytes);
    // A box across chunk borders reads exactly the overlapped chunks.
    let r = V2Reader::open(&path).unwrap();
    let roi = Box3::new([15, 31, 30], [17, 33, 45]);
    assert_eq!(r.read_region(&roi).unwrap(), v.crop(&roi).unwrap());
    assert_eq!(r.bytes_read(), 2 * 2 * 2 * chunk_bytes);
}
