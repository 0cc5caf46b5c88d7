// Browser-side decoders, timed in Node: volstream's WASM decoder
// (crates/wasm/js/decoder.js) against OpenJPH's WASM build
// (@cornerstonejs/codec-openjph) and pure-JS zstd (fzstd). Called by
// bench/run.py with one JSON job file; prints one JSON object.
//
//   node bench/node/decode.mjs JOB.json
//
// Job: {"runs", "raw" (the original voxels, x fastest), "original_bytes",
//       "volstream": {"decoder_js", "wasm", "store", "store_zstd", "store_fast"},
//       "htj2k": {"file", "lengths": [...], "slice_bytes"},
//       "zstd": {"file"}}
// Each decoder's output is compared with the original bytes, every run.

import { readFileSync } from "node:fs";
import { createRequire } from "node:module";
import { join } from "node:path";
import { pathToFileURL } from "node:url";
import { decompress as zstdDecompress } from "fzstd";

const require = createRequire(import.meta.url);
const job = JSON.parse(readFileSync(process.argv[2], "utf8"));
const raw = new Uint8Array(readFileSync(job.raw));
const now = () => Number(process.hrtime.bigint()) / 1e9;

function same(a, b, what) {
  if (a.length !== b.length) throw new Error(`${what}: ${a.length} bytes, expected ${b.length}`);
  for (let i = 0; i < a.length; i++) {
    if (a[i] !== b[i]) throw new Error(`${what}: byte ${i} differs`);
  }
}

// Modules are instantiated once; each decoder runs once untimed (the
// engine's optimising tier then has the hot code), then the timed runs
// alternate between the three.
const { loadVolstream } = await import(pathToFileURL(job.volstream.decoder_js).href);
const vs = await loadVolstream(readFileSync(job.volstream.wasm));
function readStore(dir) {
  return {
    manifest: readFileSync(join(dir, "manifest.json"), "utf8"),
    bin: new Uint8Array(readFileSync(join(dir, "packets.bin"))),
  };
}

// A whole store through the WASM decoder: every packet pushed, then the
// volume extracted at level 0 and read where the decoder left it, as the
// web client's worker does (`extractView`: it packs the voxels into a
// texture from the module's memory, without copying the volume out first).
function volstreamOf(store, what) {
  return () => {
    const t = now();
    const dec = vs.decoder(store.manifest);
    for (const p of dec.packets) dec.pushPacket(store.bin.subarray(p.offset, p.offset + p.length));
    const out = dec.extractView(null, 0);
    const dt = now() - t;
    same(out.data, raw, what); // before the next call into the module
    dec.free();
    return dt;
  };
}
const store = readStore(job.volstream.store);
const storeZstd = job.volstream.store_zstd ? readStore(job.volstream.store_zstd) : null;
const storeFast = job.volstream.store_fast ? readStore(job.volstream.store_fast) : null;

const ojph = await require("@cornerstonejs/codec-openjph")();
const all = new Uint8Array(readFileSync(job.htj2k.file));
const slices = [];
{
  let off = 0;
  for (const n of job.htj2k.lengths) {
    slices.push(all.subarray(off, off + n));
    off += n;
  }
}
const sliceBytes = job.htj2k.slice_bytes;

function openjph() {
  const outs = [];
  const t = now();
  const dec = new ojph.HTJ2KDecoder();
  for (const s of slices) {
    dec.getEncodedBuffer(s.length).set(s);
    dec.decode();
    // Copy out, as a viewer would before the next frame reuses the buffer.
    outs.push(dec.getDecodedBuffer().slice());
  }
  const dt = now() - t;
  dec.delete();
  outs.forEach((o, i) =>
    same(o, raw.subarray(i * sliceBytes, (i + 1) * sliceBytes), `openjph slice ${i}`),
  );
  return dt;
}

const zst = new Uint8Array(readFileSync(job.zstd.file));

function fzstd() {
  const t = now();
  const out = zstdDecompress(zst);
  const dt = now() - t;
  same(out, raw, "fzstd");
  return dt;
}

const decoders = { volstream_wasm: volstreamOf(store, "volstream wasm") };
const sizes = { volstream_wasm: store.bin.length };
if (storeZstd) {
  decoders.volstream_zstd_wasm = volstreamOf(storeZstd, "volstream wasm, codec 1");
  sizes.volstream_zstd_wasm = storeZstd.bin.length;
}
if (storeFast) {
  decoders.volstream_fast_wasm = volstreamOf(storeFast, "volstream wasm, fast tier");
  sizes.volstream_fast_wasm = storeFast.bin.length;
}
Object.assign(decoders, { openjph_wasm: openjph, fzstd });
Object.assign(sizes, { openjph_wasm: all.length, fzstd: zst.length });
const res = { node: process.version };
for (const [k, f] of Object.entries(decoders)) {
  f();
  res[k] = { compressed_bytes: sizes[k], decode_s: [] };
}
for (let r = 0; r < job.runs; r++) {
  for (const [k, f] of Object.entries(decoders)) res[k].decode_s.push(f());
}
console.log(JSON.stringify(res));
