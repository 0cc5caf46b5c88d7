//! The entropy coder of codec 2: two interleaved 32-bit rANS states over
//! one stream of 16-bit words, with adaptive 15-bit models.
//!
//! * **Models.** [`Cdf`] is an adaptive distribution over 16 symbols and
//!   [`Bit`] one over two, with probabilities in units of `2^-15`. Every
//!   symbol keeps a frequency of at least 1, so any symbol can be coded
//!   whatever the model has seen. After each symbol the model moves towards
//!   it by a fraction `2^-rate` (see [`Cdf::update`]), exactly as the
//!   decoder does, so both sides stay in step without side information.
//! * **rANS.** State `x` in `[2^16, 2^32)`; a symbol of frequency `f` and
//!   cumulative start `c` is decoded from `x` as `s: c <= x mod 2^15 < c+f`,
//!   `x = f·(x >> 15) + (x mod 2^15) - c`, then one 16-bit word is read
//!   when `x < 2^16`. Symbol `i` of the packet (counting from 0) uses state
//!   `i mod 2`. Raw bits are symbols too: `n <= 15` bits `v` have start
//!   `v·2^(15-n)` and frequency `2^(15-n)`.
//! * **Stream.** The payload is the 16-bit little-endian words: the initial
//!   states (`x0` high word, `x0` low word, `x1` high, `x1` low), then the
//!   renormalisation words in the order the decoder reads them. A stream is
//!   valid only if the decoder consumes every word and ends with both states
//!   at `2^16`, the encoder's initial value.
//!
//! The decoder never reads outside its input: past the end it reads zero
//! words and records the overrun, which [`Decoder::finish`] reports.

/// Probability precision in bits.
pub const PROB_BITS: u32 = 15;
/// The sum of a model's frequencies.
pub const PROB_SCALE: u32 = 1 << PROB_BITS;
const RANS_L: u32 = 1 << 16;

/// An adaptive distribution over 16 symbols.
///
/// Stored as the cumulative "excess" `e[0..=16]` (`e[0] = 0`, `e[16] = E =
/// 2^15 - 16`, non-decreasing); the cumulative frequency of symbol `i` is
/// `e[i] + i`, so every frequency is `e[i+1] - e[i] + 1 >= 1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(C, align(32))]
pub struct Cdf {
    e: [u16; 16],
    count: u8,
    rate: u8,
}

/// `E` of a 16-symbol model.
const TOP16: u16 = (PROB_SCALE - 16) as u16;

/// The lane numbers of a 16-symbol model, as a table (indexing it keeps the
/// loops over the lanes vectorisable).
const LANE: [u16; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15];

/// The adaptation shift after `count` symbols, from the base `rate`:
/// `rate`, `rate + 1` from the 16th symbol on, `rate + 2` from the 48th.
#[inline(always)]
fn shift(rate: u8, count: u8) -> u32 {
    u32::from(rate) + u32::from(count >= 16) + u32::from(count >= 48)
}

impl Cdf {
    /// A model from initial frequencies `f` (16 non-negative weights, scaled
    /// to the excess total) and a base adaptation rate.
    pub fn new(f: &[u32; 16], rate: u8) -> Cdf {
        let sum: u64 = f.iter().map(|&v| u64::from(v)).sum::<u64>().max(1);
        let mut e = [0u16; 16];
        let mut acc = 0u64;
        for i in 1..16 {
            acc += u64::from(f[i - 1]);
            e[i] = ((acc * u64::from(TOP16)) / sum) as u16;
        }
        Cdf { e, count: 0, rate }
    }

    /// A uniform model.
    pub fn uniform(rate: u8) -> Cdf {
        Cdf::new(&[1; 16], rate)
    }

    #[inline(always)]
    fn cum(&self, i: usize) -> u32 {
        if i >= 16 {
            PROB_SCALE
        } else {
            u32::from(self.e[i]) + i as u32
        }
    }

    /// Cumulative start and frequency of symbol `s` (< 16).
    #[inline(always)]
    pub fn range(&self, s: usize) -> (u32, u32) {
        let lo = self.cum(s);
        (lo, self.cum(s + 1) - lo)
    }

