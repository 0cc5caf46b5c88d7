/**
 * The real WASM decoder (crates/wasm) behind this client's adapter and
 * packet scheduling, on the fixture the codec writes
 * (`cargo run -p volstream-store --example wasm_fixture -- target/wasm-fixture`).
 * Skipped when the module or the fixture has not been built.
 */
import { existsSync, readFileSync } from 'node:fs';
import { join, resolve } from 'node:path';
import { pathToFileURL } from 'node:url';
import { describe, expect, it, vi } from 'vitest';
import type { DecoderModule, ModuleInstance } from '../src/base/decoder';
import { parseManifestText } from '../src/base/manifest';
import type { FromWorker } from '../src/base/messages';
import { fullBox } from '../src/base/roi';
import { PacketTable } from '../src/base/schedule';
import { encodeStream } from '../src/base/stream_frames';
import type { Box, DatasetSummary, Manifest } from '../src/base/types';
import { DecoderError, ModuleDecoder } from '../src/backend/decoder_loader';
import { helperCount, isDetachable, ParallelDecoder, type DecodeHelper } from '../src/backend/decode_pool';
import type { VolumeSource } from '../src/backend/http_source';
import { Session } from '../src/backend/session';

const root = resolve(__dirname, '../..');
const wasmPath =
  process.env['VOLSTREAM_WASM'] ?? join(root, 'target/wasm32-unknown-unknown/release/volstream_wasm.wasm');
const fixture = process.env['VOLSTREAM_WASM_FIXTURE'] ?? join(root, 'target/wasm-fixture');
const jsPath = join(root, 'crates/wasm/js/decoder.js');
const have = existsSync(wasmPath) && existsSync(join(fixture, 'cases.json')) && existsSync(jsPath);

interface Case {
  store: string;
  roi: { min: [number, number, number]; max: [number, number, number] };
  level: number;
  context: number | null;
  plan: number[];
  expected: string;
}

async function instance(): Promise<ModuleInstance> {
  const m = (await import(pathToFileURL(jsPath).href)) as DecoderModule & {
    loadVolstream(b: Uint8Array): Promise<ModuleInstance>;
  };
  return m.loadVolstream(readFileSync(wasmPath));
}

function store(name: string): { manifest: Manifest; packets: Buffer } {
  const dir = join(fixture, name);
  return {
    manifest: parseManifestText(readFileSync(join(dir, 'manifest.json'), 'utf8'), name),
    packets: readFileSync(join(dir, 'packets.bin')),
  };
}

function bytesOf(s: { manifest: Manifest; packets: Buffer }, i: number): Uint8Array {
  const p = s.manifest.packets[i]!;
  return new Uint8Array(s.packets.buffer, s.packets.byteOffset + p.offset, p.length);
}

const boxOf = (c: Case): Box => [...c.roi.min, ...c.roi.max] as unknown as Box;

/** A source that streams a fixture store in chunks of `chunk` bytes. */
function sourceOf(s: { manifest: Manifest; packets: Buffer }, chunk: number): VolumeSource {
  return {
    listDatasets: () => Promise.resolve([] as DatasetSummary[]),
    manifest: () => Promise.resolve(s.manifest),
    stream: (_id, r, level, context) => {
      const order = new PacketTable(s.manifest).streamOrder(r, level, context);
      const body = encodeStream(order.map((i) => ({ index: i, bytes: bytesOf(s, i) })));
      return Promise.resolve(
        new ReadableStream<Uint8Array>({
          start(ctl) {
            for (let o = 0; o < body.length; o += chunk) ctl.enqueue(body.slice(o, o + chunk));
            ctl.close();
          },
        }),
      );
    },
    packet: (_id, i) => Promise.resolve(bytesOf(s, i)),
  };
}

