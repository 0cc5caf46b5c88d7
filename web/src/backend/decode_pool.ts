/**
 * Packets decoded in parallel: the decode worker keeps the reconstructor
 * (one WASM decoder), and a few helper workers, each with a decoder of the
 * same manifest, decode the expensive packets (codec 2's detail packets:
 * context modelling, tens of MB/s per core) from the low band of their
 * brick, which the reconstructor hands out once their coarser packets are
 * in. The coefficients come back and are kept there. Packets of one level
 * so decode on every core while the stream goes on; the decode worker
 * itself is one more lane, decoding a packet between messages when every
 * helper is busy.
 */
import type {
  DetachedCoefficients,
  ModuleDecoderHandle,
  PreparedPacket,
  VolumeDecoder,
  VoxelArray,
} from '../base/decoder';
import type { Box, Manifest, VoxelType } from '../base/types';
import { compiledWasm, DecoderError, ModuleDecoder, openModuleDecoder } from './decoder_loader';

/** One helper, as the pool sees it (tests give in-process ones). */
export interface DecodeHelper {
  decode(bytes: Uint8Array, low: Int32Array | null): Promise<DetachedCoefficients>;
  terminate(): void;
}

/** A module decoder that can hand packets out and take their coefficients back. */
export type DetachableHandle = ModuleDecoderHandle & {
  prepare(bytes: Uint8Array, lowBand?: boolean): PreparedPacket;
  insertDecoded(bytes: Uint8Array, decoded: DetachedCoefficients): number;
  isDecoded(index: number): boolean;
};

export function isDetachable(h: ModuleDecoderHandle): h is DetachableHandle {
  return (
    typeof h.prepare === 'function' &&
    typeof h.insertDecoded === 'function' &&
    typeof h.isDecoded === 'function' &&
    typeof h.decodeDetached === 'function'
  );
}

/** Packets a helper is given at once (one decoding, one queued behind it). */
const PER_HELPER = 2;

/** Helper workers to use beside the decode worker: one per other core, at most 7. */
export function helperCount(cores: number | undefined): number {
  return Math.max(0, Math.min(7, (cores ?? 1) - 1));
}

interface Job {
  readonly index: number;
  readonly bytes: Uint8Array;
  readonly level: number;
}

function message(e: unknown): string {
  return e instanceof Error ? e.message : String(e);
}

function asDecoderError(e: unknown): DecoderError {
  return e instanceof DecoderError ? e : new DecoderError(message(e));
}

/**
 * Tasks that run after the messages already queued (a helper's answer is
 * not kept waiting behind the decode worker's own lane) and without the
 * clamping of nested `setTimeout(0)` (4 ms in browsers, 1 ms in Node: most
 * of a packet's decode). Browsers: a MessageChannel, whose messages share
 * the task queue of the helpers' messages; Node (the benchmark):
 * `setImmediate`, since Node drains a port's messages in one go.
 */
class Tasks {
  private readonly channel: MessageChannel | null = null;
  private readonly queue: Array<() => void> = [];
  private closed = false;

  constructor() {
    if (typeof setImmediate === 'function') return;
    this.channel = new MessageChannel();
    this.channel.port1.onmessage = (): void => this.queue.shift()?.();
  }

  post(task: () => void): void {
    if (this.closed) return;
    if (!this.channel) {
      setImmediate(() => {
        if (!this.closed) task();
      });
      return;
    }
    this.queue.push(task);
    this.channel.port2.postMessage(null);
  }

  close(): void {
    this.closed = true;
    this.queue.length = 0;
    this.channel?.port1.close();
  }
}

