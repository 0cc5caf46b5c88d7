/**
 * Decoded voxels to texture payloads: u8 as R8 as is; i8 through a 256-entry
 * table over the manifest's value range to R8; 16-bit, 32-bit integer and
 * float scalars normalised with the value range to R16F (filterable in WebGL2
 * everywhere, SwiftShader included); colour types to RGBA8.
 */
import type { VoxelArray } from '../base/decoder';
import { toHalf } from '../base/half_float';
import type { TextureFormat } from '../base/messages';
import type { VoxelType } from '../base/types';

export interface TexturePayload {
  readonly format: TextureFormat;
  readonly range: readonly [number, number];
  readonly data: ArrayBuffer;
}

let lutCache: { key: string; lut: Uint16Array } | null = null;

function int16Lut(signed: boolean, range: readonly [number, number]): Uint16Array {
  const key = `${signed}:${range[0]}:${range[1]}`;
  if (lutCache?.key === key) return lutCache.lut;
  const lut = new Uint16Array(65536);
  const span = range[1] - range[0] || 1;
  for (let i = 0; i < 65536; i++) {
    const v = signed ? (i << 16) >> 16 : i;
    lut[i] = toHalf(Math.min(1, Math.max(0, (v - range[0]) / span)));
  }
  lutCache = { key, lut };
  return lut;
}

/**
 * The 256-entry table of i8: byte `b` (the voxel's two's-complement bits) to
 * the R8 texel `round((v - lo) / (hi - lo) * 255)`, clamped. A value range of
 * at most 256 values keeps every value distinct.
 */
export function int8Lut(range: readonly [number, number]): Uint8Array {
  const lut = new Uint8Array(256);
  const span = range[1] - range[0] || 1;
  for (let b = 0; b < 256; b++) {
    const v = (b << 24) >> 24;
    lut[b] = Math.round(Math.min(1, Math.max(0, (v - range[0]) / span)) * 255);
  }
  return lut;
}

/** A standalone copy of a view's bytes (transferable, not a view into WASM memory). */
function ownBuffer(a: ArrayBufferView): ArrayBuffer {
  const out = new ArrayBuffer(a.byteLength);
  new Uint8Array(out).set(new Uint8Array(a.buffer, a.byteOffset, a.byteLength));
  return out;
}

/** Any scalar array normalised over `range` to half floats. */
function normalisedHalf(voxels: ArrayLike<number>, range: readonly [number, number]): ArrayBuffer {
  const lo = range[0];
  const inv = 1 / (range[1] - range[0] || 1);
  const out = new Uint16Array(voxels.length);
  for (let i = 0; i < voxels.length; i++) {
    out[i] = toHalf(Math.min(1, Math.max(0, (voxels[i]! - lo) * inv)));
  }
  return out.buffer;
}

export function packTexture(
  voxels: VoxelArray,
  voxel: VoxelType,
  valueRange: readonly [number, number],
): TexturePayload {
  switch (voxel) {
    case 'u8':
      return { format: 'r8', range: [0, 255], data: ownBuffer(voxels) };
    case 'i8': {
      const lut = int8Lut(valueRange);
      const src = new Uint8Array(voxels.buffer, voxels.byteOffset, voxels.byteLength);
      const out = new Uint8Array(src.length);
      for (let i = 0; i < src.length; i++) out[i] = lut[src[i]!]!;
      return { format: 'r8', range: valueRange, data: out.buffer };
    }
    case 'i16':
    case 'u16': {
      const lut = int16Lut(voxel === 'i16', valueRange);
      const src = new Uint16Array(voxels.buffer, voxels.byteOffset, voxels.length);
      const out = new Uint16Array(src.length);
      for (let i = 0; i < src.length; i++) out[i] = lut[src[i]!]!;
      return { format: 'r16f', range: valueRange, data: out.buffer };
    }
    case 'i32':
    case 'u32':
    case 'f32':
      return { format: 'r16f', range: valueRange, data: normalisedHalf(voxels, valueRange) };
    case 'rgba8':
      return { format: 'rgba8', range: [0, 255], data: ownBuffer(voxels) };
    case 'rgbab64': {
      const n = voxels.length / 5;
      const out = new Uint8Array(n * 4);
      for (let i = 0; i < n; i++) {
        out[i * 4] = Math.round((voxels[i * 5]! / 1023) * 255);
        out[i * 4 + 1] = Math.round((voxels[i * 5 + 1]! / 4095) * 255);
        out[i * 4 + 2] = Math.round((voxels[i * 5 + 2]! / 1023) * 255);
        out[i * 4 + 3] = voxels[i * 5 + 3]! >> 8;
      }
      return { format: 'rgba8', range: [0, 255], data: out.buffer };
    }
  }
}