    /// The symbol whose range holds `slot` (`< 2^15`): the largest `s`
    /// with `e[s] + s <= slot`, i.e. the number of `s` in `1..16` with
    /// `e[s] + s <= slot` (the cumulative frequencies increase). Counted
    /// without branches: a binary search mispredicts on every other symbol.
    #[inline(always)]
    fn find(&self, slot: u32) -> usize {
        // Over all 16 lanes (lane 0, `e[0] + 0 = 0 <= slot`, counts one
        // too many) in 16-bit arithmetic (`e[i] + i < 2^15`, `slot <
        // 2^15`), so that it compiles to two vector compares and a count.
        let slot = slot as u16;
        let n: u16 = self
            .e
            .iter()
            .zip(LANE)
            .map(|(&e, lane)| u16::from(e + lane <= slot))
            .sum();
        usize::from(n) - 1
    }

    /// Moves the model towards symbol `s`: with `r` from [`shift`] and
    /// `c(v) = (v + 2^r - 1) >> r` (a share rounded up, so that the model
    /// can reach the extremes), every `e[i]` with `i <= s` becomes `e[i] -
    /// c(e[i])` and every `e[i]` with `s < i < 16` becomes `e[i] + c(E -
    /// e[i])`.
    #[inline(always)]
    pub fn update(&mut self, s: usize) {
        let r = shift(self.rate, self.count);
        debug_assert!(r <= 15, "adaptation shift {r}");
        self.count = self.count.saturating_add(1);
        let s = s as u16;
        let round = (1u16 << r) - 1;
        // `x >> r` as the high half of `x · 2^(16 - r)` (exact for 16-bit
        // `x`; no sum below overflows 16 bits: e <= E < 2^15 and round <
        // 2^15), and both
        // moves for every lane with a mask picking one: this compiles to a
        // few 16-bit vector operations, where a shift by a variable count
        // and a per-lane branch were done lane by lane.
        let m = 1u32 << (16 - r);
        let high = |x: u16| ((u32::from(x) * m) >> 16) as u16;
        let e = self.e;
        let mut out = [0u16; 16];
        for i in 0..16 {
            let v = e[i];
            let dn = v - high(v + round);
            let up = v + high(TOP16 - v + round);
            let below = 0u16.wrapping_sub(u16::from(LANE[i] <= s));
            out[i] = (dn & below) | (up & !below);
        }
        self.e = out;
    }
}

/// An adaptive binary model: `p0` is the excess of symbol 0 (`0..=E`, `E =
/// 2^15 - 2`); symbol 0 has frequency `p0 + 1`, symbol 1 `E - p0 + 1`.
/// It adapts like a two-symbol [`Cdf`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Bit {
    p0: u16,
    count: u8,
    rate: u8,
}

const TOP2: u16 = (PROB_SCALE - 2) as u16;

impl Bit {
    /// A model with `P(0)` about `w0 / (w0 + w1)`.
    pub fn new(w0: u32, w1: u32, rate: u8) -> Bit {
        let sum = u64::from(w0) + u64::from(w1);
        let p0 = (u64::from(w0) * u64::from(TOP2))
            .checked_div(sum)
            .unwrap_or(u64::from(TOP2 / 2));
        Bit {
            p0: p0 as u16,
            count: 0,
            rate,
        }
    }

    /// An even model.
    pub fn even(rate: u8) -> Bit {
        Bit::new(1, 1, rate)
    }

    /// Cumulative start and frequency of bit `b`.
    #[inline(always)]
    pub fn range(&self, b: usize) -> (u32, u32) {
        let f0 = u32::from(self.p0) + 1;
        if b == 0 {
            (0, f0)
        } else {
            (f0, PROB_SCALE - f0)
        }
    }

    /// Moves the model towards bit `b`.
    #[inline(always)]
    pub fn update(&mut self, b: usize) {
        let r = shift(self.rate, self.count);
        self.count = self.count.saturating_add(1);
        let v = u32::from(self.p0);
        let round = (1u32 << r) - 1;
        self.p0 = if b == 0 {
            v + ((u32::from(TOP2) - v + round) >> r)
        } else {
            v - ((v + round) >> r)
        } as u16;
    }
}

/// A coded symbol, as the encoder keeps it until the reverse pass.
#[derive(Clone, Copy, Debug)]
struct Sym {
    start: u16,
    freq: u16,
}

/// Collects symbols in decoding order, then writes the rANS stream.
#[derive(Default, Debug)]
pub struct Encoder {
    syms: Vec<Sym>,
}

