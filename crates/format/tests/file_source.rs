//! Raw files, uncompressed NIfTI and raw NRRD are read box by box
//! ([`volstream_format::FileSource`]): every box equals the same box cut
//! from the whole volume read into memory, metadata included, and only
//! the box's bytes are read. Compressed volumes, DICOM series aside (see
//! `dicom_series.rs`), spill to a temporary file above a threshold and
//! read the same boxes from it.

use proptest::prelude::*;
use std::path::Path;
use volstream_format::{
    open_source, open_source_with, read_path_with, write_path, Decoded, Endian, RawSpec, Spill,
};
use volstream_volume::{Box3, Dims, Metadata, Volume, VoxelSource, VoxelType};

fn pattern(n: usize, seed: u64) -> Vec<u8> {
    let mut s = seed | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 24) as u8
        })
        .collect()
}

/// Every box of `boxes` read through `open_source` equals the in-memory
/// crop.
fn same_boxes(path: &Path, spec: Option<&RawSpec>, boxes: &[Box3]) {
    let whole = read_path_with(path, spec).unwrap();
    let source = open_source(path, spec).unwrap();
    boxes_equal_the_crop(path, source.as_ref(), &whole, boxes);
}

/// `source` has the geometry of `whole` and every box of `boxes` equals
/// its crop.
fn boxes_equal_the_crop(path: &Path, source: &dyn VoxelSource, whole: &Volume, boxes: &[Box3]) {
    assert_eq!(source.dims(), whole.dims());
    assert_eq!(source.voxel(), whole.voxel());
    assert_eq!(source.spacing(), whole.spacing());
    assert_eq!(source.origin(), whole.origin());
    assert_eq!(source.orientation(), whole.metadata().orientation);
    for b in boxes {
        assert_eq!(
            source.read_box(b).unwrap(),
            whole.crop(b).unwrap(),
            "{} box {b:?}",
            path.display()
        );
    }
}

