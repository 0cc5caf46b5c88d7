//! The on-disk store of volstream: one directory per dataset.
//!
//! ```text
//! STORE/
//!   manifest.json   the volstream_codec::Manifest, compact JSON
//!   packets.bin     every packet back to back, in the canonical order:
//!                   coarse, then detail level L, L-1, ..., 1
//! ```
//!
//! `packets.bin` needs no framing: the manifest's packet index gives each
//! packet's offset and length, so a plain HTTP server can serve packets
//! with range requests, coarse levels first.
//!
//! [`encode_to_store`] writes atomically: the encoder's packets go to one
//! temporary file per level, which are then laid coarse to fine into a
//! temporary `packets.bin`; that and the temporary manifest are fsynced,
//! then renamed into place, the manifest last, and the directory is
//! fsynced. A failed encode removes its temporary files and leaves any
//! previous store untouched; at no time does a valid manifest sit beside
//! the wrong `packets.bin`.
//!
//! [`Store`] reads with positioned reads and bounds checks:
//! [`Store::plan`], [`Store::read_packet`] and
//! [`volstream_codec::Reconstructor`] are the primitives a server needs;
//! [`Store::decode`] and [`Store::verify`] are built on them. A store given
//! a [`DecodedCache`] ([`Store::with_decoded_cache`]) keeps the packets it
//! decodes there for the next decode.

mod cache;
mod oblique;

pub use cache::{CacheStats, DecodedCache};
pub use oblique::{parse_size, parse_vec3, Interpolation, Plane, MAX_PLANE_PIXELS};

use rayon::prelude::*;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use volstream_codec::{
    encode, Codec, EncodeError, Geometry, ManifestError, PacketEntry, PacketHeader, PacketKey,
    PacketKind, PlanError, ReconstructError, Reconstructor,
};
use volstream_volume::{Box3, Volume, VoxelSource};

pub use volstream_codec::{CodecPolicy, EncodeOptions, Manifest};

/// File name of the manifest.
pub const MANIFEST_FILE: &str = "manifest.json";
/// File name of the packet data.
pub const PACKETS_FILE: &str = "packets.bin";
/// The largest manifest this crate reads (a safety limit; a 4096³ volume's
/// manifest is a few MiB).
pub const MAX_MANIFEST_BYTES: u64 = 256 << 20;

/// Errors of the store.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StoreError {
    /// A file operation failed.
    #[error("{op} {path} failed: {source}")]
    Io {
        /// What was being done.
        op: &'static str,
        /// The file.
        path: PathBuf,
        /// The error.
        source: io::Error,
    },
    /// `manifest.json` is not a valid manifest.
    #[error("manifest {path} is invalid: {detail}")]
    Manifest {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// `packets.bin` does not have the length the manifest says.
    #[error("packet file {path} is {actual} bytes, the manifest says {expected}")]
    Length {
        /// The file.
        path: PathBuf,
        /// Bytes in the manifest.
        expected: u64,
        /// Bytes on disk.
        actual: u64,
    },
    /// A packet index beyond the index.
    #[error("packet {index} does not exist: the store has {count} packets")]
    PacketIndex {
        /// Index asked for.
        index: usize,
        /// Packets in the store.
        count: usize,
    },
    /// A damaged packet.
    #[error("packet {index} ({key}) at offset {offset} is damaged: {source}")]
    Packet {
        /// Index in the manifest.
        index: usize,
        /// What the index says it is.
        key: PacketKey,
        /// Offset in `packets.bin`.
        offset: u64,
        /// The error.
        source: ReconstructError,
    },
    /// The encode failed.
    #[error("encoding failed: {0}")]
    Encode(#[from] EncodeError),
    /// A bad plan request.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// Reconstruction failed.
    #[error(transparent)]
    Reconstruct(#[from] ReconstructError),
    /// A bad oblique cross-section ([`Plane`]).
    #[error("plane: {0}")]
    Plane(String),
    /// The caller asked to stop (its client went away).
    #[error("cancelled: the request was given up")]
    Cancelled,
}

impl StoreError {
    /// True when the store's files are damaged or not a store: a bad or
    /// mismatched manifest, a wrong packet-file length, a damaged packet.
    pub fn is_damage(&self) -> bool {
        match self {
            StoreError::Manifest { .. } | StoreError::Length { .. } | StoreError::Packet { .. } => {
                true
            }
            StoreError::Reconstruct(e) => matches!(
                e,
                ReconstructError::Packet(_) | ReconstructError::Foreign { .. }
            ),
            _ => false,
        }
    }

    /// True when the request or input was at fault: a bad ROI, level,
    /// packet index, option or voxel type, or a source that failed.
    pub fn is_usage(&self) -> bool {
        match self {
            StoreError::Plan(_) | StoreError::PacketIndex { .. } | StoreError::Plane(_) => true,
            StoreError::Encode(e) => !matches!(e, EncodeError::Sink { .. }),
            StoreError::Reconstruct(e) => {
                matches!(
                    e,
                    ReconstructError::Roi { .. } | ReconstructError::Level { .. }
                )
            }
            _ => false,
        }
    }
}

fn io_err<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> StoreError + 'a {
    move |source| StoreError::Io {
        op,
        path: path.to_owned(),
        source,
    }
}

/// A damaged packet found by [`Store::verify`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Damage {
    /// Index in the manifest.
    pub index: usize,
    /// What the index says it is.
    pub key: PacketKey,
    /// Offset in `packets.bin`.
    pub offset: u64,
    /// What is wrong.
    pub error: String,
}

