#![allow(clippy::all, unused)]
//! Trains the model constants of codec 2 (`crates/codec/src/ctx_tables.rs`)
//! on volumes, and reports the codec-2 payload size of each.
//!
//! `cargo run -p volstream-codec --release --example ctxtrain [-- OUT.rs] [FILE.nii.gz ...]`
//!
//! Without OUT.rs it only reports sizes and prints `EXT_W`: the extended
//! prediction weights of parameter-2 packets (wide face features and
//! intra-cell terms), fitted on top of the `PRED_W` in force (so that
//! parameter-1 packets keep their meaning). The constants are statistics of
//! the volumes given (initial model frequencies, the magnitude-estimate
//! weights); they make the first symbols of each packet cheaper, and any
//! volume still codes losslessly whatever they are.
#[path = "../../store/tests/common/nifti.rs"]
mod nifti;

use std::cell::RefCell;
use std::rc::Rc;
use volstream_codec::ctx::train::{coarse_stats, detail_stats, Stats};
use volstream_codec::ctx::{
    NB, NE, NF, NG, NL, NM, NSIGN, NW, ORDER, ORDER_POS, PRED_CLASSES, PRED_EDGE, PRED_W,
};
use volstream_codec::transform::forward_cycle;
use volstream_codec::{Geometry, PacketKind};
use volstream_volume::VoxelType;

fn volume(n: [usize; 3]) -> usize {
    n[0] * n[1] * n[2]
}

