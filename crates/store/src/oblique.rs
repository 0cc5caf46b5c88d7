//! Oblique cross-sections: a grid of samples on any plane through a
//! store's volume, decoded tile by tile from only the packets its samples
//! need.
//!
//! Pixel `(i, j)` samples the level-0 voxel coordinate `origin + i·u +
//! j·v` (voxel centres at integer coordinates); at level `T` that point
//! is `(p − (2^T − 1)/2) / 2^T` in level-`T` voxels (each level-`T` voxel's
//! centre is the centre of the `2^T` voxels it stands for). Samples
//! farther than half a voxel outside the volume are 0; the others are
//! interpolated from the voxels around them (trilinear, clamped at the
//! faces) or taken from the nearest voxel (the stored values themselves).
//!
//! The samples fall in tiles of `TILE³` level-`T` voxels. The tiles are
//! reconstructed one z layer of tiles at a time (each with one more voxel
//! on its upper faces, for the interpolation), and the packets no later
//! layer needs are dropped after each layer: memory holds the packets of
//! about one layer of tiles, whatever the plane.

use crate::{Store, StoreError};
use volstream_volume::{Box3, Image2D, Volume};

/// Tile edge, in level-`T` voxels.
const TILE: usize = 32;

/// Bound on the magnitude of a plane's coordinates and steps.
const MAX_COORD: f64 = 1e12;

/// Most samples of one cross-section (4096 × 4096; the request then
/// holds 8 bytes per sample besides the image).
pub const MAX_PLANE_PIXELS: usize = 1 << 24;

/// A grid of samples on a plane (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// Level-0 voxel coordinates of pixel `(0, 0)`.
    pub origin: [f64; 3],
    /// Step from one pixel of a row to the next, in level-0 voxels.
    pub u: [f64; 3],
    /// Step from one row to the next, in level-0 voxels.
    pub v: [f64; 3],
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

/// How a sample between voxel centres gets its value.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Interpolation {
    /// Trilinear, rounded to the voxel type (floats kept).
    #[default]
    Linear,
    /// The nearest voxel's value, exactly as stored.
    Nearest,
}

impl std::str::FromStr for Interpolation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "linear" => Ok(Interpolation::Linear),
            "nearest" => Ok(Interpolation::Nearest),
            other => Err(format!(
                "unknown interpolation {other:?}: expected linear or nearest"
            )),
        }
    }
}

/// Three numbers `A,B,C` (a plane's origin or step, as the server's query
/// and the command line write them): finite and below 1e12 in magnitude.
///
/// # Errors
/// A message quoting the text.
pub fn parse_vec3(s: &str) -> Result<[f64; 3], String> {
    let bad =
        || format!("{s:?} is not three numbers A,B,C (finite, below {MAX_COORD:e} in magnitude)");
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad())?;
    match v[..] {
        [a, b, c] if v.iter().all(|x| x.abs() < MAX_COORD) => Ok([a, b, c]),
        _ => Err(bad()),
    }
}

/// Two counts `W,H` (a plane's width and height in pixels).
///
/// # Errors
/// A message quoting the text.
pub fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let bad = || format!("{s:?} is not W,H (two positive integers)");
    let (w, h) = s.split_once(',').ok_or_else(bad)?;
    Ok((
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    ))
}

impl Plane {
    /// Checks the numbers: finite, and at least one and at most
    /// [`MAX_PLANE_PIXELS`] pixels.
    ///
    /// # Errors
    /// A message naming what is wrong.
    pub fn check(&self) -> Result<(), String> {
        let finite = |a: &[f64; 3]| a.iter().all(|v| v.abs() < MAX_COORD);
        if !finite(&self.origin) || !finite(&self.u) || !finite(&self.v) {
            return Err("origin, u and v must be finite numbers".into());
        }
        match self.width.checked_mul(self.height) {
            Some(n) if (1..=MAX_PLANE_PIXELS).contains(&n) => Ok(()),
            _ => Err(format!(
                "{} x {} pixels: at least 1 and at most {MAX_PLANE_PIXELS} in all",
                self.width, self.height
            )),
        }
    }

    /// Level-0 voxel coordinates of pixel `(i, j)`.
    fn point(&self, i: usize, j: usize) -> [f64; 3] {
        let (i, j) = (i as f64, j as f64);
        std::array::from_fn(|a| self.origin[a] + i * self.u[a] + j * self.v[a])
    }
}

