//! Fitting codec 2's weights to one volume (the encoder's first pass;
//! docs/codec.md section 5.6).
//!
//! The built-in weights ([`crate::ctx::PRED_W`], [`crate::ctx::MAG_W`])
//! were fitted on a handful of scans; a volume of another kind (a 16-bit
//! MR series with thick slices, say) predicts its detail coefficients
//! markedly better with weights of its own. The encoder walks a sample of
//! detail bricks, gathers the weighted normal equations of the 41-feature
//! predictor, its 14 wide face features and its intra-cell terms (the
//! coefficients coded before in the cell) per class and subband and of the 8-feature magnitude
//! estimate per subband, solves them and writes the weights into the
//! manifest, where every decoder finds them before it decodes a packet.
//!
//! Each round of the fit is a step of iteratively reweighted least squares
//! around the weights before it (the first round's are the built-in ones):
//! each cell weighted by `1 / max(mean |residual|, 1)` of those weights,
//! towards least absolute deviations, which suits the Laplacian residuals,
//! and regularised towards them so that a class with few samples keeps
//! them. The same round fits the magnitude-estimate weights to the
//! residual magnitudes of those weights. It is deterministic:
//! accumulators are merged in brick order.

use crate::ctx::{
    CtxModel, DetailLayout, Io, Models, MAG_MAX, NE, NF, NM, NW, ORDER, ORDER_POS, PRED_CLASSES,
    PRED_EDGE,
};

/// The features of the fit: the 41 of the prediction, the 14 wide face
/// features, then the coefficients of the subbands in [`ORDER`] but the
/// last. Subband `ORDER[p]` is predicted from the first `NF + NW + p` of
/// them, so one matrix per class serves all seven subbands (its leading
/// blocks).
const NT: usize = NF + NE;
use crate::rans::{Bit, Cdf};

/// Fewer samples than this in a class and subband keep the weights they
/// had.
const MIN_SAMPLES: u64 = 512;

/// The weighted normal matrix of one predictor class.
#[derive(Clone)]
struct Normal {
    /// Upper triangle (row `i`, columns `i..NT`) of `sum w f fᵀ`.
    a: Vec<f64>,
    /// Cells added.
    n: u64,
}

/// The right-hand side of one class and subband.
#[derive(Clone)]
struct Rhs {
    /// `sum w f t`.
    b: [f64; NT],
    /// Coefficients added.
    n: u64,
}

/// The weighted normal equations of one subband's magnitude estimate.
#[derive(Clone, Default)]
struct MagNormal {
    a: [[f64; NM]; NM],
    b: [f64; NM],
    n: u64,
}

/// The statistics of the fit: normal equations per predictor class and
/// subband, and of the magnitude estimate per subband, summed over the
/// sampled bricks.
#[derive(Clone)]
pub struct ModelFit {
    normal: Vec<Normal>,
    rhs: Vec<Rhs>,
    mag: Vec<MagNormal>,
    start: CtxModel,
}

impl Default for ModelFit {
    fn default() -> Self {
        ModelFit::new(CtxModel::default())
    }
}

impl ModelFit {
    /// Empty statistics around the weights `start` (the residuals that
    /// weight the samples are those of `start`). A start without extended
    /// prediction terms fits none (parameter-1 weights).
    pub fn new(start: CtxModel) -> ModelFit {
        ModelFit {
            normal: vec![
                Normal {
                    a: vec![0.0; NT * NT],
                    n: 0,
                };
                PRED_CLASSES
            ],
            rhs: vec![Rhs { b: [0.0; NT], n: 0 }; PRED_CLASSES * 7],
            mag: vec![MagNormal::default(); 7],
            start,
        }
    }

    /// Coefficients gathered so far.
    pub fn samples(&self) -> u64 {
        self.rhs.iter().map(|r| r.n).sum()
    }

    /// Adds the cells of one detail brick: `low` its level-`k` low band per
    /// component, `coeffs` its coefficients in payload order (as for
    /// [`crate::ctx::encode_detail`]).
    pub fn add_detail(&mut self, e: [usize; 3], odd: u8, low: &[&[i32]], coeffs: &[i32]) {
        let lay = DetailLayout::new(e, odd);
        let mut models = Models::new();
        let start = self.start.clone();
        let mut io = FitIo { fit: self };
        let mut c = coeffs.to_vec();
        let ext = start.has_ext();
        crate::ctx::detail(&mut io, &mut models, &start, ext, &lay, low, &mut c);
    }