fn some_boxes(d: Dims) -> Vec<Box3> {
    vec![
        d.full_box(),
        Box3::new([0, 0, 0], [1, 1, 1]),
        Box3::new([d.x / 3, d.y / 2, d.z / 4], [d.x, d.y, d.z / 4 + 1]),
        Box3::new([0, d.y / 3, 1], [d.x, d.y / 3 + 2, d.z]),
        Box3::new([1, 0, 0], [d.x - 1, d.y, d.z]),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn raw_boxes_equal_the_crop(
        dims in (1usize..10, 1usize..10, 1usize..10),
        voxel in prop::sample::select(vec![
            VoxelType::U8, VoxelType::I16, VoxelType::U16, VoxelType::U32,
            VoxelType::F32, VoxelType::Rgba8, VoxelType::Rgbab64,
        ]),
        big in any::<bool>(),
        offset in 0u64..40,
        corner in (0usize..10, 0usize..10, 0usize..10, 0usize..10, 0usize..10, 0usize..10),
        seed in any::<u64>(),
    ) {
        let d = Dims::new(dims.0, dims.1, dims.2);
        let bytes = pattern(d.byte_len(voxel).unwrap() + offset as usize, seed);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v.raw");
        std::fs::write(&path, &bytes).unwrap();
        let spec = RawSpec {
            dims: d,
            voxel,
            endian: if big { Endian::Big } else { Endian::Little },
            offset,
        };
        let lo = [corner.0 % d.x, corner.1 % d.y, corner.2 % d.z];
        let hi = [
            lo[0] + 1 + corner.3 % (d.x - lo[0]),
            lo[1] + 1 + corner.4 % (d.y - lo[1]),
            lo[2] + 1 + corner.5 % (d.z - lo[2]),
        ];
        same_boxes(&path, Some(&spec), &[Box3::new(lo, hi)]);
    }
}

#[test]
fn nifti_boxes_keep_the_geometry_of_the_crop() {
    let sample = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data/samples/ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let head = read_path_with(&sample, None).unwrap();
    assert!(head.metadata().nifti.is_some() && head.origin().is_some());
    let dir = tempfile::tempdir().unwrap();
    let nii = dir.path().join("head.nii");
    write_path(&head, &nii, None).unwrap();
    same_boxes(&nii, None, &some_boxes(head.dims()));
    // RGB24 (datatype 128) reads as rgba8 with alpha 255.
    let d = Dims::new(7, 5, 4);
    let rgba: Vec<u8> = pattern(d.voxel_count().unwrap() * 4, 3)
        .chunks_exact(4)
        .flat_map(|p| [p[0], p[1], p[2], 255])
        .collect();
    let meta = Metadata {
        opaque_rgb: true,
        ..Metadata::default()
    };
    let rgb = Volume::new(d, VoxelType::Rgba8, rgba)
        .unwrap()
        .with_metadata(meta);
    let rgb_path = dir.path().join("rgb.nii");
    write_path(&rgb, &rgb_path, None).unwrap();
    assert_eq!(
        std::fs::metadata(&rgb_path).unwrap().len(),
        352 + 7 * 5 * 4 * 3,
        "written as RGB24"
    );
    same_boxes(&rgb_path, None, &some_boxes(d));
}

#[test]
fn raw_nrrd_boxes_equal_the_crop() {
    let dir = tempfile::tempdir().unwrap();
    let d = Dims::new(9, 6, 5);
    let data = pattern(d.byte_len(VoxelType::I16).unwrap(), 11);
    let head = "NRRD0004\ntype: short\ndimension: 3\nsizes: 9 6 5\nendian: big\n\
                encoding: raw\nspacings: 0.5 0.75 2\n";
    // Attached.
    let attached = dir.path().join("a.nrrd");
    std::fs::write(&attached, [format!("{head}\n").as_bytes(), &data].concat()).unwrap();
    same_boxes(&attached, None, &some_boxes(d));
    // Detached, with a line skip and a byte skip.
    let nhdr = dir.path().join("d.nhdr");
    std::fs::write(
        &nhdr,
        format!("{head}line skip: 2\nbyte skip: 3\ndata file: d.data\n"),
    )
    .unwrap();
    std::fs::write(
        dir.path().join("d.data"),
        [&b"one\ntwo\nxyz"[..], &data].concat(),
    )
    .unwrap();
    same_boxes(&nhdr, None, &some_boxes(d));
    // byte skip -1: the data ends the file.
    let tail = dir.path().join("t.nhdr");
    std::fs::write(&tail, format!("{head}byte skip: -1\ndata file: t.data\n")).unwrap();
    std::fs::write(dir.path().join("t.data"), [&b"junk"[..], &data].concat()).unwrap();
    same_boxes(&tail, None, &some_boxes(d));
}

#[test]
fn a_short_file_is_refused_when_opened() {
    let dir = tempfile::tempdir().unwrap();
    let d = Dims::new(9, 6, 5);
    let data = pattern(d.byte_len(VoxelType::I16).unwrap() - 1, 11);
    let path = dir.path().join("short.nrrd");
    let head =
        "NRRD0004\ntype: short\ndimension: 3\nsizes: 9 6 5\nendian: little\nencoding: raw\n\n";
    std::fs::write(&path, [head.as_bytes(), &data].concat()).unwrap();
    let err = open_source(&path, None).err().unwrap().to_string();
    assert!(
        err.contains("the file is 616 bytes") && err.contains("need 617"),
        "{err}"
    );
    let sample = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data/samples/ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let nii = dir.path().join("head.nii");
    write_path(&read_path_with(&sample, None).unwrap(), &nii, None).unwrap();
    let f = std::fs::OpenOptions::new().write(true).open(&nii).unwrap();
    f.set_len(f.metadata().unwrap().len() - 2).unwrap();
    let err = open_source(&nii, None).err().unwrap().to_string();
    assert!(err.contains("the file is") && err.contains("need"), "{err}");
}

/// A raw file far larger than this test could hold in memory (sparse on
/// disk) opens at once and a box reads only its own bytes.
#[test]
fn a_huge_raw_file_is_never_read_whole() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("huge.raw");
    let d = Dims::new(4096, 4096, 512);
    let f = std::fs::File::create(&path).unwrap();
    f.set_len(d.byte_len(VoxelType::U16).unwrap() as u64)
        .unwrap(); // 16 GiB
    drop(f);
    let spec = RawSpec {
        dims: d,
        voxel: VoxelType::U16,
        endian: Endian::Little,
        offset: 0,
    };
    let source = volstream_format::raw::file_source(&path, &spec).unwrap();
    let roi = Box3::new([100, 200, 300], [164, 264, 364]);
    let got = source.read_region(&roi).unwrap();
    assert_eq!(got.dims(), Dims::new(64, 64, 64));
    assert!(got.data().iter().all(|&b| b == 0));
    assert_eq!(source.bytes_read(), 64 * 64 * 64 * 2);
    // And through the public entry point.
    let boxed = open_source(&path, Some(&spec)).unwrap();
    assert_eq!(boxed.read_box(&roi).unwrap(), got);
}

