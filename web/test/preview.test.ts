import { describe, expect, it } from 'vitest';
import { defaultDisplayWindow, windowBounds } from '../src/base/window_level';
import {
  Preview,
  firstReadyDataset,
  planPreview,
  previewFits,
  previewUrl,
  type PreviewEffects,
  type PreviewState,
} from '../src/frontend/preview';

const BASE = 'http://127.0.0.1:8080/';

describe('the preview plan', () => {
  it('names the dataset of a link, or the first ready one for /', () => {
    expect(planPreview('?dataset=ct_chest', BASE)).toEqual({
      dataset: 'ct_chest',
      api: 'http://127.0.0.1:8080/api',
      query: '',
      token: null,
    });
    // The page's access token goes to preview.png in its query.
    const t = planPreview('?dataset=d&token=abc-123_XYZ.456~789', BASE)!;
    expect(t.token).toBe('abc-123_XYZ.456~789');
    expect(previewUrl(t, 'd')).toBe(
      'http://127.0.0.1:8080/api/datasets/d/preview.png?token=abc-123_XYZ.456~789',
    );
    expect(planPreview('', BASE)?.dataset).toBeNull();
    // The page's base, not the site root; api= elsewhere.
    expect(planPreview('', 'http://h/viewer/index.html')?.api).toBe('http://h/viewer/api');
    expect(planPreview('?api=http://other:9/api/', BASE)?.api).toBe('http://other:9/api');
  });

  it('passes the camera and the window of the URL on, as the page reads them', () => {
    const p = planPreview('?dataset=d&camera=0,0,0,2,2.8,0,0.1,0&wl=400,40', BASE)!;
    // The quaternion normalised, as the page holds it.
    expect(p.query).toBe('camera=0,0,0,1,2.8,0,0.1,0&window=-160,240');
    expect(previewUrl(p, 'a b~c')).toBe(
      'http://127.0.0.1:8080/api/datasets/a%20b~c/preview.png?camera=0,0,0,1,2.8,0,0.1,0&window=-160,240',
    );
    expect(previewUrl(planPreview('', BASE)!, 'x')).toBe('http://127.0.0.1:8080/api/datasets/x/preview.png');
    // Values the page ignores are ignored here too.
    expect(planPreview('?dataset=d&camera=1,2&wl=0,5&mode=hologram', BASE)?.query).toBe('');
  });

  it('has no preview where it would not show the first frame', () => {
    expect(planPreview('?dataset=d&mode=mpr', BASE)).toBeNull();
    expect(planPreview('?dataset=d&flip=1', BASE)).toBeNull();
    for (const mode of ['slices', 'raycast', 'mip', 'xray', 'iso'] as const) {
      expect(previewFits({ mode, flip: false })).toBe(true);
    }
  });

  it('finds the first ready dataset of the list', () => {
    const list = [
      { id: 'a', status: 'ingesting' },
      { id: 'b', status: 'failed' },
      { id: 'c', status: 'ready' },
      { id: 'd', status: 'ready' },
    ];
    expect(firstReadyDataset(list)).toBe('c');
    expect(firstReadyDataset([{ id: 'a', status: 'queued' }])).toBeNull();
    expect(firstReadyDataset({ not: 'a list' })).toBeNull();
  });
});

/** Effects whose outcomes the test decides, with a log of what was done. */
class FakeEffects implements PreviewEffects {
  readonly log: string[] = [];
  list: () => Promise<unknown> = () => Promise.resolve([{ id: 'first', status: 'ready' }]);
  private loaded: { resolve: () => void; reject: (e: Error) => void } | null = null;
  private faded: (() => void) | null = null;
  listDatasets(): Promise<unknown> {
    this.log.push('list');
    return this.list();
  }
  load(url: string): Promise<void> {
    this.log.push(`load ${url}`);
    return new Promise((resolve, reject) => (this.loaded = { resolve, reject }));
  }
  pageReady(): Promise<void> {
    return Promise.resolve();
  }
  private paint: (() => void) | null = null;
  show(painted: () => void): void {
    this.log.push('show');
    this.paint = painted;
  }
  painted(): void {
    this.paint?.();
  }
  fade(done: () => void): void {
    this.log.push('fade');
    this.faded = done;
  }
  remove(): void {
    this.log.push('remove');
  }
  arrive(): void {
    this.loaded?.resolve();
  }
  fail(): void {
    this.loaded?.reject(new Error('404'));
  }
  fadeDone(): void {
    this.faded?.();
  }
}

