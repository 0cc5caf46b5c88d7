/**
 * Web client timings (`make web-bench`, i.e. `npm run bench:web` with
 * VOLSTREAM_BIN): `volstream serve data/samples --max-rate R` for 1, 10 and
 * 30 Mbit/s (R = bits / 8 bytes per second), a fresh headless Chromium per
 * run (cold cache), and the page's own clock: time from navigation to the
 * server's preview painted (Element Timing of `<img id="preview">`), to the
 * first 3-D frame drawn (`volstream:first-frame-done`) and to a lossless ROI
 * (`data-state="exact"`, the fidelity badge "LOSSLESS"), with the packet
 * bytes received; then frame times of every mode while spinning (WebGL2 on
 * SwiftShader here). Writes docs/web_timing.json and rewrites only the
 * section between `<!-- web:begin -->` and `<!-- web:end -->` of
 * docs/benchmarks.md.
 *
 * WEB_BENCH_RUNS (default 3) runs per cell; WEB_BENCH_RATES (Mbit/s, comma
 * separated) overrides the rates.
 */
import { execFileSync } from 'node:child_process';
import { mkdtempSync, readFileSync, rmSync, writeFileSync } from 'node:fs';
import { cpus, loadavg, tmpdir } from 'node:os';
import { join, resolve } from 'node:path';
import type { BrowserContext, Page } from 'playwright-core';
import { expect, it } from 'vitest';
import { CAMERA_SAMPLES, SEED, requireDist } from './common';
import {
  SAMPLES,
  WEB_ROOT,
  launchChromium,
  startVolstream,
  volstreamBinary,
  type RealServer,
} from './harness';

const DOCS = resolve(WEB_ROOT, '../docs');
const BEGIN = '<!-- web:begin -->';
const END = '<!-- web:end -->';
const RUNS = Number(process.env['WEB_BENCH_RUNS'] ?? '3');
const RATES = (process.env['WEB_BENCH_RATES'] ?? '1,10,30').split(',').map(Number);
const MODES: Array<[string, string]> = [
  ['slices-scalar', 'mode=slices&transparency=scalar'],
  ['slices-binary', 'mode=slices&transparency=binary'],
  ['raycast', 'mode=raycast'],
  ['mip', 'mode=mip'],
  ['xray', 'mode=xray'],
  ['iso', 'mode=iso'],
  ['mpr', 'mode=mpr'],
];
/** Render scales: 0.5 is where the page starts on software GL, 0.3 its floor when frames are slow. */
const SCALES = [0.3, 0.5];

/** Installed before the page's scripts: timestamps of #status changes on the page's clock. */
function recorder(): void {
  const w = window as unknown as { __timing: Record<string, number> };
  w.__timing = {};
  const t = w.__timing;
  const frames: number[] = [];
  (window as unknown as { __frames: number[] }).__frames = frames;
  const look = (): void => {
    const el = document.getElementById('status');
    if (!el) return;
    const now = performance.now();
    const st = el.dataset['state'] ?? '';
    const n = Number(el.dataset['frames'] ?? '0');
    if (st && st !== 'loading' && t['firstImage'] === undefined && n > 0) t['firstImage'] = now;
    if (st === 'exact' && t['exact'] === undefined) t['exact'] = now;
    if (n > 0 && (frames.length === 0 || n !== frames.length)) {
      while (frames.length < n) frames.push(now);
    }
  };
  const start = (): void => {
    const el = document.getElementById('status');
    if (!el) return;
    new MutationObserver(look).observe(el, { attributes: true });
    look();
  };
  // The first contentful paint of the page (any page: also the floor measurement).
  try {
    new PerformanceObserver((list) => {
      for (const e of list.getEntries())
        if (e.name === 'first-contentful-paint' && t['fcp'] === undefined) t['fcp'] = e.startTime;
    }).observe({ type: 'paint', buffered: true });
  } catch {
    /* no Paint Timing */
  }
  // When the server's preview was painted (Element Timing, Chromium).
  try {
    new PerformanceObserver((list) => {
      for (const e of list.getEntries() as Array<
        PerformanceEntry & { identifier?: string; renderTime?: number }
      >) {
        if (e.identifier === 'volstream-preview' && t['previewPaint'] === undefined)
          t['previewPaint'] = e.renderTime || e.startTime;
      }
    }).observe({ type: 'element', buffered: true });
  } catch {
    /* no Element Timing: the preview-shown mark is used */
  }
  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', start);
  else start();
}

