//! DICOM series assembled from generated files: sorting, every transfer
//! syntax volstream decodes, multi-frame, rescale, consistency errors,
//! series selection, de-identification and lossless round trips.

mod common;
#[path = "common/dicom_fuzz_input.rs"]
mod dicom_fuzz_input;

use common::*;
use std::path::Path;
use volstream_format::{dicom, probe_path, read_path, write_path, FormatError};
use volstream_volume::{Space, Volume, VoxelType};

fn write_series(dir: &Path, slices: &[Slice], names: &[&str]) {
    std::fs::create_dir_all(dir).unwrap();
    for (s, n) in slices.iter().zip(names) {
        std::fs::write(dir.join(n), s.bytes()).unwrap();
    }
}

/// Five axial slices 2.5 mm apart, written in a shuffled order.
fn axial(series: &str) -> Vec<Slice> {
    [3.0, 0.0, 4.0, 1.0, 2.0]
        .iter()
        .map(|&k| Slice::new(series, 10.0 + 2.5 * k, k as u16 + 1))
        .collect()
}

fn expected(slices: &[Slice]) -> Vec<u8> {
    let mut s: Vec<&Slice> = slices.iter().collect();
    s.sort_by(|a, b| a.position.unwrap()[2].total_cmp(&b.position.unwrap()[2]));
    s.iter().flat_map(|x| x.pixels.clone()).collect()
}

fn u16s(v: &Volume) -> Vec<u16> {
    v.data()
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect()
}

#[test]
fn a_shuffled_series_sorts_by_position() {
    let dir = tempfile::tempdir().unwrap();
    let slices = axial("2.25.100");
    write_series(
        dir.path(),
        &slices,
        &["e.dcm", "b.dcm", "d.dcm", "a.dcm", "c.dcm"],
    );
    let v = read_path(dir.path()).unwrap();
    assert_eq!(v.dims().to_array(), [3, 2, 5]);
    assert_eq!(v.voxel(), VoxelType::U16);
    assert_eq!(v.data(), &expected(&slices)[..]);
    assert_eq!(v.spacing(), Some([0.6, 0.8, 2.5]));
    assert_eq!(v.origin(), Some([-20.0, 10.0, 10.0]));
    let o = v.metadata().orientation.unwrap();
    assert_eq!(o.space, Space::Lps);
    assert_eq!(
        o.directions,
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    );
    let info = probe_path(dir.path(), None).unwrap();
    let d = info.dicom.unwrap();
    assert_eq!((d.series_count, d.files, d.images), (1, 5, 5));
    assert_eq!(d.modality.as_deref(), Some("MR"));
    // A single file is a one-slice volume.
    let one = read_path(&dir.path().join("a.dcm")).unwrap();
    assert_eq!(one.dims().to_array(), [3, 2, 1]);
    assert_eq!(one.spacing(), Some([0.6, 0.8, 2.5]));
}

#[test]
fn every_transfer_syntax_gives_the_same_volume() {
    let slices = axial("2.25.101");
    let want = expected(&slices);
    for ts in [EXPLICIT_LE, IMPLICIT_LE, EXPLICIT_BE, DEFLATED, RLE] {
        let dir = tempfile::tempdir().unwrap();
        let s: Vec<Slice> = slices.iter().map(|x| Slice { ts, ..x.clone() }).collect();
        write_series(dir.path(), &s, &["1", "2", "3", "4", "5"]);
        let v = read_path(dir.path()).unwrap_or_else(|e| panic!("{ts}: {e}"));
        assert_eq!(v.data(), &want[..], "{ts}");
        let info = probe_path(dir.path(), None).unwrap();
        assert_eq!(info.dicom.unwrap().transfer_syntaxes.len(), 1);
    }
}

