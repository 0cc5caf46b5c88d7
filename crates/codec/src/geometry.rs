//! Levels, bands, bricks and packet keys: the pure geometry of a coded volume.
//!
//! Every quantity here follows from four numbers: the level-0 dimensions, the
//! number of levels `L`, the brick edge `B` and the component count. An
//! independent decoder recomputes all of it from the manifest.

use crate::CodecError;
use volstream_volume::{Box3, Dims, VoxelType};

/// The largest number of levels (cycles) a volume may use.
pub const MAX_LEVELS: u32 = 31;
/// The smallest brick edge.
pub const MIN_BRICK: u32 = 4;
/// The largest brick edge.
pub const MAX_BRICK: u32 = 256;
/// The default brick edge `B`.
pub const DEFAULT_BRICK: u32 = 32;
/// The coarse band is one packet while it has at most this many positions
/// (64³); above it is cut into `B³` bricks like the detail levels.
pub const COARSE_SINGLE_MAX: usize = 64 * 64 * 64;
/// The largest extent along one axis (headers hold `u32`).
pub const MAX_AXIS: usize = 1 << 31;

/// `ceil(n / 2^k)`.
pub const fn div_ceil_pow2(n: usize, k: u32) -> usize {
    if k >= usize::BITS {
        return (n > 0) as usize;
    }
    (n >> k) + ((n & ((1usize << k) - 1)) != 0) as usize
}

/// The kind of a packet.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum PacketKind {
    /// A piece of the coarse band (the low band at level `L`).
    Coarse,
    /// The seven detail subbands of one brick of one detail level.
    Detail,
}

impl PacketKind {
    /// The byte in the packet header: 0 coarse, 1 detail.
    pub const fn code(self) -> u8 {
        match self {
            PacketKind::Coarse => 0,
            PacketKind::Detail => 1,
        }
    }
}

/// Which packet: kind, level and brick coordinates.
///
/// For [`PacketKind::Coarse`] the level is always `L`; for
/// [`PacketKind::Detail`] it is the detail level `k` in `1..=L`, whose
/// bricks are laid in level-`k` coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct PacketKey {
    /// Coarse or detail.
    pub kind: PacketKind,
    /// The level (`L` for coarse packets).
    pub level: u32,
    /// Brick coordinates `(bx, by, bz)`.
    pub brick: [u32; 3],
}

impl std::fmt::Display for PacketKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let k = match self.kind {
            PacketKind::Coarse => "coarse",
            PacketKind::Detail => "detail",
        };
        write!(
            f,
            "{k} packet of level {} brick ({},{},{})",
            self.level, self.brick[0], self.brick[1], self.brick[2]
        )
    }
}

/// The geometry of a coded volume.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Geometry {
    /// Level-0 dimensions.
    pub dims: Dims,
    /// Number of levels `L` (at least 1).
    pub levels: u32,
    /// Brick edge `B` in coefficient positions.
    pub brick: u32,
    /// Components per voxel (1, 4 or 5).
    pub components: usize,
}

/// The default number of levels: the smallest `L >= 1` for which every
/// axis of the level-`L` band is at most 64.
pub fn default_levels(dims: Dims) -> u32 {
    let mut l = 1;
    while dims.to_array().iter().any(|&n| div_ceil_pow2(n, l) > 64) {
        l += 1;
    }
    l
}

/// True for the voxel types the codec codes: every integer type (`u8`,
/// `i8`, `u16`, `i16`, `u32`, `i32`, `rgba8`, `rgbab64`). Floats are
/// refused: the codec is lossless on integers.
pub fn supports(voxel: VoxelType) -> bool {
    !voxel.is_float()
}

/// The largest number of levels that still does work: enough cycles to
/// bring every axis to one sample (at least 1).
pub fn max_useful_levels(dims: Dims) -> u32 {
    let m = dims.to_array().into_iter().max().unwrap_or(1).max(1);
    // ceil(log2(m))
    (usize::BITS - (m - 1).leading_zeros()).max(1)
}

