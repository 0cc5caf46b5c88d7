//! Lab 2: cell-interleaved coding of detail levels with full-resolution causal context.
#[path = "../../store/tests/common/nifti.rs"]
mod nifti;

use volstream_codec::transform::forward_cycle;

fn vol(n: [usize; 3]) -> usize {
    n[0] * n[1] * n[2]
}

struct Coder {
    k: usize,
    counts: Vec<u32>,
    totals: Vec<u32>,
    bits: f64,
    nctx: usize,
    brick: usize,
    hist: std::collections::HashMap<(usize, usize), Vec<u32>>,
    raw: f64,
}
impl Coder {
    fn new(ctx: usize, k: usize) -> Self {
        Coder {
            k,
            counts: vec![0; ctx * k],
            totals: vec![0; ctx],
            bits: 0.0,
            nctx: ctx,
            brick: 0,
            hist: Default::default(),
            raw: 0.0,
        }
    }
    fn code(&mut self, ctx: usize, sym: usize) {
        if CDF.with(|c| *c.borrow()) > 0 {
            return self.code_cdf(ctx, sym);
        }
        let c = self.counts[ctx * self.k + sym] as f64;
        let t = self.totals[ctx] as f64;
        let p = (c + 0.4) / (t + 0.4 * self.k as f64);
        self.bits -= p.log2();
        self.counts[ctx * self.k + sym] += 1;
        self.totals[ctx] += 1;
        let k = self.k;
        self.hist
            .entry((self.brick, ctx))
            .or_insert_with(|| vec![0; k])[sym] += 1;
    }
    /// AV1-style adaptive CDF (15-bit), counts[ctx*k + i] used as p_i*32768 after init.
    fn code_cdf(&mut self, ctx: usize, sym: usize) {
        let k = self.k;
        let kk = if k > 2 { 16 } else { 2 };
        let base = ctx * k;
        if self.totals[ctx] == 0 {
            for i in 0..kk {
                self.counts[base + i] = (32768 / kk) as u32;
            }
            let rem = 32768 - (32768 / kk) * kk;
            self.counts[base] += rem as u32;
        }
        let n = self.totals[ctx];
        // map symbol into kk alphabet: symbols >= kk-1 go to escape (kk-1) + raw bits estimate
        let (sy, extra) = if sym >= kk - 1 && kk > 2 {
            (kk - 1, 4.0)
        } else {
            (sym, 0.0)
        };
        let p = self.counts[base + sy].max(1) as f64 / 32768.0;
        self.bits += -p.log2() + extra;
        let rate = CDF.with(|c| *c.borrow()) as u32 + (n > 15) as u32 + (n > 31) as u32;
        // update: move mass towards sy
        let mut tot = 0u32;
        for i in 0..kk {
            let f = self.counts[base + i];
            let f = if i == sy {
                f + ((32768 - f) >> rate)
            } else {
                f - (f >> rate)
            };
            self.counts[base + i] = f.max(1);
            tot += self.counts[base + i];
        }
        // renormalise to 32768 exactly (approx for estimation)
        if tot != 32768 {
            let d = tot as i64 - 32768;
            let v = self.counts[base + sy] as i64 - d;
            self.counts[base + sy] = v.max(1) as u32;
        }
        self.totals[ctx] += 1;
    }
    fn value(&mut self, ctx: usize, v: i32) {
        let m = v.unsigned_abs();
        let (t, raw) = token(m);
        let before = self.bits;
        self.code(ctx, t);
        let tb = self.bits - before;
        STATS.with(|s| {
            let mut s = s.borrow_mut();
            s[0] += tb;
            s[1] += raw as f64;
            s[2] += (m != 0) as u32 as f64;
            let b = 3 + (t.min(20));
            s[b] += tb + raw as f64 + (m != 0) as u32 as f64;
        });
        self.bits += raw as f64 + (m != 0) as u32 as f64;
        self.raw += raw as f64 + (m != 0) as u32 as f64;
    }
    /// Static cost: per (brick, ctx) best codebook entry + 1 byte side info.
    fn static_bytes(&self, book: &[Vec<f64>]) -> f64 {
        let _ = self.nctx;
        let mut bits = self.raw;
        for h in self.hist.values() {
            let n: u32 = h.iter().sum();
            if n == 0 {
                continue;
            }
            let mut best = f64::MAX;
            for e in book {
                if e.len() != h.len() {
                    continue;
                }
                let c: f64 = h.iter().zip(e).map(|(&c, &l)| c as f64 * l).sum();
                best = best.min(c);
            }
            bits += best + 8.0;
        }
        bits / 8.0
    }
    fn bytes(&self) -> f64 {
        self.bits / 8.0
    }
}

const TOK: usize = 40;
fn token(m: u32) -> (usize, u32) {
    if m < 8 {
        (m as usize, 0)
    } else {
        let e = 31 - m.leading_zeros();
        let t = 8 + (e as usize - 3) * 2 + ((m >> (e - 1)) & 1) as usize;
        (t.min(TOK - 1), e - 1)
    }
}

thread_local! { static RED: bool = std::env::var("REDUCED").is_ok(); }
thread_local! { static TEND: bool = std::env::var("TEND").is_ok(); }
thread_local! { static POOL: () = const { () }; static NAME: std::cell::RefCell<String> = const { std::cell::RefCell::new(String::new()) }; }
thread_local! { static CDF: std::cell::RefCell<u32> = std::cell::RefCell::new(std::env::var("CDF").ok().and_then(|v| v.parse().ok()).unwrap_or(0)); }
thread_local! { static STATS: std::cell::RefCell<[f64; 24]> = const { std::cell::RefCell::new([0.0; 24]) }; }
fn q(a: u32, n: usize) -> usize {
    if a == 0 {
        return 0;
    }
    let l = 32 - a.leading_zeros();
    let half = (a >> (l.saturating_sub(2))) & 1;
    (2 * l as usize - 1 + half as usize).min(n - 1)
}

