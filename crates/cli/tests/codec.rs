//! `encode`, `decode`, `verify` and `info STORE` through the real binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_volstream"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "volstream {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn sample(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data/samples")
        .join(name)
}

#[test]
fn encode_decode_verify_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let src = sample("ct_chest_lidc2_vtkjs_256x256x133_uint8.nii.gz");
    let store = dir.path().join("chest.store");
    ok(&["encode", s(&src), "-o", s(&store)]);
    let info: serde_json::Value =
        serde_json::from_str(&ok(&["info", s(&store), "--json"])).unwrap();
    assert_eq!(info["format"], "store");
    assert_eq!(info["dims"], serde_json::json!([256, 256, 133]));
    assert_eq!(info["levels"], 2, "256 -> 128 -> 64");
    assert_eq!(info["brick"], 32);
    let per_level: Vec<u64> = serde_json::from_value(info["bytes_per_level"].clone()).unwrap();
    let compressed = info["compressed_bytes"].as_u64().unwrap();
    assert_eq!(per_level.iter().sum::<u64>(), compressed);
    assert_eq!(info["original_bytes"], 256 * 256 * 133);
    assert!(compressed < 256 * 256 * 133 / 3, "compresses: {compressed}");

    // Whole decode equals the source.
    let raw = dir.path().join("orig.raw");
    ok(&["convert", s(&src), s(&raw)]);
    let out = dir.path().join("out.raw");
    ok(&["decode", s(&store), "-o", s(&out)]);
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&raw).unwrap());

    // Level-T decodes have ceil(n / 2^T) voxels per axis; an ROI at level T
    // is the crop of the level-T volume (floor start, ceil end).
    let l1 = dir.path().join("l1.nii");
    ok(&["decode", s(&store), "-o", s(&l1), "--level", "1"]);
    let i: serde_json::Value = serde_json::from_str(&ok(&["info", s(&l1), "--json"])).unwrap();
    assert_eq!(i["dims"], serde_json::json!([128, 128, 67]));
    let roi1 = dir.path().join("roi1.raw");
    ok(&[
        "decode",
        s(&store),
        "-o",
        s(&roi1),
        "--level",
        "1",
        "--roi",
        "11,20,5,100,61,133",
    ]);
    let crop1 = dir.path().join("crop1.raw");
    ok(&[
        "extract",
        s(&l1),
        "--roi",
        "5,10,2,50,31,67",
        "-o",
        s(&crop1),
    ]);
    assert_eq!(
        std::fs::read(&roi1).unwrap(),
        std::fs::read(&crop1).unwrap()
    );
    let roi0 = dir.path().join("roi0.raw");
    ok(&[
        "decode",
        s(&store),
        "-o",
        s(&roi0),
        "--roi",
        "11,20,5,100,61,133",
    ]);
    let crop0 = dir.path().join("crop0.raw");
    ok(&[
        "extract",
        s(&src),
        "--roi",
        "11,20,5,100,61,133",
        "-o",
        s(&crop0),
    ]);
    assert_eq!(
        std::fs::read(&roi0).unwrap(),
        std::fs::read(&crop0).unwrap()
    );
    assert_eq!(
        run(&["decode", s(&store), "-o", s(&out), "--level", "3"])
            .status
            .code(),
        Some(2)
    );

    // verify: clean store passes; any flipped byte is found and named.
    assert!(ok(&["verify", s(&store)]).contains("ok"));
    let packets = store.join("packets.bin");
    let pristine = std::fs::read(&packets).unwrap();
    for at in [
        0usize,
        7,
        pristine.len() / 3,
        pristine.len() / 2 + 5,
        pristine.len() - 1,
    ] {
        let mut bad = pristine.clone();
        bad[at] ^= 0x5a;
        std::fs::write(&packets, &bad).unwrap();
        let r = run(&["verify", s(&store)]);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "byte {at}: {err}");
        assert!(err.contains("packet") && err.lines().count() == 1, "{err}");
        let d = run(&["decode", s(&store), "-o", s(&dir.path().join("bad.raw"))]);
        assert_eq!(
            d.status.code(),
            Some(2),
            "decode of a damaged store fails cleanly"
        );
        // Written slab by slab, a failed decode leaves no partial output.
        assert!(!dir.path().join("bad.raw").exists());
        let stray = std::fs::read_dir(dir.path())
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .ends_with(".tmp")
            })
            .count();
        assert_eq!(stray, 0, "byte {at}: a temporary file is left");
    }
    std::fs::write(&packets, &pristine).unwrap();
    // A damaged manifest is refused.
    let manifest = store.join("manifest.json");
    let text = std::fs::read_to_string(&manifest).unwrap();
    std::fs::write(&manifest, text.replacen("\"levels\":2", "\"levels\":9", 1)).unwrap();
    assert_eq!(run(&["verify", s(&store)]).status.code(), Some(2));
    std::fs::write(&manifest, &text[..text.len() / 2]).unwrap();
    assert_eq!(run(&["info", s(&store), "--json"]).status.code(), Some(2));
}

