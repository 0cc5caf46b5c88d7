//! Conversions between canonical voxel bytes and planar `i32` components,
//! and the value statistics of the manifest.
//!
//! Every integer type becomes `i32` components: `u8`, `i8`, `u16`, `i16`
//! and `i32` by value; `u32` offset by `-2^31` (bit 31 flipped), so that
//! the floor averages of the transform stay averages of the stored values
//! (`floor((a + b) / 2)` commutes with a constant offset).

use volstream_volume::VoxelType;

/// Splits canonical voxel bytes into one `i32` plane per component.
#[cfg(feature = "encode")]
pub(crate) fn to_planar(data: &[u8], voxel: VoxelType) -> Vec<Vec<i32>> {
    let c = voxel.components();
    let n = data.len() / voxel.bytes_per_voxel();
    match voxel {
        VoxelType::U8 => vec![data.iter().map(|&b| i32::from(b)).collect()],
        VoxelType::I16 => vec![data
            .chunks_exact(2)
            .map(|p| i32::from(i16::from_le_bytes([p[0], p[1]])))
            .collect()],
        VoxelType::U16 => vec![data
            .chunks_exact(2)
            .map(|p| i32::from(u16::from_le_bytes([p[0], p[1]])))
            .collect()],
        VoxelType::I8 => vec![data.iter().map(|&b| i32::from(b as i8)).collect()],
        VoxelType::I32 => vec![data
            .chunks_exact(4)
            .map(|p| i32::from_le_bytes([p[0], p[1], p[2], p[3]]))
            .collect()],
        VoxelType::U32 => vec![data
            .chunks_exact(4)
            .map(|p| (u32::from_le_bytes([p[0], p[1], p[2], p[3]]) ^ U32_FLIP) as i32)
            .collect()],
        VoxelType::Rgba8 => (0..c)
            .map(|k| {
                data.iter()
                    .skip(k)
                    .step_by(c)
                    .map(|&b| i32::from(b))
                    .take(n)
                    .collect()
            })
            .collect(),
        _ => (0..c)
            .map(|k| {
                data.chunks_exact(2 * c)
                    .map(|v| i32::from(u16::from_le_bytes([v[2 * k], v[2 * k + 1]])))
                    .collect()
            })
            .collect(),
    }
}

/// The bit that maps `u32` values to `i32` components and back.
const U32_FLIP: u32 = 0x8000_0000;

/// The stored value an `i32` component of `voxel` stands for.
#[cfg(feature = "encode")]
pub(crate) fn component_value(voxel: VoxelType, v: i32) -> i64 {
    match voxel {
        VoxelType::U32 => i64::from((v as u32) ^ U32_FLIP),
        _ => i64::from(v),
    }
}

/// Writes component `comp` of a run of voxels (`values`, one per voxel)
/// into canonical bytes `row` (`values.len()` voxels).
#[inline(always)]
pub(crate) fn write_row<T: crate::transform::Lane>(
    voxel: VoxelType,
    comp: usize,
    values: &[T],
    row: &mut [u8],
) {
    match voxel {
        VoxelType::U8 | VoxelType::I8 => {
            row.iter_mut()
                .zip(values)
                .for_each(|(o, &v)| *o = v.to_i32() as u8);
        }
        VoxelType::I32 => row
            .chunks_exact_mut(4)
            .zip(values)
            .for_each(|(o, &v)| o.copy_from_slice(&v.to_i32().to_le_bytes())),
        VoxelType::U32 => row
            .chunks_exact_mut(4)
            .zip(values)
            .for_each(|(o, &v)| o.copy_from_slice(&((v.to_i32() as u32) ^ U32_FLIP).to_le_bytes())),
        VoxelType::I16 | VoxelType::U16 => row
            .chunks_exact_mut(2)
            .zip(values)
            .for_each(|(o, &v)| o.copy_from_slice(&(v.to_i32() as u16).to_le_bytes())),
        VoxelType::Rgba8 => row
            .chunks_exact_mut(4)
            .zip(values)
            .for_each(|(o, &v)| o[comp] = v.to_i32() as u8),
        _ => row.chunks_exact_mut(10).zip(values).for_each(|(o, &v)| {
            o[2 * comp..2 * comp + 2].copy_from_slice(&(v.to_i32() as u16).to_le_bytes())
        }),
    }
}

