/**
 * Loads a decoder ES module by URL (the WASM decoder of crates/wasm, served
 * next to the page as decoder/decoder.js) and adapts it to VolumeDecoder.
 */
import type { DecoderHandle, DecoderModule, VolumeDecoder, VoxelArray } from '../base/decoder';
import type { Box, Manifest, VoxelType } from '../base/types';

export class DecoderError extends Error {
  constructor(message: string) {
    super(message);
    this.name = 'DecoderError';
  }
}

function isModule(m: unknown): m is DecoderModule {
  return typeof m === 'object' && m !== null && typeof (m as { Decoder?: unknown }).Decoder === 'function';
}

const loaded = new Map<string, Promise<DecoderModule>>();

export function loadDecoderModule(url: string): Promise<DecoderModule> {
  let p = loaded.get(url);
  if (!p) {
    p = (async () => {
      let m: unknown;
      try {
        m = await import(/* @vite-ignore */ url);
      } catch (e) {
        throw new DecoderError(`cannot load the decoder module ${url}: ${String(e)}`);
      }
      if (!isModule(m)) throw new DecoderError(`${url} does not export a Decoder class`);
      if (typeof m.default === 'function') await m.default();
      return m;
    })();
    loaded.set(url, p);
    p.catch(() => loaded.delete(url));
  }
  return p;
}

/** Reinterprets little-endian bytes as the voxel type's array (copying if unaligned). */
export function asVoxelArray(a: VoxelArray, voxel: VoxelType): VoxelArray {
  if (!(a instanceof Uint8Array) || voxel === 'u8' || voxel === 'rgba8') return a;
  const size = voxel === 'f32' ? 4 : 2;
  const bytes = a.byteOffset % size === 0 ? a : a.slice();
  const n = bytes.byteLength / size;
  switch (voxel) {
    case 'i16':
      return new Int16Array(bytes.buffer, bytes.byteOffset, n);
    case 'u16':
    case 'rgbab64':
      return new Uint16Array(bytes.buffer, bytes.byteOffset, n);
    case 'f32':
      return new Float32Array(bytes.buffer, bytes.byteOffset, n);
  }
}

export class ModuleDecoder implements VolumeDecoder {
  constructor(
    private readonly handle: DecoderHandle,
    private readonly voxel: VoxelType,
  ) {}

  push(packetIndex: number, bytes: Uint8Array): void {
    try {
      this.handle.push(packetIndex, bytes);
    } catch (e) {
      throw new DecoderError(`packet ${packetIndex}: ${e instanceof Error ? e.message : String(e)}`);
    }
  }

  completeLevel(b: Box): number {
    const k = this.handle.complete_level(b[0], b[1], b[2], b[3], b[4], b[5]);
    return k < 0 || k >= 255 ? -1 : k;
  }

  extract(b: Box, level: number): VoxelArray {
    try {
      return asVoxelArray(this.handle.extract(level, b[0], b[1], b[2], b[3], b[4], b[5]), this.voxel);
    } catch (e) {
      throw new DecoderError(`extracting level ${level}: ${e instanceof Error ? e.message : String(e)}`);
    }
  }

  dispose(): void {
    this.handle.free?.();
  }
}

export async function createModuleDecoder(url: string, manifest: Manifest): Promise<VolumeDecoder> {
  const m = await loadDecoderModule(url);
  let h: DecoderHandle;
  try {
    h = new m.Decoder(JSON.stringify(manifest.raw));
  } catch (e) {
    throw new DecoderError(`the decoder refused the manifest: ${e instanceof Error ? e.message : String(e)}`);
  }
  return new ModuleDecoder(h, manifest.voxel);
}
