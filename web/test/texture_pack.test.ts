import { describe, expect, it } from 'vitest';
import { asVoxelArray } from '../src/backend/decoder_loader';
import { int8Lut, packTexture } from '../src/backend/texture_pack';
import { fromHalf } from '../src/base/half_float';
import { texelBytes, textureRange, voxelBytes, VOXEL_TYPES } from '../src/base/types';
import { detectModality } from '../src/base/window_level';

/** Little-endian bytes of a typed array, as the decoder hands them over. */
const bytes = (a: ArrayBufferView): Uint8Array => new Uint8Array(a.buffer, a.byteOffset, a.byteLength);

describe('voxel types', () => {
  it('sizes of every type', () => {
    expect(VOXEL_TYPES).toEqual(['u8', 'i8', 'i16', 'u16', 'i32', 'u32', 'f32', 'rgba8', 'rgbab64']);
    expect(VOXEL_TYPES.map(voxelBytes)).toEqual([1, 1, 2, 2, 4, 4, 4, 4, 10]);
    expect(VOXEL_TYPES.map(texelBytes)).toEqual([1, 1, 2, 2, 2, 2, 2, 4, 4]);
    expect(textureRange('i8', [-100, 50])).toEqual([-100, 50]);
    expect(textureRange('u8', [3, 50])).toEqual([0, 255]);
  });

  it('asVoxelArray reinterprets i8, i32, u32 (copying when unaligned)', () => {
    const i8 = asVoxelArray(bytes(new Int8Array([-128, -1, 0, 127])), 'i8');
    expect(i8).toBeInstanceOf(Int8Array);
    expect([...i8]).toEqual([-128, -1, 0, 127]);
    const src = new Int32Array([-2147483648, -1, 7, 2147483647]);
    const i32 = asVoxelArray(bytes(src), 'i32');
    expect(i32).toBeInstanceOf(Int32Array);
    expect([...i32]).toEqual([...src]);
    // Unaligned: one byte into a larger buffer.
    const buf = new Uint8Array(17);
    buf.set(bytes(new Uint32Array([0, 1, 4294967295, 123456789])), 1);
    const u32 = asVoxelArray(buf.subarray(1), 'u32');
    expect(u32).toBeInstanceOf(Uint32Array);
    expect([...u32]).toEqual([0, 1, 4294967295, 123456789]);
  });

  it('i32 in HU is CT; u32 and i8 get histogram windows', () => {
    expect(detectModality({ modality: null, voxel: 'i32', valueRange: [-1024, 3071] })).toBe('ct');
    expect(detectModality({ modality: null, voxel: 'u32', valueRange: [0, 70000] })).toBe('generic');
    expect(detectModality({ modality: null, voxel: 'i8', valueRange: [-128, 127] })).toBe('generic');
  });
});

describe('texture packing', () => {
  it('i8: a 256-entry table over the value range to R8, every value distinct', () => {
    const lut = int8Lut([-128, 127]);
    expect(lut.length).toBe(256);
    expect(lut[0x80]).toBe(0); // -128
    expect(lut[0xff]).toBe(127); // -1
    expect(lut[0x00]).toBe(128); // 0
    expect(lut[0x7f]).toBe(255); // 127
    const v = new Int8Array([-20, -10, 0, 10, 20, 100, -128]);
    const p = packTexture(v, 'i8', [-20, 20]);
    expect(p.format).toBe('r8');
    expect(p.range).toEqual([-20, 20]);
    const t = new Uint8Array(p.data);
    expect([...t]).toEqual([0, 64, 128, 191, 255, 255, 0]); // clamped outside the range
    // A narrow range keeps neighbours apart.
    const n = new Uint8Array(packTexture(new Int8Array([3, 4, 5]), 'i8', [3, 5]).data);
    expect(new Set(n).size).toBe(3);
  });

  it('i32 and u32: normalised over the value range to R16F', () => {
    const i = packTexture(new Int32Array([-1000, 0, 1000, 5000]), 'i32', [-1000, 3000]);
    expect(i.format).toBe('r16f');
    const hi = [...new Uint16Array(i.data)].map(fromHalf);
    expect(hi[0]).toBe(0);
    expect(hi[1]).toBeCloseTo(0.25, 3);
    expect(hi[2]).toBeCloseTo(0.5, 3);
    expect(hi[3]).toBe(1);
    const u = packTexture(new Uint32Array([0, 2147483648, 4294967295]), 'u32', [0, 4294967295]);
    const hu = [...new Uint16Array(u.data)].map(fromHalf);
    expect(hu[0]).toBe(0);
    expect(hu[1]).toBeCloseTo(0.5, 3);
    expect(hu[2]).toBe(1);
    expect(u.range).toEqual([0, 4294967295]);
  });

  it('the payload owns its buffer (not a view into decoder memory)', () => {
    const big = new Uint8Array(64);
    const view = new Int8Array(big.buffer, 8, 8);
    const p = packTexture(view, 'i8', [-128, 127]);
    expect(p.data.byteLength).toBe(8);
    expect(p.data).not.toBe(big.buffer);
  });
});