impl Encoder {
    /// An empty encoder.
    pub fn new() -> Encoder {
        Encoder::default()
    }

    /// Symbols so far.
    pub fn len(&self) -> usize {
        self.syms.len()
    }

    /// True before the first symbol.
    pub fn is_empty(&self) -> bool {
        self.syms.is_empty()
    }

    /// Codes symbol `s` with model `m` and adapts it.
    #[inline(always)]
    pub fn put(&mut self, m: &mut Cdf, s: usize) {
        let (start, freq) = m.range(s);
        self.push(start, freq);
        m.update(s);
    }

    /// Codes bit `b` with model `m` and adapts it.
    #[inline(always)]
    pub fn put_bit(&mut self, m: &mut Bit, b: usize) {
        let (start, freq) = m.range(b);
        self.push(start, freq);
        m.update(b);
    }

    #[inline(always)]
    fn push(&mut self, start: u32, freq: u32) {
        // A frequency of 2^15 (a one-symbol range) does not occur: every
        // model gives each symbol at least 1, and raw chunks have k >= 1.
        self.syms.push(Sym {
            start: start as u16,
            freq: freq as u16,
        });
    }

    /// Codes the low `n` bits of `v` as raw bits (any `n`, in chunks of at
    /// most 15, low chunk first).
    #[inline(always)]
    pub fn bits(&mut self, v: u32, n: u32) {
        let mut v = v;
        let mut n = n;
        while n > 0 {
            let k = n.min(15);
            let chunk = v & ((1 << k) - 1);
            self.syms.push(Sym {
                start: (chunk << (15 - k)) as u16,
                freq: (1u32 << (15 - k)) as u16,
            });
            v = v.checked_shr(k).unwrap_or(0);
            n -= k;
        }
    }

    /// Writes the stream: little-endian 16-bit words.
    pub fn finish(self) -> Vec<u8> {
        let mut words: Vec<u16> = Vec::with_capacity(self.syms.len() / 2 + 4);
        let mut x = [RANS_L; 2];
        for (i, s) in self.syms.iter().enumerate().rev() {
            let st = &mut x[i & 1];
            let freq = u32::from(s.freq);
            // freq is at most 2^15, so x_max fits 64 bits comfortably.
            let x_max = (u64::from(RANS_L >> PROB_BITS) << 16) * u64::from(freq);
            while u64::from(*st) >= x_max {
                words.push(*st as u16);
                *st >>= 16;
            }
            *st = ((*st / freq) << PROB_BITS) + (*st % freq) + u32::from(s.start);
        }
        words.push(x[1] as u16);
        words.push((x[1] >> 16) as u16);
        words.push(x[0] as u16);
        words.push((x[0] >> 16) as u16);
        words.reverse();
        let mut out = Vec::with_capacity(words.len() * 2);
        for w in words {
            out.extend_from_slice(&w.to_le_bytes());
        }
        out
    }
}

/// Decodes a rANS stream written by [`Encoder::finish`].
#[derive(Debug)]
pub struct Decoder<'a> {
    buf: &'a [u8],
    pos: usize,
    x: [u32; 2],
    i: usize,
    overrun: bool,
}

impl<'a> Decoder<'a> {
    /// Starts decoding `buf`.
    ///
    /// # Errors
    /// When `buf` has an odd length or is shorter than the two states.
    pub fn new(buf: &'a [u8]) -> Result<Decoder<'a>, &'static str> {
        if buf.len() % 2 != 0 || buf.len() < 8 {
            return Err("rANS stream length must be even and at least 8 bytes");
        }
        let mut d = Decoder {
            buf,
            pos: 0,
            x: [0; 2],
            i: 0,
            overrun: false,
        };
        for k in 0..2 {
            let hi = u32::from(d.word());
            let lo = u32::from(d.word());
            d.x[k] = hi << 16 | lo;
            if d.x[k] < RANS_L {
                return Err("rANS initial state is out of range");
            }
        }
        Ok(d)
    }

    #[inline(always)]
    fn word(&mut self) -> u16 {
        match self.buf.get(self.pos..self.pos + 2) {
            Some(b) => {
                self.pos += 2;
                u16::from_le_bytes([b[0], b[1]])
            }
            None => {
                self.overrun = true;
                0
            }
        }
    }

