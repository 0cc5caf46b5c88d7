/**
 * The server's preview of a dataset (`GET /api/datasets/{id}/preview.png`: a
 * maximum-intensity projection of the overview, seen through this page's
 * first 3-D view), shown where the canvas will draw until the viewer's first
 * frame is on screen, then faded out over that frame.
 *
 * It starts from an inline script of index.html (preview_boot.ts, inlined
 * at build time by vite.config.ts), before the page's bundle has loaded, so
 * that the picture is there within tens of milliseconds while the bundle,
 * the worker, the WASM decoder and WebGL start (seconds on software GL).
 * The page (app.ts) finds the preview as `window.volstreamPreview` and
 * hides it when its first frame is drawn, or when the preview no longer
 * shows what the view will show (another dataset, MPR, turned over, the
 * camera moved, an error).
 *
 * The picture spans the full height of the view and, centred, the width
 * the volume needs (the server's preview.rs), so the page shows it at the
 * canvas's height, horizontally centred (styles.css `#preview`).
 */
import { parseDatasetList } from '../base/manifest';
import type { ViewState } from '../base/url_state';
import { formatCamera, parseUrlState } from '../base/url_state';
import { windowBounds } from '../base/window_level';

/** Fade-out of the preview over the first frame, ms (as a refinement's fade). */
export const PREVIEW_FADE_MS = 350;

/** What to fetch, from the page's URL. */
export interface PreviewPlan {
  /** The dataset the URL names; null: the first ready one of the list (what the page opens). */
  readonly dataset: string | null;
  /** The API root, without a trailing slash. */
  readonly api: string;
  /** The query of preview.png (the URL's camera and window, and token), possibly empty. */
  readonly query: string;
  /** The datasets' access token, if the page has one. */
  readonly token: string | null;
}

/**
 * True when the preview shows what the first frame will: the 3-D modes (MPR
 * shows four planes), not turned over (the server draws the header's
 * orientation only).
 */
export function previewFits(s: Pick<ViewState, 'mode' | 'flip'>): boolean {
  return s.mode !== 'mpr' && !s.flip;
}

/** The preview for a page URL (`location.search`, `document.baseURI`); null when none fits. */
export function planPreview(search: string, baseUri: string): PreviewPlan | null {
  const { state } = parseUrlState(search);
  if (!previewFits(state)) return null;
  const q = new URLSearchParams();
  if (state.camera) q.set('camera', formatCamera(state.camera));
  if (state.windowLevel) q.set('window', windowBounds(state.windowLevel).join(','));
  // An <img> cannot send a header: the token goes in the query.
  if (state.token) q.set('token', state.token);
  return {
    dataset: state.dataset,
    api: new URL(state.api ?? 'api', baseUri).href.replace(/\/+$/, ''),
    query: q.toString().replace(/%2C/gi, ',').replace(/%7E/gi, '~'),
    token: state.token,
  };
}

export function previewUrl(plan: PreviewPlan, dataset: string): string {
  const q = plan.query ? `?${plan.query}` : '';
  return `${plan.api}/datasets/${encodeURIComponent(dataset)}/preview.png${q}`;
}

/** The dataset the page opens from `/`: the first ready one of `GET /api/datasets`. */
export function firstReadyDataset(list: unknown): string | null {
  try {
    return parseDatasetList(list).find((d) => d.status === 'ready')?.id ?? null;
  } catch {
    return null;
  }
}

/**
 * `loading`: being fetched (nothing on screen); `shown`; `fading`: fading
 * out over the first frame; `hidden`: gone, or never shown (no dataset, an
 * error, or hidden before it arrived).
 */
export type PreviewState = 'loading' | 'shown' | 'fading' | 'hidden';

/** What the page sees of the preview. */
export interface PreviewHandle {
  readonly state: PreviewState;
  /**
   * The picture has been painted (presented, not just put on the page: on
   * software GL the compositor can be held up for most of a second by
   * WebGL's start-up, so the page starts WebGL after this).
   */
  readonly painted: boolean;
  /** The dataset pictured; null while the list that names it is awaited. */
  readonly dataset: string | null;
  /** Fades a shown preview out; one not shown yet never shows. */
  hide(): void;
  /** Called after every change of `state`. */
  onChange: (() => void) | null;
}

declare global {
  interface Window {
    /** Set by the inline script of index.html when the URL has a preview. */
    volstreamPreview?: PreviewHandle;
  }
}

