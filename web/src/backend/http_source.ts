/**
 * The volstream server protocol over fetch. The renderer never sees this:
 * it gets textures from the worker, whatever the source.
 */
import { parseDatasetList, parseManifestText } from '../base/manifest';
import { formatBox } from '../base/roi';
import type { Retryable } from '../base/retry';
import type { Box, DatasetSummary, Manifest } from '../base/types';

export class ServerError extends Error {
  constructor(
    message: string,
    readonly status: number,
    /** `Retry-After` of a 503 / 429 answer, as sent. */
    readonly retryAfter: string | null = null,
    /** The server's own message (`{"error": ...}`), without the request context. */
    readonly detail = '',
  ) {
    super(message);
    this.name = 'ServerError';
  }
}

/** A 503 or 429 answer is worth waiting for (ingest in progress, too many streams). */
export function retryableServerError(e: unknown): Retryable | null {
  if (!(e instanceof ServerError) || (e.status !== 503 && e.status !== 429)) return null;
  return { status: e.status, retryAfter: e.retryAfter, reason: e.detail || `HTTP ${e.status}` };
}

/** Where voxels come from. */
export interface VolumeSource {
  listDatasets(signal?: AbortSignal): Promise<DatasetSummary[]>;
  manifest(id: string, signal?: AbortSignal): Promise<Manifest>;
  /** Opens `/stream` for the ROI at `level` with the whole volume at `context`. */
  stream(
    id: string,
    roi: Box,
    level: number,
    context: number,
    signal: AbortSignal,
  ): Promise<ReadableStream<Uint8Array>>;
  /** One packet by its manifest index (`/packets/{n}`, cacheable forever). */
  packet(id: string, index: number, signal: AbortSignal): Promise<Uint8Array>;
}

async function failure(r: Response, what: string): Promise<ServerError> {
  let detail = '';
  try {
    const text = await r.text();
    try {
      const j = JSON.parse(text) as { error?: unknown; message?: unknown };
      const msg = j.error ?? j.message;
      detail = typeof msg === 'string' ? msg : text;
    } catch {
      detail = text;
    }
  } catch {
    /* body unreadable */
  }
  detail = detail.trim().slice(0, 300);
  return new ServerError(
    `${what}: HTTP ${r.status} ${r.statusText}${detail ? ` — ${detail}` : ''}`,
    r.status,
    r.headers.get('retry-after'),
    detail,
  );
}

export class HttpSource implements VolumeSource {
  /**
   * `base` is the API root, e.g. "/api" or "http://127.0.0.1:8080/api";
   * `token` the datasets' access token, sent as `Authorization: Bearer`.
   */
  constructor(
    private readonly base: string,
    private readonly token: string | null = null,
  ) {}

  private url(path: string): string {
    return `${this.base.replace(/\/+$/, '')}${path}`;
  }

  private init(signal?: AbortSignal): RequestInit {
    const init: RequestInit = signal ? { signal } : {};
    if (this.token !== null) init.headers = { Authorization: `Bearer ${this.token}` };
    return init;
  }

  async listDatasets(signal?: AbortSignal): Promise<DatasetSummary[]> {
    const r = await fetch(this.url('/datasets'), this.init(signal));
    if (!r.ok) throw await failure(r, 'listing datasets');
    return parseDatasetList(await r.json());
  }

  async manifest(id: string, signal?: AbortSignal): Promise<Manifest> {
    const r = await fetch(this.url(`/datasets/${encodeURIComponent(id)}`), this.init(signal));
    if (!r.ok) throw await failure(r, `opening dataset ${id}`);
    return parseManifestText(await r.text(), id);
  }

  async stream(
    id: string,
    roi: Box,
    level: number,
    context: number,
    signal: AbortSignal,
  ): Promise<ReadableStream<Uint8Array>> {
    // `context` only when coarser than the ROI level (the protocol's T < C).
    const q = `roi=${formatBox(roi)}&level=${level}${context > level ? `&context=${context}` : ''}`;
    const r = await fetch(this.url(`/datasets/${encodeURIComponent(id)}/stream?${q}`), this.init(signal));
    if (!r.ok) throw await failure(r, `streaming dataset ${id}`);
    if (!r.body) throw new ServerError('streaming: the response has no body', r.status);
    return r.body;
  }

  async packet(id: string, index: number, signal: AbortSignal): Promise<Uint8Array> {
    const r = await fetch(
      this.url(`/datasets/${encodeURIComponent(id)}/packets/${index}`),
      this.init(signal),
    );
    if (!r.ok) throw await failure(r, `fetching packet ${index} of ${id}`);
    return new Uint8Array(await r.arrayBuffer());
  }
}