/// The overview of a 512x512x200 CT-like volume costs at most 1 % of its
/// raw bytes (the chest CT upsampled, as 16-bit).
#[test]
fn overview_of_a_large_ct_is_under_one_percent() {
    let dir = tempfile::tempdir().unwrap();
    let src = sample("ct_chest_lidc2_vtkjs_256x256x133_uint8.nii.gz");
    let raw = dir.path().join("chest.raw");
    ok(&["convert", s(&src), s(&raw)]);
    let small = std::fs::read(&raw).unwrap();
    let (nx, ny, nz) = (512usize, 512usize, 200usize);
    let mut big = Vec::with_capacity(nx * ny * nz * 2);
    for z in 0..nz {
        let sz = (z * 133 / nz).min(132);
        for y in 0..ny {
            for x in 0..nx {
                // Bilinear in-plane upsampling, plus sensor-like noise.
                let fx = x as f64 / 2.0;
                let fy = y as f64 / 2.0;
                let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
                let (x1, y1) = ((x0 + 1).min(255), (y0 + 1).min(255));
                let (tx, ty) = (fx - x0 as f64, fy - y0 as f64);
                let v = |xx: usize, yy: usize| f64::from(small[(sz * 256 + yy) * 256 + xx]);
                let val = (1.0 - ty) * ((1.0 - tx) * v(x0, y0) + tx * v(x1, y0))
                    + ty * ((1.0 - tx) * v(x0, y1) + tx * v(x1, y1));
                let noise = ((x * 7919 + y * 104729 + z * 1299709) % 17) as f64 - 8.0;
                let hu = (val * 8.0 - 1024.0 + noise) as i16;
                big.extend_from_slice(&hu.to_le_bytes());
            }
        }
    }
    let big_path = dir.path().join("big.raw");
    std::fs::write(&big_path, &big).unwrap();
    let store = dir.path().join("big.store");
    ok(&[
        "encode",
        s(&big_path),
        "-o",
        s(&store),
        "--dims",
        "512,512,200",
        "--type",
        "i16",
    ]);
    let info: serde_json::Value =
        serde_json::from_str(&ok(&["info", s(&store), "--json"])).unwrap();
    let levels = info["levels"].as_u64().unwrap() as usize;
    let per_level: Vec<u64> = serde_json::from_value(info["bytes_per_level"].clone()).unwrap();
    let overview = per_level[levels];
    let original = info["original_bytes"].as_u64().unwrap();
    assert_eq!(original, (nx * ny * nz * 2) as u64);
    assert!(
        overview * 100 <= original,
        "overview {overview} bytes of {original}"
    );
    // And the store decodes back exactly.
    let back = dir.path().join("back.raw");
    ok(&["decode", s(&store), "-o", s(&back)]);
    assert!(std::fs::read(&back).unwrap() == big, "lossless");
}

