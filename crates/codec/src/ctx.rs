//! Entropy coding v2 (codec id 2, `ctx-rans`): context modelling and
//! adaptive rANS ([`crate::rans`]).
//!
//! **Detail packets** are coded cell by cell: a cell is one level-`k`
//! position of the brick, i.e. one 2×2×2 group of level-`k-1` samples
//! with its low value `L` (from the level-`k` low band, which the decoder
//! reconstructs from coarser packets before it decodes this one) and its
//! up to seven detail coefficients. Cells go in raster order (x fastest),
//! component by component. Per cell:
//!
//! 1. a **zero flag** (binary; context: how many of the left, upper and
//!    previous-slice cells were non-zero, and the low-band class) says
//!    whether every coefficient of the cell is 0;
//! 2. otherwise each coefficient, in the order of subbands 4, 2, 6, 1, 3,
//!    5, 7, is **predicted** by a fixed linear combination ([`PRED_W`], one
//!    set for smooth and one for edge cells) of 41 features: the 26
//!    low-band neighbours of the cell, the 12 level-`k-1` samples of the
//!    three faces the cell shares with cells decoded before it, and three
//!    edge-preserving "tendencies" of the low band, all relative to `L`;
//! 3. the residual's magnitude is coded as a token of an adaptive
//!    16-symbol model chosen by the subband, the low-band class and a
//!    **magnitude context** (a fixed linear estimate [`MAG_W`] of the
//!    expected magnitude from the residuals of the neighbouring cells and of
//!    the cell's earlier coefficients and the prediction), with raw low
//!    bits; its sign with a binary model (context: subband, sign of the
//!    prediction, the signs the cell's axis coefficients imply or the cell's
//!    polarity, the signs of the neighbours' residuals).
//!
//! Everything the contexts use lies inside the packet's brick: neighbours
//! outside it count as equal to `L` (low band, faces) or as zero
//! (residuals), so a packet needs only its own bytes and the low band of its
//! own brick. **Coarse packets** use a clamped 3-D planar predictor on the
//! band itself with an activity context. `docs/codec.md` section 5 is the
//! normative description.

use crate::rans::{Bit, Cdf, Decoder, Encoder};

#[path = "ctx_tables.rs"]
mod tables;

/// Prediction features.
pub const NF: usize = 41;
/// Magnitude buckets.
pub const NB: usize = 48;
/// Low-band classes.
pub const NL: usize = 6;
/// Sign contexts.
pub const NSIGN: usize = 63 * 3;
/// Subband groups of the token contexts: the pure-axis subbands 1, 2, 4
/// and the mixed ones.
pub const NG: usize = 7;
/// Coding order of the subbands inside a cell.
pub const ORDER: [usize; 7] = [4, 2, 6, 1, 3, 5, 7];
/// Intra-cell prediction terms: subband `ORDER[p]` may be predicted from
/// the coefficients of `ORDER[0..p]`, coded before it in the cell (packet
/// parameter 2).
pub const NX: usize = 6;
/// Wide face features of parameter-2 packets: decoded samples of the
/// upper-left, upper-right, left and upper cells beyond the faces
/// ([`wide_features`]).
pub const NW: usize = 14;
/// The extended prediction weights of a subband in parameter-2 packets:
/// the [`NW`] wide face features, then the [`NX`] intra-cell terms.
pub const NE: usize = NW + NX;
/// The position of each subband in [`ORDER`] (index = subband; 0 for the
/// low band, which is not in it).
pub const ORDER_POS: [usize; 8] = {
    let mut pos = [0; 8];
    let mut p = 0;
    while p < ORDER.len() {
        pos[ORDER[p]] = p;
        p += 1;
    }
    pos
};
/// Adaptation rate of every model.
pub const RATE: u8 = 6;

/// Prediction weights (units of 1/256) per subband 1..=7 for the features
/// in the order of [`features`]: 26 low-band neighbours (dz, dy, dx in
/// -1..=1, z slowest, the centre left out), 12 face samples (for `a`, `b`
/// in 0..2: x-face `(2i-1, 2j+a, 2k+b)`, y-face `(2i+a, 2j-1, 2k+b)`,
/// z-face `(2i+a, 2j+b, 2k-1)`), tendencies along x, y, z.
pub const PRED_W: [[[i16; NF]; 7]; PRED_CLASSES] = tables::PRED_W;

/// The built-in extended prediction weights of parameter-2 detail packets
/// (units of 1/256; see [`CtxModel`]), fitted on top of [`PRED_W`], which
/// keeps the meaning it has for parameter-1 packets.
pub const EXT_W: [[[i16; NE]; 7]; PRED_CLASSES] = tables::EXT_W;

/// Predictor classes: weight set 0 for cells whose low-band range is at
/// most [`PRED_EDGE`], set 1 above (edges).
pub const PRED_CLASSES: usize = 2;
/// See [`PRED_CLASSES`].
pub const PRED_EDGE: u32 = 12;

/// `256 / k` for the mean of the `k` residuals coded before in a cell.
const RECIP: [u32; 8] = [0, 256, 128, 85, 64, 51, 43, 37];

/// Magnitude-estimate features.
pub const NM: usize = 8;
/// Magnitude-estimate weights (units of 1/64, giving four times the
/// expected magnitude) for: the residual magnitude of the same subband in
/// the left, upper and previous-slice cells; the mean residual magnitude of
/// those three cells; the mean residual magnitude of the cell's
/// coefficients coded so far; the magnitude of the prediction; the
/// low-band range; the face activity.
pub const MAG_W: [[u32; NM]; 7] = tables::MAG_W;

/// The bucket of a magnitude estimate `a` (four times the expected
/// magnitude): `a` itself below 8, then four buckets per power of two (the
/// two bits below the leading one), at most `NB - 1`.
#[inline(always)]
pub fn bucket(a: u32) -> usize {
    if a < 8 {
        return a as usize;
    }
    let l = 32 - a.leading_zeros();
    ((8 + 4 * (l - 4) + ((a >> (l - 3)) & 3)) as usize).min(NB - 1)
}

/// Raw low bits below the token for bucket `b`: `max(0, (b - 8) / 4 - 2)`
/// from bucket 8 on.
#[inline(always)]
pub fn kshift(b: usize) -> u32 {
    (b.saturating_sub(8) / 4).saturating_sub(2) as u32
}

/// The token of a magnitude (after the shift): 0..=3 themselves; 4..=13
/// exponent 2..=6 and the bit below the leading one; 14 for 128..=255; 15
/// an escape (5 raw bits of exponent, then the bits below the leading one).
#[inline(always)]
pub fn token(hi: u32) -> usize {
    if hi < 4 {
        hi as usize
    } else if hi < 128 {
        let e = 31 - hi.leading_zeros();
        (4 + 2 * (e - 2) + ((hi >> (e - 1)) & 1)) as usize
    } else if hi < 256 {
        14
    } else {
        15
    }
}

