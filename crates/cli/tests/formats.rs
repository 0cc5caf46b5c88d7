//! The formats of issue 05 through the real binary: no patient-identifying
//! value of a DICOM input appears in anything volstream prints, writes,
//! logs or serves; and the cross-check against nibabel, pydicom, pynrrd and
//! tifffile (`tests/crosscheck/crosscheck.py`) when its virtual environment
//! exists.

mod common;

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_volstream")
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn shared_data() -> Option<PathBuf> {
    let dir = std::env::var_os("VOLSTREAM_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("../shared/data"));
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("note: shared data not found at {}: skipped", dir.display());
        None
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn run(args: &[&str]) -> Output {
    let out = Command::new(bin()).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "volstream {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Values of the identifying attributes (PS3.15 basic profile) found in a
/// DICOM file, read by a small explicit-VR little-endian scanner that
/// descends into every sequence and item, independent of volstream's reader.
fn identifying_values(bytes: &[u8]) -> Vec<String> {
    const TAGS: [(u16, u16); 22] = [
        (0x0002, 0x0003), // MediaStorageSOPInstanceUID
        (0x0008, 0x0018), // SOPInstanceUID
        (0x0008, 0x0050), // AccessionNumber
        (0x0008, 0x0080), // InstitutionName
        (0x0008, 0x0081), // InstitutionAddress
        (0x0008, 0x0090), // ReferringPhysicianName
        (0x0008, 0x1010), // StationName
        (0x0008, 0x1040), // InstitutionalDepartmentName
        (0x0008, 0x1050), // PerformingPhysicianName
        (0x0008, 0x1070), // OperatorsName
        (0x0010, 0x0010), // PatientName
        (0x0010, 0x0020), // PatientID
        (0x0010, 0x0030), // PatientBirthDate
        (0x0010, 0x1000), // OtherPatientIDs
        (0x0010, 0x1040), // PatientAddress
        (0x0018, 0x1000), // DeviceSerialNumber
        (0x0020, 0x000D), // StudyInstanceUID
        (0x0020, 0x000E), // SeriesInstanceUID
        (0x0020, 0x0010), // StudyID
        (0x0020, 0x0052), // FrameOfReferenceUID
        (0x0008, 0x1155), // ReferencedSOPInstanceUID
        (0x0040, 0xA124), // UID
    ];
    let mut out = Vec::new();
    let mut pos = 132;
    while pos + 8 <= bytes.len() {
        let g = u16::from_le_bytes([bytes[pos], bytes[pos + 1]]);
        let e = u16::from_le_bytes([bytes[pos + 2], bytes[pos + 3]]);
        if g == 0xFFFE {
            pos += 8; // item or delimiter: step into it
            continue;
        }
        let vr = [bytes[pos + 4], bytes[pos + 5]];
        let long = matches!(
            &vr,
            b"OB" | b"OW" | b"OF" | b"SQ" | b"UT" | b"UN" | b"UC" | b"UR" | b"OD" | b"OL"
        );
        let (len, head) = if long {
            (
                u32::from_le_bytes(bytes[pos + 8..pos + 12].try_into().unwrap()) as usize,
                12,
            )
        } else {
            (
                u16::from_le_bytes([bytes[pos + 6], bytes[pos + 7]]) as usize,
                8,
            )
        };
        if (g, e) == (0x7FE0, 0x0010) {
            break;
        }
        let start = pos + head;
        if &vr == b"SQ" || len == 0xFFFF_FFFF {
            pos = start; // a sequence: step into its items
            continue;
        }
        let end = (start + len).min(bytes.len());
        if TAGS.contains(&(g, e)) {
            let v = String::from_utf8_lossy(&bytes[start..end])
                .trim_matches(|c: char| c == '\0' || c == ' ')
                .to_owned();
            for part in v.split(['\\', '^']) {
                let part = part.trim();
                if part.len() >= 4 {
                    out.push(part.to_owned());
                }
            }
            if v.len() >= 4 {
                out.push(v);
            }
        }
        pos = end;
    }
    out
}

fn files_under(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            files_under(&p, out);
        } else {
            out.push(p);
        }
    }
}

/// The first of `needles` found in `hay` (one pass, filtered by first byte).
fn find_any<'a>(hay: &[u8], needles: &'a [String]) -> Option<&'a str> {
    let mut first = [false; 256];
    for n in needles {
        first[usize::from(n.as_bytes()[0])] = true;
    }
    for i in 0..hay.len() {
        if first[usize::from(hay[i])] {
            for n in needles {
                if hay[i..].starts_with(n.as_bytes()) {
                    return Some(n);
                }
            }
        }
    }
    None
}

