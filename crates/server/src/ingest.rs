//! Background ingest: each volume of the repository is encoded once into a
//! store in the cache folder, keyed by its path, size and modification time,
//! so a restart does not re-encode. Datasets become ready one by one while
//! the server already serves the others.

use crate::repo::Entry;
use bytes::Bytes;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::UNIX_EPOCH;
use volstream_store::{DecodedCache, EncodeOptions, Store};
use volstream_volume::{Dims, VoxelType};

/// Where a dataset stands.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "status", rename_all = "lowercase")]
pub enum Status {
    /// Waiting for its turn.
    Queued,
    /// Being encoded; `progress` in 0..=1.
    Ingesting {
        /// Fraction done.
        progress: f64,
    },
    /// Served.
    Ready,
    /// Could not be loaded; the error names what is wrong.
    Failed {
        /// The one-line error.
        error: String,
    },
}

/// Header facts shown before the store exists.
#[derive(Clone, Debug, Default)]
pub struct Facts {
    /// Dimensions.
    pub dims: Option<Dims>,
    /// Voxel type.
    pub voxel: Option<VoxelType>,
    /// Spacing.
    pub spacing: Option<[f64; 3]>,
    /// Bytes of the voxels.
    pub original_bytes: Option<u64>,
}

/// One dataset of the repository.
#[derive(Debug)]
pub struct Dataset {
    /// Id.
    pub entry: Entry,
    /// Status.
    pub status: RwLock<Status>,
    /// What the header says.
    pub facts: RwLock<Facts>,
    /// The store once ready.
    pub store: RwLock<Option<Arc<Store>>>,
    /// True when the store came from the cache at startup.
    pub from_cache: RwLock<bool>,
    /// Folder of the store in the cache.
    pub store_dir: PathBuf,
    /// The preview PNG with default parameters, once made.
    preview: Mutex<Option<Bytes>>,
    /// Decoded packets kept between requests (shared by all datasets).
    decoded: Arc<DecodedCache>,
}

impl Dataset {
    /// A queued dataset, to be encoded with `options`; its store keeps the
    /// packets requests decode in `decoded`.
    pub fn new(
        entry: Entry,
        cache: &Path,
        options: &EncodeOptions,
        decoded: Arc<DecodedCache>,
    ) -> Self {
        let store_dir = cache.join(cache_key(&entry, options));
        Self {
            entry,
            status: RwLock::new(Status::Queued),
            facts: RwLock::new(Facts::default()),
            store: RwLock::new(None),
            from_cache: RwLock::new(false),
            store_dir,
            preview: Mutex::new(None),
            decoded,
        }
    }

    /// The default preview, when made.
    pub fn cached_preview(&self) -> Option<Bytes> {
        self.preview.lock().ok()?.clone()
    }

    /// Keeps the default preview.
    pub fn set_cached_preview(&self, png: Bytes) {
        if let Ok(mut g) = self.preview.lock() {
            *g = Some(png);
        }
    }

    /// The store if ready.
    pub fn ready_store(&self) -> Option<Arc<Store>> {
        self.store.read().ok()?.clone()
    }

    fn set_status(&self, s: Status) {
        if let Ok(mut g) = self.status.write() {
            *g = s;
        }
    }
}

/// Cache folder name: the id plus a CRC32C of the dataset's name and of
/// the name, size and modification time of every file it is read from, so
/// a changed file gets a new store and a stale one is never served. A
/// folder (a DICOM series, `FOLDER#N` or `FOLDER#ID` included, or numbered
/// images) is read from every file directly inside it; a detached NRRD
/// header from itself and its data file; anything else from itself.
/// Encode options other than the defaults (levels, brick, codec ...) are
/// part of the key too: a server started with other options never serves
/// a store made with the old ones (the defaults add nothing, so existing
/// caches stay valid).
pub fn cache_key(entry: &Entry, options: &EncodeOptions) -> String {
    let mut key = format!("{}\0", entry.name);
    if *options != EncodeOptions::default() {
        key += &format!("{options:?}\0");
    }
    for f in dataset_files(&entry.path) {
        let meta = std::fs::metadata(&f).ok();
        let size = meta.as_ref().map_or(0, std::fs::Metadata::len);
        let mtime = meta
            .and_then(|m| m.modified().ok())
            .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos());
        let name = f.file_name().map(|n| n.to_string_lossy().into_owned());
        key += &format!("{}\0{size}\0{mtime}\0", name.unwrap_or_default());
    }
    format!("{}-{:08x}", entry.id, crc32c::crc32c(key.as_bytes()))
}

