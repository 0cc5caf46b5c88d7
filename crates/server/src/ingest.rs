//! Background ingest: each volume of the repository is encoded once into a
//! store in the cache folder, keyed by its path, size and modification time,
//! so a restart does not re-encode. Datasets become ready one by one while
//! the server already serves the others.

use crate::repo::Entry;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};
use std::time::UNIX_EPOCH;
use volstream_store::{EncodeOptions, Store};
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
}

impl Dataset {
    /// A queued dataset.
    pub fn new(entry: Entry, cache: &Path) -> Self {
        let store_dir = cache.join(cache_key(&entry));
        Self {
            entry,
            status: RwLock::new(Status::Queued),
            facts: RwLock::new(Facts::default()),
            store: RwLock::new(None),
            from_cache: RwLock::new(false),
            store_dir,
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

/// Cache folder name: the id plus a CRC32C of (path, size, mtime), so a
/// changed file gets a new store and a stale one is never served.
pub fn cache_key(entry: &Entry) -> String {
    let meta = std::fs::metadata(&entry.path).ok();
    let size = meta.as_ref().map_or(0, std::fs::Metadata::len);
    let mtime = meta
        .and_then(|m| m.modified().ok())
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    let key = format!("{}\0{size}\0{mtime}", entry.name);
    format!("{}-{:08x}", entry.id, crc32c::crc32c(key.as_bytes()))
}

/// Encodes every dataset in turn (one at a time: the encoder itself is
/// parallel). Runs on its own thread until done.
pub fn run(datasets: Vec<Arc<Dataset>>, options: EncodeOptions) {
    for d in &datasets {
        ingest_one(d, &options);
    }
}

fn ingest_one(d: &Dataset, options: &EncodeOptions) {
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
    if let Ok(store) = Store::open(&d.store_dir) {
        tracing::info!(dataset = %d.entry.id, "ready from cache");
        *d.from_cache.write().expect("lock") = true;
        publish(d, store);
        return;
    }
    tracing::info!(dataset = %d.entry.id, file = %d.entry.name, "ingesting");
    d.set_status(Status::Ingesting { progress: 0.0 });
    let started = std::time::Instant::now();
    let result = volstream_format::open_source(path, None)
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
    *d.store.write().expect("lock") = Some(Arc::new(store));
    d.set_status(Status::Ready);
}
