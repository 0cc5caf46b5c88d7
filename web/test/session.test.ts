import { describe, expect, it } from 'vitest';
import { parseManifest } from '../src/base/manifest';
import type { FromWorker, VolumeMessage } from '../src/base/messages';
import { fullBox, levelDims } from '../src/base/roi';
import { PacketTable } from '../src/base/schedule';
import { encodeStream } from '../src/base/stream_frames';
import type { Box, DatasetSummary, Manifest } from '../src/base/types';
import { ServerError, type VolumeSource } from '../src/backend/http_source';
import { DeferredDecoder } from '../src/backend/decoder_loader';
import { Session } from '../src/backend/session';
import { MockVolumeDecoder } from '../e2e/mock/mock_decoder';
import { mockManifest, mockPacket } from '../e2e/mock/mock_store';

const raw = mockManifest({ id: 'p', name: 'p', dims: [96, 80, 72], voxel: 'i16', brick: 16 });
const manifest = parseManifest(raw, 'p');

/** A source that serves the mock store, optionally stalling after some bytes. */
class FakeSource implements VolumeSource {
  readonly opened: Array<{ roi: Box; level: number; context: number; signal: AbortSignal }> = [];
  /** Packets fetched one by one. */
  readonly single: number[] = [];
  /** 503 answers still to give before streaming. */
  busy: number;
  constructor(
    private readonly opts: { stallAfter?: number; cut?: boolean; chunk?: number; busy?: number } = {},
  ) {
    this.busy = opts.busy ?? 0;
  }
  packet(_id: string, index: number): Promise<Uint8Array> {
    this.single.push(index);
    return Promise.resolve(mockPacket(raw, index));
  }
  listDatasets(): Promise<DatasetSummary[]> {
    return Promise.resolve([]);
  }
  manifest(): Promise<Manifest> {
    return Promise.resolve(manifest);
  }
  stream(
    _id: string,
    roi: Box,
    level: number,
    context: number,
    signal: AbortSignal,
  ): Promise<ReadableStream<Uint8Array>> {
    if (this.busy > 0) {
      this.busy--;
      return Promise.reject(
        new ServerError(
          'streaming p: HTTP 503',
          503,
          '1',
          'too many concurrent streams (limit 1); retry shortly',
        ),
      );
    }
    this.opened.push({ roi, level, context, signal });
    const order = new PacketTable(manifest).streamOrder(roi, level, context);
    const body = encodeStream(
      order.map((i) => ({ index: i, bytes: mockPacket(raw, i) })),
      { withEnd: !this.opts.cut },
    );
    const chunk = this.opts.chunk ?? 4096;
    const stallAfter = this.opts.stallAfter ?? Infinity;
    let at = 0;
    return Promise.resolve(
      new ReadableStream<Uint8Array>({
        pull: async (ctl) => {
          if (at >= stallAfter) {
            await new Promise<void>((resolve) => signal.addEventListener('abort', () => resolve()));
            ctl.error(new DOMException('aborted', 'AbortError'));
            return;
          }
          if (at >= body.length) {
            ctl.close();
            return;
          }
          ctl.enqueue(body.slice(at, at + chunk));
          at += chunk;
        },
      }),
    );
  }
}

function run(
  source: FakeSource,
  sleep?: (ms: number, signal?: AbortSignal) => Promise<void>,
): { session: Session; posts: FromWorker[]; decoder: MockVolumeDecoder } {
  const posts: FromWorker[] = [];
  const decoder = new MockVolumeDecoder(JSON.stringify(raw));
  const session = new Session(manifest, decoder, source, (m) => posts.push(m), {
    extractIntervalMs: 0,
    ...(sleep ? { sleep } : {}),
  });
  return { session, posts, decoder };
}

const volumes = (posts: FromWorker[]): VolumeMessage[] =>
  posts.filter((p): p is VolumeMessage => p.type === 'volume');