export class ParallelDecoder implements VolumeDecoder {
  private readonly inline: ModuleDecoder;
  /** Ready to decode once a lane is free (the low band is taken then, by a helper's or by the decode worker's own decode). */
  private readonly queued: Job[] = [];
  /** Waiting for coarser packets. */
  private waiting: Job[] = [];
  /** Packets queued or decoding, per level (a waiting packet waits while a coarser one is here). */
  private readonly busyAt = new Map<number, number>();
  private lanes: Array<{ helper: DecodeHelper; load: number }> | null = null;
  /** Packets the helpers decoded. */
  private byHelpers = 0;
  private readonly tasks = new Tasks();
  private mainLaneQueued = false;
  private error: DecoderError | null = null;
  private readonly listeners: Array<() => void> = [];
  private settledWaiters: Array<{ resolve: () => void; reject: (e: Error) => void }> = [];
  private disposed = false;

  constructor(
    private readonly handle: DetachableHandle,
    voxel: VoxelType,
    private readonly levelOf: (index: number) => number,
    private readonly makeHelper: () => DecodeHelper,
    private readonly helperTotal: number,
  ) {
    this.inline = new ModuleDecoder(handle, voxel);
  }

  push(packetIndex: number, bytes: Uint8Array): void {
    if (this.error) throw this.error;
    const job: Job = { index: packetIndex, bytes, level: this.levelOf(packetIndex) };
    // The low band only when a helper can take the packet now.
    const p = this.prepare(job, this.hasRoom());
    switch (p.state) {
      case 'held':
        return;
      case 'inline':
        this.inline.push(packetIndex, bytes);
        // It may be the coarser packet that waiting ones need.
        if (this.waiting.length > 0) this.changed();
        return;
      case 'waiting':
        this.waiting.push(job);
        if (this.isQuiet()) this.changed();
        return;
      case 'ready':
        this.start(job, p.low);
    }
  }

  isDecoded(packetIndex: number): boolean {
    return this.handle.isDecoded(packetIndex);
  }

  settled(): Promise<void> {
    // Waiting packets whose coarser ones will not come from here go to the reconstructor.
    if (!this.error && this.isQuiet() && this.waiting.length > 0) this.changed();
    const error: DecoderError | null = this.error;
    if (error) return Promise.reject(error);
    if (this.idle()) return Promise.resolve();
    return new Promise((resolve, reject) => this.settledWaiters.push({ resolve, reject }));
  }

  listen(listener: () => void): void {
    this.listeners.push(listener);
  }

  helpers(): { workers: number; decoded: number } {
    return { workers: this.lanes?.length ?? 0, decoded: this.byHelpers };
  }

  completeLevel(b: Box): number {
    return this.inline.completeLevel(b);
  }

  extract(b: Box, level: number): VoxelArray {
    return this.inline.extract(b, level);
  }

  dispose(): void {
    this.disposed = true;
    this.tasks.close();
    this.lanes?.forEach((h) => h.helper.terminate());
    this.lanes = null;
    this.queued.length = 0;
    this.waiting = [];
    this.fail(new DecoderError('the decoder was closed'));
    this.inline.dispose();
  }

  private prepare(job: Job, lowBand: boolean): PreparedPacket {
    try {
      return this.handle.prepare(job.bytes, lowBand);
    } catch (e) {
      throw new DecoderError(`packet ${job.index}: ${message(e)}`);
    }
  }

  private mark(level: number, by: number): void {
    this.busyAt.set(level, (this.busyAt.get(level) ?? 0) + by);
  }

  /** Nothing queued or decoding (queued packets count in `busyAt` too). */
  private isQuiet(): boolean {
    return [...this.busyAt.values()].every((n) => n === 0);
  }

  private idle(): boolean {
    return this.isQuiet() && this.waiting.length === 0;
  }

  /** Whether a helper could take a packet now (so that its low band is worth taking). */
  private hasRoom(): boolean {
    return this.helperTotal > 0 && (this.lanes === null || this.lanes.some((h) => h.load < PER_HELPER));
  }

  /** A packet ready to decode: to a helper with room (given its low band), else queued for a lane. */
  private start(job: Job, low: Int32Array | null): void {
    this.mark(job.level, 1);
    if (!low || !this.toHelper(job, low)) {
      this.queued.push(job);
      this.scheduleMainLane();
    }
  }

