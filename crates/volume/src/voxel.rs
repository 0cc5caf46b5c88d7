//! Voxel types and their component encodings.

use std::fmt;
use std::str::FromStr;

/// The voxel types volstream holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
#[non_exhaustive]
pub enum VoxelType {
    /// Unsigned 8-bit scalar (VOLS).
    U8,
    /// Signed 16-bit scalar (CT in Hounsfield units, typically).
    I16,
    /// Unsigned 16-bit scalar.
    U16,
    /// 32-bit float scalar.
    F32,
    /// Four unsigned bytes R, G, B, A (VOLB).
    Rgba8,
    /// VOLC: R 10 bits, G 12 bits, B 10 bits, alpha 16 bits, beta 16 bits,
    /// held as five little-endian `u16`.
    Rgbab64,
    /// Signed 8-bit scalar.
    I8,
    /// Unsigned 32-bit scalar.
    U32,
    /// Signed 32-bit scalar.
    I32,
    /// 64-bit float scalar.
    F64,
}

impl VoxelType {
    /// Every type, in declaration order (the first six are the types of
    /// VOL and of the first releases).
    pub const ALL: [VoxelType; 10] = [
        VoxelType::U8,
        VoxelType::I16,
        VoxelType::U16,
        VoxelType::F32,
        VoxelType::Rgba8,
        VoxelType::Rgbab64,
        VoxelType::I8,
        VoxelType::U32,
        VoxelType::I32,
        VoxelType::F64,
    ];

    /// The name used on the command line and in JSON.
    pub const fn name(self) -> &'static str {
        match self {
            VoxelType::U8 => "u8",
            VoxelType::I16 => "i16",
            VoxelType::U16 => "u16",
            VoxelType::F32 => "f32",
            VoxelType::Rgba8 => "rgba8",
            VoxelType::Rgbab64 => "rgbab64",
            VoxelType::I8 => "i8",
            VoxelType::U32 => "u32",
            VoxelType::I32 => "i32",
            VoxelType::F64 => "f64",
        }
    }

    /// Components per voxel.
    pub const fn components(self) -> usize {
        match self {
            VoxelType::Rgba8 => 4,
            VoxelType::Rgbab64 => 5,
            _ => 1,
        }
    }

    /// Bytes per component in memory.
    pub const fn component_bytes(self) -> usize {
        match self {
            VoxelType::U8 | VoxelType::I8 | VoxelType::Rgba8 => 1,
            VoxelType::I16 | VoxelType::U16 | VoxelType::Rgbab64 => 2,
            VoxelType::F32 | VoxelType::U32 | VoxelType::I32 => 4,
            VoxelType::F64 => 8,
        }
    }

    /// Bytes per voxel in memory.
    pub const fn bytes_per_voxel(self) -> usize {
        self.components() * self.component_bytes()
    }

    /// Significant bits of component `c` (the VOLC packing for rgbab64).
    pub const fn component_bits(self, c: usize) -> u32 {
        match self {
            VoxelType::Rgbab64 => match c {
                0 | 2 => 10,
                1 => 12,
                _ => 16,
            },
            VoxelType::U8 | VoxelType::I8 | VoxelType::Rgba8 => 8,
            VoxelType::I16 | VoxelType::U16 => 16,
            VoxelType::F32 | VoxelType::U32 | VoxelType::I32 => 32,
            VoxelType::F64 => 64,
        }
    }

    /// True for signed integer components.
    pub const fn is_signed(self) -> bool {
        matches!(self, VoxelType::I8 | VoxelType::I16 | VoxelType::I32)
    }

    /// True for floating-point components.
    pub const fn is_float(self) -> bool {
        matches!(self, VoxelType::F32 | VoxelType::F64)
    }

    /// Smallest and largest value a component can hold (the widest
    /// component for rgbab64).
    pub fn component_range(self) -> (f64, f64) {
        match self {
            VoxelType::U8 | VoxelType::Rgba8 => (0.0, 255.0),
            VoxelType::I16 => (-32768.0, 32767.0),
            VoxelType::U16 | VoxelType::Rgbab64 => (0.0, 65535.0),
            VoxelType::F32 => (f64::from(f32::MIN), f64::from(f32::MAX)),
            VoxelType::I8 => (-128.0, 127.0),
            VoxelType::U32 => (0.0, f64::from(u32::MAX)),
            VoxelType::I32 => (f64::from(i32::MIN), f64::from(i32::MAX)),
            VoxelType::F64 => (f64::MIN, f64::MAX),
        }
    }

    /// Calls `f` with every component value of `data` (canonical encoding).
    pub fn for_each_component(self, data: &[u8], mut f: impl FnMut(f64)) {
        match self {
            VoxelType::U8 | VoxelType::Rgba8 => data.iter().for_each(|&b| f(f64::from(b))),
            VoxelType::I16 => data
                .chunks_exact(2)
                .for_each(|c| f(f64::from(i16::from_le_bytes([c[0], c[1]])))),
            VoxelType::U16 | VoxelType::Rgbab64 => data
                .chunks_exact(2)
                .for_each(|c| f(f64::from(u16::from_le_bytes([c[0], c[1]])))),
            VoxelType::F32 => data.chunks_exact(4).for_each(|c| {
                let v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                if !v.is_nan() {
                    f(f64::from(v));
                }
            }),
            VoxelType::I8 => data.iter().for_each(|&b| f(f64::from(b as i8))),
            VoxelType::U32 => data
                .chunks_exact(4)
                .for_each(|c| f(f64::from(u32::from_le_bytes([c[0], c[1], c[2], c[3]])))),
            VoxelType::I32 => data
                .chunks_exact(4)
                .for_each(|c| f(f64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]])))),
            VoxelType::F64 => data.chunks_exact(8).for_each(|c| {
                let mut b = [0u8; 8];
                b.copy_from_slice(c);
                let v = f64::from_le_bytes(b);
                if !v.is_nan() {
                    f(v);
                }
            }),
        }
    }

    /// Appends one component value in this type's encoding, rounding and
    /// clamping to the type's range.
    pub fn push_component(self, out: &mut Vec<u8>, v: f64) {
        let (lo, hi) = self.component_range();
        let r = v.round().clamp(lo, hi);
        match self {
            VoxelType::U8 | VoxelType::Rgba8 => out.push(r as u8),
            VoxelType::I16 => out.extend_from_slice(&(r as i16).to_le_bytes()),
            VoxelType::U16 | VoxelType::Rgbab64 => out.extend_from_slice(&(r as u16).to_le_bytes()),
            VoxelType::F32 => out.extend_from_slice(&(v as f32).to_le_bytes()),
            VoxelType::I8 => out.push(r as i8 as u8),
            VoxelType::U32 => out.extend_from_slice(&(r as u32).to_le_bytes()),
            VoxelType::I32 => out.extend_from_slice(&(r as i32).to_le_bytes()),
            VoxelType::F64 => out.extend_from_slice(&v.to_le_bytes()),
        }
    }
}

