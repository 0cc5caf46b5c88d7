//! Lab: entropy estimates of context models on the Haar pyramid.
#[path = "../../store/tests/common/nifti.rs"]
mod nifti;

use volstream_codec::transform::forward_cycle;

fn vol(n: [usize; 3]) -> usize {
    n[0] * n[1] * n[2]
}

/// Adaptive multi-context cost estimator.
struct Coder {
    cls: usize,
    by_cls: [f64; 3],
    k: usize,
    counts: Vec<u32>,
    totals: Vec<u32>,
    bits: f64,
    raw: f64,
}
impl Coder {
    fn new(ctx: usize, k: usize) -> Self {
        Coder {
            cls: 0,
            by_cls: [0.0; 3],
            k,
            counts: vec![0; ctx * k],
            totals: vec![0; ctx],
            bits: 0.0,
            raw: 0.0,
        }
    }
    fn code(&mut self, ctx: usize, sym: usize) {
        let c = self.counts[ctx * self.k + sym] as f64;
        let t = self.totals[ctx] as f64;
        // KT-ish with small prior
        let p = (c + 0.4) / (t + 0.4 * self.k as f64);
        self.bits -= p.log2();
        self.by_cls[self.cls] -= p.log2();
        self.counts[ctx * self.k + sym] += 1;
        self.totals[ctx] += 1;
    }
    /// Value `v` (signed) as token + raw bits + sign.
    fn value(&mut self, ctx: usize, v: i32) {
        let m = v.unsigned_abs();
        let (t, raw) = token(m);
        self.code(ctx, t);
        self.raw += raw as f64;
        self.by_cls[self.cls] += raw as f64;
        if m != 0 {
            self.raw += 1.0;
            self.by_cls[self.cls] += 1.0;
        }
    }
    fn total(&self) -> f64 {
        (self.bits + self.raw) / 8.0
    }
}

const TOK: usize = 40;
fn token(m: u32) -> (usize, u32) {
    if m < 8 {
        (m as usize, 0)
    } else {
        let e = 31 - m.leading_zeros(); // >= 3
        let t = 8 + (e as usize - 3) * 2 + ((m >> (e - 1)) & 1) as usize;
        (t.min(TOK - 1), e - 1)
    }
}

/// log-ish quantiser of an activity value into 0..n
fn q(a: u32, n: usize) -> usize {
    let v = if a == 0 {
        0
    } else {
        // buckets: 0,1,2,3-4,5-6,7-10,11-14,15-22,...
        let l = 32 - a.leading_zeros(); // bits
        let half = (a >> (l.saturating_sub(2))) & 1;
        (2 * l as usize - 1 + half as usize).min(n - 1)
    };
    v.min(n - 1)
}

struct Band {
    n: [usize; 3],
    v: Vec<i32>,
}
impl Band {
    #[inline]
    fn at(&self, x: isize, y: isize, z: isize) -> Option<i32> {
        if x < 0
            || y < 0
            || z < 0
            || x as usize >= self.n[0]
            || y as usize >= self.n[1]
            || z as usize >= self.n[2]
        {
            None
        } else {
            Some(self.v[(z as usize * self.n[1] + y as usize) * self.n[0] + x as usize])
        }
    }
}

fn coarse_cost(b: &Band, mode: u32) -> f64 {
    coarse_cost_cls(b, mode, None)
}
fn coarse_cost_cls(b: &Band, mode: u32, cls: Option<&Band>) -> f64 {
    let mut c = Coder::new(16, TOK);
    let n = b.n;
    for z in 0..n[2] as isize {
        for y in 0..n[1] as isize {
            for x in 0..n[0] as isize {
                let v = b.at(x, y, z).unwrap();
                let a = b.at(x - 1, y, z);
                let bb = b.at(x, y - 1, z);
                let cz = b.at(x, y, z - 1);
                let pred = match mode {
                    0 => 0,
                    _ => {
                        let a0 = a.or(bb).or(cz).unwrap_or(0);
                        let b0 = bb.unwrap_or(a0);
                        let c0 = cz.unwrap_or(a0);
                        let ab = b.at(x - 1, y - 1, z).unwrap_or(a0);
                        let ac = b.at(x - 1, y, z - 1).unwrap_or(a0);
                        let bc = b.at(x, y - 1, z - 1).unwrap_or(b0);
                        let abc = b.at(x - 1, y - 1, z - 1).unwrap_or(ab);
                        if mode == 1 {
                            // MED in-plane
                            let (aa, bbb, cc) = (a0, b0, ab);
                            if cc >= aa.max(bbb) {
                                aa.min(bbb)
                            } else if cc <= aa.min(bbb) {
                                aa.max(bbb)
                            } else {
                                aa + bbb - cc
                            }
                        } else {
                            let p3 = a0 + b0 + c0 - ab - ac - bc + abc;
                            let lo = a0.min(b0).min(c0);
                            let hi = a0.max(b0).max(c0);
                            p3.clamp(lo, hi)
                        }
                    }
                };
                let act = (a.unwrap_or(0) - b.at(x - 1, y - 1, z).unwrap_or(0)).unsigned_abs()
                    + (bb.unwrap_or(0) - b.at(x - 1, y - 1, z).unwrap_or(0)).unsigned_abs()
                    + (cz.unwrap_or(0) - b.at(x - 1, y, z - 1).unwrap_or(0)).unsigned_abs();
                if let Some(cl) = cls {
                    c.cls = cl.at(x / 2, y / 2, z / 2).unwrap() as usize;
                }
                c.value(q(act, 16), v - pred);
            }
        }
    }
    if cls.is_some() {
        println!("   by class {:?}", c.by_cls.map(|b| (b / 8.0) as u64));
    }
    c.total()
}

