/**
 * End-to-end in real headless Chromium (WebGL2 through SwiftShader): first
 * render, refinement to `exact`, every mode against a committed baseline,
 * and an ROI change that cancels the old stream.
 */
import { mkdirSync, writeFileSync } from 'node:fs';
import { join } from 'node:path';
import type { Page } from 'playwright-core';
import { afterAll, beforeAll, describe, expect, it } from 'vitest';
import {
  BASELINES,
  OUT,
  WEB_ROOT,
  buildMockDecoder,
  launchChromium,
  startMockServer,
  startVolstream,
  type LaunchedBrowser,
  type MockServer,
  type RealServer,
} from './harness';
import { compareBaseline, decode, foregroundDiff, stats } from './images';

/**
 * Where the page comes from: VOLSTREAM_E2E_URL (a running server),
 * VOLSTREAM_BIN (this harness starts `volstream serve` on the samples), or
 * by default the built page with the mock API.
 */
const externalUrl = process.env['VOLSTREAM_E2E_URL'] ?? null;
const volstreamBin = process.env['VOLSTREAM_BIN'] ?? null;
const external = externalUrl !== null || volstreamBin !== null;
let DATASET = process.env['VOLSTREAM_E2E_DATASET'] ?? 'head';
let real: RealServer | null = null;
/** Fixed camera and jitter seed so images are reproducible. */
const CAMERA = 'camera=0.545,-0.14,-0.2057,0.8007,2.8,0,0,0&seed=1';
/** A tight texture budget makes the page use context + ROI textures (the multi-resolution path). */
const LIMITS = 'budget=2&quality=0.5';

let server: MockServer | null = null;
let browser: LaunchedBrowser;
let base: string;
const errors: string[] = [];
const shots = join(OUT, 'shots');

async function openPage(query: string): Promise<Page> {
  const page = await browser.context.newPage();
  page.on('pageerror', (e) => errors.push(`pageerror: ${e.message}`));
  page.on('console', (m) => {
    if (m.type() === 'error') errors.push(`console: ${m.text()}`);
  });
  await page.goto(`${base}/?${query}`);
  return page;
}

async function waitState(page: Page, state: string, timeout = 60_000): Promise<void> {
  await page.waitForSelector(`#status[data-state="${state}"]`, { timeout, state: 'attached' });
}

/** Waits for `exact`, the end of fades and a quiet render loop. */
async function settle(page: Page): Promise<void> {
  await waitState(page, 'exact');
  await page.waitForSelector('#status[data-fading="0"]', { timeout: 20_000, state: 'attached' });
  let last = '';
  for (let i = 0; i < 40; i++) {
    await page.waitForTimeout(250);
    const f = (await page.getAttribute('#status', 'data-frames')) ?? '';
    if (f === last) return;
    last = f;
  }
}

async function shotViewport(page: Page): Promise<Buffer> {
  return page.locator('#viewport').screenshot({ animations: 'disabled' });
}

beforeAll(async () => {
  mkdirSync(shots, { recursive: true });
  mkdirSync(BASELINES, { recursive: true });
  if (externalUrl) {
    base = externalUrl.replace(/\/+$/, '');
  } else if (volstreamBin) {
    real = await startVolstream(
      volstreamBin,
      process.env['VOLSTREAM_REPO'] ?? join(WEB_ROOT, '../data/samples'),
    );
    base = real.url;
    if (!process.env['VOLSTREAM_E2E_DATASET']) DATASET = real.datasets[0]!;
  } else {
    const decoder = await buildMockDecoder();
    server = await startMockServer(decoder);
    base = server.url;
  }
  browser = await launchChromium();
});

afterAll(async () => {
  await browser?.close();
  await server?.close();
  await real?.close();
});