fn tendency(b: i32, a: i32, n: i32) -> i32 {
    let mut diff = 0;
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
    diff
}

/// Forward S-transform of one full 2x2x2 cell v[dz][dy][dx] -> coefficients by subband.
fn fwd_cell(v: [i32; 8]) -> [i32; 8] {
    // index = dx + 2dy + 4dz
    let mut t = v;
    // x
    for i in [0, 2, 4, 6] {
        let (a, b) = (t[i], t[i + 1]);
        let d = b - a;
        t[i] = a + (d >> 1);
        t[i + 1] = d;
    }
    for i in [0, 1, 4, 5] {
        let (a, b) = (t[i], t[i + 2]);
        let d = b - a;
        t[i] = a + (d >> 1);
        t[i + 2] = d;
    }
    for i in [0, 1, 2, 3] {
        let (a, b) = (t[i], t[i + 4]);
        let d = b - a;
        t[i] = a + (d >> 1);
        t[i + 4] = d;
    }
    t
}

struct Lvl<'a> {
    fine: &'a [i32],
    nf: [usize; 3],
    h: [usize; 3],
    sub: &'a [i32],
}

impl Lvl<'_> {
    fn s(&self, s: usize, x: isize, y: isize, z: isize) -> Option<i32> {
        let h = self.h;
        if x < 0 || y < 0 || z < 0 || x as usize >= h[0] || y as usize >= h[1] || z as usize >= h[2]
        {
            return None;
        }
        Some(self.sub[s * vol(h) + (z as usize * h[1] + y as usize) * h[0] + x as usize])
    }
    fn f(&self, x: isize, y: isize, z: isize) -> Option<i32> {
        let n = self.nf;
        if x < 0 || y < 0 || z < 0 || x as usize >= n[0] || y as usize >= n[1] || z as usize >= n[2]
        {
            return None;
        }
        Some(self.fine[(z as usize * n[1] + y as usize) * n[0] + x as usize])
    }
}

/// -log2 of 12-bit quantised probabilities for each entry.
fn quantise(p: &[f64]) -> Vec<f64> {
    let n = p.len();
    let total = 4096.0;
    let avail = total - n as f64;
    let mut f: Vec<f64> = p.iter().map(|&x| 1.0 + (x * avail).floor()).collect();
    let s: f64 = f.iter().sum();
    // give the rest to the largest
    let imax = (0..n)
        .max_by(|&a, &b| f[a].partial_cmp(&f[b]).unwrap())
        .unwrap();
    f[imax] += total - s;
    f.iter().map(|&x| -(x / total).log2()).collect()
}
fn book() -> Vec<Vec<f64>> {
    let mut out = Vec::new();
    for z in [0.0, 0.3, 0.6, 0.8, 0.9, 0.95, 0.98, 0.995] {
        for j in 0..48 {
            let mu = 0.02f64 * 1.25f64.powi(j);
            let th = mu / (1.0 + mu);
            let mut t = vec![0.0f64; TOK];
            // P(m) = (1-z)(1-th)th^m, plus z at 0
            let mut m: u64 = 0;
            let mut pm = (1.0 - th);
            while m < 1 << 20 {
                let (tk, _) = token(m as u32);
                t[tk] += (1.0 - z) * pm;
                m += 1;
                pm *= th;
                if pm < 1e-12 {
                    break;
                }
            }
            t[0] += z;
            out.push(quantise(&t));
        }
    }
    // binary entries
    for j in 1..64 {
        let p = j as f64 / 64.0;
        let p = p.powf(1.0);
        out.push(quantise(&[p, 1.0 - p]));
        let q = 1.0 - (1.0 - p) * 0.05;
        out.push(quantise(&[q, 1.0 - q]));
        out.push(quantise(&[1.0 - q, q]));
    }
    out
}
static BOOK: std::sync::OnceLock<Vec<Vec<f64>>> = std::sync::OnceLock::new();