describe.skipIf(!have)('the WASM decoder behind the client', () => {
  const cases = have ? (JSON.parse(readFileSync(join(fixture, 'cases.json'), 'utf8')) as Case[]) : [];

  it('the client needs exactly the packets the codec plans', () => {
    for (const c of cases) {
      const { manifest } = store(c.store);
      const t = new PacketTable(manifest);
      const roi = boxOf(c);
      const want = new Set(c.plan);
      const need = new Set(t.needed(roi, c.level));
      if (c.context !== null) t.needed(fullBox(manifest.dims), c.context).forEach((i) => need.add(i));
      expect(need, `${c.store} ${c.expected}`).toEqual(want);
      const order = t.streamOrder(roi, c.level, c.context ?? manifest.levels);
      expect(new Set(order), `${c.store} ${c.expected} order`).toEqual(want);
    }
  });

  it('decodes every case bit for bit through the adapter', async () => {
    const vs = await instance();
    for (const c of cases) {
      const s = store(c.store);
      const d = new ModuleDecoder(vs.decoder(s.manifest.text), s.manifest.voxel);
      const t = new PacketTable(s.manifest);
      const roi = boxOf(c);
      for (const i of c.plan) d.push(i, bytesOf(s, i));
      expect(d.completeLevel(roi)).toBeLessThanOrEqual(c.level);
      const held = new Set(c.plan);
      expect(t.completeLevel(roi, (i) => held.has(i))).toBe(d.completeLevel(roi));
      const got = d.extract(roi, c.level);
      const want = readFileSync(join(fixture, c.expected));
      expect(Buffer.from(got.buffer, got.byteOffset, got.byteLength).equals(want), c.expected).toBe(true);
      // A view into the module's memory (extractView), not a copy of the box.
      expect(got.buffer.byteLength, c.expected).toBeGreaterThan(got.byteLength);
      d.dispose();
    }
  });

  it('says which packets pushed are decoded (one that came before its coarser ones waits)', async () => {
    const vs = await instance();
    const s = store('u16');
    const c = cases.find((x) => x.store === 'u16' && x.level === 0 && x.context === null)!;
    const d = new ModuleDecoder(vs.decoder(s.manifest.text), s.manifest.voxel);
    const finest = [...c.plan].reverse();
    d.push(finest[0]!, bytesOf(s, finest[0]!));
    expect(d.isDecoded(finest[0]!)).toBe(false);
    for (const i of finest.slice(1)) d.push(i, bytesOf(s, i));
    expect(c.plan.every((i) => d.isDecoded(i))).toBe(true);
    d.dispose();
  });

  it('streams a store through a worker session to the target level', async () => {
    const vs = await instance();
    const s = store('ct_head');
    const roi: Box = [16, 21, 18, 52, 63, 47];
    const source = sourceOf(s, 1000);
    const posts: FromWorker[] = [];
    const session = new Session(
      s.manifest,
      new ModuleDecoder(vs.decoder(s.manifest.text), 'i16'),
      source,
      (m) => posts.push(m),
    );
    await session.request({ requestId: 1, roi, roiLevel: 0, contextLevel: s.manifest.levels });
    expect(posts.filter((p) => p.type === 'error')).toEqual([]);
    const last = posts.filter((p) => p.type === 'progress').pop();
    expect(last && last.type === 'progress' && last.done && last.roiComplete).toBe(0);
    const vols = posts.filter((p) => p.type === 'volume');
    expect(vols.some((v) => v.type === 'volume' && v.layer === 'roi' && v.level === 0)).toBe(true);
    session.close();
  });
});

/** In-process helpers: decoders of the same manifest, answering after a few ticks, out of order. */
function helpersOf(
  vs: ModuleInstance,
  s: { manifest: Manifest },
  opts: { failOn?: number; log?: number[] } = {},
): () => DecodeHelper {
  let made = 0;
  return () => {
    const d = vs.decoder(s.manifest.text);
    const salt = made++;
    let calls = 0;
    return {
      decode(bytes, low) {
        const wait = ((calls++ * 7 + salt * 3) % 5) + 1;
        return new Promise((resolve, reject) => {
          setTimeout(() => {
            opts.log?.push(salt);
            if (opts.failOn !== undefined && low !== null && calls > opts.failOn) {
              reject(new Error('crc32c mismatch (a damaged packet)'));
              return;
            }
            try {
              resolve(d.decodeDetached!(bytes, low));
            } catch (e) {
              reject(e instanceof Error ? e : new Error(String(e)));
            }
          }, wait);
        });
      },
      terminate: () => d.free(),
    };
  };
}

function parallel(vs: ModuleInstance, s: { manifest: Manifest }, helpers: number, make = helpersOf(vs, s)) {
  const h = vs.decoder(s.manifest.text);
  if (!isDetachable(h)) throw new Error('the module cannot hand packets out');
  return new ParallelDecoder(h, s.manifest.voxel, (i) => s.manifest.packets[i]!.level, make, helpers);
}

