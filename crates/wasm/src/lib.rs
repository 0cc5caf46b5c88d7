//! The volstream decoder for `wasm32-unknown-unknown`.
//!
//! Plain C-ABI exports (no wasm-bindgen), wrapped by the hand-written ES
//! module `js/decoder.js` (types in `js/decoder.d.ts`), usable from a Web
//! Worker or Node:
//!
//! | export | does |
//! | --- | --- |
//! | `vs_alloc(len) -> ptr` / `vs_free(ptr) -> 0 \| -1` | a buffer in module memory for the caller to fill |
//! | `vs_decoder_new(ptr, len) -> handle` (0: error) | a decoder from manifest JSON (checked) |
//! | `vs_decoder_free(handle)` | drops it |
//! | `vs_packet_index(handle) -> n` (-1: error) | the packet index, 8 `u32` per packet at `vs_plan_ptr`: level, kind, brick x y z, offset low and high, length |
//! | `vs_push_packet(handle, ptr, len) -> index` (-1: error) | checks, decodes and keeps one packet (a codec-2 packet that arrives before the coarser packets it needs is kept and decoded when they arrive); returns its manifest index |
//! | `vs_available_level(handle, x0, y0, z0, x1, y1, z1) -> level` (-1: none) | finest level extractable for a box |
//! | `vs_extract(handle, level, x0, y0, z0, x1, y1, z1) -> 0 \| -1` | reconstructs the box into the output buffer |
//! | `vs_output_ptr(handle)`, `vs_output_len(handle)`, `vs_output_dim(handle, axis)` | the last extraction |
//! | `vs_plan(handle, x0, y0, z0, x1, y1, z1, target, context) -> count` (-1: error) | packet indices, context -1 for none |
//! | `vs_plan_ptr(handle) -> *u32` | the last plan |
//! | `vs_received(handle)`, `vs_coefficient_bytes(handle)` | progress and memory |
//! | `vs_prepare(handle, ptr, len, want_low) -> state` (-1: error) | what a packet needs to be decoded by another decoder of the same manifest (a decode worker): 0 held here already, 1 nothing (push it here), 2 the low band of its brick, now at `vs_low_ptr` / `vs_low_len` (`i32` per value, components one after another; with `want_low` 0 it is not made), 3 a coarser packet not decoded here yet |
//! | `vs_decode_detached(handle, ptr, len, low_ptr, low_len) -> width` (-1: error) | decodes a packet with the low band another decoder prepared (`low_len` 0: none); its coefficients at `vs_coeffs_ptr` / `vs_coeffs_len`, `width` bytes each (0: all zero, none stored), little-endian |
//! | `vs_insert_decoded(handle, ptr, len, coeffs_ptr, coeffs_len, width) -> index` (-1: error) | keeps the coefficients a decode worker gave for the packet in `ptr[..len]` (and decodes the packets kept waiting for it); returns its manifest index |
//! | `vs_is_decoded(handle, index) -> 0 \| 1` (-1: error) | whether the packet's coefficients are here (not waiting for coarser ones) |
//! | `vs_error_ptr()`, `vs_error_len()` | UTF-8 text of the last error |
//!
//! All three packet codecs decode here with the same code as natively
//! (codec 1 with libzstd compiled for wasm32 by clang, codec 3 with its
//! simd128 kernel; the Node test checks each bit for bit). The workspace's `.cargo/config.toml` builds this target with
//! 128-bit SIMD (`+simd128`), which every current browser and Node >= 16
//! run.
//!
//! Buffers passed in are looked up by address among those `vs_alloc`
//! handed out, so a wrong pointer or length is an error, never undefined
//! behaviour: the crate has no `unsafe` block, only the `#[no_mangle]`
//! attributes of the exports.

use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::Arc;
use volstream_codec::packet::{Coeffs, PacketHeader};
use volstream_codec::{Manifest, PacketKey, PacketKind, ReconstructError, Reconstructor};
use volstream_volume::Box3;