/// The edge-preserving tendency of the low band across three neighbours
/// `b`, `a`, `n` (previous, current, next), as in JPEG XL's squeeze: zero
/// unless monotone, then about a quarter of the slope, bounded so that the
/// implied samples stay between the neighbours.
#[inline(always)]
pub fn tendency(b: i32, a: i32, n: i32) -> i32 {
    let (b, a, n) = (i64::from(b), i64::from(a), i64::from(n));
    let mut diff = 0i64;
    if b >= a && a >= n {
        diff = (4 * b - 3 * n - a + 6) / 12;
        if diff - (diff & 1) > 2 * (b - a) {
            diff = 2 * (b - a) + 1;
        }
        if diff + (diff & 1) > 2 * (a - n) {
            diff = 2 * (a - n);
        }
    } else if b <= a && a <= n {
        diff = (4 * b - 3 * n - a - 6) / 12;
        if diff + (diff & 1) < 2 * (b - a) {
            diff = 2 * (b - a) - 1;
        }
        if diff - (diff & 1) < 2 * (a - n) {
            diff = 2 * (a - n);
        }
    }
    diff as i32
}

/// Every adaptive model of one packet.
#[derive(Clone)]
pub struct Models {
    tok: Vec<Cdf>,
    zero: Vec<Bit>,
    sign: Vec<Bit>,
    ctok: Vec<Cdf>,
    csign: Bit,
}

impl Models {
    /// The initial state of every packet's models: a copy of one built
    /// once per process (building the 2 000 token models takes about 30
    /// 000 divisions, which cost a few per cent of a packet's decode).
    pub fn new() -> Models {
        static INITIAL: std::sync::OnceLock<Models> = std::sync::OnceLock::new();
        INITIAL.get_or_init(Models::build).clone()
    }

    /// The initial models, from the tables.
    fn build() -> Models {
        let widen = |r: Option<&[u16; 16]>| r.map_or([1; 16], |r| r.map(u32::from));
        let tok = (0..NB * NL * NG)
            .map(|i| Cdf::new(&widen(tables::TOKEN_INIT.get(i)), RATE))
            .collect();
        let zero = tables::ZERO_INIT
            .iter()
            .map(|r| Bit::new(r[0].into(), r[1].into(), RATE))
            .collect();
        let sign = (0..NSIGN)
            .map(|i| {
                let r = tables::SIGN_INIT.get(i).copied().unwrap_or([1, 1]);
                Bit::new(r[0].into(), r[1].into(), RATE)
            })
            .collect();
        let ctok = (0..NB)
            .map(|i| Cdf::new(&widen(tables::COARSE_INIT.get(i)), RATE))
            .collect();
        Models {
            tok,
            zero,
            sign,
            ctok,
            csign: Bit::even(RATE),
        }
    }
}

impl Default for Models {
    fn default() -> Self {
        Models::new()
    }
}

/// One side of the coder: the encoder returns the values it is given, the
/// decoder ignores them and returns what it reads.
pub(crate) trait Io {
    /// Whether the walk codes values it is given (the encoder and the
    /// statistics passes) rather than reading them (the decoder, which
    /// skips gathering the coefficients it is about to overwrite).
    const GIVEN: bool = true;
    /// Whether [`Io::note_cell`] wants the wide face features also where
    /// the prediction does not use them (the training statistics).
    const WIDE: bool = false;
    fn sym(&mut self, m: &mut Cdf, s: usize) -> usize;
    fn bit(&mut self, m: &mut Bit, b: bool) -> bool;
    fn bits(&mut self, v: u32, n: u32) -> u32;
    /// Statistics hook of [`train`] (a no-op when coding).
    #[inline(always)]
    fn note(&mut self, _table: Table, _ctx: usize, _sym: usize) {}
    /// Statistics hook of [`train`]: the magnitude features of a residual.
    #[inline(always)]
    fn note_mag(&mut self, _s: usize, _feats: &[u32; NM], _mag: u32) {}
    /// Statistics hook of [`train`]: the prediction features and the
    /// coefficients of a non-zero cell.
    #[inline(always)]
    fn note_cell(
        &mut self,
        _f: &[f32; NF],
        _wide: &[f32; NW],
        _c: &[i32; 8],
        _exists: &[bool; 8],
        _rng: u32,
    ) {
    }
}

/// Which model family a statistic is about.
#[doc(hidden)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Table {
    /// Detail tokens, context `bucket * NL + lctx`.
    Token,
    /// Zero flags, context `nz * NL + lctx`.
    Zero,
    /// Detail signs.
    Sign,
    /// Coarse tokens.
    Coarse,
}

impl Io for Encoder {
    #[inline(always)]
    fn sym(&mut self, m: &mut Cdf, s: usize) -> usize {
        self.put(m, s);
        s
    }
    #[inline(always)]
    fn bit(&mut self, m: &mut Bit, b: bool) -> bool {
        self.put_bit(m, usize::from(b));
        b
    }
    #[inline(always)]
    fn bits(&mut self, v: u32, n: u32) -> u32 {
        Encoder::bits(self, v, n);
        v
    }
}

impl Io for Decoder<'_> {
    const GIVEN: bool = false;
    #[inline(always)]
    fn sym(&mut self, m: &mut Cdf, _s: usize) -> usize {
        self.get(m)
    }
    #[inline(always)]
    fn bit(&mut self, m: &mut Bit, _b: bool) -> bool {
        self.get_bit(m) == 1
    }
    #[inline(always)]
    fn bits(&mut self, _v: u32, n: u32) -> u32 {
        Decoder::bits(self, n)
    }
}

#[inline(always)]
fn mask(n: u32) -> u32 {
    if n >= 32 {
        u32::MAX
    } else {
        (1u32 << n) - 1
    }
}

/// Codes a magnitude with token model `m` and `k` raw low bits.
#[inline(always)]
fn magnitude<I: Io>(io: &mut I, m: &mut Cdf, k: u32, mag: u32) -> u32 {
    let hi_enc = mag >> k;
    let t = io.sym(m, token(hi_enc));
    let hi = match t {
        0..=3 => t as u32,
        4..=13 => {
            let e = (t as u32 - 4) / 2 + 2;
            let mb = (t as u32 - 4) & 1;
            let raw = io.bits(hi_enc & mask(e - 1), e - 1);
            (1 << e) | (mb << (e - 1)) | raw
        }
        14 => 128 | io.bits(hi_enc & 127, 7),
        _ => {
            let e_enc = 31 - hi_enc.max(1).leading_zeros();
            let e = io.bits(e_enc, 5);
            (1u32 << e) | io.bits(hi_enc & mask(e), e)
        }
    };
    let lo = if k > 0 { io.bits(mag & mask(k), k) } else { 0 };
    hi.wrapping_shl(k) | lo
}

/// Codes a signed value: magnitude, then (if non-zero) the sign.
#[inline(always)]
fn signed<I: Io>(io: &mut I, tok: &mut Cdf, sign: &mut Bit, k: u32, v: i32) -> i32 {
    let mag = magnitude(io, tok, k, v.unsigned_abs());
    signed_tail(io, sign, mag, v)
}

