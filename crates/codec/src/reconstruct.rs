//! Progressive reconstruction from packets received in any order.

use crate::ctx::CtxModel;
use crate::geometry::{subband_extent, subband_total, Geometry, PacketKey, PacketKind};
use crate::manifest::{Manifest, ManifestError};
use crate::packet::{
    decode_payload_low, Coeffs, DecodedPacket, DetailContext, PacketError, PacketHeader,
};
use crate::transform::{inv_x, inverse_x_rows, inverse_zy, Lane, XRows};
use crate::voxels::write_row;
use crate::CodecError;
use std::sync::Arc;
use volstream_volume::{Box3, RoiError, Volume, VolumeError, VoxelType};

/// Output tiles of [`Reconstructor::extract`], in level-`T` positions per
/// axis: each tile is reconstructed on its own, so the scratch memory of an
/// extraction is a few tiles, whatever the ROI.
pub const TILE: usize = 64;
/// Tiles are this much longer along x: rows of the last inverse cycle go
/// straight to the output, and longer rows spread its per-row work.
const TILE_X: usize = 4 * TILE;

/// Packets a tile reads besides those the reconstructor holds: the finest
/// ones that [`Reconstructor::extract_fetching`] fetched for it.
type Overlay = [(PacketKey, Arc<Coeffs>)];

/// The fetch of [`Reconstructor::extract`], which has none.
type NoFetch = dyn Fn(&PacketKey) -> Result<Arc<Coeffs>, ReconstructError> + Sync;

/// Errors of reconstruction.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum ReconstructError {
    /// The packet bytes are damaged or not a packet.
    #[error(transparent)]
    Packet(#[from] PacketError),
    /// A valid packet that does not fit this volume's geometry.
    #[error("{key} does not belong to this volume: {detail}")]
    Foreign {
        /// The packet.
        key: PacketKey,
        /// What does not fit.
        detail: String,
    },
    /// A packet the request needs has not been received.
    #[error("level {level} of roi {roi} needs the {key}, which has not been received")]
    Missing {
        /// The first missing packet.
        key: PacketKey,
        /// Level asked for.
        level: u32,
        /// ROI asked for (level-0 voxels).
        roi: Box3,
    },
    /// The ROI is empty or leaves the volume.
    #[error("roi {roi} does not fit the volume: {source}")]
    Roi {
        /// The ROI asked for.
        roi: Box3,
        /// Why.
        source: RoiError,
    },
    /// The level is beyond the coarsest level.
    #[error("level {level} is beyond the coarsest level {levels}")]
    Level {
        /// Level asked for.
        level: u32,
        /// Levels of the volume.
        levels: u32,
    },
    /// The manifest cannot be used.
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    /// The geometry cannot be used.
    #[error(transparent)]
    Geometry(#[from] CodecError),
    /// The output volume could not be built.
    #[error("output volume: {0}")]
    Volume(#[from] VolumeError),
    /// A codec-2 packet cannot be decoded yet: the coarser packets that give
    /// the low band of its brick have not all been received.
    #[error(
        "{key} cannot be decoded before the {needs}, which gives part of the low band of its brick"
    )]
    NotReady {
        /// The packet.
        key: PacketKey,
        /// The first coarser packet missing.
        needs: PacketKey,
    },
}

/// What a reconstructor holds for one packet.
#[derive(Clone, Debug, Default)]
enum Slot {
    /// Not received.
    #[default]
    Empty,
    /// Received (header and CRC checked), waiting for the coarser packets
    /// its decoding needs.
    Pending(Box<[u8]>),
    /// Decoded (shared with a cache of decoded packets, where there is one).
    Ready(Arc<Coeffs>),
}

/// Receives packets one at a time, in any order, and reconstructs boxes.
///
/// A codec-2 detail packet of level `k` needs the level-`k` low band of its
/// brick, which its ancestors give: the coarse packet and the detail
/// bricks of levels `k+1..=L` that cover it. A packet that arrives before
/// them is kept (bytes checked, not decoded) and decoded as soon as the
/// last of them arrives; a packet's arrival decodes any waiting packets it
/// completes, recursively.
///
/// Memory: the decoded coefficients of the packets received (1 byte per
/// coefficient where they fit 8 bits, 2 where 16, 4 otherwise, none for all-zero
/// packets), the bytes of packets waiting for their ancestors, and one slot
/// per packet of the geometry. Extraction works tile by tile ([`TILE`])
/// and needs a few MiB of scratch besides its output.
#[derive(Clone, Debug)]
pub struct Reconstructor {
    geom: Geometry,
    voxel: VoxelType,
    spacing: Option<[f64; 3]>,
    origin: Option<[f64; 3]>,
    orientation: Option<volstream_volume::Orientation>,
    /// The prediction weights of the codec-2 packets.
    model: CtxModel,
    coarse: Vec<Slot>,
    details: Vec<Vec<Slot>>,
    /// Decoded packets per slot: `0..L` detail levels `1..=L`, `L` coarse.
    received: Vec<usize>,
    /// Packets waiting for their ancestors.
    pending: usize,
    /// The same per detail level (index `k - 1`).
    pending_at: Vec<usize>,
    heap: usize,
    /// The last inverse cycle runs on `i16` lanes: every value of a cycle
    /// fits (see [`narrow_lanes`]).
    narrow: bool,
}

/// True when every value an inverse cycle of these voxels passes through
/// fits `i16`. With voxels in `[lo, hi]` and `R = hi - lo`, a cycle's
/// low bands stay in `[lo, hi]` and its details in `[-4R, 4R]` (`R` after
/// the x step, `2R` after y, `4R` after z, as the inverse retraces them):
/// 8-bit components always, 16-bit ones whose range (the manifest's) spans
/// at most 8191, e.g. 12-bit CT and MR. Values outside it (a damaged
/// store) wrap, as all the inverse arithmetic does, and cannot panic.
fn narrow_lanes(voxel: VoxelType, range: Option<[f64; 2]>) -> bool {
    match voxel {
        VoxelType::U8 | VoxelType::I8 | VoxelType::Rgba8 => true,
        VoxelType::U16 | VoxelType::I16 => range.is_some_and(|[lo, hi]| {
            lo >= f64::from(i16::MIN) && hi <= f64::from(i16::MAX) && hi - lo <= 8191.0
        }),
        _ => false,
    }
}

impl Reconstructor {
    /// A reconstructor for the volume a manifest describes (validated
    /// first).
    ///
    /// # Errors
    /// [`ReconstructError::Manifest`] when the manifest is inconsistent.
    pub fn new(manifest: &Manifest) -> Result<Self, ReconstructError> {
        let g = manifest.validate()?;
        Ok(Self::for_manifest(g, manifest))
    }