struct Decoder {
    manifest: Manifest,
    rec: Reconstructor,
    output: Vec<u8>,
    output_dims: [u32; 3],
    plan: Vec<u32>,
    /// The last low band `vs_prepare` gave, `i32` little-endian.
    low: Vec<u8>,
    /// The last coefficients `vs_decode_detached` gave, little-endian.
    coeffs: Vec<u8>,
}

#[derive(Default)]
struct State {
    buffers: HashMap<usize, Box<[u8]>>,
    decoders: Vec<Option<Decoder>>,
    error: String,
}

thread_local! {
    static STATE: RefCell<State> = RefCell::new(State::default());
}

/// Parses and checks manifest JSON, then builds a reconstructor.
fn new_decoder(json: &[u8]) -> Result<Decoder, String> {
    let manifest = Manifest::from_json(json).map_err(|e| e.to_string())?;
    let rec = Reconstructor::new(&manifest).map_err(|e| e.to_string())?;
    Ok(Decoder {
        manifest,
        rec,
        output: Vec::new(),
        output_dims: [0; 3],
        plan: Vec::new(),
        low: Vec::new(),
        coeffs: Vec::new(),
    })
}

/// The low band of `vs_prepare` from the `i32` little-endian bytes of its
/// components one after another, split per component; `None` for no bytes.
pub fn low_band(bytes: &[u8], components: usize) -> Result<Option<Vec<Vec<i32>>>, String> {
    if bytes.is_empty() {
        return Ok(None);
    }
    let values = bytes.len() / 4;
    if bytes.len() % 4 != 0 || components == 0 || values % components != 0 {
        return Err(format!(
            "a low band of {} bytes is not {components} components of i32 values",
            bytes.len()
        ));
    }
    Ok(Some(
        bytes
            .chunks_exact(bytes.len() / components)
            .map(|c| {
                c.chunks_exact(4)
                    .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect()
            })
            .collect(),
    ))
}

