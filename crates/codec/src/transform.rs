//! The 3-D integer Haar S-transform, one cycle at a time.
//!
//! One cycle maps a band of `n = (nx, ny, nz)` samples to eight subbands of
//! `h = ceil(n / 2)` positions each, stored one after the other in one
//! buffer (`8 * h` values). Subband `s` (bit 0: x-high, bit 1: y-high,
//! bit 2: z-high) sits at `s * |h|`, in x-fastest order, indexed by the
//! position `(i, j, k)` of its 2×2×2 cell. Subband 0 (`LLL`) is the low
//! band of the next level. Where a cell has a single sample along an axis
//! (the last cell of an odd extent) the subbands that are high along that
//! axis hold 0 there and are not coded.
//!
//! The 1-D rule on a pair `(a, b)`: `d = b - a`, `s = a + floor(d / 2)`
//! (`>> 1`), inverse `a = s - floor(d / 2)`, `b = a + d`. A cycle applies it
//! along x, then y, then z. The kernels work on one row of cells at a time:
//! the x step writes straight into the eight subband rows, and the y and z
//! steps then run in place on those rows while they are in L1 cache, so each
//! sample is read once from memory and each coefficient written once.
//! All arithmetic wraps, so hostile coefficients cannot panic the inverse.

/// `ceil(n / 2)` per axis: the extents of the subbands of one cycle.
pub fn half_dims(n: [usize; 3]) -> [usize; 3] {
    n.map(|v| v.div_ceil(2))
}

fn volume(n: [usize; 3]) -> usize {
    n[0] * n[1] * n[2]
}

#[inline(always)]
fn fwd_pair(lo: &mut [i32], hi: &mut [i32]) {
    for (a, b) in lo.iter_mut().zip(hi.iter_mut()) {
        let d = b.wrapping_sub(*a);
        *a = a.wrapping_add(d >> 1);
        *b = d;
    }
}

/// The integers the inverse kernels run on: `i32`, and `i16` where every
/// value of a cycle fits 16 bits (the reconstructor decides), for twice as
/// many lanes per vector. Arithmetic wraps.
pub(crate) trait Lane: Copy + Default + Send + Sync + 'static {
    /// `self - other`, wrapping.
    fn sub(self, other: Self) -> Self;
    /// `self + other`, wrapping.
    fn add(self, other: Self) -> Self;
    /// `floor(self / 2)`.
    fn half(self) -> Self;
    /// The low bits of `v` (wrapping where it does not fit).
    fn from_i32(v: i32) -> Self;
    /// `v` (wrapping where it does not fit).
    fn from_i16(v: i16) -> Self;
    /// `v`.
    fn from_i8(v: i8) -> Self;
    /// The value, widened.
    fn to_i32(self) -> i32;
}

/// The same impl for each lane type: `as` widens, or keeps the low bits.
macro_rules! lane {
    ($t:ty) => {
        impl Lane for $t {
            #[inline(always)]
            fn sub(self, other: Self) -> Self {
                self.wrapping_sub(other)
            }
            #[inline(always)]
            fn add(self, other: Self) -> Self {
                self.wrapping_add(other)
            }
            #[inline(always)]
            fn half(self) -> Self {
                self >> 1
            }
            #[inline(always)]
            #[allow(clippy::unnecessary_cast)]
            fn from_i32(v: i32) -> Self {
                v as $t
            }
            #[inline(always)]
            #[allow(clippy::unnecessary_cast)]
            fn from_i16(v: i16) -> Self {
                v as $t
            }
            #[inline(always)]
            fn from_i8(v: i8) -> Self {
                v.into()
            }
            #[inline(always)]
            #[allow(clippy::unnecessary_cast)]
            fn to_i32(self) -> i32 {
                self as i32
            }
        }
    };
}

lane!(i32);
lane!(i16);

#[inline(always)]
fn inv_pair<T: Lane>(lo: &mut [T], hi: &mut [T]) {
    for (s, d) in lo.iter_mut().zip(hi.iter_mut()) {
        let a = s.sub(d.half());
        *s = a;
        *d = a.add(*d);
    }
}

/// The x step of one row: low half to `l`, high half to `h`.
#[inline(always)]
fn fwd_x<T: Copy + Into<i32>>(row: &[T], l: &mut [i32], h: &mut [i32]) {
    let fx = row.len() / 2;
    for ((p, lo), hi) in row
        .chunks_exact(2)
        .zip(l[..fx].iter_mut())
        .zip(h[..fx].iter_mut())
    {
        let (a, b): (i32, i32) = (p[0].into(), p[1].into());
        let d = b.wrapping_sub(a);
        *lo = a.wrapping_add(d >> 1);
        *hi = d;
    }
    if row.len() % 2 == 1 {
        l[fx] = row[2 * fx].into();
        h[fx] = 0;
    }
}

