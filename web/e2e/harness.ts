/**
 * E2E harness: `volstream serve` started on the bundled samples (the real
 * suite), or a static server for the built page plus a MOCK volstream API
 * (manifest + framed stream from e2e/mock, decoder module built from
 * e2e/mock/mock_decoder_module.ts; the mock suite), and headless Debian
 * Chromium through playwright-core.
 */
import { createReadStream, existsSync, mkdirSync, statSync } from 'node:fs';
import { createServer, type Server, type ServerResponse } from 'node:http';
import type { AddressInfo } from 'node:net';
import { tmpdir } from 'node:os';
import { dirname, extname, join, normalize, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { mkdtempSync, rmSync } from 'node:fs';
import { chromium, type BrowserContext } from 'playwright-core';
import { parseManifest } from '../src/base/manifest';
import { parseBox } from '../src/base/roi';
import { PacketTable } from '../src/base/schedule';
import { END_INDEX, STREAM_VERSION } from '../src/base/stream_frames';
import { mockManifest, mockPacket, type MockDatasetSpec, type MockManifestJson } from './mock/mock_store';
import { voxelBytes } from '../src/base/types';

const here = dirname(fileURLToPath(import.meta.url));
export const WEB_ROOT = resolve(here, '..');
export const DIST = resolve(WEB_ROOT, 'dist');
export const OUT = resolve(here, '.out');
export const BASELINES = resolve(here, 'baselines');

export const MOCK_DATASETS: MockDatasetSpec[] = [
  { id: 'head', name: 'Synthetic CT head (mock)', dims: [192, 192, 160], voxel: 'i16', spacing: [1, 1, 1.2] },
  { id: 'head-u8', name: 'Synthetic head, 8-bit (mock)', dims: [128, 128, 112], voxel: 'u8' },
];

export interface StreamRecord {
  readonly dataset: string;
  readonly query: string;
  readonly packets: number;
  sent: number;
  finished: boolean;
  aborted: boolean;
}

const MIME: Record<string, string> = {
  '.html': 'text/html; charset=utf-8',
  '.js': 'text/javascript; charset=utf-8',
  '.mjs': 'text/javascript; charset=utf-8',
  '.css': 'text/css; charset=utf-8',
  '.wasm': 'application/wasm',
  '.json': 'application/json',
  '.map': 'application/json',
  '.svg': 'image/svg+xml',
  '.png': 'image/png',
};

/** Builds the mock decoder module with Vite (library mode) into e2e/.out/decoder/. */
export async function buildMockDecoder(): Promise<string> {
  const { build } = await import('vite');
  const outDir = resolve(OUT, 'decoder');
  await build({
    configFile: false,
    logLevel: 'warn',
    root: WEB_ROOT,
    build: {
      outDir,
      emptyOutDir: true,
      target: 'es2022',
      minify: false,
      lib: {
        entry: resolve(here, 'mock/mock_decoder_module.ts'),
        formats: ['es'],
        fileName: () => 'decoder.js',
      },
    },
  });
  return outDir;
}

export interface MockServer {
  readonly url: string;
  readonly streams: StreamRecord[];
  /** `/packets/{n}` requests served. */
  readonly packetRequests: Array<{ dataset: string; index: number }>;
  /** Bytes per second for stream bodies (0 = unthrottled). */
  rate: number;
  close(): Promise<void>;
}

function send(res: ServerResponse, status: number, body: string, type = 'application/json'): void {
  res.writeHead(status, { 'content-type': type, 'cache-control': 'no-store' });
  res.end(body);
}

function serveFile(res: ServerResponse, path: string): void {
  res.writeHead(200, {
    'content-type': MIME[extname(path)] ?? 'application/octet-stream',
    'content-length': statSync(path).size,
    'cache-control': 'no-store',
  });
  createReadStream(path).pipe(res);
}

const sleep = (ms: number): Promise<void> => new Promise((r) => setTimeout(r, ms));

export async function startMockServer(decoderDir: string): Promise<MockServer> {
  const manifests = new Map<string, MockManifestJson>();
  for (const d of MOCK_DATASETS) manifests.set(d.id, mockManifest(d));
  const streams: StreamRecord[] = [];
  const packetRequests: Array<{ dataset: string; index: number }> = [];
  const state = { rate: 0 };

  async function stream(res: ServerResponse, id: string, q: URLSearchParams): Promise<void> {
    const raw = manifests.get(id)!;
    const m = parseManifest(raw, id);
    const roi = parseBox(q.get('roi') ?? '');
    const level = Number(q.get('level') ?? '0');
    const hasContext = q.has('context');
    const context = hasContext ? Number(q.get('context')) : m.levels;
    // As docs/protocol.md: T < C <= L when context is given.
    if (
      !roi ||
      !Number.isInteger(level) ||
      !Number.isInteger(context) ||
      (hasContext && !(level < context && context <= m.levels))
    ) {
      send(res, 400, JSON.stringify({ error: 'bad roi, level or context' }));
      return;
    }
    const order = new PacketTable(m).streamOrder(roi, level, context);
    const total = order.reduce((s, i) => s + m.packets[i]!.length, 0);
    const rec: StreamRecord = {
      dataset: id,
      query: q.toString(),
      packets: order.length,
      sent: 0,
      finished: false,
      aborted: false,
    };
    streams.push(rec);
    let closed = false;
    res.on('close', () => {
      closed = true;
      if (!rec.finished) rec.aborted = true;
    });
    res.writeHead(200, { 'content-type': 'application/octet-stream', 'cache-control': 'no-store' });
    const json = Buffer.from(JSON.stringify({ packets: order, total_bytes: total }));
    const head = Buffer.alloc(12);
    head.write('VSST', 0, 'ascii');
    head.writeUInt32LE(STREAM_VERSION, 4);
    head.writeUInt32LE(json.length, 8);
    res.write(Buffer.concat([head, json]));
    const chunk = 32 * 1024;
    let pending: Buffer[] = [];
    let pendingBytes = 0;
    const flush = async (): Promise<void> => {
      if (pendingBytes === 0) return;
      const b = Buffer.concat(pending);
      pending = [];
      pendingBytes = 0;
      for (let o = 0; o < b.length && !closed; o += chunk) {
        const part = b.subarray(o, o + chunk);
        if (!res.write(part)) await new Promise<void>((r) => res.once('drain', () => r()));
        if (state.rate > 0) await sleep((part.length / state.rate) * 1000);
      }
    };
    for (const i of order) {
      if (closed) return;
      const bytes = mockPacket(raw, i);
      const fh = Buffer.alloc(8);
      fh.writeUInt32LE(i, 0);
      fh.writeUInt32LE(bytes.length, 4);
      pending.push(fh, Buffer.from(bytes.buffer, bytes.byteOffset, bytes.byteLength));
      pendingBytes += 8 + bytes.length;
      rec.sent++;
      if (pendingBytes >= chunk) await flush();
    }
    await flush();
    if (closed) return;
    const end = Buffer.alloc(8);
    end.writeUInt32LE(END_INDEX, 0);
    end.writeUInt32LE(0, 4);
    rec.finished = true;
    res.end(end);
  }

  const server: Server = createServer((req, res) => {
    const url = new URL(req.url ?? '/', 'http://localhost');
    const path = decodeURIComponent(url.pathname);
    if (path === '/api/datasets') {
      const list = MOCK_DATASETS.map((d) => {
        const m = manifests.get(d.id)!;
        const orig = d.dims[0] * d.dims[1] * d.dims[2] * voxelBytes(d.voxel);
        return {
          id: d.id,
          name: d.name,
          status: 'ready',
          progress: 1,
          dims: d.dims,
          voxel: d.voxel,
          spacing: d.spacing ?? null,
          original_bytes: orig,
          compressed_bytes: m.compressed_bytes,
        };
      });
      send(res, 200, JSON.stringify(list));
      return;
    }
    const pk = /^\/api\/datasets\/([^/]+)\/packets\/(\d+)$/.exec(path);
    if (pk) {
      const raw = manifests.get(pk[1]!);
      const n = Number(pk[2]);
      if (!raw || n >= raw.packet_lengths.length) {
        send(res, 404, JSON.stringify({ error: `no packet ${n}` }));
        return;
      }
      const bytes = mockPacket(raw, n);
      packetRequests.push({ dataset: pk[1]!, index: n });
      res.writeHead(200, { 'content-type': 'application/octet-stream', 'content-length': bytes.length });
      res.end(Buffer.from(bytes.buffer, bytes.byteOffset, bytes.byteLength));
      return;
    }
    // The mock has no renderer: its answer to the server's preview is 404,
    // so the page goes without one (the real suite covers the preview).
    if (/^\/api\/datasets\/[^/]+\/preview\.png$/.test(path)) {
      send(res, 404, JSON.stringify({ error: 'the mock API has no preview' }));
      return;
    }
    const mm = /^\/api\/datasets\/([^/]+)(\/stream)?$/.exec(path);
    if (mm) {
      const id = mm[1]!;
      if (!manifests.has(id)) {
        send(res, 404, JSON.stringify({ error: `no dataset ${id}` }));
        return;
      }
      if (mm[2]) void stream(res, id, url.searchParams);
      else send(res, 200, JSON.stringify(manifests.get(id)));
      return;
    }
    const root = path.startsWith('/decoder/') ? decoderDir : DIST;
    const rel = path.startsWith('/decoder/')
      ? path.slice('/decoder/'.length)
      : path === '/'
        ? 'index.html'
        : path.slice(1);
    const file = normalize(join(root, rel));
    if (!file.startsWith(root) || !existsSync(file) || statSync(file).isDirectory()) {
      send(res, 404, 'not found', 'text/plain');
      return;
    }
    serveFile(res, file);
  });
  await new Promise<void>((r) => server.listen(0, '127.0.0.1', () => r()));
  const port = (server.address() as AddressInfo).port;
  return {
    url: `http://127.0.0.1:${port}`,
    streams,
    packetRequests,
    get rate() {
      return state.rate;
    },
    set rate(v: number) {
      state.rate = v;
    },
    close: () =>
      new Promise<void>((r) => {
        server.closeAllConnections();
        server.close(() => r());
      }),
  };
}

export interface RealServer {
  readonly url: string;
  /** Ids of the datasets that finished ingest. */
  readonly datasets: string[];
  /** The server's log (stderr) so far. */
  log(): string;
  close(): Promise<void>;
}

export interface VolstreamOptions {
  /** More `volstream serve` flags (`--max-rate`, `--max-streams`). */
  readonly extra?: readonly string[];
  /** Store cache to use (kept); by default a temporary one, removed on close. */
  readonly cache?: string;
  /** RUST_LOG for the server. */
  readonly rustLog?: string;
}

/** `../target/release/volstream` unless VOLSTREAM_BIN names another. */
export function volstreamBinary(): string {
  const bin = process.env['VOLSTREAM_BIN'] ?? resolve(WEB_ROOT, '../target/release/volstream');
  if (!existsSync(bin)) {
    throw new Error(`${bin} not found: cargo build --release -p volstream-cli (or set VOLSTREAM_BIN)`);
  }
  return resolve(bin);
}

/** The bundled samples, or VOLSTREAM_REPO. */
export const SAMPLES = process.env['VOLSTREAM_REPO'] ?? resolve(WEB_ROOT, '../data/samples');

/**
 * Starts `volstream serve` on an ephemeral port over REPO (serving `dist/`
 * at `/`) and waits until every dataset is ingested.
 */
export async function startVolstream(
  bin: string,
  repo: string,
  opts: VolstreamOptions = {},
): Promise<RealServer> {
  const { spawn } = await import('node:child_process');
  const ownCache = opts.cache === undefined;
  const cache = opts.cache ?? mkdtempSync(join(tmpdir(), 'volstream-e2e-cache-'));
  const child = spawn(
    bin,
    ['serve', repo, '--addr', '127.0.0.1:0', '--cache', cache, '--web', DIST, ...(opts.extra ?? [])],
    {
      stdio: ['ignore', 'pipe', 'pipe'],
      env: { ...process.env, ...(opts.rustLog ? { RUST_LOG: opts.rustLog } : {}) },
    },
  );
  let log = '';
  child.stderr.on('data', (b: Buffer) => (log = (log + b.toString()).slice(-1_000_000)));
  const url = await new Promise<string>((resolveUrl, reject) => {
    let out = '';
    const t = setTimeout(() => reject(new Error(`volstream serve printed no address:\n${log}`)), 60_000);
    child.stdout.on('data', (b: Buffer) => {
      out += b.toString();
      const m = /at (http:\/\/[^\s/]+)/.exec(out);
      if (m) {
        clearTimeout(t);
        resolveUrl(m[1]!);
      }
    });
    child.on('exit', (code) => reject(new Error(`volstream serve exited (${code}):\n${log}`)));
  });
  const deadline = Date.now() + 180_000;
  let ready: string[];
  for (;;) {
    const list = (await (await fetch(`${url}/api/datasets`)).json()) as Array<{ id: string; status: string }>;
    ready = list.filter((d) => d.status === 'ready').map((d) => d.id);
    if (list.every((d) => d.status === 'ready' || d.status === 'failed')) break;
    if (Date.now() > deadline) throw new Error('datasets not ingested in time');
    await sleep(250);
  }
  return {
    url,
    datasets: ready,
    log: () => log,
    close: async () => {
      if (child.exitCode === null) {
        child.kill('SIGTERM');
        await new Promise<void>((r) => (child.exitCode !== null ? r() : child.once('exit', () => r())));
      }
      if (ownCache) rmSync(cache, { recursive: true, force: true });
    },
  };
}

export const CHROMIUM_ARGS = [
  '--headless',
  '--no-sandbox',
  '--use-angle=swiftshader',
  '--enable-unsafe-swiftshader',
  '--disable-background-networking',
  '--disable-component-update',
  '--disable-sync',
  '--no-first-run',
  '--disable-quic',
];

export interface LaunchedBrowser {
  readonly context: BrowserContext;
  close(): Promise<void>;
}

/** Debian Chromium in a fresh user-data-dir; never a downloaded browser. */
export async function launchChromium(
  viewport: { width: number; height: number } = { width: 1160, height: 720 },
): Promise<LaunchedBrowser> {
  const exe = process.env['CHROMIUM'] ?? '/usr/bin/chromium';
  if (!existsSync(exe)) throw new Error(`${exe} not found: apt-get install -y chromium`);
  const userDir = mkdtempSync(join(tmpdir(), 'volstream-e2e-'));
  const context = await chromium.launchPersistentContext(userDir, {
    executablePath: exe,
    headless: true,
    args: CHROMIUM_ARGS,
    viewport,
    deviceScaleFactor: 1,
  });
  return {
    context,
    close: async () => {
      await context.close();
      rmSync(userDir, { recursive: true, force: true });
    },
  };
}

export function ensureDir(p: string): void {
  mkdirSync(p, { recursive: true });
}