/// The value a voxel contributes to the histogram table: the value of
/// 8- and 16-bit scalar types (`i8` offset by 128, `i16` by 32768), the
/// top 16 bits of 32-bit ones (`i32` offset by 2^31), the BT.601 luma of
/// colour types.
///
/// * `rgba8`: `(19595 R + 38470 G + 7471 B + 32768) >> 16`, 0..=255;
/// * `rgbab64`: the same weights on R, G, B scaled to 16 bits
///   (`R << 6`, `G << 4`, `B << 6`), 0..=65535.
pub fn histogram_value(voxel: VoxelType, v: &[u8]) -> usize {
    let luma = |r: u32, g: u32, b: u32| ((19595 * r + 38470 * g + 7471 * b + 32768) >> 16) as usize;
    let u16_at = |i: usize| u32::from(u16::from_le_bytes([v[2 * i], v[2 * i + 1]]));
    match voxel {
        VoxelType::U8 => v[0].into(),
        VoxelType::I16 => (i32::from(i16::from_le_bytes([v[0], v[1]])) + 32768) as usize,
        VoxelType::U16 => u16_at(0) as usize,
        VoxelType::I8 => (i32::from(v[0] as i8) + 128) as usize,
        VoxelType::U32 => (u32::from_le_bytes([v[0], v[1], v[2], v[3]]) >> 16) as usize,
        VoxelType::I32 => {
            ((u32::from_le_bytes([v[0], v[1], v[2], v[3]]) ^ U32_FLIP) >> 16) as usize
        }
        VoxelType::Rgba8 => luma(v[0].into(), v[1].into(), v[2].into()),
        _ => luma(
            (u16_at(0) & 0x3ff) << 6,
            (u16_at(1) & 0xfff) << 4,
            (u16_at(2) & 0x3ff) << 6,
        )
        .min(65535),
    }
}

/// Size of the table of histogram values of a type.
#[cfg(feature = "encode")]
pub(crate) fn histogram_domain(voxel: VoxelType) -> usize {
    match voxel {
        VoxelType::U8 | VoxelType::I8 | VoxelType::Rgba8 => 256,
        _ => 65536,
    }
}

/// Offset that turns a table index into the histogram value.
#[cfg(feature = "encode")]
pub(crate) fn histogram_offset(voxel: VoxelType) -> i64 {
    match voxel {
        VoxelType::I8 => -128,
        VoxelType::I16 => -32768,
        VoxelType::I32 => -(1 << 31),
        _ => 0,
    }
}

/// Bits dropped from a value for its histogram table index (16 for the
/// 32-bit types, whose table has 65536 entries of 65536 values each).
#[cfg(feature = "encode")]
pub(crate) fn histogram_shift(voxel: VoxelType) -> u32 {
    match voxel {
        VoxelType::U32 | VoxelType::I32 => 16,
        _ => 0,
    }
}

/// Statistics gathered while encoding.
#[cfg(feature = "encode")]
#[derive(Clone, Debug)]
pub(crate) struct Stats {
    pub min: i64,
    pub max: i64,
    pub table: Vec<u64>,
}

#[cfg(feature = "encode")]
impl Stats {
    pub fn new(voxel: VoxelType) -> Self {
        Stats {
            min: i64::MAX,
            max: i64::MIN,
            table: vec![0; histogram_domain(voxel)],
        }
    }

    /// Adds the voxels of `data` (canonical bytes) given their planes.
    pub fn add(&mut self, voxel: VoxelType, data: &[u8], planes: &[Vec<i32>]) {
        for p in planes {
            if let (Some(&lo), Some(&hi)) = (p.iter().min(), p.iter().max()) {
                // The component mapping is monotonic.
                self.min = self.min.min(component_value(voxel, lo));
                self.max = self.max.max(component_value(voxel, hi));
            }
        }
        self.add_histogram(voxel, data);
    }

    /// Adds the voxels of an 8- or 16-bit scalar type, given as values:
    /// one pass for the histogram, the extremes read off it.
    pub fn add_exact<T: ExactHistogram>(&mut self, values: &[T]) {
        self.add_exact_rows([values]);
    }

    /// [`Stats::add_exact`] of values given as rows (a box read in place).
    pub fn add_exact_rows<'a, T: ExactHistogram + 'a>(
        &mut self,
        rows: impl IntoIterator<Item = &'a [T]>,
    ) {
        if let Some((lo, hi)) = count_interleaved(&mut self.table, rows) {
            self.min = self.min.min(T::value(lo));
            self.max = self.max.max(T::value(hi));
        }
    }