    /// A reconstructor for a manifest already validated to describe `geom`
    /// ([`Manifest::validate`]): its voxel type, placement and weights.
    pub fn for_manifest(geom: Geometry, manifest: &Manifest) -> Self {
        let mut rec = Self::from_geometry(geom, manifest.voxel);
        rec.narrow = narrow_lanes(manifest.voxel, Some(manifest.value_range));
        rec.with_spacing(manifest.spacing)
            .with_origin(manifest.origin)
            .with_orientation(manifest.orientation)
            .with_model(manifest.ctx_model())
    }

    /// A reconstructor from a bare geometry.
    pub fn from_geometry(geom: Geometry, voxel: VoxelType) -> Self {
        let coarse = vec![Slot::Empty; geom.packets_in(PacketKind::Coarse, geom.levels)];
        let details = (1..=geom.levels)
            .map(|k| vec![Slot::Empty; geom.packets_in(PacketKind::Detail, k)])
            .collect();
        Reconstructor {
            geom,
            voxel,
            spacing: None,
            origin: None,
            orientation: None,
            model: CtxModel::default(),
            coarse,
            details,
            received: vec![0; geom.levels as usize + 1],
            pending: 0,
            pending_at: vec![0; geom.levels as usize],
            heap: 0,
            narrow: narrow_lanes(voxel, None),
        }
    }

    /// Sets the prediction weights of the codec-2 packets (the manifest's
    /// `codec_model`; [`Reconstructor::new`] takes them from there).
    #[must_use]
    pub fn with_model(mut self, model: CtxModel) -> Self {
        self.model = model;
        self
    }

    /// Sets the level-0 spacing given to extracted volumes.
    #[must_use]
    pub fn with_spacing(mut self, spacing: Option<[f64; 3]>) -> Self {
        self.spacing = spacing;
        self
    }

    /// Sets the level-0 origin given to extracted volumes.
    #[must_use]
    pub fn with_origin(mut self, origin: Option<[f64; 3]>) -> Self {
        self.origin = origin;
        self
    }

    /// Sets the axis directions given to extracted volumes (and used to
    /// move their origin).
    #[must_use]
    pub fn with_orientation(mut self, orientation: Option<volstream_volume::Orientation>) -> Self {
        self.orientation = orientation;
        self
    }

    /// The geometry.
    pub fn geometry(&self) -> &Geometry {
        &self.geom
    }

    /// The voxel type of extracted volumes.
    pub fn voxel(&self) -> VoxelType {
        self.voxel
    }

    /// Packets received so far (decoded or waiting for their ancestors).
    pub fn received(&self) -> usize {
        self.received.iter().sum::<usize>() + self.pending
    }

    /// Packets received but not decoded yet: codec-2 packets waiting for
    /// coarser packets.
    pub fn pending(&self) -> usize {
        self.pending
    }

    /// Heap bytes held by decoded coefficients and waiting packets.
    pub fn coefficient_bytes(&self) -> usize {
        self.heap
    }

    fn slot_index(&self, key: &PacketKey) -> usize {
        let g = self.geom.grid(key.kind, key.level);
        (key.brick[2] as usize * g[1] + key.brick[1] as usize) * g[0] + key.brick[0] as usize
    }

    fn slot(&self, key: &PacketKey) -> Option<&Slot> {
        let i = self.slot_index(key);
        match key.kind {
            PacketKind::Coarse => self.coarse.get(i),
            PacketKind::Detail => self.details.get(key.level as usize - 1)?.get(i),
        }
    }

    fn slot_mut(&mut self, key: &PacketKey) -> Option<&mut Slot> {
        let i = self.slot_index(key);
        match key.kind {
            PacketKind::Coarse => self.coarse.get_mut(i),
            PacketKind::Detail => self.details.get_mut(key.level as usize - 1)?.get_mut(i),
        }
    }

    fn coeffs(&self, key: &PacketKey) -> Option<&Coeffs> {
        match self.slot(key) {
            Some(Slot::Ready(c)) => Some(c),
            _ => None,
        }
    }

    /// True when `key` has been received (decoded or waiting).
    pub fn has(&self, key: &PacketKey) -> bool {
        self.geom.contains(key) && matches!(self.slot(key), Some(Slot::Ready(_) | Slot::Pending(_)))
    }

    /// True when `key` has been received and decoded.
    pub fn is_decoded(&self, key: &PacketKey) -> bool {
        self.geom.contains(key) && matches!(self.slot(key), Some(Slot::Ready(_)))
    }

    /// Checks a parsed header against the geometry.
    ///
    /// # Errors
    /// [`ReconstructError::Foreign`] naming what does not fit.
    pub fn check_header(&self, h: &PacketHeader) -> Result<(), ReconstructError> {
        let key = h.key;
        let foreign = |detail: String| Err(ReconstructError::Foreign { key, detail });
        if !self.geom.contains(&key) {
            return foreign(format!(
                "the volume has {} levels and a brick grid of {:?} there",
                self.geom.levels,
                if (1..=self.geom.levels).contains(&key.level) {
                    self.geom.grid(key.kind, key.level)
                } else {
                    [0; 3]
                }
            ));
        }
        if usize::from(h.components) != self.geom.components {
            return foreign(format!(
                "{} components, the volume has {}",
                h.components, self.geom.components
            ));
        }
        let e = self
            .geom
            .brick_box(&key)
            .dims()
            .to_array()
            .map(|v| v as u32);
        if h.extent != e {
            return foreign(format!("extent {:?}, the brick has {e:?}", h.extent));
        }
        let odd = self.geom.odd_mask(&key);
        if h.odd_mask != odd {
            return foreign(format!("odd mask {}, the brick has {odd}", h.odd_mask));
        }
        Ok(())
    }

    /// Parses, checks, decodes and keeps one packet. A packet received
    /// before is ignored (and not decoded again). A codec-2 detail packet
    /// whose coarser packets have not all arrived is kept and decoded when
    /// they have; a packet that completes waiting packets decodes them.
    ///
    /// # Errors
    /// [`ReconstructError::Packet`] for damaged bytes (of this packet, or of
    /// a waiting packet it let decode: the error names that one),
    /// [`ReconstructError::Foreign`] for a packet of another volume.
    pub fn push_packet(&mut self, bytes: &[u8]) -> Result<PacketKey, ReconstructError> {
        let h = PacketHeader::parse(bytes)?;
        self.check_header(&h)?;
        if self.has(&h.key) {
            return Ok(h.key);
        }
        if h.needs_low_band() && self.first_missing_ancestor(&h.key).is_some() {
            let key = h.key;
            self.heap += bytes.len();
            self.pending += 1;
            self.pending_at[key.level as usize - 1] += 1;
            if let Some(slot) = self.slot_mut(&key) {
                *slot = Slot::Pending(bytes.into());
            }
            return Ok(key);
        }
        let p = self.decode(&h, bytes)?;
        self.insert(p)
    }

