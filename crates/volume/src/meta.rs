//! Geometry and value metadata a [`crate::Volume`] carries from its source
//! to its exports: the world frame and axis directions, the stored-to-real
//! value scaling, NIfTI's qform and sform as the file had them, and whether
//! colour voxels had an alpha channel at all.
//!
//! None of it changes a voxel value: volstream keeps the stored values and
//! writes this metadata next to them, so every round trip is lossless.

/// The world frame in which an origin and axis directions are given.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Space {
    /// x increases to the patient's **r**ight, y to the **a**nterior, z to
    /// the **s**uperior (NIfTI's world, "RAS+"; NRRD
    /// `right-anterior-superior`).
    Ras,
    /// x increases to the patient's **l**eft, y to the **p**osterior, z to the
    /// **s**uperior (DICOM's patient frame, "LPS+"; NRRD
    /// `left-posterior-superior`).
    Lps,
}

impl Space {
    /// `"ras"` or `"lps"`.
    pub const fn name(self) -> &'static str {
        match self {
            Space::Ras => "ras",
            Space::Lps => "lps",
        }
    }

    /// Per-axis signs that map a vector of this space into `other`
    /// (RAS and LPS differ in the sign of x and y).
    pub const fn signs_to(self, other: Space) -> [f64; 3] {
        match (self, other) {
            (Space::Ras, Space::Ras) | (Space::Lps, Space::Lps) => [1.0, 1.0, 1.0],
            _ => [-1.0, -1.0, 1.0],
        }
    }

    /// A point or vector of this space expressed in `other`.
    pub fn convert(self, other: Space, v: [f64; 3]) -> [f64; 3] {
        let s = self.signs_to(other);
        [v[0] * s[0], v[1] * s[1], v[2] * s[2]]
    }
}

/// The directions of the voxel axes in a world frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Orientation {
    /// The frame of [`Orientation::directions`] and of the volume's origin.
    pub space: Space,
    /// `directions[a]` is the unit vector along which voxel axis `a`
    /// (x, y, z) increases. Usually orthonormal; a sheared acquisition (CT
    /// gantry tilt, an sform with shear) gives non-orthogonal directions.
    pub directions: [[f64; 3]; 3],
}

impl Orientation {
    /// Axis-aligned directions in `space`.
    pub const fn identity(space: Space) -> Self {
        Self {
            space,
            directions: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        }
    }

    /// The same directions expressed in `space`.
    pub fn in_space(&self, space: Space) -> Self {
        Self {
            space,
            directions: self.directions.map(|d| self.space.convert(space, d)),
        }
    }

    /// The point `steps[a]` world units along each voxel axis `a` from
    /// `origin`: `origin + sum_a steps[a] * directions[a]`, with the axes of
    /// the frame when the orientation is unknown (`None`).
    pub fn moved(orientation: Option<&Self>, origin: [f64; 3], steps: [f64; 3]) -> [f64; 3] {
        let dirs = orientation.map_or(Self::identity(Space::Ras).directions, |o| o.directions);
        std::array::from_fn(|w| origin[w] + (0..3).map(|a| dirs[a][w] * steps[a]).sum::<f64>())
    }

    /// True when the directions are the axes of the frame (within 1e-9).
    pub fn is_axis_aligned(&self) -> bool {
        let id = Self::identity(self.space).directions;
        self.directions
            .iter()
            .flatten()
            .zip(id.iter().flatten())
            .all(|(a, b)| (a - b).abs() < 1e-9)
    }
}

/// How stored values map to real ones: `value = slope * stored + inter`
/// (NIfTI `scl_slope`/`scl_inter`, DICOM RescaleSlope/RescaleIntercept).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Scaling {
    /// The slope (never 0).
    pub slope: f64,
    /// The intercept.
    pub inter: f64,
}

/// A voxel-to-world map as 3 rows of 4: `world[r] = Σ_c m[r][c] * ijk[c] +
/// m[r][3]` for voxel indices `ijk = (i, j, k)`.
pub type Affine = [[f64; 4]; 3];

/// NIfTI's qform and sform as read, both in RAS, with their codes, so that
/// a NIfTI file converts to NIfTI with both transforms intact.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NiftiXforms {
    /// `qform_code` (0 unknown, 1 scanner, 2 aligned, 3 Talairach, 4 MNI, 5 template).
    pub qform_code: i16,
    /// `sform_code`, same codes.
    pub sform_code: i16,
    /// The qform as an affine (quaternion, qfac, pixdim and qoffset), when
    /// `qform_code > 0`.
    pub qform: Option<Affine>,
    /// The sform rows `srow_x`, `srow_y`, `srow_z`, when `sform_code > 0`.
    pub sform: Option<Affine>,
}

/// Everything a volume carries besides dims, type, spacing, origin and voxels.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Metadata {
    /// Axis directions and the world frame of the origin, where the source
    /// gave them.
    pub orientation: Option<Orientation>,
    /// The value scaling, where the source gave one that is not the identity.
    pub scaling: Option<Scaling>,
    /// NIfTI's transforms, when the volume came from NIfTI.
    pub nifti: Option<NiftiXforms>,
    /// True when an `rgba8` volume came from three-component RGB data: its
    /// alpha is 255 everywhere and writers that can hold RGB write three
    /// components, so RGB converts to RGB exactly.
    pub opaque_rgb: bool,
}

/// `m` moved so that voxel `shift` becomes voxel 0 (the affine of a crop).
pub fn shift_affine(m: &Affine, shift: [usize; 3]) -> Affine {
    let mut out = *m;
    for row in &mut out {
        row[3] += (0..3).map(|c| row[c] * shift[c] as f64).sum::<f64>();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spaces_convert_and_shift() {
        assert_eq!(
            Space::Lps.convert(Space::Ras, [1.0, 2.0, 3.0]),
            [-1.0, -2.0, 3.0]
        );
        let o = Orientation::identity(Space::Lps).in_space(Space::Ras);
        assert_eq!(o.directions[0], [-1.0, 0.0, 0.0]);
        assert!(!o.is_axis_aligned());
        assert!(Orientation::identity(Space::Ras).is_axis_aligned());
        let m: Affine = [
            [2.0, 0.0, 0.0, 10.0],
            [0.0, 3.0, 0.0, 20.0],
            [0.0, 0.0, 4.0, 30.0],
        ];
        let s = shift_affine(&m, [1, 2, 3]);
        assert_eq!([s[0][3], s[1][3], s[2][3]], [12.0, 26.0, 42.0]);
    }
}