impl fmt::Display for VoxelType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for VoxelType {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        VoxelType::ALL
            .into_iter()
            .find(|t| t.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                let names: Vec<&str> = VoxelType::ALL.iter().map(|t| t.name()).collect();
                format!(
                    "unknown voxel type {s:?}: expected one of {}",
                    names.join(", ")
                )
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for t in VoxelType::ALL {
            assert_eq!(t.name().parse::<VoxelType>().unwrap(), t);
        }
        assert!("u64".parse::<VoxelType>().is_err());
        assert_eq!(VoxelType::Rgbab64.bytes_per_voxel(), 10);
        assert_eq!(VoxelType::F64.bytes_per_voxel(), 8);
        assert_eq!(VoxelType::I8.component_bits(0), 8);
    }

    #[test]
    fn new_types_push_and_read_back() {
        for (t, v) in [
            (VoxelType::I8, -128.0),
            (VoxelType::I8, 127.0),
            (VoxelType::U32, 4_294_967_295.0),
            (VoxelType::I32, -2_147_483_648.0),
            (VoxelType::F64, -1.0e300),
            (VoxelType::F64, 0.1),
        ] {
            let mut out = Vec::new();
            t.push_component(&mut out, v);
            assert_eq!(out.len(), t.component_bytes());
            let mut got = Vec::new();
            t.for_each_component(&out, |x| got.push(x));
            assert_eq!(got, [v], "{t}");
        }
        let mut out = Vec::new();
        VoxelType::I8.push_component(&mut out, -500.0);
        VoxelType::U32.push_component(&mut out, -3.0);
        assert_eq!(out, [0x80, 0, 0, 0, 0]);
        assert!(VoxelType::I32.is_signed() && VoxelType::F64.is_float());
    }
}