impl Geometry {
    /// Checks and builds a geometry. `levels: None` picks
    /// [`default_levels`].
    ///
    /// # Errors
    /// [`CodecError::UnsupportedVoxel`] for a type the codec does not code
    /// (see [`supports`]), [`CodecError::Dims`], [`CodecError::Levels`] or
    /// [`CodecError::Brick`].
    pub fn new(
        dims: Dims,
        voxel: VoxelType,
        levels: Option<u32>,
        brick: u32,
    ) -> Result<Self, CodecError> {
        if !supports(voxel) {
            return Err(CodecError::UnsupportedVoxel(voxel));
        }
        Self::with_components(dims, voxel.components(), levels, brick)
    }

    /// As [`Geometry::new`] with an explicit component count.
    ///
    /// # Errors
    /// As [`Geometry::new`].
    pub fn with_components(
        dims: Dims,
        components: usize,
        levels: Option<u32>,
        brick: u32,
    ) -> Result<Self, CodecError> {
        if !dims.is_valid()
            || dims.to_array().iter().any(|&n| n > MAX_AXIS)
            || dims.voxel_count().is_none()
        {
            return Err(CodecError::Dims(dims));
        }
        if !(1..=5).contains(&components) {
            return Err(CodecError::Components(components));
        }
        if !(MIN_BRICK..=MAX_BRICK).contains(&brick) {
            return Err(CodecError::Brick(brick));
        }
        let max = max_useful_levels(dims).min(MAX_LEVELS);
        let levels = levels.unwrap_or_else(|| default_levels(dims));
        if levels == 0 || levels > max {
            return Err(CodecError::Levels { levels, max, dims });
        }
        Ok(Self {
            dims,
            levels,
            brick,
            components,
        })
    }

    /// The brick edge as `usize`.
    pub fn b(&self) -> usize {
        self.brick as usize
    }

    /// Dimensions of the level-`k` low band: `ceil(n / 2^k)` per axis.
    pub fn band_dims(&self, level: u32) -> [usize; 3] {
        self.dims.to_array().map(|n| div_ceil_pow2(n, level))
    }

    /// Dimensions of the coarse band (level `L`).
    pub fn coarse_dims(&self) -> [usize; 3] {
        self.band_dims(self.levels)
    }

    /// True when the coarse band is cut into `B³` bricks (it has more than
    /// [`COARSE_SINGLE_MAX`] positions); false when it is one packet.
    pub fn coarse_split(&self) -> bool {
        self.coarse_dims().iter().product::<usize>() > COARSE_SINGLE_MAX
    }

    /// The brick grid of a kind and level.
    pub fn grid(&self, kind: PacketKind, level: u32) -> [usize; 3] {
        match kind {
            PacketKind::Coarse if !self.coarse_split() => [1, 1, 1],
            PacketKind::Coarse => self.coarse_dims().map(|n| n.div_ceil(self.b())),
            PacketKind::Detail => self.band_dims(level).map(|n| n.div_ceil(self.b())),
        }
    }

    /// True when `key` names a packet of this geometry.
    pub fn contains(&self, key: &PacketKey) -> bool {
        let level_ok = match key.kind {
            PacketKind::Coarse => key.level == self.levels,
            PacketKind::Detail => (1..=self.levels).contains(&key.level),
        };
        level_ok && {
            let g = self.grid(key.kind, key.level);
            (0..3).all(|a| (key.brick[a] as usize) < g[a])
        }
    }

    /// The positions a packet covers, in the coordinates of its level.
    /// The caller ensures [`Geometry::contains`].
    pub fn brick_box(&self, key: &PacketKey) -> Box3 {
        let band = self.band_dims(key.level);
        if key.kind == PacketKind::Coarse && !self.coarse_split() {
            return Box3::new([0; 3], band);
        }
        let b = self.b();
        let min = key.brick.map(|v| v as usize * b);
        Box3::new(min, std::array::from_fn(|a| (min[a] + b).min(band[a])))
    }

