//! The formats of issue 05 through the real binary: no patient-identifying
//! value of a DICOM input appears in anything volstream prints, writes,
//! logs or serves; and the cross-check against nibabel, pydicom, pynrrd and
//! tifffile (`tests/crosscheck/crosscheck.py`) when its virtual environment
//! exists.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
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
    let mut child = Command::new(bin())
        .args([
            "serve",
            s(&repo),
            "--addr",
            "127.0.0.1:0",
            "--cache",
            s(&out.join("cache")),
        ])
        .env("RUST_LOG", "debug")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    printed.extend_from_slice(line.as_bytes());
    let url = line
        .trim()
        .rsplit(' ')
        .next()
        .unwrap()
        .trim_end_matches('/')
        .to_owned();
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
