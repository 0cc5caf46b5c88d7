//! The block-by-block encoder.
//!
//! The Haar pyramid is a tree: the level-`k` band of a region aligned to
//! `B·2^k` voxels depends on that region alone. The encoder walks that tree
//! depth first:
//!
//! * a **leaf** is a level-0 block of `S = B·2^m` voxels per axis (`m =
//!   min(L, M)`, the largest `M` with `B·2^M <= max_block_edge`, at least
//!   0). It is read from the [`VoxelSource`], transformed through `m`
//!   cycles in memory, its detail bricks of levels `1..=m` are packed and
//!   handed to the sink at once, and it returns its level-`m` low band
//!   (at most `B³` positions);
//! * a **node** at level `k > m` gathers the level-`k-1` low bands of its
//!   (up to) eight children into a `(2B)³` buffer, runs one cycle, emits
//!   its one detail brick of level `k` and returns its `B³` low band;
//! * the nodes of level `L` give the coarse band: one packet per node when
//!   the coarse band is split, else copied into the (at most 64³) coarse
//!   band and emitted as one packet at the end.
//!
//! Rayon runs the leaves of one node (or all leaves when `L = m`) in
//! parallel; nodes above are sequential and cheap. So at most `W` leaves
//! are in flight (`W` = rayon threads, and at most 8 when `L > m`), and the
//! peak memory is about
//!
//! `W · (S³ · (bpv + 8c) + Z) + (L - m) · 12 · (2B)³ · c + 64³ · 4c`
//!
//! bytes (`bpv` bytes per voxel, `c` components, `Z` one thread's zstd
//! context and packet buffers), whatever the volume size;
//! [`memory_bound`] computes it. With the defaults (`B = 32`,
//! `max_block_edge = 128`, `c = 1`, 16-bit voxels) that is about
//! `W · 30 MiB + (L - 2) · 3 MiB`.

use crate::ctx::CtxModel;
use crate::fit::ModelFit;
use crate::geometry::{subband_extent, Geometry, PacketKey, PacketKind};
use crate::manifest::{Histogram, HistogramSource};
use crate::packet::{encode_packet_with, CodecPolicy};
use crate::transform::{forward_cycle, forward_cycle_from, forward_cycle_strided, half_dims};
use crate::voxels::{histogram_offset, histogram_shift, to_planar, Stats};
use crate::CodecError;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use volstream_volume::{Box3, SourceError, Volume, VoxelSource, VoxelType};

/// Options of an encode.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EncodeOptions {
    /// Number of levels `L`; `None` for the default (every axis of the
    /// coarse band at most 64).
    pub levels: Option<u32>,
    /// Brick edge `B` (4 to 256).
    pub brick: u32,
    /// zstd level of the packets (1 to 22).
    pub zstd_level: i32,
    /// Largest edge, in voxels, of a block read from the source at once
    /// (at least `B`; rounded down to `B·2^m`).
    pub max_block_edge: usize,
    /// Which codec the packets use (default: per packet the smaller of
    /// codec 1 and codec 2).
    pub codec: CodecPolicy,
    /// Fit codec 2's prediction weights to the volume in a first pass over
    /// a sample of its detail bricks (default), instead of using the
    /// built-in weights ([`crate::fit`]).
    pub fit_model: bool,
}

impl Default for EncodeOptions {
    fn default() -> Self {
        EncodeOptions {
            levels: None,
            brick: crate::geometry::DEFAULT_BRICK,
            zstd_level: DEFAULT_ZSTD_LEVEL,
            max_block_edge: 128,
            codec: CodecPolicy::default(),
            fit_model: true,
        }
    }
}

/// The default zstd level of packets.
pub const DEFAULT_ZSTD_LEVEL: i32 = 19;

/// The zstd levels an encoder is offered (the CLI and the Python package
/// refuse others; a level zstd itself rejects falls back to its default).
pub const ZSTD_LEVELS: std::ops::RangeInclusive<i32> = 1..=22;

/// One packet handed to the sink.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EncodedPacket {
    /// Which packet.
    pub key: PacketKey,
    /// Its bytes (header, payload, CRC).
    pub bytes: Vec<u8>,
}

/// What an encode learned besides the packets.
#[derive(Clone, Debug, PartialEq)]
pub struct EncodeSummary {
    /// The geometry used.
    pub geometry: Geometry,
    /// The voxel type.
    pub voxel: VoxelType,
    /// The source's spacing.
    pub spacing: Option<[f64; 3]>,
    /// The source's origin.
    pub origin: Option<[f64; 3]>,
    /// The source's axis directions.
    pub orientation: Option<volstream_volume::Orientation>,
    /// Smallest and largest component value.
    pub value_range: [f64; 2],
    /// The histogram of the manifest.
    pub histogram: Histogram,
    /// Packets emitted (always `geometry.packet_count()`).
    pub packets: usize,
    /// Levels done inside each leaf block (`m`).
    pub leaf_levels: u32,
    /// Edge of a leaf block in voxels (`S = B·2^m`).
    pub block_edge: usize,
    /// The prediction weights of the codec-2 packets (the built-in ones
    /// unless [`EncodeOptions::fit_model`] found better); the manifest
    /// must carry them ([`crate::CodecModel::from_model`]).
    pub model: CtxModel,
}

