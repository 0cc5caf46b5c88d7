// Node test: the WASM decoder against the native one, bit for bit.
//
// Needs the module and the fixture built first:
//   cargo build -p volstream-wasm --target wasm32-unknown-unknown --release
//   cargo run -p volstream-store --example wasm_fixture -- target/wasm-fixture
//   node --test crates/wasm/js/
// Paths can be overridden with VOLSTREAM_WASM and VOLSTREAM_WASM_FIXTURE.

import { test } from "node:test";
import assert from "node:assert/strict";
import { readFileSync, existsSync } from "node:fs";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import { loadVolstream, VolstreamError } from "./decoder.js";

const root = resolve(dirname(fileURLToPath(import.meta.url)), "../../..");
const wasmPath = process.env.VOLSTREAM_WASM ?? join(root, "target/wasm32-unknown-unknown/release/volstream_wasm.wasm");
const fixture = process.env.VOLSTREAM_WASM_FIXTURE ?? join(root, "target/wasm-fixture");

for (const [what, path, how] of [
  ["module", wasmPath, "cargo build -p volstream-wasm --target wasm32-unknown-unknown --release"],
  ["fixture", join(fixture, "cases.json"), "cargo run -p volstream-store --example wasm_fixture -- target/wasm-fixture"],
]) {
  if (!existsSync(path)) throw new Error(`the ${what} ${path} is missing: run \`${how}\` first`);
}

const vs = await loadVolstream(readFileSync(wasmPath));
const cases = JSON.parse(readFileSync(join(fixture, "cases.json"), "utf8"));

function storeOf(name) {
  const dir = join(fixture, name);
  const manifestText = readFileSync(join(dir, "manifest.json"), "utf8");
  const packets = readFileSync(join(dir, "packets.bin"));
  return { manifestText, packets };
}

function packetBytes(store, entry) {
  return new Uint8Array(store.packets.buffer, store.packets.byteOffset + entry.offset, entry.length);
}

for (const c of cases) {
  const label = `${c.store} roi ${c.roi.min}..${c.roi.max} level ${c.level} context ${c.context}`;
  test(`wasm decode equals native: ${label}`, () => {
    const store = storeOf(c.store);
    const dec = vs.decoder(store.manifestText);
    try {
      const plan = dec.plan(c.roi, c.level, c.context);
      assert.deepEqual(plan, c.plan, "plan");
      assert.equal(dec.availableLevel(c.roi), null);
      // Arrival order scrambled: last first.
      for (const i of [...plan].reverse()) {
        assert.equal(dec.pushPacket(packetBytes(store, dec.packets[i])), i);
      }
      assert.equal(dec.received, plan.length);
      assert.ok(dec.availableLevel(c.roi) <= c.level);
      const out = dec.extract(c.roi, c.level);
      assert.deepEqual(out.dims, c.dims);
      assert.equal(out.voxel, c.voxel);
      const expected = readFileSync(join(fixture, c.expected));
      assert.equal(out.data.length, expected.length);
      assert.ok(Buffer.from(out.data).equals(expected), "bytes differ from the native decode");
      // The view is the same bytes, in the module's memory, until the next call.
      const view = dec.extractView(c.roi, c.level);
      assert.deepEqual(view.dims, c.dims);
      assert.equal(view.data.buffer, vs.memory.buffer);
      assert.ok(Buffer.from(view.data).equals(expected), "view differs from the copy");
      assert.notEqual(out.data.buffer, vs.memory.buffer, "extract copies");
    } finally {
      dec.free();
    }
  });
}

test("whole stores decode progressively to the original", () => {
  for (const name of new Set(cases.map((c) => c.store))) {
    const store = storeOf(name);
    const dec = vs.decoder(store.manifestText);
    const full = cases.find((c) => c.store === name && c.level === 0 && c.context == null);
    let last = Infinity;
    dec.packets.forEach((e) => {
      dec.pushPacket(packetBytes(store, e));
      const l = dec.availableLevel(null);
      if (l != null) {
        assert.ok(l <= last, "levels only get finer");
        last = l;
      }
    });
    assert.equal(last, 0);
    const best = dec.extractBest(null);
    assert.equal(best.level, 0);
    if (full && full.roi.min.every((v) => v === 0)) {
      assert.ok(Buffer.from(best.data).equals(readFileSync(join(fixture, full.expected))));
    }
    dec.free();
  }
});