/// Every integer voxel type encodes and decodes bit for bit through the
/// binary, with each `--codec`; the store's `info` names the type.
#[test]
fn every_integer_type_round_trips_with_every_codec() {
    let dir = tempfile::tempdir().unwrap();
    let (x, y, z) = (23usize, 17usize, 11usize);
    for (ty, bytes) in [("i8", 1usize), ("u32", 4), ("i32", 4), ("u16", 2)] {
        // A smooth field plus noise, spanning negative and large values.
        let mut rng = 0x2545_f491_4f6c_dd1du64;
        let mut data = Vec::new();
        for i in 0..x * y * z {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            let v = (i as i64 % 97) * 1_000_003 - 40_000_000 + (rng % 7) as i64;
            data.extend_from_slice(&v.to_le_bytes()[..bytes]);
        }
        let raw = dir.path().join(format!("{ty}.raw"));
        std::fs::write(&raw, &data).unwrap();
        let dims = format!("{x},{y},{z}");
        for codec in ["smallest", "context", "zstd", "fast"] {
            let store = dir.path().join(format!("{ty}-{codec}.store"));
            ok(&[
                "encode",
                s(&raw),
                "--dims",
                &dims,
                "--type",
                ty,
                "--codec",
                codec,
                "-o",
                s(&store),
            ]);
            let info: serde_json::Value =
                serde_json::from_str(&ok(&["info", s(&store), "--json"])).unwrap();
            assert_eq!(info["voxel"], ty, "{info}");
            let back = dir.path().join(format!("{ty}-{codec}.raw"));
            ok(&["decode", s(&store), "-o", s(&back)]);
            assert_eq!(std::fs::read(&back).unwrap(), data, "{ty} {codec}");
            ok(&["verify", s(&store)]);
        }
    }
    // Floats are refused with a one-line error naming the type.
    let f = dir.path().join("f.raw");
    std::fs::write(&f, vec![0u8; 4 * 8]).unwrap();
    let out = run(&[
        "encode",
        s(&f),
        "--dims",
        "2,2,2",
        "--type",
        "f32",
        "-o",
        s(&dir.path().join("f.store")),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("f32") && err.lines().count() == 1, "{err}");
    assert!(!dir.path().join("f.store").exists());
}

/// The source's axis directions reach the manifest (the viewer orients the
/// patient by them) and survive a decode to NIfTI.
#[test]
fn orientation_reaches_the_manifest_and_decodes() {
    let dir = tempfile::tempdir().unwrap();
    let src = sample("ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let store = dir.path().join("head.store");
    ok(&["encode", s(&src), "-o", s(&store)]);
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(store.join("manifest.json")).unwrap()).unwrap();
    let o = &m["orientation"];
    assert!(matches!(o["space"].as_str(), Some("ras" | "lps")), "{m}");
    let dirs: Vec<Vec<f64>> = serde_json::from_value(o["directions"].clone()).unwrap();
    for d in &dirs {
        let norm = d.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-6, "{dirs:?}");
    }
    let src_info: serde_json::Value =
        serde_json::from_str(&ok(&["info", s(&src), "--json"])).unwrap();
    let back = dir.path().join("back.nii.gz");
    ok(&["decode", s(&store), "-o", s(&back)]);
    let back_info: serde_json::Value =
        serde_json::from_str(&ok(&["info", s(&back), "--json"])).unwrap();
    for key in ["orientation", "spacing", "origin"] {
        assert_eq!(
            src_info[key], back_info[key],
            "{key}: {src_info} vs {back_info}"
        );
    }
}