#[inline(always)]
fn signed_tail<I: Io>(io: &mut I, sign: &mut Bit, mag: u32, v: i32) -> i32 {
    if mag == 0 {
        return 0;
    }
    let neg = io.bit(sign, v < 0);
    if neg {
        (mag as i32).wrapping_neg()
    } else {
        mag as i32
    }
}

/// Layout of one detail packet: extents of the brick and of each subband,
/// and where each subband starts in a component's coefficients.
#[derive(Clone, Copy, Debug)]
pub struct DetailLayout {
    /// Brick extent (level-`k` positions).
    pub e: [usize; 3],
    /// Odd mask.
    pub odd: u8,
    /// Subband extents, index 1..=7.
    pub es: [[usize; 3]; 8],
    /// Subband starts inside a component, index 1..=7.
    pub base: [usize; 8],
    /// Coefficients per component.
    pub per_comp: usize,
}

impl DetailLayout {
    /// The layout of a brick of extent `e` and odd mask `odd`.
    pub fn new(e: [usize; 3], odd: u8) -> DetailLayout {
        let mut es = [[0; 3]; 8];
        let mut base = [0; 8];
        let mut acc = 0;
        for s in 1..8 {
            es[s] = crate::geometry::subband_extent(e, odd, s);
            base[s] = acc;
            acc += es[s][0] * es[s][1] * es[s][2];
        }
        DetailLayout {
            e,
            odd,
            es,
            base,
            per_comp: acc,
        }
    }
}

/// `(sum * 37) >> 8`, about a seventh, saturated to `u16`.
#[inline(always)]
fn mean7(sum: u32) -> u16 {
    ((u64::from(sum) * 37) >> 8).min(65535) as u16
}

/// Residual state of one cell, for its neighbours' contexts.
#[derive(Clone, Copy, Default)]
struct CellState {
    /// Magnitude of each subband's residual (index 1..=7), saturated.
    r: [u16; 8],
    /// Mean residual magnitude of the cell.
    mean: u16,
    /// The cell has a non-zero coefficient.
    nz: bool,
    /// Sign of each subband's residual (−1, 0, 1).
    sg: [i8; 8],
}

/// Inverse S-transform of one cell: `c[s]` the low value (s = 0) and the
/// details, `n[a]` 1 or 2 samples per axis; returns samples at
/// `dx + 2dy + 4dz`.
#[inline(always)]
fn inverse_cell(c: &[i32; 8], n: [usize; 3]) -> [i32; 8] {
    let mut t = *c;
    // z step: pairs (s, s + 4)
    if n[2] == 2 {
        for i in 0..4 {
            let (s, d) = (t[i], t[i + 4]);
            let a = s.wrapping_sub(d >> 1);
            t[i] = a;
            t[i + 4] = a.wrapping_add(d);
        }
    }
    if n[1] == 2 {
        for i in [0, 1, 4, 5] {
            let (s, d) = (t[i], t[i + 2]);
            let a = s.wrapping_sub(d >> 1);
            t[i] = a;
            t[i + 2] = a.wrapping_add(d);
        }
    }
    if n[0] == 2 {
        for i in [0, 2, 4, 6] {
            let (s, d) = (t[i], t[i + 1]);
            let a = s.wrapping_sub(d >> 1);
            t[i] = a;
            t[i + 1] = a.wrapping_add(d);
        }
    }
    t
}

/// The weights a store's codec-2 packets use (docs/codec.md section 5.3,
/// steps 4 and 5): the built-in [`PRED_W`] and [`MAG_W`], or weights the
/// encoder fitted to the volume and wrote into the manifest
/// (`codec_model`).
#[derive(Clone, PartialEq)]
pub struct CtxModel {
    /// Prediction weights, units of 1/256.
    pred: [[[i16; NF]; 7]; PRED_CLASSES],
    /// The same as `f32` (exact), lane `s - 1` for subband `s`, lane 7
    /// unused: the form the predictor multiplies with.
    lanes: [[[f32; 8]; NF]; PRED_CLASSES],
    /// Magnitude-estimate weights, each at most [`MAG_MAX`].
    mag: [[u32; NM]; 7],
    /// Extended prediction weights of parameter-2 packets, units of 1/256:
    /// `ext[class][s - 1][i]` multiplies wide face feature `i` for `i <
    /// NW`, and for `i = NW + j` the coefficient of subband `ORDER[j]`,
    /// only for `j` below the position of `s` in [`ORDER`] (the others are
    /// 0). All zero: the packets are parameter 1, without these terms.
    ext: [[[i16; NE]; 7]; PRED_CLASSES],
    /// The wide face weights as `f32` (exact), lane `s - 1`.
    wide_lanes: [[[f32; 8]; NW]; PRED_CLASSES],
    /// The intra-cell weights as `f32` (exact).
    intra_f: [[[f32; NX]; 7]; PRED_CLASSES],
}

/// How many prediction weights a [`CtxModel`] holds.
pub const MODEL_WEIGHTS: usize = PRED_CLASSES * 7 * NF;
/// How many extended prediction weights a [`CtxModel`] holds.
pub const MODEL_EXT_WEIGHTS: usize = PRED_CLASSES * 7 * NE;
/// How many magnitude-estimate weights a [`CtxModel`] holds.
pub const MODEL_MAG_WEIGHTS: usize = 7 * NM;
/// The largest magnitude-estimate weight: with features of at most 65535
/// the estimate of eight terms stays below 2^32.
pub const MAG_MAX: u32 = 4095;

impl CtxModel {
    /// A model from prediction weights (units of 1/256) and
    /// magnitude-estimate weights; `None` when a magnitude weight exceeds
    /// [`MAG_MAX`].
    pub fn new(pred: [[[i16; NF]; 7]; PRED_CLASSES], mag: [[u32; NM]; 7]) -> Option<CtxModel> {
        if mag.iter().flatten().any(|&w| w > MAG_MAX) {
            return None;
        }
        let mut lanes = [[[0f32; 8]; NF]; PRED_CLASSES];
        for (c, class) in pred.iter().enumerate() {
            for (s, sub) in class.iter().enumerate() {
                for (i, &w) in sub.iter().enumerate() {
                    lanes[c][i][s] = f32::from(w) / 256.0;
                }
            }
        }
        Some(CtxModel {
            pred,
            lanes,
            mag,
            ext: [[[0; NE]; 7]; PRED_CLASSES],
            wide_lanes: [[[0.0; 8]; NW]; PRED_CLASSES],
            intra_f: [[[0.0; NX]; 7]; PRED_CLASSES],
        })
    }

    /// The model with extended prediction weights `ext` (units of 1/256,
    /// see [`CtxModel`]); `None` when an intra-cell weight is non-zero for
    /// a subband coded at or after the one it would predict.
    pub fn with_ext(mut self, ext: [[[i16; NE]; 7]; PRED_CLASSES]) -> Option<CtxModel> {
        for class in &ext {
            for (s1, w) in class.iter().enumerate() {
                if w[NW + ORDER_POS[s1 + 1]..].iter().any(|&v| v != 0) {
                    return None;
                }
            }
        }
        self.ext = ext;
        for (c, class) in ext.iter().enumerate() {
            for (s1, w) in class.iter().enumerate() {
                for (lane, &v) in self.wide_lanes[c].iter_mut().zip(&w[..NW]) {
                    lane[s1] = f32::from(v) / 256.0;
                }
                for (dst, &v) in self.intra_f[c][s1].iter_mut().zip(&w[NW..]) {
                    *dst = f32::from(v) / 256.0;
                }
            }
        }
        Some(self)
    }