/// The inverse z and y steps of one row of cells, in place on its eight
/// subband rows (index = subband); `y1`, `z1`: the cells have a second
/// sample along y, z (false on the last cell of an odd extent).
#[inline(always)]
pub(crate) fn inverse_zy<T: Lane>(o: [&mut [T]; 8], y1: bool, z1: bool) {
    let [o0, o1, o2, o3, o4, o5, o6, o7] = o;
    if z1 {
        inv_pair(o0, o4);
        inv_pair(o1, o5);
        inv_pair(o2, o6);
        inv_pair(o3, o7);
    }
    if y1 {
        inv_pair(o0, o2);
        inv_pair(o1, o3);
        if z1 {
            inv_pair(o4, o6);
            inv_pair(o5, o7);
        }
    }
}

/// Takes the x-band pairs that [`inverse_x_rows`] hands out. A trait
/// rather than a closure, so that its calls are inlined into the
/// reconstruction's AVX2 clone (a closure is compiled on its own, without).
pub(crate) trait XRows<T> {
    /// The low and high x bands of output row `(y, z)`.
    fn put(&mut self, y: usize, z: usize, low: &[T], high: &[T]);
}

/// Hands `rows` the x-band pairs of the (up to) four output rows of cell
/// row `(ky, kz)` after [`inverse_zy`]: subbands 0 and 1 give row
/// `(2ky, 2kz)`, 2 and 3 `(2ky+1, 2kz)`, 4 and 5 `(2ky, 2kz+1)`, 6 and 7
/// `(2ky+1, 2kz+1)`; rows that do not exist are skipped.
#[inline(always)]
pub(crate) fn inverse_x_rows<T>(
    o: [&mut [T]; 8],
    ky: usize,
    kz: usize,
    y1: bool,
    z1: bool,
    rows: &mut impl XRows<T>,
) {
    let [o0, o1, o2, o3, o4, o5, o6, o7] = o;
    rows.put(2 * ky, 2 * kz, o0, o1);
    if y1 {
        rows.put(2 * ky + 1, 2 * kz, o2, o3);
    }
    if z1 {
        rows.put(2 * ky, 2 * kz + 1, o4, o5);
        if y1 {
            rows.put(2 * ky + 1, 2 * kz + 1, o6, o7);
        }
    }
}

/// The rows of [`inverse_cycle`]: each inverted along x into its place in
/// a band of `nx × ny` samples per plane.
struct CycleRows<'a> {
    out: &'a mut [i32],
    nx: usize,
    ny: usize,
}

impl XRows<i32> for CycleRows<'_> {
    #[inline(always)]
    fn put(&mut self, y: usize, z: usize, low: &[i32], high: &[i32]) {
        let start = (z * self.ny + y) * self.nx;
        inv_x(low, high, &mut self.out[start..start + self.nx]);
    }
}

/// The inverse x step of one row.
#[inline(always)]
pub(crate) fn inv_x<T: Lane>(l: &[T], h: &[T], row: &mut [T]) {
    let fx = row.len() / 2;
    for ((p, lo), hi) in row
        .chunks_exact_mut(2)
        .zip(l[..fx].iter())
        .zip(h[..fx].iter())
    {
        let a = lo.sub(hi.half());
        p[0] = a;
        p[1] = a.add(*hi);
    }
    if row.len() % 2 == 1 {
        row[2 * fx] = l[fx];
    }
}

fn split8(buf: &mut [i32], h: usize) -> [&mut [i32]; 8] {
    let mut it = buf.chunks_exact_mut(h.max(1));
    std::array::from_fn(|_| it.next().unwrap_or(&mut []))
}

/// One forward cycle: `src` holds `n` samples (x fastest), `out` receives
/// the eight subbands (`8 * |ceil(n / 2)|` values, see the module docs).
///
/// # Panics
/// When the buffer lengths do not match `n`.
pub fn forward_cycle(src: &[i32], n: [usize; 3], out: &mut [i32]) {
    forward_cycle_from(src, n, out);
}