    /// Adds another brick's statistics (merge in a fixed order for a
    /// deterministic result).
    pub fn merge(&mut self, other: &ModelFit) {
        for (n, o) in self.normal.iter_mut().zip(&other.normal) {
            for (a, b) in n.a.iter_mut().zip(&o.a) {
                *a += b;
            }
            n.n += o.n;
        }
        for (r, o) in self.rhs.iter_mut().zip(&other.rhs) {
            for (a, b) in r.b.iter_mut().zip(&o.b) {
                *a += b;
            }
            r.n += o.n;
        }
        for (m, o) in self.mag.iter_mut().zip(&other.mag) {
            for (ra, rb) in m.a.iter_mut().zip(&o.a) {
                for (a, b) in ra.iter_mut().zip(rb) {
                    *a += b;
                }
            }
            for (a, b) in m.b.iter_mut().zip(&o.b) {
                *a += b;
            }
            m.n += o.n;
        }
    }

    /// The fitted weights: per class and subband the solution of the
    /// regularised normal equations, the starting weights where the
    /// samples are too few or the system cannot be solved. The magnitude
    /// weights fit the residuals of the starting prediction weights.
    pub fn solve(&self) -> CtxModel {
        let mut w = *self.start.pred();
        let mut ext = *self.start.ext();
        // One matrix per class, shared by its seven subbands.
        let full: Vec<Vec<f64>> = self.normal.iter().map(|n| symmetric(&n.a, NT)).collect();
        for (idx, r) in self.rhs.iter().enumerate() {
            if r.n < MIN_SAMPLES {
                continue;
            }
            let (class, s1) = (idx / 7, idx % 7);
            // Subband `s1 + 1` uses the leading `n` features; a fit that
            // starts without extended terms stays without them.
            let n = if self.start.has_ext() {
                NF + NW + ORDER_POS[s1 + 1]
            } else {
                NF
            };
            let w0: Vec<f64> = (0..n)
                .map(|i| {
                    let v = if i < NF {
                        w[class][s1][i]
                    } else {
                        ext[class][s1][i - NF]
                    };
                    f64::from(v) / 256.0
                })
                .collect();
            let mut a: Vec<f64> = (0..n)
                .flat_map(|i| full[class][i * NT..i * NT + n].iter().copied())
                .collect();
            let mut b = r.b[..n].to_vec();
            // Ridge towards the starting weights.
            for i in 0..n {
                let r = 1e-3 * (1.0 + a[i * n + i]) + 1.0;
                a[i * n + i] += r;
                b[i] += r * w0[i];
            }
            let Some(sol) = solve(a, b) else {
                continue;
            };
            if sol.iter().any(|v| !v.is_finite()) {
                continue;
            }
            let q = |v: f64| (v * 256.0).round().clamp(-32768.0, 32767.0) as i16;
            for i in 0..NF {
                w[class][s1][i] = q(sol[i]);
            }
            for j in 0..n - NF {
                ext[class][s1][j] = q(sol[NF + j]);
            }
        }
        let mut mag = *self.start.mag();
        for (s, m) in self.mag.iter().enumerate() {
            if m.n < MIN_SAMPLES {
                continue;
            }
            let mut a = symmetric(&m.a.concat(), NM);
            for i in 0..NM {
                a[i * NM + i] += 1e-3 * (1.0 + a[i * NM + i]);
            }
            let Some(sol) = solve(a, m.b.to_vec()) else {
                continue;
            };
            if sol.iter().all(|v| v.is_finite()) {
                for i in 0..NM {
                    mag[s][i] = (sol[i] * 64.0).round().clamp(0.0, f64::from(MAG_MAX)) as u32;
                }
            }
        }
        CtxModel::new(w, mag)
            .and_then(|m| m.with_ext(ext))
            .expect("magnitude weights clamped to range, intra-cell weights to earlier subbands")
    }
}

/// The full `n × n` symmetric matrix (row major) whose upper triangle
/// (row `i`, columns `i..n`) `upper` holds; its lower part is ignored.
fn symmetric(upper: &[f64], n: usize) -> Vec<f64> {
    let mut a = upper.to_vec();
    for i in 0..n {
        for j in 0..i {
            a[i * n + j] = a[j * n + i];
        }
    }
    a
}