/// Starts `volstream serve REPO` on a free loopback port with debug logs
/// into `log`; the line it prints goes into `printed`. The child and its URL.
fn serve_logged(
    repo: &Path,
    cache: &Path,
    log: &Path,
    printed: &mut Vec<u8>,
) -> (std::process::Child, String) {
    let (child, line, url) = common::spawn_serve(repo, cache, |cmd| {
        cmd.env("RUST_LOG", "debug")
            .stderr(std::fs::File::create(log).unwrap());
    });
    printed.extend_from_slice(line.as_bytes());
    (child, url)
}

fn http(url: &str) -> Vec<u8> {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into();
    let mut resp = agent.get(url).call().unwrap();
    let mut body = Vec::new();
    resp.body_mut().as_reader().read_to_end(&mut body).unwrap();
    body
}

#[test]
fn no_patient_data_in_any_output_log_or_api_answer() {
    let Some(data) = shared_data() else { return };
    let series = data.join("dicom_mr_cardiac_seg3d");
    if !series.is_dir() {
        eprintln!("note: {} absent: skipped", series.display());
        return;
    }
    let mut secrets: Vec<String> = Vec::new();
    for e in std::fs::read_dir(&series).unwrap() {
        let bytes = std::fs::read(e.unwrap().path()).unwrap();
        for v in identifying_values(&bytes) {
            if !secrets.contains(&v) {
                secrets.push(v);
            }
        }
    }
    assert!(
        secrets.iter().any(|v| v.contains("Patient")),
        "the scanner found the patient name: {secrets:?}"
    );
    assert!(secrets.len() >= 10, "{secrets:?}");
    // The search finds them where they are.
    let one = std::fs::read_dir(&series)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    assert!(find_any(&std::fs::read(one).unwrap(), &secrets).is_some());

    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let mut printed: Vec<u8> = Vec::new();
    let p = |name: &str| out.join(name);
    let cmds: Vec<Vec<String>> = vec![
        vec!["info".into(), s(&series).into()],
        vec!["info".into(), s(&series).into(), "--json".into()],
        vec![
            "convert".into(),
            s(&series).into(),
            s(&p("mr.nii.gz")).into(),
        ],
        vec!["convert".into(), s(&series).into(), s(&p("mr.nii")).into()],
        vec!["convert".into(), s(&series).into(), s(&p("mr.nrrd")).into()],
        vec!["convert".into(), s(&series).into(), s(&p("mr.nhdr")).into()],
        vec![
            "convert".into(),
            s(&series).into(),
            s(&p("mr.vols")).into(),
            "--window".into(),
            "0,1018".into(),
            "--chunk".into(),
            "32".into(),
        ],
        vec![
            "extract".into(),
            s(&series).into(),
            "--roi".into(),
            "100,100,2,300,300,10".into(),
            "-o".into(),
            s(&p("roi.nii.gz")).into(),
        ],
        vec![
            "slice".into(),
            s(&series).into(),
            "--axis".into(),
            "z".into(),
            "--index".into(),
            "5".into(),
            "-o".into(),
            s(&p("z5.png")).into(),
        ],
        vec![
            "encode".into(),
            s(&series).into(),
            "-o".into(),
            s(&p("mr.store")).into(),
        ],
        vec!["info".into(), s(&p("mr.store")).into(), "--json".into()],
        vec!["info".into(), s(&p("mr.nii.gz")).into(), "--json".into()],
        vec!["info".into(), s(&p("mr.nhdr")).into()],
    ];
    for c in &cmds {
        let args: Vec<&str> = c.iter().map(String::as_str).collect();
        let o = run(&args);
        printed.extend_from_slice(&o.stdout);
        printed.extend_from_slice(&o.stderr);
    }
    // The server: a repository holding the series, its log on stderr.
    let repo = dir.path().join("repo");
    let copy = repo.join("cardiac");
    std::fs::create_dir_all(&copy).unwrap();
    for e in std::fs::read_dir(&series).unwrap() {
        let f = e.unwrap().path();
        std::fs::copy(&f, copy.join(f.file_name().unwrap())).unwrap();
    }
    let log = dir.path().join("server.log");
    let (mut child, url) = serve_logged(&repo, &out.join("cache"), &log, &mut printed);
    let deadline = Instant::now() + Duration::from_secs(120);
    let list = loop {
        let body = http(&format!("{url}/api/datasets"));
        let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        if v.as_array()
            .is_some_and(|a| a.len() == 1 && a[0]["status"] == "ready")
        {
            printed.extend_from_slice(&body);
            break v;
        }
        assert!(Instant::now() < deadline, "not ready: {v}");
        std::thread::sleep(Duration::from_millis(100));
    };
    let id = list[0]["id"].as_str().unwrap().to_owned();
    assert_eq!(id, "cardiac", "the id comes from the folder path");
    for path in [
        format!("/api/datasets/{id}"),
        format!("/api/datasets/{id}/slice?axis=z&index=3"),
        format!("/api/datasets/{id}/subvolume?roi=0,0,0,64,64,4&format=nii"),
        "/".to_string(),
    ] {
        printed.extend_from_slice(&http(&format!("{url}{path}")));
    }
    let _ = child.kill();
    let _ = child.wait();
    printed.extend_from_slice(&std::fs::read(&log).unwrap());

    let mut written = Vec::new();
    files_under(&out, &mut written);
    assert!(written.iter().any(|f| f.ends_with("manifest.json")));
    if let Some(secret) = find_any(&printed, &secrets) {
        panic!("{secret:?} appears in printed output, logs or the API");
    }
    for f in &written {
        let bytes = std::fs::read(f).unwrap();
        if let Some(secret) = find_any(&bytes, &secrets) {
            panic!("{secret:?} appears in {}", f.display());
        }
    }
    eprintln!(
        "{} identifying values checked against {} bytes printed and {} files",
        secrets.len(),
        printed.len(),
        written.len()
    );
}