    /// Decodes a packet whose header [`PacketHeader::parse`] accepted and
    /// [`Reconstructor::check_header`] found to fit, giving a codec-2
    /// detail packet the low band of its brick from the packets decoded
    /// so far. Takes `&self`, so packets of one level can be decoded in
    /// parallel once the coarser levels are in.
    ///
    /// # Errors
    /// [`ReconstructError::NotReady`] when a coarser packet it needs has
    /// not been decoded; [`ReconstructError::Packet`] for a damaged payload.
    pub fn decode(
        &self,
        h: &PacketHeader,
        bytes: &[u8],
    ) -> Result<DecodedPacket, ReconstructError> {
        if !h.needs_low_band() {
            return Ok(decode_payload_low(h, bytes, None)?);
        }
        if let Some(needs) = self.first_missing_ancestor(&h.key) {
            return Err(ReconstructError::NotReady { key: h.key, needs });
        }
        let low = self.low_band(&h.key);
        Ok(decode_payload_low(
            h,
            bytes,
            Some(DetailContext {
                low: &low,
                model: &self.model,
            }),
        )?)
    }

    /// What a packet needs to be decoded away from this reconstructor (on
    /// another thread or Web Worker, by
    /// [`Reconstructor::decode_detached`] of a reconstructor of the same
    /// manifest): the low band of its brick, per component, for a codec-2
    /// detail packet; `None` for a packet that needs nothing but its bytes.
    ///
    /// # Errors
    /// As [`Reconstructor::check_header`];
    /// [`ReconstructError::NotReady`] when a coarser packet it needs has
    /// not been decoded here.
    pub fn low_band_of(&self, h: &PacketHeader) -> Result<Option<Vec<Vec<i32>>>, ReconstructError> {
        Ok(self.detachable(h)?.then(|| self.low_band(&h.key)))
    }

    /// [`Reconstructor::low_band_of`] without making the low band: whether
    /// the packet needs one (and this reconstructor can give it now).
    ///
    /// # Errors
    /// As [`Reconstructor::low_band_of`].
    pub fn detachable(&self, h: &PacketHeader) -> Result<bool, ReconstructError> {
        self.check_header(h)?;
        if !h.needs_low_band() {
            return Ok(false);
        }
        if let Some(needs) = self.first_missing_ancestor(&h.key) {
            return Err(ReconstructError::NotReady { key: h.key, needs });
        }
        Ok(true)
    }

    /// Decodes a packet with the low band that [`Reconstructor::low_band_of`]
    /// of the reconstructor holding its coarser packets gave (`None` for a
    /// packet that needs none): the same coefficients as
    /// [`Reconstructor::push_packet`] there, for
    /// [`Reconstructor::insert`] there. This reconstructor needs to hold
    /// nothing; it gives the geometry and the prediction weights.
    ///
    /// # Errors
    /// As [`Reconstructor::check_header`]; [`ReconstructError::Foreign`]
    /// for a low band missing, given where none is needed, or not of the
    /// brick's shape; [`ReconstructError::Packet`] for a damaged payload.
    pub fn decode_detached(
        &self,
        h: &PacketHeader,
        bytes: &[u8],
        low: Option<&[Vec<i32>]>,
    ) -> Result<DecodedPacket, ReconstructError> {
        self.check_header(h)?;
        let foreign = |detail: String| Err(ReconstructError::Foreign { key: h.key, detail });
        let low = match (h.needs_low_band(), low) {
            (false, None) => return Ok(decode_payload_low(h, bytes, None)?),
            (false, Some(_)) => return foreign("a low band given where none is needed".into()),
            (true, None) => return foreign("no low band given for a codec-2 detail packet".into()),
            (true, Some(low)) => low,
        };
        let cells: usize = h.extent.iter().map(|&n| n as usize).product();
        if low.len() != self.geom.components || low.iter().any(|c| c.len() != cells) {
            return foreign(format!(
                "a low band of {} components of {:?} values, the brick has {} of {cells}",
                low.len(),
                low.iter().map(Vec::len).collect::<Vec<_>>(),
                self.geom.components
            ));
        }
        Ok(decode_payload_low(
            h,
            bytes,
            Some(DetailContext {
                low,
                model: &self.model,
            }),
        )?)
    }

    /// The first packet, coarse to fine, of those whose coefficients give
    /// the level-`k` low band of detail brick `key`, that is not decoded:
    /// the coarse brick and the detail bricks of levels `L..=k+1` covering
    /// it. `None` when all are.
    pub fn first_missing_ancestor(&self, key: &PacketKey) -> Option<PacketKey> {
        if key.kind == PacketKind::Coarse || !self.geom.contains(key) {
            return None;
        }
        let bx = self.geom.brick_box(key);
        let l = self.geom.levels;
        if let Err(k) = self.level_complete(PacketKind::Coarse, l, &bx.at_level(l - key.level)) {
            return Some(k);
        }
        for j in ((key.level + 1)..=l).rev() {
            if let Err(k) = self.level_complete(PacketKind::Detail, j, &bx.at_level(j - key.level))
            {
                return Some(k);
            }
        }
        None
    }

    /// The level-`k` low band of detail brick `key`, per component, x
    /// fastest over the brick (its ancestors are decoded).
    fn low_band(&self, key: &PacketKey) -> Vec<Vec<i32>> {
        let bx = self.geom.brick_box(key);
        let mut scratch = Scratch::default();
        (0..self.geom.components)
            .map(|c| {
                self.reconstruct(c, &bx, key.level, &mut scratch);
                std::mem::take(&mut scratch.low)
            })
            .collect()
    }

    /// Keeps a packet decoded elsewhere (e.g. on another thread), then
    /// decodes any waiting packets it completes.
    ///
    /// # Errors
    /// As [`Reconstructor::check_header`]; [`ReconstructError::Packet`]
    /// naming a waiting packet whose payload turned out damaged.
    pub fn insert(&mut self, p: DecodedPacket) -> Result<PacketKey, ReconstructError> {
        self.insert_shared(&p.header, Arc::new(p.coeffs))
    }

    /// [`Reconstructor::insert`] of coefficients shared with their owner
    /// (a cache of decoded packets): no copy is made.
    ///
    /// # Errors
    /// As [`Reconstructor::insert`].
    pub fn insert_shared(
        &mut self,
        header: &PacketHeader,
        coeffs: Arc<Coeffs>,
    ) -> Result<PacketKey, ReconstructError> {
        self.check_header(header)?;
        let key = header.key;
        if coeffs.len() != header.count as usize {
            return Err(ReconstructError::Foreign {
                key,
                detail: format!(
                    "{} coefficients, its header says {}",
                    coeffs.len(),
                    header.count
                ),
            });
        }
        self.put(key, coeffs);
        self.decode_waiting(key)?;
        Ok(key)
    }