interface LoadRun {
  /**
   * The server's preview on screen: painted (Element Timing), else the
   * `volstream:preview-shown` mark; absent when no preview was shown.
   */
  readonly previewMs?: number;
  /** Bytes of the preview PNG (the response body). */
  readonly previewBytes?: number;
  /** The page's first contentful paint. */
  readonly fcpMs?: number;
  /** The first 3-D frame drawn (`volstream:first-frame-done`). */
  readonly firstImageMs: number;
  readonly losslessMs: number;
  readonly bytes: number;
  /**
   * The page's own marks (performance.mark, ms from navigation):
   * `preview-shown` (the server's preview put on the page), `open` (the
   * manifest requested), `manifest`, `first-volume` (the overview texture
   * arrived), `first-frame` (its frame submitted), `first-frame-done` (its
   * GPU work finished: the image is there).
   */
  readonly marks?: Record<string, number>;
}

/**
 * Opens `/?dataset=...` (or the plain `/` that `make run` prints, dataset
 * null) in a fresh browser; `warm`: in a browser that has painted another
 * page first (a user's running browser: its GPU process up), its HTTP cache
 * still without anything of the page.
 */
async function oneLoad(serverUrl: string, dataset: string | null, warm = false): Promise<LoadRun> {
  const b = await launchChromium();
  try {
    if (warm) await paintPlainPage(b.context, serverUrl);
    const page = await b.context.newPage();
    await page.addInitScript(recorder);
    await page.goto(dataset ? `${serverUrl}/?dataset=${dataset}&${CAMERA_SAMPLES}&${SEED}` : `${serverUrl}/`);
    await page.waitForSelector('#status[data-state="exact"]', { timeout: 180_000, state: 'attached' });
    await expect.poll(() => page.textContent('#fidelity'), { timeout: 20_000 }).toBe('LOSSLESS');
    // The first image is there when its frame's GPU work is done (the page marks it).
    await page.waitForFunction(
      () => performance.getEntriesByName('volstream:first-frame-done').length > 0,
      null,
      {
        timeout: 60_000,
      },
    );
    const t = await page.evaluate(() => (window as unknown as { __timing: Record<string, number> }).__timing);
    const bytes = Number(await page.getAttribute('#status', 'data-bytes'));
    const marks = await page.evaluate(() => {
      const o: Record<string, number> = {};
      for (const m of performance.getEntriesByType('mark')) {
        if (m.name.startsWith('volstream:')) o[m.name.slice(10)] = Math.round(m.startTime);
      }
      return o;
    });
    const paint = t['previewPaint'] ?? marks['preview-shown'];
    // The preview PNG's size as fetched (resource timing).
    const previewBytes = await page.evaluate(
      () =>
        (
          performance.getEntriesByType('resource').find((e) => e.name.includes('/preview.png')) as
            PerformanceResourceTiming | undefined
        )?.encodedBodySize ?? 0,
    );
    return {
      ...(paint !== undefined && marks['preview-shown'] !== undefined
        ? { previewMs: Math.round(paint), previewBytes }
        : {}),
      ...(t['fcp'] !== undefined ? { fcpMs: Math.round(t['fcp']) } : {}),
      firstImageMs: marks['first-frame-done'] ?? Math.round(t['firstImage']!),
      losslessMs: Math.round(t['exact']!),
      bytes,
      marks,
    };
  } finally {
    await b.close();
  }
}

/** Opens a trivial page (the API's JSON) in `context`, waits for its first contentful paint, closes it; the paint's time. */
async function paintPlainPage(context: BrowserContext, serverUrl: string): Promise<number> {
  const page = await context.newPage();
  try {
    await page.addInitScript(recorder);
    await page.goto(`${serverUrl}/api/openapi.json`);
    await page.waitForFunction(
      () => (window as unknown as { __timing: Record<string, number> }).__timing['fcp'] !== undefined,
      null,
      { timeout: 20_000 },
    );
    return Math.round(
      await page.evaluate(() => (window as unknown as { __timing: Record<string, number> }).__timing['fcp']!),
    );
  } finally {
    await page.close();
  }
}