/// Errors of a sink.
pub type SinkError = Box<dyn std::error::Error + Send + Sync>;

/// Errors of an encode.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EncodeError {
    /// Options or geometry rejected.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// The source failed.
    #[error("reading block {roi} from the source failed: {source}")]
    Source {
        /// The block.
        roi: Box3,
        /// The source's error.
        source: SourceError,
    },
    /// The source returned something else than asked for.
    #[error("the source returned a wrong block for {roi}: {detail}")]
    SourceShape {
        /// The block.
        roi: Box3,
        /// What was wrong.
        detail: String,
    },
    /// The sink refused a packet.
    #[error("the packet sink failed on the {key}: {source}")]
    Sink {
        /// The packet.
        key: PacketKey,
        /// The sink's error.
        source: SinkError,
    },
}

/// Levels done inside a leaf block: `min(L, M)`.
pub fn leaf_levels(geom: &Geometry, max_block_edge: usize) -> u32 {
    let mut m = 0;
    while m < geom.levels && (geom.b() << (m + 1)) <= max_block_edge {
        m += 1;
    }
    m
}

/// The documented peak-memory bound of [`encode`] in bytes, for `threads`
/// rayon threads (see the module docs). A thread's zstd context and
/// buffers are counted at 2 MiB for levels up to 3 and 8 MiB above, more
/// than they use on packets of at most `7·256³` coefficients' planes
/// (zstd sizes its tables to the input).
pub fn memory_bound(
    geom: &Geometry,
    voxel: VoxelType,
    opts: &EncodeOptions,
    threads: usize,
) -> u64 {
    let m = leaf_levels(geom, opts.max_block_edge.min(1024));
    let s = (geom.b() << m) as u64;
    let c = geom.components as u64;
    let b = geom.b() as u64;
    let w = if geom.levels > m {
        threads.clamp(1, 8)
    } else {
        threads.max(1)
    } as u64;
    let brick_bufs = 2 * 7 * b * b * b * 4 * c;
    let zstd: u64 = if opts.zstd_level <= 3 {
        2 << 20
    } else {
        8 << 20
    };
    // Codec 2: the symbols of one packet (4 bytes each, at most about 3 per
    // coefficient plus a zero flag per cell), a copy of its coefficients
    // and low band, and its models.
    let ctx: u64 = if !opts.codec.uses_context() {
        0
    } else {
        7 * b * b * b * c * (3 * 4 + 4) + b * b * b * 4 * c + (64 << 10)
    };
    let leaf = s * s * s * (voxel.bytes_per_voxel() as u64 + 8 * c) + brick_bufs + zstd + ctx;
    let nodes = u64::from(geom.levels - m) * 12 * (2 * b).pow(3) * c;
    let coarse = (crate::geometry::COARSE_SINGLE_MAX as u64) * 4 * c;
    // The fit pass (before the encode) keeps at most FIT_CELLS cells (plus
    // the brick in hand): a low value and seven coefficients each, and
    // eight accumulators of its solve.
    let fit = if opts.fit_model && opts.codec.uses_context() {
        (FIT_CELLS as u64 + b * b * b) * 32 * c + 8 * (64 << 10)
    } else {
        0
    };
    w * leaf + nodes + coarse + fit
}

type Sink<'a> = &'a (dyn Fn(EncodedPacket) -> Result<(), SinkError> + Sync);
type Progress<'a> = &'a (dyn Fn(u64, u64) + Sync);

/// A low band piece returned up the tree: per component, `dims` samples.
struct Piece {
    dims: [usize; 3],
    planes: Vec<Vec<i32>>,
}

/// Detail cells the fit pass samples, at most (whole bricks of at most
/// this many cells).
pub const FIT_CELLS: usize = 1 << 18;

/// A detail brick kept for the fit.
struct FitSample {
    key: PacketKey,
    /// Extent (level-`k` positions).
    extent: [usize; 3],
    odd: u8,
    /// The level-`k` low band per component.
    low: Vec<Vec<i32>>,
    /// The coefficients in payload order.
    coeffs: Vec<i32>,
}

impl FitSample {
    fn cells(&self) -> usize {
        volume(self.extent)
    }

    fn lows(&self) -> Vec<&[i32]> {
        self.low.iter().map(Vec::as_slice).collect()
    }
}

/// The bricks the fit pass keeps: of the candidates (key hash at most the
/// threshold), those of the smallest hashes whose cells add up to at most
/// [`FIT_CELLS`], whatever order they come in. When the sample would
/// grow past the cap the largest hash goes, and no brick of a hash at
/// or above one that went is taken afterwards.
#[derive(Default)]
struct FitSamples {
    kept: Vec<(u64, FitSample)>,
    cells: usize,
    ceiling: Option<u64>,
}

