//! Every file of the shared data folder (`VOLSTREAM_SHARED_DATA`, else
//! `../shared/data` beside the repository), checked against what the file
//! itself says, read here independently of volstream's readers: NIfTI
//! header fields and the raw voxel bytes after `vox_offset`; DICOM pixel
//! data, ImagePositionPatient and PixelSpacing through dicom-object. Each
//! volume then converts to NIfTI, NRRD (and VOL where it fits) and back
//! without loss. Skipped with a note when the folder is absent.

mod common;

use dicom_dictionary_std::tags;
use std::io::Read;
use std::path::Path;
use volstream_format::{probe_path, read_path, write_path};
use volstream_volume::{Space, Volume, VoxelType};

fn le_i16(h: &[u8], at: usize) -> i16 {
    i16::from_le_bytes([h[at], h[at + 1]])
}
fn le_f32(h: &[u8], at: usize) -> f64 {
    f64::from(f32::from_le_bytes([h[at], h[at + 1], h[at + 2], h[at + 3]]))
}

fn check_nifti(path: &Path) {
    let mut bytes = Vec::new();
    let f = std::fs::File::open(path).unwrap();
    if path.to_string_lossy().ends_with(".gz") {
        flate2::read::MultiGzDecoder::new(f)
            .read_to_end(&mut bytes)
            .unwrap();
    } else {
        std::io::BufReader::new(f).read_to_end(&mut bytes).unwrap();
    }
    assert_eq!(i32::from_le_bytes(bytes[0..4].try_into().unwrap()), 348);
    let dims: Vec<usize> = (1..4)
        .map(|i| le_i16(&bytes, 40 + 2 * i) as usize)
        .collect();
    let datatype = le_i16(&bytes, 70);
    let pixdim: Vec<f64> = (1..4).map(|i| le_f32(&bytes, 76 + 4 * i)).collect();
    let vox_offset = le_f32(&bytes, 108) as usize;
    let slope = le_f32(&bytes, 112);
    let voxel = match datatype {
        2 => VoxelType::U8,
        4 => VoxelType::I16,
        512 => VoxelType::U16,
        16 => VoxelType::F32,
        other => panic!(
            "{}: datatype {other} not covered by this test",
            path.display()
        ),
    };
    let n = dims.iter().product::<usize>() * voxel.bytes_per_voxel();
    let v = read_path(path).unwrap();
    let name = path.display();
    assert_eq!(v.dims().to_array().to_vec(), dims, "{name}");
    assert_eq!(v.voxel(), voxel, "{name}");
    assert_eq!(
        v.data(),
        &bytes[vox_offset..vox_offset + n],
        "{name}: voxels"
    );
    assert_eq!(v.spacing().unwrap().to_vec(), pixdim, "{name}: spacing");
    let info = probe_path(path, None).unwrap();
    if slope != 0.0 && slope != 1.0 {
        assert_eq!(info.scaling.unwrap().0, slope, "{name}: scl_slope kept");
    }
    round_trips(&v, &path.file_name().unwrap().to_string_lossy());
}

fn check_dicom(dir: &Path) {
    let mut slices = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let p = entry.unwrap().path();
        let obj = dicom_object::open_file(&p).unwrap();
        let ipp = obj
            .element(tags::IMAGE_POSITION_PATIENT)
            .unwrap()
            .to_multi_float64()
            .unwrap();
        let ps = obj
            .element(tags::PIXEL_SPACING)
            .unwrap()
            .to_multi_float64()
            .unwrap();
        let px = obj
            .element(tags::PIXEL_DATA)
            .unwrap()
            .to_bytes()
            .unwrap()
            .into_owned();
        slices.push((ipp, ps, px));
    }
    // These slices are axial (ImageOrientationPatient ~ identity): z sorts them.
    slices.sort_by(|a, b| a.0[2].total_cmp(&b.0[2]));
    let v = read_path(dir).unwrap();
    let name = dir.display();
    assert_eq!(v.dims().z, slices.len(), "{name}");
    let plane = v.dims().x * v.dims().y * 2;
    for (z, s) in slices.iter().enumerate() {
        assert_eq!(
            &v.data()[z * plane..(z + 1) * plane],
            &s.2[..plane],
            "{name}: slice {z}"
        );
    }
    let dz = (slices[1].0[2] - slices[0].0[2]).abs();
    let sp = v.spacing().unwrap();
    assert_eq!(
        [sp[0], sp[1]],
        [slices[0].1[1], slices[0].1[0]],
        "{name}: pixel spacing"
    );
    assert!(
        (sp[2] - dz).abs() < 1e-6,
        "{name}: slice spacing {} vs {dz}",
        sp[2]
    );
    assert_eq!(v.origin().unwrap().to_vec(), slices[0].0, "{name}: origin");
    round_trips(&v, &dir.file_name().unwrap().to_string_lossy());
}

fn round_trips(v: &Volume, name: &str) {
    let dir = tempfile::tempdir().unwrap();
    let mut exts = vec!["nii.gz", "nrrd", "nhdr"];
    if v.voxel() == VoxelType::U8 {
        exts.push("vols");
    }
    for ext in exts {
        let p = dir.path().join(format!("x.{ext}"));
        write_path(v, &p, None).unwrap();
        let back = read_path(&p).unwrap();
        assert_eq!(back.data(), v.data(), "{name} via {ext}");
        if ext != "vols" {
            assert_eq!(
                back.spacing().map(|s| s.map(|x| x as f32)),
                v.spacing().map(|s| s.map(|x| x as f32)),
                "{name} via {ext}"
            );
            let (a, b) = (back.affine(Space::Ras), v.affine(Space::Ras));
            for (x, y) in a.iter().flatten().zip(b.iter().flatten()) {
                assert!((x - y).abs() < 1e-3, "{name} via {ext}: {a:?} vs {b:?}");
            }
            assert_eq!(
                back.metadata().scaling.map(|s| s.slope as f32),
                v.metadata().scaling.map(|s| s.slope as f32)
            );
        }
    }
}

#[test]
fn every_shared_file_matches_what_it_says() {
    let Some(dir) = common::shared_data() else {
        return;
    };
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let p = entry.unwrap().path();
        let name = p.to_string_lossy().to_string();
        if name.ends_with(".nii") || name.ends_with(".nii.gz") {
            check_nifti(&p);
            n += 1;
        } else if p.is_dir() {
            check_dicom(&p);
            n += 1;
        }
    }
    assert!(n >= 1);
    eprintln!("checked {n} shared inputs");
}
