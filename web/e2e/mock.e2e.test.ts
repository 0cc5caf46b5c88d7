/**
 * The MOCK suite (`npm run e2e:mock`): the built page against a node mock
 * of the API (e2e/harness.ts) with a JS mock decoder, no Rust build needed.
 * It covers what the bundled samples do not (an i16 CT in Hounsfield units,
 * HU presets, R16F textures), and it sees the server side of cancellation
 * directly: the mock records that the first stream's connection closed
 * before its last packet. Baselines: e2e/baselines/mock/<mode>.png.
 */
import { mkdirSync, writeFileSync } from 'node:fs';
import { join } from 'node:path';
import { afterAll, beforeAll, describe, expect, it } from 'vitest';
import { CAMERA_Z_UP, LIMITS, Pages, SEED, requireDist, settle, shotViewport, waitState } from './common';
import {
  BASELINES,
  OUT,
  buildMockDecoder,
  launchChromium,
  startMockServer,
  type LaunchedBrowser,
  type MockServer,
} from './harness';
import { compareBaseline, decode, foregroundDiff, stats } from './images';

const DATASET = 'head';
const CAMERA = `${CAMERA_Z_UP}&${SEED}`;
const shots = join(OUT, 'shots', 'mock');
const baselines = join(BASELINES, 'mock');

let server: MockServer;
let browser: LaunchedBrowser;
let pages: Pages;

beforeAll(async () => {
  requireDist();
  mkdirSync(shots, { recursive: true });
  mkdirSync(baselines, { recursive: true });
  const decoder = await buildMockDecoder();
  server = await startMockServer(decoder);
  browser = await launchChromium();
  pages = new Pages(browser, server.url);
  // The mock answers preview.png with 404 (see harness.ts).
  pages.allow(/Failed to load resource: the server responded with a status of 404.* @ .*\/preview\.png/);
});

afterAll(async () => {
  await browser?.close();
  await server?.close();
});

describe('viewer against the mock API', () => {
  it('shows a first image, then refines to exact', async () => {
    const t0 = Date.now();
    const page = await pages.open(`dataset=${DATASET}&mode=slices&${CAMERA}&${LIMITS}`);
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
    writeFileSync(
      join(OUT, 'timings-mock.json'),
      JSON.stringify({ firstImageMs: first, exactMs: exact, bytes }, null, 2),
    );
    await page.close();
    expect(pages.take()).toEqual([]);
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
    for (const [name, q] of MODES) {
      const page = await pages.open(`dataset=${DATASET}&${q}&${CAMERA}&${LIMITS}`);
      await settle(page);
      const png = await shotViewport(page);
      images.set(name, png);
      writeFileSync(join(shots, `${name}.png`), png);
      await page.close();
    }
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
    for (const [name, png] of images) {
      const r = compareBaseline(join(baselines, `${name}.png`), png);
      expect(r.fraction, `${name} differs from e2e/baselines/mock/${name}.png`).toBeLessThan(0.02);
    }
    expect(pages.take()).toEqual([]);
  });

  it('reads bad URL values as defaults with a notice, and answers keys and ROI drawing', async () => {
    // The 8-bit dataset (an R8 texture).
    const page = await pages.open(`dataset=head-u8&mode=hologram&opacity=7&foo=bar&${LIMITS}&quality=0.3`);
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
    expect(pages.take()).toEqual([]);
  });

  it('an ROI change cancels the old stream (its connection closes) and refines the new ROI', async () => {
    server.rate = 400 * 1024; // slow enough to change the ROI mid-stream
    const before = server.streams.length;
    const page = await pages.open(`dataset=${DATASET}&mode=mpr&${LIMITS}`);
    await waitState(page, 'refining');
    // Move the ROI through the panel as a user would.
    await page.fill('#roi-x0', '100');
    await page.fill('#roi-x1', '160');
    await page.locator('#roi-x1').dispatchEvent('change');
    await page.locator('#roi-x0').dispatchEvent('change');
    await expect.poll(() => server.streams.length - before, { timeout: 20_000 }).toBeGreaterThanOrEqual(2);
    server.rate = 0;
    await expect
      .poll(() => new URL(page.url()).searchParams.get('roi')?.split(',')[0], { timeout: 20_000 })
      .toBe('100');
    await waitState(page, 'exact', 90_000);
    const mine = server.streams.slice(before);
    expect(mine.length).toBeGreaterThanOrEqual(2);
    expect(mine[0]!.aborted, 'the first stream was not cancelled').toBe(true);
    expect(mine[0]!.sent).toBeLessThan(mine[0]!.packets);
    const last = mine[mine.length - 1]!;
    expect(last.finished).toBe(true);
    expect(last.query).toContain('roi=100');
    expect(Number(await page.getAttribute('#status', 'data-aborted'))).toBeGreaterThanOrEqual(1);
    await expect.poll(() => page.textContent('#fidelity'), { timeout: 20_000 }).toBe('LOSSLESS');
    await page.close();
    expect(pages.take()).toEqual([]);
  });
});