    fn add_histogram(&mut self, voxel: VoxelType, data: &[u8]) {
        match voxel {
            VoxelType::U8 => {
                count_interleaved(&mut self.table, [data]);
            }
            _ => data
                .chunks_exact(voxel.bytes_per_voxel())
                .for_each(|v| self.table[histogram_value(voxel, v)] += 1),
        }
    }

    pub fn merge(&mut self, o: &Stats) {
        self.min = self.min.min(o.min);
        self.max = self.max.max(o.max);
        self.table
            .iter_mut()
            .zip(&o.table)
            .for_each(|(a, b)| *a += b);
    }
}

/// A voxel type whose histogram (section 6) has one entry per value, in
/// the order of the values.
#[cfg(feature = "encode")]
pub(crate) trait ExactHistogram: Copy {
    /// Entries of the table: every `index` is below it.
    const SIZE: usize;
    fn index(self) -> usize;
    fn value(index: usize) -> i64;
}

/// The unsigned types: the value is its own index.
macro_rules! exact_unsigned {
    ($t:ty) => {
        #[cfg(feature = "encode")]
        impl ExactHistogram for $t {
            const SIZE: usize = 1 << <$t>::BITS;
            fn index(self) -> usize {
                self.into()
            }
            fn value(index: usize) -> i64 {
                index as i64
            }
        }
    };
}
exact_unsigned!(u8);
exact_unsigned!(u16);

#[cfg(feature = "encode")]
impl ExactHistogram for i16 {
    const SIZE: usize = 1 << 16;
    fn index(self) -> usize {
        usize::from(self as u16 ^ 0x8000)
    }
    fn value(index: usize) -> i64 {
        index as i64 - 32768
    }
}

/// Adds one to `table[v.index()]` for each value, counting in four `u32`
/// tables in turn and adding them to `table` at the end. With one table,
/// each increment would wait for the one before it wherever a value
/// repeats (the zero background of most scans): it reads what that one
/// wrote. `table` has `T::SIZE` entries. Returns the lowest and the
/// highest index counted.
#[cfg(feature = "encode")]
fn count_interleaved<'a, T: ExactHistogram + 'a>(
    table: &mut [u64],
    rows: impl IntoIterator<Item = &'a [T]>,
) -> Option<(usize, usize)> {
    let mut lanes = vec![[0u32; 4]; T::SIZE];
    // A slice of constant length, so that indexing it by a value of the
    // type needs no bounds check.
    let lanes = &mut lanes[..T::SIZE];
    let table = &mut table[..T::SIZE];
    let (mut lo, mut hi) = (usize::MAX, 0);
    let mut flush = |lanes: &mut [[u32; 4]]| {
        for (i, (t, l)) in table.iter_mut().zip(lanes.iter_mut()).enumerate() {
            let c = l.iter().map(|&c| u64::from(c)).sum::<u64>();
            if c > 0 {
                (lo, hi) = (lo.min(i), hi.max(i));
            }
            *t += c;
            *l = [0; 4];
        }
    };
    // The lanes are flushed before they hold 2^30 values, so no u32 count
    // overflows.
    let mut pending = 0usize;
    for row in rows {
        for piece in row.chunks(1 << 29) {
            if pending + piece.len() > 1 << 30 {
                flush(lanes);
                pending = 0;
            }
            pending += piece.len();
            let quads = piece.chunks_exact(4);
            let rest = quads.remainder();
            for q in quads {
                for (lane, v) in q.iter().enumerate() {
                    lanes[v.index()][lane] += 1;
                }
            }
            for v in rest {
                lanes[v.index()][0] += 1;
            }
        }
    }
    flush(lanes);
    (lo <= hi).then_some((lo, hi))
}

#[cfg(all(test, feature = "encode"))]
mod tests {
    use super::*;

    /// `n` bytes of a xorshift sequence from `seed`, each kept by `keep`.
    fn xorshift_bytes(seed: u64, n: usize, keep: impl Fn(u64) -> u8) -> Vec<u8> {
        let mut r = seed;
        (0..n)
            .map(|_| {
                r ^= r << 13;
                r ^= r >> 7;
                r ^= r << 17;
                keep(r)
            })
            .collect()
    }