/// Where one pixel's value comes from: the level-`T` voxel that anchors it
/// (the lower corner of its eight neighbours, or the nearest voxel) and
/// the fractions towards the next voxel along each axis.
#[derive(Clone, Copy)]
struct Sample {
    at: [usize; 3],
    frac: [f64; 3],
}

/// The level-`T` voxel grid the samples are taken on.
struct Grid {
    /// Level-`T` dimensions.
    band: [usize; 3],
    /// `2^T`.
    scale: f64,
    /// `(2^T - 1) / 2`: where the centre of level-`T` voxel 0 is in
    /// level-0 coordinates.
    centre: f64,
    interpolation: Interpolation,
}

impl Grid {
    /// The sample at level-0 coordinates `p`, or `None` more than half a
    /// voxel outside the volume.
    fn sample(&self, p: [f64; 3]) -> Option<Sample> {
        let mut s = Sample {
            at: [0; 3],
            frac: [0.0; 3],
        };
        for (a, &pa) in p.iter().enumerate() {
            let q = (pa - self.centre) / self.scale;
            let top = (self.band[a] - 1) as f64;
            if !(q >= -0.5 && q <= top + 0.5) {
                return None;
            }
            let c = q.clamp(0.0, top);
            match self.interpolation {
                Interpolation::Nearest => s.at[a] = (c + 0.5).floor().min(top) as usize,
                Interpolation::Linear => {
                    // The lower neighbour; the upper one is at + 1 (none
                    // on an axis of one voxel, whose fraction is then 0).
                    let lo = c.floor().min((self.band[a].max(2) - 2) as f64);
                    s.at[a] = lo as usize;
                    s.frac[a] = c - lo;
                }
            }
        }
        Some(s)
    }
}

impl Store {
    /// The cross-section of the volume at `level` on `plane` (see the
    /// module docs), as an image of the volume's voxel type: row `j`,
    /// pixel `i` at `data[(j * width + i) * bytes_per_voxel..]`.
    ///
    /// # Errors
    /// [`StoreError::Plane`] for a bad plane, [`StoreError::Plan`] for a
    /// bad level, and the errors of [`Store::decode`].
    pub fn oblique(
        &self,
        plane: &Plane,
        level: u32,
        interpolation: Interpolation,
    ) -> Result<Image2D, StoreError> {
        self.oblique_until(plane, level, interpolation, &|| false)
    }