/// The files a dataset is read from, in name order.
fn dataset_files(path: &Path) -> Vec<PathBuf> {
    let (base, _) = volstream_format::dicom::split_selector(path);
    if base.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(&base)
            .map(|rd| {
                rd.filter_map(|e| e.ok())
                    .map(|e| e.path())
                    .filter(|p| p.is_file())
                    .collect()
            })
            .unwrap_or_default();
        files.sort();
        return files;
    }
    let mut files = vec![base.clone()];
    let detached = base
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("nhdr"));
    if detached {
        let mut head = Vec::new();
        let _ = std::fs::File::open(&base).and_then(|f| {
            std::io::Read::read_to_end(&mut std::io::Read::take(f, 1 << 20), &mut head)
        });
        let data = volstream_format::nrrd::parse_header(&head)
            .ok()
            .and_then(|h| h.data_file)
            .and_then(|d| volstream_format::nrrd::resolve_data_file(&base, &d).ok());
        files.extend(data);
    }
    files
}

/// Encodes every dataset in turn (one at a time: the encoder itself is
/// parallel). Runs on its own thread until done.
pub fn run(datasets: Vec<Arc<Dataset>>, options: EncodeOptions, spill: volstream_format::Spill) {
    for d in &datasets {
        // A bug in a reader or the codec must not stop the other datasets
        // from being ingested: it fails this one, with a status saying so.
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            ingest_one(d, &options, &spill);
            cache_preview(d);
        }));
        if outcome.is_err() {
            let error = format!(
                "{}: internal error while ingesting (a bug in volstream; please report it)",
                d.entry.name
            );
            tracing::error!(dataset = %d.entry.id, %error, "ingest panicked");
            d.set_status(Status::Failed { error });
        }
    }
}

/// Makes the default preview of a ready dataset now (tens of ms), so that
/// the page's first request for it is answered at once.
fn cache_preview(d: &Dataset) {
    let Some(store) = d.ready_store() else {
        return;
    };
    if d.cached_preview().is_some() {
        return;
    }
    match crate::preview::render_png(&store, None, None) {
        Ok(png) => d.set_cached_preview(Bytes::from(png)),
        // The request will say why (a 413 for a too large coarse band).
        Err(e) => tracing::debug!(dataset = %d.entry.id, error = %e, "no preview"),
    }
}

/// Serves `d` from its cached store when there is a valid one (reading its
/// manifest only: milliseconds), so that a restarted server answers at once
/// instead of with 503 until the ingest thread reaches the dataset. True
/// when it did.
pub fn load_cached(d: &Dataset) -> bool {
    match Store::open(&d.store_dir) {
        Ok(store) => {
            tracing::info!(dataset = %d.entry.id, "ready from cache");
            *d.from_cache.write().unwrap_or_else(|e| e.into_inner()) = true;
            publish(d, store);
            true
        }
        Err(_) => false,
    }
}

