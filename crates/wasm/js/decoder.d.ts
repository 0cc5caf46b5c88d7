// Types of decoder.js, the ES module around the volstream WASM decoder.

/** A half-open box `[min, max)` in level-0 voxel indices (x, y, z). */
export interface Roi {
  min: [number, number, number];
  max: [number, number, number];
}

/** One entry of the manifest's packet index. */
export interface PacketEntry {
  level: number;
  kind: "coarse" | "detail";
  brick: [number, number, number];
  /** Byte offset in packets.bin. */
  offset: number;
  /** Byte length (header, payload, CRC). */
  length: number;
}

/** The parts of manifest.json a client usually reads (see docs/codec.md). */
export interface Manifest {
  format: "volstream";
  version: number;
  dims: { x: number; y: number; z: number };
  voxel: "u8" | "i16" | "u16" | "rgba8" | "rgbab64";
  spacing: [number, number, number] | null;
  origin: [number, number, number] | null;
  levels: number;
  brick: number;
  coarse_split: boolean;
  codec: number;
  codec_name: string;
  /** Codec 2's weights fitted to the volume, when they differ from the built-in ones. */
  codec_model?: { pred: number[]; mag: number[]; ext?: number[] };
  value_range: [number, number];
  histogram: { source: "value" | "luma"; min: number; max: number; counts: number[] };
  bytes_per_level: number[];
  original_bytes: number;
  compressed_bytes: number;
  /** The length of every packet, in the canonical order (the decoder's `packets` rebuilds the index). */
  packet_lengths: number[];
  checksum: string;
}

/** An extracted box. */
export interface Extracted {
  /** Extents at the level extracted. */
  dims: [number, number, number];
  voxel: Manifest["voxel"];
  level: number;
  /** Voxel bytes: x fastest, components interleaved, little-endian. */
  data: Uint8Array;
}

/** What `Decoder.prepare` says a packet needs. */
export type Prepared =
  | { state: "held" | "inline" | "waiting" }
  | {
      state: "ready";
      /** The low band of its brick, components one after another (null when not asked for). */
      low: Int32Array | null;
    };

/** A packet's coefficients decoded by `decodeDetached` (width 0 and null: all zero). */
export interface DetachedCoefficients {
  width: 0 | 1 | 2 | 4;
  coeffs: Int8Array | Int16Array | Int32Array | null;
}

export class VolstreamError extends Error {}

/** Instantiates the module from a Response, its bytes or a compiled module. */
export function loadVolstream(
  source: Response | Promise<Response> | ArrayBuffer | ArrayBufferView | WebAssembly.Module,
): Promise<Volstream>;

export class Volstream {
  /** A decoder for manifest.json (pass the original text to keep its checksum). */
  decoder(manifest: string | Uint8Array | Manifest): Decoder;
  /** The text of the last error. */
  lastError(): string;
}

export class Decoder {
  readonly manifest: Manifest;
  readonly packets: PacketEntry[];
  /** Checks, decodes and keeps a packet; returns its manifest index. */
  pushPacket(bytes: Uint8Array): number;
  /**
   * What the packet needs to be decoded by another decoder of the same
   * manifest (a decode worker): held here already, nothing (push it here),
   * the low band of its brick (`low`, for `decodeDetached`), or a coarser
   * packet not decoded here yet.
   */
  prepare(bytes: Uint8Array, lowBand?: boolean): Prepared;
  /** Decodes a packet with the low band another decoder's `prepare` gave, keeping nothing. */
  decodeDetached(bytes: Uint8Array, low?: Int32Array | null): DetachedCoefficients;
  /** Keeps the coefficients `decodeDetached` gave for the packet; returns its manifest index. */
  insertDecoded(bytes: Uint8Array, decoded: DetachedCoefficients): number;
  /** Whether packet `index`'s coefficients are here (not waiting for coarser packets). */
  isDecoded(index: number): boolean;
  /** Packet indices, in priority order, for `roi` (null: whole volume) at `target`. */
  plan(roi: Roi | null, target?: number, context?: number | null): number[];
  /** The finest level available for `roi`, or null. */
  availableLevel(roi?: Roi | null): number | null;
  /** The exact low band at `level` on `roi`. */
  extract(roi?: Roi | null, level?: number): Extracted;
  /**
   * `extract` without the copy: `data` views the module's memory and is
   * valid only until the next call into the module (any of its decoders).
   */
  extractView(roi?: Roi | null, level?: number): Extracted;
  /** The best level available for `roi`, or null before the coarse band. */
  extractBest(roi?: Roi | null): Extracted | null;
  readonly received: number;
  readonly coefficientBytes: number;
  /** Releases the decoder's memory. */
  free(): void;
}