  /** Hands a packet to the least loaded helper with room; false when none has any. */
  private toHelper(job: Job, low: Int32Array): boolean {
    if (this.helperTotal === 0) return false;
    this.lanes ??= Array.from({ length: this.helperTotal }, () => ({ helper: this.makeHelper(), load: 0 }));
    let best: { helper: DecodeHelper; load: number } | null = null;
    for (const h of this.lanes) if (h.load < PER_HELPER && (!best || h.load < best.load)) best = h;
    if (!best) return false;
    const lane = best;
    lane.load++;
    lane.helper.decode(job.bytes, low).then(
      (coeffs) => {
        lane.load--;
        if (this.disposed) return;
        try {
          const got = this.handle.insertDecoded(job.bytes, coeffs);
          if (got !== job.index) {
            throw new Error(`the stream framed packet ${job.index}, but its bytes are packet ${got}`);
          }
          this.byHelpers++;
        } catch (e) {
          this.fail(new DecoderError(`packet ${job.index}: ${message(e)}`));
          return;
        }
        this.done(job);
      },
      (e: unknown) => {
        lane.load--;
        if (!this.disposed) this.fail(new DecoderError(`packet ${job.index}: ${message(e)}`));
      },
    );
    return true;
  }

  /** The decode worker's own lane: one queued packet between messages, while helpers are full. */
  private scheduleMainLane(): void {
    if (this.mainLaneQueued || this.disposed) return;
    this.mainLaneQueued = true;
    this.tasks.post(() => {
      this.mainLaneQueued = false;
      const job = this.queued.shift();
      if (!job || this.error) return;
      try {
        this.inline.push(job.index, job.bytes);
      } catch (e) {
        this.fail(asDecoderError(e));
        return;
      }
      this.done(job);
    });
  }

  private done(job: Job): void {
    this.mark(job.level, -1);
    this.changed();
  }

  /** After a packet is in: more to hand out, listeners told, waiters resolved when all is done. */
  private changed(): void {
    try {
      this.pump();
    } catch (e) {
      this.fail(asDecoderError(e));
      return;
    }
    for (const l of this.listeners) l();
    if (this.idle()) {
      const w = this.settledWaiters;
      this.settledWaiters = [];
      w.forEach((x) => x.resolve());
    }
  }

  /** After a packet is in: queued packets to free helpers, waiting packets whose coarser ones are in. */
  private pump(): void {
    while (this.queued.length > 0 && !this.error && this.hasRoom()) {
      const job = this.queued[0]!;
      const p = this.prepare(job, true);
      if (p.state !== 'ready') {
        // Decoded meanwhile (it completed a waiting one), or never: nothing to do.
        this.queued.shift();
        this.mark(job.level, -1);
        continue;
      }
      if (!p.low || !this.toHelper(job, p.low)) break;
      this.queued.shift();
    }
    if (this.queued.length > 0) this.scheduleMainLane();
    const coarserBusy = (level: number): boolean =>
      [...this.busyAt.entries()].some(([l, n]) => l > level && n > 0);
    const still: Job[] = [];
    for (const job of this.waiting) {
      if (coarserBusy(job.level)) {
        still.push(job);
        continue;
      }
      const p = this.prepare(job, this.hasRoom());
      if (p.state === 'ready') {
        this.start(job, p.low);
      } else if (p.state === 'inline') {
        this.inline.push(job.index, job.bytes);
      } else if (p.state === 'waiting') {
        still.push(job);
      }
    }
    this.waiting = still;
    if (this.waiting.length > 0 && this.isQuiet()) {
      // Nothing here will give their coarser packets: the reconstructor
      // keeps them and decodes them itself when those arrive.
      for (const job of this.waiting) this.inline.push(job.index, job.bytes);
      this.waiting = [];
    }
  }

