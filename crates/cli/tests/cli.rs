//! Integration tests: the real `volstream` binary on real and generated files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn volstream(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_volstream"))
        .args(args)
        .output()
        .expect("run volstream")
}

fn ok(args: &[&str]) -> String {
    let out = volstream(args);
    assert!(
        out.status.success(),
        "volstream {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn sample(name: &str) -> String {
    repo()
        .join("data/samples")
        .join(name)
        .to_string_lossy()
        .into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn json(args: &[&str]) -> serde_json::Value {
    serde_json::from_str(&ok(args)).expect("valid JSON")
}

/// VOL files from the independent Python writer read voxel for voxel.
#[test]
fn reads_vol_files_from_an_independent_writer() {
    let dir = tempfile::tempdir().unwrap();
    let status = Command::new("python3")
        .arg(repo().join("tests/vol_writer.py"))
        .arg(dir.path())
        .status()
        .expect("python3 runs the independent writer");
    assert!(status.success());
    let mut cases = 0;
    for entry in std::fs::read_dir(dir.path()).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_str().unwrap().to_owned();
        if name.ends_with(".expected.raw") {
            continue;
        }
        let stem = name.split('.').next().unwrap();
        let expected = std::fs::read(dir.path().join(format!("{stem}.expected.raw"))).unwrap();
        let out = dir.path().join(format!("{stem}.out.raw"));
        ok(&["convert", s(&path), s(&out)]);
        assert_eq!(std::fs::read(&out).unwrap(), expected, "{name}");
        let info = json(&["info", s(&path), "--json"]);
        let v2 = stem.contains("v2");
        assert_eq!(info["format"], "vol");
        assert_eq!(info["variant"], if v2 { "v2" } else { "v1" }, "{name}");
        assert_eq!(info["flavor"], path.extension().unwrap().to_str().unwrap());
        assert_eq!(info["chunk"].is_null(), !v2);
        // Writing it back as VOL and reading again is exact, V1 and V2.
        let ext = path.extension().unwrap().to_str().unwrap();
        for chunk in [None, Some("4")] {
            let back = dir.path().join(format!("{stem}.back.{ext}"));
            let mut args = vec!["convert", s(&path), s(&back)];
            if let Some(c) = chunk {
                args.extend(["--chunk", c]);
            }
            ok(&args);
            let raw = dir.path().join(format!("{stem}.back.raw"));
            ok(&["convert", s(&back), s(&raw)]);
            assert_eq!(
                std::fs::read(&raw).unwrap(),
                expected,
                "{name} via {chunk:?}"
            );
        }
        cases += 1;
    }
    assert_eq!(cases, 12);
}

#[test]
fn info_json_has_the_documented_keys() {
    let info = json(&[
        "info",
        &sample("ct_head_headsq_vtkjs_64x64x93_int16.nii.gz"),
        "--json",
    ]);
    assert_eq!(info["format"], "nifti");
    assert!(info["variant"].is_null() && info["flavor"].is_null() && info["chunk"].is_null());
    assert_eq!(info["dims"], serde_json::json!([64, 64, 93]));
    assert_eq!(info["voxel"], "i16");
    assert_eq!(
        info["spacing"],
        serde_json::json!([3.2f32 as f64, 3.2f32 as f64, 1.5])
    );
}

#[test]
fn nifti_vol_nifti_round_trip_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let src = sample("ct_chest_lidc2_vtkjs_256x256x133_uint8.nii.gz");
    let raw0 = dir.path().join("orig.raw");
    ok(&["convert", &src, s(&raw0)]);
    for (name, chunk) in [("v1.vols", None), ("v2.vols", Some("32"))] {
        let vol = dir.path().join(name);
        let mut args = vec!["convert", src.as_str(), s(&vol)];
        if let Some(c) = chunk {
            args.extend(["--chunk", c]);
        }
        ok(&args);
        let info = json(&["info", s(&vol), "--json"]);
        assert_eq!(info["dims"], serde_json::json!([256, 256, 133]));
        if chunk.is_some() {
            assert_eq!(info["chunk"], serde_json::json!([32, 32, 32]));
        }
        for nii in ["back.nii", "back.nii.gz"] {
            let nii = dir.path().join(nii);
            ok(&["convert", s(&vol), s(&nii)]);
            let raw = dir.path().join("back.raw");
            ok(&["convert", s(&nii), s(&raw)]);
            assert_eq!(
                std::fs::read(&raw).unwrap(),
                std::fs::read(&raw0).unwrap(),
                "{name}"
            );
        }
    }
}