impl FitSamples {
    fn offer(&mut self, hash: u64, sample: FitSample) {
        if self.ceiling.is_some_and(|c| hash >= c) {
            return;
        }
        self.cells += sample.cells();
        self.kept.push((hash, sample));
        while self.cells > FIT_CELLS {
            let (i, _) = self
                .kept
                .iter()
                .enumerate()
                .max_by_key(|(_, (h, _))| *h)
                .expect("non-empty when over the cap");
            let (h, gone) = self.kept.swap_remove(i);
            self.cells -= gone.cells();
            self.ceiling = Some(self.ceiling.map_or(h, |c| c.min(h)));
        }
    }
}

/// What a pass over the pyramid does with the detail bricks.
enum Pass<'a> {
    /// Code every packet and hand it to the sink.
    Encode(Sink<'a>),
    /// Offer the candidate bricks (hash at most `threshold`) to the fit.
    Fit {
        threshold: u64,
        samples: Mutex<FitSamples>,
    },
}

struct Ctx<'a> {
    source: &'a dyn VoxelSource,
    voxel: VoxelType,
    geom: Geometry,
    m: u32,
    zstd_level: i32,
    policy: CodecPolicy,
    model: CtxModel,
    pass: Pass<'a>,
    progress: Progress<'a>,
    done: AtomicU64,
    total: u64,
    stats: Mutex<Stats>,
    coarse: Option<Mutex<Vec<Vec<i32>>>>,
    /// Cycle buffers of finished leaves, for the next ones: a fresh
    /// multi-MiB buffer costs a page fault per 4 KiB page on first touch
    /// (1.4-6 µs each on the virtual machines measured, docs/codec.md 5.8;
    /// 6 600 of them in a quick encode of the MNI brain). Dropped with the
    /// pass.
    spare: Mutex<Vec<Vec<i32>>>,
}

/// Encodes a source block by block, handing every packet to `sink` (from
/// several threads, in no particular order) and reporting level-0 voxels
/// done to `progress`.
///
/// # Errors
/// [`EncodeError`] from the options, the source or the sink; the first
/// error stops the encode.
pub fn encode(
    source: &dyn VoxelSource,
    opts: &EncodeOptions,
    sink: Sink<'_>,
    progress: Progress<'_>,
) -> Result<EncodeSummary, EncodeError> {
    let voxel = source.voxel();
    let geom = Geometry::new(source.dims(), voxel, opts.levels, opts.brick)?;
    if opts.max_block_edge < geom.b() {
        return Err(CodecError::BlockEdge {
            max_block_edge: opts.max_block_edge,
            brick: opts.brick,
        }
        .into());
    }
    let m = leaf_levels(&geom, opts.max_block_edge.min(1024));
    let fitting = opts.fit_model && opts.codec.uses_context();
    // With a fit pass, the source is read twice: the fit reports the first
    // half of the work, the encode the second, so that progress moves
    // from the start and never goes back.
    let fit_progress = |done: u64, total: u64| progress(done, 2 * total);
    let encode_progress = |done: u64, total: u64| progress(total + done, 2 * total);
    let model = if fitting {
        fit_model(source, &geom, m, opts, &fit_progress)?
    } else {
        CtxModel::default()
    };
    let encode_progress: Progress<'_> = if fitting { &encode_progress } else { progress };
    let ctx = Ctx::new(
        source,
        geom,
        m,
        opts,
        model,
        Pass::Encode(sink),
        encode_progress,
    );
    ctx.run()?;
    let stats = ctx.stats.into_inner().unwrap_or_else(|e| e.into_inner());
    let source_kind = if voxel.components() > 1 {
        HistogramSource::Luma
    } else {
        HistogramSource::Value
    };
    let histogram = Histogram::from_table(
        source_kind,
        &stats.table,
        histogram_offset(voxel),
        histogram_shift(voxel),
    );
    let value_range = if stats.min > stats.max {
        [0.0, 0.0]
    } else {
        [stats.min as f64, stats.max as f64]
    };
    Ok(EncodeSummary {
        geometry: geom,
        voxel,
        spacing: source.spacing(),
        origin: source.origin(),
        orientation: source.orientation(),
        value_range,
        histogram,
        packets: geom.packet_count(),
        leaf_levels: m,
        block_edge: geom.b() << m,
        model: ctx.model,
    })
}

/// Encodes a source in memory: the summary and every packet, in the
/// canonical order (for tests, benchmarks and small volumes; a store
/// writes packets as they come instead).
///
/// # Errors
/// As [`encode`].
pub fn encode_in_memory(
    source: &dyn VoxelSource,
    opts: &EncodeOptions,
) -> Result<(EncodeSummary, Vec<EncodedPacket>), EncodeError> {
    let packets = Mutex::new(Vec::new());
    let summary = encode(
        source,
        opts,
        &|p| {
            packets.lock().unwrap_or_else(|e| e.into_inner()).push(p);
            Ok(())
        },
        &|_, _| {},
    )?;
    let mut packets = packets.into_inner().unwrap_or_else(|e| e.into_inner());
    let g = summary.geometry;
    packets.sort_by_key(|p| g.key_index(&p.key));
    Ok((summary, packets))
}