  private fail(e: DecoderError): void {
    this.error ??= e;
    const w = this.settledWaiters;
    this.settledWaiters = [];
    w.forEach((x) => x.reject(this.error!));
    if (!this.disposed) for (const l of this.listeners) l();
  }
}

/** Messages to a helper worker (decode_helper.ts). */
export type HelperRequest =
  | { type: 'init'; decoderUrl: string; wasm: WebAssembly.Module; manifestText: string }
  | { type: 'decode'; id: number; bytes: Uint8Array; low: Int32Array | null };

/** Messages from a helper worker. */
export type HelperReply =
  ({ type: 'decoded'; id: number } & DetachedCoefficients) | { type: 'failed'; id: number; message: string };

/** What a helper needs of its worker: a Web Worker, or an adapter of Node's worker_threads. */
export interface HelperPort {
  onmessage: ((ev: MessageEvent<HelperReply>) => void) | null;
  onerror: ((ev: ErrorEvent) => void) | null;
  postMessage(message: HelperRequest, transfer: Transferable[]): void;
  terminate(): void;
}

/** A helper worker behind [`DecodeHelper`]. */
export class WorkerHelper implements DecodeHelper {
  private next = 1;
  private readonly pending = new Map<
    number,
    { resolve: (c: DetachedCoefficients) => void; reject: (e: Error) => void }
  >();

  constructor(
    private readonly worker: HelperPort,
    init: { decoderUrl: string; wasm: WebAssembly.Module; manifestText: string },
  ) {
    worker.onmessage = (ev: MessageEvent<HelperReply>): void => {
      const r = ev.data;
      const p = this.pending.get(r.id);
      if (!p) return;
      this.pending.delete(r.id);
      if (r.type === 'decoded') p.resolve({ width: r.width, coeffs: r.coeffs });
      else p.reject(new Error(r.message));
    };
    worker.onerror = (ev: ErrorEvent): void => {
      ev.preventDefault();
      this.rejectAll(new Error(`the decode helper failed: ${ev.message || 'it could not start'}`));
    };
    worker.postMessage({ type: 'init', ...init }, []);
  }

  decode(bytes: Uint8Array, low: Int32Array | null): Promise<DetachedCoefficients> {
    const id = this.next++;
    // A copy of the packet alone (a view would send its whole stream chunk).
    const own = bytes.slice();
    const m: HelperRequest = { type: 'decode', id, bytes: own, low };
    return new Promise((resolve, reject) => {
      this.pending.set(id, { resolve, reject });
      this.worker.postMessage(m, low ? [own.buffer, low.buffer] : [own.buffer]);
    });
  }

  terminate(): void {
    this.worker.terminate();
    this.rejectAll(new Error('the decode helper was closed'));
  }

  private rejectAll(e: Error): void {
    const p = [...this.pending.values()];
    this.pending.clear();
    p.forEach((x) => x.reject(e));
  }
}

/**
 * The decoder of the decode worker: decode workers beside it where the
 * module can hand packets out and the machine has cores to spare, else the
 * plain module decoder.
 */
export async function createPooledDecoder(url: string, manifest: Manifest): Promise<VolumeDecoder> {
  const h = await openModuleDecoder(url, manifest);
  const n = helperCount(typeof navigator === 'undefined' ? undefined : navigator.hardwareConcurrency);
  const wasm = await compiledWasm(url);
  if (!isDetachable(h) || n === 0 || typeof Worker === 'undefined' || !wasm) {
    return new ModuleDecoder(h, manifest.voxel);
  }
  const init = { decoderUrl: url, wasm, manifestText: manifest.text };
  return new ParallelDecoder(
    h,
    manifest.voxel,
    (i) => manifest.packets[i]?.level ?? 0,
    () =>
      new WorkerHelper(new Worker(new URL('./decode_helper.ts', import.meta.url), { type: 'module' }), init),
    n,
  );
}
