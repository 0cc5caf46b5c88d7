/**
 * The real WASM decoder (crates/wasm) behind this client's adapter and
 * packet scheduling, on the fixture the codec writes
 * (`cargo run -p volstream-store --example wasm_fixture -- target/wasm-fixture`).
 * Skipped when the module or the fixture has not been built.
 */
import { existsSync, readFileSync } from 'node:fs';
import { join, resolve } from 'node:path';
import { pathToFileURL } from 'node:url';
import { describe, expect, it } from 'vitest';
import type { DecoderModule, ModuleInstance } from '../src/base/decoder';
import { parseManifestText } from '../src/base/manifest';
import type { FromWorker } from '../src/base/messages';
import { fullBox } from '../src/base/roi';
import { PacketTable } from '../src/base/schedule';
import { encodeStream } from '../src/base/stream_frames';
import type { Box, DatasetSummary, Manifest } from '../src/base/types';
import { ModuleDecoder } from '../src/backend/decoder_loader';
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

  it('streams a store through a worker session to the target level', async () => {
    const vs = await instance();
    const s = store('ct_head');
    const roi: Box = [16, 21, 18, 52, 63, 47];
    const source: VolumeSource = {
      listDatasets: () => Promise.resolve([] as DatasetSummary[]),
      manifest: () => Promise.resolve(s.manifest),
      stream: (_id, r, level, context) => {
        const order = new PacketTable(s.manifest).streamOrder(r, level, context);
        const body = encodeStream(order.map((i) => ({ index: i, bytes: bytesOf(s, i) })));
        return Promise.resolve(
          new ReadableStream<Uint8Array>({
            start(ctl) {
              for (let o = 0; o < body.length; o += 1000) ctl.enqueue(body.slice(o, o + 1000));
              ctl.close();
            },
          }),
        );
      },
      packet: (_id, i) => Promise.resolve(bytesOf(s, i)),
    };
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
