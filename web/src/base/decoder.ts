/**
 * The decoder seen by the rest of the client. The real one is the Rust/WASM
 * decoder of crates/wasm (adapted in src/backend/decoder_loader.ts); tests
 * and the e2e harness use the synthetic phantom in e2e/mock/. Nothing else
 * in the client knows which one runs.
 */
import type { Box, Manifest } from './types';

/** Decoded voxels, x fastest, then y, then z; components interleaved. */
export type VoxelArray =
  Uint8Array | Int8Array | Int16Array | Uint16Array | Int32Array | Uint32Array | Float32Array;

export interface VolumeDecoder {
  /** Adds one packet (its bytes exactly as streamed). Throws on a corrupt packet. */
  push(packetIndex: number, bytes: Uint8Array): void;
  /** Finest level at which the level-0 box is reconstructable, or -1. */
  completeLevel(box0: Box): number;
  /**
   * The level-`level` samples covering the level-0 box: the box at level k
   * (floor start, ceil end of /2^k), in the voxel type's native array
   * (rgba8: 4 bytes a voxel; rgbab64: 5 u16 a voxel). It may view the
   * decoder's memory: read it before the next call on the decoder.
   */
  extract(box0: Box, level: number): VoxelArray;
  /** Frees the decoder's memory. */
  dispose(): void;
  /**
   * Decoders that decode in the background (decode workers) say which
   * packets pushed are decoded, when all are, and when some finish; a
   * decoder without these decodes every packet within `push`.
   */
  isDecoded?(packetIndex: number): boolean;
  /** Resolves once every packet pushed so far is decoded; rejects with the first decode error. */
  settled?(): Promise<void>;
  /** Calls `listener` after packets finish decoding in the background. */
  listen?(listener: () => void): void;
  /** Decode workers beside this decoder, and the packets they decoded so far. */
  helpers?(): { workers: number; decoded: number };
}

/** Builds a decoder for one dataset. */
export type DecoderFactory = (manifest: Manifest) => Promise<VolumeDecoder>;

/** A half-open box in level-0 voxels, as the WASM module takes it. */
export interface ModuleRoi {
  min: [number, number, number];
  max: [number, number, number];
}

/**
 * The ES module contract of a decoder module loaded by URL: the WASM
 * decoder's crates/wasm/js/decoder.js (its .wasm beside it), or the e2e mock.
 */
export interface DecoderModule {
  loadVolstream(source: Response | Promise<Response> | WebAssembly.Module): Promise<ModuleInstance>;
}

export interface ModuleInstance {
  /** A decoder for the manifest text (the original text keeps its checksum valid). */
  decoder(manifest: string): ModuleDecoderHandle;
}

export interface ModuleDecoderHandle {
  /** Checks, decodes and keeps a packet; returns its manifest index. Throws on a bad packet. */
  pushPacket(bytes: Uint8Array): number;
  /** The finest level available for the box, or null. */
  availableLevel(roi: ModuleRoi | null): number | null;
  /** The exact level-`level` band on the box: x fastest, components interleaved, little endian. */
  extract(roi: ModuleRoi | null, level: number): { dims: number[]; level: number; data: Uint8Array };
  /**
   * `extract` without copying the box out of the module's memory: `data` is
   * valid only until the next call into the module. Optional (the mock has none).
   */
  extractView?(roi: ModuleRoi | null, level: number): { dims: number[]; level: number; data: Uint8Array };
  free(): void;
  /**
   * Decoding away from this decoder, by a decode worker's decoder of the
   * same manifest (optional: the mock has none). `prepare` says what a
   * packet needs: held already, nothing (push it here), the low band of
   * its brick (`ready`, with `low`), or a coarser packet not decoded yet.
   */
  prepare?(bytes: Uint8Array, lowBand?: boolean): PreparedPacket;
  /** Decodes a packet with another decoder's low band, keeping nothing. */
  decodeDetached?(bytes: Uint8Array, low: Int32Array | null): DetachedCoefficients;
  /** Keeps the coefficients a decode worker gave; returns the packet's manifest index. */
  insertDecoded?(bytes: Uint8Array, decoded: DetachedCoefficients): number;
  /** Whether packet `index`'s coefficients are here (not waiting for coarser packets). */
  isDecoded?(index: number): boolean;
}

/** What `ModuleDecoderHandle.prepare` says a packet needs. */
export type PreparedPacket =
  | { state: 'held' | 'inline' | 'waiting' }
  | { state: 'ready'; /** Null when not asked for. */ low: Int32Array | null };

/** A packet's coefficients from `decodeDetached` (width 0, null: all zero). */
export interface DetachedCoefficients {
  width: 0 | 1 | 2 | 4;
  coeffs: Int8Array | Int16Array | Int32Array | null;
}