/** The side effects of a preview (the DOM and the network; fakes in tests). */
export interface PreviewEffects {
  /** `GET /api/datasets` as JSON. */
  listDatasets(): Promise<unknown>;
  /** Fetches the picture; rejects when it cannot be shown. */
  load(url: string): Promise<void>;
  /** Resolves once the page has a place for the picture (the viewport parsed and styled). */
  pageReady(): Promise<void>;
  /** Puts the picture on the page; `painted` once it is on screen. */
  show(painted: () => void): void;
  /** Starts the fade-out; `done` once it is over. */
  fade(done: () => void): void;
  /** Takes the picture off the page. */
  remove(): void;
}

export class Preview implements PreviewHandle {
  state: PreviewState = 'loading';
  painted = false;
  dataset: string | null;
  onChange: (() => void) | null = null;

  constructor(
    private readonly plan: PreviewPlan,
    private readonly fx: PreviewEffects,
  ) {
    this.dataset = plan.dataset;
  }

  /** Fetches and shows the picture, unless hidden first; never rejects. */
  async run(): Promise<void> {
    try {
      if (this.dataset === null) {
        const list = await this.fx.listDatasets();
        if (this.state !== 'loading') return;
        this.dataset = firstReadyDataset(list);
        if (this.dataset === null) return this.set('hidden');
      }
      await this.fx.load(previewUrl(this.plan, this.dataset));
      await this.fx.pageReady();
      if (this.state !== 'loading') return;
      this.fx.show(() => {
        this.painted = true;
        this.onChange?.();
      });
      this.set('shown');
    } catch {
      if (this.state === 'loading') this.set('hidden');
    }
  }

  hide(): void {
    if (this.state === 'loading') this.set('hidden');
    if (this.state !== 'shown') return;
    this.set('fading');
    this.fx.fade(() => {
      this.fx.remove();
      this.set('hidden');
    });
  }

  private set(s: PreviewState): void {
    this.state = s;
    this.onChange?.();
  }
}

/** The preview's effects in a page: an `<img id="preview">` over the canvas. */
export function domEffects(doc: Document, plan: PreviewPlan): PreviewEffects {
  const img = doc.createElement('img');
  img.id = 'preview';
  img.alt = '';
  img.draggable = false;
  img.decoding = 'async';
  img.setAttribute('aria-hidden', 'true');
  // Element Timing: when the picture was painted (web_timing.test.ts reads it).
  img.setAttribute('elementtiming', 'volstream-preview');
  return {
    listDatasets: async () => {
      const r = await fetch(
        `${plan.api}/datasets`,
        plan.token ? { headers: { Authorization: `Bearer ${plan.token}` } } : {},
      );
      if (!r.ok) throw new Error(`listing datasets: HTTP ${r.status}`);
      return (await r.json()) as unknown;
    },
    // The load event, not img.decode(): on software GL Chromium answers
    // decode() only once the GPU process is free, which WebGL's start-up
    // keeps busy for hundreds of ms (measured); the paint decodes anyway.
    load: (url) =>
      new Promise((resolve, reject) => {
        img.onload = () => resolve();
        img.onerror = () => reject(new Error(`loading ${url} failed`));
        img.src = url;
      }),
    // The canvas parsed and styled (the stylesheet may still be loading).
    pageReady: () =>
      new Promise((resolve) => {
        const check = (): void => {
          const gl = doc.getElementById('gl');
          if (gl && getComputedStyle(gl).position === 'absolute') resolve();
          else setTimeout(check, 10);
        };
        check();
      }),
    show: (painted) => {
      // Over the WebGL canvas, under the overlay, the title bar and the notices.
      doc.getElementById('gl')?.after(img);
      performance.mark('volstream:preview-shown');
      // Painted: its Element Timing entry (Chromium), else two frames later.
      if (PerformanceObserver.supportedEntryTypes.includes('element')) {
        const seen = new PerformanceObserver((list) => {
          const entries = list.getEntries() as Array<PerformanceEntry & { identifier?: string }>;
          if (!entries.some((e) => e.identifier === 'volstream-preview')) return;
          seen.disconnect();
          painted();
        });
        seen.observe({ type: 'element', buffered: true });
      } else {
        requestAnimationFrame(() => requestAnimationFrame(() => painted()));
      }
    },
    fade: (done) => {
      let over = false;
      const finish = (): void => {
        if (over) return;
        over = true;
        done();
      };
      img.addEventListener('transitionend', finish, { once: true });
      // No transition (reduced motion, a hidden tab): still done.
      setTimeout(finish, PREVIEW_FADE_MS + 150);
      img.classList.add('fading');
    },
    remove: () => img.remove(),
  };
}
