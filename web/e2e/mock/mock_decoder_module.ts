/**
 * MOCK DECODER MODULE (e2e only): built by the e2e harness into
 * e2e/.out/decoder/decoder.js and served in place of the WASM decoder.
 */
export { MockDecoderHandle as Decoder } from './mock_decoder';

export default function init(): Promise<void> {
  return Promise.resolve();
}
