/**
 * One open dataset in the worker: the manifest, the decoder, the packets
 * held, and at most one stream in flight. A new request aborts the old
 * stream (AbortController); packets already held are kept and never pushed
 * twice. As levels complete, the whole volume (context) and the ROI are
 * extracted and posted as texture payloads.
 */
import type { VolumeDecoder } from '../base/decoder';
import type { FromWorker, Layer } from '../base/messages';
import { boxAtLevel, boxEquals, boxSize, boxToLevel0, fullBox } from '../base/roi';
import { PacketTable } from '../base/schedule';
import { StreamParser } from '../base/stream_frames';
import type { Box, Manifest } from '../base/types';
import { withRetry, type RetryPolicy } from '../base/retry';
import { retryableServerError, type VolumeSource } from './http_source';
import { packTexture } from './texture_pack';

export interface SessionRequest {
  readonly requestId: number;
  readonly roi: Box;
  readonly roiLevel: number;
  readonly contextLevel: number;
}

export type Post = (m: FromWorker, transfer?: Transferable[]) => void;

/** Clock and pacing, injectable for tests. */
export interface SessionOptions {
  readonly now?: () => number;
  /** Minimum milliseconds between two extractions of the same layer while streaming. */
  readonly extractIntervalMs?: number;
  /** Waits and retries on 503 / 429 (tests shorten them). */
  readonly retry?: RetryPolicy;
  readonly sleep?: (ms: number, signal?: AbortSignal) => Promise<void>;
  /**
   * When a request lacks at most this many packets and the packets held
   * would be more than half of what its stream re-sends, the missing ones
   * are fetched one by one (`/packets/{n}`) instead (0: always stream).
   */
  readonly maxSinglePackets?: number;
  /**
   * Resolves when the decoder can take packets (the WASM module may still be
   * compiling when the first request comes): the stream is opened at once
   * and read once this resolves; a rejection fails the request.
   */
  readonly ready?: Promise<unknown>;
}

/** Parallel packet fetches of the one-by-one path. */
const PACKET_CONCURRENCY = 4;

interface InFlight {
  readonly req: SessionRequest;
  readonly abort: AbortController;
  phase: 'streaming' | 'waiting' | 'done';
  received: number;
  total: number;
}

interface Sent {
  level: number;
  box: Box;
}

export class Session {
  readonly table: PacketTable;
  private readonly held: Uint8Array;
  private current: InFlight | null = null;
  private sent: Record<Layer, Sent | null> = { context: null, roi: null };
  private lastExtract: Record<Layer, number> = { context: -Infinity, roi: -Infinity };
  private readonly now: () => number;
  private readonly interval: number;
  private readonly opts: SessionOptions;

  constructor(
    readonly manifest: Manifest,
    private readonly decoder: VolumeDecoder,
    private readonly source: VolumeSource,
    private readonly post: Post,
    opts: SessionOptions = {},
  ) {
    this.table = new PacketTable(manifest);
    this.held = new Uint8Array(manifest.packets.length);
    this.now = opts.now ?? (() => performance.now());
    this.interval = opts.extractIntervalMs ?? 120;
    this.opts = opts;
    decoder.listen?.(() => this.decodedLater());
  }

  /** Received (never fetched again). */
  isHeld = (i: number): boolean => this.held[i] === 1;

  /** Received and decoded (a decoder with decode workers decodes after `push`). */
  isReady = (i: number): boolean => this.held[i] === 1 && (this.decoder.isDecoded?.(i) ?? true);

  private refreshQueued = false;

  /** Packets decoded in the background: show what became finer (once per burst). */
  private decodedLater(): void {
    if (this.refreshQueued) return;
    this.refreshQueued = true;
    queueMicrotask(() => {
      this.refreshQueued = false;
      const f = this.current;
      if (!f || f.abort.signal.aborted || f.phase === 'done') return;
      try {
        this.update(f.req, false, false);
      } catch {
        // The request's final update, after the decoder settles, reports it.
      }
    });
  }

  /** Starts a request, aborting the one in flight. Resolves when it ends. */
  request(req: SessionRequest): Promise<void> {
    if (this.current) {
      const old = this.current;
      old.abort.abort();
      this.post({
        type: 'aborted',
        requestId: old.req.requestId,
        phase: old.phase,
        received: old.received,
        total: old.total,
        signalAborted: old.abort.signal.aborted,
      });
    }
    const abort = new AbortController();
    const flight: InFlight = { req, abort, phase: 'streaming', received: 0, total: 0 };
    this.current = flight;
    return this.run(flight, abort.signal).catch((e: unknown) => {
      flight.phase = 'done';
      if (abort.signal.aborted) return;
      const message = e instanceof Error ? e.message : String(e);
      const source =
        e instanceof Error && e.name === 'StreamFormatError'
          ? 'stream'
          : e instanceof Error && e.name === 'DecoderError'
            ? 'decoder'
            : 'server';
      this.post({ type: 'error', requestId: req.requestId, message, source });
    });
  }