    fn put(&mut self, key: PacketKey, coeffs: Arc<Coeffs>) {
        let counter = match key.kind {
            PacketKind::Coarse => self.geom.levels as usize,
            PacketKind::Detail => key.level as usize - 1,
        };
        let heap = coeffs.heap_bytes();
        let Some(slot) = self.slot_mut(&key) else {
            return;
        };
        let was = std::mem::take(slot);
        match was {
            Slot::Ready(c) => {
                *slot = Slot::Ready(c);
                return;
            }
            Slot::Pending(b) => {
                *slot = Slot::Ready(coeffs);
                self.pending -= 1;
                self.pending_at[key.level as usize - 1] -= 1;
                self.heap -= b.len();
            }
            Slot::Empty => *slot = Slot::Ready(coeffs),
        }
        self.heap += heap;
        self.received[counter] += 1;
    }

    /// Drops a received packet, decoded or waiting, and the memory it
    /// holds: for decoding a volume part by part in bounded memory. A
    /// later box that needs it needs it pushed again.
    pub fn forget(&mut self, key: &PacketKey) {
        let counter = match key.kind {
            PacketKind::Coarse => self.geom.levels as usize,
            PacketKind::Detail => key.level as usize - 1,
        };
        let Some(slot) = self.slot_mut(key) else {
            return;
        };
        match std::mem::take(slot) {
            Slot::Empty => {}
            Slot::Pending(b) => {
                self.pending -= 1;
                self.pending_at[key.level as usize - 1] -= 1;
                self.heap -= b.len();
            }
            Slot::Ready(c) => {
                self.heap -= c.heap_bytes();
                self.received[counter] -= 1;
            }
        }
    }

    /// The detail bricks of level `k-1` whose low band `key` (of level
    /// `k`, or the coarse band) helps give.
    fn children(&self, key: &PacketKey) -> Vec<PacketKey> {
        let (level, lo, hi) = match key.kind {
            PacketKind::Coarse => {
                let l = self.geom.levels;
                let g = self.geom.grid(PacketKind::Detail, l);
                if self.geom.coarse_split() {
                    (
                        l,
                        key.brick.map(|v| v as usize),
                        key.brick.map(|v| v as usize + 1),
                    )
                } else {
                    (l, [0; 3], g)
                }
            }
            PacketKind::Detail if key.level > 1 => {
                let level = key.level - 1;
                let g = self.geom.grid(PacketKind::Detail, level);
                let lo = key.brick.map(|v| 2 * v as usize);
                (level, lo, std::array::from_fn(|a| (lo[a] + 2).min(g[a])))
            }
            PacketKind::Detail => return Vec::new(),
        };
        let mut out = Vec::new();
        for z in lo[2]..hi[2] {
            for y in lo[1]..hi[1] {
                for x in lo[0]..hi[0] {
                    out.push(PacketKey {
                        kind: PacketKind::Detail,
                        level,
                        brick: [x as u32, y as u32, z as u32],
                    });
                }
            }
        }
        out
    }

    /// Decodes the waiting packets that `key`'s arrival completes, and
    /// those that they complete in turn.
    fn decode_waiting(&mut self, key: PacketKey) -> Result<(), ReconstructError> {
        if self.pending == 0 {
            return Ok(());
        }
        let mut work = self.children(&key);
        while let Some(k) = work.pop() {
            match self.slot(&k) {
                Some(Slot::Pending(_)) => {}
                // Decoded (codec 1, or all zero): its descendants may now
                // have all their ancestors.
                Some(Slot::Ready(_)) => {
                    if self.pending_at[..k.level as usize - 1]
                        .iter()
                        .any(|&n| n > 0)
                    {
                        work.extend(self.children(&k));
                    }
                    continue;
                }
                _ => continue,
            }
            if self.first_missing_ancestor(&k).is_some() {
                continue;
            }
            let Some(Slot::Pending(bytes)) = self.slot_mut(&k).map(std::mem::take) else {
                continue;
            };
            self.pending -= 1;
            self.pending_at[k.level as usize - 1] -= 1;
            self.heap -= bytes.len();
            let h = PacketHeader::parse(&bytes)?;
            let p = self.decode(&h, &bytes)?;
            self.put(k, Arc::new(p.coeffs));
            work.extend(self.children(&k));
        }
        Ok(())
    }

    fn level_complete(&self, kind: PacketKind, level: u32, region: &Box3) -> Result<(), PacketKey> {
        let slot = match kind {
            PacketKind::Coarse => self.geom.levels as usize,
            PacketKind::Detail => level as usize - 1,
        };
        if self.received[slot] == self.geom.packets_in(kind, level) {
            return Ok(());
        }
        for k in self.geom.bricks_intersecting(kind, level, region) {
            if !matches!(self.slot(&k), Some(Slot::Ready(_))) {
                return Err(k);
            }
        }
        Ok(())
    }

    /// The first packet missing for `roi` (level-0 voxels) at `level`.
    fn first_missing(&self, roi: &Box3, level: u32) -> Option<PacketKey> {
        let l = self.geom.levels;
        if let Err(k) = self.level_complete(PacketKind::Coarse, l, &roi.at_level(l)) {
            return Some(k);
        }
        for k in ((level + 1)..=l).rev() {
            if let Err(key) = self.level_complete(PacketKind::Detail, k, &roi.at_level(k)) {
                return Some(key);
            }
        }
        None
    }

    /// The finest level at which `roi` (level-0 voxels) can be extracted
    /// from the packets received so far, or `None` before the coarse
    /// packets it needs (or for an ROI outside the volume). Costs a lookup
    /// per brick the ROI touches, or one comparison per level when a
    /// level is complete.
    pub fn available_level(&self, roi: &Box3) -> Option<u32> {
        roi.check_within(self.geom.dims).ok()?;
        let l = self.geom.levels;
        self.level_complete(PacketKind::Coarse, l, &roi.at_level(l))
            .ok()?;
        let mut best = l;
        for k in (1..=l).rev() {
            if self
                .level_complete(PacketKind::Detail, k, &roi.at_level(k))
                .is_err()
            {
                break;
            }
            best = k - 1;
        }
        Some(best)
    }

    /// The packets still missing to extract `roi` at `level`, in plan
    /// order.
    ///
    /// # Errors
    /// As [`crate::plan_keys`].
    pub fn missing(&self, roi: &Box3, level: u32) -> Result<Vec<PacketKey>, crate::PlanError> {
        Ok(crate::plan_keys(&self.geom, roi, level, None)?
            .into_iter()
            .filter(|k| !self.has(k))
            .collect())
    }