    /// Whether the model has extended prediction terms (its detail packets
    /// are then parameter 2).
    pub fn has_ext(&self) -> bool {
        self.ext.iter().flatten().flatten().any(|&w| w != 0)
    }

    /// The extended prediction weights.
    pub fn ext(&self) -> &[[[i16; NE]; 7]; PRED_CLASSES] {
        &self.ext
    }

    /// The extended prediction weights flattened class by class, subband
    /// by subband (see [`CtxModel::from_flat`]).
    pub fn ext_flat(&self) -> Vec<i16> {
        self.ext.iter().flatten().flatten().copied().collect()
    }

    /// A model from its weights flattened (the manifest's `codec_model`):
    /// `pred` class by class, subband by subband, feature by feature;
    /// `mag` subband by subband. `None` unless there are exactly
    /// [`MODEL_WEIGHTS`] and [`MODEL_MAG_WEIGHTS`] and the magnitude
    /// weights are at most [`MAG_MAX`]; `ext`, when given, the
    /// [`MODEL_EXT_WEIGHTS`] extended prediction weights (see
    /// [`CtxModel::with_ext`]).
    pub fn from_flat(pred: &[i16], mag: &[u32], ext: Option<&[i16]>) -> Option<CtxModel> {
        if pred.len() != MODEL_WEIGHTS || mag.len() != MODEL_MAG_WEIGHTS {
            return None;
        }
        let mut p = [[[0i16; NF]; 7]; PRED_CLASSES];
        for (dst, src) in p.iter_mut().flatten().zip(pred.chunks_exact(NF)) {
            dst.copy_from_slice(src);
        }
        let mut m = [[0u32; NM]; 7];
        for (dst, src) in m.iter_mut().zip(mag.chunks_exact(NM)) {
            dst.copy_from_slice(src);
        }
        let model = CtxModel::new(p, m)?;
        let Some(ext) = ext else {
            return Some(model);
        };
        if ext.len() != MODEL_EXT_WEIGHTS {
            return None;
        }
        let mut x = [[[0i16; NE]; 7]; PRED_CLASSES];
        for (dst, src) in x.iter_mut().flatten().zip(ext.chunks_exact(NE)) {
            dst.copy_from_slice(src);
        }
        model.with_ext(x)
    }

    /// The prediction weights flattened (see [`CtxModel::from_flat`]).
    pub fn pred_flat(&self) -> Vec<i16> {
        self.pred.iter().flatten().flatten().copied().collect()
    }

    /// The magnitude-estimate weights flattened.
    pub fn mag_flat(&self) -> Vec<u32> {
        self.mag.iter().flatten().copied().collect()
    }

    /// The prediction weights.
    pub fn pred(&self) -> &[[[i16; NF]; 7]; PRED_CLASSES] {
        &self.pred
    }

    /// The magnitude-estimate weights.
    pub fn mag(&self) -> &[[u32; NM]; 7] {
        &self.mag
    }

    /// The seven predictions (lane `s - 1`) of a cell of predictor class
    /// `class` with features `f` and the cell's coefficients `c` (index
    /// = subband; for the fit, which knows them all, while the walks
    /// predict each subband as they go).
    #[cfg(feature = "encode")]
    pub(crate) fn predict(
        &self,
        class: usize,
        f: &[f32; NF],
        wide: &[f32; NW],
        c: &[i32; 8],
    ) -> [i32; 8] {
        let mut acc = predict_acc(&self.lanes[class], f);
        add_wide(&mut acc, &self.wide_lanes[class], wide);
        std::array::from_fn(|l| {
            if l < 7 {
                self.intra_pred(class, l + 1, acc[l], c)
            } else {
                0
            }
        })
    }

    /// The prediction of subband `s` from its sum `acc` over the 41
    /// features and the wide face features: the intra-cell terms added in
    /// [`ORDER`], then rounded half away from zero (saturating).
    #[inline(always)]
    fn intra_pred(&self, class: usize, s: usize, mut acc: f32, c: &[i32; 8]) -> i32 {
        let w = &self.intra_f[class][s - 1];
        for j in 0..ORDER_POS[s] {
            acc += w[j] * c[ORDER[j]] as f32;
        }
        round_pred(acc)
    }

    /// Whether these are the built-in weights.
    pub fn is_builtin(&self) -> bool {
        self.pred == PRED_W && self.mag == MAG_W && self.ext == EXT_W
    }
}

impl Default for CtxModel {
    /// The built-in weights [`PRED_W`], [`MAG_W`] and [`EXT_W`].
    fn default() -> Self {
        CtxModel::new(PRED_W, MAG_W)
            .and_then(|m| m.with_ext(EXT_W))
            .expect("built-in weights are in range")
    }
}

impl std::fmt::Debug for CtxModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let sum: i64 = self.pred_flat().iter().map(|&w| i64::from(w)).sum();
        f.debug_struct("CtxModel")
            .field("builtin", &self.is_builtin())
            .field("weight_sum", &sum)
            .finish()
    }
}

/// Visits the 26 low-band neighbours of cell `p` in feature order (z, then
/// y, then x; the cell itself left out), each as its difference to the
/// cell's low value `lc` (neighbours outside the brick: 0).
#[inline(always)]
fn low_neighbours(low: &[i32], e: [usize; 3], p: [usize; 3], lc: i32, mut visit: impl FnMut(i32)) {
    let [ex, ey, ez] = e;
    let [x, y, z] = p;
    if x > 0 && y > 0 && z > 0 && x + 1 < ex && y + 1 < ey && z + 1 < ez {
        let base = ((z - 1) * ey + y - 1) * ex + x - 1;
        for dz in 0..3 {
            for dy in 0..3 {
                let row = &low[base + (dz * ey + dy) * ex..][..3];
                for (dx, &v) in row.iter().enumerate() {
                    if dz != 1 || dy != 1 || dx != 1 {
                        visit(v.wrapping_sub(lc));
                    }
                }
            }
        }
    } else {
        for dz in 0..3usize {
            for dy in 0..3usize {
                for dx in 0..3usize {
                    if dz == 1 && dy == 1 && dx == 1 {
                        continue;
                    }
                    let (qx, qy, qz) = (
                        (x + dx).wrapping_sub(1),
                        (y + dy).wrapping_sub(1),
                        (z + dz).wrapping_sub(1),
                    );
                    visit(if qx < ex && qy < ey && qz < ez {
                        low[(qz * ey + qy) * ex + qx].wrapping_sub(lc)
                    } else {
                        0
                    });
                }
            }
        }
    }
}

