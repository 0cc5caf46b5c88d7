/**
 * Page helpers shared by the e2e suites (real server and mock): open a page
 * and collect its errors, wait for #status states, let the render settle,
 * take the viewport screenshot the baselines are made of.
 */
import { existsSync } from 'node:fs';
import type { Page } from 'playwright-core';
import type { LaunchedBrowser } from './harness';
import { DIST } from './harness';

/** Jitter seed so ray-cast images are reproducible. */
export const SEED = 'seed=1';
/**
 * The default three-quarter view (+z up), for data whose voxel axes are LPS
 * or RAS as their headers say (the mock phantom).
 */
export const CAMERA_Z_UP = 'camera=0.545,-0.14,-0.2057,0.8007,2.8,0,0,0';
/**
 * An anterior three-quarter view in the patient (RAS) world of an oriented
 * volume: from the front, the patient's right and above, superior up.
 */
export const CAMERA_ANTERIOR = 'camera=0.14,0.545,0.8007,0.2057,2.8,0,0,0';
/**
 * The bundled samples (vtk.js LIDC2 chest and headsq) have headers that say
 * how they are stored (LAI: data/samples/ATTRIBUTION.md), so the default
 * anterior view shows them upright, face forward, MPR with correct markers.
 */
export const CAMERA_SAMPLES = CAMERA_ANTERIOR;
/** A tight texture budget makes the page use context + ROI textures (the multi-resolution path). */
export const LIMITS = 'budget=2&quality=0.5';

export function requireDist(): void {
  if (!existsSync(`${DIST}/index.html`)) throw new Error(`${DIST} is missing: run npm run build first`);
}

export class Pages {
  readonly errors: string[] = [];
  constructor(
    private readonly browser: LaunchedBrowser,
    readonly base: string,
  ) {}

  /** Opens `/?query`; `init` runs in the page before its own scripts. */
  async open(query: string, init?: () => void): Promise<Page> {
    const page = await this.browser.context.newPage();
    if (init) await page.addInitScript(init);
    page.on('pageerror', (e) => this.errors.push(`pageerror: ${e.message}`));
    page.on('console', (m) => {
      // A failed resource names its URL only in the message's location.
      const text = `${m.text()} @ ${m.location().url}`;
      if (m.type() === 'error' && !this.expected(text)) this.errors.push(`console: ${text}`);
    });
    await page.goto(`${this.base}/?${query}`);
    return page;
  }

  /** Console errors a test provoked on purpose (a 503 it waited out, say), as `text @ url`. */
  private readonly allowed: RegExp[] = [];
  allow(re: RegExp): void {
    this.allowed.push(re);
  }
  private expected(text: string): boolean {
    return this.allowed.some((re) => re.test(text));
  }

  /** The errors seen since the last call. */
  take(): string[] {
    return this.errors.splice(0);
  }
}

export async function waitState(page: Page, state: string, timeout = 60_000): Promise<void> {
  await page.waitForSelector(`#status[data-state="${state}"]`, { timeout, state: 'attached' });
}

/** No server preview on screen (gone after the first frame, or none for this URL). */
export const PREVIEW_GONE =
  '#status:not([data-preview="loading"]):not([data-preview="shown"]):not([data-preview="fading"])';

/** Waits for `exact`, the end of fades (the preview's too) and a quiet render loop. */
export async function settle(page: Page): Promise<void> {
  await waitState(page, 'exact');
  await page.waitForSelector('#status[data-fading="0"]', { timeout: 20_000, state: 'attached' });
  await page.waitForSelector(PREVIEW_GONE, { timeout: 20_000, state: 'attached' });
  let last = '';
  for (let i = 0; i < 40; i++) {
    await page.waitForTimeout(250);
    const f = (await page.getAttribute('#status', 'data-frames')) ?? '';
    if (f === last) return;
    last = f;
  }
}

/**
 * The viewport (the WebGL canvas with the title, fidelity badge and mode
 * chip), without the progress line, whose hide timer is not tied to the
 * render, and without notices.
 */
export async function shotViewport(page: Page): Promise<Buffer> {
  return page.locator('#viewport').screenshot({
    animations: 'disabled',
    style: '#progress, #notices { visibility: hidden !important; }',
  });
}

/** The #status attributes, for assertions and logs. */
export async function status(page: Page): Promise<Record<string, string>> {
  return page.evaluate(() => {
    const el = document.querySelector<HTMLElement>('#status')!;
    const out: Record<string, string> = { text: el.textContent ?? '' };
    for (const [k, v] of Object.entries(el.dataset)) out[k] = v ?? '';
    return out;
  });
}