/** The first contentful paint of a trivial page in a fresh browser: the floor of any first image. */
async function floorFcp(serverUrl: string): Promise<number> {
  const b = await launchChromium();
  try {
    return await paintPlainPage(b.context, serverUrl);
  } finally {
    await b.close();
  }
}

async function frameTimes(page: Page): Promise<number> {
  // Spinning renders continuously; leave out the frame under way at the start.
  await page.waitForSelector('#status[data-state="exact"]', { timeout: 120_000, state: 'attached' });
  await page
    .waitForSelector('#status[data-fading="0"]', { timeout: 60_000, state: 'attached' })
    .catch(() => undefined); // a slow mode may still be fading: its frames cost the same
  const count = (): Promise<number> =>
    page.evaluate(() => (window as unknown as { __frames: number[] }).__frames.length);
  const start = await count();
  const deadline = Date.now() + 30_000;
  while ((await count()) - start < 6 && Date.now() < deadline) await page.waitForTimeout(250);
  const f = await page.evaluate(() => (window as unknown as { __frames: number[] }).__frames);
  const xs = f.slice(start + 1);
  const gaps = xs.slice(1).map((v, i) => v - xs[i]!);
  gaps.sort((a, b) => a - b);
  return gaps.length > 0 ? Math.round(gaps[Math.floor(gaps.length / 2)]!) : NaN;
}

const median = (v: readonly number[]): number => {
  const s = [...v].sort((a, b) => a - b);
  return s.length % 2 ? s[(s.length - 1) / 2]! : (s[s.length / 2 - 1]! + s[s.length / 2]!) / 2;
};
const fmt = (n: number): string => (Number.isFinite(n) ? String(Math.round(n)) : '–');
const group = (n: number): string => String(Math.round(n)).replace(/\B(?=(\d{3})+(?!\d))/g, ' ');

function rewriteSection(md: string, section: string): string {
  const block = `${BEGIN}\n${section.trim()}\n${END}`;
  const i = md.indexOf(BEGIN);
  const j = md.indexOf(END);
  if (i >= 0 && j > i) return md.slice(0, i) + block + md.slice(j + END.length);
  return `${md.trimEnd()}\n\n${block}\n`;
}

interface BenchResult {
  readonly machine: string;
  readonly chromium: string;
  readonly webgl_renderer: string;
  readonly canvas: string;
  readonly runs_per_cell: number;
  readonly samples: Record<string, { dims: number[]; voxel: string; compressed_bytes: number }>;
  readonly loads: ReadonlyArray<{ mbit: number; sample: string; dataset: string; runs: LoadRun[] }>;
  /** The plain URL `make run` prints (`/`: the page picks the first dataset), unthrottled. */
  readonly plain?: { dataset: string; runs: LoadRun[] };
  /** The same in a browser that has painted another page first (a user's running browser). */
  readonly plain_warm?: { dataset: string; runs: LoadRun[] };
  /** First contentful paint of `/api/openapi.json` in a fresh browser, per run. */
  readonly floor_fcp?: readonly number[];
  /** os.loadavg()[0] before and after: this box is shared. */
  readonly load_average?: readonly [number, number];
  readonly frames: ReadonlyArray<{ sample: string; mode: string; scale: number; msPerFrame: number }>;
}