describe('viewer in headless Chromium', () => {
  it('shows a first image, then refines to exact', async () => {
    const t0 = Date.now();
    const page = await openPage(`dataset=${DATASET}&mode=slices&${CAMERA}&${LIMITS}`);
    await page.waitForFunction(
      () => document.querySelector('#status')?.getAttribute('data-state') !== 'loading',
      null,
      {
        timeout: 60_000,
      },
    );
    const first = Date.now() - t0;
    await waitState(page, 'exact');
    const exact = Date.now() - t0;
    const level = await page.getAttribute('#status', 'data-level');
    const bytes = Number(await page.getAttribute('#status', 'data-bytes'));
    expect(level).toBe('0');
    expect(bytes).toBeGreaterThan(0);
    await expect.poll(() => page.textContent('#fidelity'), { timeout: 20_000 }).toBe('LOSSLESS');
    const list = await page.locator('#dataset-list button').count();
    expect(list).toBeGreaterThan(0);
    writeFileSync(
      join(OUT, 'timings.json'),
      JSON.stringify({ firstImageMs: first, exactMs: exact, bytes }, null, 2),
    );
    await settle(page);
    writeFileSync(join(shots, 'first.png'), await page.screenshot());
    await page.close();
    expect(errors.splice(0)).toEqual([]);
  });

  const MODES: Array<[string, string]> = [
    ['slices-scalar', 'mode=slices&transparency=scalar'],
    ['slices-binary', 'mode=slices&transparency=binary&threshold=300'],
    ['raycast', 'mode=raycast&tf=ct-bone'],
    ['mip', 'mode=mip'],
    ['xray', 'mode=xray'],
    ['iso', 'mode=iso&threshold=-400'],
    ['mpr', 'mode=mpr'],
  ];

  it('renders every mode, non-blank, different from the others, matching the baselines', async () => {
    const images = new Map<string, Buffer>();
    const frameMs: Record<string, string | null> = {};
    for (const [name, q] of MODES) {
      // Thresholds are in the mock's HU; real data gets its own defaults.
      const query = external ? q.replace(/&threshold=[^&]*/, '') : q;
      const page = await openPage(`dataset=${DATASET}&${query}&${CAMERA}&${LIMITS}`);
      await settle(page);
      const png = await shotViewport(page);
      frameMs[name] = await page.getAttribute('#status', 'data-fps');
      images.set(name, png);
      writeFileSync(join(shots, `${name}.png`), png);
      await page.close();
    }
    writeFileSync(join(OUT, 'modes.json'), JSON.stringify(frameMs, null, 2));
    const decoded = new Map([...images].map(([k, v]) => [k, decode(v)]));
    for (const [name, img] of decoded) {
      const s = stats(img);
      expect(s.std, `${name} is blank`).toBeGreaterThan(8);
      expect(s.coverage, `${name} covers too little`).toBeGreaterThan(0.03);
    }
    const names = [...decoded.keys()];
    for (let i = 0; i < names.length; i++) {
      for (let j = i + 1; j < names.length; j++) {
        const d = foregroundDiff(decoded.get(names[i]!)!, decoded.get(names[j]!)!);
        expect(d, `${names[i]} and ${names[j]} look the same`).toBeGreaterThan(8);
      }
    }
    if (!external) {
      for (const [name, png] of images) {
        const r = compareBaseline(join(BASELINES, `${name}.png`), png);
        expect(r.fraction, `${name} differs from its baseline`).toBeLessThan(0.02);
      }
    }
    expect(errors.splice(0)).toEqual([]);
  });

  it('reads bad URL values as defaults with a notice, and answers keys and ROI drawing', async () => {
    // The 8-bit dataset (an R8 texture) unless running against a real server.
    const ds = external ? DATASET : 'head-u8';
    const page = await openPage(`dataset=${ds}&mode=hologram&opacity=7&foo=bar&${LIMITS}&quality=0.3`);
    await expect.poll(() => page.locator('.notice').count(), { timeout: 20_000 }).toBe(2);
    expect(await page.textContent('#notices')).toContain('mode=hologram');
    await waitState(page, 'exact');
    expect(new URL(page.url()).searchParams.get('mode')).toBe('raycast');
    const roiStart = new URL(page.url()).searchParams.get('roi')!;
    // With "Edit ROI" on, dragging the ROI box in 3-D moves the face under the pointer.
    await page.click('#roi-edit');
    const gl = (await page.locator('#gl').boundingBox())!;
    await page.mouse.move(gl.x + gl.width / 2, gl.y + gl.height / 2);
    await page.mouse.down();
    await page.mouse.move(gl.x + gl.width / 2 + 60, gl.y + gl.height / 2 + 30, { steps: 5 });
    await page.mouse.up();
    await page.click('#roi-edit');
    await expect
      .poll(() => new URL(page.url()).searchParams.get('roi'), { timeout: 20_000 })
      .not.toBe(roiStart);
    await waitState(page, 'exact');
    const roi0 = new URL(page.url()).searchParams.get('roi')!.split(',').map(Number);
    // 6 switches to MPR from the keyboard.
    await page.locator('#gl').focus();
    await page.keyboard.press('6');
    await expect.poll(() => page.textContent('#mode-label'), { timeout: 20_000 }).toBe('MPR');
    await expect.poll(() => new URL(page.url()).searchParams.get('mode'), { timeout: 20_000 }).toBe('mpr');
    // Shift-drag on the axial view draws the ROI's x and y range; z stays.
    const box = (await page.locator('#gl').boundingBox())!;
    await page.waitForTimeout(500);
    await page.keyboard.down('Shift');
    await page.mouse.move(box.x + box.width * 0.12, box.y + box.height * 0.12);
    await page.mouse.down();
    await page.mouse.move(box.x + box.width * 0.2, box.y + box.height * 0.2, { steps: 4 });
    await page.mouse.up();
    await page.keyboard.up('Shift');
    await expect
      .poll(() => new URL(page.url()).searchParams.get('roi'), { timeout: 20_000 })
      .not.toBe(roi0.join(','));
    const roi = new URL(page.url()).searchParams.get('roi')!.split(',').map(Number);
    expect(roi[2]).toBe(roi0[2]);
    expect(roi[5]).toBe(roi0[5]);
    expect(roi[3]! - roi[0]!).toBeLessThan(roi0[3]! - roi0[0]!);
    writeFileSync(join(shots, 'mpr-u8-roi.png'), await shotViewport(page));
    await waitState(page, 'exact', 90_000);
    await page.close();
    expect(errors.splice(0)).toEqual([]);
  });

  it('an ROI change cancels the old stream and refines the new ROI', async () => {
    if (server) server.rate = 400 * 1024; // slow enough to change the ROI mid-stream
    const before = server?.streams.length ?? 0;
    const page = await openPage(`dataset=${DATASET}&mode=mpr&${LIMITS}`);
    // The mock is paced so the change lands mid-stream; a real server may be done first.
    await waitState(page, external ? 'exact' : 'refining');
    // Move the ROI through the panel as a user would.
    await page.fill('#roi-x0', '100');
    await page.fill('#roi-x1', '160');
    await page.locator('#roi-x1').dispatchEvent('change');
    await page.locator('#roi-x0').dispatchEvent('change');
    if (server) {
      const s = server;
      await expect.poll(() => s.streams.length - before, { timeout: 20_000 }).toBeGreaterThanOrEqual(2);
      s.rate = 0;
    }
    await expect
      .poll(() => new URL(page.url()).searchParams.get('roi')?.split(',')[0], { timeout: 20_000 })
      .toBe('100');
    await page.waitForTimeout(400); // past the ROI debounce: the new request is out
    await waitState(page, 'exact', 90_000);
    if (server) {
      const mine = server.streams.slice(before);
      expect(mine.length).toBeGreaterThanOrEqual(2);
      expect(mine[0]!.aborted, 'the first stream was not cancelled').toBe(true);
      expect(mine[0]!.sent).toBeLessThan(mine[0]!.packets);
      const last = mine[mine.length - 1]!;
      expect(last.finished).toBe(true);
      expect(last.query).toContain('roi=100');
    }
    await expect.poll(() => page.textContent('#fidelity'), { timeout: 20_000 }).toBe('LOSSLESS');
    await page.close();
    expect(errors.splice(0)).toEqual([]);
  });
});