/// Writes a stack of `pages` pages with the `tiff` crate (uncompressed
/// unless `compression` says, several strips a page).
fn tiff_stack<C: tiff::encoder::colortype::ColorType>(
    path: &Path,
    w: u32,
    h: u32,
    pages: &[Vec<C::Inner>],
    compression: tiff::encoder::Compression,
) where
    [C::Inner]: tiff::encoder::TiffValue,
{
    let mut enc = tiff::encoder::TiffEncoder::new(std::fs::File::create(path).unwrap())
        .unwrap()
        .with_compression(compression);
    for page in pages {
        let mut image = enc.new_image::<C>(w, h).unwrap();
        image.rows_per_strip(3).unwrap();
        image.write_data(page).unwrap();
    }
}

#[test]
fn uncompressed_tiff_stacks_are_read_box_by_box() {
    use tiff::encoder::{colortype, Compression};
    let dir = tempfile::tempdir().unwrap();
    let (w, h, z) = (37u32, 23u32, 6usize);
    let d = Dims::new(w as usize, h as usize, z);
    let n = (w * h) as usize;
    let is_file_source = |p: &Path| volstream_format::tiff::file_source(p).unwrap().is_some();

    let p = dir.path().join("g16.tif");
    let pages: Vec<Vec<u16>> = (0..z)
        .map(|k| (0..n).map(|i| (i * 31 + k * 977) as u16).collect())
        .collect();
    tiff_stack::<colortype::Gray16>(&p, w, h, &pages, Compression::Uncompressed);
    assert!(is_file_source(&p));
    same_boxes(&p, None, &some_boxes(d));

    let p = dir.path().join("g8.tif");
    let pages: Vec<Vec<u8>> = (0..z).map(|k| pattern(n, k as u64 + 1)).collect();
    tiff_stack::<colortype::Gray8>(&p, w, h, &pages, Compression::Uncompressed);
    assert!(is_file_source(&p));
    same_boxes(&p, None, &some_boxes(d));

    let p = dir.path().join("f32.tif");
    let pages: Vec<Vec<f32>> = (0..z)
        .map(|k| (0..n).map(|i| i as f32 * 0.25 - k as f32).collect())
        .collect();
    tiff_stack::<colortype::Gray32Float>(&p, w, h, &pages, Compression::Uncompressed);
    assert!(is_file_source(&p));
    same_boxes(&p, None, &some_boxes(d));

    let p = dir.path().join("rgb.tif");
    let pages: Vec<Vec<u8>> = (0..z).map(|k| pattern(n * 3, k as u64 + 9)).collect();
    tiff_stack::<colortype::RGB8>(&p, w, h, &pages, Compression::Uncompressed);
    assert!(is_file_source(&p));
    same_boxes(&p, None, &some_boxes(d));

    // Compressed pages are read whole, with the same result.
    let p = dir.path().join("lzw.tif");
    let pages: Vec<Vec<u16>> = (0..z)
        .map(|k| (0..n).map(|i| (i / 7 + k) as u16).collect())
        .collect();
    tiff_stack::<colortype::Gray16>(&p, w, h, &pages, Compression::Lzw);
    assert!(!is_file_source(&p));
    same_boxes(&p, None, &some_boxes(d));
}

