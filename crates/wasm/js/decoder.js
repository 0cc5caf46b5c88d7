// volstream WASM decoder: a hand-written ES module around the plain C-ABI
// exports of crates/wasm (no wasm-bindgen). Works in a Web Worker, a page
// or Node >= 18; it touches no DOM.
//
//   import { loadVolstream } from "./decoder.js";
//   const vs = await loadVolstream(fetch("volstream_wasm.wasm"));
//   const dec = vs.decoder(await (await fetch("store/manifest.json")).text());
//   for (const i of dec.plan(roi, 0)) dec.pushPacket(await fetchRange(dec.packets[i]));
//   const { dims, voxel, data } = dec.extract(roi, 0);

/** Error raised for every failure the module reports. */
export class VolstreamError extends Error {
  constructor(message) {
    super(message);
    this.name = "VolstreamError";
  }
}

const encoder = new TextEncoder();
const decoder = new TextDecoder();

/**
 * Instantiates the module. `source` is a `Response` or a promise of one, an
 * `ArrayBuffer` / typed array of the .wasm bytes, or a `WebAssembly.Module`.
 */
export async function loadVolstream(source) {
  source = await source;
  let instance;
  if (source instanceof WebAssembly.Module) {
    instance = await WebAssembly.instantiate(source, {});
  } else if (typeof Response !== "undefined" && source instanceof Response) {
    const bytes = await source.arrayBuffer();
    ({ instance } = await WebAssembly.instantiate(bytes, {}));
  } else {
    ({ instance } = await WebAssembly.instantiate(source, {}));
  }
  return new Volstream(instance);
}

/** An instantiated module: makes decoders. */
export class Volstream {
  constructor(instance) {
    this.exports = instance.exports;
    this.memory = instance.exports.memory;
  }

  /** The text of the last error. */
  lastError() {
    const e = this.exports;
    const ptr = e.vs_error_ptr();
    const len = e.vs_error_len();
    return decoder.decode(new Uint8Array(this.memory.buffer, ptr, len).slice());
  }

  fail(what) {
    throw new VolstreamError(`${what}: ${this.lastError()}`);
  }

  /** Copies bytes into a fresh module buffer; returns its address. */
  copyIn(bytes) {
    const ptr = this.exports.vs_alloc(bytes.length);
    new Uint8Array(this.memory.buffer, ptr, bytes.length).set(bytes);
    return ptr;
  }

  withBuffer(bytes, f) {
    const ptr = this.copyIn(bytes);
    try {
      return f(ptr, bytes.length);
    } finally {
      this.exports.vs_free(ptr);
    }
  }

  /**
   * A decoder for a store's manifest: JSON text, its UTF-8 bytes, or the
   * parsed object as read from manifest.json (it is re-serialised
   * unchanged only if given as text or bytes, which keeps the checksum;
   * pass the original text when you have it).
   */
  decoder(manifest) {
    let text;
    if (typeof manifest === "string") text = manifest;
    else if (manifest instanceof Uint8Array) text = decoder.decode(manifest);
    else text = JSON.stringify(manifest);
    const bytes = encoder.encode(text);
    const handle = this.withBuffer(bytes, (p, n) => this.exports.vs_decoder_new(p, n));
    if (handle === 0) this.fail("manifest refused");
    return new Decoder(this, handle, JSON.parse(text));
  }
}

function box(roi, manifest) {
  if (roi == null) {
    const d = manifest.dims;
    return [0, 0, 0, d.x, d.y, d.z];
  }
  return [roi.min[0], roi.min[1], roi.min[2], roi.max[0], roi.max[1], roi.max[2]];
}

/** Receives packets in any order and reconstructs boxes. */
export class Decoder {
  constructor(vs, handle, manifest) {
    this.vs = vs;
    this.handle = handle;
    /** The parsed manifest. */
    this.manifest = manifest;
    /** The packet index: `{ level, kind, brick, offset, length }` each. */
    this.packets = this.packetIndex();
  }

  /** The packet index as the decoder rebuilt it from `packet_lengths`. */
  packetIndex() {
    const e = this.vs.exports;
    const n = e.vs_packet_index(this.handle);
    if (n < 0) this.vs.fail("packet index");
    const v = new Uint32Array(this.vs.memory.buffer, e.vs_plan_ptr(this.handle), 8 * n).slice();
    const out = [];
    for (let i = 0; i < n; i++) {
      const r = v.subarray(8 * i, 8 * i + 8);
      out.push({
        level: r[0],
        kind: r[1] === 0 ? "coarse" : "detail",
        brick: [r[2], r[3], r[4]],
        offset: r[5] + r[6] * 2 ** 32,
        length: r[7],
      });
    }
    return out;
  }

  check() {
    if (this.handle === 0) throw new VolstreamError("decoder was freed");
  }

  /** Checks, decodes and keeps a packet; returns its manifest index. */
  pushPacket(bytes) {
    this.check();
    const i = this.vs.withBuffer(bytes, (p, n) => this.vs.exports.vs_push_packet(this.handle, p, n));
    if (i < 0) this.vs.fail("packet refused");
    return i;
  }

