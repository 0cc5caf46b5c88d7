/// <reference lib="webworker" />
/**
 * A decode helper worker (see decode_pool.ts): a WASM decoder of the
 * dataset's manifest that decodes the packets the decode worker hands it,
 * with the low band of their brick, and posts their coefficients back.
 * It keeps nothing between packets.
 */
import type { DecoderModule, ModuleDecoderHandle } from '../base/decoder';
import type { HelperReply, HelperRequest } from './decode_pool';

declare const self: DedicatedWorkerGlobalScope;

let decoder: Promise<ModuleDecoderHandle> | null = null;

function post(m: HelperReply, transfer: Transferable[] = []): void {
  self.postMessage(m, transfer);
}

self.onmessage = (ev: MessageEvent<HelperRequest>): void => {
  const m = ev.data;
  if (m.type === 'init') {
    decoder = (async () => {
      const mod = (await import(/* @vite-ignore */ m.decoderUrl)) as DecoderModule;
      const vs = await mod.loadVolstream(m.wasm);
      return vs.decoder(m.manifestText);
    })();
    decoder.catch(() => undefined); // reported by each decode
    return;
  }
  void (async () => {
    try {
      if (!decoder) throw new Error('the helper was not initialised');
      const d = await decoder;
      if (!d.decodeDetached) throw new Error('the decoder module cannot decode detached packets');
      const r = d.decodeDetached(m.bytes, m.low);
      post(
        { type: 'decoded', id: m.id, width: r.width, coeffs: r.coeffs },
        r.coeffs ? [r.coeffs.buffer] : [],
      );
    } catch (e) {
      post({ type: 'failed', id: m.id, message: e instanceof Error ? e.message : String(e) });
    }
  })();
};