/// The outcome of [`Store::verify`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VerifyReport {
    /// Packets checked.
    pub packets: usize,
    /// Bytes checked.
    pub bytes: u64,
    /// Damaged packets, in index order.
    pub damaged: Vec<Damage>,
}

impl VerifyReport {
    /// True when nothing is damaged.
    pub fn is_ok(&self) -> bool {
        self.damaged.is_empty()
    }
    /// The first damaged packet.
    pub fn first_damaged(&self) -> Option<&Damage> {
        self.damaged.first()
    }
}

/// Parses and checks manifest JSON: syntax, version, checksum and
/// consistency.
///
/// # Errors
/// A message naming what is wrong.
pub fn parse_manifest(json: &[u8]) -> Result<(Manifest, Geometry), String> {
    let m = Manifest::from_json(json).map_err(|e| e.to_string())?;
    let g = m.validate().map_err(|e: ManifestError| e.to_string())?;
    Ok((m, g))
}

struct LevelFile {
    path: PathBuf,
    writer: BufWriter<File>,
    pos: u64,
    entries: Vec<(PacketKey, u64, u32)>,
}

/// Removes the temporary files (and a directory it created) unless the
/// store was committed.
struct Cleanup {
    files: Vec<PathBuf>,
    dir: Option<PathBuf>,
}

impl Drop for Cleanup {
    fn drop(&mut self) {
        for f in &self.files {
            let _ = fs::remove_file(f);
        }
        if let Some(d) = &self.dir {
            let _ = fs::remove_dir(d);
        }
    }
}

fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    #[cfg(unix)]
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_err("syncing directory", dir))?;
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Encodes a source into a store directory `dir` (created if needed; a
/// store already there is replaced atomically). `progress` gets level-0
/// voxels done and the total, from the encoder's threads.
///
/// # Errors
/// [`StoreError::Encode`] from the codec or source, [`StoreError::Io`]
/// from the file system. Either way no partial store is left.
pub fn encode_to_store(
    source: &dyn VoxelSource,
    dir: &Path,
    opts: &EncodeOptions,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<Manifest, StoreError> {
    let created = !dir.exists();
    fs::create_dir_all(dir).map_err(io_err("creating directory", dir))?;
    let tag = format!("{}-{:x}", std::process::id(), unique());
    let mut cleanup = Cleanup {
        files: Vec::new(),
        dir: created.then(|| dir.to_owned()),
    };
    // Levels are known only once the geometry is checked; open lazily.
    let levels =
        volstream_codec::Geometry::new(source.dims(), source.voxel(), opts.levels, opts.brick)
            .map_err(EncodeError::from)?
            .levels;
    let mut files = Vec::new();
    for slot in 0..=levels {
        let path = dir.join(format!(".packets-{slot}.{tag}.tmp"));
        let f = OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(io_err("creating", &path))?;
        cleanup.files.push(path.clone());
        files.push(Mutex::new(LevelFile {
            path,
            writer: BufWriter::with_capacity(1 << 20, f),
            pos: 0,
            entries: Vec::new(),
        }));
    }
    let codec_used = std::sync::atomic::AtomicU8::new(Codec::ZstdPlanes.id());
    let sink = |p: volstream_codec::EncodedPacket| -> Result<(), volstream_codec::SinkError> {
        if let Some(&id) = p.bytes.get(6) {
            codec_used.fetch_max(id, std::sync::atomic::Ordering::Relaxed);
        }
        let slot = match p.key.kind {
            PacketKind::Coarse => levels as usize,
            PacketKind::Detail => p.key.level as usize - 1,
        };
        let mut f = files[slot].lock().unwrap_or_else(|e| e.into_inner());
        f.writer.write_all(&p.bytes)?;
        let pos = f.pos;
        f.entries.push((p.key, pos, p.bytes.len() as u32));
        f.pos += p.bytes.len() as u64;
        Ok(())
    };
    let summary = encode(source, opts, &sink, progress)?;
    let g = summary.geometry;

    // Lay the levels coarse to fine into packets.bin, bricks in raster order.
    let packets_tmp = dir.join(format!(".{PACKETS_FILE}.{tag}.tmp"));
    let out = File::create(&packets_tmp).map_err(io_err("creating", &packets_tmp))?;
    cleanup.files.push(packets_tmp.clone());
    let mut out = BufWriter::with_capacity(1 << 20, out);
    let mut entries = Vec::with_capacity(g.packet_count());
    let mut bytes_per_level = vec![0u64; levels as usize + 1];
    let mut offset = 0u64;
    let order: Vec<usize> = std::iter::once(levels as usize)
        .chain((0..levels as usize).rev())
        .collect();
    let mut buf = Vec::new();
    for slot in order {
        let lf = files[slot].get_mut().unwrap_or_else(|e| e.into_inner());
        lf.writer.flush().map_err(io_err("writing", &lf.path))?;
        let file = lf.writer.get_ref();
        lf.entries.sort_by_key(|(k, _, _)| g.key_index(k));
        for &(key, pos, len) in &lf.entries {
            buf.resize(len as usize, 0);
            read_at(file, &mut buf, pos).map_err(io_err("reading", &lf.path))?;
            out.write_all(&buf)
                .map_err(io_err("writing", &packets_tmp))?;
            entries.push(PacketEntry {
                level: key.level,
                kind: key.kind,
                brick: key.brick,
                offset,
                length: len,
            });
            offset += u64::from(len);
            bytes_per_level[if key.kind == PacketKind::Coarse {
                levels as usize
            } else {
                key.level as usize - 1
            }] += u64::from(len);
        }
    }
    let out = out.into_inner().map_err(|e| StoreError::Io {
        op: "writing",
        path: packets_tmp.clone(),
        source: e.into_error(),
    })?;
    out.sync_all().map_err(io_err("syncing", &packets_tmp))?;
    drop(out);

    // The manifest names the newest codec any packet uses: a reader that
    // knows it reads every packet (codec 2 readers read codec 1 too).
    let codec = Codec::from_id(codec_used.into_inner()).unwrap_or(Codec::ZstdPlanes);
    let mut manifest = Manifest {
        format: volstream_codec::manifest::FORMAT_NAME.into(),
        version: volstream_codec::manifest::MANIFEST_VERSION,
        dims: g.dims,
        voxel: summary.voxel,
        spacing: summary.spacing,
        origin: summary.origin,
        orientation: summary.orientation,
        levels,
        brick: g.brick,
        coarse_split: g.coarse_split(),
        codec: codec.id(),
        codec_name: codec.name().into(),
        // Codec-1 packets do not predict: a store without codec 2 needs
        // no weights.
        codec_model: if codec == Codec::Context {
            volstream_codec::CodecModel::from_model(&summary.model)
        } else {
            None
        },
        value_range: summary.value_range,
        histogram: summary.histogram,
        bytes_per_level,
        original_bytes: g.dims.byte_len(summary.voxel).unwrap_or(0) as u64,
        compressed_bytes: offset,
        packets: entries,
        checksum: String::new(),
    };
    manifest.checksum = manifest.checksum_of_content();
    // The encoder's own output must be a valid store; anything else is a bug
    // worth failing loudly on rather than writing.
    manifest.validate().map_err(|e| StoreError::Manifest {
        path: dir.join(MANIFEST_FILE),
        detail: format!("encoder produced an inconsistent manifest: {e}"),
    })?;
    let manifest_tmp = dir.join(format!(".{MANIFEST_FILE}.{tag}.tmp"));
    {
        let mut f = File::create(&manifest_tmp).map_err(io_err("creating", &manifest_tmp))?;
        cleanup.files.push(manifest_tmp.clone());
        let mut json = serde_json::to_vec(&manifest).map_err(|e| StoreError::Manifest {
            path: manifest_tmp.clone(),
            detail: e.to_string(),
        })?;
        json.push(b'\n');
        f.write_all(&json)
            .map_err(io_err("writing", &manifest_tmp))?;
        f.sync_all().map_err(io_err("syncing", &manifest_tmp))?;
    }
    // Commit: invalidate an old store, then packets, then the manifest.
    let manifest_path = dir.join(MANIFEST_FILE);
    let packets_path = dir.join(PACKETS_FILE);
    match fs::remove_file(&manifest_path) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(io_err("removing", &manifest_path)(e)),
    }
    fs::rename(&packets_tmp, &packets_path).map_err(io_err("renaming into", &packets_path))?;
    fs::rename(&manifest_tmp, &manifest_path).map_err(io_err("renaming into", &manifest_path))?;
    cleanup.dir = None;
    sync_dir(dir)?;
    Ok(manifest)
}

fn unique() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    t ^ N.fetch_add(1, Ordering::Relaxed).rotate_left(48)
}

