/// <reference lib="webworker" />
/**
 * The fetch + decode worker. The page posts `open` and `request`; the
 * worker streams, decodes and posts texture payloads back. Decoding never
 * runs on the main thread.
 */
import type { FromWorker, ToWorker } from '../base/messages';
import { DeferredDecoder, loadDecoderModule } from './decoder_loader';
import { createPooledDecoder } from './decode_pool';
import { withRetry } from '../base/retry';
import { HttpSource, retryableServerError } from './http_source';
import { Session } from './session';

declare const self: DedicatedWorkerGlobalScope;

let session: Session | null = null;
let opening: Promise<Session | null> | null = null;
let generation = 0;
/** Aborts the manifest wait of the dataset being opened. */
let openAbort: AbortController | null = null;

function post(m: FromWorker, transfer: Transferable[] = []): void {
  self.postMessage(m, transfer);
}

function fail(e: unknown, source: 'server' | 'decoder' | 'client', requestId: number | null = null): void {
  const message = e instanceof Error ? e.message : String(e);
  const src = e instanceof Error && e.name === 'DecoderError' ? 'decoder' : source;
  post({ type: 'error', requestId, message, source: src });
}

self.onmessage = (ev: MessageEvent<ToWorker>): void => {
  const msg = ev.data;
  switch (msg.type) {
    case 'preload':
      // Page load: compile the decoder while the page picks a dataset.
      loadDecoderModule(msg.decoderUrl).catch(() => undefined); // reported on open
      return;
    case 'open': {
      session?.close();
      session = null;
      openAbort?.abort();
      const abort = new AbortController();
      openAbort = abort;
      const gen = ++generation;
      const source = new HttpSource(msg.apiBase, msg.token);
      // The decoder compiles while the manifest is fetched.
      loadDecoderModule(msg.decoderUrl).catch(() => undefined);
      opening = (async () => {
        try {
          // 503 + Retry-After while the dataset is queued or being ingested: wait.
          const manifest = await withRetry(() => source.manifest(msg.datasetId, abort.signal), {
            retryable: retryableServerError,
            signal: abort.signal,
            onWait: (w) => post({ type: 'waiting', requestId: null, what: 'manifest', ...w }),
          });
          if (gen !== generation) return null;
          // The page lays out the view and sends its request, and the stream
          // opens, while the decoder finishes compiling.
          // A decoder that fails is reported by the request waiting for it.
          const made = createPooledDecoder(msg.decoderUrl, manifest);
          made.catch(() => undefined);
          session = new Session(manifest, new DeferredDecoder(made), source, post, { ready: made });
          post({ type: 'manifest', manifest });
          return session;
        } catch (e) {
          if (gen === generation) fail(e, 'server');
          return null;
        }
      })();
      return;
    }
    case 'request': {
      const gen = generation;
      void (opening ?? Promise.resolve(session)).then((s) => {
        if (s && gen === generation) void s.request(msg);
      });
      return;
    }
    case 'close': {
      generation++;
      openAbort?.abort();
      session?.close();
      session = null;
      return;
    }
  }
};
