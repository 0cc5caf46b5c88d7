import { describe, expect, it } from 'vitest';
import { encodeStream, StreamFormatError, StreamParser } from '../src/base/stream_frames';
import type { StreamHeader } from '../src/base/stream_frames';

function collect(): {
  header: StreamHeader | null;
  packets: Array<[number, number[]]>;
  ended: boolean;
  parser: StreamParser;
} {
  const out = {
    header: null as StreamHeader | null,
    packets: [] as Array<[number, number[]]>,
    ended: false,
    parser: null as unknown as StreamParser,
  };
  out.parser = new StreamParser({
    header: (h) => (out.header = h),
    packet: (i, b) => out.packets.push([i, Array.from(b)]),
    end: () => (out.ended = true),
  });
  return out;
}

const sample = [
  { index: 7, bytes: new Uint8Array([1, 2, 3]) },
  { index: 0, bytes: new Uint8Array([]) },
  { index: 3, bytes: new Uint8Array(Array.from({ length: 300 }, (_, i) => i & 255)) },
];

describe('stream framing parser', () => {
  it('parses a whole body in one chunk', () => {
    const c = collect();
    c.parser.push(encodeStream(sample));
    c.parser.finish();
    expect(c.header).toEqual({ version: 1, packets: [7, 0, 3], totalBytes: 303 });
    expect(c.packets.map((p) => p[0])).toEqual([7, 0, 3]);
    expect(c.packets[2]![1]).toHaveLength(300);
    expect(c.ended).toBe(true);
  });

  it('gives the same result whatever the chunking', () => {
    const body = encodeStream(sample);
    for (let trial = 0; trial < 200; trial++) {
      const c = collect();
      let at = 0;
      while (at < body.length) {
        const n = trial < 50 ? 1 + (trial % 7) : 1 + Math.floor(Math.random() * 40);
        c.parser.push(body.slice(at, at + n));
        at += n;
      }
      c.parser.finish();
      expect(c.packets.map((p) => p[0])).toEqual([7, 0, 3]);
      expect(c.packets[0]![1]).toEqual([1, 2, 3]);
      expect(c.packets[2]![1]).toEqual(Array.from({ length: 300 }, (_, i) => i & 255));
      expect(c.ended).toBe(true);
    }
  });

  it('byte-at-a-time works and counts bytes', () => {
    const body = encodeStream(sample);
    const c = collect();
    for (const b of body) c.parser.push(new Uint8Array([b]));
    c.parser.finish();
    expect(c.parser.bytesConsumed).toBe(body.length);
    expect(c.parser.packetBytes).toBe(303);
  });

  it('reports a body cut before the end frame', () => {
    const body = encodeStream(sample, { withEnd: false });
    const c = collect();
    c.parser.push(body);
    expect(c.packets).toHaveLength(3);
    expect(() => c.parser.finish()).toThrow(/cut before the end frame/);
    const c2 = collect();
    const whole = encodeStream(sample);
    c2.parser.push(whole.slice(0, whole.length - 108));
    expect(() => c2.parser.finish()).toThrow(/cut before packet 3/);
    const c3 = collect();
    c3.parser.push(encodeStream(sample).slice(0, 6));
    expect(() => c3.parser.finish()).toThrow(/cut before the header/);
  });

  it('rejects bad magic, version, unannounced and duplicate packets, trailing data', () => {
    const bad = encodeStream(sample);
    bad[0] = 0x58;
    expect(() => collect().parser.push(bad)).toThrow(StreamFormatError);
    const v2 = encodeStream(sample);
    v2[4] = 2;
    expect(() => collect().parser.push(v2)).toThrow(/unsupported version 2/);
    const body = encodeStream([{ index: 1, bytes: new Uint8Array([9]) }]);
    // Re-label the packet as 5, which the header did not announce.
    const dv = new DataView(body.buffer);
    const json = dv.getUint32(8, true);
    dv.setUint32(12 + json, 5, true);
    expect(() => collect().parser.push(body)).toThrow(/packet 5 was not announced/);
    const twice = encodeStream([
      { index: 1, bytes: new Uint8Array([9]) },
      { index: 1, bytes: new Uint8Array([9]) },
    ]);
    expect(() => collect().parser.push(twice)).toThrow(/sent twice/);
    const trailing = new Uint8Array([...encodeStream(sample), 0]);
    expect(() => collect().parser.push(trailing)).toThrow(/after the end frame/);
  });

  it('enforces limits', () => {
    const p = new StreamParser(
      { header: () => undefined, packet: () => undefined, end: () => undefined },
      { maxJsonBytes: 1 << 20, maxPacketBytes: 100 },
    );
    expect(() => p.push(encodeStream(sample))).toThrow(/over the limit/);
  });

  it('rejects a header without packets', () => {
    const json = new TextEncoder().encode('{"total_bytes":3}');
    const b = new Uint8Array(12 + json.length);
    b.set([0x56, 0x53, 0x53, 0x54]);
    new DataView(b.buffer).setUint32(4, 1, true);
    new DataView(b.buffer).setUint32(8, json.length, true);
    b.set(json, 12);
    expect(() => collect().parser.push(b)).toThrow(/lacks "packets"/);
  });
});