#[test]
fn eight_bit_signed_and_rgb_samples() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Slice::new("2.25.102", 0.0, 1);
    s.bits_allocated = 8;
    s.bits_stored = 8;
    s.pixels = vec![0, 10, 20, 30, 40, 250];
    std::fs::write(dir.path().join("a.dcm"), s.bytes()).unwrap();
    let v = read_path(&dir.path().join("a.dcm")).unwrap();
    assert_eq!(v.voxel(), VoxelType::U8);
    assert_eq!(v.data(), &[0, 10, 20, 30, 40, 250]);

    let mut s = Slice::new("2.25.103", 0.0, 1);
    s.signed = true;
    s.bits_stored = 12;
    // 12-bit two's complement in 16 bits, high bits set as sign extension.
    s.pixels = [-2048i16, -1, 0, 1, 2047, -100]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    std::fs::write(dir.path().join("b.dcm"), s.bytes()).unwrap();
    let v = read_path(&dir.path().join("b.dcm")).unwrap();
    assert_eq!(v.voxel(), VoxelType::I16);
    let vals: Vec<i16> = v
        .data()
        .chunks_exact(2)
        .map(|c| i16::from_le_bytes([c[0], c[1]]))
        .collect();
    assert_eq!(vals, [-2048, -1, 0, 1, 2047, -100]);

    let mut s = Slice::new("2.25.104", 0.0, 1);
    s.samples = 3;
    s.bits_allocated = 8;
    s.bits_stored = 8;
    s.pixels = (0..18).collect();
    std::fs::write(dir.path().join("c.dcm"), s.bytes()).unwrap();
    let v = read_path(&dir.path().join("c.dcm")).unwrap();
    assert_eq!(v.voxel(), VoxelType::Rgba8);
    assert!(v.metadata().opaque_rgb);
    assert_eq!(v.voxel_bytes(1, 0, 0), &[3, 4, 5, 255]);
}

#[test]
fn rescale_is_metadata_when_common_and_applied_when_not() {
    let dir = tempfile::tempdir().unwrap();
    let mut slices = axial("2.25.105");
    for s in &mut slices {
        s.rescale = Some((1.0, -1024.0));
    }
    write_series(
        &dir.path().join("common"),
        &slices,
        &["1", "2", "3", "4", "5"],
    );
    let v = read_path(&dir.path().join("common")).unwrap();
    assert_eq!(v.voxel(), VoxelType::U16);
    let s = v.metadata().scaling.unwrap();
    assert_eq!((s.slope, s.inter), (1.0, -1024.0));
    let info = probe_path(&dir.path().join("common"), None).unwrap();
    assert_eq!(info.scaling, Some((1.0, -1024.0)));

    slices[2].rescale = Some((2.0, -1000.0));
    write_series(
        &dir.path().join("varying"),
        &slices,
        &["1", "2", "3", "4", "5"],
    );
    let v = read_path(&dir.path().join("varying")).unwrap();
    assert_eq!(v.voxel(), VoxelType::I32);
    assert!(v.metadata().scaling.is_none());
    // slices[2] is at z index 4 (k = 4): value = 2 * stored - 1000.
    let stored: Vec<u16> = slices[2]
        .pixels
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect();
    let vals: Vec<i32> = v
        .data()
        .chunks_exact(4)
        .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    assert_eq!(vals[4 * 6], 2 * i32::from(stored[0]) - 1000);
    assert_eq!(
        vals[0],
        i32::from(u16s(&read_path(&dir.path().join("common")).unwrap())[0]) - 1024
    );
}