  close(): void {
    this.current?.abort.abort();
    this.current = null;
    this.decoder.dispose();
  }

  private async run(flight: InFlight, signal: AbortSignal): Promise<void> {
    const req = flight.req;
    const whole = fullBox(this.manifest.dims);
    // What we hold may already answer the request (a ROI moved back, say).
    this.update(req, false, true);
    const missing = this.table
      .needed(req.roi, req.roiLevel)
      .concat(this.table.needed(whole, req.contextLevel))
      .some((i) => !this.isHeld(i));
    if (!missing) {
      // Held, but perhaps still decoding (a request just before this one).
      await this.decoder.settled?.();
      if (signal.aborted) return;
      flight.phase = 'done';
      this.update(req, true, true);
      this.progress(req, 0, 0, 0, 0, 0, true);
      return;
    }
    // The server's stream has no "skip": it would re-send every packet
    // held. When little is missing, fetch just that.
    const order = this.table.streamOrder(req.roi, req.roiLevel, req.contextLevel);
    const lacking = order.filter((i) => !this.isHeld(i));
    const size = (ix: readonly number[]): number =>
      ix.reduce((s, i) => s + this.manifest.packets[i]!.length, 0);
    const lackingBytes = size(lacking);
    if (lacking.length <= (this.opts.maxSinglePackets ?? 24) && size(order) - lackingBytes > lackingBytes) {
      await this.opts.ready;
      await this.fetchPackets(flight, lacking, lackingBytes, signal);
      return;
    }
    const opened = withRetry(
      () => {
        flight.phase = 'streaming';
        return this.source.stream(this.manifest.id, req.roi, req.roiLevel, req.contextLevel, signal);
      },
      {
        retryable: retryableServerError,
        signal,
        ...(this.opts.retry ? { policy: this.opts.retry } : {}),
        ...(this.opts.sleep ? { sleep: this.opts.sleep } : {}),
        onWait: (w) => {
          flight.phase = 'waiting';
          this.post({ type: 'waiting', requestId: req.requestId, what: 'stream', ...w });
        },
      },
    );
    if (this.opts.ready) {
      // The stream is on its way (the overview first) while the decoder finishes.
      opened.catch(() => undefined);
      await this.opts.ready;
      if (signal.aborted) return;
    }
    const body = await opened;
    let total = 0;
    let packetsTotal = 0;
    let packets = 0;
    const rateWindow: Array<[number, number]> = [];
    let done = false;
    const parser = new StreamParser({
      header: (h) => {
        total = h.totalBytes;
        flight.total = total;
        packetsTotal = h.packets.length;
      },
      packet: (index, bytes) => {
        packets++;
        if (index >= this.held.length) {
          throw new Error(`server sent packet ${index}, the manifest has ${this.held.length}`);
        }
        if (this.held[index]) return;
        this.decoder.push(index, bytes);
        this.held[index] = 1;
      },
      end: () => {
        done = true;
      },
    });
    const reader = body.getReader();
    let lastProgress = -Infinity;
    try {
      for (;;) {
        const { value, done: eof } = await reader.read();
        if (signal.aborted) return;
        if (eof) break;
        parser.push(value);
        flight.received = parser.packetBytes;
        const t = this.now();
        rateWindow.push([t, value.byteLength]);
        while (rateWindow.length > 1 && t - rateWindow[0]![0] > 1000) rateWindow.shift();
        if (t - lastProgress > 100 || parser.isDone) {
          lastProgress = t;
          const span = Math.max(1, t - rateWindow[0]![0]);
          const bytes = rateWindow.reduce((s, e) => s + e[1], 0);
          const rate = rateWindow.length > 1 ? (bytes * 1000) / span : 0;
          this.update(req, parser.isDone, false);
          this.progress(req, parser.packetBytes, total, rate, packets, packetsTotal, parser.isDone);
        }
      }
      parser.finish();
    } finally {
      reader.releaseLock();
    }
    if (signal.aborted) return;
    await this.decoder.settled?.();
    if (signal.aborted) return;
    flight.phase = 'done';
    this.update(req, done, true);
    this.progress(req, parser.packetBytes, total, 0, packets, packetsTotal, done);
  }

