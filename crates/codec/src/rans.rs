//! The entropy coder of codec 2: two interleaved 32-bit rANS states over
//! one stream of 16-bit words, with adaptive 15-bit models.
//!
//! * **Models.** [`Cdf`] is an adaptive distribution over up to 16 symbols
//!   (2 for binary decisions) with probabilities in units of `2^-15`. Every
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

/// An adaptive distribution over `n <= 16` symbols.
///
/// Stored as the cumulative "excess" `e[0..=n]` (`e[0] = 0`, `e[n] = E =
/// 2^15 - n`, non-decreasing); the cumulative frequency of symbol `i` is
/// `e[i] + i`, so every frequency is `e[i+1] - e[i] + 1 >= 1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Cdf {
    e: [u16; 17],
    n: u8,
    rate: u8,
    count: u8,
}

impl Cdf {
    /// A model of `n` symbols (2..=16) from initial frequencies `f` (any
    /// non-negative weights; scaled to the excess total) and a base
    /// adaptation rate.
    pub fn new(f: &[u32], rate: u8) -> Cdf {
        let n = f.len().clamp(2, 16);
        let total_excess = PROB_SCALE - n as u32;
        let sum: u64 = f.iter().take(n).map(|&v| u64::from(v)).sum::<u64>().max(1);
        let mut e = [0u16; 17];
        let mut acc = 0u64;
        for i in 0..n {
            acc += u64::from(f.get(i).copied().unwrap_or(0));
            e[i + 1] = ((acc * u64::from(total_excess)) / sum) as u16;
        }
        e[n] = total_excess as u16;
        Cdf {
            e,
            n: n as u8,
            rate,
            count: 0,
        }
    }

    /// A uniform model of `n` symbols.
    pub fn uniform(n: usize, rate: u8) -> Cdf {
        Cdf::new(&[1; 16][..n.clamp(2, 16)], rate)
    }

    /// Number of symbols.
    pub fn len(&self) -> usize {
        self.n as usize
    }

    /// Never true: a model has at least two symbols.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Cumulative start and frequency of symbol `s`.
    #[inline(always)]
    pub fn range(&self, s: usize) -> (u32, u32) {
        let lo = u32::from(self.e[s]) + s as u32;
        let hi = u32::from(self.e[s + 1]) + s as u32 + 1;
        (lo, hi - lo)
    }

    /// The symbol whose range holds `slot` (`< 2^15`).
    #[inline(always)]
    fn find(&self, slot: u32) -> usize {
        let mut s = 0;
        let last = self.n as usize - 1;
        while s < last && u32::from(self.e[s + 1]) + s as u32 + 1 <= slot {
            s += 1;
        }
        s
    }

    /// Moves the model towards symbol `s`: with `r = rate + (count >= 16)
    /// + (count >= 48)` (count: symbols seen, saturating at 255), every
    /// excess `e[i]` with `0 < i <= s` becomes `e[i] - (e[i] >> r)` and
    /// every `e[i]` with `s < i < n` becomes `e[i] + ((E - e[i]) >> r)`.
    #[inline(always)]
    pub fn update(&mut self, s: usize) {
        let r = u32::from(self.rate) + u32::from(self.count >= 16) + u32::from(self.count >= 48);
        self.count = self.count.saturating_add(1);
        let n = self.n as usize;
        let top = self.e[n];
        for i in 1..n {
            let v = self.e[i];
            self.e[i] = if i <= s {
                v - (v >> r)
            } else {
                v + ((top - v) >> r)
            };
        }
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
        self.syms.push(Sym {
            start: start as u16,
            freq: freq as u16,
        });
        m.update(s);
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
        let st = &mut self.x[self.i & 1];
        *st = freq
            .wrapping_mul(*st >> PROB_BITS)
            .wrapping_add(slot)
            .wrapping_sub(start);
        if *st < RANS_L {
            let w = u32::from(self.word());
            let st = &mut self.x[self.i & 1];
            *st = *st << 16 | w;
        }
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

    #[test]
    fn models_keep_every_symbol_possible() {
        let mut m = Cdf::new(&[1000, 1, 0, 0], 4);
        for _ in 0..10_000 {
            m.update(0);
        }
        let total: u32 = (0..4).map(|s| m.range(s).1).sum();
        assert_eq!(total, PROB_SCALE);
        for s in 0..4 {
            assert!(m.range(s).1 >= 1);
        }
        assert!(m.range(0).1 > 32000);
        let mut u = Cdf::uniform(16, 5);
        for i in 0..5000 {
            u.update(i * 7 % 16);
        }
        let total: u32 = (0..16).map(|s| u.range(s).1).sum();
        assert_eq!(total, PROB_SCALE);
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
        let mut models = [Cdf::uniform(16, 4), Cdf::uniform(2, 5), Cdf::uniform(5, 4)];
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
                    enc.put(&mut models[1], s);
                    log.push((1, s as u32, 0));
                }
                2 => {
                    let n = (r % 33) as u32;
                    let v = (r >> 8) as u32 & if n == 32 { u32::MAX } else { (1 << n) - 1 };
                    enc.bits(v, n);
                    log.push((3, v, n));
                }
                _ => {
                    let s = (r % 5) as usize;
                    enc.put(&mut models[2], s);
                    log.push((2, s as u32, 0));
                }
            }
        }
        let bytes = enc.finish();
        let mut models = [Cdf::uniform(16, 4), Cdf::uniform(2, 5), Cdf::uniform(5, 4)];
        let mut dec = Decoder::new(&bytes).unwrap();
        for &(kind, v, n) in &log {
            if kind == 3 {
                assert_eq!(dec.bits(n), v);
            } else {
                assert_eq!(dec.get(&mut models[kind]) as u32, v);
            }
        }
        dec.finish().unwrap();
        // Damage never panics and is mostly noticed (damage to raw bits
        // can decode to other raw bits: the packet CRC covers that).
        let mut noticed = 0;
        for i in 0..bytes.len().min(64) {
            let mut b = bytes.clone();
            b[i] ^= 0x5a;
            let mut models = [Cdf::uniform(16, 4), Cdf::uniform(2, 5), Cdf::uniform(5, 4)];
            let Ok(mut dec) = Decoder::new(&b) else {
                continue;
            };
            for &(kind, _, n) in &log {
                if kind == 3 {
                    dec.bits(n);
                } else {
                    dec.get(&mut models[kind]);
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
