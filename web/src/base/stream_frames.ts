/**
 * Incremental parser of the `/stream` body framing:
 *
 * ```text
 * header := "VSST" u32le(version = 1) u32le(json_len) json
 * json   := {"packets": [packet indices in send order], "total_bytes": N}
 * frame  := u32le(packet index) u32le(byte length) bytes
 * end    := u32le(0xFFFFFFFF) u32le(0)
 * ```
 *
 * Chunks may be split anywhere; `push` takes them as they arrive and calls
 * back for each complete frame. A body that stops before the end frame was
 * cut: `finish()` then throws.
 */

export const STREAM_MAGIC = 'VSST';
export const STREAM_VERSION = 1;
export const END_INDEX = 0xffffffff;

export interface StreamHeader {
  readonly version: number;
  /** Packet indices in the order the server will send them. */
  readonly packets: readonly number[];
  /** Bytes of packet payloads the body will carry (frames' headers excluded). */
  readonly totalBytes: number;
}

export interface StreamLimits {
  /** Largest header JSON accepted, in bytes. */
  readonly maxJsonBytes: number;
  /** Largest single packet accepted, in bytes. */
  readonly maxPacketBytes: number;
}

export const DEFAULT_STREAM_LIMITS: StreamLimits = {
  maxJsonBytes: 64 << 20,
  maxPacketBytes: 256 << 20,
};

export interface StreamHandlers {
  header(h: StreamHeader): void;
  packet(index: number, bytes: Uint8Array): void;
  end(): void;
}

export class StreamFormatError extends Error {
  constructor(
    message: string,
    readonly offset: number,
  ) {
    super(`stream: ${message} at byte ${offset}`);
    this.name = 'StreamFormatError';
  }
}

type Phase = 'preamble' | 'json' | 'frameHead' | 'payload' | 'done';

export class StreamParser {
  private readonly chunks: Uint8Array[] = [];
  /** Read position inside chunks[0]. */
  private head = 0;
  private buffered = 0;
  private phase: Phase = 'preamble';
  private need = 12;
  private offset = 0;
  private packetIndex = 0;
  private expected: Set<number> | null = null;
  private seen = new Set<number>();
  private payloadBytes = 0;
  private totalBytes = 0;

  constructor(
    private readonly handlers: StreamHandlers,
    private readonly limits: StreamLimits = DEFAULT_STREAM_LIMITS,
  ) {}

  /** Bytes consumed so far (framing included). */
  get bytesConsumed(): number {
    return this.offset;
  }

  /** Packet payload bytes delivered so far. */
  get packetBytes(): number {
    return this.payloadBytes;
  }

  get isDone(): boolean {
    return this.phase === 'done';
  }

  push(chunk: Uint8Array): void {
    if (chunk.byteLength === 0) return;
    if (this.phase === 'done') {
      throw new StreamFormatError('data after the end frame', this.offset);
    }
    this.chunks.push(chunk);
    this.buffered += chunk.byteLength;
    while (this.buffered >= this.need && !this.isDone) this.step();
    if (this.isDone && this.buffered > 0) {
      throw new StreamFormatError('data after the end frame', this.offset);
    }
  }

  /** Call when the body ended; throws if it was cut before the end frame. */
  finish(): void {
    if (this.phase !== 'done') {
      const what =
        this.phase === 'preamble' || this.phase === 'json'
          ? 'the header'
          : this.phase === 'payload'
            ? `packet ${this.packetIndex}`
            : 'the end frame';
      throw new StreamFormatError(`body was cut before ${what}`, this.offset + this.buffered);
    }
  }