/// The largest magnitude of the 26 low-band features of a cell (see
/// [`low_features`]), without the features: all the context an all-zero
/// cell needs, and most cells of sparse volumes are all zero.
#[inline(always)]
fn low_range(low: &[i32], e: [usize; 3], p: [usize; 3], lc: i32) -> u32 {
    let mut rng = 0u32;
    low_neighbours(low, e, p, lc, |d| rng = rng.max(d.unsigned_abs()));
    rng
}

/// The 26 low-band features of a cell, relative to its low value `lc`
/// (neighbours outside the brick count as `lc`), and their largest
/// magnitude.
#[inline(always)]
fn low_features(low: &[i32], e: [usize; 3], p: [usize; 3], lc: i32, f: &mut [f32; NF]) -> u32 {
    let mut k = 0;
    let mut rng = 0u32;
    low_neighbours(low, e, p, lc, |d| {
        rng = rng.max(d.unsigned_abs());
        f[k] = d as f32;
        k += 1;
    });
    rng
}

/// The 12 face features and 3 tendencies of a cell (see [`PRED_W`]);
/// face samples outside the brick or not decoded yet count as `lc`.
#[inline(always)]
fn face_features(
    low: &[i32],
    e: [usize; 3],
    p: [usize; 3],
    lc: i32,
    full: bool,
    fine: &Fine,
    f: &mut [f32; NF],
) {
    let [ex, ey, ez] = e;
    let [x, y, z] = p;
    let (fx0, fy0) = (2 * x, 2 * y);
    if full && x > 0 && y > 0 && z > 0 {
        // Every face sample exists: no checks.
        let fx = fine.fx;
        let (c0, c1, pv) = (&fine.cur[0], &fine.cur[1], &fine.prev);
        let xr = fy0 * fx + fx0 - 1;
        let yr = (fy0 - 1) * fx + fx0;
        let zr = fy0 * fx + fx0;
        let v = [
            c0[xr],
            c0[yr],
            pv[zr],
            c1[xr],
            c1[yr],
            pv[zr + fx],
            c0[xr + fx],
            c0[yr + 1],
            pv[zr + 1],
            c1[xr + fx],
            c1[yr + 1],
            pv[zr + fx + 1],
        ];
        for (k, v) in v.into_iter().enumerate() {
            f[26 + k] = v.wrapping_sub(lc) as f32;
        }
    } else {
        let mut k = 26;
        for a in 0..2 {
            for b in 0..2 {
                let xf = fine.cur(b, fy0 + a, fx0.wrapping_sub(1));
                let yf = fine.cur(b, fy0.wrapping_sub(1), fx0 + a);
                let zf = if z > 0 {
                    fine.prev(fy0 + b, fx0 + a)
                } else {
                    None
                };
                for v in [xf, yf, zf] {
                    f[k] = v.map_or(0, |v| v.wrapping_sub(lc)) as f32;
                    k += 1;
                }
            }
        }
    }
    let i = (z * ey + y) * ex + x;
    let at = |ok: bool, j: usize| if ok { low[j] } else { lc };
    let sxy = ex * ey;
    f[38] = tendency(at(x > 0, i.wrapping_sub(1)), lc, at(x + 1 < ex, i + 1)).wrapping_neg() as f32;
    f[39] =
        tendency(at(y > 0, i.wrapping_sub(ex)), lc, at(y + 1 < ey, i + ex)).wrapping_neg() as f32;
    f[40] =
        tendency(at(z > 0, i.wrapping_sub(sxy)), lc, at(z + 1 < ez, i + sxy)).wrapping_neg() as f32;
}

/// The 41-feature sums of the seven subbands of a cell (lane `s - 1`):
/// `sum_i PRED_W[s-1][i] / 256 * f[i]` in `f32`, in feature order.
#[inline(always)]
fn predict_acc(lanes: &[[f32; 8]; NF], f: &[f32; NF]) -> [f32; 8] {
    let mut acc = [0f32; 8];
    for (w, &fi) in lanes.iter().zip(f.iter()) {
        for l in 0..8 {
            acc[l] += w[l] * fi;
        }
    }
    acc
}

/// Adds the wide face terms of parameter-2 packets to the sums of
/// [`predict_acc`], feature by feature.
#[inline(always)]
fn add_wide(acc: &mut [f32; 8], lanes: &[[f32; 8]; NW], wide: &[f32; NW]) {
    for (w, &fi) in lanes.iter().zip(wide.iter()) {
        for l in 0..8 {
            acc[l] += w[l] * fi;
        }
    }
}

/// The 14 wide face features of a cell (parameter 2): for each plane `b`
/// of the cell's slab in turn, the level-`k−1` samples at `(2x−1, 2y−1)`,
/// `(2x+2, 2y−1)`, `(2x+3, 2y−1)`, `(2x−2, 2y)`, `(2x−2, 2y+1)`, `(2x,
/// 2y−2)`, `(2x+1, 2y−2)` (in the cells to the upper left, upper right,
/// left and above, all decoded before this one), minus `lc`; 0 where the
/// sample is outside the brick's level-`k−1` footprint.
#[inline(always)]
fn wide_features(fine: &Fine, p: [usize; 3], lc: i32, w: &mut [f32; NW]) {
    let (fx0, fy0) = (2 * p[0], 2 * p[1]);
    let (xm1, xm2) = (fx0.wrapping_sub(1), fx0.wrapping_sub(2));
    let (ym1, ym2) = (fy0.wrapping_sub(1), fy0.wrapping_sub(2));
    let at = [
        (ym1, xm1),
        (ym1, fx0 + 2),
        (ym1, fx0 + 3),
        (fy0, xm2),
        (fy0 + 1, xm2),
        (ym2, fx0),
        (ym2, fx0 + 1),
    ];
    for b in 0..2 {
        for (k, &(y, x)) in at.iter().enumerate() {
            w[b * 7 + k] = fine.cur(b, y, x).map_or(0, |v| v.wrapping_sub(lc)) as f32;
        }
    }
}

/// A prediction sum rounded half away from zero to an integer
/// (saturating).
#[inline(always)]
fn round_pred(acc: f32) -> i32 {
    (acc + 0.5f32.copysign(acc)) as i32
}

/// The level-`k-1` samples the face features read: the last plane of the
/// previous slab of cells and the (up to) two planes of the current slab.
struct Fine {
    fx: usize,
    fy: usize,
    prev: Vec<i32>,
    cur: [Vec<i32>; 2],
    /// Planes of the current slab that exist (1 or 2).
    planes: usize,
}

impl Fine {
    fn new(fx: usize, fy: usize) -> Fine {
        Fine {
            fx,
            fy,
            prev: vec![0; fx * fy],
            cur: [vec![0; fx * fy], vec![0; fx * fy]],
            planes: 2,
        }
    }
    #[inline(always)]
    fn cur(&self, plane: usize, y: usize, x: usize) -> Option<i32> {
        if plane < self.planes && y < self.fy && x < self.fx {
            Some(self.cur[plane][y * self.fx + x])
        } else {
            None
        }
    }
    #[inline(always)]
    fn prev(&self, y: usize, x: usize) -> Option<i32> {
        if y < self.fy && x < self.fx {
            Some(self.prev[y * self.fx + x])
        } else {
            None
        }
    }
    fn next_slab(&mut self, planes: usize) {
        std::mem::swap(&mut self.prev, &mut self.cur[1]);
        self.planes = planes;
    }
}

