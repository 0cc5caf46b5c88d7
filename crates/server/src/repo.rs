//! The repository: the volumes under REPO, each a dataset with a stable,
//! URL-safe id derived from its path inside REPO. Volume files are found by
//! suffix; a folder of DICOM files is one dataset per series (its id comes
//! from the folder path, and for a folder of several series from the folder
//! path plus the series' opaque id: never from patient data).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// File names volstream serves as volumes.
const VOLUME_SUFFIXES: [&str; 10] = [
    ".vols", ".volb", ".volc", ".vol", ".nii", ".nii.gz", ".nrrd", ".nhdr", ".tif", ".tiff",
];

/// One volume found in the repository.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Entry {
    /// The id: the relative path with `/` as `~`, the volume suffix dropped
    /// and any other character outside `[A-Za-z0-9._-]` as `_`.
    pub id: String,
    /// The relative path, for display.
    pub name: String,
    /// The absolute path of the file.
    pub path: PathBuf,
}

/// True when `name` ends with a volume suffix.
pub fn is_volume(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    VOLUME_SUFFIXES.iter().any(|s| lower.ends_with(s))
}

/// The id of a relative path.
pub fn id_for(rel: &Path) -> String {
    let text = rel.to_string_lossy().replace('\\', "/");
    let lower = text.to_ascii_lowercase();
    let stem_len = VOLUME_SUFFIXES
        .iter()
        .filter(|s| lower.ends_with(*s))
        .map(|s| text.len() - s.len())
        .min()
        .unwrap_or(text.len());
    text[..stem_len]
        .split('/')
        .map(|seg| {
            seg.chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                        c
                    } else {
                        '_'
                    }
                })
                .collect::<String>()
        })
        .collect::<Vec<_>>()
        .join("~")
}

/// Lists the volumes under `root` (subfolders included; hidden entries and
/// `skip` left out), sorted by path, with unique ids. A folder holding
/// DICOM files is a dataset (`path` is the folder); when it holds several
/// series, each is a dataset whose `path` is `FOLDER#SERIES_ID` and whose
/// id is the folder's id, `~`, and the opaque series id.
///
/// # Errors
/// When `root` cannot be read.
pub fn scan(root: &Path, skip: &Path) -> std::io::Result<Vec<Entry>> {
    let mut files = Vec::new();
    walk(root, skip, &mut files, 0)?;
    files.sort();
    let mut by_id: BTreeMap<String, usize> = BTreeMap::new();
    let mut out = Vec::new();
    for (path, series) in files {
        let rel = path.strip_prefix(root).unwrap_or(&path).to_path_buf();
        let rel = if rel.as_os_str().is_empty() {
            // REPO itself is a DICOM folder.
            PathBuf::from(root.file_name().unwrap_or_else(|| "dicom".as_ref()))
        } else {
            rel
        };
        let mut id = id_for(&rel);
        let (path, rel) = match series {
            Some(s) => {
                id = format!("{id}~{s}");
                let mut p = path.into_os_string();
                p.push(format!("#{s}"));
                let mut r = rel.into_os_string();
                r.push(format!("#{s}"));
                (PathBuf::from(p), PathBuf::from(r))
            }
            None => (path, rel),
        };
        // Two paths with the same id (a/b.vols and a/b.nii) get a numbered suffix, in
        // path order, so ids stay stable while the folder is unchanged.
        let n = by_id.entry(id.clone()).or_insert(0);
        *n += 1;
        if *n > 1 {
            id = format!("{id}-{n}");
        }
        out.push(Entry {
            id,
            name: rel.to_string_lossy().into_owned(),
            path,
        });
    }
    Ok(out)
}

/// A folder's DICOM datasets: none, the folder (one series, or headers
/// that do not parse: the ingest then reports why), or one per series.
fn dicom_datasets(dir: &Path, out: &mut Vec<(PathBuf, Option<String>)>) {
    if !volstream_format::dicom::is_dicom_folder(dir) {
        return;
    }
    match volstream_format::dicom::list_series(dir) {
        Ok(series) if series.len() > 1 => {
            out.extend(series.into_iter().map(|s| (dir.to_path_buf(), Some(s.id))));
        }
        _ => out.push((dir.to_path_buf(), None)),
    }
}