  private step(): void {
    switch (this.phase) {
      case 'preamble': {
        const b = this.take(12);
        const magic = String.fromCharCode(b[0]!, b[1]!, b[2]!, b[3]!);
        if (magic !== STREAM_MAGIC) {
          throw new StreamFormatError(`bad magic ${JSON.stringify(magic)}, expected "VSST"`, 0);
        }
        const dv = new DataView(b.buffer, b.byteOffset, 12);
        const version = dv.getUint32(4, true);
        if (version !== STREAM_VERSION) {
          throw new StreamFormatError(`unsupported version ${version}, expected 1`, 4);
        }
        const len = dv.getUint32(8, true);
        if (len > this.limits.maxJsonBytes) {
          throw new StreamFormatError(`header JSON of ${len} bytes is over the limit`, 8);
        }
        this.phase = 'json';
        this.need = len;
        return;
      }
      case 'json': {
        const at = this.offset;
        const b = this.take(this.need);
        let parsed: unknown;
        try {
          parsed = JSON.parse(new TextDecoder().decode(b));
        } catch {
          throw new StreamFormatError('header JSON does not parse', at);
        }
        const h = parsed as { packets?: unknown; total_bytes?: unknown };
        if (
          typeof parsed !== 'object' ||
          parsed === null ||
          !Array.isArray(h.packets) ||
          !h.packets.every((x) => Number.isInteger(x) && (x as number) >= 0) ||
          typeof h.total_bytes !== 'number'
        ) {
          throw new StreamFormatError('header JSON lacks "packets" or "total_bytes"', at);
        }
        const packets = h.packets as number[];
        this.expected = new Set(packets);
        this.totalBytes = h.total_bytes;
        this.phase = 'frameHead';
        this.need = 8;
        this.handlers.header({ version: STREAM_VERSION, packets, totalBytes: this.totalBytes });
        return;
      }
      case 'frameHead': {
        const at = this.offset;
        const b = this.take(8);
        const dv = new DataView(b.buffer, b.byteOffset, 8);
        const index = dv.getUint32(0, true);
        const len = dv.getUint32(4, true);
        if (index === END_INDEX) {
          if (len !== 0) throw new StreamFormatError(`end frame with length ${len}`, at);
          this.phase = 'done';
          this.need = 0;
          this.handlers.end();
          return;
        }
        if (this.expected && !this.expected.has(index)) {
          throw new StreamFormatError(`packet ${index} was not announced in the header`, at);
        }
        if (this.seen.has(index)) throw new StreamFormatError(`packet ${index} sent twice`, at);
        if (len > this.limits.maxPacketBytes) {
          throw new StreamFormatError(`packet ${index} of ${len} bytes is over the limit`, at);
        }
        this.packetIndex = index;
        this.phase = 'payload';
        this.need = len;
        if (len === 0) this.step();
        return;
      }
      case 'payload': {
        const b = this.take(this.need);
        this.seen.add(this.packetIndex);
        this.payloadBytes += b.byteLength;
        this.phase = 'frameHead';
        this.need = 8;
        this.handlers.packet(this.packetIndex, b);
        return;
      }
      case 'done':
        return;
    }
  }

  /** Removes n buffered bytes; zero-copy when they sit in one chunk. */
  private take(n: number): Uint8Array {
    this.offset += n;
    this.buffered -= n;
    const first = this.chunks[0];
    if (n === 0) return new Uint8Array(0);
    if (first && first.byteLength - this.head >= n) {
      const out = first.subarray(this.head, this.head + n);
      this.head += n;
      if (this.head === first.byteLength) {
        this.chunks.shift();
        this.head = 0;
      }
      return out;
    }
    const out = new Uint8Array(n);
    let filled = 0;
    while (filled < n) {
      const c = this.chunks[0]!;
      const avail = c.byteLength - this.head;
      const k = Math.min(avail, n - filled);
      out.set(c.subarray(this.head, this.head + k), filled);
      filled += k;
      this.head += k;
      if (this.head === c.byteLength) {
        this.chunks.shift();
        this.head = 0;
      }
    }
    return out;
  }
}

/** Builds a stream body (for tests and the mock server). */
export function encodeStream(
  packets: ReadonlyArray<{ index: number; bytes: Uint8Array }>,
  opts: { withEnd?: boolean; totalBytes?: number } = {},
): Uint8Array {
  const json = new TextEncoder().encode(
    JSON.stringify({
      packets: packets.map((p) => p.index),
      total_bytes: opts.totalBytes ?? packets.reduce((s, p) => s + p.bytes.byteLength, 0),
    }),
  );
  const withEnd = opts.withEnd ?? true;
  let size = 12 + json.byteLength + (withEnd ? 8 : 0);
  for (const p of packets) size += 8 + p.bytes.byteLength;
  const out = new Uint8Array(size);
  const dv = new DataView(out.buffer);
  out.set([0x56, 0x53, 0x53, 0x54], 0);
  dv.setUint32(4, STREAM_VERSION, true);
  dv.setUint32(8, json.byteLength, true);
  out.set(json, 12);
  let o = 12 + json.byteLength;
  for (const p of packets) {
    dv.setUint32(o, p.index, true);
    dv.setUint32(o + 4, p.bytes.byteLength, true);
    out.set(p.bytes, o + 8);
    o += 8 + p.bytes.byteLength;
  }
  if (withEnd) {
    dv.setUint32(o, END_INDEX, true);
    dv.setUint32(o + 4, 0, true);
  }
  return out;
}