describe.skipIf(!have)('packets decoded by helpers beside the decode worker', () => {
  const cases = have ? (JSON.parse(readFileSync(join(fixture, 'cases.json'), 'utf8')) as Case[]) : [];

  it('decodes every case bit for bit, with 0, 1 and 3 helpers, in plan order and finest first', async () => {
    const vs = await instance();
    for (const helpers of [0, 1, 3]) {
      for (const c of cases) {
        for (const order of [c.plan, [...c.plan].reverse()]) {
          const s = store(c.store);
          const log: number[] = [];
          const d = parallel(vs, s, helpers, helpersOf(vs, s, { log }));
          for (const i of order) d.push(i, bytesOf(s, i));
          await d.settled();
          for (const i of c.plan) expect(d.isDecoded(i), `${c.expected} packet ${i}`).toBe(true);
          const got = d.extract(boxOf(c), c.level);
          const want = readFileSync(join(fixture, c.expected));
          expect(Buffer.from(got.buffer, got.byteOffset, got.byteLength).equals(want), c.expected).toBe(true);
          if (helpers === 0) expect(log).toEqual([]);
          d.dispose();
        }
      }
    }
  });

  it('spreads a level over the helpers and streams to the final volume through a session', async () => {
    const vs = await instance();
    const s = store('u16');
    const c = cases.find((x) => x.store === 'u16' && x.level === 0 && x.context === null)!;
    const log: number[] = [];
    const decoder = parallel(vs, s, 3, helpersOf(vs, s, { log }));
    const source = sourceOf(s, 700);
    const posts: FromWorker[] = [];
    const session = new Session(s.manifest, decoder, source, (m) => posts.push(m), { extractIntervalMs: 0 });
    await session.request({ requestId: 1, roi: boxOf(c), roiLevel: 0, contextLevel: s.manifest.levels });
    expect(posts.filter((p) => p.type === 'error')).toEqual([]);
    expect(new Set(log).size, 'every helper took packets').toBe(3);
    const last = posts.filter((p) => p.type === 'progress').pop();
    expect(last && last.type === 'progress' && last.done && last.roiComplete).toBe(0);
    const roi = posts.filter((p) => p.type === 'volume' && p.layer === 'roi');
    const final = roi.pop();
    expect(final && final.type === 'volume' && final.final && final.level).toBe(0);
    expect(decoder.isDecoded(c.plan[c.plan.length - 1]!)).toBe(true);
    session.close();
  });

  it('a helper that fails fails the request with a decoder error naming the packet', async () => {
    const vs = await instance();
    const s = store('u16');
    const c = cases.find((x) => x.store === 'u16' && x.level === 0 && x.context === null)!;
    const d = parallel(vs, s, 2, helpersOf(vs, s, { failOn: 2 }));
    for (const i of c.plan) {
      try {
        d.push(i, bytesOf(s, i));
      } catch {
        break; // the first failure, once known, refuses later packets
      }
    }
    const err = await d.settled().then(
      () => null,
      (e: unknown) => e,
    );
    expect(err).toBeInstanceOf(DecoderError);
    expect(String(err)).toMatch(/packet \d+: crc32c mismatch/);
    expect(() => d.push(c.plan[0]!, bytesOf(s, c.plan[0]!))).toThrow(/crc32c/);
    d.dispose();
  });

  it("decodes with a browser's task queue (a MessageChannel, no setImmediate)", async () => {
    const vs = await instance();
    const s = store('u16');
    const c = cases.find((x) => x.store === 'u16' && x.level === 0 && x.context === null)!;
    vi.stubGlobal('setImmediate', undefined);
    try {
      const d = parallel(vs, s, 1);
      for (const i of c.plan) d.push(i, bytesOf(s, i));
      await d.settled();
      const got = d.extract(boxOf(c), c.level);
      const want = readFileSync(join(fixture, c.expected));
      expect(Buffer.from(got.buffer, got.byteOffset, got.byteLength).equals(want)).toBe(true);
      d.dispose();
    } finally {
      vi.unstubAllGlobals();
    }
  });

  it('uses one helper per other core, at most seven', () => {
    expect([undefined, 1, 2, 4, 16].map(helperCount)).toEqual([0, 0, 1, 3, 7]);
  });
});