    /// [`Store::oblique`] that gives up with [`StoreError::Cancelled`] as
    /// soon as `stop` says so, which it asks before each layer of tiles
    /// (the server's answer when its client has gone away).
    ///
    /// # Errors
    /// As [`Store::oblique`], and [`StoreError::Cancelled`].
    pub fn oblique_until(
        &self,
        plane: &Plane,
        level: u32,
        interpolation: Interpolation,
        stop: &dyn Fn() -> bool,
    ) -> Result<Image2D, StoreError> {
        plane.check().map_err(StoreError::Plane)?;
        let full = self.geom.dims.full_box();
        // Checks the level (and that the volume is not empty).
        self.plan(Some(full), level, None)?;
        let voxel = self.manifest.voxel;
        let bpv = voxel.bytes_per_voxel();
        let mut data = vec![0u8; plane.width * plane.height * bpv];
        let band = full.at_level(level).dims().to_array();
        let scale = f64::from(1u32 << level);
        let centre = (scale - 1.0) / 2.0;
        let tiles = band.map(|n| n.div_ceil(TILE));
        let grid = Grid {
            band,
            scale,
            centre,
            interpolation,
        };
        // The pixels inside the volume grouped by the tile of their
        // anchor (a counting sort: 8 bytes per pixel, whatever the tiles).
        let n_tiles = tiles[0] * tiles[1] * tiles[2];
        let tile_of =
            |at: [usize; 3]| ((at[2] / TILE) * tiles[1] + at[1] / TILE) * tiles[0] + at[0] / TILE;
        let mut tile_of_pixel = vec![u32::MAX; plane.width * plane.height];
        let mut starts = vec![0usize; n_tiles + 1];
        for j in 0..plane.height {
            for i in 0..plane.width {
                if let Some(s) = grid.sample(plane.point(i, j)) {
                    let t = tile_of(s.at);
                    tile_of_pixel[j * plane.width + i] = t as u32;
                    starts[t + 1] += 1;
                }
            }
        }
        for t in 0..n_tiles {
            starts[t + 1] += starts[t];
        }
        let mut order = vec![0u32; starts[n_tiles]];
        let mut fill = starts.clone();
        for (pixel, &t) in tile_of_pixel.iter().enumerate() {
            if t != u32::MAX {
                order[fill[t as usize]] = pixel as u32;
                fill[t as usize] += 1;
            }
        }
        drop(tile_of_pixel);
        let pixels_of = |t: usize| &order[starts[t]..starts[t + 1]];
        let mut rec = self.reconstructor();
        let mut held: Vec<usize> = Vec::new();
        let span = |t: usize, n: usize| (t * TILE, ((t + 1) * TILE + 1).min(n));
        for tz in 0..tiles[2] {
            let layer = tz * tiles[0] * tiles[1]..(tz + 1) * tiles[0] * tiles[1];
            if starts[layer.start] == starts[layer.end] {
                continue;
            }
            if stop() {
                return Err(StoreError::Cancelled);
            }
            // Each tile with samples, one voxel more on its upper faces,
            // as a level-0 box.
            let mut boxes = Vec::new();
            for t in layer {
                if pixels_of(t).is_empty() {
                    continue;
                }
                let tc = [t % tiles[0], t / tiles[0] % tiles[1], tz];
                let r: [(usize, usize); 3] = std::array::from_fn(|a| span(tc[a], band[a]));
                let b = Box3::new(
                    r.map(|(lo, _)| lo << level),
                    std::array::from_fn(|a| (r[a].1 << level).min(full.max[a])),
                );
                boxes.push((t, b));
            }
            let mut indices = Vec::new();
            for (_, b) in &boxes {
                indices.extend(self.plan(Some(*b), level, None)?);
            }
            self.load_held(&mut rec, &mut held, indices)?;
            for (t, b) in &boxes {
                let tile = rec.extract(b, level)?;
                let min = b.at_level(level).min;
                for &pixel in pixels_of(*t) {
                    let pixel = pixel as usize;
                    let p = plane.point(pixel % plane.width, pixel / plane.width);
                    let s = grid
                        .sample(p)
                        .expect("a pixel sorted into a tile is inside");
                    let at: [usize; 3] = std::array::from_fn(|a| s.at[a] - min[a]);
                    let out = &mut data[pixel * bpv..(pixel + 1) * bpv];
                    write_sample(&tile, at, s.frac, interpolation, out);
                }
            }
            // The next layer's tiles start at this plane.
            let next = (((tz + 1) * TILE) << level).min(full.max[2]);
            self.forget_before(&mut rec, &mut held, next);
        }
        Ok(Image2D {
            width: plane.width,
            height: plane.height,
            voxel,
            data,
        })
    }
}

/// Writes the sample anchored at voxel `at` of `tile` into `out` (one
/// voxel's bytes).
fn write_sample(
    tile: &Volume,
    at: [usize; 3],
    frac: [f64; 3],
    interpolation: Interpolation,
    out: &mut [u8],
) {
    let voxel = tile.voxel();
    let d = tile.dims().to_array();
    if interpolation == Interpolation::Nearest || frac == [0.0; 3] {
        out.copy_from_slice(tile.voxel_bytes(at[0], at[1], at[2]));
        return;
    }
    let comps = voxel.components();
    let mut acc = [0f64; 4];
    for corner in 0..8usize {
        let mut w = 1.0;
        let mut p = at;
        for a in 0..3 {
            let up = corner >> a & 1 == 1;
            w *= if up { frac[a] } else { 1.0 - frac[a] };
            if up {
                // An axis of one voxel has no upper neighbour (its
                // fraction is 0, so its weight is too).
                p[a] = (p[a] + 1).min(d[a] - 1);
            }
        }
        if w == 0.0 {
            continue;
        }
        let mut k = 0;
        voxel.for_each_component(tile.voxel_bytes(p[0], p[1], p[2]), |v| {
            acc[k] += w * v;
            k += 1;
        });
    }
    let mut bytes = Vec::with_capacity(out.len());
    for &v in &acc[..comps] {
        voxel.push_component(&mut bytes, v);
    }
    out.copy_from_slice(&bytes);
}

#[cfg(test)]
mod tests {
    use super::*;
    use volstream_volume::{Axis, Dims, VoxelType};

    fn store_of(vol: &Volume, dir: &std::path::Path) -> Store {
        let opts = crate::EncodeOptions {
            brick: 8,
            levels: Some(2),
            ..crate::EncodeOptions::default()
        };
        crate::encode_to_store(vol, dir, &opts, &|_, _| {}).unwrap();
        Store::open(dir).unwrap()
    }

