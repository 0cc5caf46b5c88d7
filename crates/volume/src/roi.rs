//! Axes and half-open boxes in voxel coordinates (the ROI syntax of volstream).

use crate::Dims;
use std::fmt;
use std::str::FromStr;

/// A volume axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Axis {
    /// x, fastest in memory.
    X,
    /// y.
    Y,
    /// z, slowest in memory.
    Z,
}

impl Axis {
    /// 0, 1 or 2.
    pub const fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
    /// The axis of index 0, 1 or 2.
    pub const fn from_index(i: usize) -> Axis {
        match i {
            0 => Axis::X,
            1 => Axis::Y,
            _ => Axis::Z,
        }
    }
}

impl fmt::Display for Axis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(["x", "y", "z"][self.index()])
    }
}

impl FromStr for Axis {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "x" | "X" => Ok(Axis::X),
            "y" | "Y" => Ok(Axis::Y),
            "z" | "Z" => Ok(Axis::Z),
            _ => Err(format!("unknown axis {s:?}: expected x, y or z")),
        }
    }
}

/// Errors of parsing or placing a box.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[non_exhaustive]
pub enum RoiError {
    /// Not six comma-separated non-negative integers.
    #[error("ROI {0:?} is malformed: expected X0,Y0,Z0,X1,Y1,Z1 (six non-negative integers)")]
    Malformed(String),
    /// The box is empty or inverted along an axis.
    #[error("ROI is empty along {axis}: start {start} is not below end {end}")]
    Empty {
        /// The axis.
        axis: Axis,
        /// Start index.
        start: usize,
        /// End index (exclusive).
        end: usize,
    },
    /// The box leaves the volume.
    #[error("ROI end {end} along {axis} is beyond the extent {extent}")]
    OutOfRange {
        /// The axis.
        axis: Axis,
        /// End index (exclusive).
        end: usize,
        /// The volume's extent.
        extent: usize,
    },
}

/// A half-open box `[min, max)` in voxel indices, per axis x, y, z.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Box3 {
    /// Inclusive start per axis.
    pub min: [usize; 3],
    /// Exclusive end per axis.
    pub max: [usize; 3],
}

impl Box3 {
    /// A box from its corners.
    pub const fn new(min: [usize; 3], max: [usize; 3]) -> Self {
        Self { min, max }
    }

    /// The extent of the box (zero along an inverted axis).
    pub fn dims(&self) -> Dims {
        Dims::new(
            self.max[0].saturating_sub(self.min[0]),
            self.max[1].saturating_sub(self.min[1]),
            self.max[2].saturating_sub(self.min[2]),
        )
    }

    /// True when the box holds no voxel.
    pub fn is_empty(&self) -> bool {
        (0..3).any(|a| self.min[a] >= self.max[a])
    }

    /// Checks that the box is non-empty and inside a volume of `dims`.
    ///
    /// # Errors
    /// [`RoiError::Empty`] or [`RoiError::OutOfRange`].
    pub fn check_within(&self, dims: Dims) -> Result<(), RoiError> {
        for (a, &extent) in dims.to_array().iter().enumerate() {
            if self.min[a] >= self.max[a] {
                return Err(RoiError::Empty {
                    axis: Axis::from_index(a),
                    start: self.min[a],
                    end: self.max[a],
                });
            }
            if self.max[a] > extent {
                return Err(RoiError::OutOfRange {
                    axis: Axis::from_index(a),
                    end: self.max[a],
                    extent,
                });
            }
        }
        Ok(())
    }

    /// The intersection with another box (possibly empty).
    pub fn intersect(&self, other: &Box3) -> Box3 {
        let mut b = *self;
        for a in 0..3 {
            b.min[a] = b.min[a].max(other.min[a]);
            b.max[a] = b.max[a].min(other.max[a]);
        }
        b
    }

    /// The box at level `level` of a dyadic pyramid: start divided by
    /// `2^level` rounding down, end rounding up.
    pub fn at_level(&self, level: u32) -> Box3 {
        let mut b = *self;
        for a in 0..3 {
            b.min[a] >>= level;
            b.max[a] = div_ceil_pow2(b.max[a], level);
        }
        b
    }
}

/// `ceil(n / 2^k)`.
pub(crate) const fn div_ceil_pow2(n: usize, k: u32) -> usize {
    if k as usize >= usize::BITS as usize {
        return (n > 0) as usize;
    }
    (n >> k) + ((n & ((1usize << k) - 1)) != 0) as usize
}

impl fmt::Display for Box3 {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{},{},{},{},{},{}",
            self.min[0], self.min[1], self.min[2], self.max[0], self.max[1], self.max[2]
        )
    }
}

impl FromStr for Box3 {
    type Err = RoiError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if parts.len() != 6 {
            return Err(RoiError::Malformed(s.to_owned()));
        }
        let mut v = [0usize; 6];
        for (slot, p) in v.iter_mut().zip(&parts) {
            *slot = p.parse().map_err(|_| RoiError::Malformed(s.to_owned()))?;
        }
        let b = Box3::new([v[0], v[1], v[2]], [v[3], v[4], v[5]]);
        for a in 0..3 {
            if b.min[a] >= b.max[a] {
                return Err(RoiError::Empty {
                    axis: Axis::from_index(a),
                    start: b.min[a],
                    end: b.max[a],
                });
            }
        }
        Ok(b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_validates() {
        let b: Box3 = "1,2,3,4,5,6".parse().unwrap();
        assert_eq!(b.dims(), Dims::new(3, 3, 3));
        assert_eq!(b.to_string(), "1,2,3,4,5,6");
        assert!(matches!(
            "1,2,3".parse::<Box3>(),
            Err(RoiError::Malformed(_))
        ));
        assert!(matches!(
            "1,2,3,4,5,-6".parse::<Box3>(),
            Err(RoiError::Malformed(_))
        ));
        assert!(matches!(
            "4,2,3,1,5,6".parse::<Box3>(),
            Err(RoiError::Empty { axis: Axis::X, .. })
        ));
        assert!(matches!(
            b.check_within(Dims::new(10, 10, 5)),
            Err(RoiError::OutOfRange {
                axis: Axis::Z,
                end: 6,
                extent: 5
            })
        ));
    }

    #[test]
    fn level_rounds_outwards() {
        let b = Box3::new([3, 4, 5], [9, 8, 6]);
        assert_eq!(b.at_level(1), Box3::new([1, 2, 2], [5, 4, 3]));
        assert_eq!(b.at_level(0), b);
        assert_eq!(div_ceil_pow2(1, 70), 1);
        assert_eq!(div_ceil_pow2(0, 3), 0);
        assert_eq!(div_ceil_pow2(17, 3), 3);
    }
}