#[test]
fn multi_frame_files() {
    let dir = tempfile::tempdir().unwrap();
    // Enhanced: frames out of order along z.
    let mut s = Slice::new("2.25.106", 0.0, 1);
    s.position = None;
    s.frames = Some(vec![[0.0, 0.0, 4.0], [0.0, 0.0, 0.0], [0.0, 0.0, 2.0]]);
    s.pixels = (0..18u16).flat_map(|v| (v * 10).to_le_bytes()).collect();
    std::fs::write(dir.path().join("enh.dcm"), s.bytes()).unwrap();
    let v = read_path(&dir.path().join("enh.dcm")).unwrap();
    assert_eq!(v.dims().to_array(), [3, 2, 3]);
    assert_eq!(v.spacing(), Some([0.6, 0.8, 2.0]));
    let vals = u16s(&v);
    assert_eq!(&vals[..6], &[60, 70, 80, 90, 100, 110]); // frame 2 (z = 0)
    assert_eq!(&vals[12..], &[0, 10, 20, 30, 40, 50]); // frame 1 (z = 4)
                                                       // Legacy: frames stacked along the normal by SliceThickness.
    let mut s = Slice::new("2.25.107", 5.0, 1);
    s.legacy_frames = Some(3);
    s.pixels = (0..18u16).flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(dir.path().join("legacy.dcm"), s.bytes()).unwrap();
    let v = read_path(&dir.path().join("legacy.dcm")).unwrap();
    assert_eq!(v.dims().to_array(), [3, 2, 3]);
    assert_eq!(v.spacing(), Some([0.6, 0.8, 2.5]));
    assert_eq!(u16s(&v), (0..18).collect::<Vec<u16>>());
    // Legacy without any step: frame order, spacing 1.
    s.thickness = None;
    std::fs::write(dir.path().join("legacy2.dcm"), s.bytes()).unwrap();
    let v = read_path(&dir.path().join("legacy2.dcm")).unwrap();
    assert_eq!(v.spacing(), Some([0.6, 0.8, 1.0]));
    assert_eq!(u16s(&v), (0..18).collect::<Vec<u16>>());
    // RLE multi-frame.
    let mut s = Slice::new("2.25.108", 0.0, 1);
    s.position = None;
    s.ts = RLE;
    s.frames = Some(vec![[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
    s.pixels = (0..12u16).flat_map(|v| (v * 300).to_le_bytes()).collect();
    std::fs::write(dir.path().join("rle.dcm"), s.bytes()).unwrap();
    let v = read_path(&dir.path().join("rle.dcm")).unwrap();
    assert_eq!(u16s(&v), (0..12u16).map(|v| v * 300).collect::<Vec<_>>());
}

fn err(dir: &Path) -> String {
    let e = read_path(dir).unwrap_err().to_string();
    assert!(!e.contains('\n'), "one line: {e}");
    e
}

#[test]
fn gaps_duplicates_and_inconsistencies_are_reported() {
    let root = tempfile::tempdir().unwrap();
    let slices = axial("2.25.109");
    let names = ["a.dcm", "b.dcm", "c.dcm", "d.dcm", "e.dcm"];
    // slices[0] is k = 3: without it, a gap between k = 2 and k = 4.
    let gap = root.path().join("gap");
    write_series(&gap, &slices[1..], &names[1..]);
    let e = err(&gap);
    assert!(
        e.contains("gap")
            && e.contains("1 slice(s) missing between e.dcm")
            && e.contains("and c.dcm"),
        "{e}"
    );
    let dup = root.path().join("dup");
    write_series(&dup, &slices, &names);
    std::fs::write(dup.join("f.dcm"), slices[4].bytes()).unwrap();
    let e = err(&dup);
    assert!(
        e.contains("duplicated") && e.contains("e.dcm and f.dcm"),
        "{e}"
    );
    for (what, change) in [
        (
            "rows",
            Box::new(|s: &mut Slice| {
                s.rows = 3;
                s.pixels.extend_from_slice(&[0; 6]);
            }) as Box<dyn Fn(&mut Slice)>,
        ),
        (
            "PixelSpacing",
            Box::new(|s: &mut Slice| s.spacing = Some([0.8, 0.61])),
        ),
        (
            "Orientation",
            Box::new(|s: &mut Slice| s.orientation = Some([1.0, 0.0, 0.0, 0.0, 0.0, -1.0])),
        ),
        ("bits", Box::new(|s: &mut Slice| s.bits_stored = 16)),
    ] {
        let dir = root.path().join(what);
        let mut s = slices.clone();
        change(&mut s[2]);
        write_series(&dir, &s, &names);
        let e = err(&dir);
        assert!(
            e.contains("inconsistent") && e.contains("c.dcm"),
            "{what}: {e}"
        );
        if what == "rows" {
            assert!(e.contains("3x3 (columns x rows)"), "{e}");
        }
    }
    // Uneven spacing.
    let dir = root.path().join("uneven");
    let mut s = slices.clone();
    s[2].position = Some([-20.0, 10.0, 10.0 + 2.5 * 4.0 + 1.0]);
    write_series(&dir, &s, &names);
    assert!(err(&dir).contains("uneven"));
}

#[test]
fn several_series_are_listed_and_picked_without_their_uids() {
    let dir = tempfile::tempdir().unwrap();
    let a = axial("2.25.7777777701");
    let mut b = axial("2.25.7777777702");
    for s in &mut b {
        s.modality = "CT";
        s.pixels
            .iter_mut()
            .for_each(|p| *p = p.wrapping_add(1) & 0x0f);
    }
    write_series(dir.path(), &a, &["a1", "a2", "a3", "a4", "a5"]);
    write_series(dir.path(), &b, &["b1", "b2", "b3", "b4", "b5"]);
    let list = dicom::list_series(dir.path()).unwrap();
    assert_eq!(list.len(), 2);
    assert_eq!((list[0].index, list[1].index), (1, 2));
    assert_eq!(list[1].modality.as_deref(), Some("CT"));
    let e = read_path(dir.path()).unwrap_err();
    assert!(matches!(e, FormatError::Usage(_)));
    let msg = e.to_string();
    assert!(
        msg.contains("2 DICOM series") && msg.contains(&list[0].id),
        "{msg}"
    );
    assert!(!msg.contains("7777777701"), "{msg}");
    let path2 = std::path::PathBuf::from(format!("{}#2", dir.path().display()));
    let by_id = std::path::PathBuf::from(format!("{}#{}", dir.path().display(), list[1].id));
    assert_eq!(read_path(&path2).unwrap().data(), &expected(&b)[..]);
    assert_eq!(read_path(&by_id).unwrap().data(), &expected(&b)[..]);
    let info = probe_path(&path2, None).unwrap();
    assert_eq!(info.dicom.as_ref().unwrap().series_count, 2);
    assert_eq!(info.dicom.as_ref().unwrap().series_index, 2);
    let bad = std::path::PathBuf::from(format!("{}#9", dir.path().display()));
    assert!(read_path(&bad)
        .unwrap_err()
        .to_string()
        .contains("no DICOM series \"9\""));
}

#[test]
fn nothing_identifying_leaves_the_reader() {
    let dir = tempfile::tempdir().unwrap();
    let mut slices = axial("2.25.8888888801");
    write_series(&dir.path().join("ok"), &slices, &["1", "2", "3", "4", "5"]);
    slices[1].rows = 7;
    slices[1].pixels.resize(42, 0);
    write_series(&dir.path().join("bad"), &slices, &["1", "2", "3", "4", "5"]);
    let info = probe_path(&dir.path().join("ok"), None).unwrap();
    let list = dicom::list_series(&dir.path().join("bad")).unwrap();
    let texts = [
        format!("{info:?}"),
        format!("{list:?}"),
        read_path(&dir.path().join("bad")).unwrap_err().to_string(),
        format!(
            "{:?}",
            read_path(&dir.path().join("ok")).unwrap().metadata()
        ),
    ];
    for t in &texts {
        for secret in [
            PATIENT_NAME,
            "Testperson",
            PATIENT_ID,
            INSTITUTION,
            "8888888801",
            "2.25.4242",
            "19450317",
        ] {
            assert!(!t.contains(secret), "{secret} in {t}");
        }
    }
}

#[test]
fn round_trips_to_nifti_nrrd_and_vol_are_lossless() {
    let dir = tempfile::tempdir().unwrap();
    let mut slices = axial("2.25.110");
    let c = std::f64::consts::FRAC_1_SQRT_2;
    for s in &mut slices {
        s.orientation = Some([c, c, 0.0, 0.0, 0.0, -1.0]);
        let z = s.position.unwrap()[2];
        // positions along the normal (c, -c, 0) ... keep them on a line
        let n = [-c, c, 0.0];
        s.position = Some([n[0] * z, n[1] * z, 7.0]);
        s.rescale = Some((2.0, -3.0));
    }
    write_series(&dir.path().join("s"), &slices, &["1", "2", "3", "4", "5"]);
    let v = read_path(&dir.path().join("s")).unwrap();
    for ext in ["nii", "nii.gz", "nrrd", "nhdr"] {
        let p = dir.path().join(format!("out.{ext}"));
        write_path(&v, &p, None).unwrap();
        let back = read_path(&p).unwrap();
        assert_eq!(back.data(), v.data(), "{ext}");
        assert_eq!(back.dims(), v.dims(), "{ext}");
        for (a, b) in back.spacing().unwrap().iter().zip(v.spacing().unwrap()) {
            assert!((a - b).abs() < 1e-5, "{ext} spacing");
        }
        let (am, bm) = (back.affine(Space::Lps), v.affine(Space::Lps));
        for (a, b) in am.iter().flatten().zip(bm.iter().flatten()) {
            assert!((a - b).abs() < 1e-4, "{ext} affine {am:?} vs {bm:?}");
        }
        assert_eq!(back.metadata().scaling, v.metadata().scaling, "{ext}");
    }
    // 8-bit series into VOL (no geometry in VOL, values exact).
    let mut s8 = axial("2.25.111");
    for s in &mut s8 {
        s.bits_allocated = 8;
        s.bits_stored = 8;
        s.pixels = s.pixels.iter().step_by(2).copied().collect();
    }
    write_series(&dir.path().join("u8"), &s8, &["1", "2", "3", "4", "5"]);
    let v = read_path(&dir.path().join("u8")).unwrap();
    let p = dir.path().join("out.vols");
    write_path(&v, &p, Some(2)).unwrap();
    assert_eq!(read_path(&p).unwrap().data(), v.data());
}

#[test]
fn malformed_files_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let good = Slice::new("2.25.112", 0.0, 1).bytes();
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("truncated", good[..good.len() - 5].to_vec()),
        ("header-cut", good[..200].to_vec()),
        ("lying-length", {
            let mut b = good.clone();
            // the pixel data element's length, near the end
            let at = b
                .windows(4)
                .rposition(|w| w == [0xE0, 0x7F, 0x10, 0x00])
                .unwrap();
            b[at + 8..at + 12].copy_from_slice(&0x7fff_fff0u32.to_le_bytes());
            b
        }),
        ("rows-beyond-data", {
            let mut s = Slice::new("2.25.112", 0.0, 1);
            s.rows = 60000;
            s.bytes()
        }),
        ("frames-beyond-data", {
            let mut s = Slice::new("2.25.112", 0.0, 1);
            s.legacy_frames = Some(2_000_000_000);
            s.bytes()
        }),
    ];
    for (name, bytes) in cases {
        let p = dir.path().join(format!("{name}.dcm"));
        std::fs::write(&p, &bytes).unwrap();
        let e = read_path(&p).unwrap_err().to_string();
        assert!(!e.contains('\n') && e.contains(name), "{name}: {e}");
        let e = dicom::read_memory(&[(name.to_string(), bytes)])
            .unwrap_err()
            .to_string();
        assert!(!e.is_empty());
    }
}

/// Inputs the fuzz target `dicom_series` found, split as it splits them:
/// each must read or be refused cleanly, never panic nor allocate by a
/// lying header (a panic inside a decoder becomes an error).
#[test]
fn fuzz_regressions_fail_cleanly() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz_regressions/dicom_series");
    for entry in std::fs::read_dir(dir).unwrap() {
        let data = std::fs::read(entry.unwrap().path()).unwrap();
        let files = dicom_fuzz_input::split_files(&data);
        match dicom::read_memory(&files) {
            Ok((v, h)) => assert_eq!(v.dims(), h.stack.dims),
            Err(e) => assert!(!e.to_string().contains('\n'), "{e}"),
        }
    }
}