    fn ramp(dims: Dims) -> Volume {
        let n = dims.x * dims.y * dims.z;
        let data: Vec<u8> = (0..n)
            .flat_map(|i| {
                let (x, y, z) = (i % dims.x, i / dims.x % dims.y, i / (dims.x * dims.y));
                ((x * 7 + y * 3 + z * 11 + (x * y) % 5) as u16).to_le_bytes()
            })
            .collect();
        Volume::new(dims, VoxelType::U16, data).unwrap()
    }

    fn u16_at(img: &Image2D, i: usize, j: usize) -> u16 {
        let k = (j * img.width + i) * 2;
        u16::from_le_bytes([img.data[k], img.data[k + 1]])
    }

    /// An axis-aligned plane with unit steps is the stored slice, at every
    /// level, with either interpolation.
    #[test]
    fn axis_aligned_planes_are_the_slices() {
        let dir = tempfile::tempdir().unwrap();
        let vol = ramp(Dims::new(45, 38, 70));
        let store = store_of(&vol, dir.path());
        for level in 0..=2u32 {
            let s = f64::from(1u32 << level);
            let c = (s - 1.0) / 2.0;
            let z = 37usize;
            let want = store.decode(level, None).unwrap();
            let d = want.dims();
            let zt = z >> level;
            let plane = Plane {
                origin: [c, c, (zt as f64) * s + c],
                u: [s, 0.0, 0.0],
                v: [0.0, s, 0.0],
                width: d.x,
                height: d.y,
            };
            for interp in [Interpolation::Linear, Interpolation::Nearest] {
                let got = store.oblique(&plane, level, interp).unwrap();
                assert_eq!(
                    got.data,
                    want.slice(Axis::Z, zt).unwrap().data,
                    "level {level} {interp:?}"
                );
            }
        }
    }

    /// The trilinear (or nearest-voxel) sample of `vol` at coordinates `q`
    /// of its own grid, written plainly, or `None` outside it.
    fn reference(vol: &Volume, q: [f64; 3], interp: Interpolation) -> Option<f64> {
        let d = vol.dims().to_array();
        if (0..3).any(|a| q[a] < -0.5 || q[a] > d[a] as f64 - 0.5) {
            return None;
        }
        let at = |p: [usize; 3]| {
            let b = vol.voxel_bytes(p[0], p[1], p[2]);
            f64::from(u16::from_le_bytes([b[0], b[1]]))
        };
        let c: [f64; 3] = std::array::from_fn(|a| q[a].clamp(0.0, (d[a] - 1) as f64));
        if interp == Interpolation::Nearest {
            return Some(at(std::array::from_fn(|a| {
                ((c[a] + 0.5).floor() as usize).min(d[a] - 1)
            })));
        }
        let lo: [usize; 3] = std::array::from_fn(|a| (c[a].floor() as usize).min(d[a].max(2) - 2));
        let f: [f64; 3] = std::array::from_fn(|a| c[a] - lo[a] as f64);
        let mut v = 0.0;
        for k in 0..8 {
            let w: f64 = (0..3)
                .map(|a| if k >> a & 1 == 1 { f[a] } else { 1.0 - f[a] })
                .product();
            if w != 0.0 {
                v += w * at(std::array::from_fn(|a| {
                    (lo[a] + (k >> a & 1)).min(d[a] - 1)
                }));
            }
        }
        Some(v.round())
    }

    /// Checks `plane` at `level` against [`reference`] on the decoded
    /// level, pixel by pixel; the numbers of samples inside and outside.
    fn check_plane(store: &Store, plane: &Plane, level: u32) -> (usize, usize) {
        let vol = store.decode(level, None).unwrap();
        let s = f64::from(1u32 << level);
        let (mut inside, mut outside) = (0, 0);
        for interp in [Interpolation::Linear, Interpolation::Nearest] {
            let got = store.oblique(plane, level, interp).unwrap();
            for j in 0..plane.height {
                for i in 0..plane.width {
                    let p = plane.point(i, j);
                    let q = p.map(|v| (v - (s - 1.0) / 2.0) / s);
                    match reference(&vol, q, interp) {
                        None => {
                            assert_eq!(u16_at(&got, i, j), 0, "pixel {i},{j} outside");
                            outside += 1;
                        }
                        Some(v) => {
                            assert_eq!(
                                f64::from(u16_at(&got, i, j)),
                                v,
                                "pixel {i},{j} {interp:?}"
                            );
                            inside += 1;
                        }
                    }
                }
            }
        }
        (inside, outside)
    }