fn main() {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let out = if args.first().is_some_and(|a| a.ends_with(".rs")) {
        Some(args.remove(0))
    } else {
        None
    };
    let files: Vec<std::path::PathBuf> = if args.is_empty() {
        nifti::shared_volumes()
    } else {
        args.into_iter().map(Into::into).collect()
    };
    let mut stats = Stats::default();
    stats.mag_every = 3;
    // Predictor normal equations (IRLS around the current weights).
    type Ne = (Vec<Vec<f64>>, Vec<f64>);
    let ne: Rc<RefCell<Vec<Ne>>> = Rc::new(RefCell::new(
        (0..7 * PRED_CLASSES)
            .map(|_| (vec![vec![0.0; NF]; NF], vec![0.0; NF]))
            .collect(),
    ));
    // Extended normal equations per class and subband: the residual of
    // the 41-feature prediction on the wide face features and the
    // coefficients coded before it.
    type ExtNe = ([[f64; NE]; NE], [f64; NE]);
    let ext_ne: Rc<RefCell<Vec<ExtNe>>> = Rc::new(RefCell::new(vec![
        ([[0.0; NE]; NE], [0.0; NE]);
        7 * PRED_CLASSES
    ]));
    {
        let ne = ne.clone();
        let ext_ne = ext_ne.clone();
        stats.cell = Some(Box::new(
            move |f: &[f32; NF], wide: &[f32; NW], c: &[i32; 8], ex: &[bool; 8], rng: u32| {
                let mut ne = ne.borrow_mut();
                let class = usize::from(rng > PRED_EDGE);
                let mut ext_ne = ext_ne.borrow_mut();
                for (p, &s) in ORDER.iter().enumerate() {
                    if !ex[s] {
                        continue;
                    }
                    let w = &PRED_W[class][s - 1];
                    let base: f64 = (0..NF)
                        .map(|i| f64::from(w[i]) / 256.0 * f64::from(f[i]))
                        .sum();
                    let t = f64::from(c[s]) - base;
                    let wt = 1.0 / t.abs().max(1.0);
                    let g: Vec<f64> = wide
                        .iter()
                        .map(|&v| f64::from(v))
                        .chain(ORDER[..p].iter().map(|&q| f64::from(c[q])))
                        .collect();
                    let (a, b) = &mut ext_ne[class * 7 + s - 1];
                    for i in 0..g.len() {
                        b[i] += wt * g[i] * t;
                        for j in 0..g.len() {
                            a[i][j] += wt * g[i] * g[j];
                        }
                    }
                }
                for s in 1..8 {
                    if !ex[s] {
                        continue;
                    }
                    let w = &PRED_W[class][s - 1];
                    let pred: f64 = (0..NF)
                        .map(|i| f64::from(w[i]) / 256.0 * f64::from(f[i]))
                        .sum();
                    let t = f64::from(c[s]);
                    let wt = 1.0 / (t - pred).abs().max(1.0);
                    let (a, b) = &mut ne[class * 7 + s - 1];
                    for i in 0..NF {
                        let fi = f64::from(f[i]) * wt;
                        b[i] += fi * t;
                        let row = &mut a[i];
                        for j in 0..NF {
                            row[j] += fi * f64::from(f[j]);
                        }
                    }
                }
            },
        ));
    }
    let mut total = 0usize;
    for f in &files {
        let vol = nifti::read_nifti(f).unwrap();
        let bsz: u32 = std::env::var("BRICK")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(32);
        let extra: u32 = std::env::var("EXTRA_LEVELS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        let l0 = volstream_codec::default_levels(vol.dims());
        let g = Geometry::new(vol.dims(), vol.voxel(), Some(l0 + extra), bsz).unwrap();
        let vals: Vec<i32> = match vol.voxel() {
            VoxelType::U8 => vol.data().iter().map(|&b| i32::from(b)).collect(),
            VoxelType::I16 => vol
                .data()
                .chunks_exact(2)
                .map(|c| i32::from(i16::from_le_bytes([c[0], c[1]])))
                .collect(),
            _ => vol
                .data()
                .chunks_exact(2)
                .map(|c| i32::from(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
        };
        let mut cur = vals;
        let mut n = g.dims.to_array();
        let mut bytes = 0usize;
        for k in 1..=g.levels {
            let h = g.band_dims(k);
            let hn = volume(h);
            let mut outb = vec![0; 8 * hn];
            forward_cycle(&cur, n, &mut outb);
            for key in g
                .keys()
                .into_iter()
                .filter(|k2| k2.kind == PacketKind::Detail && k2.level == k)
            {
                let bx = g.brick_box(&key);
                let e = bx.dims().to_array();
                let odd = g.odd_mask(&key);
                let mut low = Vec::with_capacity(volume(e));
                for z in bx.min[2]..bx.max[2] {
                    for y in bx.min[1]..bx.max[1] {
                        let i = (z * h[1] + y) * h[0];
                        low.extend_from_slice(&outb[i + bx.min[0]..i + bx.max[0]]);
                    }
                }
                let mut coeffs = Vec::new();
                for s in 1..8 {
                    let es = volstream_codec::geometry::subband_extent(e, odd, s);
                    for z in 0..es[2] {
                        for y in 0..es[1] {
                            let i = s * hn
                                + ((bx.min[2] + z) * h[1] + bx.min[1] + y) * h[0]
                                + bx.min[0];
                            coeffs.extend_from_slice(&outb[i..i + es[0]]);
                        }
                    }
                }
                if coeffs.iter().any(|&c| c != 0) {
                    bytes += detail_stats(e, odd, &[&low], &coeffs, &mut stats) + 48;
                } else {
                    bytes += 48;
                }
            }
            cur = outb[..hn].to_vec();
            n = h;
        }
        for key in g
            .keys()
            .into_iter()
            .filter(|k2| k2.kind == PacketKind::Coarse)
        {
            let bx = g.brick_box(&key);
            let e = bx.dims().to_array();
            let mut v = Vec::new();
            for z in bx.min[2]..bx.max[2] {
                for y in bx.min[1]..bx.max[1] {
                    let i = (z * n[1] + y) * n[0];
                    v.extend_from_slice(&cur[i + bx.min[0]..i + bx.max[0]]);
                }
            }
            let cb = coarse_stats(e, 1, &v, &mut stats) + 48;
            if std::env::var("COARSE").is_ok() {
                println!("  coarse packet {:?}: {cb} bytes", e);
            }
            bytes += cb;
        }
        total += bytes;
        println!(
            "{:<52} codec-2 bytes {:>9}  ratio {:.3}",
            f.file_name().unwrap().to_string_lossy(),
            bytes,
            vol.data().len() as f64 / bytes as f64
        );
    }
    println!("total {total}");
    // Empirical (static, whole-set) cost per table, bytes.
    let mut per: std::collections::BTreeMap<(u8, usize), Vec<f64>> = Default::default();
    for (&(t, c, sy), &n) in &stats.counts {
        let v = per.entry((t, c)).or_insert_with(|| vec![0.0; 16]);
        v[sy] += n as f64;
    }
    let mut cost = [0f64; 4];
    for ((t, _), v) in &per {
        let n: f64 = v.iter().sum();
        for &c in v {
            if c > 0.0 {
                cost[*t as usize] -= c * (c / n).log2() / 8.0;
            }
        }
    }
    println!(
        "static cost bytes: tokens {:.0} zero {:.0} sign {:.0} coarse-tokens {:.0}",
        cost[0], cost[1], cost[2], cost[3]
    );
    stats.cell = None;
    let ext_ne = Rc::try_unwrap(ext_ne).ok().expect("one owner").into_inner();
    let mut ext_w = vec![[0i16; NE]; 7 * PRED_CLASSES];
    for (idx, (a, b)) in ext_ne.iter().enumerate() {
        let s = idx % 7 + 1;
        let p = NW + ORDER_POS[s];
        let mut m = vec![0.0; p * p];
        for i in 0..p {
            for j in 0..p {
                m[i * p + j] = a[i][j];
            }
            m[i * p + i] += 1e-3 * (1.0 + a[i][i]) + 1.0;
        }
        let x = volstream_codec::fit::solve(m, b[..p].to_vec()).expect("regularised");
        for j in 0..p {
            ext_w[idx][j] = (x[j] * 256.0).round().clamp(-32768.0, 32767.0) as i16;
        }
    }
    let mut ext_src = format!(
        "/// Extended prediction weights of parameter-2 detail packets (see `ctx::EXT_W`), fitted on top of `PRED_W`\n/// (`cargo run -p volstream-codec --release --example ctxtrain` prints them).\npub const EXT_W: [[[i16; {NE}]; 7]; {PRED_CLASSES}] = [\n"
    );
    for class in ext_w.chunks(7) {
        ext_src.push_str("    [\n");
        for w in class {
            ext_src.push_str(&format!("        {w:?},\n"));
        }
        ext_src.push_str("    ],\n");
    }
    ext_src.push_str("];\n");
    let Some(out) = out else {
        print!("{ext_src}");
        return;
    };

    // Magnitude weights per subband: least squares of 4|r| on the features.
    let mut mag_w: Vec<Vec<u32>> = Vec::new();
    for sb in 1..8 {
        let mut ata = [[0f64; NM]; NM];
        let mut atb = [0f64; NM];
        for (_, f, m) in stats.mags.iter().filter(|(s, _, _)| *s == sb) {
            let t = 4.0 * f64::from(*m);
            // Robust: damp the huge residuals.
            let w = 1.0 / (1.0 + t / 64.0);
            for i in 0..NM {
                atb[i] += w * f64::from(f[i]) * t;
                for j in 0..NM {
                    ata[i][j] += w * f64::from(f[i]) * f64::from(f[j]);
                }
            }
        }
        for (i, row) in ata.iter_mut().enumerate() {
            row[i] += 1e-3 * (1.0 + row[i]);
        }
        let w = solve(ata, atb);
        mag_w.push(
            w.iter()
                .map(|&v| (v * 64.0).round().max(0.0) as u32)
                .collect(),
        );
    }
    stats.cell = None;
    let ne = Rc::try_unwrap(ne).expect("one owner").into_inner();
    let mut pred_w = Vec::new();
    for (a, b) in ne {
        let mut a = a;
        for (i, row) in a.iter_mut().enumerate() {
            row[i] += 1e-3 * (1.0 + row[i]);
        }
        let w = solve_n(a, b);
        pred_w.push(
            w.iter()
                .map(|&v| (v * 256.0).round() as i16)
                .collect::<Vec<_>>(),
        );
    }

    let get = |t: u8, c: usize, s: usize| *stats.counts.get(&(t, c, s)).unwrap_or(&0) as f64;
    let mut src = String::new();
    src.push_str("//! Model constants of codec 2, generated by `cargo run -p volstream-codec --release --example ctxtrain -- crates/codec/src/ctx_tables.rs`.\n//! Part of the codec definition (docs/codec.md section 5): changing them changes the format.\n\n");
    src.push_str(&format!("/// Magnitude-estimate weights (see `ctx::MAG_W`).\npub const MAG_W: [[u32; {NM}]; 7] = {mag_w:?};\n\n"));
    src.push_str(&format!(
        "/// Prediction weights (see `ctx::PRED_W`).\npub const PRED_W: [[[i16; {NF}]; 7]; {PRED_CLASSES}] = [\n"
    ));
    for class in pred_w.chunks(7) {
        src.push_str("    [\n");
        for w in class {
            src.push_str(&format!("        {w:?},\n"));
        }
        src.push_str("    ],\n");
    }
    src.push_str("];\n\n");
    let table = |t: u8, ctxs: usize, src: &mut String, name: &str, doc: &str| {
        src.push_str(&format!(
            "/// {doc}\npub static {name}: [[u16; 16]; {ctxs}] = [\n"
        ));
        for c in 0..ctxs {
            let counts: Vec<f64> = (0..16).map(|s| get(t, c, s)).collect();
            let n: f64 = counts.iter().sum();
            // A prior of half a count per symbol, spread like the neighbours.
            let row: Vec<u16> = counts
                .iter()
                .map(|&v| ((v + 0.5) / (n + 8.0) * 4000.0).round().max(1.0) as u16)
                .collect();
            src.push_str(&format!("    {row:?},\n"));
        }
        src.push_str("];\n\n");
    };
    table(
        0,
        NB * NL * NG,
        &mut src,
        "TOKEN_INIT",
        "Initial token frequencies of detail contexts `bucket * NL + lctx`.",
    );
    table(
        3,
        NB,
        &mut src,
        "COARSE_INIT",
        "Initial token frequencies of coarse contexts (buckets).",
    );
    let bits = |t: u8, ctxs: usize, src: &mut String, name: &str, doc: &str| {
        src.push_str(&format!(
            "/// {doc}\npub static {name}: [[u16; 2]; {ctxs}] = [\n"
        ));
        for c in 0..ctxs {
            let (a, b) = (get(t, c, 0), get(t, c, 1));
            let n = a + b;
            let p0 = ((a + 0.5) / (n + 1.0) * 4000.0).round().clamp(1.0, 3999.0) as u16;
            src.push_str(&format!("    [{p0}, {}],\n", 4000 - p0));
        }
        src.push_str("];\n\n");
    };
    bits(
        1,
        4 * NL,
        &mut src,
        "ZERO_INIT",
        "Initial weights of the zero flags (`[not all zero, all zero]`), context `nz * NL + lctx`.",
    );
    bits(
        2,
        NSIGN,
        &mut src,
        "SIGN_INIT",
        "Initial weights of the detail signs (`[positive, negative]`).",
    );
    src.push('\n');
    src.push_str(&ext_src);
    std::fs::write(&out, src).unwrap();
    println!("wrote {out}; MAG_W {mag_w:?}");
}

/// `a x = b` for the normal equations (row vectors), by the codec's solver.
fn solve_n(a: Vec<Vec<f64>>, b: Vec<f64>) -> Vec<f64> {
    volstream_codec::fit::solve(a.concat(), b).expect("regularised normal equations")
}

/// The same for the magnitude weights.
fn solve(a: [[f64; NM]; NM], b: [f64; NM]) -> [f64; NM] {
    let x =
        volstream_codec::fit::solve(a.concat(), b.to_vec()).expect("regularised normal equations");
    std::array::from_fn(|i| x[i])
}