/// Coefficients as the little-endian bytes `vs_decode_detached` hands
/// out, and their width (0: all zero).
pub fn coeff_bytes(c: &Coeffs) -> (u32, Vec<u8>) {
    match c {
        Coeffs::Zero(_) => (0, Vec::new()),
        Coeffs::I8(v) => (1, v.iter().map(|&x| x as u8).collect()),
        Coeffs::I16(v) => (2, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        Coeffs::I32(v) => (4, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
    }
}

/// Coefficients from the bytes and width of [`coeff_bytes`]; `count` is
/// what the packet's header says (checked again on insertion).
pub fn coeffs_from(bytes: &[u8], width: u32, count: usize) -> Result<Coeffs, String> {
    let fits = |w: usize| {
        if bytes.len() == count * w {
            Ok(())
        } else {
            Err(format!(
                "{} bytes of {w}-byte coefficients, the packet has {count}",
                bytes.len()
            ))
        }
    };
    Ok(match width {
        0 => Coeffs::Zero(count),
        1 => {
            fits(1)?;
            Coeffs::I8(bytes.iter().map(|&b| b as i8).collect())
        }
        2 => {
            fits(2)?;
            Coeffs::I16(
                bytes
                    .chunks_exact(2)
                    .map(|b| i16::from_le_bytes([b[0], b[1]]))
                    .collect(),
            )
        }
        4 => {
            fits(4)?;
            Coeffs::I32(
                bytes
                    .chunks_exact(4)
                    .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect(),
            )
        }
        w => return Err(format!("coefficient width {w} is not 0, 1, 2 or 4")),
    })
}

impl State {
    fn buffer(&self, ptr: usize, len: usize) -> Result<&[u8], String> {
        let b = self
            .buffers
            .get(&ptr)
            .ok_or_else(|| format!("pointer {ptr:#x} is not a buffer from vs_alloc"))?;
        b.get(..len)
            .ok_or_else(|| format!("length {len} exceeds the buffer's {} bytes", b.len()))
    }

    fn decoder(&mut self, h: u32) -> Result<&mut Decoder, String> {
        self.decoders
            .get_mut((h as usize).wrapping_sub(1))
            .and_then(Option::as_mut)
            .ok_or_else(|| format!("decoder handle {h} is not open"))
    }
}

/// Runs `f` on the state; on error records the message and returns `fail`.
fn with_state<T>(fail: T, f: impl FnOnce(&mut State) -> Result<T, String>) -> T {
    STATE.with(|s| {
        let mut s = s.borrow_mut();
        match f(&mut s) {
            Ok(v) => v,
            Err(e) => {
                s.error = e;
                fail
            }
        }
    })
}

fn roi(x0: u32, y0: u32, z0: u32, x1: u32, y1: u32, z1: u32) -> Box3 {
    Box3::new(
        [x0 as usize, y0 as usize, z0 as usize],
        [x1 as usize, y1 as usize, z1 as usize],
    )
}

/// The index of a packet in the manifest.
fn index_of(m: &Manifest, key: &PacketKey) -> i32 {
    m.index_of(key).map_or(-1, |i| i as i32)
}

/// The C-ABI exports. `#[no_mangle]` is what the `unsafe_code` lint flags
/// here: each name is unique in this crate and prefixed `vs_`, so no
/// symbol clashes; no export dereferences a pointer.
#[allow(unsafe_code)]
mod exports {
    use super::*;

    /// A buffer of `len` bytes in module memory (at least one byte, so
    /// that every buffer has its own address).
    #[no_mangle]
    pub extern "C" fn vs_alloc(len: usize) -> *mut u8 {
        let mut b = vec![0u8; len.max(1)].into_boxed_slice();
        let p = b.as_mut_ptr();
        STATE.with(|s| s.borrow_mut().buffers.insert(p as usize, b));
        p
    }

    /// Frees a buffer from [`vs_alloc`]: 0, or -1 for an unknown pointer.
    #[no_mangle]
    pub extern "C" fn vs_free(ptr: *mut u8) -> i32 {
        with_state(-1, |s| {
            s.buffers
                .remove(&(ptr as usize))
                .map(|_| 0)
                .ok_or_else(|| format!("pointer {:#x} is not a buffer from vs_alloc", ptr as usize))
        })
    }

    /// A decoder for the manifest JSON in `ptr[..len]`: a handle, or 0.
    #[no_mangle]
    pub extern "C" fn vs_decoder_new(ptr: *const u8, len: usize) -> u32 {
        with_state(0, |s| {
            let d = new_decoder(s.buffer(ptr as usize, len)?)?;
            s.decoders.push(Some(d));
            Ok(s.decoders.len() as u32)
        })
    }

    /// Drops a decoder: 0, or -1 for an unknown handle.
    #[no_mangle]
    pub extern "C" fn vs_decoder_free(h: u32) -> i32 {
        with_state(-1, |s| {
            s.decoder(h)?;
            s.decoders[h as usize - 1] = None;
            Ok(0)
        })
    }

    /// Pushes the packet in `ptr[..len]`: its manifest index, or -1.
    #[no_mangle]
    pub extern "C" fn vs_push_packet(h: u32, ptr: *const u8, len: usize) -> i32 {
        with_state(-1, |s| {
            let bytes = s.buffer(ptr as usize, len)?.to_vec();
            let d = s.decoder(h)?;
            let key = d.rec.push_packet(&bytes).map_err(|e| e.to_string())?;
            Ok(index_of(&d.manifest, &key))
        })
    }

    /// The finest level available for the box, or -1.
    #[no_mangle]
    pub extern "C" fn vs_available_level(
        h: u32,
        x0: u32,
        y0: u32,
        z0: u32,
        x1: u32,
        y1: u32,
        z1: u32,
    ) -> i32 {
        with_state(-1, |s| {
            let d = s.decoder(h)?;
            Ok(d.rec
                .available_level(&roi(x0, y0, z0, x1, y1, z1))
                .map_or(-1, |l| l as i32))
        })
    }

    /// Reconstructs the box at `level` into the output buffer: 0, or -1.
    #[no_mangle]
    #[allow(clippy::too_many_arguments)]
    pub extern "C" fn vs_extract(
        h: u32,
        level: u32,
        x0: u32,
        y0: u32,
        z0: u32,
        x1: u32,
        y1: u32,
        z1: u32,
    ) -> i32 {
        with_state(-1, |s| {
            let d = s.decoder(h)?;
            let v = d
                .rec
                .extract(&roi(x0, y0, z0, x1, y1, z1), level)
                .map_err(|e| e.to_string())?;
            d.output_dims = v.dims().to_array().map(|n| n as u32);
            d.output = v.into_data();
            Ok(0)
        })
    }

    /// Address of the last extraction's bytes.
    #[no_mangle]
    pub extern "C" fn vs_output_ptr(h: u32) -> *const u8 {
        with_state(std::ptr::null(), |s| Ok(s.decoder(h)?.output.as_ptr()))
    }

    /// Length of the last extraction's bytes.
    #[no_mangle]
    pub extern "C" fn vs_output_len(h: u32) -> usize {
        with_state(0, |s| Ok(s.decoder(h)?.output.len()))
    }

    /// Extent of the last extraction along `axis` (0 x, 1 y, 2 z).
    #[no_mangle]
    pub extern "C" fn vs_output_dim(h: u32, axis: u32) -> u32 {
        with_state(0, |s| {
            let d = s.decoder(h)?;
            d.output_dims
                .get(axis as usize)
                .copied()
                .ok_or_else(|| format!("axis {axis} is not 0, 1 or 2"))
        })
    }

    /// Plans the packets for a box at `target` (context -1 for none): the
    /// number of indices at [`vs_plan_ptr`], or -1.
    #[no_mangle]
    #[allow(clippy::too_many_arguments)]
    pub extern "C" fn vs_plan(
        h: u32,
        x0: u32,
        y0: u32,
        z0: u32,
        x1: u32,
        y1: u32,
        z1: u32,
        target: u32,
        context: i32,
    ) -> i32 {
        with_state(-1, |s| {
            let d = s.decoder(h)?;
            let ctx = u32::try_from(context).ok();
            let plan =
                volstream_codec::plan(&d.manifest, &roi(x0, y0, z0, x1, y1, z1), target, ctx)
                    .map_err(|e| e.to_string())?;
            d.plan = plan.into_iter().map(|i| i as u32).collect();
            Ok(d.plan.len() as i32)
        })
    }

    /// Writes the packet index (rebuilt from the manifest's lengths) at
    /// [`vs_plan_ptr`], eight `u32` per packet: level, kind (0 coarse, 1
    /// detail), brick x, y, z, offset (low, high 32 bits), length. Returns
    /// the number of packets, or -1.
    #[no_mangle]
    pub extern "C" fn vs_packet_index(h: u32) -> i32 {
        with_state(-1, |s| {
            let d = s.decoder(h)?;
            d.plan = d
                .manifest
                .packets
                .iter()
                .flat_map(|p| {
                    [
                        p.level,
                        u32::from(p.kind == PacketKind::Detail),
                        p.brick[0],
                        p.brick[1],
                        p.brick[2],
                        p.offset as u32,
                        (p.offset >> 32) as u32,
                        p.length,
                    ]
                })
                .collect();
            Ok(d.manifest.packets.len() as i32)
        })
    }

    /// Address of the last plan's indices (`u32` each).
    #[no_mangle]
    pub extern "C" fn vs_plan_ptr(h: u32) -> *const u32 {
        with_state(std::ptr::null(), |s| Ok(s.decoder(h)?.plan.as_ptr()))
    }

    /// Packets received.
    #[no_mangle]
    pub extern "C" fn vs_received(h: u32) -> u32 {
        with_state(0, |s| Ok(s.decoder(h)?.rec.received() as u32))
    }

    /// Bytes of decoded coefficients held.
    #[no_mangle]
    pub extern "C" fn vs_coefficient_bytes(h: u32) -> usize {
        with_state(0, |s| Ok(s.decoder(h)?.rec.coefficient_bytes()))
    }

    /// What the packet in `ptr[..len]` needs to be decoded by another
    /// decoder of this manifest: 0 held here already (decoded or
    /// waiting), 1 nothing but its bytes, 2 the low band now at
    /// [`vs_low_ptr`] (not made when `want_low` is 0: the caller only
    /// asks whether it could go out now), 3 a coarser packet not decoded
    /// here yet; -1 for a damaged or foreign packet.
    #[no_mangle]
    pub extern "C" fn vs_prepare(h: u32, ptr: *const u8, len: usize, want_low: u32) -> i32 {
        with_state(-1, |s| {
            let bytes = s.buffer(ptr as usize, len)?.to_vec();
            let d = s.decoder(h)?;
            let head = PacketHeader::parse(&bytes).map_err(|e| e.to_string())?;
            d.rec.check_header(&head).map_err(|e| e.to_string())?;
            if d.rec.has(&head.key) {
                return Ok(0);
            }
            d.low.clear();
            let state = if want_low == 0 {
                d.rec.detachable(&head).map(|need| if need { 2 } else { 1 })
            } else {
                d.rec.low_band_of(&head).map(|low| match low {
                    None => 1,
                    Some(low) => {
                        d.low = low.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
                        2
                    }
                })
            };
            match state {
                Err(ReconstructError::NotReady { .. }) => Ok(3),
                other => other.map_err(|e| e.to_string()),
            }
        })
    }

    /// Address of the last low band of [`vs_prepare`].
    #[no_mangle]
    pub extern "C" fn vs_low_ptr(h: u32) -> *const u8 {
        with_state(std::ptr::null(), |s| Ok(s.decoder(h)?.low.as_ptr()))
    }

    /// Length in bytes of the last low band of [`vs_prepare`].
    #[no_mangle]
    pub extern "C" fn vs_low_len(h: u32) -> usize {
        with_state(0, |s| Ok(s.decoder(h)?.low.len()))
    }

    /// Decodes the packet in `ptr[..len]` with the low band in
    /// `low_ptr[..low_len]` (from another decoder's [`vs_prepare`]; 0
    /// bytes for none), keeping nothing: the coefficients' width in bytes
    /// (0 for all zero), the coefficients at [`vs_coeffs_ptr`]; -1 on
    /// error.
    #[no_mangle]
    pub extern "C" fn vs_decode_detached(
        h: u32,
        ptr: *const u8,
        len: usize,
        low_ptr: *const u8,
        low_len: usize,
    ) -> i32 {
        with_state(-1, |s| {
            let bytes = s.buffer(ptr as usize, len)?.to_vec();
            let low = if low_len == 0 {
                Vec::new()
            } else {
                s.buffer(low_ptr as usize, low_len)?.to_vec()
            };
            let d = s.decoder(h)?;
            let low = low_band(&low, d.rec.geometry().components)?;
            let head = PacketHeader::parse(&bytes).map_err(|e| e.to_string())?;
            let p = d
                .rec
                .decode_detached(&head, &bytes, low.as_deref())
                .map_err(|e| e.to_string())?;
            let (width, out) = coeff_bytes(&p.coeffs);
            d.coeffs = out;
            Ok(width as i32)
        })
    }

    /// Address of the last coefficients of [`vs_decode_detached`].
    #[no_mangle]
    pub extern "C" fn vs_coeffs_ptr(h: u32) -> *const u8 {
        with_state(std::ptr::null(), |s| Ok(s.decoder(h)?.coeffs.as_ptr()))
    }

    /// Length in bytes of the last coefficients of [`vs_decode_detached`].
    #[no_mangle]
    pub extern "C" fn vs_coeffs_len(h: u32) -> usize {
        with_state(0, |s| Ok(s.decoder(h)?.coeffs.len()))
    }

    /// Keeps the coefficients another decoder gave ([`vs_decode_detached`]:
    /// `coeffs_ptr[..coeffs_len]`, `width` bytes each; width 0 takes no
    /// buffer) for the packet in `ptr[..len]`, and decodes the packets
    /// waiting for it: its manifest index, or -1.
    #[no_mangle]
    pub extern "C" fn vs_insert_decoded(
        h: u32,
        ptr: *const u8,
        len: usize,
        coeffs_ptr: *const u8,
        coeffs_len: usize,
        width: u32,
    ) -> i32 {
        with_state(-1, |s| {
            let head =
                PacketHeader::parse(s.buffer(ptr as usize, len)?).map_err(|e| e.to_string())?;
            // Width 0 (all zero) takes no buffer.
            let bytes = if width == 0 {
                &[][..]
            } else {
                s.buffer(coeffs_ptr as usize, coeffs_len)?
            };
            let coeffs = coeffs_from(bytes, width, head.count as usize)?;
            let d = s.decoder(h)?;
            let key = d
                .rec
                .insert_shared(&head, Arc::new(coeffs))
                .map_err(|e| e.to_string())?;
            Ok(index_of(&d.manifest, &key))
        })
    }

    /// 1 when packet `index`'s coefficients are here, 0 when it is not
    /// received or waits for coarser packets, -1 for a bad index.
    #[no_mangle]
    pub extern "C" fn vs_is_decoded(h: u32, index: u32) -> i32 {
        with_state(-1, |s| {
            let d = s.decoder(h)?;
            let key = d
                .manifest
                .packets
                .get(index as usize)
                .map(|p| p.key())
                .ok_or_else(|| format!("packet {index} is not in the manifest"))?;
            Ok(i32::from(d.rec.is_decoded(&key)))
        })
    }

    /// Address of the last error's UTF-8 text.
    #[no_mangle]
    pub extern "C" fn vs_error_ptr() -> *const u8 {
        STATE.with(|s| s.borrow().error.as_ptr())
    }

    /// Length of the last error's text.
    #[no_mangle]
    pub extern "C" fn vs_error_len() -> usize {
        STATE.with(|s| s.borrow().error.len())
    }
}

pub use exports::*;

/// The byte forms a decode worker and the decode worker exchange, for the
/// fuzz target and the property tests (not an API).
#[doc(hidden)]
pub mod detached {
    pub use super::{coeff_bytes, coeffs_from, low_band};
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Coefficients survive their byte form at every width; a byte
        /// count that is not the packet's is refused.
        #[test]
        fn coefficients_round_trip_through_bytes(v in proptest::collection::vec(any::<i32>(), 0..300), cut in any::<bool>()) {
            let forms = [
                Coeffs::I8(v.iter().map(|&x| x as i8).collect()),
                Coeffs::I16(v.iter().map(|&x| x as i16).collect()),
                Coeffs::I32(v.clone()),
                Coeffs::Zero(v.len()),
            ];
            for c in forms {
                let (width, bytes) = coeff_bytes(&c);
                let back = coeffs_from(&bytes, width, v.len()).unwrap();
                prop_assert_eq!(back.len(), v.len());
                prop_assert!((0..v.len()).all(|i| back.get(i) == c.get(i)));
                if cut && !bytes.is_empty() {
                    prop_assert!(coeffs_from(&bytes[1..], width, v.len()).is_err());
                }
            }
            prop_assert!(coeffs_from(&[0; 6], 3, 2).is_err());
        }

        /// A low band splits into its components and back; a byte count
        /// that is not whole values of every component is refused.
        #[test]
        fn low_bands_split_into_components(v in proptest::collection::vec(any::<i32>(), 1..200), comps in 1usize..6, extra in 1usize..4) {
            let n = v.len() / comps * comps;
            let bytes: Vec<u8> = v[..n].iter().flat_map(|x| x.to_le_bytes()).collect();
            let parts = low_band(&bytes, comps).unwrap();
            if n == 0 {
                prop_assert!(parts.is_none());
            } else {
                let parts = parts.unwrap();
                prop_assert_eq!(parts.len(), comps);
                prop_assert_eq!(parts.concat(), v[..n].to_vec());
            }
            let mut odd = bytes.clone();
            odd.extend(std::iter::repeat_n(0u8, extra));
            prop_assert!(low_band(&odd, comps).is_err());
        }
    }

    #[test]
    fn buffers_are_checked_by_address() {
        let p = vs_alloc(8);
        assert_eq!(vs_decoder_new(p.wrapping_add(1), 4), 0);
        let err = STATE.with(|s| s.borrow().error.clone());
        assert!(err.contains("not a buffer"), "{err}");
        assert_eq!(vs_decoder_new(p, 9), 0);
        assert_eq!(vs_decoder_new(p, 8), 0, "zeros are not a manifest");
        assert_eq!(vs_free(p), 0);
        assert_eq!(vs_free(p), -1);
        assert_eq!(vs_push_packet(7, p, 0), -1);
    }
}