/** Rewrites the web section of docs/benchmarks.md from a result (docs/web_timing.json). */
function writeSection(r: BenchResult): void {
  const scales = [...new Set(r.frames.map((f) => f.scale))].sort((a, b) => a - b);
  const lines: string[] = [];
  lines.push('## Web client (`make web-bench`)');
  lines.push('');
  lines.push(
    `Machine: ${r.machine}; ${r.chromium}, headless, WebGL2 on ${r.webgl_renderer.includes('SwiftShader') ? 'SwiftShader (software, no GPU)' : r.webgl_renderer}; ` +
      `canvas ${r.canvas} CSS px in a 1160×720 window. Written by \`web/e2e/web_timing.test.ts\`; raw numbers in \`docs/web_timing.json\`.`,
  );
  lines.push('');
  const spread = (v: readonly number[]): string =>
    v.length ? `${fmt(median(v))} (${fmt(Math.min(...v))}–${fmt(Math.max(...v))})` : '–';
  const previews = (runs: readonly LoadRun[]): number[] =>
    runs.map((x) => x.previewMs).filter((x): x is number => typeof x === 'number');
  const allRuns = [...r.loads.flatMap((l) => l.runs), ...(r.plain?.runs ?? [])];
  const allPreviews = previews(allRuns);
  const previewKb = allRuns
    .map((x) => x.previewBytes)
    .filter((x): x is number => typeof x === 'number' && x > 0);
  lines.push(
    'Opening the sample in its default mode (ray cast, ROI the centre half, texture budget from the device): ' +
      '`volstream serve data/samples --max-rate R` with R = rate / 8 bytes per second; a fresh browser per run (cold cache: page, ' +
      'WASM decoder and manifest fetched too). The `?dataset=` links name the camera of the e2e suite (an anterior three-quarter ' +
      'view); the plain `/` opens the default anterior view. Times on the page clock from navigation: ' +
      '**preview** = the server-rendered preview painted (Element Timing of the `<img>`): ' +
      '`GET /api/datasets/{id}/preview.png`, a maximum-intensity projection of the coarse band (the overview the stream sends ' +
      "first) seen from the page's camera, put over the canvas by an inline script of `index.html` before the page's bundle has " +
      "loaded; this is now the first image of the page. **First 3-D frame** = the viewer's first frame with data drawn (its GPU " +
      'fence completed: `volstream:first-frame-done`; the "first image" column of earlier versions of this table); the preview ' +
      'fades out over it in 350 ms. **Lossless ROI** = `data-state="exact"` with the badge at LOSSLESS. Bytes = packet bytes ' +
      `received (\`data-bytes\`): the stream sends the ROI to level 0 and the whole volume to level 1, not the whole store. ` +
      `Median (min–max) of ${r.runs_per_cell} runs.`,
  );
  lines.push('');
  lines.push(
    '`--max-rate` paces the stream only: the page, its bundle, the manifest and the preview ' +
      `(${previewKb.length ? `${fmt(Math.min(...previewKb) / 1000)}–${fmt(Math.max(...previewKb) / 1000)} KB` : 'a PNG'}) ` +
      'come unthrottled from the loopback server, so the preview column is start-up, not network: over a real 1 Mbit/s link ' +
      'the PNG alone would take a further ' +
      `${previewKb.length ? ((median(previewKb) * 8) / 1e6).toFixed(1) : '–'} s. ` +
      "The server makes each dataset's default preview when the dataset becomes ready (the plain `/`); a `camera=` view is " +
      'rendered on request (about 20 ms here).',
  );
  lines.push('');
  const slowest = Math.min(...r.loads.map((l) => l.mbit));
  const transfer = r.loads
    .filter((l) => l.mbit === slowest)
    .map((l) => {
      const sec = (median(l.runs.map((x) => x.bytes)) * 8) / (l.mbit * 1e6);
      const over = median(l.runs.map((x) => x.losslessMs)) / 1000 - sec;
      return `${sec.toFixed(1)} s for the ${l.sample} + ${over.toFixed(1)} s`;
    });
  lines.push(
    `Read the lossless column for the network: at ${slowest} Mbit/s it is the transfer plus start-up (${transfer.join(', ')}). ` +
      'At the higher rates, on this shared 2-core box, the times are mostly start-up (page, WASM compile, manifest) and the first ' +
      'SwiftShader frames of the ray caster (about a second each at scale 0.5), and they vary with the load of the other work here ' +
      'more than with the rate.',
  );
  lines.push('');
  if (r.load_average) {
    lines.push(
      `This box is shared: the 1-minute load average was ${r.load_average[0].toFixed(1)} when the run started and ` +
        `${r.load_average[1].toFixed(1)} when it ended (2 cores); no GPU machine was lent to this task.`,
    );
    lines.push('');
  }
  const breakdown = (label: string, runs: readonly LoadRun[]): string => {
    const col = (k: string): string =>
      spread(runs.map((x) => x.marks?.[k]).filter((x): x is number => typeof x === 'number'));
    return `| ${label} | ${spread(previews(runs))} | ${col('open')} | ${col('manifest')} | ${col('first-volume')} | ${col('first-frame')} | ${col('first-frame-done')} |`;
  };
  const fastest = Math.max(...r.loads.map((l) => l.mbit));
  lines.push(
    "Where the time goes (the page's `performance.mark`s, ms from navigation, median (min–max)): the inline script " +
      'requests the preview at once (for `/` after `GET /api/datasets`, to learn the first ready dataset, the one the page ' +
      "opens). Creating the WebGL context holds the page's thread for hundreds of ms on software GL, and the context and " +
      "the first draw keep the GPU process (SwiftShader) from presenting any frame meanwhile, the preview's included: so the " +
      'page sets up WebGL 150 ms after it starts (the worker is not held up) and, while the preview is on its way, only once ' +
      "it is painted (its Element Timing entry), holding the worker's first answer (the manifest) at most 400 ms for it " +
      '(measured here: the preview painted about 0.3 s sooner, the first 3-D frame about 0.1 s later). The page starts compiling the WASM decoder and the shaders of its mode at load, ' +
      'before a dataset is chosen (a SwiftShader warm-up draw into one pixel); a `?dataset=` link requests its manifest at ' +
      'once, without waiting for the dataset list; the worker posts the manifest before its decoder is ready; the stream opens ' +
      'before the decoder is ready; the overview (the coarse band, a few KB) is drawn as soon as it reaches the page, without ' +
      'waiting for an animation frame. **preview** = the preview painted, **open** = the manifest requested, **manifest** = it ' +
      'reached the page, **overview** = the first texture reached the page, **submitted** = its frame submitted, **drawn** = ' +
      "that frame's GPU work done (a fence), i.e. the first 3-D frame is on screen.",
  );
  lines.push('');
  lines.push('| URL | preview | open | manifest | overview | submitted | drawn |');
  lines.push('| --- | --- | --- | --- | --- | --- | --- |');
  if (r.plain)
    lines.push(breakdown(`\`/\` (what \`make run\` prints; opens ${r.plain.dataset})`, r.plain.runs));
  if (r.plain_warm)
    lines.push(breakdown('`/` in a running browser (another page painted first)', r.plain_warm.runs));
  for (const l of r.loads.filter((x) => x.mbit === fastest)) {
    lines.push(breakdown(`\`/?dataset=${l.dataset}\` at ${l.mbit} Mbit/s`, l.runs));
  }
  lines.push('');
  const firsts = allRuns.map((x) => x.firstImageMs);
  const fcps = allRuns.map((x) => x.fcpMs).filter((x): x is number => typeof x === 'number');
  const withFcp = allRuns.filter((x) => typeof x.fcpMs === 'number' && typeof x.previewMs === 'number');
  const inFirstPaint = withFcp.filter((x) => x.previewMs! <= x.fcpMs!).length;
  lines.push(
    `The preview is on screen ${spread(allPreviews)} ms after navigation over all ${allPreviews.length} runs ` +
      `(of ${allRuns.length}), the first 3-D frame ${spread(firsts)} ms. ` +
      (r.floor_fcp?.length
        ? `A fresh headless Chromium here is slow to paint anything: the first contentful paint of a plain JSON page ` +
          `(\`/api/openapi.json\`) comes ${spread(r.floor_fcp)} ms after navigation; the page's own is ${spread(fcps)} ms, ` +
          `and the preview was in it in ${inFirstPaint} of ${withFcp.length} runs. `
        : '') +
      (r.plain_warm?.runs.length
        ? `In a browser that is already running (it has painted another page, so its GPU process is up; the HTTP cache ` +
          `still holds nothing of volstream) the preview of \`/\` is on screen ${spread(previews(r.plain_warm.runs))} ms ` +
          `after navigation. `
        : '') +
      'That 3-D frame is bound by SwiftShader, not by the network: from the overview reaching the page to its frame drawn is ' +
      'most of a second of software rasterising (the ray caster at render scale 0.5), and where the lossless column is below ' +
      'the first-3-D-frame column the whole request had arrived (and `#status` said `exact`) before that frame was done. On a ' +
      'GPU that step is a few milliseconds.',
  );
  lines.push('');
  lines.push(
    '| rate | sample | stored bytes | preview ms | first 3-D frame ms | lossless ROI ms | packet bytes received |',
  );
  lines.push('| --- | --- | --- | --- | --- | --- | --- |');
  for (const l of r.loads) {
    const f = l.runs.map((x) => x.firstImageMs);
    const e = l.runs.map((x) => x.losslessMs);
    const m = r.samples[l.dataset];
    lines.push(
      `| ${l.mbit} Mbit/s | ${l.dataset} (${m ? `${m.dims.join('×')} ${m.voxel}` : ''}) | ${m ? group(m.compressed_bytes) : ''} | ` +
        `${spread(previews(l.runs))} | ${spread(f)} | ${spread(e)} | ` +
        `${group(median(l.runs.map((x) => x.bytes)))} |`,
    );
  }
  lines.push('');
  lines.push(
    'Frame time per mode: median interval between frames while spinning (`spin=1`), the dataset fully loaded, ' +
      'at a fixed render scale (`quality=`: the fraction of the canvas resolution rendered; 0.5 is where the page starts on software GL, ' +
      '0.3 the floor it lowers to when frames are slow; full scale is too slow on SwiftShader to measure this way). ' +
      'SwiftShader only, on this shared 2-core box: no GPU machine was lent to this task.',
  );
  lines.push('');
  const names = [...new Set(r.frames.map((f) => f.sample))];
  const heads = names.flatMap((s) => scales.map((sc) => `${s} ×${sc} ms`));
  lines.push(`| mode | ${heads.join(' | ')} |`);
  lines.push(`| --- | ${heads.map(() => '---').join(' | ')} |`);
  for (const mode of [...new Set(r.frames.map((f) => f.mode))]) {
    const cells = names.flatMap((s) =>
      scales.map((sc) =>
        fmt(r.frames.find((f) => f.sample === s && f.mode === mode && f.scale === sc)?.msPerFrame ?? NaN),
      ),
    );
    lines.push(`| ${mode} | ${cells.join(' | ')} |`);
  }
  // Read the doc just before writing: other scripts write other sections.
  const mdPath = join(DOCS, 'benchmarks.md');
  writeFileSync(mdPath, rewriteSection(readFileSync(mdPath, 'utf8'), lines.join('\n')));
}

