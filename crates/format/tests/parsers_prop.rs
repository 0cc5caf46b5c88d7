//! Property tests of the NRRD, NIfTI-2, DICOM and TIFF readers: random
//! volumes round-trip exactly, and arbitrary bytes never panic.

mod common;

use proptest::prelude::*;
use volstream_format::{dicom, nifti, nrrd, read_path, write_path};
use volstream_volume::{Dims, Metadata, Orientation, Scaling, Space, Volume, VoxelType};

fn volume(dims: Dims, voxel: VoxelType, seed: u64) -> Volume {
    let n = dims.byte_len(voxel).unwrap();
    let mut s = seed | 1;
    let mut data: Vec<u8> = (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 24) as u8
        })
        .collect();
    if voxel.is_float() {
        let cb = voxel.component_bytes();
        for c in data.chunks_exact_mut(cb) {
            c[cb - 1] &= 0x3f; // finite values
        }
    }
    Volume::new(dims, voxel, data).unwrap()
}

fn rotation(a: f64, b: f64) -> [[f64; 3]; 3] {
    let (ca, sa, cb, sb) = (a.cos(), a.sin(), b.cos(), b.sin());
    // Rz(a) * Rx(b), columns as directions
    let m = [
        [ca, -sa * cb, sa * sb],
        [sa, ca * cb, -ca * sb],
        [0.0, sb, cb],
    ];
    std::array::from_fn(|c| [m[0][c], m[1][c], m[2][c]])
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn nrrd_round_trips_any_type_and_geometry(
        x in 1usize..7, y in 1usize..7, z in 1usize..7, t in 0usize..10,
        a in -3.2f64..3.2, b in -3.2f64..3.2, lps in any::<bool>(), detached in any::<bool>(),
        sx in 0.1f64..5.0, sz in 0.1f64..5.0, ox in -500.0f64..500.0, seed in any::<u64>(),
        slope in prop::option::of(0.5f64..4.0)) {
        let voxel = VoxelType::ALL[t];
        let v = volume(Dims::new(x, y, z), voxel, seed)
            .with_spacing(Some([sx, sx * 1.5, sz]))
            .with_origin(Some([ox, -ox / 3.0, 12.5]))
            .with_metadata(Metadata {
                orientation: Some(Orientation {
                    space: if lps { Space::Lps } else { Space::Ras },
                    directions: rotation(a, b),
                }),
                scaling: slope.map(|slope| Scaling { slope, inter: -7.25 }),
                ..Metadata::default()
            });
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(if detached { "v.nhdr" } else { "v.nrrd" });
        write_path(&v, &p, None).unwrap();
        let back = read_path(&p).unwrap();
        prop_assert_eq!(back.data(), v.data());
        prop_assert_eq!(back.voxel(), v.voxel());
        let (s1, s2) = (back.spacing().unwrap(), v.spacing().unwrap());
        for k in 0..3 {
            prop_assert!((s1[k] - s2[k]).abs() < 1e-9 * s2[k].max(1.0));
        }
        let (m1, m2) = (back.affine(Space::Ras), v.affine(Space::Ras));
        for (p, q) in m1.iter().flatten().zip(m2.iter().flatten()) {
            prop_assert!((p - q).abs() < 1e-9, "{:?} vs {:?}", m1, m2);
        }
        prop_assert_eq!(back.metadata().scaling, v.metadata().scaling);
    }

    #[test]
    fn nifti_keeps_geometry_of_any_rotation(
        x in 1usize..6, y in 1usize..6, z in 1usize..6, t in 0usize..10,
        a in -3.2f64..3.2, b in -3.2f64..3.2, flip in any::<bool>(), seed in any::<u64>()) {
        let voxel = VoxelType::ALL[t];
        let mut dirs = rotation(a, b);
        if flip {
            dirs[2] = dirs[2].map(|v| -v);
        }
        let v = volume(Dims::new(x, y, z), voxel, seed)
            .with_spacing(Some([0.5, 1.5, 2.25]))
            .with_origin(Some([10.0, -20.0, 30.0]))
            .with_metadata(Metadata {
                orientation: Some(Orientation { space: Space::Lps, directions: dirs }),
                ..Metadata::default()
            });
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("v.nii");
        nifti::write(&v, &p).unwrap();
        let (back, h) = nifti::read(&p).unwrap();
        prop_assert_eq!(back.data(), v.data());
        let x = h.metadata.nifti.unwrap();
        let want = v.affine(Space::Ras);
        // The sform is exact to f32; the qform's quaternion (b, c, d in
        // f32, a recomputed) loses up to ~sqrt(f32 epsilon) near 180°.
        for (m, tol) in [(x.sform.unwrap(), 1e-4), (x.qform.unwrap(), 2e-3)] {
            for (p, q) in m.iter().flatten().zip(want.iter().flatten()) {
                prop_assert!((p - q).abs() < tol, "{:?} vs {:?}", m, want);
            }
        }
    }

    #[test]
    fn nrrd_header_parser_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let _ = nrrd::parse_header(&bytes);
        let mut b = b"NRRD0004\n".to_vec();
        b.extend_from_slice(&bytes);
        let _ = nrrd::parse_header(&b);
    }

    #[test]
    fn nrrd_field_soup_never_panics(
        fields in proptest::collection::vec(
            (prop::sample::select(vec!["type", "dimension", "sizes", "encoding", "endian",
                "space", "space dimension", "space directions", "space origin", "spacings",
                "kinds", "byte skip", "line skip", "data file"]),
             "[ -~]{0,30}"), 0..12)) {
        let mut text = String::from("NRRD0005\n");
        for (k, v) in &fields {
            text += &format!("{k}: {v}\n");
        }
        text += "\n\0\0\0\0";
        let _ = nrrd::parse_header(text.as_bytes());
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.nrrd");
        std::fs::write(&p, &text).unwrap();
        let _ = nrrd::read(&p);
    }

    #[test]
    fn nifti2_header_parser_never_panics(mut bytes in proptest::collection::vec(any::<u8>(), 530..560)) {
        bytes[0..4].copy_from_slice(&540i32.to_le_bytes());
        if bytes.len() >= 12 {
            bytes[4..12].copy_from_slice(b"n+2\0\r\n\x1a\n");
        }
        let _ = nifti::parse_header(&bytes);
    }

    #[test]
    fn dicom_bytes_never_panic(body in proptest::collection::vec(any::<u8>(), 0..600), cut in 0usize..2000) {
        let mut f = vec![0u8; 128];
        f.extend_from_slice(b"DICM");
        f.extend_from_slice(&body);
        let _ = dicom::read_memory(&[("a".into(), f)]);
        // A valid file cut anywhere, or with a byte flipped, fails cleanly.
        let good = common::Slice::new("2.25.1", 0.0, 1).bytes();
        let k = cut % good.len();
        let _ = dicom::read_memory(&[("b".into(), good[..k].to_vec())]);
        let mut flipped = good.clone();
        flipped[k] ^= 0xA5;
        let _ = dicom::read_memory(&[("c".into(), flipped)]);
    }

    #[test]
    fn assembly_does_not_depend_on_file_order(n in 2usize..8, step in 0.3f64..4.0, seed in any::<u64>(),
                                              a in -3.2f64..3.2) {
        let r = rotation(a, 0.3);
        let normal = {
            let (u, v) = (r[0], r[1]);
            [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]
        };
        let images: Vec<dicom::Image> = (0..n)
            .map(|k| dicom::Image {
                label: format!("f{k}"),
                file: k,
                frame: 0,
                rows: 2,
                columns: 2,
                format: dicom::PixelFormat { samples: 1, bits_allocated: 16, bits_stored: 16, signed: false },
                pixel_spacing: Some([1.0, 1.0]),
                orientation: Some([r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2]]),
                position: Some(normal.map(|c| 5.0 + c * step * k as f64)),
                rescale: None,
                instance: None,
                slice_step: None,
            })
            .collect();
        let s1 = dicom::assemble(&images).unwrap();
        let mut shuffled = images.clone();
        let mut s = seed;
        for i in (1..shuffled.len()).rev() {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            shuffled.swap(i, (s >> 33) as usize % (i + 1));
        }
        let s2 = dicom::assemble(&shuffled).unwrap();
        let labels = |st: &dicom::Stack, im: &[dicom::Image]| -> Vec<String> {
            st.order.iter().map(|&i| im[i].label.clone()).collect()
        };
        prop_assert_eq!(labels(&s1, &images), labels(&s2, &shuffled));
        prop_assert!((s1.spacing[2] - step).abs() < 1e-9);
        // Dropping an inner slice is reported as a gap.
        if n > 3 {
            let mut gap = images.clone();
            gap.remove(1);
            let e = dicom::assemble(&gap).unwrap_err().to_string();
            prop_assert!(e.contains("gap"), "{}", e);
        }
    }

    #[test]
    fn assembly_of_arbitrary_images_never_panics(
        imgs in proptest::collection::vec(
            (1u16..4, 1u16..4, prop::option::of(proptest::array::uniform3(-1e6f64..1e6)),
             prop::option::of(proptest::array::uniform6(-2.0f64..2.0)),
             prop::option::of(proptest::array::uniform2(-1.0f64..3.0)),
             prop::option::of(-5i64..5), prop::sample::select(vec![8u16, 16, 32, 12])),
            0..6)) {
        let images: Vec<dicom::Image> = imgs
            .into_iter()
            .enumerate()
            .map(|(k, (rows, columns, position, orientation, pixel_spacing, instance, bits))| dicom::Image {
                label: format!("f{k}"),
                file: k,
                frame: 0,
                rows,
                columns,
                format: dicom::PixelFormat { samples: 1, bits_allocated: bits, bits_stored: bits.min(16), signed: k % 2 == 0 },
                pixel_spacing,
                orientation,
                position,
                rescale: None,
                instance,
                slice_step: None,
            })
            .collect();
        let _ = dicom::assemble(&images);
    }

    #[test]
    fn tiff_bytes_never_panic(body in proptest::collection::vec(any::<u8>(), 0..300), be in any::<bool>()) {
        let mut b = if be { b"MM\0*".to_vec() } else { b"II*\0".to_vec() };
        b.extend_from_slice(&body);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.tif");
        std::fs::write(&p, &b).unwrap();
        let _ = read_path(&p);
    }
}