    /// Bit `a` set when the packet's last position along axis `a` has no
    /// high-pass coefficient there: the level-`k-1` band has an odd extent
    /// along `a` and the brick reaches the end of the band. Always 0 for
    /// coarse packets.
    pub fn odd_mask(&self, key: &PacketKey) -> u8 {
        if key.kind == PacketKind::Coarse {
            return 0;
        }
        let parent = self.band_dims(key.level - 1);
        let band = self.band_dims(key.level);
        let bx = self.brick_box(key);
        let mut m = 0u8;
        for a in 0..3 {
            if parent[a] % 2 == 1 && bx.max[a] == band[a] {
                m |= 1 << a;
            }
        }
        m
    }

    /// Number of coefficients (all components) that a packet holds.
    pub fn coefficient_count(&self, key: &PacketKey) -> usize {
        let e = self.brick_box(key).dims().to_array();
        self.components * subband_total(key.kind, e, self.odd_mask(key))
    }

    /// Number of packets of one kind and level.
    pub fn packets_in(&self, kind: PacketKind, level: u32) -> usize {
        self.grid(kind, level).iter().product()
    }

    /// Total number of packets.
    pub fn packet_count(&self) -> usize {
        self.packets_in(PacketKind::Coarse, self.levels)
            + (1..=self.levels)
                .map(|k| self.packets_in(PacketKind::Detail, k))
                .sum::<usize>()
    }

    /// The canonical packet order: the coarse bricks, then the detail
    /// bricks of level `L`, `L-1`, ..., 1; inside each, bricks in raster
    /// order (x fastest, then y, then z).
    pub fn keys(&self) -> Vec<PacketKey> {
        let mut out = Vec::with_capacity(self.packet_count());
        self.push_level_keys(PacketKind::Coarse, self.levels, &mut out);
        for k in (1..=self.levels).rev() {
            self.push_level_keys(PacketKind::Detail, k, &mut out);
        }
        out
    }

    fn push_level_keys(&self, kind: PacketKind, level: u32, out: &mut Vec<PacketKey>) {
        let g = self.grid(kind, level);
        for z in 0..g[2] {
            for y in 0..g[1] {
                for x in 0..g[0] {
                    out.push(PacketKey {
                        kind,
                        level,
                        brick: [x as u32, y as u32, z as u32],
                    });
                }
            }
        }
    }

    /// Position of `key` in the canonical order, or `None` when the
    /// geometry has no such packet.
    pub fn key_index(&self, key: &PacketKey) -> Option<usize> {
        if !self.contains(key) {
            return None;
        }
        let raster = |g: [usize; 3], b: [u32; 3]| {
            (b[2] as usize * g[1] + b[1] as usize) * g[0] + b[0] as usize
        };
        let coarse = self.packets_in(PacketKind::Coarse, self.levels);
        match key.kind {
            PacketKind::Coarse => Some(raster(self.grid(key.kind, key.level), key.brick)),
            PacketKind::Detail => {
                let before: usize = ((key.level + 1)..=self.levels)
                    .map(|k| self.packets_in(PacketKind::Detail, k))
                    .sum();
                Some(coarse + before + raster(self.grid(key.kind, key.level), key.brick))
            }
        }
    }

    /// The bricks of one kind and level that intersect a box given in the
    /// coordinates of that level, in raster order.
    pub fn bricks_intersecting(
        &self,
        kind: PacketKind,
        level: u32,
        region: &Box3,
    ) -> Vec<PacketKey> {
        let g = self.grid(kind, level);
        let mut lo = [0usize; 3];
        let mut hi = [0usize; 3];
        for a in 0..3 {
            if region.min[a] >= region.max[a] {
                return Vec::new();
            }
            if kind == PacketKind::Coarse && !self.coarse_split() {
                lo[a] = 0;
                hi[a] = 1;
            } else {
                lo[a] = (region.min[a] / self.b()).min(g[a]);
                hi[a] = region.max[a].div_ceil(self.b()).min(g[a]);
            }
        }
        let mut out = Vec::new();
        for z in lo[2]..hi[2] {
            for y in lo[1]..hi[1] {
                for x in lo[0]..hi[0] {
                    out.push(PacketKey {
                        kind,
                        level,
                        brick: [x as u32, y as u32, z as u32],
                    });
                }
            }
        }
        out
    }
}