describe('worker session', () => {
  it('opens the stream before the decoder is ready, and decodes once it is', async () => {
    const source = new FakeSource();
    const posts: FromWorker[] = [];
    let resolve!: (d: MockVolumeDecoder) => void;
    const made = new Promise<MockVolumeDecoder>((r) => (resolve = r));
    const session = new Session(manifest, new DeferredDecoder(made), source, (m) => posts.push(m), {
      extractIntervalMs: 0,
      ready: made,
    });
    const roi: Box = [20, 20, 20, 60, 50, 40];
    const done = session.request({ requestId: 1, roi, roiLevel: 0, contextLevel: 1 });
    await new Promise((r) => setTimeout(r, 10));
    // The stream is open (the overview on its way); nothing decoded yet.
    expect(source.opened).toHaveLength(1);
    expect(volumes(posts)).toHaveLength(0);
    resolve(new MockVolumeDecoder(JSON.stringify(raw)));
    await done;
    const v = volumes(posts);
    expect(v[0]!.layer).toBe('context');
    expect(v[0]!.level).toBe(manifest.levels);
    expect(v[v.length - 1]!.final).toBe(true);
    expect(posts.some((p) => p.type === 'error')).toBe(false);
  });

  it('a decoder that fails reports the error on the request waiting for it', async () => {
    const posts: FromWorker[] = [];
    const made = Promise.reject(new Error('cannot instantiate the decoder: boom'));
    made.catch(() => undefined);
    const session = new Session(manifest, new DeferredDecoder(made), new FakeSource(), (m) => posts.push(m), {
      ready: made,
    });
    await session.request({ requestId: 1, roi: [0, 0, 0, 8, 8, 8], roiLevel: 0, contextLevel: 1 });
    const err = posts.find((p) => p.type === 'error');
    expect(err && err.type === 'error' && err.message).toContain('boom');
  });

  it('refines the context and the ROI progressively to the target levels', async () => {
    const { session, posts } = run(new FakeSource());
    const roi: Box = [20, 20, 20, 60, 50, 40];
    await session.request({ requestId: 1, roi, roiLevel: 0, contextLevel: 1 });
    const v = volumes(posts);
    const ctx = v.filter((m) => m.layer === 'context').map((m) => m.level);
    const roiLevels = v.filter((m) => m.layer === 'roi').map((m) => m.level);
    expect(ctx[0]).toBe(manifest.levels);
    expect(ctx[ctx.length - 1]).toBe(1);
    expect(roiLevels[roiLevels.length - 1]).toBe(0);
    for (let i = 1; i < ctx.length; i++) expect(ctx[i]!).toBeLessThan(ctx[i - 1]!);
    const last = v[v.length - 1]!;
    expect(last.final).toBe(true);
    expect(last.format).toBe('r16f');
    expect(last.data.byteLength).toBe(40 * 30 * 20 * 2);
    const ctxMsg = v.find((m) => m.layer === 'context' && m.level === 1)!;
    expect(ctxMsg.size).toEqual(levelDims(manifest.dims, 1));
    expect(ctxMsg.box0).toEqual(fullBox(manifest.dims));
    const prog = posts.filter((p) => p.type === 'progress');
    const end = prog[prog.length - 1]!;
    expect(end.type === 'progress' && end.done && end.received === end.total).toBe(true);
    expect(end.type === 'progress' && end.roiComplete).toBe(0);
  });

  it('a new request aborts the stream in flight and keeps what it had', async () => {
    const source = new FakeSource({ stallAfter: 76000, chunk: 8192 });
    const { session, posts, decoder } = run(source);
    const first = session.request({ requestId: 1, roi: [0, 0, 0, 30, 30, 30], roiLevel: 0, contextLevel: 1 });
    await new Promise((r) => setTimeout(r, 20));
    expect(source.opened).toHaveLength(1);
    const heldBefore = decoder.pushed.length;
    expect(heldBefore).toBeGreaterThan(0);
    const second = session.request({
      requestId: 2,
      roi: [50, 40, 30, 90, 80, 70],
      roiLevel: 0,
      contextLevel: 1,
    });
    await first;
    expect(source.opened[0]!.signal.aborted).toBe(true);
    const ab = posts.find((p) => p.type === 'aborted' && p.requestId === 1);
    expect(ab).toMatchObject({ phase: 'streaming', signalAborted: true });
    // Mid-stream: some packets in, not all.
    expect(ab && ab.type === 'aborted' && ab.received).toBeGreaterThan(0);
    expect(ab && ab.type === 'aborted' && ab.received).toBeLessThan(
      ab && ab.type === 'aborted' ? ab.total : 0,
    );
    expect(posts.some((p) => p.type === 'error')).toBe(false);
    await new Promise((r) => setTimeout(r, 20));
    expect(source.opened).toHaveLength(2);
    expect(source.opened[1]!.signal.aborted).toBe(false);
    // No packet is pushed twice.
    expect(new Set(decoder.pushed).size).toBe(decoder.pushed.length);
    session.close();
    await second;
  });

  it('reports a body cut before its end frame', async () => {
    const { session, posts } = run(new FakeSource({ cut: true }));
    await session.request({ requestId: 3, roi: [0, 0, 0, 10, 10, 10], roiLevel: 0, contextLevel: 2 });
    const err = posts.find((p) => p.type === 'error');
    expect(err && err.type === 'error' && err.source).toBe('stream');
    expect(err && err.type === 'error' && err.message).toMatch(/cut before the end frame/);
  });

  it('answers from held packets without a stream when it can', async () => {
    const source = new FakeSource();
    const { session, posts } = run(source);
    const roi: Box = [20, 20, 20, 60, 50, 40];
    await session.request({ requestId: 1, roi, roiLevel: 0, contextLevel: 1 });
    await session.request({ requestId: 2, roi: [25, 25, 25, 50, 45, 35], roiLevel: 0, contextLevel: 1 });
    expect(source.opened).toHaveLength(1);
    const last = volumes(posts).pop()!;
    expect(last.requestId).toBe(2);
    expect(last.layer).toBe('roi');
    expect(last.level).toBe(0);
  });

  it('waits out 503 + Retry-After, telling the page, then streams', async () => {
    const source = new FakeSource({ busy: 2 });
    const slept: number[] = [];
    const { session, posts } = run(source, (ms) => {
      slept.push(ms);
      return Promise.resolve();
    });
    await session.request({ requestId: 1, roi: [20, 20, 20, 60, 50, 40], roiLevel: 0, contextLevel: 1 });
    expect(slept).toEqual([1000, 1000]);
    const waits = posts.filter((p) => p.type === 'waiting');
    expect(waits).toHaveLength(2);
    expect(waits[0]).toMatchObject({ requestId: 1, what: 'stream', status: 503, attempt: 1, delayMs: 1000 });
    expect(waits[0]!.type === 'waiting' && waits[0]!.reason).toMatch(/too many concurrent streams/);
    expect(source.opened).toHaveLength(1);
    expect(posts.some((p) => p.type === 'error')).toBe(false);
    const end = posts.filter((p) => p.type === 'progress').pop()!;
    expect(end.type === 'progress' && end.done).toBe(true);
  });

  it('a new request cancels a wait for a retry', async () => {
    const source = new FakeSource({ busy: 1 });
    const { session, posts } = run(source); // the real, abortable sleep (1 s)
    const first = session.request({ requestId: 1, roi: [0, 0, 0, 30, 30, 30], roiLevel: 0, contextLevel: 1 });
    await new Promise((r) => setTimeout(r, 20));
    expect(posts.some((p) => p.type === 'waiting' && p.requestId === 1)).toBe(true);
    const second = session.request({
      requestId: 2,
      roi: [50, 40, 30, 90, 80, 70],
      roiLevel: 0,
      contextLevel: 1,
    });
    await first;
    const ab = posts.find((p) => p.type === 'aborted');
    expect(ab).toMatchObject({ requestId: 1, phase: 'waiting', signalAborted: true });
    await second;
    expect(source.opened).toHaveLength(1);
    expect(source.opened[0]!.roi).toEqual([50, 40, 30, 90, 80, 70]);
    expect(posts.some((p) => p.type === 'error')).toBe(false);
  });

  it('fetches the few packets it lacks one by one rather than re-streaming what it holds', async () => {
    const big = mockManifest({ id: 'q', name: 'q', dims: [128, 128, 96], voxel: 'u8', brick: 16 });
    const m = parseManifest(big, 'q');
    const source = new FakeSource();
    // A source over the bigger store.
    source.stream = (_id, roi, level, context, signal) => {
      source.opened.push({ roi, level, context, signal });
      const order = new PacketTable(m).streamOrder(roi, level, context);
      const body = encodeStream(order.map((i) => ({ index: i, bytes: mockPacket(big, i) })));
      return Promise.resolve(
        new ReadableStream<Uint8Array>({
          start(ctl) {
            ctl.enqueue(body);
            ctl.close();
          },
        }),
      );
    };
    source.packet = (_id, index) => {
      source.single.push(index);
      return Promise.resolve(mockPacket(big, index));
    };
    const posts: FromWorker[] = [];
    const decoder = new MockVolumeDecoder(JSON.stringify(big));
    const session = new Session(m, decoder, source, (p) => posts.push(p), { extractIntervalMs: 0 });
    const table = new PacketTable(m);
    const a: Box = [32, 32, 32, 64, 64, 64];
    await session.request({ requestId: 1, roi: a, roiLevel: 0, contextLevel: 1 });
    expect(source.opened).toHaveLength(1);
    // A neighbouring ROI: the context and most coarse packets are held already.
    const b: Box = [48, 32, 32, 80, 64, 64];
    const lacking = table.streamOrder(b, 0, 1).filter((i) => !table.streamOrder(a, 0, 1).includes(i));
    expect(lacking.length).toBeGreaterThan(0);
    await session.request({ requestId: 2, roi: b, roiLevel: 0, contextLevel: 1 });
    expect(source.opened).toHaveLength(1); // no second stream
    expect(source.single).toEqual(lacking); // exactly the lacking ones, in priority order
    expect(new Set(decoder.pushed).size).toBe(decoder.pushed.length);
    const end = posts.filter((p) => p.type === 'progress' && p.requestId === 2).pop()!;
    expect(end).toMatchObject({ done: true, roiComplete: 0, packets: lacking.length });
    const last = volumes(posts).pop()!;
    expect(last).toMatchObject({ requestId: 2, layer: 'roi', level: 0, final: true });
    // With the one-by-one path off, the same request streams.
    const s2 = new Session(m, new MockVolumeDecoder(JSON.stringify(big)), source, () => undefined, {
      maxSinglePackets: 0,
    });
    await s2.request({ requestId: 1, roi: a, roiLevel: 0, contextLevel: 1 });
    await s2.request({ requestId: 2, roi: b, roiLevel: 0, contextLevel: 1 });
    expect(source.opened).toHaveLength(3);
  });
});