impl EncodeSummary {
    /// An empty reconstructor for the encoded volume: its geometry, voxel
    /// type, placement and prediction weights.
    pub fn reconstructor(&self) -> crate::Reconstructor {
        crate::Reconstructor::from_geometry(self.geometry, self.voxel)
            .with_model(self.model.clone())
            .with_spacing(self.spacing)
            .with_origin(self.origin)
            .with_orientation(self.orientation)
    }
}

/// The fit pass: walks the pyramid like the encode, keeps the detail
/// bricks a hash of their key picks (about [`FIT_CELLS`] cells, bricks of
/// at most that many), and fits the prediction weights to them
/// ([`ModelFit`]). Deterministic: the samples are sorted by key and
/// summed in fixed chunks in order, whatever the threads.
fn fit_model(
    source: &dyn VoxelSource,
    geom: &Geometry,
    m: u32,
    opts: &EncodeOptions,
    progress: Progress<'_>,
) -> Result<CtxModel, EncodeError> {
    let cells: usize = (1..=geom.levels)
        .map(|k| volume(geom.band_dims(k)))
        .sum::<usize>()
        .max(1);
    // Twice as many candidates as the sample holds: the cap, not chance,
    // sets its size.
    let rate = (2.0 * FIT_CELLS as f64 / cells as f64).min(1.0);
    let threshold = (rate * u64::MAX as f64) as u64;
    let ctx = Ctx::new(
        source,
        *geom,
        m,
        opts,
        CtxModel::default(),
        Pass::Fit {
            threshold,
            samples: Mutex::new(FitSamples::default()),
        },
        progress,
    );
    ctx.run()?;
    let Pass::Fit { samples, .. } = ctx.pass else {
        unreachable!("a fit pass")
    };
    let mut samples: Vec<FitSample> = samples
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .kept
        .into_iter()
        .map(|(_, s)| s)
        .collect();
    if samples.is_empty() {
        return Ok(CtxModel::default());
    }
    samples.sort_by_key(|s| (s.key.level, s.key.brick[2], s.key.brick[1], s.key.brick[0]));
    let builtin = CtxModel::default();
    let all: Vec<&FitSample> = samples.iter().collect();
    let fit_from = |samples: &[&FitSample], start: &CtxModel| {
        let mut model = start.clone();
        for _ in 0..FIT_ROUNDS {
            model = fit_round(samples, model);
        }
        model
    };
    let fit = |samples: &[&FitSample]| fit_from(samples, &builtin);
    let cells_of = |samples: &[&FitSample]| samples.iter().map(|s| s.cells()).sum::<usize>();
    // The weights are kept only where they code the volume smaller by more
    // than the manifest spends on them. Judged on the bricks they were
    // fitted on they would always look better, so unless the sample is the
    // whole volume, every third brick is held out: weights fitted on the
    // others code it with and without, the difference scaled to the
    // volume decides, and the weights kept are then fitted on all.
    let model = if cells_of(&all) == cells {
        // A small volume (the whole of it sampled) may gain less than the
        // extended weights' 280 numbers cost; then weights without them
        // (parameter-1 packets) may still pay.
        let builtin_bytes = coded_bytes(&all, &builtin) as f64;
        let pays = |model: CtxModel| {
            let saved = builtin_bytes - coded_bytes(&all, &model) as f64;
            (saved > model_json_bytes(&model) as f64).then_some(model)
        };
        pays(fit(&all)).or_else(|| {
            let plain = CtxModel::new(*builtin.pred(), *builtin.mag()).expect("built-in weights");
            pays(fit_from(&all, &plain))
        })
    } else {
        let held: Vec<&FitSample> = all.iter().skip(2).step_by(3).copied().collect();
        let rest: Vec<&FitSample> = all
            .iter()
            .enumerate()
            .filter(|(i, _)| i % 3 != 2)
            .map(|(_, s)| *s)
            .collect();
        let trial = fit(&rest);
        let saved = (coded_bytes(&held, &builtin) as f64 - coded_bytes(&held, &trial) as f64)
            * cells as f64
            / cells_of(&held).max(1) as f64;
        (saved > model_json_bytes(&trial) as f64).then(|| fit(&all))
    };
    Ok(model.unwrap_or(builtin))
}

/// The codec-2 payload bytes of the sampled bricks with `model`.
fn coded_bytes(samples: &[&FitSample], model: &CtxModel) -> usize {
    let code = |s: &&FitSample| {
        crate::ctx::encode_detail(s.extent, s.odd, &s.lows(), &s.coeffs, model).len()
    };
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        samples.par_iter().map(code).sum()
    }
    #[cfg(not(feature = "parallel"))]
    samples.iter().map(code).sum()
}

