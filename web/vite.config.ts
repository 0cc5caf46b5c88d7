import { cpSync, existsSync, mkdirSync } from 'node:fs';
import { dirname, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { defineConfig, type Plugin } from 'vite';

const here = dirname(fileURLToPath(import.meta.url));
/** The WASM decoder's ES module and .wasm, built by crates/wasm. */
const wasmDir = resolve(here, '../crates/wasm/js');

/** Copies the WASM decoder next to the page as decoder/ when it has been built. */
function copyDecoder(): Plugin {
  return {
    name: 'volstream-copy-decoder',
    apply: 'build',
    closeBundle() {
      if (!existsSync(resolve(wasmDir, 'decoder.js'))) {
        console.warn(`volstream: ${wasmDir}/decoder.js not found; dist/decoder/ left out`);
        return;
      }
      const out = resolve(here, 'dist/decoder');
      mkdirSync(out, { recursive: true });
      cpSync(wasmDir, out, { recursive: true, filter: (p) => !p.endsWith('.d.ts') });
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