#[test]
fn crosscheck_against_reference_libraries() {
    let python = std::env::var_os("VOLSTREAM_CROSSCHECK_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("target/crosscheck-venv/bin/python"));
    if !python.exists() {
        eprintln!(
            "note: no Python with nibabel, pydicom, pynrrd and tifffile at {} (make crosscheck-venv): cross-check skipped",
            python.display()
        );
        return;
    }
    let work = tempfile::tempdir().unwrap();
    let out = Command::new(&python)
        .arg(repo_root().join("tests/crosscheck/crosscheck.py"))
        .arg(bin())
        .arg(work.path())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let failures: Vec<&str> = text.lines().filter(|l| l.starts_with("FAIL")).collect();
    assert!(
        out.status.success(),
        "cross-check failed:\n{}\n{}",
        failures.join("\n"),
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{}", text.lines().last().unwrap_or(""));
}

/// Values planted into generated DICOM files, one per identifying attribute
/// of the PS3.15 basic profile (and one in a private element and one inside
/// a sequence): each is unique enough that finding it anywhere is a leak.
const PLANTED: [((u16, u16), &[u8; 2], &str); 20] = [
    ((0x0002, 0x0003), b"UI", "1.2.826.0.1.77701.3"), // MediaStorageSOPInstanceUID
    ((0x0008, 0x0018), b"UI", "1.2.826.0.1.77701.18"), // SOPInstanceUID
    ((0x0008, 0x0020), b"DA", "19770412"),            // StudyDate
    ((0x0008, 0x0050), b"SH", "ACCPLANT4711"),        // AccessionNumber
    ((0x0008, 0x0080), b"LO", "Planted Institute Of Secrets"), // InstitutionName
    ((0x0008, 0x0081), b"ST", "77 Plantedstreet Secretown"), // InstitutionAddress
    ((0x0008, 0x0090), b"PN", "Refphys^Plantedname"), // ReferringPhysicianName
    ((0x0008, 0x1010), b"SH", "STATIONPLANT"),        // StationName
    ((0x0008, 0x1070), b"PN", "Operator^Plantedop"),  // OperatorsName
    ((0x0010, 0x0010), b"PN", "Plantedfamily^Plantedgiven"), // PatientName
    ((0x0010, 0x0020), b"LO", "PIDPLANT90210"),       // PatientID
    ((0x0010, 0x0030), b"DA", "19450817"),            // PatientBirthDate
    ((0x0010, 0x1000), b"LO", "OTHERPIDPLANT"),       // OtherPatientIDs
    ((0x0010, 0x1040), b"LO", "12 Patientlane Plantville"), // PatientAddress
    ((0x0010, 0x2154), b"SH", "5550199PLANT"),        // PatientTelephoneNumbers
    ((0x0018, 0x1000), b"LO", "SERIALPLANT33"),       // DeviceSerialNumber
    ((0x0020, 0x000D), b"UI", "1.2.826.0.1.77701.13"), // StudyInstanceUID
    ((0x0020, 0x000E), b"UI", "1.2.826.0.1.77701.14"), // SeriesInstanceUID
    ((0x0020, 0x0010), b"SH", "STUDYIDPLANT"),        // StudyID
    ((0x0020, 0x0052), b"UI", "1.2.826.0.1.77701.52"), // FrameOfReferenceUID
];
/// In a private element and in an item of ReferencedImageSequence.
const PLANTED_PRIVATE: &str = "PRIVATEPLANTVALUE";
const PLANTED_NESTED_UID: &str = "1.2.826.0.1.77701.1155";

/// A data element to write: tag, VR, value.
type Element = ((u16, u16), [u8; 2], Vec<u8>);

fn element(out: &mut Vec<u8>, tag: (u16, u16), vr: &[u8; 2], value: &[u8]) {
    let mut v = value.to_vec();
    if v.len() % 2 == 1 {
        v.push(if vr == b"UI" || vr == b"OB" { 0 } else { b' ' });
    }
    out.extend_from_slice(&tag.0.to_le_bytes());
    out.extend_from_slice(&tag.1.to_le_bytes());
    out.extend_from_slice(vr);
    if matches!(vr, b"OB" | b"OW" | b"SQ" | b"UN" | b"UT") {
        out.extend_from_slice(&[0, 0]);
        out.extend_from_slice(&(v.len() as u32).to_le_bytes());
    } else {
        out.extend_from_slice(&(v.len() as u16).to_le_bytes());
    }
    out.extend_from_slice(&v);
}

/// A 8x6 u16 MR slice at z, explicit VR little endian, carrying every
/// planted value; `series` and `instance` vary the UIDs' last parts;
/// `pixels_short` cuts the pixel data (a malformed file).
fn planted_dicom(series: &str, z: f64, instance: u16, pixels_short: bool) -> Vec<u8> {
    let planted = |tag: (u16, u16)| -> String {
        let v = PLANTED.iter().find(|p| p.0 == tag).unwrap().2;
        match tag {
            (0x0002, 0x0003) | (0x0008, 0x0018) => format!("{v}.{instance}"),
            (0x0020, 0x000E) => format!("{v}.{series}"),
            _ => v.to_string(),
        }
    };
    let mut meta = Vec::new();
    element(&mut meta, (0x0002, 0x0001), b"OB", &[0, 1]);
    element(
        &mut meta,
        (0x0002, 0x0002),
        b"UI",
        b"1.2.840.10008.5.1.4.1.1.4",
    );
    element(
        &mut meta,
        (0x0002, 0x0003),
        b"UI",
        planted((0x0002, 0x0003)).as_bytes(),
    );
    element(&mut meta, (0x0002, 0x0010), b"UI", b"1.2.840.10008.1.2.1");
    let mut f = vec![0u8; 128];
    f.extend_from_slice(b"DICM");
    element(
        &mut f,
        (0x0002, 0x0000),
        b"UL",
        &(meta.len() as u32).to_le_bytes(),
    );
    f.extend_from_slice(&meta);
    let us = |v: u16| v.to_le_bytes();
    let mut body: Vec<Element> = PLANTED
        .iter()
        .filter(|p| p.0 .0 != 0x0002)
        .map(|p| (p.0, *p.1, planted(p.0).into_bytes()))
        .collect();
    // ReferencedImageSequence with one item holding a UID.
    let mut item = Vec::new();
    element(
        &mut item,
        (0x0008, 0x1155),
        b"UI",
        PLANTED_NESTED_UID.as_bytes(),
    );
    let mut seq = Vec::new();
    seq.extend_from_slice(&[0xFE, 0xFF, 0x00, 0xE0]);
    seq.extend_from_slice(&(item.len() as u32).to_le_bytes());
    seq.extend_from_slice(&item);
    let z_text = format!("-20\\10\\{z}");
    let pixels: Vec<u8> = (0..48u16)
        .flat_map(|i| (i * 13 + instance * 7).to_le_bytes())
        .collect();
    let pixels = if pixels_short {
        pixels[..40].to_vec()
    } else {
        pixels
    };
    body.extend([
        ((0x0008, 0x0060), *b"CS", b"MR".to_vec()),
        ((0x0008, 0x1140), *b"SQ", seq),
        (
            (0x0009, 0x0010),
            *b"LO",
            b"PLANTED PRIVATE CREATOR".to_vec(),
        ),
        (
            (0x0009, 0x1001),
            *b"LO",
            PLANTED_PRIVATE.as_bytes().to_vec(),
        ),
        ((0x0018, 0x0050), *b"DS", b"2.5".to_vec()),
        ((0x0020, 0x0013), *b"IS", instance.to_string().into_bytes()),
        ((0x0020, 0x0032), *b"DS", z_text.into_bytes()),
        ((0x0020, 0x0037), *b"DS", b"1\\0\\0\\0\\1\\0".to_vec()),
        ((0x0028, 0x0002), *b"US", us(1).to_vec()),
        ((0x0028, 0x0004), *b"CS", b"MONOCHROME2".to_vec()),
        ((0x0028, 0x0010), *b"US", us(6).to_vec()),
        ((0x0028, 0x0011), *b"US", us(8).to_vec()),
        ((0x0028, 0x0030), *b"DS", b"0.8\\0.6".to_vec()),
        ((0x0028, 0x0100), *b"US", us(16).to_vec()),
        ((0x0028, 0x0101), *b"US", us(12).to_vec()),
        ((0x0028, 0x0102), *b"US", us(11).to_vec()),
        ((0x0028, 0x0103), *b"US", us(0).to_vec()),
        ((0x7FE0, 0x0010), *b"OW", pixels),
    ]);
    body.sort_by_key(|e| e.0);
    for (tag, vr, v) in &body {
        element(&mut f, *tag, vr, v);
    }
    f
}

/// Every planted value, and the parts of names and UIDs a leak could show.
fn planted_secrets() -> Vec<String> {
    let mut out: Vec<String> = vec![PLANTED_PRIVATE.into(), PLANTED_NESTED_UID.into()];
    for (_, _, v) in PLANTED {
        out.push(v.to_string());
        out.extend(
            v.split(['^', ' '])
                .filter(|p| p.len() >= 6)
                .map(str::to_owned),
        );
    }
    // The UID stem itself (any UID of these files starts with it).
    out.push("1.2.826.0.1.77701".into());
    out.sort();
    out.dedup();
    out
}

fn run_any(args: &[&str]) -> Output {
    Command::new(bin()).args(args).output().unwrap()
}

/// PS3.15 basic profile, with planted values: a good series, a folder of
/// two series, and a malformed series go through `info`, every export,
/// `extract`, `slice`, `encode`, error messages, and `serve` (dataset list,
/// each dataset's manifest, a failed dataset's error, 404s, slice,
/// sub-volume, debug log); no planted value comes out anywhere.
#[test]
fn planted_patient_data_never_leaves_volstream() {
    let dir = tempfile::tempdir().unwrap();
    let repo = dir.path().join("repo");
    let good = repo.join("good");
    let two = repo.join("two");
    let bad = repo.join("bad");
    for d in [&good, &two, &bad] {
        std::fs::create_dir_all(d).unwrap();
    }
    for k in 0..3u16 {
        let z = f64::from(k) * 2.5;
        std::fs::write(
            good.join(format!("im{k}.dcm")),
            planted_dicom("1", z, k + 1, false),
        )
        .unwrap();
        std::fs::write(
            two.join(format!("a{k}.dcm")),
            planted_dicom("2", z, k + 1, false),
        )
        .unwrap();
        std::fs::write(
            two.join(format!("b{k}.dcm")),
            planted_dicom("3", z, k + 11, false),
        )
        .unwrap();
        std::fs::write(
            bad.join(format!("im{k}.dcm")),
            planted_dicom("4", z, k + 21, k == 1),
        )
        .unwrap();
    }
    let secrets = planted_secrets();
    // The files carry them, so the search would find a leak.
    let sample = std::fs::read(good.join("im0.dcm")).unwrap();
    for s in &secrets {
        assert!(
            find_any(&sample, std::slice::from_ref(s)).is_some()
                || s.contains("77701.1") // UIDs with the instance suffix
                || s == "1.2.826.0.1.77701",
            "{s} not planted"
        );
    }
    assert!(find_any(&sample, &secrets).is_some());

    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let o = |n: &str| s(&out.join(n)).to_owned();
    let g = s(&good).to_owned();
    let two_1 = format!("{}#1", s(&two));
    let mut printed: Vec<u8> = Vec::new();
    let ok: Vec<Vec<String>> = vec![
        vec!["info".into(), g.clone()],
        vec!["info".into(), g.clone(), "--json".into()],
        vec!["info".into(), s(&two).into()],
        vec!["info".into(), s(&two).into(), "--json".into()],
        vec!["info".into(), two_1.clone(), "--json".into()],
        vec!["convert".into(), g.clone(), o("g.nii.gz")],
        vec!["convert".into(), g.clone(), o("g.nii")],
        vec!["convert".into(), g.clone(), o("g.nrrd")],
        vec!["convert".into(), g.clone(), o("g.nhdr")],
        vec!["convert".into(), g.clone(), o("g.raw")],
        vec![
            "convert".into(),
            g.clone(),
            o("g.vols"),
            "--window".into(),
            "0,4095".into(),
        ],
        vec!["convert".into(), two_1.clone(), o("two.nii.gz")],
        vec![
            "extract".into(),
            g.clone(),
            "--roi".into(),
            "1,1,0,7,5,2".into(),
            "-o".into(),
            o("roi.nrrd"),
        ],
        vec![
            "slice".into(),
            g.clone(),
            "--axis".into(),
            "y".into(),
            "--index".into(),
            "2".into(),
            "-o".into(),
            o("y2.png"),
        ],
        vec!["encode".into(), g.clone(), "-o".into(), o("g.store")],
        vec!["info".into(), o("g.store"), "--json".into()],
        vec!["info".into(), o("g.nii"), "--json".into()],
        vec!["info".into(), o("g.nhdr"), "--json".into()],
    ];
    for c in &ok {
        let args: Vec<&str> = c.iter().map(String::as_str).collect();
        let r = run(&args);
        printed.extend_from_slice(&r.stdout);
        printed.extend_from_slice(&r.stderr);
    }
    // Errors: a malformed series, a folder of two series without a
    // selector, a selector that names none.
    let failing: Vec<Vec<String>> = vec![
        vec!["info".into(), s(&bad).into()],
        vec!["convert".into(), s(&bad).into(), o("bad.nii")],
        vec!["convert".into(), s(&two).into(), o("two-none.nii")],
        vec!["info".into(), format!("{}#9", s(&two))],
        vec![
            "convert".into(),
            s(&bad.join("im1.dcm")).into(),
            o("bad1.nii"),
        ],
    ];
    for c in &failing {
        let args: Vec<&str> = c.iter().map(String::as_str).collect();
        let r = run_any(&args);
        assert!(!r.status.success(), "{c:?} should fail");
        assert!(!r.stderr.is_empty());
        printed.extend_from_slice(&r.stdout);
        printed.extend_from_slice(&r.stderr);
    }

    let log = dir.path().join("server.log");
    let (mut child, url) = serve_logged(&repo, &out.join("cache"), &log, &mut printed);
    let deadline = Instant::now() + Duration::from_secs(120);
    let list = loop {
        let body = http(&format!("{url}/api/datasets"));
        let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        let settled = v.as_array().is_some_and(|a| {
            a.len() == 4
                && a.iter()
                    .all(|d| d["status"] == "ready" || d["status"] == "failed")
        });
        if settled {
            printed.extend_from_slice(&body);
            break v;
        }
        assert!(Instant::now() < deadline, "not settled: {v}");
        std::thread::sleep(Duration::from_millis(100));
    };
    let datasets = list.as_array().unwrap();
    assert!(
        datasets.iter().any(|d| d["status"] == "failed"),
        "the malformed series fails: {list}"
    );
    assert_eq!(
        datasets.iter().filter(|d| d["status"] == "ready").count(),
        3
    );
    let mut paths = vec![
        "/".to_string(),
        "/api/datasets/nonexistent".to_string(),
        "/api/datasets/nonexistent/slice?axis=z&index=0".to_string(),
    ];
    for d in datasets {
        let id = d["id"].as_str().unwrap();
        paths.push(format!("/api/datasets/{id}"));
        paths.push(format!("/api/datasets/{id}/slice?axis=z&index=1"));
        paths.push(format!("/api/datasets/{id}/slice?axis=z&index=99"));
        paths.push(format!(
            "/api/datasets/{id}/subvolume?roi=0,0,0,8,6,3&format=nii"
        ));
        paths.push(format!(
            "/api/datasets/{id}/subvolume?roi=0,0,0,8,6,3&format=raw"
        ));
    }
    for p in &paths {
        printed.extend_from_slice(&http(&format!("{url}{p}")));
    }
    let _ = child.kill();
    let _ = child.wait();
    printed.extend_from_slice(&std::fs::read(&log).unwrap());

    let mut written = Vec::new();
    files_under(&out, &mut written);
    assert!(written.iter().any(|f| f.ends_with("manifest.json")));
    assert!(written.len() >= 10, "{written:?}");
    if let Some(secret) = find_any(&printed, &secrets) {
        let at = printed
            .windows(secret.len())
            .position(|w| w == secret.as_bytes())
            .unwrap_or(0);
        let ctx =
            String::from_utf8_lossy(&printed[at.saturating_sub(80)..(at + 80).min(printed.len())]);
        panic!("{secret:?} appears in printed output, logs or the API: …{ctx}…");
    }
    for f in &written {
        let bytes = std::fs::read(f).unwrap();
        if let Some(secret) = find_any(&bytes, &secrets) {
            panic!("{secret:?} appears in {}", f.display());
        }
    }
    eprintln!(
        "{} planted values checked against {} bytes printed and {} files",
        secrets.len(),
        printed.len(),
        written.len()
    );
}