/// About the bytes the weights take in the manifest's JSON.
fn model_json_bytes(model: &CtxModel) -> usize {
    // Each number: its digits, a minus sign where negative, and a comma.
    let written = |v: i64| v.unsigned_abs().max(1).ilog10() as usize + 2 + usize::from(v < 0);
    let pred = model.pred_flat().into_iter().map(i64::from);
    let mag = model.mag_flat().into_iter().map(i64::from);
    let ext = model.has_ext().then(|| model.ext_flat());
    let ext_bytes = ext.as_ref().map_or(0, |x| {
        x.iter().map(|&v| written(v.into())).sum::<usize>() + r#","ext":[]"#.len()
    });
    pred.chain(mag).map(written).sum::<usize>()
        + ext_bytes
        + r#","codec_model":{"pred":[],"mag":[]}"#.len()
}

/// Rounds of reweighted least squares: each weights the samples by the
/// residuals of the weights before (the first by the built-in ones).
pub const FIT_ROUNDS: usize = 2;

/// One round of the fit on the samples (sorted), in fixed chunks summed in
/// order.
fn fit_round(samples: &[&FitSample], start: CtxModel) -> CtxModel {
    const CHUNKS: usize = 8;
    let per = samples.len().div_ceil(CHUNKS);
    let chunks: Vec<&[&FitSample]> = samples.chunks(per).collect();
    let fit_chunk = |chunk: &&[&FitSample]| {
        let mut fit = ModelFit::new(start.clone());
        for s in chunk.iter() {
            fit.add_detail(s.extent, s.odd, &s.lows(), &s.coeffs);
        }
        fit
    };
    #[cfg(feature = "parallel")]
    let fits: Vec<ModelFit> = {
        use rayon::prelude::*;
        chunks.par_iter().map(fit_chunk).collect()
    };
    #[cfg(not(feature = "parallel"))]
    let fits: Vec<ModelFit> = chunks.iter().map(fit_chunk).collect();
    let mut total = ModelFit::new(start.clone());
    for f in &fits {
        total.merge(f);
    }
    total.solve()
}

/// A hash of a packet key, uniform over `u64` (SplitMix64 finaliser).
fn key_hash(key: &PacketKey) -> u64 {
    let mut x = u64::from(key.level)
        ^ u64::from(key.brick[0]) << 8
        ^ u64::from(key.brick[1]) << 29
        ^ u64::from(key.brick[2]) << 50;
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

fn for_each_maybe_parallel<T: Sync>(
    items: &[T],
    f: impl Fn(&T) -> Result<(), EncodeError> + Sync + Send,
) -> Result<(), EncodeError> {
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        items.par_iter().try_for_each(f)
    }
    #[cfg(not(feature = "parallel"))]
    items.iter().try_for_each(f)
}

fn raster(g: [usize; 3]) -> Vec<[usize; 3]> {
    let mut out = Vec::with_capacity(g.iter().product());
    for z in 0..g[2] {
        for y in 0..g[1] {
            for x in 0..g[0] {
                out.push([x, y, z]);
            }
        }
    }
    out
}

fn volume(n: [usize; 3]) -> usize {
    n[0] * n[1] * n[2]
}