    /// The best level available for `roi` and the volume there.
    ///
    /// # Errors
    /// [`ReconstructError::Missing`] before the coarse band arrived, and as
    /// [`Reconstructor::extract`].
    pub fn extract_best(&self, roi: &Box3) -> Result<(u32, Volume), ReconstructError> {
        self.check_roi(roi)?;
        match self.available_level(roi) {
            Some(t) => Ok((t, self.extract(roi, t)?)),
            None => Err(self.missing_error(roi, self.geom.levels)),
        }
    }

    fn check_roi(&self, roi: &Box3) -> Result<(), ReconstructError> {
        roi.check_within(self.geom.dims)
            .map_err(|source| ReconstructError::Roi { roi: *roi, source })
    }

    fn missing_error(&self, roi: &Box3, level: u32) -> ReconstructError {
        let key = self.first_missing(roi, level).unwrap_or(PacketKey {
            kind: PacketKind::Coarse,
            level: self.geom.levels,
            brick: [0; 3],
        });
        ReconstructError::Missing {
            key,
            level,
            roi: *roi,
        }
    }

    /// The exact level-`level` low band on `roi.at_level(level)` (`roi` in
    /// level-0 voxels; at level 0 the original voxels), as a volume of the
    /// voxel type. Spacing is multiplied by `2^level`; the origin moves to
    /// the centre of the first level-`level` voxel.
    ///
    /// # Errors
    /// [`ReconstructError::Roi`], [`ReconstructError::Level`], or
    /// [`ReconstructError::Missing`] naming the first packet not received.
    pub fn extract(&self, roi: &Box3, level: u32) -> Result<Volume, ReconstructError> {
        self.extract_with(roi, level, None::<&NoFetch>)
    }

    /// [`Reconstructor::extract`] where the packets of the finest detail
    /// level the box needs (level `level + 1`) need not have been received:
    /// each tile of the output asks `fetch` for those it reads that this
    /// reconstructor does not hold, reconstructs, and drops them. The tiles
    /// are aligned to those packets' bricks, so each is fetched once.
    ///
    /// That level is seven eighths of the coefficients: decoded tile by
    /// tile, they are read back from the cache the decoder left them in,
    /// not from memory, and they are never all held at once.
    ///
    /// # Errors
    /// As [`Reconstructor::extract`] (a missing packet of a coarser level),
    /// and the first error of `fetch`.
    pub fn extract_fetching<E>(
        &self,
        roi: &Box3,
        level: u32,
        fetch: &(dyn Fn(&PacketKey) -> Result<Arc<Coeffs>, E> + Sync),
    ) -> Result<Volume, E>
    where
        E: From<ReconstructError> + Send,
    {
        self.extract_with(roi, level, Some(fetch))
    }

    fn extract_with<E, F>(&self, roi: &Box3, level: u32, fetch: Option<&F>) -> Result<Volume, E>
    where
        E: From<ReconstructError> + Send,
        F: Fn(&PacketKey) -> Result<Arc<Coeffs>, E> + Sync + ?Sized,
    {
        self.check_roi(roi)?;
        if level > self.geom.levels {
            return Err(ReconstructError::Level {
                level,
                levels: self.geom.levels,
            }
            .into());
        }
        // With a fetch, the finest detail level comes from it.
        let fetched = fetch.is_some() && level < self.geom.levels;
        let held_from = if fetched { level + 1 } else { level };
        if self.first_missing(roi, held_from).is_some() {
            return Err(self.missing_error(roi, held_from).into());
        }
        let region = roi.at_level(level);
        let od = region.dims();
        let bpv = self.voxel.bytes_per_voxel();
        let mut data = zeroed_output(od.x * od.y * od.z * bpv);
        // Tiles on a grid of level-`level` positions aligned to the bricks
        // of level `level + 1` (two positions per coefficient), so that a
        // fetched packet serves one tile.
        let b = 2 * self.geom.brick as usize;
        let step = |n: usize| n.div_ceil(b).max(1) * b;
        let grid = |a: usize, step: usize| -> Vec<(usize, usize)> {
            let mut out = Vec::new();
            let mut v = region.min[a];
            while v < region.max[a] {
                let end = ((v / step + 1) * step).min(region.max[a]);
                out.push((v, end));
                v = end;
            }
            out
        };
        let (xs, ys, zs) = (
            grid(0, step(TILE_X)),
            grid(1, step(TILE)),
            grid(2, step(TILE)),
        );
        let plane = od.x * od.y * bpv;
        let mut slabs = Vec::with_capacity(zs.len());
        let mut rest = data.as_mut_slice();
        for &(z0, z1) in &zs {
            let (head, tail) = std::mem::take(&mut rest).split_at_mut((z1 - z0) * plane);
            slabs.push((z0, z1, head));
            rest = tail;
        }
        let one_tile =
            |scratch: &mut Scratch, (tile, mut rows): (Box3, Vec<&mut [u8]>)| -> Result<(), E> {
                let mut overlay = Vec::new();
                if let (Some(fetch), true) = (fetch, fetched) {
                    let finest = tile.at_level(1);
                    for key in self
                        .geom
                        .bricks_intersecting(PacketKind::Detail, level + 1, &finest)
                    {
                        if !self.is_decoded(&key) {
                            overlay.push((key, fetch(&key)?));
                        }
                    }
                }
                write_tile_fast(self, &tile, level, &mut rows, scratch, &overlay);
                Ok(())
            };
        #[cfg(feature = "parallel")]
        {
            use rayon::prelude::*;
            // Slabs and, inside each, tiles in parallel (a thin volume has
            // one slab); one scratch per rayon task, reused by each tile it
            // takes, so that reconstruction does not page-fault fresh
            // buffers.
            slabs.into_par_iter().try_for_each(|(z0, z1, chunk)| {
                slab_tiles(chunk, z0, z1, &xs, &ys, &region, bpv)
                    .into_par_iter()
                    .try_for_each_init(Scratch::default, one_tile)
            })?;
        }
        #[cfg(not(feature = "parallel"))]
        {
            let mut scratch = Scratch::default();
            for (z0, z1, chunk) in slabs {
                for t in slab_tiles(chunk, z0, z1, &xs, &ys, &region, bpv) {
                    one_tile(&mut scratch, t)?;
                }
            }
        }

        let scale = f64::from(1u32 << level.min(31));
        let spacing = self.spacing.map(|s| s.map(|v| v * scale));
        // The centre of the first output voxel, in level-0 voxel units along
        // each axis, then in world units along the axis directions.
        let origin = match (self.origin, self.spacing) {
            (Some(o), Some(s)) => Some(volstream_volume::Orientation::moved(
                self.orientation.as_ref(),
                o,
                std::array::from_fn(|a| {
                    s[a] * ((region.min[a] as f64) * scale + (scale - 1.0) / 2.0)
                }),
            )),
            (o, _) => o,
        };
        let mut volume = Volume::new(od, self.voxel, data)
            .map_err(ReconstructError::from)?
            .with_spacing(spacing)
            .with_origin(origin);
        volume.metadata_mut().orientation = self.orientation;
        Ok(volume)
    }