#[cfg(unix)]
fn read_at(f: &File, buf: &mut [u8], offset: u64) -> io::Result<()> {
    use std::os::unix::fs::FileExt;
    f.read_exact_at(buf, offset)
}

#[cfg(windows)]
fn read_at(f: &File, mut buf: &mut [u8], mut offset: u64) -> io::Result<()> {
    use std::os::windows::fs::FileExt;
    while !buf.is_empty() {
        match f.seek_read(buf, offset)? {
            0 => return Err(io::ErrorKind::UnexpectedEof.into()),
            n => {
                buf = &mut buf[n..];
                offset += n as u64;
            }
        }
    }
    Ok(())
}

/// An open store.
#[derive(Debug)]
pub struct Store {
    dir: PathBuf,
    manifest: Manifest,
    geom: Geometry,
    file: File,
    /// Decoded packets kept between decodes, and this store's key there.
    cache: Option<(Arc<DecodedCache>, u64)>,
}

/// Keys of stores in decoded caches: one per [`Store::with_decoded_cache`].
static CACHE_KEYS: AtomicU64 = AtomicU64::new(0);

impl Store {
    /// Opens a store: reads and checks the manifest (syntax, checksum,
    /// consistency of every field and of the packet index) and that
    /// `packets.bin` has the length the index implies.
    ///
    /// # Errors
    /// [`StoreError::Io`], [`StoreError::Manifest`] or
    /// [`StoreError::Length`].
    pub fn open(dir: &Path) -> Result<Store, StoreError> {
        let mpath = dir.join(MANIFEST_FILE);
        let len = fs::metadata(&mpath)
            .map_err(io_err("reading", &mpath))?
            .len();
        if len > MAX_MANIFEST_BYTES {
            return Err(StoreError::Manifest {
                path: mpath,
                detail: format!("{len} bytes is more than the {MAX_MANIFEST_BYTES} allowed"),
            });
        }
        let json = fs::read(&mpath).map_err(io_err("reading", &mpath))?;
        let (manifest, geom) = parse_manifest(&json).map_err(|detail| StoreError::Manifest {
            path: mpath.clone(),
            detail,
        })?;
        let ppath = dir.join(PACKETS_FILE);
        let file = File::open(&ppath).map_err(io_err("opening", &ppath))?;
        let actual = file.metadata().map_err(io_err("reading", &ppath))?.len();
        if actual != manifest.compressed_bytes {
            return Err(StoreError::Length {
                path: ppath,
                expected: manifest.compressed_bytes,
                actual,
            });
        }
        Ok(Store {
            dir: dir.to_owned(),
            manifest,
            geom,
            file,
            cache: None,
        })
    }