#[test]
fn lossy_conversion_is_refused_unless_windowed() {
    let dir = tempfile::tempdir().unwrap();
    let src = sample("ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let out = dir.path().join("head.vols");
    let refused = volstream(&["convert", &src, s(&out)]);
    assert_eq!(refused.status.code(), Some(2));
    let msg = String::from_utf8_lossy(&refused.stderr);
    assert!(
        msg.contains("--window") && msg.contains("i16") && msg.lines().count() == 1,
        "{msg}"
    );
    assert!(!out.exists(), "nothing written on refusal");
    ok(&["convert", &src, s(&out), "--window", "0,4000"]);
    let info = json(&["info", s(&out), "--json"]);
    assert_eq!(info["voxel"], "u8");
    // The i16 volume round-trips exactly through NIfTI and raw.
    let nii = dir.path().join("head.nii");
    ok(&["convert", &src, s(&nii)]);
    let a = dir.path().join("a.raw");
    let b = dir.path().join("b.raw");
    ok(&["convert", &src, s(&a)]);
    ok(&["convert", s(&nii), s(&b)]);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    // And the raw reads back with explicit dims and type.
    let c = dir.path().join("c.nii");
    ok(&[
        "convert",
        s(&a),
        s(&c),
        "--dims",
        "64,64,93",
        "--type",
        "i16",
    ]);
    let d = dir.path().join("d.raw");
    ok(&["convert", s(&c), s(&d)]);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&d).unwrap());
}

fn read_png(path: &Path) -> (png::OutputInfo, Vec<u8>) {
    let mut r = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()))
        .read_info()
        .unwrap();
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info, buf)
}

#[test]
fn slices_match_the_voxels() {
    let dir = tempfile::tempdir().unwrap();
    let src = sample("ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let raw = dir.path().join("head.raw");
    ok(&["convert", &src, s(&raw)]);
    let voxels: Vec<u16> = std::fs::read(&raw)
        .unwrap()
        .chunks(2)
        .map(|c| i16::from_le_bytes([c[0], c[1]]).max(0) as u16)
        .collect();
    let at = |x: usize, y: usize, z: usize| voxels[(z * 64 + y) * 64 + x];
    for (axis, index, w, h) in [("x", 10, 64, 93), ("y", 63, 64, 93), ("z", 92, 64, 64)] {
        let png_path = dir.path().join(format!("{axis}.png"));
        ok(&[
            "slice",
            &src,
            "--axis",
            axis,
            "--index",
            &index.to_string(),
            "-o",
            s(&png_path),
        ]);
        let (info, px) = read_png(&png_path);
        assert_eq!((info.width as usize, info.height as usize), (w, h));
        assert_eq!(info.bit_depth, png::BitDepth::Sixteen);
        for (col, row) in [(0, 0), (w / 2, h / 3), (w - 1, h - 1)] {
            let got = u16::from_be_bytes([px[(row * w + col) * 2], px[(row * w + col) * 2 + 1]]);
            let want = match axis {
                "x" => at(index, col, row),
                "y" => at(col, index, row),
                _ => at(col, row, index),
            };
            assert_eq!(got, want, "{axis} {col},{row}");
        }
    }
    let bad = volstream(&[
        "slice",
        &src,
        "--axis",
        "z",
        "--index",
        "93",
        "-o",
        s(&dir.path().join("n.png")),
    ]);
    assert_eq!(bad.status.code(), Some(2));
    // A V2 file slices from the chunks, u8 gives 8-bit grey.
    let v2 = dir.path().join("head.vols");
    ok(&[
        "convert",
        &src,
        s(&v2),
        "--window",
        "0,4000",
        "--chunk",
        "16",
    ]);
    let p = dir.path().join("v2.png");
    ok(&["slice", s(&v2), "--axis", "y", "--index", "5", "-o", s(&p)]);
    let (info, _) = read_png(&p);
    assert_eq!(
        (info.bit_depth, info.color_type),
        (png::BitDepth::Eight, png::ColorType::Grayscale)
    );
}

#[test]
fn extract_cuts_the_half_open_box() {
    let dir = tempfile::tempdir().unwrap();
    let src = sample("ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let raw = dir.path().join("head.raw");
    ok(&["convert", &src, s(&raw)]);
    let all = std::fs::read(&raw).unwrap();
    let out = dir.path().join("cut.raw");
    ok(&["extract", &src, "--roi", "3,5,7,20,9,8", "-o", s(&out)]);
    let cut = std::fs::read(&out).unwrap();
    let mut want = Vec::new();
    for y in 5..9 {
        let start = ((7 * 64 + y) * 64 + 3) * 2;
        want.extend_from_slice(&all[start..start + 17 * 2]);
    }
    assert_eq!(cut, want);
    for bad in ["3,5,7,3,9,8", "0,0,0,65,1,1", "1,2,3", "a,b,c,d,e,f"] {
        let r = volstream(&["extract", &src, "--roi", bad, "-o", s(&out)]);
        assert_eq!(r.status.code(), Some(2), "{bad}");
    }
}

#[test]
fn bad_inputs_fail_cleanly() {
    let corpus = repo().join("tests/bad-input");
    let dir = tempfile::tempdir().unwrap();
    let mut n = 0;
    for entry in std::fs::read_dir(&corpus).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_str().unwrap().to_owned();
        for args in [
            vec!["info", s(&path), "--json"],
            vec!["convert", s(&path), s(&dir.path().join("out.nii"))],
            vec![
                "slice",
                s(&path),
                "--axis",
                "z",
                "--index",
                "0",
                "-o",
                s(&dir.path().join("o.png")),
            ],
        ] {
            let out = volstream(&args);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{name} {args:?}: {err}");
            assert_eq!(err.lines().count(), 1, "{name}: one line: {err}");
            assert!(err.contains(&name), "{name}: names the file: {err}");
        }
        // With every volume spilled to a temporary file: the same one line,
        // and nothing left in TMPDIR.
        let out = Command::new(env!("CARGO_BIN_EXE_volstream"))
            .args(["extract", s(&path), "--roi", "0,0,0,1,1,1", "-o"])
            .arg(dir.path().join("x.raw"))
            .env("VOLSTREAM_SPILL_ABOVE", "0")
            .env("TMPDIR", dir.path())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name} spilled: {err}");
        assert_eq!(err.lines().count(), 1, "{name} spilled: one line: {err}");
        assert!(!dir.path().join("out.nii").exists() && !dir.path().join("o.png").exists());
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            0,
            "{name}: no partial output"
        );
        n += 1;
    }
    assert!(n >= 40, "corpus has {n} files");
}