const NF: usize = 41;
fn feats(l: &Lvl, x: usize, y: usize, z: usize) -> [f64; NF] {
    let (xi, yi, zi) = (x as isize, y as isize, z as isize);
    let lc = l.s(0, xi, yi, zi).unwrap();
    let mut f = [0f64; NF];
    let mut k = 0;
    for dz in -1..=1isize {
        for dy in -1..=1isize {
            for dx in -1..=1isize {
                if dx == 0 && dy == 0 && dz == 0 {
                    continue;
                }
                let axis = (dx != 0) as u32 + (dy != 0) as u32 + (dz != 0) as u32 == 1;
                f[k] = if axis || !RED.with(|r| *r) {
                    (l.s(0, xi + dx, yi + dy, zi + dz).unwrap_or(lc) - lc) as f64
                } else {
                    0.0
                };
                k += 1;
            }
        }
    }
    let (fx, fy, fz) = (2 * xi, 2 * yi, 2 * zi);
    for a in 0..2isize {
        for b in 0..2isize {
            f[k] = (l.f(fx - 1, fy + a, fz + b).unwrap_or(lc) - lc) as f64;
            k += 1;
            f[k] = (l.f(fx + a, fy - 1, fz + b).unwrap_or(lc) - lc) as f64;
            k += 1;
            f[k] = (l.f(fx + a, fy + b, fz - 1).unwrap_or(lc) - lc) as f64;
            k += 1;
        }
    }
    if TEND.with(|t| *t) {
        for a in 0..3 {
            let mut e = [0isize; 3];
            e[a] = 1;
            let pp = l.s(0, xi + e[0], yi + e[1], zi + e[2]).unwrap_or(lc);
            let pm = l.s(0, xi - e[0], yi - e[1], zi - e[2]).unwrap_or(lc);
            f[k] = -tendency(pm, lc, pp) as f64;
            k += 1;
        }
    }
    let _ = k;
    f
}
thread_local! { static FITNOW: std::cell::RefCell<bool> = const { std::cell::RefCell::new(false) }; static LVL: std::cell::RefCell<usize> = const { std::cell::RefCell::new(0) }; }
static SAVED: std::sync::Mutex<Vec<Vec<[f64; NF]>>> = std::sync::Mutex::new(Vec::new());
static W: std::sync::Mutex<Vec<[f64; NF]>> = std::sync::Mutex::new(Vec::new());
fn fit(l: &Lvl) {
    let h = l.h;
    let iters: usize = std::env::var("IRLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let mut w = vec![[0f64; NF]; 8];
    for it in 0..=iters {
        let mut ata = vec![[[0f64; NF]; NF]; 8];
        let mut atb = vec![[0f64; NF]; 8];
        for z in 0..h[2] {
            for y in 0..h[1] {
                for x in 0..h[0] {
                    if !(2 * x + 1 < l.nf[0] && 2 * y + 1 < l.nf[1] && 2 * z + 1 < l.nf[2]) {
                        continue;
                    }
                    let f = feats(l, x, y, z);
                    if f.iter().all(|&v| v == 0.0) {
                        continue;
                    }
                    let p = (z * h[1] + y) * h[0] + x;
                    for s in 1..8 {
                        let c = l.sub[s * vol(h) + p] as f64;
                        let wt = if it == 0 {
                            1.0
                        } else {
                            let pr: f64 = f.iter().zip(&w[s]).map(|(a, b)| a * b).sum();
                            1.0 / (c - pr).abs().max(1.0)
                        };
                        for i in 0..NF {
                            atb[s][i] += wt * f[i] * c;
                            for j in 0..NF {
                                ata[s][i][j] += wt * f[i] * f[j];
                            }
                        }
                    }
                }
            }
        }
        for s in 1..8 {
            let mut a = ata[s].clone();
            let mut b = atb[s];
            for i in 0..NF {
                a[i][i] += 1e-3 * (1.0 + a[i][i]);
            }
            for i in 0..NF {
                let piv = a[i][i];
                for j in i + 1..NF {
                    let m = a[j][i] / piv;
                    for k in i..NF {
                        a[j][k] -= m * a[i][k];
                    }
                    b[j] -= m * b[i];
                }
            }
            for i in (0..NF).rev() {
                let mut acc = b[i];
                for k in i + 1..NF {
                    acc -= a[i][k] * w[s][k];
                }
                w[s][i] = acc / a[i][i];
            }
        }
    }
    if std::env::var("PW").is_ok() {
        for s in 1..8 {
            println!(
                "s{s}: L27 {:?}\n     faces(x,y,z)x4 {:?}",
                w[s][..26]
                    .iter()
                    .map(|v| (v * 100.0).round() as i32)
                    .collect::<Vec<_>>(),
                w[s][26..]
                    .iter()
                    .map(|v| (v * 100.0).round() as i32)
                    .collect::<Vec<_>>()
            );
        }
    }
    *W.lock().unwrap() = w;
}

const NM: usize = 17;
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Vec<f64> {
    let n = b.len();
    for i in 0..n {
        a[i][i] += 1e-6 * (1.0 + a[i][i]);
    }
    for i in 0..n {
        let piv = a[i][i];
        for j in i + 1..n {
            let m = a[j][i] / piv;
            for k in i..n {
                a[j][k] -= m * a[i][k];
            }
            b[j] -= m * b[i];
        }
    }
    let mut w = vec![0.0; n];
    for i in (0..n).rev() {
        let mut acc = b[i];
        for k in i + 1..n {
            acc -= a[i][k] * w[k];
        }
        w[i] = acc / a[i][i];
    }
    w
}
/// Variant 10: LS prediction (all subbands), LS-fitted magnitude context.
fn level_cost10(l: &Lvl) -> f64 {
    if let Ok(wf) = std::env::var("WFILE") {
        let w: Vec<Vec<f64>> = serde_json::from_str(&std::fs::read_to_string(wf).unwrap()).unwrap();
        let mut ww = vec![[0f64; NF]; 8];
        for s in 1..8 {
            for i in 0..NF {
                ww[s][i] = (w[s][i] * 256.0).round() / 256.0;
            }
        }
        *W.lock().unwrap() = ww;
    } else {
        fit(l);
    }
    let wts = W.lock().unwrap().clone();
    let h = l.h;
    let hn = vol(h);
    let full = |x: usize, y: usize, z: usize| {
        2 * x + 1 < l.nf[0] && 2 * y + 1 < l.nf[1] && 2 * z + 1 < l.nf[2]
    };
    // pass A: residuals and per-cell info
    let mut res = vec![0i32; 8 * hn];
    let mut predm = vec![0i32; 8 * hn];
    let mut fa = vec![0u32; hn];
    let mut rng = vec![0u32; hn];
    let mut isfull = vec![false; hn];
    let blend = std::env::var("BLEND").is_ok();
    let mut err1 = vec![0i32; 8 * hn];
    let mut err2 = vec![0i32; 8 * hn];
    for z in 0..h[2] {
        for y in 0..h[1] {
            for x in 0..h[0] {
                let p = (z * h[1] + y) * h[0] + x;
                if !full(x, y, z) {
                    continue;
                }
                isfull[p] = true;
                let f = feats(l, x, y, z);
                fa[p] = (f[26..38].iter().map(|v| v.abs()).sum::<f64>() / 4.0) as u32;
                rng[p] = (f[..26].iter().map(|v| v.abs()).fold(0.0, f64::max)) as u32;
                for s in 1..8 {
                    let p1 =
                        (f.iter().zip(&wts[s]).map(|(a, b)| a * b).sum::<f64>()).round() as i32;
                    let pred = if blend {
                        let p2 = if s == 1 || s == 2 || s == 4 {
                            f[38 + s.trailing_zeros() as usize] as i32
                        } else {
                            0
                        };
                        let ne = |e: &Vec<i32>| -> f64 {
                            let mut t = 1.0;
                            if x > 0 {
                                t += e[s * hn + p - 1] as f64;
                            }
                            if y > 0 {
                                t += e[s * hn + p - h[0]] as f64;
                            }
                            if z > 0 {
                                t += e[s * hn + p - h[0] * h[1]] as f64;
                            }
                            t
                        };
                        let (e1, e2) = (ne(&err1), ne(&err2));
                        let (w1, w2) = (1.0 / (e1 * e1), 1.0 / (e2 * e2));
                        let c = l.sub[s * hn + p];
                        err1[s * hn + p] = (c - p1).abs();
                        err2[s * hn + p] = (c - p2).abs();
                        ((p1 as f64 * w1 + p2 as f64 * w2) / (w1 + w2)).round() as i32
                    } else {
                        p1
                    };
                    res[s * hn + p] = l.sub[s * hn + p] - pred;
                    predm[s * hn + p] = pred.unsigned_abs() as i32;
                }
            }
        }
    }
    let order = [4usize, 2, 6, 1, 3, 5, 7];
    let cellm = |p: usize| -> f64 {
        (1..8)
            .map(|s| res[s * hn + p].unsigned_abs() as f64)
            .sum::<f64>()
            / 7.0
    };
    let mfeat = |x: usize, y: usize, z: usize, s: usize, k: usize| -> [f64; NM] {
        let p = (z * h[1] + y) * h[0] + x;
        let r = |q: usize| res[s * hn + q].unsigned_abs() as f64;
        let (l1, u1, b1) = (
            if x > 0 { p - 1 } else { usize::MAX },
            if y > 0 { p - h[0] } else { usize::MAX },
            if z > 0 { p - h[0] * h[1] } else { usize::MAX },
        );
        let g = |q: usize, f: &dyn Fn(usize) -> f64| if q == usize::MAX { 0.0 } else { f(q) };
        let mut cross = 0.0;
        for &s2 in &order[..k] {
            cross += l.sub[s2 * hn + p].unsigned_abs() as f64;
        }
        if k > 0 {
            cross /= k as f64;
        }
        let mut crossr = 0.0;
        for &s2 in &order[..k] {
            crossr += res[s2 * hn + p].unsigned_abs() as f64;
        }
        if k > 0 {
            crossr /= k as f64;
        }
        let ul = if x > 0 && y > 0 {
            p - h[0] - 1
        } else {
            usize::MAX
        };
        let ur = if x + 1 < h[0] && y > 0 {
            p - h[0] + 1
        } else {
            usize::MAX
        };
        let l2 = if x > 1 { p - 2 } else { usize::MAX };
        let u2 = if y > 1 { p - 2 * h[0] } else { usize::MAX };
        let lc = l.sub[p] as f64;
        [
            g(l1, &r),
            g(u1, &r),
            g(b1, &r),
            g(l1, &cellm),
            g(u1, &cellm),
            g(b1, &cellm),
            cross,
            predm[s * hn + p] as f64,
            rng[p] as f64,
            fa[p] as f64,
            1.0,
            crossr,
            g(ul, &cellm),
            g(ur, &cellm),
            g(l2, &cellm),
            g(u2, &cellm),
            lc,
        ]
    };
    // pass B: fit magnitude model per subband
    let mut mw = vec![vec![0.0; NM]; 8];
    for (k, &s) in order.iter().enumerate() {
        let mut a = vec![vec![0.0; NM]; NM];
        let mut b = vec![0.0; NM];
        for z in 0..h[2] {
            for y in 0..h[1] {
                for x in 0..h[0] {
                    let p = (z * h[1] + y) * h[0] + x;
                    if !isfull[p] {
                        continue;
                    }
                    let f = mfeat(x, y, z, s, k);
                    let t = res[s * hn + p].unsigned_abs() as f64;
                    for i in 0..NM {
                        b[i] += f[i] * t;
                        for j in 0..NM {
                            a[i][j] += f[i] * f[j];
                        }
                    }
                }
            }
        }
        mw[s] = solve(a, b);
    }
    // pass C: cost
    let mut coders: Vec<Coder> = (0..8).map(|_| Coder::new(512, TOK)).collect();
    let mut flag = Coder::new(64, 2);
    let mut sgc = Coder::new(8 * 64, 2);
    let mut edge_bits = 0.0;
    let mut zf = vec![0u8; hn];
    let mut pooled = Coder::new(512, TOK);
    let mut hist = vec![0u64; 512 * TOK];
    let mut emu = vec![0f64; 512];
    let mut bycls = [0f64; 8];
    let mut ncls = [0u64; 8];
    for z in 0..h[2] {
        for y in 0..h[1] {
            for x in 0..h[0] {
                let p = (z * h[1] + y) * h[0] + x;
                let c: [i32; 8] = std::array::from_fn(|s| l.sub[s * hn + p]);
                if !isfull[p] {
                    for s in 1..8 {
                        edge_bits += 2.0 + 2.0 * (c[s].unsigned_abs() as f64 + 1.0).log2();
                    }
                    continue;
                }
                let lc = c[0];
                let lctx = if lc == 0 {
                    (rng[p] != 0) as usize
                } else {
                    2 + (rng[p] > 2) as usize + (rng[p] > 8) as usize + 2 * (rng[p] > 32) as usize
                };
                let all_zero = c[1..].iter().all(|&v| v == 0);
                let nzf = zf[p.saturating_sub(1)] as usize * (x > 0) as usize
                    + if y > 0 { zf[p - h[0]] as usize } else { 0 }
                    + if z > 0 {
                        zf[p - h[0] * h[1]] as usize
                    } else {
                        0
                    };
                flag.code(nzf * 8 + lctx, all_zero as usize);
                zf[p] = (!all_zero) as u8;
                if all_zero {
                    continue;
                }
                for (k, &s) in order.iter().enumerate() {
                    let f = mfeat(x, y, z, s, k);
                    let e: f64 = f
                        .iter()
                        .zip(&mw[s])
                        .map(|(a, b)| a * b)
                        .sum::<f64>()
                        .max(0.0);
                    let ctx = q((e * 4.0) as u32, 40) * 8 + lctx;
                    let r = res[s * hn + p];
                    let b0 = coders[s].bits;
                    coders[s].value(ctx, r);
                    bycls[lctx] += coders[s].bits - b0;
                    ncls[lctx] += 1;
                    pooled.code(ctx, token(r.unsigned_abs()).0);
                    pooled.bits += (token(r.unsigned_abs()).1 + (r != 0) as u32) as f64;
                    pooled.raw += (token(r.unsigned_abs()).1 + (r != 0) as u32) as f64;
                    {
                        let t = token(r.unsigned_abs()).0;
                        let ph = POOL.with(|_| ());
                        let _ = ph;
                        hist[ctx * TOK + t] += 1;
                        emu[ctx] += e;
                    }
                    if r != 0 {
                        let pr = c[s] - r;
                        let sc = (pr.signum() + 1) as usize * 3 + (c[4].signum() + 1) as usize;
                        sgc.code(sc * 8 + s, (r > 0) as usize);
                        sgc.bits -= 1.0;
                    }
                }
            }
        }
    }
    {
        // static: empirical per ctx (self-trained), parametric geometric with mean = emu/n
        let mut emp = 0.0;
        let mut par = 0.0;
        let mut rawb = 0.0;
        for ctx in 0..512 {
            let hh = &hist[ctx * TOK..(ctx + 1) * TOK];
            let n: u64 = hh.iter().sum();
            if n == 0 {
                continue;
            }
            for &c in hh {
                if c > 0 {
                    emp -= c as f64 * (c as f64 / n as f64).log2();
                }
            }
            // parametric: geometric on m with mean mu fitted = mean of m in ctx (use tokens' approx), here from E estimate
            let mu = (emu[ctx] / n as f64).max(0.01);
            let th = mu / (1.0 + mu);
            let mut t = vec![0.0f64; TOK];
            let mut m = 0u32;
            let mut pm = 1.0 - th;
            while m < 1 << 20 {
                t[token(m).0] += pm;
                m += 1;
                pm *= th;
                if pm < 1e-12 {
                    break;
                }
            }
            let lq = quantise(&t);
            for (i, &c) in hh.iter().enumerate() {
                par += c as f64 * lq[i];
            }
            let _ = &mut rawb;
        }
        let raw = pooled.raw;
        println!(
            "   by lctx bytes {:?} counts {:?} flag {:.0}",
            bycls.map(|b| (b / 8.0) as u64),
            ncls,
            flag.bytes()
        );
        if let Ok(dir) = std::env::var("DUMP") {
            let lv = LVL.with(|f| *f.borrow());
            let name = NAME.with(|n| n.borrow().clone());
            let bytes: Vec<u8> = hist
                .iter()
                .flat_map(|v| (*v as u32).to_le_bytes())
                .collect();
            std::fs::write(format!("{dir}/{name}-L{lv}.hist"), bytes).unwrap();
            std::fs::write(format!("{dir}/{name}-L{lv}.raw"), format!("{}", raw)).unwrap();
        }
        println!(
            "   pooled adaptive {:.0} static-emp {:.0} static-param {:.0} (bytes, tokens+raw)",
            pooled.bytes(),
            (emp + raw) / 8.0,
            (par + raw) / 8.0
        );
    }
    if std::env::var("SUB").is_ok() {
        println!(
            "   mw {:?}",
            mw[1..]
                .iter()
                .map(|w| w
                    .iter()
                    .map(|v| (v * 100.0).round() as i32)
                    .collect::<Vec<_>>())
                .collect::<Vec<_>>()
        );
    }
    coders.iter().map(|c| c.bytes()).sum::<f64>() + flag.bytes() + edge_bits / 8.0 + sgc.bytes()
}

fn level_cost(l: &Lvl, variant: u32) -> f64 {
    if variant == 10 {
        let r = level_cost10(l);
        LVL.with(|f| *f.borrow_mut() += 1);
        return r;
    }
    let once = std::env::var("FITONCE").is_ok();
    if variant >= 7 && (!once || FITNOW.with(|f| *f.borrow())) {
        fit(l);
        if once {
            let w = W.lock().unwrap().clone();
            SAVED.lock().unwrap().push(w);
        }
    }
    if once && !FITNOW.with(|f| *f.borrow()) {
        let sv = SAVED.lock().unwrap();
        let i = LVL.with(|f| *f.borrow());
        *W.lock().unwrap() = sv[i.min(sv.len() - 1)].clone();
    }
    LVL.with(|f| *f.borrow_mut() += 1);
    let wts = W.lock().unwrap().clone();
    let h = l.h;
    let mut coders: Vec<Coder> = (0..8).map(|_| Coder::new(512, TOK)).collect();
    let mut flag = Coder::new(64, 2);
    let mut sgc = Coder::new(8 * 64, 2);
    let mut res = vec![0i32; 8 * vol(h)]; // residual magnitudes for context
    let mut zf = vec![0u8; vol(h)];
    let full = |x: usize, y: usize, z: usize| {
        2 * x + 1 < l.nf[0] && 2 * y + 1 < l.nf[1] && 2 * z + 1 < l.nf[2]
    };
    let mut edge_bits = 0.0;
    for z in 0..h[2] {
        for y in 0..h[1] {
            for x in 0..h[0] {
                let p = (z * h[1] + y) * h[0] + x;
                let (xi, yi, zi) = (x as isize, y as isize, z as isize);
                let brick = ((z / 32) * 1000 + y / 32) * 1000 + x / 32;
                for c in coders.iter_mut() {
                    c.brick = brick;
                }
                flag.brick = brick;
                sgc.brick = brick;
                let c: [i32; 8] = std::array::from_fn(|s| l.sub[s * vol(h) + p]);
                if !full(x, y, z) {
                    // rough: order-0 cost
                    for s in 1..8 {
                        edge_bits += 2.0 + 2.0 * (c[s].unsigned_abs() as f64 + 1.0).log2();
                    }
                    continue;
                }
                let lc = c[0];
                let lb = |dx: isize, dy: isize, dz: isize| l.s(0, xi + dx, yi + dy, zi + dz);
                let mut lo = lc;
                let mut hi = lc;
                for (dx, dy, dz) in [
                    (1, 0, 0),
                    (-1, 0, 0),
                    (0, 1, 0),
                    (0, -1, 0),
                    (0, 0, 1),
                    (0, 0, -1),
                ] {
                    if let Some(w) = lb(dx, dy, dz) {
                        lo = lo.min(w);
                        hi = hi.max(w);
                    }
                }
                let range = (hi - lo) as u32;
                // extrapolated cell from causal full-res neighbours
                let (fx, fy, fz) = (2 * xi, 2 * yi, 2 * zi);
                let mut pc = [0i32; 8];
                for i in 0..8 {
                    let (dx, dy, dz) = ((i & 1) as isize, (i >> 1 & 1) as isize, (i >> 2) as isize);
                    let get = |ddx: isize, ddy: isize, ddz: isize, pc: &[i32; 8]| -> Option<i32> {
                        let (ex, ey, ez) = (dx + ddx, dy + ddy, dz + ddz);
                        if ex >= 0 && ey >= 0 && ez >= 0 {
                            let j = (ex + 2 * ey + 4 * ez) as usize;
                            if j < i {
                                return Some(pc[j]);
                            }
                            return None;
                        }
                        l.f(fx + ex, fy + ey, fz + ez)
                    };
                    let a = get(-1, 0, 0, &pc);
                    let b = get(0, -1, 0, &pc);
                    let cz = get(0, 0, -1, &pc);
                    let a0 = a.or(b).or(cz).unwrap_or(lc);
                    let b0 = b.unwrap_or(a0);
                    let c0 = cz.unwrap_or(a0);
                    let ab = get(-1, -1, 0, &pc).unwrap_or(a0);
                    let ac = get(-1, 0, -1, &pc).unwrap_or(a0);
                    let bc = get(0, -1, -1, &pc).unwrap_or(b0);
                    let abc = get(-1, -1, -1, &pc).unwrap_or(ab);
                    let p3 = a0 + b0 + c0 - ab - ac - bc + abc;
                    pc[i] = p3.clamp(a0.min(b0).min(c0), a0.max(b0).max(c0));
                }
                let pcoef = fwd_cell(pc);
                // tendency
                let tend = |s: usize| -> i32 {
                    let a = s.trailing_zeros() as usize; // only for 1,2,4
                    let mut e = [0isize; 3];
                    e[a] = 1;
                    let pp = lb(e[0], e[1], e[2]).unwrap_or(lc);
                    let pm = lb(-e[0], -e[1], -e[2]).unwrap_or(lc);
                    -tendency(pm, lc, pp)
                };
                let all_zero = c[1..].iter().all(|&v| v == 0);
                if variant >= 3 {
                    let nzf = zf[p.saturating_sub(1)] as usize * (x > 0) as usize
                        + if y > 0 { zf[p - h[0]] as usize } else { 0 }
                        + if z > 0 {
                            zf[p - h[0] * h[1]] as usize
                        } else {
                            0
                        };
                    let fctx = nzf * 8
                        + if lc == 0 {
                            (hi != 0) as usize
                        } else {
                            2 + (range > 2) as usize
                                + (range > 8) as usize
                                + 2 * (range > 32) as usize
                        };
                    flag.code(fctx, all_zero as usize);
                    zf[p] = (!all_zero) as u8;
                    if all_zero {
                        continue;
                    }
                }
                let mut cross = 0u32;
                for (k, s) in [4usize, 2, 6, 1, 3, 5, 7].into_iter().enumerate() {
                    let pred = match variant {
                        1 | 3 => {
                            if s == 1 || s == 2 || s == 4 {
                                tend(s)
                            } else {
                                0
                            }
                        }
                        2 => pcoef[s],
                        7 => {
                            let f = feats(l, x, y, z);
                            (f.iter().zip(&wts[s]).map(|(a, b)| a * b).sum::<f64>()).round() as i32
                        }
                        8 => {
                            if s == 1 || s == 2 || s == 4 {
                                tend(s)
                            } else {
                                let f = feats(l, x, y, z);
                                (f.iter().zip(&wts[s]).map(|(a, b)| a * b).sum::<f64>()).round()
                                    as i32
                            }
                        }
                        4 | 6 => {
                            if s == 1 || s == 2 || s == 4 {
                                tend(s)
                            } else {
                                pcoef[s] / 2
                            }
                        }
                        _ => {
                            if s == 1 || s == 2 || s == 4 {
                                tend(s)
                            } else {
                                0
                            }
                        }
                    };
                    let r = c[s] - pred;
                    let nb = |dx: isize, dy: isize, dz: isize| -> u32 {
                        let (a, b, cc) = (xi + dx, yi + dy, zi + dz);
                        if a < 0 || b < 0 || cc < 0 || a as usize >= h[0] || b as usize >= h[1] {
                            return 0;
                        }
                        res[s * vol(h) + (cc as usize * h[1] + b as usize) * h[0] + a as usize]
                            as u32
                    };
                    let act = 2 * (nb(-1, 0, 0) + nb(0, -1, 0) + nb(0, 0, -1))
                        + if s == 1 || s == 2 || s == 4 {
                            pred.unsigned_abs() * 2
                        } else {
                            0
                        }
                        + if variant >= 5 {
                            pcoef[s].unsigned_abs()
                        } else {
                            0
                        }
                        + 2 * cross / (k.max(1) as u32);
                    let lctx = if lc == 0 {
                        (hi != 0) as usize
                    } else {
                        2 + (range > 2) as usize + (range > 8) as usize + 2 * (range > 32) as usize
                    };
                    let ctx = q(act / 2, 16) * 8 + lctx;
                    coders[s].value(ctx, r);
                    if variant >= 6 && r != 0 {
                        let sc =
                            (pcoef[s].signum() + 1) as usize * 3 + (c[4].signum() + 1) as usize;
                        sgc.code(sc * 8 + s, (r > 0) as usize);
                        sgc.bits -= 1.0;
                    }
                    res[s * vol(h) + p] = r.unsigned_abs() as i32;
                    cross += c[s].unsigned_abs();
                }
            }
        }
    }
    let per: Vec<u64> = coders.iter().map(|c| c.bytes() as u64).collect();
    if std::env::var("SUB").is_ok() {
        println!(
            "    per subband {:?} flag {:.0} edge {:.0} sign {:.0}",
            &per[1..],
            flag.bytes(),
            edge_bits / 8.0,
            sgc.bytes()
        );
    }
    if std::env::var("STATIC").is_ok() {
        let b = BOOK.get_or_init(book);
        let per: Vec<u64> = coders.iter().map(|c| c.static_bytes(b) as u64).collect();
        if std::env::var("SUB").is_ok() {
            println!(
                "    static per subband {:?} flag {:.0} sign {:.0}",
                &per[1..],
                flag.static_bytes(b),
                sgc.static_bytes(b)
            );
        }
        return coders.iter().map(|c| c.static_bytes(b)).sum::<f64>()
            + flag.static_bytes(b)
            + edge_bits / 8.0
            + sgc.static_bytes(b);
    }
    coders.iter().map(|c| c.bytes()).sum::<f64>() + flag.bytes() + edge_bits / 8.0 + sgc.bytes()
}

fn coarse_cost(b: &[i32], n: [usize; 3]) -> f64 {
    let mut c = Coder::new(16, TOK);
    let at = |x: isize, y: isize, z: isize| -> Option<i32> {
        if x < 0 || y < 0 || z < 0 {
            None
        } else {
            Some(b[(z as usize * n[1] + y as usize) * n[0] + x as usize])
        }
    };
    for z in 0..n[2] as isize {
        for y in 0..n[1] as isize {
            for x in 0..n[0] as isize {
                let v = at(x, y, z).unwrap();
                let a = at(x - 1, y, z);
                let bb = at(x, y - 1, z);
                let cz = at(x, y, z - 1);
                let a0 = a.or(bb).or(cz).unwrap_or(0);
                let b0 = bb.unwrap_or(a0);
                let c0 = cz.unwrap_or(a0);
                let ab = at(x - 1, y - 1, z).unwrap_or(a0);
                let ac = at(x - 1, y, z - 1).unwrap_or(a0);
                let bc = at(x, y - 1, z - 1).unwrap_or(b0);
                let abc = at(x - 1, y - 1, z - 1).unwrap_or(ab);
                let p3 = a0 + b0 + c0 - ab - ac - bc + abc;
                let pred = p3.clamp(a0.min(b0).min(c0), a0.max(b0).max(c0));
                let act =
                    (a0 - ab).unsigned_abs() + (b0 - ab).unsigned_abs() + (c0 - ac).unsigned_abs();
                c.value(q(act, 16), v - pred);
            }
        }
    }
    c.bytes()
}

fn train_main(path: &str) {
    let cur: Option<Vec<Vec<f64>>> = std::fs::read_to_string(path)
        .ok()
        .map(|t| serde_json::from_str(&t).unwrap());
    let mut ata = vec![vec![vec![0f64; NF]; NF]; 8];
    let mut atb = vec![vec![0f64; NF]; 8];
    for f in nifti::shared_volumes() {
        let v = nifti::read_nifti(&f).unwrap();
        let d = v.dims().to_array();
        let vals: Vec<i32> = match v.voxel() {
            volstream_volume::VoxelType::U8 => v.data().iter().map(|&b| b as i32).collect(),
            _ => v
                .data()
                .chunks_exact(2)
                .map(|c| i16::from_le_bytes([c[0], c[1]]) as i32)
                .collect(),
        };
        let levels = volstream_codec::default_levels(v.dims());
        let mut curb = vals;
        let mut n = d;
        for _ in 0..levels {
            let h = n.map(|x: usize| x.div_ceil(2));
            let mut out = vec![0; 8 * vol(h)];
            forward_cycle(&curb, n, &mut out);
            let l = Lvl {
                fine: &curb,
                nf: n,
                h,
                sub: &out,
            };
            for z in 0..h[2] {
                for y in 0..h[1] {
                    for x in 0..h[0] {
                        if !(2 * x + 1 < l.nf[0] && 2 * y + 1 < l.nf[1] && 2 * z + 1 < l.nf[2]) {
                            continue;
                        }
                        let fe = feats(&l, x, y, z);
                        if fe.iter().all(|&v| v == 0.0) {
                            continue;
                        }
                        let p = (z * h[1] + y) * h[0] + x;
                        for s in 1..8 {
                            let c = l.sub[s * vol(h) + p] as f64;
                            let wt = match &cur {
                                None => 1.0,
                                Some(w) => {
                                    let pr: f64 = fe.iter().zip(&w[s]).map(|(a, b)| a * b).sum();
                                    1.0 / (c - pr).abs().max(1.0)
                                }
                            };
                            for i in 0..NF {
                                atb[s][i] += wt * fe[i] * c;
                                for j in 0..NF {
                                    ata[s][i][j] += wt * fe[i] * fe[j];
                                }
                            }
                        }
                    }
                }
            }
            curb = out[..vol(h)].to_vec();
            n = h;
        }
    }
    let mut w = vec![vec![0f64; NF]; 8];
    for s in 1..8 {
        w[s] = solve(ata[s].clone(), atb[s].clone());
    }
    std::fs::write(path, serde_json::to_string(&w).unwrap()).unwrap();
    for s in 1..8 {
        println!(
            "{:?}",
            w[s].iter()
                .map(|v| (v * 256.0).round() as i32)
                .collect::<Vec<_>>()
        );
    }
}

fn main() {
    if let Ok(p) = std::env::var("TRAIN") {
        return train_main(&p);
    }
    let variant: u32 = std::env::var("V")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let mut files = nifti::shared_volumes();
    if let Ok(n) = std::env::var("FITONCE") {
        files.sort_by_key(|f| !f.to_string_lossy().contains(&n));
    }
    for (fi, f) in files.into_iter().enumerate() {
        FITNOW.with(|x| *x.borrow_mut() = fi == 0);
        LVL.with(|x| *x.borrow_mut() = 0);
        NAME.with(|n| {
            *n.borrow_mut() = f
                .file_name()
                .unwrap()
                .to_string_lossy()
                .split('_')
                .take(2)
                .collect::<Vec<_>>()
                .join("_")
        });
        let v = nifti::read_nifti(&f).unwrap();
        let d = v.dims().to_array();
        let vals: Vec<i32> = match v.voxel() {
            volstream_volume::VoxelType::U8 => v.data().iter().map(|&b| b as i32).collect(),
            _ => v
                .data()
                .chunks_exact(2)
                .map(|c| i16::from_le_bytes([c[0], c[1]]) as i32)
                .collect(),
        };
        let levels = std::env::var("LEVELS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(volstream_codec::default_levels(v.dims()));
        let mut cur = vals;
        let mut n = d;
        let mut total = 0.0;
        let mut parts = Vec::new();
        for _ in 0..levels {
            let h = n.map(|x: usize| x.div_ceil(2));
            let mut out = vec![0; 8 * vol(h)];
            forward_cycle(&cur, n, &mut out);
            let c = level_cost(
                &Lvl {
                    fine: &cur,
                    nf: n,
                    h,
                    sub: &out,
                },
                variant,
            );
            parts.push(c as u64);
            total += c;
            cur = out[..vol(h)].to_vec();
            n = h;
        }
        STATS.with(|s| {
            let s = s.borrow();
            println!(
                "   token {:.0} raw {:.0} sign {:.0} by token {:?}",
                s[0] / 8.0,
                s[1] / 8.0,
                s[2] / 8.0,
                s[3..].iter().map(|x| (x / 8.0) as u64).collect::<Vec<_>>()
            );
        });
        STATS.with(|s| *s.borrow_mut() = [0.0; 24]);
        let cc = coarse_cost(&cur, n);
        total += cc;
        println!(
            "{:<50} levels {:?} coarse {:.0} total {:.0} ratio {:.3}",
            f.file_name().unwrap().to_string_lossy(),
            parts,
            cc,
            total,
            v.data().len() as f64 / total
        );
    }
}