/// A big-endian ("MM") stack of two 3×2 u16 pages, one strip each,
/// written by hand.
#[test]
fn big_endian_tiff_pages_are_swapped() {
    let (w, h) = (3u16, 2u16);
    let mut file = b"MM\x00\x2a".to_vec();
    let data_at = 8u32;
    let page_bytes = u32::from(w * h * 2);
    let ifd_at = data_at + 2 * page_bytes;
    file.extend_from_slice(&ifd_at.to_be_bytes());
    let values: Vec<u16> = (0..12).map(|i| 1000 * i + 7).collect();
    for v in &values {
        file.extend_from_slice(&v.to_be_bytes());
    }
    let entries = |strip: u32, next: u32| {
        let mut ifd = Vec::new();
        let tags: [(u16, u16, u32); 8] = [
            (256, 3, u32::from(w)), // ImageWidth, SHORT
            (257, 3, u32::from(h)), // ImageLength
            (258, 3, 16),           // BitsPerSample
            (259, 3, 1),            // Compression: none
            (262, 3, 1),            // BlackIsZero
            (273, 4, strip),        // StripOffsets, LONG
            (278, 3, u32::from(h)), // RowsPerStrip
            (279, 4, page_bytes),   // StripByteCounts
        ];
        ifd.extend_from_slice(&(tags.len() as u16).to_be_bytes());
        for (tag, kind, value) in tags {
            ifd.extend_from_slice(&tag.to_be_bytes());
            ifd.extend_from_slice(&kind.to_be_bytes());
            ifd.extend_from_slice(&1u32.to_be_bytes());
            if kind == 3 {
                ifd.extend_from_slice(&(value as u16).to_be_bytes());
                ifd.extend_from_slice(&[0, 0]);
            } else {
                ifd.extend_from_slice(&value.to_be_bytes());
            }
        }
        ifd.extend_from_slice(&next.to_be_bytes());
        ifd
    };
    let first = entries(data_at, 0);
    let second_at = ifd_at + first.len() as u32;
    file.extend_from_slice(&entries(data_at, second_at));
    file.extend_from_slice(&entries(data_at + page_bytes, 0));
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("mm.tif");
    std::fs::write(&p, &file).unwrap();
    assert!(volstream_format::tiff::file_source(&p).unwrap().is_some());
    let d = Dims::new(3, 2, 2);
    same_boxes(&p, None, &[d.full_box(), Box3::new([1, 1, 1], [3, 2, 2])]);
    let whole = read_path_with(&p, None).unwrap();
    assert_eq!(whole.voxel_bytes(2, 1, 1), &(11007u16).to_le_bytes());
}