fn ingest_one(d: &Dataset, options: &EncodeOptions, spill: &volstream_format::Spill) {
    // Served from the cache since start-up, or now.
    if d.store.read().map(|s| s.is_some()).unwrap_or(false) || load_cached(d) {
        return;
    }
    let path = &d.entry.path;
    if let Ok(info) = volstream_format::probe_path(path, None) {
        if let Ok(mut f) = d.facts.write() {
            *f = Facts {
                dims: Some(info.dims),
                voxel: Some(info.voxel),
                spacing: info.spacing,
                original_bytes: info.dims.byte_len(info.voxel).map(|n| n as u64),
            };
        }
    }
    tracing::info!(dataset = %d.entry.id, file = %d.entry.name, "ingesting");
    d.set_status(Status::Ingesting { progress: 0.0 });
    let started = std::time::Instant::now();
    let result = volstream_format::open_source_with(path, None, spill)
        .map_err(|e| e.to_string())
        .and_then(|source| {
            let logged = AtomicU64::new(0);
            let progress = |done: u64, total: u64| {
                let p = if total == 0 {
                    0.0
                } else {
                    done as f64 / total as f64
                };
                d.set_status(Status::Ingesting { progress: p });
                // One log line per quarter.
                let quarter = (p * 4.0).floor() as u64;
                if quarter < 4 && quarter > logged.fetch_max(quarter, Ordering::Relaxed) {
                    tracing::info!(dataset = %d.entry.id, progress = %format!("{:.0} %", p * 100.0), "ingesting");
                }
            };
            volstream_store::encode_to_store(source.as_ref(), &d.store_dir, options, &progress)
                .map_err(|e| e.to_string())
        })
        .and_then(|_| Store::open(&d.store_dir).map_err(|e| e.to_string()));
    match result {
        Ok(store) => {
            tracing::info!(
                dataset = %d.entry.id,
                seconds = started.elapsed().as_secs_f64(),
                compressed = store.manifest().compressed_bytes,
                "ready"
            );
            publish(d, store);
        }
        Err(e) => {
            let error = format!("{}: {e}", d.entry.name);
            tracing::warn!(dataset = %d.entry.id, %error, "ingest failed");
            d.set_status(Status::Failed { error });
        }
    }
}

fn publish(d: &Dataset, store: Store) {
    let m = store.manifest();
    if let Ok(mut f) = d.facts.write() {
        f.dims = Some(m.dims);
        f.voxel = Some(m.voxel);
        f.spacing = m.spacing;
        f.original_bytes = Some(m.original_bytes);
    }
    let store = store.with_decoded_cache(d.decoded.clone());
    *d.store.write().expect("lock") = Some(Arc::new(store));
    d.set_status(Status::Ready);
}

#[cfg(test)]
mod tests {
    use super::*;
    use volstream_volume::{Axis, Volume};

    fn entry(id: &str, path: PathBuf) -> Entry {
        Entry {
            id: id.into(),
            name: id.into(),
            path,
        }
    }

    fn touch(path: &Path, secs: u64) {
        let f = std::fs::OpenOptions::new().write(true).open(path).unwrap();
        f.set_modified(UNIX_EPOCH + std::time::Duration::from_secs(secs))
            .unwrap();
    }

    #[test]
    fn a_series_key_covers_every_file_of_its_folder() {
        let dir = tempfile::tempdir().unwrap();
        let series = dir.path().join("ct");
        std::fs::create_dir(&series).unwrap();
        // `FOLDER#N` and `FOLDER#ID` do not exist as paths.
        for sel in ["#2", "#s0123456789ab", ""] {
            for n in ["a.dcm", "b.dcm"] {
                std::fs::write(series.join(n), b"0123").unwrap();
                touch(&series.join(n), 1_000_000);
            }
            let path = PathBuf::from(format!("{}{sel}", series.display()));
            let e = entry("ct", path);
            let k0 = cache_key(&e, &EncodeOptions::default());
            assert_eq!(k0, cache_key(&e, &EncodeOptions::default()), "stable");
            // Same size, new mtime.
            touch(&series.join("b.dcm"), 2_000_000);
            let k1 = cache_key(&e, &EncodeOptions::default());
            assert_ne!(k0, k1, "{sel}: a touched file changes the key");
            // Same mtime, new size.
            std::fs::write(series.join("b.dcm"), b"012345").unwrap();
            touch(&series.join("b.dcm"), 2_000_000);
            let k2 = cache_key(&e, &EncodeOptions::default());
            assert_ne!(k1, k2, "{sel}: a resized file changes the key");
            // A new file.
            std::fs::write(series.join("c.dcm"), b"").unwrap();
            assert_ne!(
                k2,
                cache_key(&e, &EncodeOptions::default()),
                "{sel}: an added file changes the key"
            );
            std::fs::remove_file(series.join("c.dcm")).unwrap();
        }
    }