    #[inline(always)]
    fn step(&mut self, start: u32, freq: u32, slot: u32) {
        let lane = self.i & 1;
        let x = freq
            .wrapping_mul(self.x[lane] >> PROB_BITS)
            .wrapping_add(slot)
            .wrapping_sub(start);
        // Renormalise without a branch (whether a word is read is as good
        // as random): read the next word, keep it only when needed.
        let need = x < RANS_L;
        let w = match self.buf.get(self.pos..self.pos + 2) {
            Some(b) => u32::from(u16::from_le_bytes([b[0], b[1]])),
            None => {
                self.overrun |= need;
                0
            }
        };
        self.x[lane] = if need { x << 16 | w } else { x };
        self.pos += usize::from(need) << 1;
        self.i += 1;
    }

    /// Decodes one symbol with model `m` and adapts it.
    #[inline(always)]
    pub fn get(&mut self, m: &mut Cdf) -> usize {
        let slot = self.x[self.i & 1] & (PROB_SCALE - 1);
        let s = m.find(slot);
        let (start, freq) = m.range(s);
        self.step(start, freq, slot);
        m.update(s);
        s
    }

    /// Decodes one bit with model `m` and adapts it.
    #[inline(always)]
    pub fn get_bit(&mut self, m: &mut Bit) -> usize {
        let slot = self.x[self.i & 1] & (PROB_SCALE - 1);
        let f0 = u32::from(m.p0) + 1;
        let b = usize::from(slot >= f0);
        let (start, freq) = if b == 0 {
            (0, f0)
        } else {
            (f0, PROB_SCALE - f0)
        };
        self.step(start, freq, slot);
        m.update(b);
        b
    }

    /// Decodes `n` raw bits (as [`Encoder::bits`]).
    #[inline(always)]
    pub fn bits(&mut self, n: u32) -> u32 {
        let mut v = 0u32;
        let mut shift = 0u32;
        let mut n = n;
        while n > 0 {
            let k = n.min(15);
            let slot = self.x[self.i & 1] & (PROB_SCALE - 1);
            let chunk = slot >> (15 - k);
            self.step(chunk << (15 - k), 1 << (15 - k), slot);
            v |= chunk.checked_shl(shift).unwrap_or(0);
            shift += k;
            n -= k;
        }
        v
    }

    /// True when the decoder has read past the end of its input.
    pub fn overrun(&self) -> bool {
        self.overrun
    }