test("damaged packets and manifests are refused with a message", () => {
  const store = storeOf(cases[0].store);
  const dec = vs.decoder(store.manifestText);
  const good = packetBytes(store, dec.packets[0]).slice();
  const bad = good.slice();
  bad[bad.length - 10] ^= 0x40;
  assert.throws(() => dec.pushPacket(bad), (e) => e instanceof VolstreamError && /crc32c/.test(e.message));
  assert.throws(() => dec.pushPacket(new Uint8Array(3)), /shorter/);
  assert.throws(() => dec.extract(null, 0), /has not been received/);
  assert.throws(() => dec.plan({ min: [0, 0, 0], max: [1e6, 1, 1] }, 0), /roi/);
  dec.free();
  assert.throws(() => dec.pushPacket(good), /freed/);
  const tampered = store.manifestText.replace('"brick":', '"brick": ');
  // Whitespace does not change the content, so the checksum still holds.
  vs.decoder(tampered).free();
  const changed = store.manifestText.replace(/"original_bytes":(\d+)/, (_, l) => `"original_bytes":${Number(l) + 1}`);
  assert.throws(() => vs.decoder(changed), /checksum/);
  // A packet index that does not fit the geometry is refused by its count.
  const short = store.manifestText.replace(/"packet_lengths":\[\d+,/, '"packet_lengths":[');
  assert.throws(() => vs.decoder(short), /packet_lengths/);
  assert.throws(() => vs.decoder("{"), /manifest JSON/);
});

test("packets decoded by a second decoder (a decode worker) equal pushed ones", () => {
  let detached = 0;
  for (const name of new Set(cases.map((c) => c.store))) {
    const store = storeOf(name);
    const full = cases.find((c) => c.store === name && c.level === 0 && c.context == null);
    const helper = vs.decoder(store.manifestText);
    const n = helper.packets.length;
    // In stream order (coarse first) every codec-2 detail packet goes out
    // with its low band; finest first, they wait (pushed here, decoded when
    // their coarser packets arrive).
    const streamOrder = [...helper.packets.keys()];
    let main;
    for (const order of [streamOrder, [...streamOrder].reverse()]) {
      main?.free();
      main = vs.decoder(store.manifestText);
      const waiting = [];
      for (const i of order) {
        const bytes = packetBytes(store, main.packets[i]);
        const p = main.prepare(bytes);
        if (p.state === "waiting") {
          assert.equal(main.pushPacket(bytes), i);
          assert.equal(main.isDecoded(i), false);
          waiting.push(i);
        } else if (p.state === "ready") {
          detached++;
          assert.deepEqual(main.prepare(bytes, false), { state: "ready", low: null }, "asking only");
          assert.ok(p.low instanceof Int32Array && p.low.length > 0);
          assert.notEqual(p.low.buffer, vs.memory.buffer, "the low band is a copy");
          const d = helper.decodeDetached(bytes, p.low);
          assert.equal(main.insertDecoded(bytes, d), i);
        } else {
          assert.equal(p.state, "inline");
          // Inline packets may go through a worker too (no low band).
          assert.equal(main.insertDecoded(bytes, helper.decodeDetached(bytes, null)), i);
        }
        if (!waiting.includes(i)) assert.equal(main.isDecoded(i), true);
        assert.equal(main.prepare(bytes).state, "held");
      }
      assert.ok(waiting.every((i) => main.isDecoded(i)), "waiting packets decode once their ancestors are in");
      assert.equal(main.received, n);
      assert.equal(helper.received, 0, "the helper keeps nothing");
      if (full && full.roi.min.every((v) => v === 0)) {
        const out = main.extract(full.roi, 0);
        assert.ok(Buffer.from(out.data).equals(readFileSync(join(fixture, full.expected))), `${name}: bytes differ`);
      }
    }
    // Refusals: a packet with a low band it does not need, a damaged one.
    const coarse = main.packets.findIndex((e) => e.kind === "coarse");
    const cb = packetBytes(store, main.packets[coarse]);
    assert.throws(() => helper.decodeDetached(cb, new Int32Array(8)), /low band/);
    const bad = cb.slice();
    bad[bad.length - 10] ^= 0x40;
    assert.throws(() => main.prepare(bad), /crc32c/);
    assert.throws(() => main.isDecoded(n), /not in the manifest/);
    main.free();
    helper.free();
  }
  assert.ok(detached > 0, "some packets needed a low band");
});