fn main() {
    let files = nifti::shared_volumes();
    let mode: u32 = std::env::var("MODE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    for f in files {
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
        if std::env::var("PIX").is_ok() {
            let b = Band {
                n: d,
                v: vals.clone(),
            };
            let cl = classes(&b);
            let cc: Vec<u64> = (0..3)
                .map(|m| coarse_cost_cls(&b, m, Some(&cl)) as u64)
                .collect();
            println!(
                "{} pixel-domain {:?} ratio {:.3}",
                f.display(),
                cc,
                v.data().len() as f64 / cc[2] as f64
            );
            continue;
        }
        *CLS.lock().unwrap() = Some(classes(&Band {
            n: d,
            v: vals.clone(),
        }));
        *BYCLS.lock().unwrap() = [0.0; 3];
        let mut cur = vals;
        let mut n = d;
        let mut outs = Vec::new();
        for _ in 0..levels {
            let h = n.map(|x: usize| x.div_ceil(2));
            let mut out = vec![0; 8 * vol(h)];
            forward_cycle(&cur, n, &mut out);
            cur = out[..vol(h)].to_vec();
            outs.push((n, h, out));
            n = h;
        }
        let coarse = Band { n, v: cur };
        let cc: Vec<f64> = (0..3).map(|m| coarse_cost(&coarse, m)).collect();
        println!(
            "{} L={} coarse {:?} bytes {:?}",
            f.file_name().unwrap().to_string_lossy(),
            levels,
            coarse.n,
            cc.iter().map(|x| *x as u64).collect::<Vec<_>>()
        );
        let mut total = cc[2];
        for (k, (nk, h, out)) in outs.iter().enumerate().rev() {
            let hn = vol(*h);
            let bands: Vec<Band> = (0..8)
                .map(|s| Band {
                    n: *h,
                    v: out[s * hn..(s + 1) * hn].to_vec(),
                })
                .collect();
            let mut lvl = 0.0;
            for s in 1..8 {
                let es: [usize; 3] =
                    std::array::from_fn(|a| if s >> a & 1 == 1 { nk[a] / 2 } else { h[a] });
                let c = detail_cost(&bands, s, es, mode);
                if std::env::var("SUB").is_ok() {
                    println!("    level {} subband {} bytes {:.0}", k + 1, s, c);
                }
                lvl += c;
            }
            println!("  level {} bytes {:.0}", k + 1, lvl);
            total += lvl;
        }
        println!(
            "  level-1 by class {:?}",
            BYCLS.lock().unwrap().map(|b| b as u64)
        );
        let orig = v.data().len() as f64;
        println!("  total {:.0} ratio {:.3}", total, orig / total);
    }
}

fn classes(b: &Band) -> Band {
    let h = b.n.map(|x| x.div_ceil(2));
    let mut v = vec![0i32; vol(h)];
    for z in 0..h[2] {
        for y in 0..h[1] {
            for x in 0..h[0] {
                let mut nz = 0;
                let mut cnt = 0;
                for dz in 0..2 {
                    for dy in 0..2 {
                        for dx in 0..2 {
                            if let Some(w) = b.at(
                                (2 * x + dx) as isize,
                                (2 * y + dy) as isize,
                                (2 * z + dz) as isize,
                            ) {
                                cnt += 1;
                                if w != 0 {
                                    nz += 1;
                                }
                            }
                        }
                    }
                }
                v[(z * h[1] + y) * h[0] + x] = if nz == 0 {
                    0
                } else if nz == cnt {
                    2
                } else {
                    1
                };
            }
        }
    }
    Band { n: h, v }
}
static CLS: std::sync::Mutex<Option<Band>> = std::sync::Mutex::new(None);
static BYCLS: std::sync::Mutex<[f64; 3]> = std::sync::Mutex::new([0.0; 3]);