  /** The one-by-one path: packets in priority order, a few in flight, pushed in order. */
  private async fetchPackets(
    flight: InFlight,
    lacking: readonly number[],
    total: number,
    signal: AbortSignal,
  ): Promise<void> {
    const req = flight.req;
    flight.total = total;
    const get = (i: number): Promise<Uint8Array> =>
      withRetry(() => this.source.packet(this.manifest.id, i, signal), {
        retryable: retryableServerError,
        signal,
        ...(this.opts.retry ? { policy: this.opts.retry } : {}),
        ...(this.opts.sleep ? { sleep: this.opts.sleep } : {}),
        onWait: (w) => this.post({ type: 'waiting', requestId: req.requestId, what: 'stream', ...w }),
      });
    const inFlight: Array<Promise<Uint8Array>> = [];
    let next = 0;
    const fill = (): void => {
      while (inFlight.length < PACKET_CONCURRENCY && next < lacking.length) {
        const p = get(lacking[next++]!);
        p.catch(() => undefined); // awaited below in order; after an abort, never
        inFlight.push(p);
      }
    };
    fill();
    const t0 = this.now();
    let received = 0;
    let lastProgress = -Infinity;
    for (let k = 0; k < lacking.length; k++) {
      const bytes = await inFlight.shift()!;
      if (signal.aborted) return;
      fill();
      const index = lacking[k]!;
      if (!this.held[index]) {
        this.decoder.push(index, bytes);
        this.held[index] = 1;
      }
      received += bytes.byteLength;
      flight.received = received;
      const t = this.now();
      const last = k === lacking.length - 1;
      if (t - lastProgress > 100 || last) {
        lastProgress = t;
        const rate = t > t0 ? (received * 1000) / (t - t0) : 0;
        this.update(req, last, false);
        this.progress(req, received, total, rate, k + 1, lacking.length, last);
      }
    }
    await this.decoder.settled?.();
    if (signal.aborted) return;
    flight.phase = 'done';
    this.update(req, true, true);
    this.progress(req, received, total, 0, lacking.length, lacking.length, true);
  }

  private progress(
    req: SessionRequest,
    received: number,
    total: number,
    rate: number,
    packets: number,
    packetsTotal: number,
    done: boolean,
  ): void {
    const helpers = this.decoder.helpers?.() ?? { workers: 0, decoded: 0 };
    this.post({
      type: 'progress',
      requestId: req.requestId,
      received,
      total,
      rate,
      packets,
      packetsTotal,
      contextComplete: this.table.completeLevel(fullBox(this.manifest.dims), this.isReady),
      roiComplete: this.table.completeLevel(req.roi, this.isReady),
      done,
      decodeWorkers: helpers.workers,
      decodedByWorkers: helpers.decoded,
    });
  }

  /** Extracts and posts whatever became finer than what the page has. */
  private update(req: SessionRequest, final: boolean, force: boolean): void {
    const whole = fullBox(this.manifest.dims);
    const ctx = this.table.completeLevel(whole, this.isReady);
    if (ctx < 0) return;
    const ctxLevel = Math.max(ctx, req.contextLevel);
    const sc = this.sent.context;
    if (!sc || ctxLevel < sc.level || (sc.level < req.contextLevel && ctxLevel === req.contextLevel)) {
      if (!sc || force || this.now() - this.lastExtract.context >= this.interval) {
        this.emit(req, 'context', whole, ctxLevel, ctxLevel === req.contextLevel);
      }
    }
    const shownCtx = this.sent.context?.level ?? Infinity;
    const roiDone = this.table.completeLevel(req.roi, this.isReady);
    const roiLevel = Math.max(roiDone, req.roiLevel);
    if (roiLevel >= shownCtx) return;
    const sr = this.sent.roi;
    const sameBox = sr !== null && boxEquals(sr.box, req.roi);
    if (!sameBox || roiLevel < sr.level) {
      if (force || final || this.now() - this.lastExtract.roi >= this.interval) {
        this.emit(req, 'roi', req.roi, roiLevel, roiLevel === req.roiLevel);
      }
    }
  }

  private emit(req: SessionRequest, layer: Layer, box0: Box, level: number, final: boolean): void {
    const m = this.manifest;
    const voxels = this.decoder.extract(box0, level);
    const p = packTexture(voxels, m.voxel, m.valueRange);
    const bl = boxAtLevel(box0, level);
    this.sent[layer] = { level, box: box0 };
    this.lastExtract[layer] = this.now();
    this.post(
      {
        type: 'volume',
        requestId: req.requestId,
        layer,
        level,
        box0: boxToLevel0(bl, level, m.dims),
        size: boxSize(bl),
        format: p.format,
        range: p.range,
        data: p.data,
        final,
      },
      [p.data],
    );
  }
}