/// A box a few times narrower than the volume is read one span per slice
/// (its rows and the gaps between them); a much narrower one row by row.
#[test]
fn narrow_boxes_read_spans_or_rows() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.raw");
    let d = Dims::new(64, 40, 3);
    std::fs::write(&path, pattern(d.byte_len(VoxelType::U16).unwrap(), 5)).unwrap();
    let spec = RawSpec {
        dims: d,
        voxel: VoxelType::U16,
        endian: Endian::Big,
        offset: 0,
    };
    let whole = read_path_with(&path, Some(&spec)).unwrap();
    let source = volstream_format::raw::file_source(&path, &spec).unwrap();
    let half = Box3::new([16, 5, 0], [48, 25, 3]);
    assert_eq!(
        source.read_region(&half).unwrap(),
        whole.crop(&half).unwrap()
    );
    let span = (19 * 64 + 32) * 2;
    assert_eq!(source.bytes_read(), 3 * span);
    let source = volstream_format::raw::file_source(&path, &spec).unwrap();
    let thin = Box3::new([10, 0, 1], [12, 40, 2]);
    assert_eq!(
        source.read_region(&thin).unwrap(),
        whole.crop(&thin).unwrap()
    );
    assert_eq!(source.bytes_read(), 40 * 2 * 2);
}

/// Spills every volume (threshold 0) into `dir`.
fn spill_into(dir: &Path) -> Spill {
    Spill::new(0, dir)
}

#[test]
fn gzip_nifti_and_nrrd_spill_to_an_unlinked_file() {
    let sample = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data/samples/ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let whole = read_path_with(&sample, None).unwrap();
    let boxes = some_boxes(whole.dims());
    let dir = tempfile::tempdir().unwrap();
    let spill_dir = dir.path().join("spill");
    std::fs::create_dir(&spill_dir).unwrap();
    let spill = spill_into(&spill_dir);
    // Below the threshold: read into memory as before.
    assert!(
        volstream_format::nifti::spilled_source(&sample, &Spill::default())
            .unwrap()
            .is_none()
    );
    let source = volstream_format::nifti::spilled_source(&sample, &spill)
        .unwrap()
        .expect("spilled");
    boxes_equal_the_crop(&sample, &source, &whole, &boxes);
    // The temporary file has no name: nothing to clean up, even after a crash.
    assert_eq!(std::fs::read_dir(&spill_dir).unwrap().count(), 0);
    drop(source);
    let opened = open_source_with(&sample, None, &spill).unwrap();
    boxes_equal_the_crop(&sample, opened.as_ref(), &whole, &boxes);

    let nrrd = dir.path().join("head.nrrd");
    write_path(&whole, &nrrd, None).unwrap();
    let nrrd_whole = read_path_with(&nrrd, None).unwrap();
    let source = volstream_format::nrrd::spilled_source(&nrrd, &spill)
        .unwrap()
        .expect("spilled");
    boxes_equal_the_crop(&nrrd, &source, &nrrd_whole, &boxes);
    // Raw NRRD is read in place, never spilled.
    let nhdr = dir.path().join("head.nhdr");
    write_path(&whole, &nhdr, None).unwrap();
    assert!(volstream_format::nrrd::spilled_source(&nhdr, &spill)
        .unwrap()
        .is_none());
}

#[test]
fn damaged_or_unwritable_spills_fail_with_the_reason() {
    let sample = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data/samples/ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let bytes = std::fs::read(&sample).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let spill = spill_into(dir.path());
    let cut = dir.path().join("cut.nii.gz");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = volstream_format::nifti::spilled_source(&cut, &spill)
        .unwrap_err()
        .to_string();
    assert!(e.contains("truncated") || e.contains("gzip"), "{e}");
    let missing = dir.path().join("no-such-folder");
    let e = volstream_format::nifti::spilled_source(&sample, &spill_into(&missing))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cannot create a temporary file") && e.contains("no-such-folder"),
        "{e}"
    );
}