/// The cell walk of a detail packet, shared by encoder and decoder.
/// `coeffs` (payload order) holds the values when encoding and receives
/// them when decoding; `low` is the level-`k` low band of the brick per
/// component.
pub(crate) fn detail<I: Io>(
    io: &mut I,
    m: &mut Models,
    model: &CtxModel,
    ext: bool,
    lay: &DetailLayout,
    low: &[&[i32]],
    coeffs: &mut [i32],
) {
    let [ex, ey, ez] = lay.e;
    let oddx = usize::from(lay.odd & 1);
    let oddy = usize::from(lay.odd >> 1 & 1);
    let oddz = usize::from(lay.odd >> 2 & 1);
    let fx = 2 * ex - oddx;
    let fy = 2 * ey - oddy;
    let mut f = [0f32; NF];
    let mut wide = [0f32; NW];
    for (comp, lowc) in low.iter().enumerate() {
        let cbase = comp * lay.per_comp;
        let mut fine = Fine::new(fx, fy);
        let mut st = [
            vec![CellState::default(); ex * ey],
            vec![CellState::default(); ex * ey],
        ];
        for z in 0..ez {
            let nz_ = if z + 1 == ez && oddz == 1 { 1 } else { 2 };
            if z > 0 {
                fine.next_slab(nz_);
            } else {
                fine.planes = nz_;
            }
            let (sa, sb) = st.split_at_mut(1);
            let (prev_st, cur_st) = if z % 2 == 0 {
                (&sb[0], &mut sa[0])
            } else {
                (&sa[0], &mut sb[0])
            };
            for y in 0..ey {
                let ny_ = if y + 1 == ey && oddy == 1 { 1 } else { 2 };
                for x in 0..ex {
                    let nx_ = if x + 1 == ex && oddx == 1 { 1 } else { 2 };
                    let n = [nx_, ny_, nz_];
                    let full = nx_ == 2 && ny_ == 2 && nz_ == 2;
                    let pidx = (z * ey + y) * ex + x;
                    let lc = lowc[pidx];
                    let rng = low_range(lowc, lay.e, [x, y, z], lc);
                    let lctx = if lc == 0 {
                        usize::from(rng != 0)
                    } else {
                        2 + usize::from(rng > 2) + usize::from(rng > 8) + usize::from(rng > 32)
                    };
                    let sidx = y * ex + x;
                    let none = CellState::default();
                    let left = if x > 0 { cur_st[sidx - 1] } else { none };
                    let up = if y > 0 { cur_st[sidx - ex] } else { none };
                    let back = if z > 0 { prev_st[sidx] } else { none };
                    let nzc = usize::from(left.nz) + usize::from(up.nz) + usize::from(back.nz);
                    // The coefficients of this cell (index = subband).
                    let mut c = [0i32; 8];
                    c[0] = lc;
                    let exists: [bool; 8] = if full {
                        [true; 8]
                    } else {
                        std::array::from_fn(|s| (0..3).all(|a| s >> a & 1 == 0 || n[a] == 2))
                    };
                    let at = |s: usize| {
                        let es = lay.es[s];
                        cbase + lay.base[s] + (z * es[1] + y) * es[0] + x
                    };
                    let mut any = false;
                    if I::GIVEN {
                        for s in 1..8 {
                            if exists[s] {
                                c[s] = coeffs[at(s)];
                                any |= c[s] != 0;
                            }
                        }
                    }
                    io.note(Table::Zero, nzc * NL + lctx, usize::from(!any));
                    let all_zero = io.bit(&mut m.zero[nzc * NL + lctx], !any);
                    let mut state = CellState::default();
                    if all_zero {
                        c[1..].fill(0);
                    } else {
                        state.nz = true;
                        let rng_f = low_features(lowc, lay.e, [x, y, z], lc, &mut f);
                        debug_assert_eq!(rng, rng_f);
                        face_features(lowc, lay.e, [x, y, z], lc, full, &fine, &mut f);
                        if ext || I::WIDE {
                            wide_features(&fine, [x, y, z], lc, &mut wide);
                        }
                        io.note_cell(&f, &wide, &c, &exists, rng);
                        let class = usize::from(rng > PRED_EDGE);
                        let mut accs = predict_acc(&model.lanes[class], &f);
                        if ext {
                            add_wide(&mut accs, &model.wide_lanes[class], &wide);
                        }
                        // Polarity: is the cell brighter or darker than its
                        // six axis neighbours in the low band?
                        let axis_sum = f[4] + f[10] + f[12] + f[13] + f[15] + f[21];
                        let polarity = if axis_sum < 0.0 {
                            0usize
                        } else if axis_sum > 0.0 {
                            2
                        } else {
                            1
                        };
                        let mut cross = 0u32;
                        let mut k = 0u32;
                        for &s in &ORDER {
                            if !exists[s] {
                                continue;
                            }
                            // The coefficients of the subbands before `s`
                            // are final in `c` here, coding and decoding.
                            let pred = if ext {
                                model.intra_pred(class, s, accs[s - 1], &c)
                            } else {
                                round_pred(accs[s - 1])
                            };
                            let crossr = (cross.min(1 << 20) * RECIP[k as usize]) >> 8;
                            let feats = [
                                u32::from(left.r[s]),
                                u32::from(up.r[s]),
                                u32::from(back.r[s]),
                                u32::from(up.mean),
                                crossr.min(65535),
                                pred.unsigned_abs().min(65535),
                                u32::from(left.mean),
                                u32::from(back.mean),
                            ];
                            // At most 8 · MAG_MAX · 65535 < 2^32.
                            let est: u32 = model.mag[s - 1]
                                .iter()
                                .zip(&feats)
                                .map(|(w, f)| w * f)
                                .sum();
                            let b = bucket(est >> 7);
                            // A mixed subband's sign tends to the product of its
                            // axes' signs (a spot or a corner in the cell).
                            let implied = match s {
                                3 => (c[1].signum() * c[2].signum() + 1) as usize,
                                5 => (c[1].signum() * c[4].signum() + 1) as usize,
                                6 => (c[2].signum() * c[4].signum() + 1) as usize,
                                7 => (c[1].signum() * c[2].signum() * c[4].signum() + 1) as usize,
                                _ => polarity,
                            };
                            let nsum =
                                i32::from(left.sg[s]) + i32::from(up.sg[s]) + i32::from(back.sg[s]);
                            let sctx = ((s - 1) * 9 + (pred.signum() + 1) as usize * 3 + implied)
                                * 3
                                + (nsum.signum() + 1) as usize;
                            let v = c[s].wrapping_sub(pred);
                            let tctx = (b * NL + lctx) * NG + s - 1;
                            io.note(Table::Token, tctx, token(v.unsigned_abs() >> kshift(b)));
                            io.note_mag(s, &feats, v.unsigned_abs());
                            if v != 0 {
                                io.note(Table::Sign, sctx, usize::from(v < 0));
                            }
                            let r = signed(io, &mut m.tok[tctx], &mut m.sign[sctx], kshift(b), v);
                            c[s] = pred.wrapping_add(r);
                            let mag = r.unsigned_abs();
                            state.r[s] = mag.min(65535) as u16;
                            state.sg[s] = r.signum() as i8;
                            cross = cross.saturating_add(mag);
                            k += 1;
                        }
                        state.mean = mean7(cross);
                        for s in 1..8 {
                            if exists[s] {
                                coeffs[at(s)] = c[s];
                            }
                        }
                    }
                    cur_st[sidx] = state;
                    // Samples of the cell for the faces of later cells.
                    let v = inverse_cell(&c, n);
                    for dz in 0..nz_ {
                        for dy in 0..ny_ {
                            let row = (2 * y + dy) * fx + 2 * x;
                            for dx in 0..nx_ {
                                fine.cur[dz][row + dx] = v[dx + 2 * dy + 4 * dz];
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The walk of a coarse packet: a clamped 3-D planar predictor on the band.
pub(crate) fn coarse<I: Io>(
    io: &mut I,
    m: &mut Models,
    e: [usize; 3],
    comps: usize,
    v: &mut [i32],
) {
    let [ex, ey, ez] = e;
    let n = ex * ey * ez;
    for comp in 0..comps {
        let b = &mut v[comp * n..(comp + 1) * n];
        for z in 0..ez {
            for y in 0..ey {
                for x in 0..ex {
                    let i = (z * ey + y) * ex + x;
                    let get = |dx: usize, dy: usize, dz: usize, b: &[i32]| -> Option<i32> {
                        (x >= dx && y >= dy && z >= dz).then(|| b[i - dx - dy * ex - dz * ex * ey])
                    };
                    let a = get(1, 0, 0, b);
                    let bb = get(0, 1, 0, b);
                    let c = get(0, 0, 1, b);
                    let a0 = a.or(bb).or(c).unwrap_or(0);
                    let b0 = bb.unwrap_or(a0);
                    let c0 = c.unwrap_or(a0);
                    let ab = get(1, 1, 0, b).unwrap_or(a0);
                    let ac = get(1, 0, 1, b).unwrap_or(a0);
                    let bc = get(0, 1, 1, b).unwrap_or(b0);
                    let abc = get(1, 1, 1, b).unwrap_or(ab);
                    let p3 = i64::from(a0) + i64::from(b0) + i64::from(c0)
                        - i64::from(ab)
                        - i64::from(ac)
                        - i64::from(bc)
                        + i64::from(abc);
                    let lo = a0.min(b0).min(c0);
                    let hi = a0.max(b0).max(c0);
                    let pred = p3.clamp(i64::from(lo), i64::from(hi)) as i32;
                    let act = a0
                        .wrapping_sub(ab)
                        .unsigned_abs()
                        .saturating_add(b0.wrapping_sub(ab).unsigned_abs())
                        .saturating_add(c0.wrapping_sub(ac).unsigned_abs());
                    let bk = bucket(act.saturating_mul(4));
                    io.note(
                        Table::Coarse,
                        bk,
                        token(b[i].wrapping_sub(pred).unsigned_abs() >> kshift(bk)),
                    );
                    let r = signed(
                        io,
                        &mut m.ctok[bk],
                        &mut m.csign,
                        kshift(bk),
                        b[i].wrapping_sub(pred),
                    );
                    b[i] = pred.wrapping_add(r);
                }
            }
        }
    }
}

/// The codec parameter of the detail packets [`encode_detail`] writes with
/// `model`: 2 where it has extended prediction weights, else 1.
pub fn detail_param(model: &CtxModel) -> u8 {
    if model.has_ext() {
        2
    } else {
        1
    }
}

/// Encodes a detail packet's coefficients (payload order) given the low
/// band of its brick per component; with the model's extended prediction
/// where it has one (the packet is then parameter [`detail_param`]).
pub fn encode_detail(
    e: [usize; 3],
    odd: u8,
    low: &[&[i32]],
    coeffs: &[i32],
    model: &CtxModel,
) -> Vec<u8> {
    let lay = DetailLayout::new(e, odd);
    let mut enc = Encoder::new();
    let mut m = Models::new();
    let mut c = coeffs.to_vec();
    let ext = detail_param(model) == 2;
    detail(&mut enc, &mut m, model, ext, &lay, low, &mut c);
    debug_assert_eq!(c, coeffs);
    enc.finish()
}

/// Decodes a detail packet's payload into `out` (payload order, zeroed,
/// `low.len()` components); `ext` for a parameter-2 packet, whose
/// prediction has the model's extended terms.
///
/// # Errors
/// A short message when the stream is damaged.
pub fn decode_detail(
    e: [usize; 3],
    odd: u8,
    low: &[&[i32]],
    payload: &[u8],
    out: &mut [i32],
    model: &CtxModel,
    ext: bool,
) -> Result<(), String> {
    let lay = DetailLayout::new(e, odd);
    let mut dec = Decoder::new(payload).map_err(String::from)?;
    let mut m = Models::new();
    detail(&mut dec, &mut m, model, ext, &lay, low, out);
    dec.finish().map_err(String::from)
}

/// Encodes a coarse packet's values (payload order).
pub fn encode_coarse(e: [usize; 3], comps: usize, values: &[i32]) -> Vec<u8> {
    let mut enc = Encoder::new();
    let mut m = Models::new();
    let mut v = values.to_vec();
    coarse(&mut enc, &mut m, e, comps, &mut v);
    enc.finish()
}

/// Decodes a coarse packet's payload into `out`.
///
/// # Errors
/// A short message when the stream is damaged.
pub fn decode_coarse(
    e: [usize; 3],
    comps: usize,
    payload: &[u8],
    out: &mut [i32],
) -> Result<(), String> {
    let mut dec = Decoder::new(payload).map_err(String::from)?;
    let mut m = Models::new();
    coarse(&mut dec, &mut m, e, comps, out);
    dec.finish().map_err(String::from)
}

/// Statistics for training the model constants (not part of the codec).
#[doc(hidden)]
pub mod train {
    use super::*;

    /// Symbol counts and magnitude samples gathered while coding.
    #[derive(Default)]
    pub struct Stats {
        /// `(table, context, symbol)` counts.
        pub counts: std::collections::HashMap<(u8, usize, usize), u64>,
        /// Per subband: magnitude features and the magnitude.
        pub mags: Vec<(usize, [u32; NM], u32)>,
        /// Keep one magnitude sample in this many.
        pub mag_every: usize,
        seen: usize,
        /// Called for every non-zero cell: features, wide face features,
        /// coefficients, which subbands exist, low-band range.
        #[allow(clippy::type_complexity)]
        pub cell: Option<Box<dyn FnMut(&[f32; NF], &[f32; NW], &[i32; 8], &[bool; 8], u32)>>,
    }

    struct TrainIo<'a> {
        enc: Encoder,
        stats: &'a mut Stats,
    }

    impl Io for TrainIo<'_> {
        const WIDE: bool = true;
        fn sym(&mut self, m: &mut Cdf, s: usize) -> usize {
            self.enc.sym(m, s)
        }
        fn bit(&mut self, m: &mut Bit, b: bool) -> bool {
            self.enc.bit(m, b)
        }
        fn bits(&mut self, v: u32, n: u32) -> u32 {
            Io::bits(&mut self.enc, v, n)
        }
        fn note(&mut self, table: Table, ctx: usize, sym: usize) {
            *self
                .stats
                .counts
                .entry((table as u8, ctx, sym))
                .or_default() += 1;
        }
        fn note_cell(
            &mut self,
            f: &[f32; NF],
            wide: &[f32; NW],
            c: &[i32; 8],
            exists: &[bool; 8],
            rng: u32,
        ) {
            if let Some(cb) = self.stats.cell.as_mut() {
                cb(f, wide, c, exists, rng);
            }
        }
        fn note_mag(&mut self, s: usize, feats: &[u32; NM], mag: u32) {
            self.stats.seen += 1;
            if self.stats.seen % self.stats.mag_every.max(1) == 0 {
                self.stats.mags.push((s, *feats, mag));
            }
        }
    }

    /// Codes a detail packet, gathering statistics; returns its size.
    pub fn detail_stats(
        e: [usize; 3],
        odd: u8,
        low: &[&[i32]],
        coeffs: &[i32],
        stats: &mut Stats,
    ) -> usize {
        let lay = DetailLayout::new(e, odd);
        let mut io = TrainIo {
            enc: Encoder::new(),
            stats,
        };
        let mut m = Models::new();
        let mut c = coeffs.to_vec();
        detail(
            &mut io,
            &mut m,
            &CtxModel::default(),
            false,
            &lay,
            low,
            &mut c,
        );
        io.enc.finish().len()
    }

    /// Codes a coarse packet, gathering statistics; returns its size.
    pub fn coarse_stats(e: [usize; 3], comps: usize, values: &[i32], stats: &mut Stats) -> usize {
        let mut io = TrainIo {
            enc: Encoder::new(),
            stats,
        };
        let mut m = Models::new();
        let mut v = values.to_vec();
        coarse(&mut io, &mut m, e, comps, &mut v);
        io.enc.finish().len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_cover_every_magnitude() {
        for hi in [
            0u32,
            1,
            3,
            4,
            5,
            7,
            8,
            127,
            128,
            255,
            256,
            1 << 20,
            u32::MAX,
        ] {
            let t = token(hi);
            assert!(t < 16);
        }
        assert_eq!(token(4), 4);
        assert_eq!(token(6), 5);
        assert_eq!(token(8), 6);
        assert_eq!(token(127), 13);
    }

    #[test]
    fn magnitudes_round_trip() {
        let vals = [
            0i32,
            1,
            -1,
            5,
            -77,
            128,
            -255,
            256,
            70000,
            -(1 << 30),
            i32::MIN,
            i32::MAX,
        ];
        for k in [0u32, 1, 5, 9] {
            let mut enc = Encoder::new();
            let mut m = Cdf::uniform(4);
            let mut s = Bit::even(4);
            for &v in &vals {
                signed(&mut enc, &mut m, &mut s, k, v);
            }
            let bytes = enc.finish();
            let mut dec = Decoder::new(&bytes).unwrap();
            let mut m = Cdf::uniform(4);
            let mut s = Bit::even(4);
            for &v in &vals {
                assert_eq!(signed(&mut dec, &mut m, &mut s, k, 0), v, "k {k}");
            }
            dec.finish().unwrap();
        }
    }

    fn brick(e: [usize; 3], odd: u8, seed: u64) -> (Vec<Vec<i32>>, Vec<i32>) {
        let lay = DetailLayout::new(e, odd);
        let mut s = seed | 1;
        let mut rnd = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let n = e[0] * e[1] * e[2];
        let low: Vec<Vec<i32>> = (0..2)
            .map(|_| {
                (0..n)
                    .map(|i| (i as i32 % 7) * 10 + (rnd() % 5) as i32)
                    .collect()
            })
            .collect();
        let coeffs: Vec<i32> = (0..2 * lay.per_comp)
            .map(|_| match rnd() % 4 {
                0 => 0,
                1 => (rnd() % 9) as i32 - 4,
                2 => (rnd() % 2000) as i32 - 1000,
                _ => 0,
            })
            .collect();
        (low, coeffs)
    }

    #[test]
    fn detail_packets_round_trip() {
        for (e, odd) in [
            ([3, 2, 2], 0b001),
            ([5, 4, 3], 0b111),
            ([1, 1, 1], 0b111),
            ([8, 8, 8], 0),
        ] {
            let (low, coeffs) = brick(e, odd, 99);
            let lows: Vec<&[i32]> = low.iter().map(|v| v.as_slice()).collect();
            // Parameter 2 (the built-in extended terms), parameter 1 (none)
            // and strong made-up extended weights.
            let mut strong = [[[0i16; NE]; 7]; PRED_CLASSES];
            for class in &mut strong {
                for (s1, w) in class.iter_mut().enumerate() {
                    let s = s1 + 1;
                    for (j, v) in w.iter_mut().enumerate().take(NW + ORDER_POS[s]) {
                        *v = (s as i16 * 37 - j as i16 * 53) % 300;
                    }
                }
            }
            let plain = CtxModel::new(PRED_W, MAG_W).unwrap();
            for model in [
                CtxModel::default(),
                plain.clone(),
                plain.with_ext(strong).unwrap(),
            ] {
                let bytes = encode_detail(e, odd, &lows, &coeffs, &model);
                let mut out = vec![0; coeffs.len()];
                let ext = model.has_ext();
                decode_detail(e, odd, &lows, &bytes, &mut out, &model, ext).unwrap();
                assert_eq!(out, coeffs, "{e:?} {odd} ext {ext}");
            }
            let bytes = encode_detail(e, odd, &lows, &coeffs, &CtxModel::default());
            // Another low band decodes to something else or fails, never panics.
            let other: Vec<Vec<i32>> = low
                .iter()
                .map(|v| v.iter().map(|x| x + 1).collect())
                .collect();
            let others: Vec<&[i32]> = other.iter().map(|v| v.as_slice()).collect();
            let mut out2 = vec![0; coeffs.len()];
            let _ = decode_detail(
                e,
                odd,
                &others,
                &bytes,
                &mut out2,
                &CtxModel::default(),
                true,
            );
        }
    }

    #[test]
    fn coarse_packets_round_trip() {
        let e = [7, 5, 3];
        let v: Vec<i32> = (0..2 * 105).map(|i| (i * 37 % 101) - 50).collect();
        let bytes = encode_coarse(e, 2, &v);
        let mut out = vec![0; v.len()];
        decode_coarse(e, 2, &bytes, &mut out).unwrap();
        assert_eq!(out, v);
    }
}