#[test]
fn usage_errors_exit_two() {
    assert_eq!(volstream(&["info"]).status.code(), Some(2));
    assert_eq!(
        volstream(&["info", "/nonexistent/file.nii"]).status.code(),
        Some(2)
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.txt");
    let r = volstream(&[
        "convert",
        &sample("ct_head_headsq_vtkjs_64x64x93_int16.nii.gz"),
        s(&out),
    ]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains(".vols"));
}

/// `volstream info FILE | head` must not panic when the reader goes away:
/// the pipe is closed before volstream writes, and it exits quietly.
#[test]
fn a_closed_stdout_pipe_is_not_a_crash() {
    let bin = env!("CARGO_BIN_EXE_volstream");
    let file = sample("ct_head_headsq_vtkjs_64x64x93_int16.nii.gz");
    let script = format!("(sleep 0.3; '{bin}' info '{file}' 2>&1 >&3 | cat >&2) 3>&1 | true");
    let out = Command::new("sh").arg("-c").arg(&script).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked") && !err.contains("error"), "{err}");
}

/// `convert` and `extract` write NIfTI, NRRD and raw slab by slab (a
/// volume of several slabs here: 40 MiB of u16, 16 MiB a slab, and two
/// slabs of its windowed u8), to the
/// same bytes as the whole-volume path gives, `--window` included, and
/// leave nothing but the output behind.
#[test]
fn conversions_in_slabs_equal_the_whole_volume() {
    let dir = tempfile::tempdir().unwrap();
    let (nx, ny, nz) = (512usize, 512usize, 80usize);
    let mut raw = Vec::with_capacity(nx * ny * nz * 2);
    for i in 0..nx * ny * nz {
        let v = ((i % nx) * 3 + (i / nx % ny) * 5 + (i / (nx * ny)) * 97) % 4096;
        raw.extend_from_slice(&(v as u16).to_le_bytes());
    }
    let src = dir.path().join("src.raw");
    std::fs::write(&src, &raw).unwrap();
    let layout = [
        "--dims",
        "512,512,80",
        "--type",
        "u16",
        "--endian",
        "little",
    ];
    let convert = |from: &Path, to: &Path, extra: &[&str]| {
        let mut args = vec!["convert", s(from), s(to)];
        args.extend_from_slice(extra);
        ok(&args);
    };
    for ext in ["nii", "nii.gz", "nrrd", "nhdr"] {
        let out = dir.path().join(format!("v.{ext}"));
        convert(&src, &out, &layout);
        let back = dir
            .path()
            .join(format!("back-{}.raw", ext.replace('.', "-")));
        convert(&out, &back, &[]);
        assert!(std::fs::read(&back).unwrap() == raw, "{ext} round trip");
    }
    // A box of it, in slabs, equals the same box cut from the whole.
    let part = dir.path().join("part.raw");
    let mut args = vec![
        "extract",
        s(&src),
        "--roi",
        "7,0,3,500,512,79",
        "-o",
        s(&part),
    ];
    args.extend_from_slice(&layout);
    ok(&args);
    let mut want = Vec::new();
    for z in 3..79 {
        for y in 0..512 {
            let row = (z * ny + y) * nx;
            want.extend_from_slice(&raw[(row + 7) * 2..(row + 500) * 2]);
        }
    }
    assert!(std::fs::read(&part).unwrap() == want, "extract in slabs");
    // The window per slab gives what the whole-volume VOL path gives.
    let windowed = dir.path().join("w.nii");
    let mut args = layout.to_vec();
    args.extend(["--window", "100,3000"]);
    convert(&src, &windowed, &args);
    let vols = dir.path().join("w.vols");
    convert(&src, &vols, &args);
    let (a, b) = (dir.path().join("a.raw"), dir.path().join("b.raw"));
    convert(&windowed, &a, &[]);
    convert(&vols, &b, &[]);
    assert!(
        std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(),
        "window"
    );
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.') || n.contains("tmp"))
        .collect();
    names.sort();
    assert!(names.is_empty(), "left behind: {names:?}");
}
