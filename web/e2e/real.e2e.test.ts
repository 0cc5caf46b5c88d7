/**
 * The REAL suite (`npm run e2e`, run by `make e2e`): headless Chromium
 * (WebGL2 through SwiftShader) against `volstream serve` on the bundled
 * samples with the real WASM decoder. First render; refinement to `exact`;
 * a screenshot of every mode of both samples against a committed baseline
 * (e2e/baselines/real/<sample>-<mode>.png; UPDATE_BASELINES=1 rewrites
 * them); bad URL values; an ROI change that cancels the old stream on a
 * server with `--max-rate` and `--max-streams 1`; waiting out a 503.
 *
 * VOLSTREAM_BIN names the binary (default ../target/release/volstream).
 * VOLSTREAM_E2E_URL runs against a server that is already running instead:
 * then baselines and the tests that need their own server are skipped.
 */
import { mkdirSync, mkdtempSync, rmSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import type { Page, Request } from 'playwright-core';
import { afterAll, beforeAll, describe, expect, it } from 'vitest';
import {
  CAMERA_SAMPLES,
  LIMITS,
  Pages,
  SEED,
  requireDist,
  settle,
  shotViewport,
  status,
  waitState,
} from './common';
import {
  BASELINES,
  OUT,
  SAMPLES,
  launchChromium,
  startVolstream,
  volstreamBinary,
  type LaunchedBrowser,
  type RealServer,
} from './harness';
import { compareBaseline, decode, foregroundDiff, previewCorrelation, stats } from './images';
import { brightness, colourfulness, writeColourRepo, writeScalarTypesRepo } from './colour_volume';

const externalUrl = process.env['VOLSTREAM_E2E_URL']?.replace(/\/+$/, '') ?? null;
const CAMERA = `${CAMERA_SAMPLES}&${SEED}`;
/** Bytes per second of the throttled server: the chest's first request (~1 MB) takes ~5 s. */
const RATE = 200_000;
const shots = join(OUT, 'shots', 'real');
const baselines = join(BASELINES, 'real');

let server: RealServer | null = null;
/** The same samples behind `--max-rate RATE --max-streams 1`. */
let slow: RealServer | null = null;
let cache: string | null = null;
let browser: LaunchedBrowser;
let pages: Pages;
let slowPages: Pages | null = null;
let base: string;
let chest: string;
let head: string | null = null;

function pick(ids: readonly string[], prefix: string): string | null {
  return ids.find((d) => d.startsWith(prefix)) ?? null;
}

beforeAll(async () => {
  requireDist();
  mkdirSync(shots, { recursive: true });
  mkdirSync(baselines, { recursive: true });
  let ids: string[];
  if (externalUrl) {
    base = externalUrl;
    const list = (await (await fetch(`${base}/api/datasets`)).json()) as Array<{
      id: string;
      status: string;
    }>;
    ids = list.filter((d) => d.status === 'ready').map((d) => d.id);
  } else {
    const bin = volstreamBinary();
    cache = mkdtempSync(join(tmpdir(), 'volstream-e2e-cache-'));
    server = await startVolstream(bin, SAMPLES, { cache });
    // Same cache: the stores are re-used, nothing is encoded twice.
    slow = await startVolstream(bin, SAMPLES, {
      cache,
      extra: ['--max-rate', String(RATE), '--max-streams', '1'],
      rustLog: 'info,volstream_server=debug,tower_http=debug',
    });
    base = server.url;
    ids = server.datasets;
  }
  const envDataset = process.env['VOLSTREAM_E2E_DATASET'];
  chest = envDataset ?? pick(ids, 'ct_chest') ?? ids[0]!;
  head = envDataset ? null : pick(ids, 'ct_head');
  expect(chest, 'no dataset is ready on the server').toBeTruthy();
  // A smaller window than the mock suite's: SwiftShader's time is per pixel.
  browser = await launchChromium({ width: 960, height: 600 });
  pages = new Pages(browser, base);
  if (slow) slowPages = new Pages(browser, slow.url);
});

afterAll(async () => {
  await browser?.close();
  await server?.close();
  await slow?.close();
  if (cache) rmSync(cache, { recursive: true, force: true });
});

/** Every mode at its defaults (window, transfer function, threshold, opacity). */
const MODES: Array<[string, string]> = [
  ['slices-scalar', 'mode=slices&transparency=scalar'],
  ['slices-binary', 'mode=slices&transparency=binary'],
  ['raycast', 'mode=raycast'],
  ['mip', 'mode=mip'],
  ['xray', 'mode=xray'],
  ['iso', 'mode=iso'],
  ['mpr', 'mode=mpr'],
];

async function everyMode(sample: string, dataset: string): Promise<void> {
  const images = new Map<string, Buffer>();
  const frames: Record<string, unknown> = {};
  for (const [name, q] of MODES) {
    const page = await pages.open(`dataset=${dataset}&${q}&${CAMERA}&${LIMITS}`);
    await settle(page);
    const png = await shotViewport(page);
    const st = await status(page);
    frames[name] = { fps: Number(st['fps']), level: st['level'] };
    images.set(name, png);
    writeFileSync(join(shots, `${sample}-${name}.png`), png);
    await page.close();
  }
  writeFileSync(join(OUT, `modes-${sample}.json`), JSON.stringify(frames, null, 2));
  const decoded = new Map([...images].map(([k, v]) => [k, decode(v)]));
  for (const [name, img] of decoded) {
    const s = stats(img);
    expect(s.std, `${sample} ${name} is blank`).toBeGreaterThan(8);
    expect(s.coverage, `${sample} ${name} covers too little`).toBeGreaterThan(0.03);
  }
  const names = [...decoded.keys()];
  for (let i = 0; i < names.length; i++) {
    for (let j = i + 1; j < names.length; j++) {
      const d = foregroundDiff(decoded.get(names[i]!)!, decoded.get(names[j]!)!);
      expect(d, `${sample}: ${names[i]} and ${names[j]} look the same`).toBeGreaterThan(6);
    }
  }
  if (!externalUrl) {
    for (const [name, png] of images) {
      const file = `${sample}-${name}.png`;
      const r = compareBaseline(join(baselines, file), png);
      expect(r.fraction, `${sample} ${name} differs from e2e/baselines/real/${file}`).toBeLessThan(0.02);
    }
  }
  expect(pages.take()).toEqual([]);
}

interface SeenStream {
  url: string;
  /** Date.now() of the request and of its response headers. */
  at: number;
  answeredAt: number | null;
  status: number | null;
  failure: string | null;
}

/** Stream requests the page made (its worker's fetches), with how each ended. */
function watchStreams(page: Page): SeenStream[] {
  const seen: Array<SeenStream & { req: Request }> = [];
  const find = (r: Request) => seen.find((s) => s.req === r);
  page.on('request', (r) => {
    if (r.url().includes('/stream?'))
      seen.push({ url: r.url(), at: Date.now(), answeredAt: null, status: null, failure: null, req: r });
  });
  page.on('response', (res) => {
    const s = find(res.request());
    if (s) {
      s.status = res.status();
      s.answeredAt = Date.now();
    }
  });
  page.on('requestfinished', (r) => {
    const s = find(r);
    if (s) s.failure = 'finished';
  });
  page.on('requestfailed', (r) => {
    const s = find(r);
    if (s) s.failure = r.failure()?.errorText ?? 'failed';
  });
  return seen;
}

const count = (text: string, re: RegExp): number => (text.match(new RegExp(re.source, 'g')) ?? []).length;

/** A server of its own on `repo` (removed afterwards), with pages that must log no errors. */
async function withRepoServer(
  repo: string,
  body: (srv: RealServer, pages: Pages) => Promise<void>,
): Promise<void> {
  const srv = await startVolstream(volstreamBinary(), repo, {});
  try {
    const own = new Pages(browser, srv.url);
    await body(srv, own);
    expect(own.take()).toEqual([]);
  } finally {
    await srv.close();
    rmSync(repo, { recursive: true, force: true });
  }
}

/** Opens `query`, waits until it is exact at level 0 and LOSSLESS; the page and its viewport PNG. */
async function openLossless(own: Pages, query: string): Promise<{ page: Page; png: Buffer }> {
  const page = await own.open(query);
  await settle(page);
  expect(await page.getAttribute('#status', 'data-level')).toBe('0');
  await expect.poll(() => page.textContent('#fidelity'), { timeout: 20_000 }).toBe('LOSSLESS');
  return { page, png: await shotViewport(page) };
}

async function voxelOf(srv: RealServer, id: string): Promise<string> {
  return ((await (await fetch(`${srv.url}/api/datasets/${id}`)).json()) as { voxel: string }).voxel;
}

describe('a colour (rgba8) volume', () => {
  it('renders in colour in slices, raycast and MPR, refining to exact', async (ctx) => {
    if (externalUrl) ctx.skip();
    await withRepoServer(writeColourRepo(), async (srv, own) => {
      expect(srv.datasets).toHaveLength(1);
      const id = srv.datasets[0]!;
      expect(await voxelOf(srv, id)).toBe('rgba8');
      for (const mode of ['mode=slices&transparency=scalar&opacity=0.4', 'mode=raycast', 'mode=mpr']) {
        const { page, png } = await openLossless(own, `dataset=${id}&${mode}&${SEED}&quality=0.5`);
        const name = mode.split('&')[0]!.replace('mode=', '');
        writeFileSync(join(shots, `colour-${name}.png`), png);
        const c = colourfulness(decode(png).data);
        expect(c.fraction, `${name}: too few coloured pixels`).toBeGreaterThan(0.01);
        expect(c.red, `${name}: no red`).toBeGreaterThan(0.001);
        expect(c.green, `${name}: no green`).toBeGreaterThan(0.001);
        expect(c.blue, `${name}: no blue`).toBeGreaterThan(0.001);
        await page.close();
      }
    });
  });
});

describe('i8, u32 and i32 volumes', () => {
  it('reach exact and show the ball in MIP', async (ctx) => {
    if (externalUrl) ctx.skip();
    const { dir, types } = writeScalarTypesRepo();
    await withRepoServer(dir, async (srv, own) => {
      expect(srv.datasets).toHaveLength(types.length);
      for (const id of srv.datasets) {
        const voxel = await voxelOf(srv, id);
        expect(id).toContain(voxel);
        const { page, png } = await openLossless(own, `dataset=${id}&mode=mip&${SEED}&quality=0.5`);
        writeFileSync(join(shots, `types-${voxel}.png`), png);
        const b = brightness(decode(png).data);
        expect(b.bright, `${voxel}: the ball's centre is not bright`).toBeGreaterThan(0.002);
        expect(b.dark, `${voxel}: the background is not dark`).toBeGreaterThan(0.2);
        await page.close();
      }
    });
  });
});

describe('viewer against volstream serve', () => {
  it('shows a first image, then refines to exact and lossless', async () => {
    const t0 = Date.now();
    const page = await pages.open(`dataset=${chest}&mode=slices&${CAMERA}&${LIMITS}`);
    await page.waitForFunction(
      () => document.querySelector('#status')?.getAttribute('data-state') !== 'loading',
      null,
      { timeout: 60_000 },
    );
    const first = Date.now() - t0;
    await waitState(page, 'exact');
    const exact = Date.now() - t0;
    expect(await page.getAttribute('#status', 'data-level')).toBe('0');
    const bytes = Number(await page.getAttribute('#status', 'data-bytes'));
    expect(bytes).toBeGreaterThan(0);
    await expect.poll(() => page.textContent('#fidelity'), { timeout: 20_000 }).toBe('LOSSLESS');
    expect(await page.locator('#dataset-list button').count()).toBeGreaterThan(0);
    // Codec-2 packets decode in decode workers beside the worker, one per other core.
    const cores = await page.evaluate(() => navigator.hardwareConcurrency);
    const workers = Number(await page.getAttribute('#status', 'data-decode-workers'));
    expect(workers).toBe(Math.min(7, Math.max(0, cores - 1)));
    if (workers > 0) {
      expect(Number(await page.getAttribute('#status', 'data-decoded-by-workers'))).toBeGreaterThan(0);
    }
    writeFileSync(
      join(OUT, 'timings.json'),
      JSON.stringify(
        { dataset: chest, firstImageMs: first, exactMs: exact, bytes, decodeWorkers: workers },
        null,
        2,
      ),
    );
    await page.close();
    expect(pages.take()).toEqual([]);
  });

  it('shows the server preview before the first 3-D frame, then fades it out over that frame', async () => {
    // Runs in the page before its scripts: every data-preview value of
    // #status with its time, and how the preview sits when first shown.
    const log = (): void => {
      const w = window as unknown as {
        __preview: Array<[string, number]>;
        __previewBox: { pointerEvents: string; height: number; canvasHeight: number } | null;
      };
      w.__preview = [];
      w.__previewBox = null;
      const look = (): void => {
        const v = document.getElementById('status')?.dataset['preview'];
        if (!v || w.__preview[w.__preview.length - 1]?.[0] === v) return;
        w.__preview.push([v, performance.now()]);
        const img = document.getElementById('preview');
        const gl = document.getElementById('gl');
        if (v === 'shown' && img && gl)
          w.__previewBox = {
            pointerEvents: getComputedStyle(img).pointerEvents,
            height: img.getBoundingClientRect().height,
            canvasHeight: gl.getBoundingClientRect().height,
          };
      };
      document.addEventListener('DOMContentLoaded', () => {
        new MutationObserver(look).observe(document.getElementById('status')!, { attributes: true });
        look();
      });
    };
    // The default view (no camera=): MIP, whose final image the preview should resemble.
    const page = await pages.open(`dataset=${chest}&mode=mip&${SEED}&${LIMITS}`, log);
    await settle(page);
    const marks = await page.evaluate(() =>
      Object.fromEntries(
        performance
          .getEntriesByType('mark')
          .filter((m) => m.name.startsWith('volstream:'))
          .map((m) => [m.name.slice(10), m.startTime]),
      ),
    );
    const seen = await page.evaluate(
      () => (window as unknown as { __preview: Array<[string, number]> }).__preview,
    );
    const box = await page.evaluate(
      () =>
        (
          window as unknown as {
            __previewBox: { pointerEvents: string; height: number; canvasHeight: number } | null;
          }
        ).__previewBox,
    );
    writeFileSync(join(OUT, 'preview.json'), JSON.stringify({ marks, seen, box }, null, 2));
    const states = seen.map(([v]) => v);
    const at = (v: string): number => seen.find(([s]) => s === v)?.[1] ?? NaN;
    // Shown, before the first 3-D frame was drawn ...
    expect(states, JSON.stringify(seen)).toContain('shown');
    expect(marks['preview-shown']).toBeLessThan(marks['first-frame-done']!);
    expect(at('shown')).toBeLessThan(marks['first-frame-done']!);
    // ... over the canvas, at its height, letting the pointer through ...
    expect(box?.pointerEvents).toBe('none');
    expect(Math.abs(box!.height - box!.canvasHeight)).toBeLessThan(1);
    // ... faded out once that frame was drawn, and gone.
    expect(states.slice(states.indexOf('shown'))).toEqual(['shown', 'fading', 'hidden']);
    expect(at('fading')).toBeGreaterThanOrEqual(marks['first-frame-done']!);
    expect(await page.locator('#preview').count()).toBe(0);
    expect(await page.getAttribute('#status', 'data-preview')).toBe('hidden');
    // It pictured the view the page then drew: the same place and way up.
    const shot = decode(await shotViewport(page));
    const preview = decode(
      Buffer.from(await (await fetch(`${base}/api/datasets/${chest}/preview.png`)).arrayBuffer()),
    );
    const r = previewCorrelation(preview, shot);
    const upsideDown = previewCorrelation(preview, shot, 'y');
    const mirrored = previewCorrelation(preview, shot, 'x');
    writeFileSync(join(OUT, 'preview-match.json'), JSON.stringify({ r, upsideDown, mirrored }, null, 2));
    expect(r, `upside down ${upsideDown}, mirrored ${mirrored}`).toBeGreaterThan(0.85);
    expect(r - upsideDown).toBeGreaterThan(0.1);
    expect(r - mirrored).toBeGreaterThan(0.1);
    await page.close();
    // MPR: no preview at all.
    const mpr = await pages.open(`dataset=${chest}&mode=mpr&${LIMITS}`);
    await waitState(mpr, 'exact');
    expect(await mpr.getAttribute('#status', 'data-preview')).toBe('off');
    await mpr.close();
    expect(pages.take()).toEqual([]);
  });

  it('renders every mode of the chest CT, matching the baselines', async () => {
    await everyMode('chest', chest);
  });

  it('renders every mode of the head CT, matching the baselines', async (ctx) => {
    if (!head) ctx.skip();
    await everyMode('head', head!);
  });

  it('reads bad URL values as defaults with a notice, and answers keys and ROI drawing', async () => {
    const ds = head ?? chest;
    const page = await pages.open(`dataset=${ds}&mode=hologram&opacity=7&foo=bar&${LIMITS}&quality=0.3`);
    await expect.poll(() => page.locator('.notice').count(), { timeout: 20_000 }).toBe(2);
    expect(await page.textContent('#notices')).toContain('mode=hologram');
    await waitState(page, 'exact');
    // The URL is rewritten 200 ms after the defaults are chosen, not at `exact`.
    await expect.poll(() => new URL(page.url()).searchParams.get('mode'), { timeout: 5_000 }).toBe('raycast');
    const roi0 = new URL(page.url()).searchParams.get('roi')!.split(',').map(Number);
    // 6 switches to MPR from the keyboard.
    await page.locator('#gl').focus();
    await page.keyboard.press('6');
    await expect.poll(() => page.textContent('#mode-label'), { timeout: 20_000 }).toBe('MPR');
    await expect.poll(() => new URL(page.url()).searchParams.get('mode'), { timeout: 20_000 }).toBe('mpr');
    // Shift-drag on the axial view draws the ROI's x and y range; z stays.
    const box = (await page.locator('#gl').boundingBox())!;
    await page.waitForTimeout(300);
    await page.keyboard.down('Shift');
    await page.mouse.move(box.x + box.width * 0.12, box.y + box.height * 0.12);
    await page.mouse.down();
    await page.mouse.move(box.x + box.width * 0.22, box.y + box.height * 0.22, { steps: 4 });
    await page.mouse.up();
    await page.keyboard.up('Shift');
    await expect
      .poll(() => new URL(page.url()).searchParams.get('roi'), { timeout: 20_000 })
      .not.toBe(roi0.join(','));
    const roi = new URL(page.url()).searchParams.get('roi')!.split(',').map(Number);
    expect(roi[2]).toBe(roi0[2]);
    expect(roi[5]).toBe(roi0[5]);
    expect(roi[3]! - roi[0]!).toBeLessThan(roi0[3]! - roi0[0]!);
    await waitState(page, 'exact', 90_000);
    await page.close();
    expect(pages.take()).toEqual([]);
  });

  it('a small ROI move fetches only the packets it lacks (/packets/{n}), no second stream', async () => {
    const page = await pages.open(`dataset=${chest}&mode=mpr&${CAMERA}&${LIMITS}`);
    const streams: string[] = [];
    const packets: string[] = [];
    page.on('request', (r) => {
      if (r.url().includes('/stream?')) streams.push(r.url());
      if (/\/packets\/\d+$/.test(r.url())) packets.push(r.url());
    });
    await waitState(page, 'exact');
    streams.length = 0; // the first request's
    packets.length = 0;
    const before = Number(await page.getAttribute('#status', 'data-bytes'));
    const x0 = Number(await page.inputValue('#roi-x0'));
    const x1 = Number(await page.inputValue('#roi-x1'));
    // One brick (32 voxels) to the right: the context and most ROI bricks are held.
    await page.fill('#roi-x0', String(x0 + 32));
    await page.fill('#roi-x1', String(x1 + 32));
    await page.locator('#roi-x1').dispatchEvent('change');
    await page.locator('#roi-x0').dispatchEvent('change');
    await expect
      .poll(() => new URL(page.url()).searchParams.get('roi')?.split(',')[0], { timeout: 20_000 })
      .toBe(String(x0 + 32));
    await expect.poll(() => packets.length, { timeout: 20_000 }).toBeGreaterThan(0);
    await waitState(page, 'exact', 60_000);
    await expect.poll(() => page.textContent('#fidelity'), { timeout: 20_000 }).toBe('LOSSLESS');
    const after = Number(await page.getAttribute('#status', 'data-bytes'));
    expect(streams, 'the ROI move opened a stream').toHaveLength(0);
    // Only the new bricks came: far less than the first request's bytes.
    expect(after - before).toBeGreaterThan(0);
    expect(after - before).toBeLessThan(before / 2);
    writeFileSync(
      join(OUT, 'roi-move.json'),
      JSON.stringify({ firstBytes: before, moveBytes: after - before, packets: packets.length }, null, 2),
    );
    await page.close();
    expect(pages.take()).toEqual([]);
  });

  it('an ROI change aborts the old stream mid-way, and the server frees its one stream slot', async (ctx) => {
    if (!slow || !slowPages) ctx.skip();
    const srv = slow!;
    const sp = slowPages!;
    sp.allow(/status of 503/); // the new request may come before the server noticed the close
    const stoppedBefore = count(srv.log(), /client went away; stream stopped/);
    const page = await sp.open(`dataset=${chest}&mode=mpr&${LIMITS}`);
    const streams = watchStreams(page);
    const t0 = Date.now();
    // Mid-stream: some packet bytes in, the state still refining.
    await page.waitForFunction(
      () => {
        const el = document.querySelector<HTMLElement>('#status');
        return el?.dataset['state'] === 'refining' && Number(el.dataset['bytes']) > 100_000;
      },
      null,
      { timeout: 30_000 },
    );
    // Move the ROI through the panel as a user would.
    await page.fill('#roi-x0', '100');
    await page.fill('#roi-x1', '160');
    await page.locator('#roi-x1').dispatchEvent('change');
    await page.locator('#roi-x0').dispatchEvent('change');
    const tChange = Date.now() - t0;
    // Page side: the worker aborted request 1's fetch while it was streaming.
    await expect.poll(() => page.getAttribute('#status', 'data-aborted'), { timeout: 10_000 }).toBe('1');
    const last = (await page.getAttribute('#status', 'data-last-aborted')) ?? '';
    const m = /^1:streaming:(\d+)\/(\d+):signal$/.exec(last);
    expect(m, `data-last-aborted=${last}`).not.toBeNull();
    const [received, total] = [Number(m![1]), Number(m![2])];
    expect(received).toBeGreaterThan(0);
    expect(received).toBeLessThan(total);
    await waitState(page, 'exact', 60_000);
    const tExact = Date.now() - t0;
    expect(new URL(page.url()).searchParams.get('roi')?.split(',')[0]).toBe('100');
    await expect.poll(() => page.textContent('#fidelity'), { timeout: 20_000 }).toBe('LOSSLESS');
    // Server side: the old stream's worker stopped because its client went
    // away (the debug log line of crates/server/src/api.rs) ...
    await expect
      .poll(() => count(srv.log(), /client went away; stream stopped/) - stoppedBefore, { timeout: 10_000 })
      .toBeGreaterThanOrEqual(1);
    // ... and with --max-streams 1 the new ROI's stream was answered, which
    // needs the one slot, before the old stream could have ended by itself.
    const oldEnd = (total / RATE) * 1000;
    const log = JSON.stringify(streams.map(({ url, status, failure }) => ({ url, status, failure })));
    const ok = streams.filter((s) => s.status === 200);
    expect(ok.length, log).toBeGreaterThanOrEqual(2);
    const [oldStream, newStream] = [ok[0]!, ok[ok.length - 1]!];
    expect(newStream.url).toContain('roi=100');
    const slotFreedAfter = newStream.answeredAt! - oldStream.at;
    expect(slotFreedAfter, `the old stream alone needed ${Math.round(oldEnd)} ms; ${log}`).toBeLessThan(
      oldEnd,
    );
    // The slot is free again: another stream is answered, not refused with 503.
    const r = await fetch(`${srv.url}/api/datasets/${chest}/stream?roi=0,0,0,8,8,8&level=1&context=2`);
    expect(r.status).toBe(200);
    await r.body?.cancel();
    writeFileSync(
      join(OUT, 'cancel.json'),
      JSON.stringify(
        {
          rate: RATE,
          changedAtMs: tChange,
          exactAtMs: tExact,
          oldReceived: received,
          oldTotal: total,
          oldAloneMs: Math.round(oldEnd),
          newStreamAnsweredAfterMs: slotFreedAfter,
          streams: streams.map(({ url, status, failure, at, answeredAt }) => ({
            url,
            status,
            failure,
            atMs: at - t0,
            answeredAtMs: answeredAt === null ? null : answeredAt - t0,
          })),
          retries: await page.getAttribute('#status', 'data-retries'),
          status: await status(page),
        },
        null,
        2,
      ),
    );
    await page.close();
    expect(sp.take()).toEqual([]);
  });

  it('waits out a 503 (too many streams) with Retry-After, showing it, then streams', async (ctx) => {
    if (!slow || !slowPages) ctx.skip();
    const srv = slow!;
    const sp = slowPages!;
    sp.allow(/status of 503/);
    const ds = head ?? chest;
    // Hold the server's only stream slot from here (once the last test's
    // stream has let go of it: the server notices a close at its next piece).
    const hold = new AbortController();
    let held: Response | null = null;
    for (let i = 0; i < 50 && !held; i++) {
      const r = await fetch(`${srv.url}/api/datasets/${chest}/stream?roi=0,0,0,256,256,133&level=0`, {
        signal: hold.signal,
      });
      if (r.status === 200) held = r;
      else {
        expect(r.status).toBe(503);
        expect(r.headers.get('retry-after')).toMatch(/^\d+$/);
        await r.body?.cancel();
        await new Promise((res) => setTimeout(res, 100));
      }
    }
    expect(held, 'the stream slot never came free').not.toBeNull();
    const reader = held!.body!.getReader();
    await reader.read();
    const page = await sp.open(`dataset=${ds}&mode=mip&${CAMERA}&${LIMITS}`);
    await page.waitForSelector('#status[data-waiting="stream 503"]', { timeout: 20_000, state: 'attached' });
    await expect
      .poll(() => page.textContent('#progress .text'), { timeout: 5_000 })
      .toMatch(/Server busy \(503: too many concurrent streams.*retrying in \d+ s/);
    // Still waiting after a retry or two.
    await page.waitForTimeout(2_500);
    expect(await page.getAttribute('#status', 'data-state')).toBe('loading');
    expect(Number(await page.getAttribute('#status', 'data-retries'))).toBeGreaterThanOrEqual(2);
    writeFileSync(join(shots, 'waiting-503.png'), await page.locator('#viewport').screenshot());
    hold.abort();
    await reader.cancel().catch(() => undefined);
    await waitState(page, 'exact', 60_000);
    expect(await page.getAttribute('#status', 'data-waiting')).toBe('');
    await page.close();
    expect(sp.take()).toEqual([]);
  });
});

describe('access tokens (serve --tokens)', () => {
  it('opens a dataset that needs a token only with the page URL’s token, preview included', async (ctx) => {
    if (externalUrl || !head || cache === null) return ctx.skip();
    const token = 'e2e-token-0123456789abcdef';
    const tokens = join(tmpdir(), `volstream-e2e-tokens-${process.pid}`);
    writeFileSync(tokens, `${token} ct_head*\n- ct_chest*\n`);
    // The same cache: the stores are there, nothing is encoded again.
    const srv = await startVolstream(volstreamBinary(), SAMPLES, {
      cache,
      extra: ['--tokens', tokens],
    });
    try {
      const own = new Pages(browser, srv.url);
      // Without the token the dataset is unknown: the page says so, in no list.
      own.allow(/404/);
      const denied = await own.open(`dataset=${head}&mode=mip&${SEED}&quality=0.5`);
      await waitState(denied, 'error');
      expect(await denied.textContent('#notices')).toMatch(/404.*no dataset/);
      expect(await denied.locator('#dataset-list button').count()).toBe(1);
      await denied.close();
      // With it, the page streams to lossless, its list shows both, and the
      // preview (an <img>, which cannot send a header) carried it too.
      const previews: number[] = [];
      const page = await browser.context.newPage();
      page.on('response', (r) => {
        if (r.url().includes('/preview.png')) previews.push(r.status());
      });
      await page.goto(`${srv.url}/?dataset=${head}&mode=mip&token=${token}&${SEED}&quality=0.5`);
      await settle(page);
      await expect.poll(() => page.textContent('#fidelity'), { timeout: 20_000 }).toBe('LOSSLESS');
      expect(await page.locator('#dataset-list button').count()).toBe(2);
      expect(previews).toEqual([200]);
      await page.close();
    } finally {
      await srv.close();
      rmSync(tokens, { force: true });
    }
  });
});