/// A series spilled to a temporary file (threshold 0) reads the same
/// boxes, geometry and metadata as the series read into memory: shuffled
/// files, varying rescale (applied per slice), an enhanced multi-frame
/// file with frames out of order, and a folder of two series by `#N`.
#[test]
fn spilled_series_read_the_same_boxes() {
    use volstream_format::{Decoded, Spill};
    use volstream_volume::{Box3, VoxelSource};
    let dir = tempfile::tempdir().unwrap();
    let spill = Spill::new(0, dir.path());
    let mut slices = axial("2.25.109");
    slices[2].rescale = Some((2.0, -1000.0));
    let shuffled = dir.path().join("shuffled");
    write_series(&shuffled, &slices, &["e", "b", "d", "a", "c"]);
    let mut s = Slice::new("2.25.110", 0.0, 1);
    s.position = None;
    s.frames = Some(vec![[0.0, 0.0, 4.0], [0.0, 0.0, 0.0], [0.0, 0.0, 2.0]]);
    s.pixels = (0..18u16).flat_map(|v| (v * 10).to_le_bytes()).collect();
    let enhanced = dir.path().join("enh.dcm");
    std::fs::write(&enhanced, s.bytes()).unwrap();
    let two = dir.path().join("two");
    write_series(
        &two,
        &axial("2.25.7777777703"),
        &["a1", "a2", "a3", "a4", "a5"],
    );
    write_series(
        &two,
        &axial("2.25.7777777704"),
        &["b1", "b2", "b3", "b4", "b5"],
    );
    let second = Path::new(&format!("{}#2", two.display())).to_path_buf();
    for path in [&shuffled, &enhanced, &second] {
        let whole = read_path(path).unwrap();
        let Decoded::Spilled(source) = dicom::open(path, &spill).unwrap() else {
            panic!("{}: not spilled", path.display());
        };
        assert_eq!(source.dims(), whole.dims());
        assert_eq!(source.voxel(), whole.voxel());
        assert_eq!(source.spacing(), whole.spacing());
        assert_eq!(source.origin(), whole.origin());
        let d = whole.dims();
        for b in [
            d.full_box(),
            Box3::new([1, 0, 1], [d.x, 1, d.z]),
            Box3::new([0, 1, d.z - 1], [2, 2, d.z]),
        ] {
            assert_eq!(
                source.read_box(&b).unwrap(),
                whole.crop(&b).unwrap(),
                "{b:?}"
            );
        }
        // Below the threshold the series is decoded into memory.
        let kept = dicom::open(path, &Spill::default()).unwrap();
        assert!(matches!(kept, Decoded::Memory(ref v) if *v == whole));
    }
    // Only the series' files were written: the spill file has no name.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 3);
}