/// A `.nii` (read box by box with positioned reads) and the same volume as
/// `.nii.gz` and as raw (read whole / box by box) encode to the same store
/// and extract the same box, through the real binary.
#[test]
fn box_by_box_inputs_encode_like_whole_ones() {
    let dir = tempfile::tempdir().unwrap();
    let gz = sample("ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let nii = dir.path().join("head.nii");
    ok(&["convert", s(&gz), s(&nii)]);
    let raw = dir.path().join("head.raw");
    ok(&["convert", s(&gz), s(&raw)]);
    let raw_args = ["--dims", "64,64,93", "--type", "i16"];
    let encode = |input: &Path, name: &str, extra: &[&str]| {
        let store = dir.path().join(name);
        let mut args = vec!["encode", s(input), "-o", s(&store)];
        args.extend_from_slice(extra);
        ok(&args);
        std::fs::read(store.join("packets.bin")).unwrap()
    };
    let from_gz = encode(&gz, "gz.store", &[]);
    assert_eq!(encode(&nii, "nii.store", &[]), from_gz);
    assert_eq!(encode(&raw, "raw.store", &raw_args), from_gz);
    let manifest = |name: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(dir.path().join(name).join("manifest.json")).unwrap())
            .unwrap()
    };
    // Same geometry from the .nii as from the .nii.gz (the raw file has none).
    for field in ["dims", "spacing", "origin", "orientation", "codec_model"] {
        assert_eq!(
            manifest("nii.store")[field],
            manifest("gz.store")[field],
            "{field}"
        );
    }
    let roi = "5,7,11,40,50,60";
    let cut = |input: &Path, name: &str| {
        let out = dir.path().join(name);
        ok(&["extract", s(input), "--roi", roi, "-o", s(&out)]);
        std::fs::read(&out).unwrap()
    };
    assert_eq!(cut(&nii, "a.nii"), cut(&gz, "b.nii"));
}

/// With `VOLSTREAM_SPILL_ABOVE=0` a `.nii.gz` is decompressed into an
/// unnamed temporary file in `TMPDIR` and read box by box: the same store
/// and the same extracted box as read into memory, nothing left in
/// `TMPDIR`; a threshold that is not a size is refused by name.
#[test]
fn spilled_inputs_encode_like_whole_ones() {
    let dir = tempfile::tempdir().unwrap();
    let spill_dir = dir.path().join("tmp");
    std::fs::create_dir(&spill_dir).unwrap();
    let gz = sample("ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let with_spill = |args: &[&str], above: &str| {
        Command::new(env!("CARGO_BIN_EXE_volstream"))
            .args(args)
            .env("VOLSTREAM_SPILL_ABOVE", above)
            .env("TMPDIR", &spill_dir)
            .output()
            .unwrap()
    };
    let whole = dir.path().join("whole.store");
    ok(&["encode", s(&gz), "-o", s(&whole)]);
    let spilled = dir.path().join("spilled.store");
    let out = with_spill(&["encode", s(&gz), "-o", s(&spilled)], "0");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    // The temporary file is said, with its size and folder.
    assert!(
        err.contains("note: decoding")
            && err.contains("into a temporary file of 0.8 MB in")
            && err.contains(s(&spill_dir)),
        "{err}"
    );
    let kept = dir.path().join("kept.store");
    let out = with_spill(&["encode", s(&gz), "-o", s(&kept)], "2M");
    assert!(!String::from_utf8_lossy(&out.stderr).contains("temporary file"));
    for file in ["packets.bin", "manifest.json"] {
        assert_eq!(
            std::fs::read(spilled.join(file)).unwrap(),
            std::fs::read(whole.join(file)).unwrap(),
            "{file}"
        );
    }
    let roi = "3,9,2,50,60,70";
    let a = dir.path().join("a.nii");
    let b = dir.path().join("b.nii");
    ok(&["extract", s(&gz), "--roi", roi, "-o", s(&a)]);
    let out = with_spill(&["extract", s(&gz), "--roi", roi, "-o", s(&b)], "0K");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert_eq!(std::fs::read_dir(&spill_dir).unwrap().count(), 0);
    let out = with_spill(&["encode", s(&gz), "-o", s(&dir.path().join("x"))], "lots");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("VOLSTREAM_SPILL_ABOVE=lots: not a size"),
        "{err}"
    );
}

