/**
 * MOCK DECODER MODULE (e2e only): built by the e2e harness into
 * e2e/.out/decoder/decoder.js and served in place of the WASM decoder, with
 * the same exports as crates/wasm/js/decoder.js.
 */
import { MockDecoderHandle } from './mock_decoder';

export async function loadVolstream(
  source: Response | Promise<Response> | WebAssembly.Module,
): Promise<{ decoder(manifest: string): MockDecoderHandle }> {
  // The mock needs no .wasm; wait for the fetch so errors surface the same way.
  await Promise.resolve(source).catch(() => undefined);
  return { decoder: (manifest: string) => new MockDecoderHandle(manifest) };
}
