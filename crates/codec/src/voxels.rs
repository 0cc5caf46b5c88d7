//! Conversions between canonical voxel bytes and planar `i32` components,
//! and the value statistics of the manifest.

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

/// Writes component `comp` of a run of voxels (`values`, one per voxel)
/// into canonical bytes `row` (`values.len()` voxels).
pub(crate) fn write_row(voxel: VoxelType, comp: usize, values: &[i32], row: &mut [u8]) {
    match voxel {
        VoxelType::U8 => row.iter_mut().zip(values).for_each(|(o, &v)| *o = v as u8),
        VoxelType::I16 | VoxelType::U16 => row
            .chunks_exact_mut(2)
            .zip(values)
            .for_each(|(o, &v)| o.copy_from_slice(&(v as u16).to_le_bytes())),
        VoxelType::Rgba8 => row
            .chunks_exact_mut(4)
            .zip(values)
            .for_each(|(o, &v)| o[comp] = v as u8),
        _ => row.chunks_exact_mut(10).zip(values).for_each(|(o, &v)| {
            o[2 * comp..2 * comp + 2].copy_from_slice(&(v as u16).to_le_bytes())
        }),
    }
}

/// The value a voxel contributes to the histogram: the value of scalar
/// types (`i16` offset by 32768), the BT.601 luma of colour types.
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
        VoxelType::U8 | VoxelType::Rgba8 => 256,
        _ => 65536,
    }
}

/// Offset that turns a table index into the histogram value.
#[cfg(feature = "encode")]
pub(crate) fn histogram_offset(voxel: VoxelType) -> i64 {
    match voxel {
        VoxelType::I16 => -32768,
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
                self.min = self.min.min(lo.into());
                self.max = self.max.max(hi.into());
            }
        }
        self.add_histogram(voxel, data);
    }

    /// Adds scalar voxels given as values (and their canonical bytes).
    pub fn add_scalar(&mut self, values: impl Iterator<Item = i32>, data: &[u8], voxel: VoxelType) {
        let (mut lo, mut hi) = (i32::MAX, i32::MIN);
        for v in values {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        if lo <= hi {
            self.min = self.min.min(lo.into());
            self.max = self.max.max(hi.into());
        }
        self.add_histogram(voxel, data);
    }

    fn add_histogram(&mut self, voxel: VoxelType, data: &[u8]) {
        match voxel {
            VoxelType::U8 => data.iter().for_each(|&b| self.table[b as usize] += 1),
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

#[cfg(all(test, feature = "encode"))]
mod tests {
    use super::*;

    #[test]
    fn planar_round_trip_every_type() {
        for voxel in [
            VoxelType::U8,
            VoxelType::I16,
            VoxelType::U16,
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
    fn luma_of_white_is_full_scale() {
        assert_eq!(histogram_value(VoxelType::Rgba8, &[255, 255, 255, 0]), 255);
        let mut v = Vec::new();
        for c in [1023u16, 4095, 1023, 0, 0] {
            v.extend_from_slice(&c.to_le_bytes());
        }
        assert!(histogram_value(VoxelType::Rgbab64, &v) >= 65400);
    }
}