    #[test]
    fn a_detached_nrrd_key_covers_its_data_file() {
        let dir = tempfile::tempdir().unwrap();
        let h = dir.path().join("v.nhdr");
        std::fs::write(
            &h,
            "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 1 1\nencoding: raw\ndata file: v.raw\n",
        )
        .unwrap();
        std::fs::write(dir.path().join("v.raw"), [1u8, 2]).unwrap();
        touch(&dir.path().join("v.raw"), 1_000_000);
        let e = entry("v", h);
        let k0 = cache_key(&e, &EncodeOptions::default());
        touch(&dir.path().join("v.raw"), 1_000_001);
        assert_ne!(k0, cache_key(&e, &EncodeOptions::default()));
    }

    #[test]
    fn other_encode_options_get_another_store() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("v.nii");
        std::fs::write(&f, b"x").unwrap();
        let e = entry("v", f);
        let default = cache_key(&e, &EncodeOptions::default());
        let bricks = EncodeOptions {
            brick: 16,
            ..EncodeOptions::default()
        };
        let levels = EncodeOptions {
            levels: Some(2),
            ..EncodeOptions::default()
        };
        assert_ne!(default, cache_key(&e, &bricks));
        assert_ne!(default, cache_key(&e, &levels));
        assert_ne!(cache_key(&e, &bricks), cache_key(&e, &levels));
        assert_eq!(cache_key(&e, &bricks), cache_key(&e, &bricks.clone()));
        // Same name, same file, default options: the key of earlier versions.
        let legacy = format!(
            "v-{:08x}",
            crc32c::crc32c(
                format!(
                    "v\0v.nii\0{}\0{}\0",
                    1,
                    std::fs::metadata(&e.path)
                        .unwrap()
                        .modified()
                        .unwrap()
                        .duration_since(UNIX_EPOCH)
                        .unwrap()
                        .as_nanos()
                )
                .as_bytes()
            )
        );
        assert_eq!(default, legacy);
    }

    /// A folder dataset, ingested, then one of its files changed: the next
    /// start does not take the old store from the cache but ingests anew.
    #[test]
    fn a_changed_folder_file_is_ingested_again() {
        let dir = tempfile::tempdir().unwrap();
        let images = dir.path().join("stack");
        std::fs::create_dir(&images).unwrap();
        let write = |k: usize, v: u8| {
            let vol = Volume::new(Dims::new(4, 3, 1), VoxelType::U8, vec![v; 12]).unwrap();
            let img = vol.slice(Axis::Z, 0).unwrap();
            let p = images.join(format!("img{k}.png"));
            volstream_format::png_out::write(&img, (0.0, 255.0), &p).unwrap();
        };
        write(1, 10);
        write(2, 20);
        let cache = dir.path().join("cache");
        let ingest = || {
            let d = Dataset::new(
                entry("stack", images.clone()),
                &cache,
                &EncodeOptions::default(),
                Arc::new(DecodedCache::new(1 << 20)),
            );
            ingest_one(
                &d,
                &EncodeOptions::default(),
                &volstream_format::Spill::default(),
            );
            assert_eq!(*d.status.read().unwrap(), Status::Ready);
            let from_cache = *d.from_cache.read().unwrap();
            (d, from_cache)
        };
        let (first, cached) = ingest();
        assert!(!cached);
        let (again, cached) = ingest();
        assert!(cached, "unchanged: served from the cache");
        assert_eq!(first.store_dir, again.store_dir);
        // The second image changes (same size: only its mtime tells).
        write(2, 30);
        touch(&images.join("img2.png"), 3_000_000);
        let (changed, cached) = ingest();
        assert!(!cached, "a changed file is ingested again");
        assert_ne!(changed.store_dir, first.store_dir);
    }
}