    /// Reconstructs one tile (level-`t` coordinates) into its output rows
    /// (`rows[(z - tile.min[2]) * ny + (y - tile.min[1])]`, each the
    /// tile's x range of voxels).
    #[inline(always)]
    fn write_tile(
        &self,
        tile: &Box3,
        t: u32,
        rows: &mut [&mut [u8]],
        scratch: &mut Scratch,
        overlay: &Overlay,
    ) {
        for c in 0..self.geom.components {
            let mut sink = VoxelRows {
                voxel: self.voxel,
                component: c,
                rows: &mut *rows,
                y0: tile.min[1],
                z0: tile.min[2],
                ny: tile.dims().y,
            };
            if self.narrow {
                self.reconstruct_rows::<i16, _>(c, tile, t, scratch, overlay, &mut sink);
            } else {
                self.reconstruct_rows::<i32, _>(c, tile, t, scratch, overlay, &mut sink);
            }
        }
    }

    /// Leaves in `scratch.low` the level-`t` low band of component `c` on
    /// `tile` (level-`t` coordinates, x fastest).
    fn reconstruct(&self, c: usize, tile: &Box3, t: u32, scratch: &mut Scratch) {
        let q = tile.dims();
        let mut band = std::mem::take(&mut scratch.spare);
        resize_for_overwrite(&mut band, q.x * q.y * q.z);
        let mut sink = BandRows {
            band: &mut band,
            region: *tile,
        };
        self.reconstruct_rows::<i32, _>(c, tile, t, scratch, &[], &mut sink);
        scratch.spare = std::mem::replace(&mut scratch.low, band);
    }

    /// Reconstructs the level-`t` low band of component `c` on `tile`
    /// (level-`t` coordinates) and hands it to `sink` one x row at a time:
    /// `sink(y, z, row)` with `row` covering `tile.min[0]..tile.max[0]`.
    /// All needed packets are present (checked by the caller); missing ones
    /// read as zeros.
    ///
    /// The levels above `t + 1` are inverted into `scratch.low`; the last
    /// one, seven eighths of the work, goes straight from the packets'
    /// coefficients to the sink, row by row through buffers that stay in L1.
    #[inline(always)]
    fn reconstruct_rows<T: ScratchLane, S: RowSink<T> + RowSink<i32>>(
        &self,
        c: usize,
        tile: &Box3,
        t: u32,
        scratch: &mut Scratch,
        overlay: &Overlay,
        sink: &mut S,
    ) {
        let l = self.geom.levels;
        let region_at = |k: u32| tile.at_level(k - t);
        let top = region_at(l);
        self.coarse_band(c, &top, &mut scratch.low);
        if t == l {
            let q = top.dims();
            for z in 0..q.z {
                for y in 0..q.y {
                    let row = &scratch.low[(z * q.y + y) * q.x..][..q.x];
                    RowSink::<i32>::row(sink, top.min[1] + y, top.min[2] + z, row);
                }
            }
            return;
        }
        for k in ((t + 2)..=l).rev() {
            let next = region_at(k - 1);
            let nd = next.dims();
            let mut band = std::mem::take(&mut scratch.spare);
            resize_for_overwrite(&mut band, nd.x * nd.y * nd.z);
            let low = std::mem::take(&mut scratch.low);
            self.inverse_level::<i32>(
                c,
                k,
                &region_at(k),
                &low,
                &next,
                &mut scratch.rows,
                overlay,
                &mut BandRows {
                    band: &mut band,
                    region: next,
                },
            );
            scratch.spare = low;
            scratch.low = band;
        }
        let low = std::mem::take(&mut scratch.low);
        self.inverse_level::<T>(
            c,
            t + 1,
            &region_at(t + 1),
            &low,
            tile,
            T::rows(scratch),
            overlay,
            sink,
        );
        scratch.low = low;
    }

    /// One inverse cycle from level `k` to `k - 1` over the level-`k`
    /// region `r`: `low` is the level-`k` low band laid over `r`, the seven
    /// detail subbands come from the level-`k` packets, and each output row
    /// inside `next` (level `k - 1`) goes to `sink(y, z, row)`.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn inverse_level<T: Lane>(
        &self,
        c: usize,
        k: u32,
        r: &Box3,
        low: &[i32],
        next: &Box3,
        rows: &mut RowBuffers<T>,
        overlay: &Overlay,
        sink: &mut impl RowSink<T>,
    ) {
        let parent = self.geom.band_dims(k - 1);
        let h = r.dims();
        let m = h.x;
        // Level-(k-1) x range the cycle rebuilds, and the part of it kept.
        let x0 = 2 * r.min[0];
        let nx = (2 * r.max[0]).min(parent[0]) - x0;
        let keep = next.min[0] - x0..next.max[0] - x0;
        let sources = self.subband_sources(c, k, r, overlay);
        rows.prepare(m, nx);
        for kz in r.min[2]..r.max[2] {
            let z1 = 2 * kz + 1 < parent[2];
            for ky in r.min[1]..r.max[1] {
                let y1 = 2 * ky + 1 < parent[1];
                let [o0, o1, o2, o3, o4, o5, o6, o7] = &mut rows.bands;
                let at = ((kz - r.min[2]) * h.y + (ky - r.min[1])) * m;
                o0.iter_mut()
                    .zip(&low[at..at + m])
                    .for_each(|(o, &v)| *o = T::from_i32(v));
                for (s, o) in [&mut *o1, o2, o3, o4, o5, o6, o7].into_iter().enumerate() {
                    fill_row(&sources[s], ky, kz, r.min[0], o);
                }
                inverse_zy([&mut *o0, o1, o2, o3, o4, o5, o6, o7], y1, z1);
                let mut emit = EmitRows {
                    sink: &mut *sink,
                    next,
                    keep: keep.clone(),
                    out: &mut rows.out,
                };
                inverse_x_rows([o0, o1, o2, o3, o4, o5, o6, o7], ky, kz, y1, z1, &mut emit);
            }
        }
    }

    /// Where detail subbands `1..8` of component `c` of the level-`k`
    /// packets that meet `r` lie: one entry per subband, listing each
    /// received packet's part of it.
    fn subband_sources<'a>(
        &'a self,
        c: usize,
        k: u32,
        r: &Box3,
        overlay: &'a Overlay,
    ) -> [Vec<SubbandPart<'a>>; 7] {
        let mut out: [Vec<SubbandPart<'a>>; 7] = Default::default();
        for key in self.geom.bricks_intersecting(PacketKind::Detail, k, r) {
            let Some(coeffs) = self
                .coeffs(&key)
                .or_else(|| overlay.iter().find(|(k, _)| *k == key).map(|(_, c)| &**c))
            else {
                continue;
            };
            let bb = self.geom.brick_box(&key);
            let e = bb.dims().to_array();
            let odd = self.geom.odd_mask(&key);
            let mut base = c * subband_total(key.kind, e, odd);
            for (s, parts) in (1..8).zip(out.iter_mut()) {
                let es = subband_extent(e, odd, s);
                let sub = Box3::new(bb.min, std::array::from_fn(|a| bb.min[a] + es[a]));
                let meet = sub.intersect(r);
                if !meet.is_empty() {
                    parts.push(SubbandPart {
                        coeffs,
                        base,
                        sub,
                        meet,
                    });
                }
                base += volume(es);
            }
        }
        out
    }

    /// The coarse band of component `c` on the level-`L` region `top`,
    /// laid over it, into `dst` (zero where no packet has been received).
    fn coarse_band(&self, c: usize, top: &Box3, dst: &mut Vec<i32>) {
        let l = self.geom.levels;
        let parts: Vec<SubbandPart<'_>> = self
            .geom
            .bricks_intersecting(PacketKind::Coarse, l, top)
            .into_iter()
            .filter_map(|key| {
                let coeffs = self.coeffs(&key)?;
                let sub = self.geom.brick_box(&key);
                let base = c * subband_total(key.kind, sub.dims().to_array(), 0);
                let meet = sub.intersect(top);
                Some(SubbandPart {
                    coeffs,
                    base,
                    sub,
                    meet,
                })
            })
            .collect();
        let q = top.dims();
        dst.resize(q.x * q.y * q.z, 0);
        for (i, row) in dst.chunks_exact_mut(q.x.max(1)).enumerate() {
            let (y, z) = (top.min[1] + i % q.y, top.min[2] + i / q.y);
            fill_row(&parts, y, z, top.min[0], row);
        }
    }
}