/// [`forward_cycle`] straight from narrower samples (`u8`, `i16`, `u16`),
/// so the first cycle reads the voxels without an `i32` copy. Through
/// [`forward_cycle_strided`], compiled once more for AVX2 and chosen at run
/// time where the CPU has it (the x step's deinterleaving and widening take
/// twice as wide vectors).
///
/// # Panics
/// When the buffer lengths do not match `n`.
pub fn forward_cycle_from<T: Copy + Into<i32>>(src: &[T], n: [usize; 3], out: &mut [i32]) {
    assert_eq!(src.len(), volume(n), "forward_cycle: source length");
    forward_cycle_strided(src, n, [n[0], n[0] * n[1]], out);
}

/// [`forward_cycle_from`] of a box inside a larger array, read in place:
/// sample `(x, y, z)` of the box is `src[z·pitch[1] + y·pitch[0] + x]`.
/// Compiled once more for AVX2 as [`forward_cycle_from`] is.
///
/// # Panics
/// When `src` is too short for the box or `out` does not match `n`.
#[multiversion::multiversion(targets("x86_64+avx2"))]
pub fn forward_cycle_strided<T: Copy + Into<i32>>(
    src: &[T],
    n: [usize; 3],
    pitch: [usize; 2],
    out: &mut [i32],
) {
    let h = half_dims(n);
    let hn = volume(h);
    assert_eq!(out.len(), 8 * hn, "forward_cycle: output length");
    if hn == 0 {
        return;
    }
    let [nx, ny, nz] = n;
    assert!(
        (nz - 1) * pitch[1] + (ny - 1) * pitch[0] + nx <= src.len(),
        "forward_cycle: source too short for its box"
    );
    let hx = h[0];
    let mut subbands = split8(out, hn);
    let row = |y: usize, z: usize| &src[z * pitch[1] + y * pitch[0]..][..nx];
    for kz in 0..h[2] {
        let z1 = 2 * kz + 1 < nz;
        for ky in 0..h[1] {
            let y1 = 2 * ky + 1 < ny;
            let o = (kz * h[1] + ky) * hx;
            let [o0, o1, o2, o3, o4, o5, o6, o7] = subbands.each_mut().map(|b| &mut b[o..o + hx]);
            // Slots before the y and z steps: bit 0 x band, bit 1 y position,
            // bit 2 z position; each step turns a position bit into a band bit.
            fwd_x(row(2 * ky, 2 * kz), o0, o1);
            if y1 {
                fwd_x(row(2 * ky + 1, 2 * kz), o2, o3);
                fwd_pair(o0, o2);
                fwd_pair(o1, o3);
            } else {
                o2.fill(0);
                o3.fill(0);
            }
            if z1 {
                fwd_x(row(2 * ky, 2 * kz + 1), o4, o5);
                if y1 {
                    fwd_x(row(2 * ky + 1, 2 * kz + 1), o6, o7);
                    fwd_pair(o4, o6);
                    fwd_pair(o5, o7);
                } else {
                    o6.fill(0);
                    o7.fill(0);
                }
                fwd_pair(o0, o4);
                fwd_pair(o1, o5);
                fwd_pair(o2, o6);
                fwd_pair(o3, o7);
            } else {
                o4.fill(0);
                o5.fill(0);
                o6.fill(0);
                o7.fill(0);
            }
        }
    }
}

/// One inverse cycle: `bands` holds the eight subbands of a band of `n`
/// samples (as produced by [`forward_cycle`]); `out` receives the `n`
/// samples. `bands` is used as scratch space and left undefined.
///
/// Values of high subbands at positions where they do not exist are
/// ignored.
///
/// # Panics
/// When the buffer lengths do not match `n`.
pub fn inverse_cycle(bands: &mut [i32], n: [usize; 3], out: &mut [i32]) {
    let h = half_dims(n);
    let hn = volume(h);
    assert_eq!(out.len(), volume(n), "inverse_cycle: output length");
    assert_eq!(bands.len(), 8 * hn, "inverse_cycle: band length");
    if hn == 0 {
        return;
    }
    let [nx, ny, nz] = n;
    let hx = h[0];
    let mut subbands = split8(bands, hn);
    let mut rows = CycleRows { out, nx, ny };
    for kz in 0..h[2] {
        let z1 = 2 * kz + 1 < nz;
        for ky in 0..h[1] {
            let y1 = 2 * ky + 1 < ny;
            let o = (kz * h[1] + ky) * hx;
            let [o0, o1, o2, o3, o4, o5, o6, o7] = subbands.each_mut().map(|b| &mut b[o..o + hx]);
            inverse_zy([&mut *o0, o1, o2, o3, o4, o5, o6, o7], y1, z1);
            inverse_x_rows([o0, o1, o2, o3, o4, o5, o6, o7], ky, kz, y1, z1, &mut rows);
        }
    }
}

