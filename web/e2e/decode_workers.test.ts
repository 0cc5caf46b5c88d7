/**
 * Decode workers, timed (`make bench` runs it per volume; not part of the
 * tests): a whole store through the client's own ParallelDecoder, with its
 * helpers on Node's worker_threads (bench/node/decode_helper.mjs, the same
 * messages as src/backend/decode_helper.ts), against the plain module
 * decoder that the client uses without helpers (the decode worker alone,
 * as the per-worker rows of the Node table measure it). Every packet pushed in the manifest's order
 * (coarse first, as a stream sends them), then the volume extracted at
 * level 0 where the decoder leaves it; each output is compared with the
 * original voxels.
 *
 * DECODE_WORKERS_JOB: bench/run.py's node job (decoder_js, wasm, store,
 * raw, runs); DECODE_WORKERS_OUT: where the JSON result goes.
 */
import { readFileSync, writeFileSync } from 'node:fs';
import { cpus } from 'node:os';
import { join } from 'node:path';
import { pathToFileURL } from 'node:url';
import { Worker } from 'node:worker_threads';
import { expect, it } from 'vitest';
import type { DecoderModule, ModuleInstance, VolumeDecoder } from '../src/base/decoder';
import { ModuleDecoder } from '../src/backend/decoder_loader';
import { parseManifestText } from '../src/base/manifest';
import { fullBox } from '../src/base/roi';
import {
  helperCount,
  isDetachable,
  ParallelDecoder,
  WorkerHelper,
  type HelperPort,
  type HelperReply,
  type HelperRequest,
} from '../src/backend/decode_pool';

const jobPath = process.env['DECODE_WORKERS_JOB'];
const outPath = process.env['DECODE_WORKERS_OUT'];

interface Job {
  runs: number;
  raw: string;
  volume_raw?: string;
  volstream: { decoder_js: string; wasm: string; store: string };
}

/** A worker_threads Worker as the helper's port. */
function port(w: Worker): HelperPort {
  const p: HelperPort = {
    onmessage: null,
    onerror: null,
    postMessage: (m: HelperRequest, transfer: Transferable[]) =>
      w.postMessage(m, transfer as unknown as Parameters<Worker['postMessage']>[1]),
    terminate: () => void w.terminate(),
  };
  w.on('message', (data: HelperReply) => p.onmessage?.({ data } as MessageEvent<HelperReply>));
  w.on('error', (e: Error) =>
    p.onerror?.({ message: e.message, preventDefault: () => undefined } as ErrorEvent),
  );
  return p;
}

it.skipIf(!jobPath || !outPath)('times a store with and without decode workers', async () => {
  const job = JSON.parse(readFileSync(jobPath!, 'utf8')) as Job;
  const raw = new Uint8Array(readFileSync(job.volume_raw ?? job.raw));
  const decoderUrl = pathToFileURL(job.volstream.decoder_js).href;
  const mod = (await import(decoderUrl)) as DecoderModule;
  const wasm = await WebAssembly.compile(readFileSync(job.volstream.wasm));
  const vs: ModuleInstance = await mod.loadVolstream(wasm);
  const text = readFileSync(join(job.volstream.store, 'manifest.json'), 'utf8');
  const manifest = parseManifestText(text, 'bench');
  const bin = new Uint8Array(readFileSync(join(job.volstream.store, 'packets.bin')));
  const helpers = helperCount(cpus().length);
  const helperUrl = new URL('../../bench/node/decode_helper.mjs', import.meta.url);

  /**
   * One timed decode: with `n` helpers (started before the clock, as a page
   * starts them with the dataset), or for 0 the plain module decoder, which
   * is what the client uses without helpers.
   */
  const once = async (n: number): Promise<number> => {
    const h = vs.decoder(text);
    if (!isDetachable(h)) throw new Error('the module cannot hand packets out');
    const ready: WorkerHelper[] = [];
    for (let i = 0; i < n; i++) {
      ready.push(new WorkerHelper(port(new Worker(helperUrl)), { decoderUrl, wasm, manifestText: text }));
    }
    const pool =
      n > 0
        ? new ParallelDecoder(
            h,
            manifest.voxel,
            (i) => manifest.packets[i]!.level,
            () => ready.shift()!,
            n,
          )
        : null;
    const d: VolumeDecoder = pool ?? new ModuleDecoder(h, manifest.voxel);
    await new Promise((r) => setTimeout(r, 200)); // helpers up
    const t = performance.now();
    manifest.packets.forEach((p, i) => d.push(i, bin.subarray(p.offset, p.offset + p.length)));
    await d.settled?.();
    const out = d.extract(fullBox(manifest.dims), 0);
    const dt = (performance.now() - t) / 1000;
    const bytes = new Uint8Array(out.buffer, out.byteOffset, out.byteLength);
    expect(bytes.length).toBe(raw.length);
    expect(Buffer.from(bytes).equals(Buffer.from(raw)), 'the decoded volume differs').toBe(true);
    const used = pool?.helpers().decoded ?? 0;
    d.dispose();
    if (n > 0) expect(used, 'the helpers decoded packets').toBeGreaterThan(0);
    return dt;
  };
  await once(0);
  await once(helpers);
  const alone: number[] = [];
  const pooled: number[] = [];
  for (let r = 0; r < job.runs; r++) {
    alone.push(await once(0));
    pooled.push(await once(helpers));
  }
  writeFileSync(
    outPath!,
    JSON.stringify({ helpers, cores: cpus().length, alone_s: alone, pooled_s: pooled }),
  );
});