    /// Checks that the whole stream was consumed and the states are back
    /// at their initial value.
    ///
    /// # Errors
    /// A short message when the stream is damaged or has trailing words.
    pub fn finish(&self) -> Result<(), &'static str> {
        if self.overrun {
            return Err("rANS stream ends early");
        }
        if self.pos != self.buf.len() {
            return Err("rANS stream has trailing words");
        }
        if self.x != [RANS_L; 2] {
            return Err("rANS final state is wrong");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definitions of docs/codec.md §5.2, written plainly: what the
    /// vectorised [`Cdf::find`] and [`Cdf::update`] must compute.
    fn reference_find(e: &[u16; 16], slot: u32) -> usize {
        (1..16)
            .filter(|&i| u32::from(e[i]) + i as u32 <= slot)
            .count()
    }

    fn reference_update(e: &mut [u16; 16], s: usize, r: u32) {
        let up = |v: u32| (v + (1 << r) - 1) >> r;
        for (i, v) in e.iter_mut().enumerate() {
            let x = u32::from(*v);
            *v = if i <= s {
                x - up(x)
            } else {
                x + up(u32::from(TOP16) - x)
            } as u16;
        }
    }

    #[test]
    fn vectorised_search_and_update_follow_the_definition() {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        for rate in [1u8, 4, 6, 9, 13] {
            let weights: [u32; 16] = std::array::from_fn(|_| (next() % 1000) as u32);
            let mut m = Cdf::new(&weights, rate);
            for _ in 0..4000 {
                let slot = (next() % u64::from(PROB_SCALE)) as u32;
                assert_eq!(m.find(slot), reference_find(&m.e, slot));
                let s = (next() % 16) as usize;
                let mut expect = m.e;
                reference_update(&mut expect, s, shift(m.rate, m.count));
                m.update(s);
                assert_eq!(m.e, expect, "rate {rate}, symbol {s}");
            }
            // The extremes: every lane at 0 or at E.
            for s in 0..16 {
                for fill in [0, TOP16] {
                    let mut m = Cdf {
                        e: [fill; 16],
                        count: 0,
                        rate,
                    };
                    m.e[0] = 0;
                    let mut expect = m.e;
                    reference_update(&mut expect, s, shift(rate, 0));
                    m.update(s);
                    assert_eq!(m.e, expect);
                }
            }
        }
    }

    #[test]
    fn models_keep_every_symbol_possible() {
        let mut f = [0; 16];
        f[0] = 1000;
        f[1] = 1;
        let mut m = Cdf::new(&f, 4);
        for _ in 0..10_000 {
            m.update(0);
        }
        let total: u32 = (0..16).map(|s| m.range(s).1).sum();
        assert_eq!(total, PROB_SCALE);
        for s in 0..16 {
            assert!(m.range(s).1 >= 1);
        }
        assert!(m.range(0).1 > 32000);
        let mut u = Cdf::uniform(5);
        for i in 0..5000 {
            u.update(i * 7 % 16);
            for slot in [0, 1, 100, 20000, 32767] {
                let s = u.find(slot);
                let (lo, f) = u.range(s);
                assert!(lo <= slot && slot < lo + f);
            }
        }
        let total: u32 = (0..16).map(|s| u.range(s).1).sum();
        assert_eq!(total, PROB_SCALE);
        let mut b = Bit::new(9, 1, 4);
        for i in 0..1000 {
            b.update(usize::from(i % 50 == 0));
            assert_eq!(b.range(0).1 + b.range(1).1, PROB_SCALE);
            assert!(b.range(1).1 >= 1 && b.range(0).1 >= 1);
        }
    }

    #[test]
    fn round_trips_symbols_and_bits() {
        let mut seed = 12345u64;
        let mut rnd = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        let mut enc = Encoder::new();
        let mut models = [Cdf::uniform(4), Cdf::uniform(5)];
        let mut bit = Bit::even(5);
        let mut log = Vec::new();
        for i in 0..20_000 {
            let r = rnd();
            match i % 4 {
                0 => {
                    let s = (r % 16).min(r % 5) as usize;
                    enc.put(&mut models[0], s);
                    log.push((0, s as u32, 0));
                }
                1 => {
                    let s = (r % 10 == 0) as usize;
                    enc.put_bit(&mut bit, s);
                    log.push((2, s as u32, 0));
                }
                2 => {
                    let n = (r % 33) as u32;
                    let v = (r >> 8) as u32 & if n == 32 { u32::MAX } else { (1 << n) - 1 };
                    enc.bits(v, n);
                    log.push((3, v, n));
                }
                _ => {
                    let s = (r % 5) as usize;
                    enc.put(&mut models[1], s);
                    log.push((1, s as u32, 0));
                }
            }
        }
        let bytes = enc.finish();
        let mut models = [Cdf::uniform(4), Cdf::uniform(5)];
        let mut bit = Bit::even(5);
        let mut dec = Decoder::new(&bytes).unwrap();
        for &(kind, v, n) in &log {
            match kind {
                3 => assert_eq!(dec.bits(n), v),
                2 => assert_eq!(dec.get_bit(&mut bit) as u32, v),
                _ => assert_eq!(dec.get(&mut models[kind]) as u32, v),
            }
        }
        dec.finish().unwrap();
        // Damage never panics and is mostly noticed (damage to raw bits
        // can decode to other raw bits: the packet CRC covers that).
        let mut noticed = 0;
        for i in 0..bytes.len().min(64) {
            let mut b = bytes.clone();
            b[i] ^= 0x5a;
            let mut models = [Cdf::uniform(4), Cdf::uniform(5)];
            let mut bit = Bit::even(5);
            let Ok(mut dec) = Decoder::new(&b) else {
                continue;
            };
            for &(kind, _, n) in &log {
                match kind {
                    3 => {
                        dec.bits(n);
                    }
                    2 => {
                        dec.get_bit(&mut bit);
                    }
                    _ => {
                        dec.get(&mut models[kind]);
                    }
                }
            }
            noticed += usize::from(dec.finish().is_err());
        }
        assert!(noticed >= 32, "{noticed} of 64 flips noticed");
    }

    #[test]
    fn an_empty_stream_is_four_words() {
        let bytes = Encoder::new().finish();
        assert_eq!(bytes.len(), 8);
        Decoder::new(&bytes).unwrap().finish().unwrap();
        assert!(Decoder::new(&bytes[..6]).is_err());
    }
}