/// The whole pyramid of one component held in memory: used by tests,
/// benchmarks and callers that have the volume at hand. The block encoder
/// and the [`crate::Reconstructor`] use the cycles directly.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Pyramid {
    /// Level-0 extents.
    pub dims: [usize; 3],
    /// `cycles[k - 1]` holds the eight subbands of cycle `k` (level `k-1`
    /// to level `k`); subband 0 of the last one is the coarse band.
    pub cycles: Vec<Vec<i32>>,
}

impl Pyramid {
    /// Transforms one component of `n` samples through `levels` cycles.
    ///
    /// # Panics
    /// When `band.len()` is not the product of `n`.
    pub fn forward(band: &[i32], n: [usize; 3], levels: u32) -> Pyramid {
        let mut cycles: Vec<Vec<i32>> = Vec::with_capacity(levels as usize);
        let mut dims = n;
        for k in 0..levels {
            let h = half_dims(dims);
            let mut out = vec![0i32; 8 * volume(h)];
            match k {
                0 => forward_cycle(band, dims, &mut out),
                _ => {
                    let prev = &cycles[k as usize - 1];
                    forward_cycle(&prev[..volume(dims)], dims, &mut out);
                }
            }
            cycles.push(out);
            dims = h;
        }
        Pyramid { dims: n, cycles }
    }

    /// Extents of the level-`k` band.
    pub fn band_dims(&self, level: u32) -> [usize; 3] {
        self.dims.map(|n| crate::geometry::div_ceil_pow2(n, level))
    }

    /// The level-`k` low band (`k >= 1`), a view into the pyramid.
    pub fn low_band(&self, level: u32) -> &[i32] {
        let k = level as usize;
        &self.cycles[k - 1][..volume(self.band_dims(level))]
    }

    /// Reconstructs the level-`target` band (level 0: the original
    /// samples) by inverse cycles from the coarsest level.
    pub fn inverse(&self, target: u32) -> Vec<i32> {
        let levels = self.cycles.len() as u32;
        let mut low = self.low_band(levels).to_vec();
        for k in ((target + 1)..=levels).rev() {
            let n = self.band_dims(k - 1);
            let mut bands = self.cycles[k as usize - 1].clone();
            bands[..low.len()].copy_from_slice(&low);
            let mut out = vec![0i32; volume(n)];
            inverse_cycle(&mut bands, n, &mut out);
            low = out;
        }
        low
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worked_example_of_the_docs() {
        // A 2x2x2 cube, x fastest: v(x, y, z).
        let v = [10, 14, 3, 8, 7, 7, 0, 255];
        let mut out = vec![0; 8];
        forward_cycle(&v, [2, 2, 2], &mut out);
        // x step: rows (y,z)=(0,0): (10,14) -> L 12 H 4; (1,0): (3,8) -> 5, 5;
        // (0,1): (7,7) -> 7, 0; (1,1): (0,255) -> 127, 255.
        // y step: z0: L (12,5) -> 8,-7; H (4,5) -> 4,1; z1: L (7,127) -> 67,120; H (0,255) -> 127,255.
        // z step: LLL (8,67) -> 37,59; HLL (4,127) -> 65,123; LHL (-7,120) -> 56,127; HHL (1,255) -> 128,254.
        assert_eq!(out, vec![37, 65, 56, 128, 59, 123, 127, 254]);
        let mut back = vec![0; 8];
        inverse_cycle(&mut out, [2, 2, 2], &mut back);
        assert_eq!(back, v);
    }

    #[test]
    fn odd_lines_pass_the_last_sample() {
        let v = [5, 9, 100];
        let mut out = vec![0; 16];
        forward_cycle(&v, [3, 1, 1], &mut out);
        // Low band (7, 100), x-high (4, 0), other subbands 0.
        assert_eq!(&out[..4], &[7, 100, 4, 0]);
        assert!(out[4..].iter().all(|&c| c == 0));
        let mut back = vec![0; 3];
        inverse_cycle(&mut out, [3, 1, 1], &mut back);
        assert_eq!(back, v);
    }

    #[test]
    fn pyramid_round_trips() {
        let n = [7, 5, 9];
        let band: Vec<i32> = (0..315).map(|i| (i * 37 % 101) - 50).collect();
        let p = Pyramid::forward(&band, n, 3);
        assert_eq!(p.inverse(0), band);
    }
}