const settle = (): Promise<void> => new Promise((r) => setTimeout(r, 0));

function start(search: string): { p: Preview; fx: FakeEffects; states: PreviewState[]; run: Promise<void> } {
  const fx = new FakeEffects();
  const p = new Preview(planPreview(search, BASE)!, fx);
  const states: PreviewState[] = [];
  p.onChange = () => states.push(p.state);
  return { p, fx, states, run: p.run() };
}

describe('the preview on the page', () => {
  it('is shown when it arrives and fades out when hidden', async () => {
    const { p, fx, states, run } = start('?dataset=d');
    expect(p.state).toBe('loading');
    fx.arrive();
    await run;
    expect(p.state).toBe('shown');
    expect(p.painted).toBe(false);
    fx.painted();
    expect(p.painted).toBe(true);
    p.hide();
    expect(p.state).toBe('fading');
    fx.fadeDone();
    expect(p.state).toBe('hidden');
    // The paint is a change too (state unchanged).
    expect(states).toEqual(['shown', 'shown', 'fading', 'hidden']);
    expect(fx.log).toEqual([
      'load http://127.0.0.1:8080/api/datasets/d/preview.png',
      'show',
      'fade',
      'remove',
    ]);
    p.hide(); // again: nothing
    expect(fx.log).toHaveLength(4);
  });

  it('never shows when hidden before it arrives', async () => {
    const { p, fx, states, run } = start('?dataset=d');
    p.hide();
    fx.arrive();
    await run;
    expect(p.state).toBe('hidden');
    expect(states).toEqual(['hidden']);
    expect(fx.log).not.toContain('show');
  });

  it('asks the list for the dataset of /', async () => {
    const { p, fx, run } = start('');
    await settle();
    expect(p.dataset).toBe('first');
    fx.arrive();
    await run;
    expect(fx.log).toEqual(['list', 'load http://127.0.0.1:8080/api/datasets/first/preview.png', 'show']);
  });

  it('gives up quietly without a ready dataset, a list or a picture', async () => {
    const none = new FakeEffects();
    none.list = () => Promise.resolve([]);
    const p1 = new Preview(planPreview('', BASE)!, none);
    await p1.run();
    expect(p1.state).toBe('hidden');
    expect(none.log).toEqual(['list']);

    const down = new FakeEffects();
    down.list = () => Promise.reject(new Error('offline'));
    const p2 = new Preview(planPreview('', BASE)!, down);
    await p2.run();
    expect(p2.state).toBe('hidden');

    const { p, fx, run } = start('?dataset=gone');
    fx.fail();
    await run;
    expect(p.state).toBe('hidden');
    expect(fx.log).not.toContain('show');
  });
});

describe("the server's default window", () => {
  // The same cases and numbers as the test `the_default_window_is_the_clients`
  // of crates/server/src/preview.rs, which renders the preview with them.
  it('is the display window the page opens with', () => {
    const h1 = Array.from({ length: 256 }, (_, i) => (i === 0 ? 100000 : i < 10 ? 0 : i));
    const [a, b] = windowBounds(defaultDisplayWindow('generic', h1, [0, 1000]));
    expect(a).toBeCloseTo(108.35503472222217, 9);
    expect(b).toBeCloseTo(997.5034466911766, 9);
    const h2 = Array.from({ length: 256 }, (_, i) => (i % 7) + 1);
    const [c, d] = windowBounds(defaultDisplayWindow('generic', h2, [-50, 205]));
    expect(c).toBeCloseTo(-45.979765625, 9);
    expect(d).toBeCloseTo(203.6419921875, 9);
    expect(windowBounds(defaultDisplayWindow('ct', h2, [-1024, 3071]))).toEqual([-500, 1100]);
  });
});