  /**
   * What the packet needs to be decoded by another decoder of the same
   * manifest (a decode worker), so that packets decode in parallel while
   * this one keeps them: `{ state: "held" }` (received here already),
   * `"inline"` (it needs nothing but its bytes: push it here, it decodes
   * fast), `"ready"` with `low`, the low band of its brick to hand to
   * `decodeDetached` (a copy; null when `lowBand` is false, which only
   * asks), or `"waiting"` (a coarser packet it needs is not decoded here
   * yet).
   */
  prepare(bytes, lowBand = true) {
    this.check();
    const e = this.vs.exports;
    const state = this.vs.withBuffer(bytes, (p, n) => e.vs_prepare(this.handle, p, n, lowBand ? 1 : 0));
    if (state < 0) this.vs.fail("packet refused");
    if (state === 2 && !lowBand) return { state: "ready", low: null };
    if (state === 2) {
      const ptr = e.vs_low_ptr(this.handle);
      const len = e.vs_low_len(this.handle);
      return { state: "ready", low: new Int32Array(this.vs.memory.buffer.slice(ptr, ptr + len)) };
    }
    return { state: ["held", "inline", "ready", "waiting"][state] };
  }

  /**
   * Decodes a packet with the low band another decoder's `prepare` gave
   * (null for none), keeping nothing: `{ width, coeffs }`, `coeffs` the
   * coefficients (Int8Array, Int16Array or Int32Array; null when all are
   * zero, width 0) for that decoder's `insertDecoded`.
   */
  decodeDetached(bytes, low = null) {
    this.check();
    const vs = this.vs;
    const e = vs.exports;
    const lowBytes = low == null ? new Uint8Array(0) : new Uint8Array(low.buffer, low.byteOffset, low.byteLength);
    const width = vs.withBuffer(bytes, (p, n) =>
      lowBytes.length === 0
        ? e.vs_decode_detached(this.handle, p, n, 0, 0)
        : vs.withBuffer(lowBytes, (lp, ln) => e.vs_decode_detached(this.handle, p, n, lp, ln)),
    );
    if (width < 0) vs.fail("packet refused");
    if (width === 0) return { width, coeffs: null };
    const ptr = e.vs_coeffs_ptr(this.handle);
    const copy = vs.memory.buffer.slice(ptr, ptr + e.vs_coeffs_len(this.handle));
    const coeffs = width === 1 ? new Int8Array(copy) : width === 2 ? new Int16Array(copy) : new Int32Array(copy);
    return { width, coeffs };
  }

  /**
   * Keeps the coefficients `decodeDetached` gave for the packet `bytes`
   * (and decodes packets pushed before that waited for it); returns its
   * manifest index.
   */
  insertDecoded(bytes, decoded) {
    this.check();
    const vs = this.vs;
    const e = vs.exports;
    const { width, coeffs } = decoded;
    const i = vs.withBuffer(bytes, (p, n) =>
      width === 0 || coeffs == null
        ? e.vs_insert_decoded(this.handle, p, n, 0, 0, 0)
        : vs.withBuffer(new Uint8Array(coeffs.buffer, coeffs.byteOffset, coeffs.byteLength), (cp, cn) =>
            e.vs_insert_decoded(this.handle, p, n, cp, cn, width),
          ),
    );
    if (i < 0) vs.fail("decoded packet refused");
    return i;
  }

  /** Whether packet `index`'s coefficients are here (not waiting for coarser packets). */
  isDecoded(index) {
    this.check();
    const r = this.vs.exports.vs_is_decoded(this.handle, index);
    if (r < 0) this.vs.fail("packet index");
    return r === 1;
  }

  /** Packet indices, in priority order, for `roi` at `target` level. */
  plan(roi, target = 0, context = null) {
    this.check();
    const e = this.vs.exports;
    const n = e.vs_plan(this.handle, ...box(roi, this.manifest), target, context == null ? -1 : context);
    if (n < 0) this.vs.fail("plan refused");
    const ptr = e.vs_plan_ptr(this.handle);
    return Array.from(new Uint32Array(this.vs.memory.buffer, ptr, n));
  }

  /** The finest level available for `roi`, or null. */
  availableLevel(roi = null) {
    this.check();
    const l = this.vs.exports.vs_available_level(this.handle, ...box(roi, this.manifest));
    return l < 0 ? null : l;
  }

  /**
   * The exact level-`level` band on `roi` (level-0 voxels; null for the
   * whole volume): `{ dims: [x, y, z], voxel, level, data }`, `data` the
   * voxel bytes (x fastest, components interleaved, little-endian).
   */
  extract(roi = null, level = 0) {
    const view = this.extractView(roi, level);
    return { ...view, data: view.data.slice() };
  }

  /**
   * `extract` without the copy: `data` is a view into the module's memory,
   * valid only until the next call into the module (any of its decoders),
   * which may reuse or move that memory. For a caller that reads the voxels
   * at once (into a texture, or where they belong): it saves a copy of the
   * whole box.
   */
  extractView(roi = null, level = 0) {
    this.check();
    const e = this.vs.exports;
    if (e.vs_extract(this.handle, level, ...box(roi, this.manifest)) !== 0) this.vs.fail("extract failed");
    const ptr = e.vs_output_ptr(this.handle);
    const len = e.vs_output_len(this.handle);
    const dims = [0, 1, 2].map((a) => e.vs_output_dim(this.handle, a));
    const data = new Uint8Array(this.vs.memory.buffer, ptr, len);
    return { dims, voxel: this.manifest.voxel, level, data };
  }

  /** The best level available for `roi` and the volume there, or null. */
  extractBest(roi = null) {
    const level = this.availableLevel(roi);
    return level == null ? null : this.extract(roi, level);
  }

  /** Packets received so far. */
  get received() {
    return this.vs.exports.vs_received(this.handle);
  }

  /** Bytes of decoded coefficients held in module memory. */
  get coefficientBytes() {
    return this.vs.exports.vs_coefficient_bytes(this.handle);
  }

  /** Releases the decoder's memory. */
  free() {
    if (this.handle !== 0) {
      this.vs.exports.vs_decoder_free(this.handle);
      this.handle = 0;
    }
  }
}
