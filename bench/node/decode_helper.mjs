// The decode helper of web/src/backend/decode_helper.ts for Node's
// worker_threads (web/e2e/decode_workers.test.ts): the same messages, on
// parentPort instead of a Web Worker's self.
import { parentPort } from 'node:worker_threads';

let decoder = null;

parentPort.on('message', (m) => {
  if (m.type === 'init') {
    decoder = (async () => {
      const mod = await import(m.decoderUrl);
      const vs = await mod.loadVolstream(m.wasm);
      return vs.decoder(m.manifestText);
    })();
    decoder.catch(() => undefined);
    return;
  }
  void (async () => {
    try {
      const d = await decoder;
      const r = d.decodeDetached(m.bytes, m.low);
      parentPort.postMessage(
        { type: 'decoded', id: m.id, width: r.width, coeffs: r.coeffs },
        r.coeffs ? [r.coeffs.buffer] : [],
      );
    } catch (e) {
      parentPort.postMessage({
        type: 'failed',
        id: m.id,
        message: e instanceof Error ? e.message : String(e),
      });
    }
  })();
});
