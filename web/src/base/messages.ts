/**
 * Messages between the page (frontend) and the fetch/decode worker
 * (backend). Voxel buffers travel as transferables, never copied.
 */
import type { Box, Manifest, Vec3 } from './types';

export type TextureFormat = 'r8' | 'r16f' | 'rgba8';

/** Which texture a volume fills: the whole volume, or the ROI. */
export type Layer = 'context' | 'roi';

export type ToWorker =
  /** Sent at page load, before any dataset is chosen: start compiling the decoder. */
  | { readonly type: 'preload'; readonly decoderUrl: string }
  | {
      readonly type: 'open';
      readonly datasetId: string;
      /** API base, e.g. "/api" or "http://host:port/api". */
      readonly apiBase: string;
      /** The datasets' access token, if the page has one. */
      readonly token: string | null;
      /** URL of the decoder ES module. */
      readonly decoderUrl: string;
    }
  | {
      readonly type: 'request';
      readonly requestId: number;
      /** ROI in level-0 voxels. */
      readonly roi: Box;
      /** Target level inside the ROI. */
      readonly roiLevel: number;
      /** Target level of the whole volume. */
      readonly contextLevel: number;
    }
  | { readonly type: 'close' };

export interface VolumeMessage {
  readonly type: 'volume';
  readonly requestId: number;
  readonly layer: Layer;
  readonly level: number;
  /** Level-0 voxels the texture covers (the level-k box scaled back, clipped). */
  readonly box0: Box;
  /** Texture size (the box at `level`). */
  readonly size: Vec3;
  readonly format: TextureFormat;
  /** Texel t in [0, 1] stands for range[0] + t * (range[1] - range[0]). */
  readonly range: readonly [number, number];
  readonly data: ArrayBuffer;
  /** True when this texture reaches the requested level for its layer. */
  readonly final: boolean;
}

export interface ProgressMessage {
  readonly type: 'progress';
  readonly requestId: number;
  /** Packet payload bytes received for this request. */
  readonly received: number;
  /** Packet payload bytes the request needs (the stream header's total_bytes). */
  readonly total: number;
  /** Bytes per second over the last second or so. */
  readonly rate: number;
  readonly packets: number;
  readonly packetsTotal: number;
  /** Finest complete level of the whole volume and of the ROI (-1: none). */
  readonly contextComplete: number;
  readonly roiComplete: number;
  /** The stream ended with its end frame. */
  readonly done: boolean;
  /** Decode workers beside the worker's decoder, and the packets they have decoded (all requests). */
  readonly decodeWorkers: number;
  readonly decodedByWorkers: number;
}

/** A request was superseded: its stream's AbortController fired. */
export interface AbortedMessage {
  readonly type: 'aborted';
  readonly requestId: number;
  /** What the request was doing: reading its stream, waiting to retry, or already done. */
  readonly phase: 'streaming' | 'waiting' | 'done';
  /** Packet bytes it had received, and the stream's total (0 before the header). */
  readonly received: number;
  readonly total: number;
  /** `AbortSignal.aborted` of the request's fetch, read after abort(). */
  readonly signalAborted: boolean;
}

/** The server answered 503 / 429 (ingest running, too many streams): waiting to retry. */
export interface WaitingMessage {
  readonly type: 'waiting';
  /** The request (null while opening the dataset). */
  readonly requestId: number | null;
  readonly what: 'manifest' | 'stream';
  readonly status: number;
  readonly reason: string;
  readonly attempt: number;
  readonly delayMs: number;
}

export type FromWorker =
  | { readonly type: 'manifest'; readonly manifest: Manifest }
  | VolumeMessage
  | ProgressMessage
  | AbortedMessage
  | WaitingMessage
  | {
      readonly type: 'error';
      readonly requestId: number | null;
      readonly message: string;
      /** Where it came from, for the notice. */
      readonly source: 'server' | 'decoder' | 'stream' | 'client';
    };