fn detail_cost(bands: &[Band], s: usize, es: [usize; 3], mode: u32) -> f64 {
    let a = 2 - (s.leading_zeros() as usize - (usize::BITS as usize - 3));
    let a = if s >= 4 {
        2
    } else if s >= 2 {
        1
    } else {
        0
    };
    let _ = a;
    let par = &bands[s - (1 << a)];
    let me = &bands[s];
    let mut c = Coder::new(256, TOK);
    let mut sgc = Coder::new(243, 2);
    let mut e = [0isize; 3];
    e[a] = 1;
    for z in 0..es[2] as isize {
        for y in 0..es[1] as isize {
            for x in 0..es[0] as isize {
                let v = me.at(x, y, z).unwrap();
                let p0 = par.at(x, y, z).unwrap();
                let pp = par.at(x + e[0], y + e[1], z + e[2]).unwrap_or(p0);
                let pm = par.at(x - e[0], y - e[1], z - e[2]).unwrap_or(p0);
                let pred = match mode {
                    0 => 0,
                    5 | 6 | 7 | 8 => -tendency(pm, p0, pp),
                    9 => {
                        if s == 1 || s == 2 || s == 4 {
                            -tendency(pm, p0, pp)
                        } else {
                            0
                        }
                    }
                    _ => (pp - pm) >> 2,
                };
                let l = me.at(x - 1, y, z).unwrap_or(0).unsigned_abs();
                let u = me.at(x, y - 1, z).unwrap_or(0).unsigned_abs();
                let bz = me.at(x, y, z - 1).unwrap_or(0).unsigned_abs();
                let grad = (pp - pm).unsigned_abs();
                let lb = &bands[0];
                let l0 = lb.at(x, y, z).unwrap();
                let mut lo = l0;
                let mut hi = l0;
                for (dx, dy, dz) in [
                    (1, 0, 0),
                    (-1, 0, 0),
                    (0, 1, 0),
                    (0, -1, 0),
                    (0, 0, 1),
                    (0, 0, -1),
                ] {
                    if let Some(w) = lb.at(x + dx, y + dy, z + dz) {
                        lo = lo.min(w);
                        hi = hi.max(w);
                    }
                }
                let range = (hi - lo) as u32;
                let mut cross = 0u32;
                for s2 in 1..s {
                    cross += bands[s2].at(x, y, z).unwrap().unsigned_abs();
                }
                let ncross = (s - 1).max(1) as u32;
                let ctx = match mode {
                    0 => 0,
                    1 => q((2 * (l + u + bz) + grad) / 2, 16),
                    2 => {
                        q((2 * (l + u + bz) + grad) / 2, 16) * 4
                            + match range {
                                0 => 0,
                                1..=2 => 1,
                                3..=8 => 2,
                                _ => 3,
                            }
                    }
                    3 => {
                        q(
                            (2 * (l + u + bz) + grad + range + 2 * cross / ncross) / 2,
                            16,
                        ) * 4
                            + match range {
                                0 => 0,
                                1..=2 => 1,
                                3..=8 => 2,
                                _ => 3,
                            }
                    }
                    7 | 9 => {
                        q((2 * (l + u + bz) + grad + 2 * cross / ncross) / 2, 16) * 4
                            + if l0 == 0 {
                                (hi != 0) as usize
                            } else {
                                2 + (range > 8) as usize
                            }
                    }
                    8 => {
                        q((2 * (l + u + bz) + grad + 2 * cross / ncross) / 2, 16) * 8
                            + if l0 == 0 {
                                (hi != 0) as usize
                            } else {
                                2 + (range > 2) as usize
                                    + (range > 8) as usize
                                    + (range > 32) as usize
                                    + 2 * (l0 > 100) as usize
                            }
                    }
                    6 => {
                        q(
                            (2 * (l + u + bz) + (pred.unsigned_abs()) + 2 * cross / ncross) / 2,
                            16,
                        ) * 4
                            + match hi {
                                0 => 0,
                                _ => (1 + (range > 0) as usize + (range > 8) as usize),
                            }
                    }
                    _ => {
                        q((2 * (l + u + bz) + grad + 2 * cross / ncross) / 2, 16) * 4
                            + match hi {
                                0 => 0,
                                _ => (1 + (range > 0) as usize + (range > 8) as usize),
                            }
                    }
                };
                if let Some(cl) = CLS.lock().unwrap().as_ref() {
                    if cl.n == me.n {
                        c.cls = cl.at(x, y, z).unwrap() as usize;
                    } else {
                        c.cls = 0;
                    }
                }
                let r = v - pred;
                if std::env::var("SIGN").is_ok() && r != 0 {
                    let sg3 = |w: i32| (w.signum() + 1) as usize;
                    let mut sc = 0usize;
                    for s2 in [1usize, 2, 4, 3] {
                        if s2 < s {
                            sc = sc * 3 + sg3(bands[s2].at(x, y, z).unwrap());
                        }
                    }
                    sc = sc * 3 + sg3(pred);
                    sgc.code(sc, (r > 0) as usize);
                    c.raw -= 1.0;
                    c.by_cls[c.cls] -= 1.0;
                }
                c.value(ctx, r);
            }
        }
    }
    if CLS
        .lock()
        .unwrap()
        .as_ref()
        .map(|cl| cl.n == me.n)
        .unwrap_or(false)
    {
        let mut b = BYCLS.lock().unwrap();
        for i in 0..3 {
            b[i] += c.by_cls[i] / 8.0;
        }
    }
    c.total() + sgc.total()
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