/// A `.nii.gz` whose header promises far more voxels than its gzip data
/// can hold is refused before anything spills (no notice, no file).
#[test]
fn a_header_promising_more_than_the_gzip_holds_is_refused_before_spilling() {
    use std::io::Write;
    let dir = tempfile::tempdir().unwrap();
    let small = Volume::new(Dims::new(4, 3, 2), VoxelType::U16, pattern(48, 5)).unwrap();
    let nii = dir.path().join("small.nii");
    write_path(&small, &nii, None).unwrap();
    let mut bytes = std::fs::read(&nii).unwrap();
    for (k, v) in [(1, 30000i16), (2, 30000), (3, 30000)] {
        bytes[40 + 2 * k..42 + 2 * k].copy_from_slice(&v.to_le_bytes());
    }
    let gz = dir.path().join("liar.nii.gz");
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    enc.write_all(&bytes).unwrap();
    std::fs::write(&gz, enc.finish().unwrap()).unwrap();
    let told = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let count = told.clone();
    let spill = spill_into(dir.path()).with_notice(move |_, _| {
        count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    });
    let e = volstream_format::nifti::spilled_source(&gz, &spill)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cannot come from") && e.contains("bytes of gzip data"),
        "{e}"
    );
    assert_eq!(told.load(std::sync::atomic::Ordering::Relaxed), 0);
}

#[test]
fn compressed_tiff_pages_and_image_folders_spill_page_by_page() {
    use tiff::encoder::{colortype, Compression};
    let dir = tempfile::tempdir().unwrap();
    let (w, h, z) = (29u32, 17u32, 7usize);
    let d = Dims::new(w as usize, h as usize, z);
    let n = (w * h) as usize;
    let pages: Vec<Vec<u16>> = (0..z)
        .map(|k| (0..n).map(|i| (i / 5 * 3 + k * 101) as u16).collect())
        .collect();
    let p = dir.path().join("lzw.tif");
    tiff_stack::<colortype::Gray16>(&p, w, h, &pages, Compression::Lzw);
    let whole = read_path_with(&p, None).unwrap();
    let page_bytes = (n * 2) as u64;
    // Spilled from the first page, after two and a half pages (the pages
    // so far move to the file), or never.
    for above in [0, 2 * page_bytes + page_bytes / 2] {
        let spill = Spill::new(above, dir.path());
        match volstream_format::tiff::decoded_source(&p, &spill).unwrap() {
            Decoded::Spilled(source) => boxes_equal_the_crop(&p, &source, &whole, &some_boxes(d)),
            Decoded::Memory(_) => panic!("above {above}: not spilled"),
        }
    }
    // The notice hears of each spill once: the total where the reader
    // knows it (NIfTI: the header), none for pages of unknown number.
    let heard = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let log = heard.clone();
    let spill = Spill::new(page_bytes, dir.path()).with_notice(move |input, bytes| {
        log.lock().unwrap().push((input.to_path_buf(), bytes));
    });
    volstream_format::tiff::decoded_source(&p, &spill).unwrap();
    let sample = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data/samples/ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    volstream_format::nifti::spilled_source(&sample, &spill).unwrap();
    assert_eq!(
        *heard.lock().unwrap(),
        vec![(p.clone(), None), (sample, Some(64 * 64 * 93 * 2))]
    );
    let kept = volstream_format::tiff::decoded_source(&p, &Spill::never()).unwrap();
    assert!(matches!(kept, Decoded::Memory(ref v) if *v == whole));

    let folder = dir.path().join("pages");
    std::fs::create_dir(&folder).unwrap();
    for (k, page) in pages.iter().enumerate() {
        let one = std::slice::from_ref(page);
        tiff_stack::<colortype::Gray16>(
            &folder.join(format!("img{k}.tif")),
            w,
            h,
            one,
            Compression::Packbits,
        );
    }
    let folder_whole = read_path_with(&folder, None).unwrap();
    assert_eq!(folder_whole.data(), whole.data());
    let spill = Spill::new(page_bytes, dir.path());
    match volstream_format::folder::decoded_source(&folder, &spill).unwrap() {
        Decoded::Spilled(source) => {
            boxes_equal_the_crop(&folder, &source, &folder_whole, &some_boxes(d))
        }
        Decoded::Memory(_) => panic!("image folder not spilled"),
    }
}
