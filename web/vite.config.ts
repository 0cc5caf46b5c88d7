import { cpSync, existsSync, mkdirSync } from 'node:fs';
import { basename, dirname, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { build, defineConfig, type Plugin } from 'vite';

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

/** The preview's start-up script (src/frontend/preview_boot.ts) as one classic script. */
async function previewScript(): Promise<string> {
  const out = await build({
    configFile: false,
    logLevel: 'warn',
    root: here,
    build: {
      write: false,
      target: 'es2022',
      minify: true,
      lib: {
        entry: resolve(here, 'src/frontend/preview_boot.ts'),
        formats: ['iife'],
        name: 'volstreamPreviewBoot',
        fileName: () => 'preview_boot.js',
      },
    },
  });
  for (const o of Array.isArray(out) ? out : [out]) {
    if (!('output' in o)) continue;
    for (const c of o.output) {
      if (c.type !== 'chunk') continue;
      if (/<\/script/i.test(c.code)) throw new Error('volstream: the preview script contains </script');
      return c.code;
    }
  }
  throw new Error('volstream: building src/frontend/preview_boot.ts gave no script');
}

/**
 * Puts the preview's start-up script inline in index.html's head, right
 * after `<meta charset>` (which must stay in the first 1024 bytes) and before
 * the stylesheet (an inline script after a loading stylesheet waits for it):
 * it runs before the page's bundle is fetched (see src/frontend/preview.ts).
 */
function inlinePreview(): Plugin {
  let built: Promise<string> | null = null;
  let dev = false;
  return {
    name: 'volstream-inline-preview',
    configResolved(config) {
      dev = config.command === 'serve';
    },
    async transformIndexHtml(html) {
      // Rebuilt per request in `npm run dev`, once per build otherwise.
      const code = await (dev ? previewScript() : (built ??= previewScript()));
      const charset = /<meta charset="utf-8" \/>\n/i;
      if (!charset.test(html)) throw new Error('volstream: index.html has no <meta charset="utf-8" />');
      return html.replace(charset, (m) => `${m}    <script>${code}</script>\n`);
    },
  };
}

export default defineConfig({
  base: './',
  plugins: [inlinePreview(), copyDecoder()],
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