/// `volstream oblique`: an axis-aligned plane with unit steps is the
/// file's slice, PNG for PNG; a tilted one (negative coordinates included)
/// is a picture of the size asked for; bad options are usage errors.
#[test]
fn oblique_planes_of_a_store() {
    let dir = tempfile::tempdir().unwrap();
    let src = sample("ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let store = dir.path().join("head.store");
    ok(&["encode", s(&src), "-o", s(&store)]);
    let a = dir.path().join("a.png");
    let b = dir.path().join("b.png");
    ok(&[
        "oblique",
        s(&store),
        "--origin",
        "0,0,46",
        "--u",
        "1,0,0",
        "--v",
        "0,1,0",
        "--size",
        "64,64",
        "-o",
        s(&a),
    ]);
    ok(&[
        "slice",
        s(&src),
        "--axis",
        "z",
        "--index",
        "46",
        "-o",
        s(&b),
    ]);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    ok(&[
        "oblique",
        s(&store),
        "--origin",
        "-5,3.5,10",
        "--u",
        "0.8,0.3,0.45",
        "--v",
        "-0.2,0.7,0.6",
        "--size",
        "90,70",
        "--interp",
        "nearest",
        "--window",
        "0,2000",
        "-o",
        s(&a),
    ]);
    let png = std::fs::read(&a).unwrap();
    assert_eq!(
        &png[16..24],
        &[0, 0, 0, 90, 0, 0, 0, 70],
        "IHDR width and height"
    );
    for (args, what) in [
        (vec!["--size", "0,4"], "--size"),
        (vec!["--size", "4,4", "--interp", "cubic"], "--interp"),
        (vec!["--size", "4,4", "--level", "9"], "level"),
    ] {
        let mut all = vec![
            "oblique",
            s(&store),
            "--origin",
            "0,0,0",
            "--u",
            "1,0,0",
            "--v",
            "0,1,0",
        ];
        all.extend(args);
        all.extend(["-o", s(&b)]);
        let out = run(&all);
        assert_eq!(out.status.code(), Some(2), "{all:?}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(what),
            "{all:?}"
        );
    }
}

/// `--zstd-level` trades store size for encoding time, losslessly either
/// way; levels outside 1-22 are refused before anything is written.
#[test]
fn a_lower_zstd_level_is_lossless_and_larger() {
    let dir = tempfile::tempdir().unwrap();
    let src = sample("ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let raw = dir.path().join("orig.raw");
    ok(&["convert", s(&src), s(&raw)]);
    let mut sizes = Vec::new();
    for level in ["1", "19"] {
        let store = dir.path().join(format!("l{level}.store"));
        ok(&[
            "encode",
            s(&src),
            "--codec",
            "fast",
            "--zstd-level",
            level,
            "-o",
            s(&store),
        ]);
        let out = dir.path().join(format!("l{level}.raw"));
        ok(&["decode", s(&store), "-o", s(&out)]);
        assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&raw).unwrap());
        let info: serde_json::Value =
            serde_json::from_str(&ok(&["info", s(&store), "--json"])).unwrap();
        sizes.push(info["compressed_bytes"].as_u64().unwrap());
    }
    assert!(
        sizes[0] > sizes[1],
        "level 1 {} vs 19 {}",
        sizes[0],
        sizes[1]
    );
    for bad in ["0", "23", "x"] {
        let store = dir.path().join("bad.store");
        let out = run(&["encode", s(&src), "--zstd-level", bad, "-o", s(&store)]);
        assert!(!out.status.success(), "--zstd-level {bad}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--zstd-level"), "{err}");
        assert!(!store.exists());
    }
}