/// Solves `a x = b` for a symmetric positive definite `a` (`n × n`, row
/// major) by Gaussian elimination; `None` on a vanishing pivot.
pub fn solve(mut a: Vec<f64>, mut b: Vec<f64>) -> Option<Vec<f64>> {
    let n = b.len();
    debug_assert_eq!(a.len(), n * n);
    for i in 0..n {
        let piv = a[i * n + i];
        if piv.abs() < 1e-12 || !piv.is_finite() {
            return None;
        }
        for j in i + 1..n {
            let m = a[j * n + i] / piv;
            if m == 0.0 {
                continue;
            }
            for k in i..n {
                a[j * n + k] -= m * a[i * n + k];
            }
            b[j] -= m * b[i];
        }
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let mut acc = b[i];
        for k in i + 1..n {
            acc -= a[i * n + k] * x[k];
        }
        x[i] = acc / a[i * n + i];
    }
    Some(x)
}

/// The walk's side that only looks: symbols are passed through, every
/// non-zero cell's features are added to the normal equations.
struct FitIo<'a> {
    fit: &'a mut ModelFit,
}

impl Io for FitIo<'_> {
    fn sym(&mut self, _m: &mut Cdf, s: usize) -> usize {
        s
    }
    fn bit(&mut self, _m: &mut Bit, b: bool) -> bool {
        b
    }
    fn bits(&mut self, v: u32, _n: u32) -> u32 {
        v
    }
    fn note_mag(&mut self, s: usize, feats: &[u32; NM], mag: u32) {
        // Least squares of four times the magnitude on the features, the
        // large residuals damped (as the built-in weights were fitted).
        let t = 4.0 * f64::from(mag);
        let w = 1.0 / (1.0 + t / 64.0);
        let m = &mut self.fit.mag[s - 1];
        m.n += 1;
        let f: [f64; NM] = std::array::from_fn(|i| f64::from(feats[i]));
        for i in 0..NM {
            let fi = w * f[i];
            if fi == 0.0 {
                continue;
            }
            m.b[i] += fi * t;
            for (a, &fj) in m.a[i].iter_mut().zip(&f).skip(i) {
                *a += fi * fj;
            }
        }
    }
    fn note_cell(
        &mut self,
        f: &[f32; NF],
        wide: &[f32; NW],
        c: &[i32; 8],
        exists: &[bool; 8],
        rng: u32,
    ) {
        let class = usize::from(rng > PRED_EDGE);
        let preds = self.fit.start.predict(class, f, wide, c);
        // One weight per cell (the mean residual of the start weights):
        // the seven subbands then share one matrix, seven times cheaper
        // than a weight per coefficient and about as good.
        let mut sum = 0f64;
        let mut k = 0u32;
        for s in 1..8 {
            if exists[s] {
                sum += (f64::from(c[s]) - f64::from(preds[s - 1])).abs();
                k += 1;
            }
        }
        let wt = 1.0 / (sum / f64::from(k.max(1))).max(1.0);
        // The coefficients of subbands that do not exist are 0 in `c`.
        let fd: [f64; NT] = std::array::from_fn(|i| {
            if i < NF {
                f64::from(f[i])
            } else if i < NF + NW {
                f64::from(wide[i - NF])
            } else {
                f64::from(c[ORDER[i - NF - NW]])
            }
        });
        // A fit without extended terms solves the leading 41 only
        // (ModelFit::solve): the rest is not gathered.
        let nt = if self.fit.start.has_ext() { NT } else { NF };
        let n = &mut self.fit.normal[class];
        n.n += 1;
        for i in 0..nt {
            let fi = fd[i] * wt;
            if fi == 0.0 {
                continue;
            }
            let row = &mut n.a[i * NT..i * NT + nt];
            for j in i..nt {
                row[j] += fi * fd[j];
            }
        }
        for s in 1..8 {
            if exists[s] {
                let t = f64::from(c[s]) * wt;
                let b = &mut self.fit.rhs[class * 7 + s - 1];
                b.n += 1;
                for (bi, &fi) in b.b[..nt].iter_mut().zip(&fd) {
                    *bi += fi * t;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_a_small_system() {
        let a = vec![4.0, 1.0, 1.0, 3.0];
        let x = solve(a, vec![1.0, 2.0]).unwrap();
        assert!((x[0] - 1.0 / 11.0).abs() < 1e-12 && (x[1] - 7.0 / 11.0).abs() < 1e-12);
        assert!(solve(vec![0.0; 4], vec![1.0, 1.0]).is_none());
    }

    #[test]
    fn no_samples_keep_the_start() {
        let fit = ModelFit::default();
        assert_eq!(fit.samples(), 0);
        assert!(fit.solve().is_builtin());
    }

    /// A brick's low band and coefficients.
    type Brick = (Vec<i32>, Vec<i32>);

    /// Extent of the planted bricks.
    const PLANTED: [usize; 3] = [8, 8, 8];

    /// The codec-2 payload bytes of planted bricks with the weights `m`.
    fn coded_size(bricks: &[Brick], m: &CtxModel) -> usize {
        bricks
            .iter()
            .map(|(low, c)| crate::ctx::encode_detail(PLANTED, 0, &[low], c, m).len())
            .sum()
    }

    /// Bricks (low band, coefficients) that `make(seed, layout)` plants
    /// for four seeds, and the fit over them in seed order.
    fn fit_planted(make: impl Fn(u32, &DetailLayout) -> Brick) -> (ModelFit, Vec<Brick>) {
        let lay = DetailLayout::new(PLANTED, 0);
        let bricks: Vec<_> = (0..4u32).map(|seed| make(seed, &lay)).collect();
        let mut fit = ModelFit::default();
        for (low, c) in &bricks {
            fit.add_detail(PLANTED, 0, &[low], c);
        }
        (fit, bricks)
    }

    #[test]
    fn learns_a_planted_predictor() {
        // Bricks whose subband-1 coefficients are a fixed multiple of the
        // low band's x tendency: the fit should find weights that predict
        // them better than the built-in ones.
        let n = 512;
        let (fit, bricks) = fit_planted(|seed, lay| {
            let low: Vec<i32> = (0..n)
                .map(|i| {
                    let x = (i % 8) as i32;
                    let h = (i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed) >> 28;
                    x * 9 + h as i32
                })
                .collect();
            let mut coeffs = vec![0i32; lay.per_comp];
            for i in 0..n {
                // Subband 1 (HLL) sits first in payload order.
                let x = i % 8;
                let l = low[i];
                let r = if x + 1 < 8 { low[i + 1] } else { l };
                let le = if x > 0 { low[i - 1] } else { l };
                coeffs[i] = (r - le) / 2 + 1;
            }
            (low, coeffs)
        });
        assert!(fit.samples() > 0);
        let fitted = fit.solve();
        assert!(!fitted.is_builtin());
        let cost = |m: &CtxModel| coded_size(&bricks, m);
        assert!(cost(&fitted) < cost(&CtxModel::default()));
    }

    #[test]
    fn learns_a_planted_intra_cell_term() {
        // Subband 5 (x-high, z-high) twice subband 1 (x-high) of the same
        // cell, which is coded before it: the fit should find that
        // intra-cell weight and code the bricks smaller for it.
        let n = 512;
        let (fit, bricks) = fit_planted(|seed, lay| {
            let hash = |i: usize, k: u32| {
                (i as u32 ^ k)
                    .wrapping_mul(2_654_435_761)
                    .wrapping_add(seed)
                    >> 26
            };
            let low: Vec<i32> = (0..n).map(|i| 100 + hash(i, 7) as i32).collect();
            let mut coeffs = vec![0i32; lay.per_comp];
            for i in 0..n {
                let x1 = hash(i, 1) as i32 - 32;
                coeffs[i] = x1;
                coeffs[4 * n + i] = 2 * x1 + (hash(i, 5) & 1) as i32;
            }
            (low, coeffs)
        });
        let fitted = fit.solve();
        assert!(fitted.has_ext());
        // Subband 1 is at position 3 of the coding order.
        let w = fitted.ext()[1][4][NW + 3].max(fitted.ext()[0][4][NW + 3]);
        assert!((448..=576).contains(&w), "intra weight {w}");
        let plain = CtxModel::new(*fitted.pred(), *fitted.mag()).unwrap();
        let cost = |m: &CtxModel| coded_size(&bricks, m);
        assert!(
            cost(&fitted) < cost(&plain) * 9 / 10,
            "{} {}",
            cost(&fitted),
            cost(&plain)
        );
    }
}