/// Outputs at least this large are zeroed by every thread of the pool.
#[cfg(feature = "parallel")]
const PARALLEL_ZERO_BYTES: usize = 1 << 20;

/// A zeroed output buffer of `n` bytes. In a warm process the allocator
/// hands back used memory, which `calloc` clears on one thread: 6-8 % of a
/// whole-store fast-tier decode on one core, and a serial part of it
/// however many cores decode, so a large buffer is cleared by them all.
fn zeroed_output(n: usize) -> Vec<u8> {
    #[cfg(feature = "parallel")]
    if n >= PARALLEL_ZERO_BYTES && rayon::current_num_threads() > 1 {
        use rayon::prelude::*;
        let mut v = Vec::with_capacity(n);
        v.par_extend(rayon::iter::repeat_n(0u8, n));
        return v;
    }
    vec![0u8; n]
}

/// The tiles of the slab of planes `z0..z1` of `region` (whose output
/// `chunk` holds), on the tile bounds `xs`, `ys`, each with its pieces of
/// the slab's output rows, cut at the tiles' x bounds: tiles are then
/// independent, for any shape of box. Made slab by slab, so that this
/// bookkeeping is a slab's, not the volume's.
fn slab_tiles<'a>(
    chunk: &'a mut [u8],
    z0: usize,
    z1: usize,
    xs: &[(usize, usize)],
    ys: &[(usize, usize)],
    region: &Box3,
    bpv: usize,
) -> Vec<(Box3, Vec<&'a mut [u8]>)> {
    let od = region.dims();
    let mut tiles: Vec<(Box3, Vec<&'a mut [u8]>)> = Vec::with_capacity(xs.len() * ys.len());
    for &(y0, y1) in ys {
        for &(x0, x1) in xs {
            let rows = (y1 - y0) * (z1 - z0);
            tiles.push((
                Box3::new([x0, y0, z0], [x1, y1, z1]),
                Vec::with_capacity(rows),
            ));
        }
    }
    let mut rows = chunk.chunks_exact_mut((od.x * bpv).max(1));
    for _ in z0..z1 {
        for (yi, &(y0, y1)) in ys.iter().enumerate() {
            for _ in y0..y1 {
                let Some(mut rest) = rows.next() else {
                    return tiles;
                };
                for (xi, &(x0, x1)) in xs.iter().enumerate() {
                    let (piece, tail) = std::mem::take(&mut rest).split_at_mut((x1 - x0) * bpv);
                    tiles[yi * xs.len() + xi].1.push(piece);
                    rest = tail;
                }
            }
        }
    }
    tiles
}

/// Where reconstructed rows go, one x row at a time: a trait rather than a
/// closure so that each sink is inlined into the kernels' AVX2 clone.
trait RowSink<T> {
    /// Takes the values of row `(y, z)` (the positions of the region the
    /// rows are made for).
    fn row(&mut self, y: usize, z: usize, values: &[T]);

    /// Takes the part `keep` of the row `(y, z)` that the inverse x step
    /// of `low` and `high` makes, `out.len()` samples long, with `out` as
    /// room for the whole row.
    #[inline(always)]
    fn x_row(
        &mut self,
        y: usize,
        z: usize,
        low: &[T],
        high: &[T],
        keep: std::ops::Range<usize>,
        out: &mut [T],
    ) where
        T: Lane,
    {
        inv_x(low, high, out);
        self.row(y, z, &out[keep]);
    }
}

/// Rows into a low band laid over `region` (x fastest).
struct BandRows<'a> {
    band: &'a mut [i32],
    region: Box3,
}

impl RowSink<i32> for BandRows<'_> {
    #[inline(always)]
    fn row(&mut self, y: usize, z: usize, values: &[i32]) {
        let d = self.region.dims();
        let at = ((z - self.region.min[2]) * d.y + (y - self.region.min[1])) * d.x;
        self.band[at..at + values.len()].copy_from_slice(values);
    }
}

/// Rows of one component into a tile's output rows (see
/// [`Reconstructor::write_tile`]).
struct VoxelRows<'a, 'b> {
    voxel: VoxelType,
    component: usize,
    rows: &'a mut [&'b mut [u8]],
    y0: usize,
    z0: usize,
    ny: usize,
}

impl<T: Lane> RowSink<T> for VoxelRows<'_, '_> {
    #[inline(always)]
    fn row(&mut self, y: usize, z: usize, values: &[T]) {
        let out = &mut self.rows[(z - self.z0) * self.ny + (y - self.y0)];
        write_row(self.voxel, self.component, values, out);
    }

