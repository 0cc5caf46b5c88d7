/**
 * The decoder seen by the rest of the client. The real one is the Rust/WASM
 * decoder of crates/wasm (adapted in src/backend/decoder_loader.ts); tests
 * and the e2e harness use the synthetic phantom in e2e/mock/. Nothing else
 * in the client knows which one runs.
 */
import type { Box, Manifest } from './types';

/** Decoded voxels, x fastest, then y, then z; components interleaved. */
export type VoxelArray = Uint8Array | Int16Array | Uint16Array | Float32Array;

export interface VolumeDecoder {
  /** Adds one packet (its bytes exactly as streamed). Throws on a corrupt packet. */
  push(packetIndex: number, bytes: Uint8Array): void;
  /** Finest level at which the level-0 box is reconstructable, or -1. */
  completeLevel(box0: Box): number;
  /**
   * The level-`level` samples covering the level-0 box: the box at level k
   * (floor start, ceil end of /2^k), in the voxel type's native array
   * (rgba8: 4 bytes a voxel; rgbab64: 5 u16 a voxel).
   */
  extract(box0: Box, level: number): VoxelArray;
  /** Frees the decoder's memory. */
  dispose(): void;
}

/** Builds a decoder for one dataset. */
export type DecoderFactory = (manifest: Manifest) => Promise<VolumeDecoder>;

/**
 * The ES module contract of a decoder module loaded by URL (the WASM build
 * in crates/wasm/js/decoder.js, or the e2e mock). wasm-bindgen's web target
 * gives exactly this shape: a default `init` and a `Decoder` class.
 */
export interface DecoderModule {
  default?: (input?: unknown) => Promise<unknown>;
  Decoder: new (manifestJson: string) => DecoderHandle;
}

export interface DecoderHandle {
  push(packetIndex: number, bytes: Uint8Array): void;
  /** Finest complete level of the level-0 box X0..Z1, or a negative number / 255 for none. */
  complete_level(x0: number, y0: number, z0: number, x1: number, y1: number, z1: number): number;
  /**
   * Voxels of the level-0 box at `level`: a typed array of the voxel type,
   * or its little-endian bytes as a Uint8Array.
   */
  extract(level: number, x0: number, y0: number, z0: number, x1: number, y1: number, z1: number): VoxelArray;
  free?: () => void;
}