/// Extents of subband `s` (bit 0 x-high, bit 1 y-high, bit 2 z-high) inside
/// a brick of extent `e` with odd mask `odd`.
pub fn subband_extent(e: [usize; 3], odd: u8, s: usize) -> [usize; 3] {
    let mut out = e;
    for (a, o) in out.iter_mut().enumerate() {
        if s >> a & 1 == 1 && odd >> a & 1 == 1 {
            *o -= 1;
        }
    }
    out
}

/// Coefficients per component of a packet: the one low band of a coarse
/// packet, or the seven detail subbands of a detail packet.
pub fn subband_total(kind: PacketKind, e: [usize; 3], odd: u8) -> usize {
    match kind {
        PacketKind::Coarse => e.iter().product(),
        PacketKind::Detail => (1..8)
            .map(|s| subband_extent(e, odd, s).iter().product::<usize>())
            .sum(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unsupported_types_are_refused() {
        for v in VoxelType::ALL {
            let r = Geometry::new(Dims::new(4, 4, 4), v, None, 8);
            assert_eq!(r.is_ok(), supports(v), "{v}");
            if let Err(e) = r {
                assert!(e.to_string().contains(v.name()), "{e}");
            }
        }
    }

    #[test]
    fn default_levels_follow_the_rule() {
        assert_eq!(default_levels(Dims::new(1, 1, 1)), 1);
        assert_eq!(default_levels(Dims::new(64, 64, 64)), 1);
        assert_eq!(default_levels(Dims::new(129, 64, 64)), 2);
        assert_eq!(default_levels(Dims::new(256, 256, 133)), 2);
        assert_eq!(default_levels(Dims::new(512, 512, 231)), 3);
        assert_eq!(max_useful_levels(Dims::new(1, 1, 1)), 1);
        assert_eq!(max_useful_levels(Dims::new(5, 1, 1)), 3);
        assert_eq!(max_useful_levels(Dims::new(4, 1, 1)), 2);
    }

    #[test]
    fn keys_are_indexed_in_order() {
        let g = Geometry::with_components(Dims::new(70, 33, 9), 1, Some(3), 8).unwrap();
        let keys = g.keys();
        assert_eq!(keys.len(), g.packet_count());
        for (i, k) in keys.iter().enumerate() {
            assert_eq!(g.key_index(k), Some(i));
        }
        assert_eq!(keys[0].kind, PacketKind::Coarse);
        assert!(g
            .key_index(&PacketKey {
                kind: PacketKind::Detail,
                level: 4,
                brick: [0; 3]
            })
            .is_none());
    }

    #[test]
    fn odd_mask_marks_pass_through_positions() {
        let g = Geometry::with_components(Dims::new(65, 64, 3), 1, Some(2), 32).unwrap();
        // level 1 band: 33 x 32 x 2; bricks along x: [0,32) and [32,33).
        let k = PacketKey {
            kind: PacketKind::Detail,
            level: 1,
            brick: [1, 0, 0],
        };
        assert_eq!(g.brick_box(&k), Box3::new([32, 0, 0], [33, 32, 2]));
        assert_eq!(g.odd_mask(&k), 0b101);
        // x-high subbands vanish there; y-high remains.
        assert_eq!(subband_extent([1, 32, 2], 0b101, 1), [0, 32, 2]);
        assert_eq!(subband_extent([1, 32, 2], 0b101, 2), [1, 32, 2]);
    }
}