    /// Single-component 8- and 16-bit voxels are written by the x step
    /// itself, not from a row of lanes in between: one pass over the row
    /// fewer, in the loop that is most of a fast-tier decode.
    #[inline(always)]
    fn x_row(
        &mut self,
        y: usize,
        z: usize,
        low: &[T],
        high: &[T],
        keep: std::ops::Range<usize>,
        out: &mut [T],
    ) {
        let bytes = match self.voxel {
            VoxelType::U8 | VoxelType::I8 => 1,
            VoxelType::U16 | VoxelType::I16 => 2,
            _ => 0,
        };
        if bytes == 0 || keep.start % 2 == 1 {
            inv_x(low, high, out);
            return self.row(y, z, &out[keep]);
        }
        let row = &mut self.rows[(z - self.z0) * self.ny + (y - self.y0)];
        let n = keep.len();
        let first = keep.start / 2;
        let (low, high) = (&low[first..], &high[first..]);
        let pairs = low.iter().zip(high).map(|(&l, &h)| {
            let a = l.sub(h.half());
            (a.to_i32(), a.add(h).to_i32())
        });
        if bytes == 1 {
            for (p, (a, b)) in row[..n / 2 * 2].chunks_exact_mut(2).zip(pairs) {
                p[0] = a as u8;
                p[1] = b as u8;
            }
        } else {
            for (p, (a, b)) in row[..n / 2 * 4].chunks_exact_mut(4).zip(pairs) {
                p[..2].copy_from_slice(&(a as u16).to_le_bytes());
                p[2..].copy_from_slice(&(b as u16).to_le_bytes());
            }
        }
        if n % 2 == 1 {
            // The last sample kept: the first of a pair, or a lone sample
            // at the end of an odd row, which passes unchanged.
            let (l, h) = (low[n / 2], high[n / 2]);
            let lone = keep.end == out.len() && out.len() % 2 == 1;
            let v = if lone { l } else { l.sub(h.half()) }.to_i32();
            let at = (n - 1) * bytes;
            row[at..at + bytes].copy_from_slice(&(v as u16).to_le_bytes()[..bytes]);
        }
    }
}

/// The x steps of an inverse cycle's rows: each row inside `next` is
/// inverted along x into `out` and its part `keep` goes to `sink`; rows
/// outside `next` are skipped.
struct EmitRows<'a, T, S> {
    sink: &'a mut S,
    next: &'a Box3,
    keep: std::ops::Range<usize>,
    out: &'a mut [T],
}

impl<T: Lane, S: RowSink<T>> XRows<T> for EmitRows<'_, T, S> {
    #[inline(always)]
    fn put(&mut self, y: usize, z: usize, low: &[T], high: &[T]) {
        let n = self.next;
        if n.min[1] <= y && y < n.max[1] && n.min[2] <= z && z < n.max[2] {
            self.sink
                .x_row(y, z, low, high, self.keep.clone(), self.out);
        }
    }
}

/// [`Reconstructor::write_tile`], compiled once more for AVX2 and chosen
/// at run time where the CPU has it: the inverse cycles, the widening of
/// the packets' coefficients and the narrowing to voxels, all inlined into
/// it, run on twice as wide vectors as the baseline x86-64 build allows.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn write_tile_fast(
    rec: &Reconstructor,
    tile: &Box3,
    t: u32,
    rows: &mut [&mut [u8]],
    scratch: &mut Scratch,
    overlay: &Overlay,
) {
    rec.write_tile(tile, t, rows, scratch, overlay);
}

/// The part of one detail subband of one packet that an inverse cycle
/// reads.
struct SubbandPart<'a> {
    coeffs: &'a Coeffs,
    /// Where the subband starts in the packet's coefficients.
    base: usize,
    /// The subband's positions (level-`k` coordinates).
    sub: Box3,
    /// The part of `sub` inside the region being inverted.
    meet: Box3,
}

/// Fills `row` (level-`k` positions `x0 .. x0 + row.len()` of row
/// `(y, z)`) with one subband's coefficients; zero where no part covers.
#[inline(always)]
fn fill_row<T: Lane>(parts: &[SubbandPart<'_>], y: usize, z: usize, x0: usize, row: &mut [T]) {
    let mut covered = 0;
    for p in parts {
        let m = &p.meet;
        if y < m.min[1] || y >= m.max[1] || z < m.min[2] || z >= m.max[2] {
            continue;
        }
        let es = p.sub.dims();
        let len = m.max[0] - m.min[0];
        let src = p.base
            + ((z - p.sub.min[2]) * es.y + (y - p.sub.min[1])) * es.x
            + (m.min[0] - p.sub.min[0]);
        let d = m.min[0] - x0;
        if covered == 0 && len < row.len() {
            row.fill(T::default());
        }
        p.coeffs.copy_to_lanes(src, &mut row[d..d + len]);
        covered += len;
    }
    if covered == 0 {
        row.fill(T::default());
    }
}

/// The L1-sized rows of one inverse cycle.
#[derive(Default)]
struct RowBuffers<T> {
    /// One row of each of the eight subbands.
    bands: [Vec<T>; 8],
    /// One output row.
    out: Vec<T>,
}

impl<T: Lane> RowBuffers<T> {
    /// Sizes the subband rows to `m` positions and the output row to `n`.
    fn prepare(&mut self, m: usize, n: usize) {
        for b in &mut self.bands {
            b.resize(m, T::default());
        }
        self.out.resize(n, T::default());
    }
}

/// The lanes of a last inverse cycle, with its row buffers in a scratch.
trait ScratchLane: Lane {
    fn rows(scratch: &mut Scratch) -> &mut RowBuffers<Self>;
}

impl ScratchLane for i32 {
    fn rows(scratch: &mut Scratch) -> &mut RowBuffers<i32> {
        &mut scratch.rows
    }
}

impl ScratchLane for i16 {
    fn rows(scratch: &mut Scratch) -> &mut RowBuffers<i16> {
        &mut scratch.rows16
    }
}

fn volume(n: [usize; 3]) -> usize {
    n[0] * n[1] * n[2]
}

/// Reusable buffers of one tile's reconstruction.
#[derive(Default)]
struct Scratch {
    /// The low band of the current level.
    low: Vec<i32>,
    /// The buffer the next level's low band is written into.
    spare: Vec<i32>,
    /// The rows of one inverse cycle.
    rows: RowBuffers<i32>,
    /// The same on `i16` lanes, for a last cycle that fits them.
    rows16: RowBuffers<i16>,
}

/// Makes `v` hold `n` values, reusing its allocation and leaving what it
/// held: its callers write every position before reading it, and zeroing
/// a low band first cost a pass over it.
fn resize_for_overwrite(v: &mut Vec<i32>, n: usize) {
    v.resize(n, 0);
}

#[cfg(test)]
mod tests {
    #[cfg(feature = "parallel")]
    #[test]
    fn a_large_output_is_zeroed_by_the_pool_to_its_length() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for n in [
            super::PARALLEL_ZERO_BYTES - 1,
            super::PARALLEL_ZERO_BYTES + 3,
        ] {
            let v = pool.install(|| super::zeroed_output(n));
            assert_eq!(v.len(), n);
            assert!(v.iter().all(|&b| b == 0));
        }
    }
}
