import { cpSync, existsSync, mkdirSync } from 'node:fs';
import { basename, dirname, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { defineConfig, type Plugin } from 'vite';

const here = dirname(fileURLToPath(import.meta.url));
/** The WASM decoder: its ES module (crates/wasm/js) and the .wasm cargo builds. */
const decoderJs = resolve(here, '../crates/wasm/js/decoder.js');
const decoderWasm = resolve(
  here,
  process.env['VOLSTREAM_WASM'] ?? '../target/wasm32-unknown-unknown/release/volstream_wasm.wasm',
);

/** Copies the WASM decoder next to the page as decoder/ when it has been built. */
function copyDecoder(): Plugin {
  return {
    name: 'volstream-copy-decoder',
    apply: 'build',
    closeBundle() {
      const out = resolve(here, 'dist/decoder');
      for (const f of [decoderJs, decoderWasm]) {
        if (!existsSync(f)) {
          console.warn(`volstream: ${f} not found (make wasm); the page will report the missing decoder`);
          continue;
        }
        mkdirSync(out, { recursive: true });
        cpSync(f, resolve(out, basename(f)));
      }
    },
  };
}

export default defineConfig({
  base: './',
  plugins: [copyDecoder()],
  worker: { format: 'es' },
  build: {
    target: 'es2022',
    sourcemap: true,
    chunkSizeWarningLimit: 1200,
  },
  server: {
    // `npm run dev` against a running `volstream serve` (default port 8080).
    proxy: { '/api': 'http://127.0.0.1:8080', '/decoder': 'http://127.0.0.1:8080' },
  },
});