    #[test]
    fn histograms_count_each_voxel_at_its_histogram_value() {
        let data = xorshift_bytes(0x2545_f491_4f6c_dd1d, 4096, |r| r as u8);
        for voxel in [
            VoxelType::U8,
            VoxelType::I8,
            VoxelType::U16,
            VoxelType::I16,
            VoxelType::U32,
        ] {
            let mut stats = Stats::new(voxel);
            stats.add_histogram(voxel, &data);
            let mut expected = vec![0u64; histogram_domain(voxel)];
            for v in data.chunks_exact(voxel.bytes_per_voxel()) {
                expected[histogram_value(voxel, v)] += 1;
            }
            assert_eq!(stats.table, expected, "{voxel}");
        }
    }

    /// The typed path of the 8- and 16-bit encoders: the same table as
    /// the byte path, and the extremes read off it, over two calls (the
    /// second adds to the first) and a length that is not a multiple of
    /// the four counting lanes.
    #[test]
    fn exact_histograms_match_the_byte_path_and_find_the_extremes() {
        // Mostly zeros, as a scan's background.
        let data = xorshift_bytes(0x9e37_79b9_7f4a_7c15, 4099 * 2, |r| {
            if r % 4 == 0 {
                r as u8
            } else {
                0
            }
        });
        fn check<T: ExactHistogram + Into<i64>>(voxel: VoxelType, data: &[u8], values: &[T]) {
            let (a, b) = values.split_at(values.len() / 3);
            let mut typed = Stats::new(voxel);
            typed.add_exact(a);
            typed.add_exact(b);
            let mut bytes = Stats::new(voxel);
            bytes.add_histogram(voxel, data);
            assert_eq!(typed.table, bytes.table, "{voxel}");
            let min = values.iter().map(|&v| v.into()).min().unwrap();
            let max = values.iter().map(|&v| v.into()).max().unwrap();
            assert_eq!((typed.min, typed.max), (min, max), "{voxel}");
        }
        check(VoxelType::U8, &data, &data);
        let words =
            |d: &[u8]| -> Vec<[u8; 2]> { d.chunks_exact(2).map(|c| [c[0], c[1]]).collect() };
        let u: Vec<u16> = words(&data).into_iter().map(u16::from_le_bytes).collect();
        check(VoxelType::U16, &data, &u);
        let i: Vec<i16> = words(&data).into_iter().map(i16::from_le_bytes).collect();
        check(VoxelType::I16, &data, &i);
    }

    #[test]
    fn planar_round_trip_every_type() {
        for voxel in [
            VoxelType::U8,
            VoxelType::I8,
            VoxelType::I16,
            VoxelType::U16,
            VoxelType::U32,
            VoxelType::I32,
            VoxelType::Rgba8,
            VoxelType::Rgbab64,
        ] {
            let data: Vec<u8> = (0..voxel.bytes_per_voxel() * 7)
                .map(|i| (i * 37 % 251) as u8)
                .collect();
            let planes = to_planar(&data, voxel);
            assert_eq!(planes.len(), voxel.components());
            let mut back = vec![0u8; data.len()];
            for (c, p) in planes.iter().enumerate() {
                write_row(voxel, c, p, &mut back);
            }
            assert_eq!(back, data, "{voxel}");
        }
    }

    #[test]
    fn u32_components_keep_order_and_averages() {
        let vals = [0u32, 1, 0x7fff_ffff, 0x8000_0000, u32::MAX];
        let data: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let p = &to_planar(&data, VoxelType::U32)[0];
        assert!(p.windows(2).all(|w| w[0] < w[1]));
        for (&c, &v) in p.iter().zip(&vals) {
            assert_eq!(component_value(VoxelType::U32, c), i64::from(v));
        }
        // floor((a + b) / 2) of the components maps to that of the values.
        let (a, b) = (p[2], p[3]);
        let avg = a + ((b - a) >> 1);
        assert_eq!(component_value(VoxelType::U32, avg), 0x7fff_ffff);
    }

    #[test]
    fn luma_of_white_is_full_scale() {
        assert_eq!(histogram_value(VoxelType::Rgba8, &[255, 255, 255, 0]), 255);
        let mut v = Vec::new();
        for c in [1023u16, 4095, 1023, 0, 0] {
            v.extend_from_slice(&c.to_le_bytes());
        }
        assert!(histogram_value(VoxelType::Rgbab64, &v) >= 65400);
    }
}