impl<'a> Ctx<'a> {
    fn new(
        source: &'a dyn VoxelSource,
        geom: Geometry,
        m: u32,
        opts: &EncodeOptions,
        model: CtxModel,
        pass: Pass<'a>,
        progress: Progress<'a>,
    ) -> Ctx<'a> {
        let voxel = source.voxel();
        Ctx {
            source,
            voxel,
            geom,
            m,
            zstd_level: opts.zstd_level,
            policy: opts.codec,
            model,
            pass,
            progress,
            done: AtomicU64::new(0),
            total: geom.dims.voxel_count().unwrap_or(0) as u64,
            stats: Mutex::new(Stats::new(voxel)),
            coarse: (!geom.coarse_split()).then(|| {
                Mutex::new(vec![
                    vec![0i32; volume(geom.coarse_dims())];
                    geom.components
                ])
            }),
            spare: Mutex::new(Vec::new()),
        }
    }

    /// A buffer of `len` values for a forward cycle to overwrite: a spare
    /// one where one is large enough (its old values left in place), else
    /// a new one.
    fn cycle_buffer(&self, len: usize) -> Vec<i32> {
        let mut spare = self.spare.lock().unwrap_or_else(|e| e.into_inner());
        // The smallest that fits, so that large buffers go to large leaves.
        let fit = (0..spare.len())
            .filter(|&i| spare[i].capacity() >= len)
            .min_by_key(|&i| spare[i].capacity());
        let mut v = match fit {
            Some(i) => spare.swap_remove(i),
            None => Vec::new(),
        };
        drop(spare);
        if v.len() > len {
            v.truncate(len);
        } else {
            v.resize(len, 0);
        }
        v
    }

    /// Hands buffers back for [`Ctx::cycle_buffer`].
    fn give_back(&self, buffers: impl IntoIterator<Item = Vec<i32>>) {
        self.spare
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .extend(buffers);
    }

    /// One pass over the pyramid: every leaf and node, then the coarse band.
    fn run(&self) -> Result<(), EncodeError> {
        let l = self.geom.levels;
        // Nodes of level L cover B³ level-L positions: the grid of level-L
        // detail bricks, which is also the coarse grid when it is split.
        let grid = self.geom.grid(PacketKind::Detail, l);
        let tops: Vec<[usize; 3]> = raster(grid);
        if l == self.m {
            for_each_maybe_parallel(&tops, |b| {
                let p = self.leaf(*b)?;
                self.top(*b, p)
            })?;
        } else {
            for b in &tops {
                let p = self.node(l, *b)?;
                self.top(*b, p)?;
            }
        }
        if let Some(coarse) = &self.coarse {
            let planes = std::mem::take(&mut *coarse.lock().unwrap_or_else(|e| e.into_inner()));
            let key = PacketKey {
                kind: PacketKind::Coarse,
                level: l,
                brick: [0; 3],
            };
            let flat: Vec<i32> = planes.concat();
            self.emit(key, &flat, None)?;
        }
        Ok(())
    }

    fn emit(
        &self,
        key: PacketKey,
        coeffs: &[i32],
        low: Option<&[&[i32]]>,
    ) -> Result<(), EncodeError> {
        let Pass::Encode(sink) = &self.pass else {
            return Ok(());
        };
        let e = self
            .geom
            .brick_box(&key)
            .dims()
            .to_array()
            .map(|v| v as u32);
        let odd = self.geom.odd_mask(&key);
        let bytes = encode_packet_with(
            key,
            self.geom.components as u8,
            odd,
            e,
            coeffs,
            low,
            &self.model,
            self.policy,
            self.zstd_level,
        );
        sink(EncodedPacket { key, bytes }).map_err(|source| EncodeError::Sink { key, source })
    }

    /// Emits the detail brick `key` from cycle outputs laid over `h`
    /// positions, the brick starting at local position `at`.
    fn emit_detail(
        &self,
        key: PacketKey,
        outs: &[Vec<i32>],
        h: [usize; 3],
        at: [usize; 3],
    ) -> Result<(), EncodeError> {
        let e = self.geom.brick_box(&key).dims().to_array();
        let odd = self.geom.odd_mask(&key);
        if let Pass::Fit { threshold, samples } = &self.pass {
            let hash = key_hash(&key);
            let ceiling = samples.lock().unwrap_or_else(|e| e.into_inner()).ceiling;
            if hash > *threshold || volume(e) > FIT_CELLS || ceiling.is_some_and(|c| hash >= c) {
                return Ok(());
            }
        }
        let hn = volume(h);
        let mut coeffs = Vec::with_capacity(self.geom.coefficient_count(&key));
        let mut lows: Vec<Vec<i32>> = Vec::new();
        if self.policy.uses_context() {
            for out in outs {
                let mut low = Vec::with_capacity(volume(e));
                for z in 0..e[2] {
                    for y in 0..e[1] {
                        let i = ((at[2] + z) * h[1] + at[1] + y) * h[0] + at[0];
                        low.extend_from_slice(&out[i..i + e[0]]);
                    }
                }
                lows.push(low);
            }
        }
        for out in outs {
            for s in 1..8 {
                let es = subband_extent(e, odd, s);
                let sub = &out[s * hn..(s + 1) * hn];
                for z in 0..es[2] {
                    for y in 0..es[1] {
                        let i = ((at[2] + z) * h[1] + at[1] + y) * h[0] + at[0];
                        coeffs.extend_from_slice(&sub[i..i + es[0]]);
                    }
                }
            }
        }
        if let Pass::Fit { samples, .. } = &self.pass {
            if !lows.is_empty() {
                samples.lock().unwrap_or_else(|e| e.into_inner()).offer(
                    key_hash(&key),
                    FitSample {
                        key,
                        extent: e,
                        odd,
                        low: lows,
                        coeffs,
                    },
                );
            }
            return Ok(());
        }
        let low: Vec<&[i32]> = lows.iter().map(Vec::as_slice).collect();
        self.emit(key, &coeffs, (!low.is_empty()).then_some(&low[..]))
    }

    fn top(&self, b: [usize; 3], p: Piece) -> Result<(), EncodeError> {
        let l = self.geom.levels;
        match &self.coarse {
            None => {
                let key = PacketKey {
                    kind: PacketKind::Coarse,
                    level: l,
                    brick: b.map(|v| v as u32),
                };
                self.emit(key, &p.planes.concat(), None)
            }
            Some(coarse) => {
                let cd = self.geom.coarse_dims();
                let at = b.map(|v| v * self.geom.b());
                let mut coarse = coarse.lock().unwrap_or_else(|e| e.into_inner());
                for (dst, src) in coarse.iter_mut().zip(&p.planes) {
                    place(dst, cd, at, src, p.dims);
                }
                Ok(())
            }
        }
    }

    /// A leaf: level-0 block `b` (in level-`m` brick coordinates).
    fn leaf(&self, b: [usize; 3]) -> Result<Piece, EncodeError> {
        let s = self.geom.b() << self.m;
        let n = self.geom.dims.to_array();
        let roi = Box3::new(
            b.map(|v| v * s),
            std::array::from_fn(|a| ((b[a] + 1) * s).min(n[a])),
        );
        // 8-bit voxels held in memory go through the first cycle in place:
        // the copy of the box cost a pass over it and, on a leaf's fresh
        // buffer, a page fault per 4 KiB.
        if let (VoxelType::U8, 1.., Some(whole)) = (self.voxel, self.m, self.source.in_memory()) {
            if whole.voxel() == VoxelType::U8 && whole.dims() == self.geom.dims {
                return self.leaf_in_place(whole, b, roi);
            }
        }
        let vol = self
            .source
            .read_box(&roi)
            .map_err(|source| EncodeError::Source { roi, source })?;
        if vol.dims() != roi.dims() || vol.voxel() != self.voxel {
            return Err(EncodeError::SourceShape {
                roi,
                detail: format!(
                    "got {} {}, expected {} {}",
                    vol.dims(),
                    vol.voxel(),
                    roi.dims(),
                    self.voxel
                ),
            });
        }
        let mut dims = roi.dims().to_array();
        let mut stats = Stats::new(self.voxel);
        // Scalar types go through the first cycle from their own width; colour
        // types are split into i32 planes first.
        let (first, done_levels) = match (self.voxel, self.m) {
            (_, 0) => (None, 0),
            (VoxelType::U8, _) => {
                stats.add_exact(vol.data());
                (Some(self.first_cycle(vol.data(), dims)), 1)
            }
            (VoxelType::U16, _) => {
                let v: Vec<u16> = vol
                    .data()
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect();
                stats.add_exact(&v);
                (Some(self.first_cycle(&v, dims)), 1)
            }
            (VoxelType::I16, _) => {
                let v: Vec<i16> = vol
                    .data()
                    .chunks_exact(2)
                    .map(|c| i16::from_le_bytes([c[0], c[1]]))
                    .collect();
                stats.add_exact(&v);
                (Some(self.first_cycle(&v, dims)), 1)
            }
            _ => (None, 0),
        };
        // Each plane of `cur` holds the samples of the current level in its
        // first `volume(dims)` values: after a cycle, its low band.
        let cur: Vec<Vec<i32>> = match first {
            Some(outs) => {
                let h = half_dims(dims);
                self.emit_level(b, 1, &outs, h)?;
                dims = h;
                outs
            }
            None => {
                let p = to_planar(vol.data(), self.voxel);
                stats.add(self.voxel, vol.data(), &p);
                p
            }
        };
        drop(vol);
        self.leaf_rest(b, &roi, &stats, cur, dims, done_levels)
    }

    /// [`Ctx::leaf`] of an 8-bit leaf of a volume held in memory, its first
    /// cycle reading the voxels where they are.
    fn leaf_in_place(
        &self,
        whole: &Volume,
        b: [usize; 3],
        roi: Box3,
    ) -> Result<Piece, EncodeError> {
        let n = self.geom.dims.to_array();
        let dims = roi.dims().to_array();
        let pitch = [n[0], n[0] * n[1]];
        let start = roi.min[2] * pitch[1] + roi.min[1] * pitch[0] + roi.min[0];
        let src = &whole.data()[start..];
        let mut stats = Stats::new(self.voxel);
        stats.add_exact_rows((0..dims[2]).flat_map(|z| {
            (0..dims[1]).map(move |y| &src[z * pitch[1] + y * pitch[0]..][..dims[0]])
        }));
        let h = half_dims(dims);
        let mut out = self.cycle_buffer(8 * volume(h));
        forward_cycle_strided(src, dims, pitch, &mut out);
        let outs = vec![out];
        self.emit_level(b, 1, &outs, h)?;
        self.leaf_rest(b, &roi, &stats, outs, h, 1)
    }

    /// The rest of a leaf after its first cycle (or none): its voxels'
    /// statistics merged, its remaining cycles, its low band returned.
    fn leaf_rest(
        &self,
        b: [usize; 3],
        roi: &Box3,
        stats: &Stats,
        mut cur: Vec<Vec<i32>>,
        mut dims: [usize; 3],
        mut done_levels: u32,
    ) -> Result<Piece, EncodeError> {
        self.stats
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .merge(stats);
        while done_levels < self.m {
            let k = done_levels + 1;
            let h = half_dims(dims);
            let outs: Vec<Vec<i32>> = cur
                .iter()
                .map(|p| {
                    let mut out = self.cycle_buffer(8 * volume(h));
                    forward_cycle(&p[..volume(dims)], dims, &mut out);
                    out
                })
                .collect();
            self.give_back(std::mem::replace(&mut cur, outs));
            self.emit_level(b, k, &cur, h)?;
            dims = h;
            done_levels = k;
        }
        let voxels = volume(roi.dims().to_array()) as u64;
        let done = self.done.fetch_add(voxels, Ordering::Relaxed) + voxels;
        (self.progress)(done, self.total);
        // The piece waits for its siblings: only its samples go up.
        let n = volume(dims);
        if cur.iter().all(|p| p.len() == n) {
            return Ok(Piece { dims, planes: cur });
        }
        let planes = cur.iter().map(|p| p[..n].to_vec()).collect();
        self.give_back(cur);
        Ok(Piece { dims, planes })
    }

    /// The first cycle of a one-component leaf, from its own sample width.
    fn first_cycle<T: Copy + Into<i32>>(&self, src: &[T], dims: [usize; 3]) -> Vec<Vec<i32>> {
        let mut out = self.cycle_buffer(8 * volume(half_dims(dims)));
        forward_cycle_from(src, dims, &mut out);
        vec![out]
    }

    /// Emits the detail bricks of level `k` of leaf `b` from its cycle output.
    fn emit_level(
        &self,
        b: [usize; 3],
        k: u32,
        outs: &[Vec<i32>],
        h: [usize; 3],
    ) -> Result<(), EncodeError> {
        let bb = self.geom.b();
        let scale = 1usize << (self.m - k);
        for j in raster(h.map(|v| v.div_ceil(bb))) {
            let key = PacketKey {
                kind: PacketKind::Detail,
                level: k,
                brick: std::array::from_fn(|a| (b[a] * scale + j[a]) as u32),
            };
            self.emit_detail(key, outs, h, j.map(|v| v * bb))?;
        }
        Ok(())
    }

    /// A node of level `k > m` at brick coordinates `b`.
    fn node(&self, k: u32, b: [usize; 3]) -> Result<Piece, EncodeError> {
        let bb = self.geom.b();
        let parent = self.geom.band_dims(k - 1);
        let min = b.map(|v| 2 * v * bb);
        let n: [usize; 3] = std::array::from_fn(|a| (min[a] + 2 * bb).min(parent[a]) - min[a]);
        let c = self.geom.components;
        let mut buf = vec![vec![0i32; volume(n)]; c];
        let children: Vec<[usize; 3]> = (0..8)
            .map(|i| std::array::from_fn(|a| 2 * b[a] + (i >> a & 1)))
            .filter(|ch: &[usize; 3]| (0..3).all(|a| ch[a] * bb < parent[a]))
            .collect();
        let mut put = |ch: &[usize; 3], p: Piece| {
            let at = std::array::from_fn(|a| (ch[a] - 2 * b[a]) * bb);
            for (dst, src) in buf.iter_mut().zip(&p.planes) {
                place(dst, n, at, src, p.dims);
            }
        };
        if k - 1 == self.m {
            #[cfg(feature = "parallel")]
            let pieces: Vec<Piece> = {
                use rayon::prelude::*;
                children
                    .par_iter()
                    .map(|ch| self.leaf(*ch))
                    .collect::<Result<_, _>>()?
            };
            #[cfg(not(feature = "parallel"))]
            let pieces: Vec<Piece> = children
                .iter()
                .map(|ch| self.leaf(*ch))
                .collect::<Result<_, _>>()?;
            for (ch, p) in children.iter().zip(pieces) {
                put(ch, p);
            }
        } else {
            for ch in &children {
                let p = self.node(k - 1, *ch)?;
                put(ch, p);
            }
        }
        let h = half_dims(n);
        let hn = volume(h);
        let outs: Vec<Vec<i32>> = buf
            .iter()
            .map(|p| {
                let mut out = self.cycle_buffer(8 * hn);
                forward_cycle(p, n, &mut out);
                out
            })
            .collect();
        drop(buf);
        let key = PacketKey {
            kind: PacketKind::Detail,
            level: k,
            brick: b.map(|v| v as u32),
        };
        self.emit_detail(key, &outs, h, [0; 3])?;
        let planes = outs.iter().map(|o| o[..hn].to_vec()).collect();
        self.give_back(outs);
        Ok(Piece { dims: h, planes })
    }
}

/// Copies `src` (extent `sd`) into `dst` (extent `dd`) at `at`.
fn place(dst: &mut [i32], dd: [usize; 3], at: [usize; 3], src: &[i32], sd: [usize; 3]) {
    for z in 0..sd[2] {
        for y in 0..sd[1] {
            let d = ((at[2] + z) * dd[1] + at[1] + y) * dd[0] + at[0];
            let s = (z * sd[1] + y) * sd[0];
            dst[d..d + sd[0]].copy_from_slice(&src[s..s + sd[0]]);
        }
    }
}