fn walk(
    dir: &Path,
    skip: &Path,
    out: &mut Vec<(PathBuf, Option<String>)>,
    depth: usize,
) -> std::io::Result<()> {
    if depth > 16 {
        return Ok(());
    }
    dicom_datasets(dir, out);
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        let path = entry.path();
        if path == skip {
            continue;
        }
        // Symbolic links are not followed: nothing outside REPO is served.
        let kind = entry.file_type()?;
        if kind.is_dir() {
            walk(&path, skip, out, depth + 1)?;
        } else if kind.is_file() && is_volume(&name) {
            out.push((path, None));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_url_safe_and_stable() {
        assert_eq!(id_for(Path::new("ct/chest scan.nii.gz")), "ct~chest_scan");
        assert_eq!(id_for(Path::new("head.vols")), "head");
        assert_eq!(id_for(Path::new("a/b/c.d.NII")), "a~b~c.d");
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("a")).unwrap();
        std::fs::write(dir.path().join("a/b.vols"), b"").unwrap();
        std::fs::write(dir.path().join("a/b.nii"), b"").unwrap();
        std::fs::write(dir.path().join(".hidden.nii"), b"").unwrap();
        std::fs::write(dir.path().join("notes.txt"), b"").unwrap();
        let e = scan(dir.path(), &dir.path().join(".cache")).unwrap();
        let ids: Vec<_> = e.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, ["a~b", "a~b-2"]);
    }

    /// A minimal DICOM image: explicit VR little endian, 2x2 u8.
    fn dicom(series: &str, z: &str, patient: &str) -> Vec<u8> {
        fn el(out: &mut Vec<u8>, g: u16, e: u16, vr: &[u8; 2], v: &[u8]) {
            let mut v = v.to_vec();
            if v.len() % 2 == 1 {
                v.push(if vr == b"UI" || vr == b"OB" { 0 } else { b' ' });
            }
            out.extend_from_slice(&g.to_le_bytes());
            out.extend_from_slice(&e.to_le_bytes());
            out.extend_from_slice(vr);
            if matches!(vr, b"OB" | b"OW" | b"UN" | b"SQ" | b"UT") {
                out.extend_from_slice(&[0, 0]);
                out.extend_from_slice(&(v.len() as u32).to_le_bytes());
            } else {
                out.extend_from_slice(&(v.len() as u16).to_le_bytes());
            }
            out.extend_from_slice(&v);
        }
        let mut meta = Vec::new();
        el(&mut meta, 2, 1, b"OB", &[0, 1]);
        el(&mut meta, 2, 2, b"UI", b"1.2.840.10008.5.1.4.1.1.4");
        el(&mut meta, 2, 3, b"UI", format!("1.2.3.{z}").as_bytes());
        el(&mut meta, 2, 0x10, b"UI", b"1.2.840.10008.1.2.1");
        let mut f = vec![0u8; 128];
        f.extend_from_slice(b"DICM");
        el(&mut f, 2, 0, b"UL", &(meta.len() as u32).to_le_bytes());
        f.extend_from_slice(&meta);
        el(&mut f, 8, 0x60, b"CS", b"MR");
        el(&mut f, 0x10, 0x10, b"PN", patient.as_bytes());
        el(&mut f, 0x20, 0x0E, b"UI", series.as_bytes());
        el(&mut f, 0x20, 0x32, b"DS", format!("0\\0\\{z}").as_bytes());
        el(&mut f, 0x20, 0x37, b"DS", b"1\\0\\0\\0\\1\\0");
        el(&mut f, 0x28, 0x02, b"US", &1u16.to_le_bytes());
        el(&mut f, 0x28, 0x04, b"CS", b"MONOCHROME2");
        el(&mut f, 0x28, 0x10, b"US", &2u16.to_le_bytes());
        el(&mut f, 0x28, 0x11, b"US", &2u16.to_le_bytes());
        el(&mut f, 0x28, 0x30, b"DS", b"1\\1");
        el(&mut f, 0x28, 0x100, b"US", &8u16.to_le_bytes());
        el(&mut f, 0x28, 0x101, b"US", &8u16.to_le_bytes());
        el(&mut f, 0x28, 0x102, b"US", &7u16.to_le_bytes());
        el(&mut f, 0x28, 0x103, b"US", &0u16.to_le_bytes());
        el(&mut f, 0x7FE0, 0x10, b"OB", &[1, 2, 3, 4]);
        f
    }

    #[test]
    fn dicom_folders_tiff_and_nrrd_are_datasets() {
        let dir = tempfile::tempdir().unwrap();
        let one = dir.path().join("mr/one series");
        let two = dir.path().join("two");
        std::fs::create_dir_all(&one).unwrap();
        std::fs::create_dir_all(&two).unwrap();
        for z in ["1", "2", "3"] {
            std::fs::write(
                one.join(format!("im{z}.dcm")),
                dicom("1.2.3.4", z, "Doe^Jane"),
            )
            .unwrap();
            std::fs::write(two.join(format!("a{z}")), dicom("1.2.3.5", z, "Doe^Jane")).unwrap();
            std::fs::write(two.join(format!("b{z}")), dicom("1.2.3.6", z, "Doe^Jane")).unwrap();
        }
        std::fs::write(dir.path().join("stack.tif"), b"").unwrap();
        std::fs::write(dir.path().join("seg.nrrd"), b"").unwrap();
        std::fs::write(dir.path().join("seg2.nhdr"), b"").unwrap();
        let e = scan(dir.path(), &dir.path().join(".cache")).unwrap();
        let ids: Vec<_> = e.iter().map(|e| e.id.as_str()).collect();
        let a = volstream_format::dicom::series_id("1.2.3.5");
        let b = volstream_format::dicom::series_id("1.2.3.6");
        let mut want = vec![
            "mr~one_series".to_string(),
            "seg".into(),
            "seg2".into(),
            "stack".into(),
            format!("two~{a}"),
            format!("two~{b}"),
        ];
        want.sort();
        let mut got: Vec<String> = ids.iter().map(|s| s.to_string()).collect();
        got.sort();
        assert_eq!(got, want);
        for entry in &e {
            assert!(!entry.id.contains("1.2.3") && !entry.name.contains("1.2.3"));
            assert!(!entry.id.contains("Doe"));
            assert!(entry
                .id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "._-~".contains(c)));
        }
        let picked = e.iter().find(|x| x.id == format!("two~{a}")).unwrap();
        let info = volstream_format::probe_path(&picked.path, None).unwrap();
        assert_eq!(info.dims.to_array(), [2, 2, 3]);
        let info = volstream_format::probe_path(&one, None).unwrap();
        assert_eq!(info.dicom.unwrap().series_count, 1);
    }
}