    /// This store, keeping the packets its decodes read in `cache` (which
    /// other stores may share) and taking them from there when a later
    /// decode needs them again: [`Store::decode`], [`Store::decode_slabs`]
    /// and [`Store::load_into`]. The store gets a key of its own in the
    /// cache, so a store opened again (a dataset encoded anew) never sees
    /// another's packets.
    pub fn with_decoded_cache(mut self, cache: Arc<DecodedCache>) -> Store {
        let key = CACHE_KEYS.fetch_add(1, Ordering::Relaxed);
        self.cache = Some((cache, key));
        self
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The geometry.
    pub fn geometry(&self) -> &Geometry {
        &self.geom
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The bytes of packet `index` (positioned read, bounds checked; the
    /// CRC is not checked here).
    ///
    /// # Errors
    /// [`StoreError::PacketIndex`] or [`StoreError::Io`].
    pub fn read_packet(&self, index: usize) -> Result<Vec<u8>, StoreError> {
        let e = self
            .manifest
            .packets
            .get(index)
            .ok_or(StoreError::PacketIndex {
                index,
                count: self.manifest.packets.len(),
            })?;
        // The index was validated at open: contiguous and ending at the file length.
        let mut buf = vec![0u8; e.length as usize];
        let path = self.dir.join(PACKETS_FILE);
        read_at(&self.file, &mut buf, e.offset).map_err(io_err("reading", &path))?;
        Ok(buf)
    }

    /// The packets, as indices, that reconstruct `roi` (level-0 voxels,
    /// whole volume if `None`) at `level`, with an optional whole-volume
    /// context level (see [`volstream_codec::plan()`]).
    ///
    /// # Errors
    /// [`StoreError::Plan`].
    pub fn plan(
        &self,
        roi: Option<Box3>,
        level: u32,
        context: Option<u32>,
    ) -> Result<Vec<usize>, StoreError> {
        let roi = roi.unwrap_or_else(|| self.geom.dims.full_box());
        Ok(volstream_codec::plan(&self.manifest, &roi, level, context)?)
    }

    /// An empty reconstructor for this store's volume.
    pub fn reconstructor(&self) -> Reconstructor {
        Reconstructor::for_manifest(self.geom, &self.manifest)
    }

    /// Reads packet `index` and checks its header against the index and
    /// the geometry (and its CRC).
    fn read_checked(
        &self,
        rec: &Reconstructor,
        index: usize,
    ) -> Result<(PacketHeader, Vec<u8>), StoreError> {
        let bytes = self.read_packet(index)?;
        let e = self.manifest.packets[index];
        let damaged = |source: ReconstructError| StoreError::Packet {
            index,
            key: e.key(),
            offset: e.offset,
            source,
        };
        let h = PacketHeader::parse(&bytes).map_err(|p| damaged(p.into()))?;
        if h.key != e.key() {
            return Err(damaged(ReconstructError::Foreign {
                key: h.key,
                detail: format!("the index says it is the {}", e.key()),
            }));
        }
        rec.check_header(&h).map_err(damaged)?;
        Ok((h, bytes))
    }

    /// Reads, checks and decodes packet `index` for `rec` (whose coarser
    /// packets are in, for codec-2 detail packets).
    fn load(
        &self,
        rec: &Reconstructor,
        index: usize,
    ) -> Result<volstream_codec::DecodedPacket, StoreError> {
        let (h, bytes) = self.read_checked(rec, index)?;
        let e = self.manifest.packets[index];
        rec.decode(&h, &bytes).map_err(|source| StoreError::Packet {
            index,
            key: e.key(),
            offset: e.offset,
            source,
        })
    }

    /// Groups packet indices by kind and level, coarse first, then detail
    /// level `L` down to 1: the order in which codec-2 packets can be
    /// decoded (each level needs the coarser ones).
    fn by_level(&self, indices: &[usize]) -> Vec<Vec<usize>> {
        let l = self.geom.levels as usize;
        let mut groups = vec![Vec::new(); l + 1];
        for &i in indices {
            if let Some(e) = self.manifest.packets.get(i) {
                let g = match e.kind {
                    PacketKind::Coarse => 0,
                    PacketKind::Detail => l + 1 - e.level as usize,
                };
                groups[g.min(l)].push(i);
            } else {
                groups[0].push(i);
            }
        }
        groups.retain(|g| !g.is_empty());
        groups
    }

    /// Reads and decodes the given packets into `rec`, level by level,
    /// coarse first (each level in parallel). With a decoded cache
    /// ([`Store::with_decoded_cache`]) the packets held there are taken
    /// from it, and the ones decoded here are kept there.
    ///
    /// # Errors
    /// The first damaged packet or I/O error.
    pub fn load_into(&self, rec: &mut Reconstructor, indices: &[usize]) -> Result<(), StoreError> {
        self.load_into_until(rec, indices, &|| false)
    }

    /// [`Store::load_into`] that stops with [`StoreError::Cancelled`]
    /// before a level's packets when `stop` says so (never while packets
    /// it has claimed in the decoded cache are outstanding).
    fn load_into_until(
        &self,
        rec: &mut Reconstructor,
        indices: &[usize],
        stop: &(dyn Fn() -> bool + Sync),
    ) -> Result<(), StoreError> {
        let todo: Vec<usize> = indices
            .iter()
            .copied()
            .filter(|&i| {
                self.manifest
                    .packets
                    .get(i)
                    .is_none_or(|e| !rec.has(&e.key()))
            })
            .collect();
        for group in self.by_level(&todo) {
            if stop() {
                return Err(StoreError::Cancelled);
            }
            // Packets held in the cache go in at once; the others are
            // decoded here (claimed) or, where another decode has claimed
            // them, waited for after ours are done: a packet of a level
            // needs only coarser ones, which both decodes hold by now, so
            // two decodes never wait for each other.
            let mut misses = Vec::with_capacity(group.len());
            let mut claims = Vec::new();
            let mut flights = Vec::new();
            for &i in &group {
                let Some((cache, key)) = &self.cache else {
                    misses.push(i);
                    continue;
                };
                match cache.lookup(*key, i) {
                    cache::Lookup::Hit(h, coeffs) => {
                        rec.insert_shared(&h, coeffs)?;
                    }
                    cache::Lookup::Claimed(claim) => {
                        misses.push(i);
                        claims.push(claim);
                    }
                    cache::Lookup::Wait(flight) => flights.push((i, flight)),
                }
            }
            let decoded: Vec<_> = misses
                .par_iter()
                .map(|&i| self.load(rec, i))
                .collect::<Result<_, _>>()?;
            // With a cache every miss is claimed, in order; without, none is.
            let mut claims = claims.into_iter();
            for d in decoded {
                let coeffs = Arc::new(d.coeffs);
                if let Some(claim) = claims.next() {
                    claim.complete(d.header, coeffs.clone());
                }
                rec.insert_shared(&d.header, coeffs)?;
            }
            for (i, flight) in flights {
                match flight.wait() {
                    Some((h, coeffs)) => rec.insert_shared(&h, coeffs)?,
                    // That decode failed: this one finds out why.
                    None => rec.insert(self.load(rec, i)?)?,
                };
            }
        }
        Ok(())
    }

    /// The volume at `level` (level 0: the original voxels), restricted to
    /// `roi` (level-0 voxels, divided by `2^level`: floor for the start,
    /// ceil for the end). Reads only the planned packets.
    ///
    /// # Errors
    /// [`StoreError::Plan`] for a bad ROI or level, [`StoreError::Packet`]
    /// for a damaged packet (CRC), [`StoreError::Io`].
    pub fn decode(&self, level: u32, roi: Option<Box3>) -> Result<Volume, StoreError> {
        self.decode_until(level, roi, &|| false)
    }

    /// [`Store::decode`] that gives up with [`StoreError::Cancelled`] as
    /// soon as `stop` says so, which it asks before each level's packets
    /// and before each packet of the finest level (the server's answer
    /// when its client has gone away).
    ///
    /// # Errors
    /// As [`Store::decode`], and [`StoreError::Cancelled`].
    pub fn decode_until(
        &self,
        level: u32,
        roi: Option<Box3>,
        stop: &(dyn Fn() -> bool + Sync),
    ) -> Result<Volume, StoreError> {
        let roi = roi.unwrap_or_else(|| self.geom.dims.full_box());
        let mut indices = self.plan(Some(roi), level, None)?;
        let mut rec = self.reconstructor();
        if self.cache.is_some() {
            // Every packet goes through the cache, for the next request.
            self.load_into_until(&mut rec, &indices, stop)?;
            return Ok(rec.extract(&roi, level)?);
        }
        // The finest level is decoded tile by tile as the extraction needs
        // it, and dropped after (Reconstructor::extract_fetching).
        indices.retain(|&i| !self.is_finest(i, level));
        self.load_into_until(&mut rec, &indices, stop)?;
        rec.extract_fetching(&roi, level, &|key| {
            if stop() {
                return Err(StoreError::Cancelled);
            }
            self.fetch(&rec, key, &roi, level)
        })
    }

    /// True when packet `index` is a detail packet of level `level + 1`:
    /// the finest that a decode at `level` reads.
    fn is_finest(&self, index: usize, level: u32) -> bool {
        self.manifest
            .packets
            .get(index)
            .is_some_and(|e| e.kind == PacketKind::Detail && e.level == level + 1)
    }

    /// Reads and decodes the packet `key` for `rec`, for an extraction of
    /// `roi` at `level`.
    fn fetch(
        &self,
        rec: &Reconstructor,
        key: &PacketKey,
        roi: &Box3,
        level: u32,
    ) -> Result<Arc<volstream_codec::Coeffs>, StoreError> {
        let index = self
            .manifest
            .index_of(key)
            .ok_or(ReconstructError::Missing {
                key: *key,
                level,
                roi: *roi,
            })?;
        Ok(Arc::new(self.load(rec, index)?.coeffs))
    }

    /// [`Store::decode`] in slabs: the volume at `level` on `roi` (all of
    /// it by default), `planes` level-`level` planes at a time along z
    /// (slabs end at multiples of `planes`, so the first and the last may
    /// be thinner), each handed to `sink` in order. Each slab
    /// reads the packets it needs that are not held yet, and after it the
    /// packets that no later slab needs are dropped, so memory holds the
    /// packets of about one slab per level (plus the coarse band), not the
    /// volume's. The finest level's packets are decoded for each slab that
    /// reaches into their brick: slabs of a whole number of those bricks'
    /// layers (`2·brick` planes) decode each once, thinner ones some more
    /// than once.
    ///
    /// # Errors
    /// As [`Store::decode`], and the first error of `sink`, which stops it.
    pub fn decode_slabs<E: From<StoreError>>(
        &self,
        level: u32,
        roi: Option<Box3>,
        planes: usize,
        mut sink: impl FnMut(Volume) -> Result<(), E>,
    ) -> Result<(), E> {
        let roi = roi.unwrap_or_else(|| self.geom.dims.full_box());
        // Checks the ROI and the level once, before any slab.
        self.plan(Some(roi), level, None)?;
        let region = roi.at_level(level);
        let planes = planes.max(1);
        let mut rec = self.reconstructor();
        let mut held: Vec<usize> = Vec::new();
        let mut z = region.min[2];
        while z < region.max[2] {
            // Slabs end at multiples of `planes` (the first may be
            // thinner), so that slabs of whole brick layers stay aligned to
            // the bricks whatever the ROI.
            let z_end = ((z / planes + 1) * planes).min(region.max[2]);
            // The level-0 box whose level-`level` part is planes z..z_end.
            let mut slab = roi;
            slab.min[2] = roi.min[2].max(z << level);
            slab.max[2] = roi.max[2].min(z_end << level);
            let mut indices = self.plan(Some(slab), level, None)?;
            let part = if self.cache.is_some() {
                self.load_held(&mut rec, &mut held, indices)?;
                rec.extract(&slab, level).map_err(StoreError::from)?
            } else {
                // As in Store::decode, the finest level tile by tile.
                indices.retain(|&i| !self.is_finest(i, level));
                self.load_held(&mut rec, &mut held, indices)?;
                rec.extract_fetching(&slab, level, &|key| self.fetch(&rec, key, &slab, level))?
            };
            sink(part)?;
            self.forget_before(&mut rec, &mut held, slab.max[2]);
            z = z_end;
        }
        Ok(())
    }

    /// Loads the packets `indices` (each once, however often listed) into
    /// `rec` for a walk along z, and records them in `held` (sorted, once
    /// each) for [`Store::forget_before`].
    fn load_held(
        &self,
        rec: &mut Reconstructor,
        held: &mut Vec<usize>,
        mut indices: Vec<usize>,
    ) -> Result<(), StoreError> {
        indices.sort_unstable();
        indices.dedup();
        self.load_into(rec, &indices)?;
        held.extend(indices);
        held.sort_unstable();
        held.dedup();
        Ok(())
    }

    /// Drops from `rec` and `held` the packets whose bricks end (in level-0
    /// planes) at or before plane `z`, which a walk along z that goes on
    /// from `z` needs no more: memory then holds about one slab's packets.
    fn forget_before(&self, rec: &mut Reconstructor, held: &mut Vec<usize>, z: usize) {
        held.retain(|&i| {
            let key = self.manifest.packets[i].key();
            let end = self.geom.brick_box(&key).max[2] << key.level;
            if end <= z {
                rec.forget(&key);
                false
            } else {
                true
            }
        });
    }

    /// Checks every packet: its CRC, that its header is the packet the
    /// index says and fits the geometry, and that its payload decodes;
    /// also that `packets.bin` still has the manifest's length. Damaged
    /// packets are listed, not returned as errors.
    ///
    /// # Errors
    /// [`StoreError::Io`] when the packet file cannot be read at all.
    pub fn verify(&self) -> Result<VerifyReport, StoreError> {
        let ppath = self.dir.join(PACKETS_FILE);
        let actual = self
            .file
            .metadata()
            .map_err(io_err("reading", &ppath))?
            .len();
        // Coarse first, then level L down to 1, so that codec-2 packets get
        // the low band they need; a packet whose coarser packets are
        // damaged is checked as far as it can be (header, CRC).
        let mut rec = self.reconstructor();
        let n = self.manifest.packets.len();
        let all: Vec<usize> = (0..n).collect();
        let mut damaged: Vec<Damage> = Vec::new();
        for group in self.by_level(&all) {
            let results: Vec<(
                usize,
                Result<Option<volstream_codec::DecodedPacket>, String>,
            )> = group
                .par_iter()
                .map(|&i| {
                    let e = self.manifest.packets[i];
                    if e.offset + u64::from(e.length) > actual {
                        return (
                            i,
                            Err(format!(
                                "it ends at {} beyond the file's {actual} bytes",
                                e.offset + u64::from(e.length)
                            )),
                        );
                    }
                    let r = match self.load(&rec, i) {
                        Ok(d) => Ok(Some(d)),
                        Err(StoreError::Packet {
                            source: ReconstructError::NotReady { .. },
                            ..
                        }) => Ok(None),
                        Err(StoreError::Packet { source, .. }) => Err(source.to_string()),
                        Err(other) => Err(other.to_string()),
                    };
                    (i, r)
                })
                .collect();
            for (i, r) in results {
                match r {
                    Ok(Some(d)) => {
                        if let Err(err) = rec.insert(d) {
                            let e = self.manifest.packets[i];
                            damaged.push(Damage {
                                index: i,
                                key: e.key(),
                                offset: e.offset,
                                error: err.to_string(),
                            });
                        }
                    }
                    Ok(None) => {}
                    Err(error) => {
                        let e = self.manifest.packets[i];
                        damaged.push(Damage {
                            index: i,
                            key: e.key(),
                            offset: e.offset,
                            error,
                        });
                    }
                }
            }
        }
        if actual != self.manifest.compressed_bytes && damaged.is_empty() {
            damaged.push(Damage {
                index: n,
                key: self
                    .manifest
                    .packets
                    .last()
                    .map(|e| e.key())
                    .unwrap_or(PacketKey {
                        kind: PacketKind::Coarse,
                        level: self.geom.levels,
                        brick: [0; 3],
                    }),
                offset: self.manifest.compressed_bytes,
                error: format!(
                    "the file is {actual} bytes, the manifest says {}",
                    self.manifest.compressed_bytes
                ),
            });
        }
        damaged.sort_by_key(|d| d.index);
        Ok(VerifyReport {
            packets: n,
            bytes: self.manifest.compressed_bytes,
            damaged,
        })
    }
}