    /// A tilted plane across several tile layers gives, pixel by pixel, the
    /// interpolation of the decoded volume, and 0 outside it.
    #[test]
    fn tilted_planes_interpolate_the_volume() {
        let dir = tempfile::tempdir().unwrap();
        let store = store_of(&ramp(Dims::new(70, 41, 66)), dir.path());
        let plane = Plane {
            origin: [-5.0, 3.25, 10.0],
            u: [0.8, 0.3, 0.45],
            v: [-0.2, 0.7, 0.6],
            width: 97,
            height: 71,
        };
        let (inside, outside) = check_plane(&store, &plane, 0);
        assert!(inside > 2000 && outside > 200, "{inside} {outside}");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]
        /// Any plane at any level: the interpolation of the decoded level.
        #[test]
        fn any_plane_interpolates_the_decoded_level(
            dims in (1usize..40, 1usize..40, 1usize..40),
            level in 0u32..3,
            origin in proptest::array::uniform3(-20.0f64..60.0),
            u in proptest::array::uniform3(-2.0f64..2.0),
            v in proptest::array::uniform3(-2.0f64..2.0),
            size in (1usize..24, 1usize..24),
        ) {
            let dir = tempfile::tempdir().unwrap();
            let store = store_of(&ramp(Dims::new(dims.0, dims.1, dims.2)), dir.path());
            let level = level.min(store.manifest().levels);
            let plane = Plane { origin, u, v, width: size.0, height: size.1 };
            check_plane(&store, &plane, level);
        }
    }

    /// A plane through one corner decodes the packets around it only, and
    /// each of them once although its samples span several tile layers.
    #[test]
    fn a_corner_plane_decodes_only_its_packets() {
        let dir = tempfile::tempdir().unwrap();
        let cache = std::sync::Arc::new(crate::DecodedCache::new(1 << 30));
        let store =
            store_of(&ramp(Dims::new(96, 96, 96)), dir.path()).with_decoded_cache(cache.clone());
        let plane = Plane {
            origin: [0.0, 0.0, 0.0],
            u: [0.7, 0.7, 0.0],
            v: [0.0, 0.3, 0.95],
            width: 20,
            height: 60,
        };
        store.oblique(&plane, 0, Interpolation::Linear).unwrap();
        let st = cache.stats();
        let all = store.manifest().packets.len() as u64;
        assert!(
            st.misses > 0 && st.misses < all / 4,
            "{} of {all} packets",
            st.misses
        );
        assert_eq!(st.misses as usize, st.entries, "each packet decoded once");
    }

    /// A stop asked for before a layer ends the work there.
    #[test]
    fn a_stopped_plane_is_cancelled() {
        let dir = tempfile::tempdir().unwrap();
        let store = store_of(&ramp(Dims::new(40, 40, 100)), dir.path());
        let plane = Plane {
            origin: [0.0, 20.0, 0.0],
            u: [1.0, 0.0, 0.0],
            v: [0.0, 0.0, 1.0],
            width: 40,
            height: 100,
        };
        let asked = std::cell::Cell::new(0);
        let stop_second = || {
            asked.set(asked.get() + 1);
            asked.get() >= 2
        };
        assert!(matches!(
            store.oblique_until(&plane, 0, Interpolation::Linear, &stop_second),
            Err(StoreError::Cancelled)
        ));
        assert_eq!(
            asked.get(),
            2,
            "asked before each layer, stopped at the second"
        );
        assert!(store
            .oblique_until(&plane, 0, Interpolation::Linear, &|| false)
            .is_ok());
    }

    #[test]
    fn bad_planes_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let store = store_of(&ramp(Dims::new(9, 9, 9)), dir.path());
        let ok = Plane {
            origin: [0.0; 3],
            u: [1.0, 0.0, 0.0],
            v: [0.0, 1.0, 0.0],
            width: 4,
            height: 4,
        };
        for bad in [
            Plane { width: 0, ..ok },
            Plane {
                width: 1 << 13,
                height: 1 << 12,
                ..ok
            },
            Plane {
                u: [f64::NAN, 0.0, 0.0],
                ..ok
            },
            Plane {
                origin: [f64::INFINITY, 0.0, 0.0],
                ..ok
            },
        ] {
            assert!(matches!(
                store.oblique(&bad, 0, Interpolation::Linear),
                Err(StoreError::Plane(_))
            ));
        }
        assert!(matches!(
            store.oblique(&ok, 3, Interpolation::Linear),
            Err(StoreError::Plan(_))
        ));
        assert!(store.oblique(&ok, 2, Interpolation::Nearest).is_ok());
    }
}