it('measures the web client through volstream serve --max-rate', { timeout: 3_600_000 }, async () => {
  if (process.env['WEB_BENCH_RENDER_ONLY'] === '1') {
    // Only re-render the doc section from the last docs/web_timing.json.
    writeSection(JSON.parse(readFileSync(join(DOCS, 'web_timing.json'), 'utf8')) as BenchResult);
    return;
  }
  requireDist();
  const bin = volstreamBinary();
  const cache = mkdtempSync(join(tmpdir(), 'volstream-bench-cache-'));
  const servers: RealServer[] = [];
  try {
    // Ingest once, unthrottled; every throttled server re-uses the stores.
    const fast = await startVolstream(bin, SAMPLES, { cache });
    servers.push(fast);
    const ids = fast.datasets;
    const samples = [
      ['chest', ids.find((d) => d.startsWith('ct_chest'))],
      ['head', ids.find((d) => d.startsWith('ct_head'))],
    ].filter((x): x is [string, string] => typeof x[1] === 'string');
    expect(samples.length).toBeGreaterThan(0);
    const meta: Record<string, { dims: number[]; voxel: string; compressed_bytes: number }> = {};
    for (const d of (await (await fetch(`${fast.url}/api/datasets`)).json()) as Array<{
      id: string;
      dims: number[];
      voxel: string;
      compressed_bytes: number;
    }>)
      meta[d.id] = d;

    const loadStart = loadavg()[0]!;
    // What a fresh browser here needs to paint anything at all.
    const floor: number[] = [];
    for (let r = 0; r < RUNS; r++) floor.push(await floorFcp(fast.url));
    console.log('floor FCP', JSON.stringify(floor));
    // The URL `make run` prints: the page picks the first ready dataset (the chest).
    const plainRuns: LoadRun[] = [];
    for (let r = 0; r < RUNS; r++) plainRuns.push(await oneLoad(fast.url, null));
    console.log('plain /', JSON.stringify(plainRuns));
    const warmRuns: LoadRun[] = [];
    for (let r = 0; r < RUNS; r++) warmRuns.push(await oneLoad(fast.url, null, true));
    console.log('plain / in a warm browser', JSON.stringify(warmRuns));
    const loads: Array<{ mbit: number; sample: string; dataset: string; runs: LoadRun[] }> = [];
    for (const mbit of RATES) {
      const rate = Math.round((mbit * 1_000_000) / 8);
      const srv = await startVolstream(bin, SAMPLES, { cache, extra: ['--max-rate', String(rate)] });
      servers.push(srv);
      for (const [sample, id] of samples) {
        const runs: LoadRun[] = [];
        for (let r = 0; r < RUNS; r++) runs.push(await oneLoad(srv.url, id));
        loads.push({ mbit, sample, dataset: id, runs });
        console.log(mbit, 'Mbit/s', sample, JSON.stringify(runs));
      }
      await srv.close();
    }

    // Frame times: unthrottled server, spinning, fixed render scale.
    const b = await launchChromium();
    const frames: Array<{ sample: string; mode: string; scale: number; msPerFrame: number }> = [];
    let renderer = '';
    let canvas = '';
    try {
      for (const [sample, id] of samples) {
        for (const [mode, q] of MODES) {
          for (const scale of SCALES) {
            const page = await b.context.newPage();
            await page.addInitScript(recorder);
            await page.goto(
              `${fast.url}/?dataset=${id}&${q}&${CAMERA_SAMPLES}&${SEED}&quality=${scale}&spin=1`,
            );
            const ms = await frameTimes(page);
            if (!renderer) {
              renderer = await page.evaluate(() => {
                const gl = document.createElement('canvas').getContext('webgl2');
                const ext = gl?.getExtension('WEBGL_debug_renderer_info');
                return String(
                  ext ? gl!.getParameter(ext.UNMASKED_RENDERER_WEBGL) : (gl?.getParameter(gl.RENDERER) ?? ''),
                );
              });
              canvas = await page.evaluate(() => {
                const c = document.getElementById('gl')!;
                return `${c.clientWidth}×${c.clientHeight}`;
              });
            }
            frames.push({ sample, mode, scale, msPerFrame: ms });
            console.log(sample, mode, scale, ms, 'ms/frame');
            await page.close();
          }
        }
      }
    } finally {
      await b.close();
    }

    const chromium = execFileSync(process.env['CHROMIUM'] ?? '/usr/bin/chromium', ['--version'])
      .toString()
      .trim();
    const cpu = cpus();
    const machine = `${cpu.length} cores (${cpu[0]?.model.trim() ?? 'unknown CPU'})`;
    const result = {
      written_by: 'web/e2e/web_timing.test.ts (make web-bench)',
      date: new Date().toISOString(),
      machine,
      chromium,
      webgl_renderer: renderer,
      canvas,
      runs_per_cell: RUNS,
      samples: Object.fromEntries(samples.map(([, id]) => [id, meta[id]!])),
      loads,
      plain: { dataset: samples[0]![1], runs: plainRuns },
      plain_warm: { dataset: samples[0]![1], runs: warmRuns },
      floor_fcp: floor,
      load_average: [loadStart, loadavg()[0]!] as const,
      frames,
    };
    writeFileSync(join(DOCS, 'web_timing.json'), `${JSON.stringify(result, null, 2)}\n`);

    writeSection(result);
  } finally {
    for (const s of servers) await s.close();
    rmSync(cache, { recursive: true, force: true });
  }
});
