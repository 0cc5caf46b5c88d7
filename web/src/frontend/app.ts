/**
 * The page: state (mirrored in the URL), the dataset list, the worker, the
 * viewer and the side panel. Decoding happens in the worker; this thread
 * only uploads textures and draws.
 */
import * as THREE from 'three';
import { formatBytes, formatDims, formatRate } from '../base/format';
import type {
  AbortedMessage,
  FromWorker,
  ProgressMessage,
  ToWorker,
  VolumeMessage,
  WaitingMessage,
} from '../base/messages';
import {
  boxAtLevel,
  boxContains,
  boxSize,
  centredBox,
  clampBox,
  fullBox,
  levelDims,
  roiProblem,
} from '../base/roi';
import { chooseLevels, type DeviceLimits } from '../base/schedule';
import type { ControlPoint, PresetId } from '../base/transfer_function';
import { PRESET_IDS, PRESETS, buildLut, defaultPreset, presetWindow } from '../base/transfer_function';
import type { Box, DatasetSummary, Manifest, RenderMode, Transparency, Vec3 } from '../base/types';
import { RENDER_MODES, isIntegerVoxel, texelBytes, textureRange } from '../base/types';
import type { CameraState, ViewState } from '../base/url_state';
import { DEFAULT_STATE, formatUrlState, parseUrlState } from '../base/url_state';
import type { Modality, WindowLevel } from '../base/window_level';
import {
  defaultDisplayWindow,
  detectModality,
  dragWindow,
  modalityHint,
  otsuThreshold,
  valueToTexture,
  windowInTextureUnits,
  xrayGain,
} from '../base/window_level';
import { HttpSource } from '../backend/http_source';
import { orientationCode, shownCode } from '../base/orientation';
import { attachInput, type DragKind, type GestureHandler } from './input';
import { cameraFor, defaultCamera } from './render/orbit';
import { Viewer, type RenderParams } from './render/viewer';
import { previewFits, type PreviewHandle } from './preview';
import { TfEditor } from './ui/tf_editor';

type Mutable<T> = { -readonly [K in keyof T]: T[K] };

const MODE_LABELS: Record<RenderMode, string> = {
  slices: 'Slices',
  raycast: 'Ray cast',
  mip: 'MIP',
  xray: 'X-ray',
  iso: 'Iso',
  mpr: 'MPR',
};

const $ = <T extends HTMLElement>(id: string): T => {
  const e = document.getElementById(id);
  if (!e) throw new Error(`#${id} missing from the page`);
  return e as T;
};

interface CurrentRequest {
  readonly id: number;
  readonly roi: Box;
  readonly roiLevel: number;
  readonly contextLevel: number;
  readonly roiLimited: boolean;
}

export class App {
  state: Mutable<ViewState>;
  manifest: Manifest | null = null;
  private modality: Modality = 'generic';
  private datasets: DatasetSummary[] = [];
  private viewer: Viewer | null = null;
  private worker: Worker;
  private source: HttpSource;
  private requestId = 0;
  private req: CurrentRequest | null = null;
  private progress: ProgressMessage | null = null;
  private bytesReceived = 0;
  private failed = false;
  private tf: TfEditor;
  private roiTimer = 0;
  private urlTimer = 0;
  private progressHideTimer = 0;
  private roiEdit = false;
  private limits: DeviceLimits = { max3DTextureSize: 2048, contextBytes: 128 << 20, roiBytes: 128 << 20 };
  /** Face being dragged in 3-D ROI editing: axis and side. */
  private roiFace: { axis: number; side: 0 | 1; move: boolean; box: number[] } | null = null;
  private roiDrawStart: THREE.Vector3 | null = null;
  private lastStatus = '';
  /** The server said 503 / 429: what we wait for, and until when. */
  private waiting: (WaitingMessage & { until: number }) | null = null;
  private waitTimer = 0;
  /** 503 / 429 answers waited out for this dataset. */
  private retries = 0;
  /** Requests whose stream was cancelled mid-way (a new ROI, say). */
  private abortedStreams = 0;
  private lastAborted: AbortedMessage | null = null;
  /** The server's preview put up by index.html's inline script, if any (preview.ts). */
  private readonly preview: PreviewHandle | null = window.volstreamPreview ?? null;

  constructor() {
    const parsed = parseUrlState(location.search);
    this.state = { ...parsed.state };
    if (this.preview)
      this.preview.onChange = () => {
        this.updateStatus();
        if (!this.waitsForPreview()) for (const f of this.afterPreviewQueue.splice(0)) setTimeout(f, 0);
      };
    parsed.notices.forEach((n) => this.notice(n, false, 20_000));
    const apiBase = this.state.api ?? new URL('api', document.baseURI).href;
    this.source = new HttpSource(apiBase, this.state.token);
    this.worker = new Worker(new URL('../backend/worker.ts', import.meta.url), { type: 'module' });
    this.worker.onmessage = (e: MessageEvent<FromWorker>) => this.onWorker(e.data);
    this.worker.onerror = (e) => this.fatal(`worker failed: ${e.message}`);
    // Compile the decoder now, before any dataset is chosen.
    this.post({ type: 'preload', decoderUrl: this.decoderUrl() });
    // A link names its dataset: fetch its manifest at once, not after the
    // list, and before the WebGL set-up below (shader compiles take the CPU
    // on software GL); the list is requested now too. Their answers arrive
    // after this constructor has finished.
    if (this.state.dataset !== null) {
      this.openEarly = true;
      this.open(this.state.dataset);
    }
    void this.loadDatasets(true);
    this.tf = new TfEditor($<HTMLCanvasElement>('tf-editor'));
    this.tf.onChange = (pts) => {
      this.state.tfPoints = pts;
      this.changed();
    };
    this.buildPanel();
    this.syncPanel();
    // WebGL is set up a little later, in a task of its own (or at the
    // worker's first answer): creating the context blocks this thread for
    // hundreds of ms on software GL, and the worker only starts, and its
    // manifest only reaches the page, while this thread is free (measured:
    // the manifest at the page 0.7-0.8 s after navigation instead of 1-1.2 s);
    // and not before the server's preview is painted (afterPreview).
    setTimeout(() => this.afterPreview(() => this.startViewer(), 500), 150);
  }

  /** Work waiting for the preview to be painted (afterPreview). */
  private readonly afterPreviewQueue: Array<() => void> = [];

  /** The preview is on its way to the screen (loading, or put up but not yet painted). */
  private waitsForPreview(): boolean {
    const p = this.preview;
    return p !== null && (p.state === 'loading' || (p.state === 'shown' && !p.painted));
  }

  /**
   * Runs `f` once the server's preview is painted (or gone, or when there is
   * none), at the latest after `capMs`. For the WebGL set-up: creating the
   * context blocks this thread, and on software GL the context and the
   * first draw (SwiftShader compiles its routines) keep the GPU process
   * from presenting any frame, the preview's included, for hundreds of ms.
   */
  private afterPreview(f: () => void, capMs: number): void {
    if (!this.waitsForPreview()) {
      f();
      return;
    }
    let done = false;
    const run = (): void => {
      if (done) return;
      done = true;
      f();
    };
    this.afterPreviewQueue.push(run);
    setTimeout(run, capMs);
  }

  private viewerStarted = false;

  /** Creates the WebGL viewer (once; also when a worker answer comes first). */
  private startViewer(): void {
    if (this.viewerStarted) return;
    this.viewerStarted = true;
    performance.mark('volstream:viewer-start');
    try {
      this.viewer = new Viewer($<HTMLCanvasElement>('gl'), $<HTMLCanvasElement>('overlay'));
      this.viewer.onFrame = () => this.updateStatus();
      if (this.state.camera) this.viewer.orbit.set(this.state.camera);
      this.viewer.orbit.spin = this.state.spin;
      this.viewer.flipped = this.state.flip;
      if (this.state.quality !== null) {
        this.viewer.quality = this.state.quality;
        this.viewer.fixedQuality = true;
      }
      const device = this.viewer.maxTextureSize;
      const memGiB = (navigator as Navigator & { deviceMemory?: number }).deviceMemory ?? 4;
      const budget = (this.state.budget ?? (memGiB >= 8 ? 256 : memGiB >= 4 ? 128 : 64)) * 1024 * 1024;
      this.limits = {
        max3DTextureSize: Math.min(device, this.state.maxTexture ?? device),
        contextBytes: budget,
        roiBytes: budget,
      };
      // Compile the mode's shaders while the manifest and the overview load
      // (once the preview is on screen: see afterPreview).
      this.afterPreview(() => this.viewer?.warmUp(this.state.mode), 400);
      attachInput(this.viewer.canvas, this.gestures());
      new ResizeObserver(() => this.viewer?.resize()).observe($('viewport'));
    } catch (e) {
      this.fatal(`WebGL2 is not available: ${e instanceof Error ? e.message : String(e)}`);
    }
    this.syncPanel();
  }

  /** The dataset was opened from the URL before the list arrived. */
  private openEarly = false;

  private decoderUrl(): string {
    return this.state.decoder
      ? new URL(this.state.decoder, document.baseURI).href
      : new URL('decoder/decoder.js', document.baseURI).href;
  }

  // ---- datasets ------------------------------------------------------------

  private async loadDatasets(first: boolean): Promise<void> {
    try {
      this.datasets = await this.source.listDatasets();
    } catch (e) {
      this.fatal(`Cannot list datasets: ${e instanceof Error ? e.message : String(e)}`);
      $('dataset-list').innerHTML = '<li class="muted">No datasets: the server did not answer.</li>';
      return;
    }
    this.renderDatasetList();
    if (first) {
      const want = this.state.dataset;
      if (want !== null) {
        if (!this.datasets.some((d) => d.id === want)) {
          this.notice(`Dataset ${want} is not on this server; showing the list.`, true);
        }
        if (!this.openEarly) this.open(want);
        else if (this.manifest === null)
          $('title').textContent = this.datasets.find((d) => d.id === want)?.name ?? want;
      } else {
        const ready = this.datasets.find((d) => d.status === 'ready');
        if (ready) this.open(ready.id);
        else $('empty').hidden = false;
      }
    }
    if (this.datasets.some((d) => d.status !== 'ready' && d.status !== 'failed')) {
      setTimeout(() => void this.loadDatasets(false), 2500);
    }
  }

  private renderDatasetList(): void {
    const ul = $('dataset-list');
    ul.innerHTML = '';
    if (this.datasets.length === 0) {
      ul.innerHTML = '<li class="muted">The server holds no datasets yet.</li>';
      return;
    }
    for (const d of this.datasets) {
      const li = document.createElement('li');
      const b = document.createElement('button');
      b.className = d.id === this.state.dataset ? 'active' : '';
      b.dataset['id'] = d.id;
      const ready = d.status === 'ready';
      b.disabled = !ready;
      const ratio = d.compressedBytes > 0 ? ` · ${(d.originalBytes / d.compressedBytes).toFixed(2)}:1` : '';
      b.innerHTML = `<span class="ds-name"></span><span class="ds-status ${ready ? '' : d.status === 'failed' ? 'failed' : 'busy'}"></span><span class="ds-meta"></span>`;
      b.querySelector('.ds-name')!.textContent = d.name;
      b.querySelector('.ds-status')!.textContent = ready
        ? (d.voxel ?? '')
        : d.status === 'failed'
          ? 'failed'
          : `${d.status} ${Math.round(d.progress * 100)}%`;
      b.querySelector('.ds-meta')!.textContent = d.dims
        ? `${formatDims(d.dims)} · ${formatBytes(d.originalBytes)}${ratio}`
        : d.status;
      if (d.error) b.title = d.error;
      if (!ready && d.status !== 'failed') {
        const bar = document.createElement('div');
        bar.className = 'ds-bar';
        bar.innerHTML = `<div style="width:${Math.round(d.progress * 100)}%"></div>`;
        b.appendChild(bar);
      }
      b.onclick = () => {
        if (d.id !== this.state.dataset) {
          // A new dataset starts from its own defaults.
          Object.assign(this.state, {
            ...DEFAULT_STATE,
            mode: this.state.mode,
            transparency: this.state.transparency,
            api: this.state.api,
            decoder: this.state.decoder,
            maxTexture: this.state.maxTexture,
            budget: this.state.budget,
          });
          this.viewer?.orbit.set(defaultCamera());
          this.open(d.id);
        }
      };
      li.appendChild(b);
      ul.appendChild(li);
    }
  }

  open(id: string): void {
    this.state.dataset = id;
    this.manifest = null;
    this.req = null;
    this.progress = null;
    this.failed = false;
    this.retries = 0;
    this.abortedStreams = 0;
    this.lastAborted = null;
    this.setWaiting(null);
    $('empty').hidden = true;
    $('spinner').hidden = false;
    $('title').textContent = this.datasets.find((d) => d.id === id)?.name ?? id;
    this.renderDatasetList();
    const decoderUrl = this.decoderUrl();
    performance.mark('volstream:open');
    const apiBase = this.state.api ?? new URL('api', document.baseURI).href;
    this.post({ type: 'open', datasetId: id, apiBase, token: this.state.token, decoderUrl });
    this.syncPreview();
    this.setStatus('loading');
    this.scheduleUrl();
  }

  private post(m: ToWorker): void {
    this.worker.postMessage(m);
  }

  // ---- worker --------------------------------------------------------------

  /** Worker answers held until the preview is painted (see onWorker). */
  private held: FromWorker[] | null = null;

  private onWorker(m: FromWorker): void {
    // The first answer (the manifest) needs the viewer, whose WebGL set-up
    // would hold up the preview's paint: while the preview is on its way,
    // hold the answers, at most 400 ms (measured on SwiftShader here: the
    // preview painted ~0.3 s sooner, the first 3-D frame ~0.1 s later).
    if (!this.viewerStarted) {
      if (this.held) {
        this.held.push(m);
        return;
      }
      if (this.waitsForPreview()) {
        this.held = [m];
        this.afterPreview(() => {
          const held = this.held ?? [];
          this.held = null;
          this.startViewer();
          held.forEach((x) => this.onWorker(x));
        }, 400);
        return;
      }
    }
    this.startViewer();
    switch (m.type) {
      case 'manifest':
        this.setWaiting(null);
        this.onManifest(m.manifest);
        return;
      case 'volume':
        this.onVolume(m);
        return;
      case 'progress':
        if (this.waiting && m.requestId === this.req?.id) this.setWaiting(null);
        this.onProgress(m);
        return;
      case 'waiting':
        if (m.requestId !== null && m.requestId !== this.req?.id) return;
        this.retries++;
        this.setWaiting(m);
        return;
      case 'aborted':
        if (m.phase !== 'done') this.abortedStreams++;
        this.lastAborted = m;
        this.updateStatus();
        return;
      case 'error': {
        const what =
          m.source === 'decoder' ? 'Decoder error' : m.source === 'stream' ? 'Stream error' : 'Server error';
        this.fatal(`${what}: ${m.message}`);
        return;
      }
    }
  }

  private onManifest(m: Manifest): void {
    performance.mark('volstream:manifest');
    this.manifest = m;
    this.modality = detectModality(m);
    this.viewer?.setDataset(m);
    const s = this.state;
    // No camera in the URL: the dataset's own default (anterior when oriented).
    if (s.camera === null) this.viewer?.orbit.set(cameraFor(m.orientation !== null));
    const summary = this.datasets.find((d) => d.id === m.id);
    const hint = modalityHint(summary?.name ?? m.name ?? m.id);
    if (s.tf === null) s.tf = defaultPreset(this.modality, hint);
    // Window presets that fit the data: CT's for CT, MR's for MR, all otherwise.
    const kind =
      this.modality === 'ct' || (this.modality === 'generic' && hint === 'ct')
        ? 'ct'
        : this.modality === 'mr' || hint === 'mr'
          ? 'mr'
          : 'any';
    document.querySelectorAll<HTMLButtonElement>('#wl-presets button').forEach((b) => {
      const id = b.dataset['preset'] ?? '';
      b.hidden = kind === 'ct' ? id === 'mr' : kind === 'mr' ? id.startsWith('ct-') : false;
    });
    if (s.windowLevel === null)
      s.windowLevel = defaultDisplayWindow(this.modality, m.histogram, m.histogramRange);
    if (s.threshold === null) s.threshold = this.defaultThreshold();
    if (s.roi !== null) {
      const why = roiProblem(s.roi, m.dims);
      if (why) {
        this.notice(`Ignored roi=${s.roi.join(',')}: ${why}; using the default.`);
        s.roi = null;
      }
    }
    s.roi ??= centredBox(m.dims, 0.5);
    if (s.cursor !== null && s.cursor.some((v, i) => v >= m.dims[i]!)) {
      this.notice(`Ignored cursor=${s.cursor.join(',')}: outside the volume; using the default.`);
      s.cursor = null;
    }
    const t = this.datasets.find((d) => d.id === m.id);
    $('title').textContent = `${t?.name ?? m.name}  ·  ${formatDims(m.dims)} ${m.voxel}`;
    this.buildThreshold();
    this.syncPanel();
    this.sendRequest();
    // The defaults just chosen (ROI, window, transfer function) go into the URL.
    this.scheduleUrl();
  }

  private onVolume(m: VolumeMessage): void {
    if (!this.viewer?.textures?.hasContext) performance.mark('volstream:first-volume');
    this.viewer?.accept(m);
    $('spinner').hidden = true;
    this.syncInfo();
    this.updateStatus();
  }

  private onProgress(m: ProgressMessage): void {
    if (!this.req || m.requestId !== this.req.id) return;
    const prev = this.progress?.requestId === m.requestId ? this.progress.received : 0;
    this.bytesReceived += Math.max(0, m.received - prev);
    this.progress = m;
    const el = $('progress');
    const fill = el.querySelector<HTMLElement>('.fill')!;
    const text = el.querySelector<HTMLElement>('.text')!;
    const frac = m.total > 0 ? m.received / m.total : 1;
    fill.style.width = `${(frac * 100).toFixed(1)}%`;
    el.hidden = false;
    clearTimeout(this.progressHideTimer);
    if (m.done) {
      text.textContent =
        m.total > 0 ? `${formatBytes(m.received)} received · complete` : 'Already held: nothing to fetch';
      this.progressHideTimer = window.setTimeout(() => (el.hidden = true), 2500);
    } else {
      text.textContent = `${formatBytes(m.received)} of ${formatBytes(m.total)} · ${formatRate(m.rate)} · ${m.packets}/${m.packetsTotal} packets`;
    }
    this.syncInfo();
    this.updateStatus();
  }

  private sendRequest(): void {
    const m = this.manifest;
    if (!m || !this.state.roi) return;
    const c = chooseLevels(m.dims, m.levels, this.state.roi, texelBytes(m.voxel), this.limits);
    const id = ++this.requestId;
    this.req = {
      id,
      roi: this.state.roi,
      roiLevel: c.roi,
      contextLevel: c.context,
      roiLimited: c.roiLimited,
    };
    this.progress = null;
    this.failed = false;
    this.setWaiting(null);
    this.post({
      type: 'request',
      requestId: id,
      roi: this.state.roi,
      roiLevel: c.roi,
      contextLevel: c.context,
    });
    this.syncInfo();
    this.updateStatus();
  }

  /** Shows (or clears) "the server is busy, retrying in N s" in the progress line. */
  private setWaiting(m: WaitingMessage | null): void {
    clearInterval(this.waitTimer);
    this.waiting = m ? { ...m, until: performance.now() + m.delayMs } : null;
    const el = $('progress');
    el.classList.toggle('waiting', m !== null);
    $('spinner').querySelector('span')!.textContent = m ? 'Waiting for the server…' : 'Loading overview…';
    if (m) {
      const what = m.what === 'manifest' ? 'Dataset not ready' : 'Server busy';
      const draw = (): void => {
        const w = this.waiting;
        if (!w) return;
        const left = Math.max(0, Math.ceil((w.until - performance.now()) / 1000));
        el.querySelector<HTMLElement>('.text')!.textContent =
          `${what} (${w.status}: ${w.reason}) · retrying in ${left} s, attempt ${w.attempt + 1}`;
      };
      clearTimeout(this.progressHideTimer);
      el.hidden = false;
      draw();
      this.waitTimer = window.setInterval(draw, 250);
    }
    this.updateStatus();
  }

  // ---- state ---------------------------------------------------------------

  private presetWindow(id: PresetId): WindowLevel {
    const m = this.manifest!;
    return presetWindow(PRESETS[id], this.modality, m.histogram, m.histogramRange);
  }

  /** Bone for CT in HU; otherwise Otsu's split of the histogram (skin, or dense tissue). */
  private defaultThreshold(): number {
    const m = this.manifest!;
    if (this.modality === 'ct') return 300;
    const t = otsuThreshold(m.histogram, m.histogramRange);
    const span = m.valueRange[1] - m.valueRange[0];
    return span >= 20 ? Math.round(t) : t;
  }

  private points(): readonly ControlPoint[] {
    return this.state.tfPoints ?? PRESETS[this.state.tf ?? 'grey'].points;
  }

  /** Called after any state change: re-render, refresh the panel, URL later. */
  changed(opts: { roi?: boolean } = {}): void {
    this.syncPanel();
    this.syncPreview();
    if (opts.roi) {
      clearTimeout(this.roiTimer);
      this.roiTimer = window.setTimeout(() => this.sendRequest(), 300);
    }
    this.scheduleUrl();
  }

  private scheduleUrl(): void {
    clearTimeout(this.urlTimer);
    this.urlTimer = window.setTimeout(() => {
      if (this.viewer && this.manifest && !this.viewer.orbit.spin)
        this.state.camera = this.viewer.orbit.get();
      history.replaceState(null, '', `?${formatUrlState(this.state)}`);
    }, 200);
  }

  renderParams(): RenderParams | null {
    const m = this.manifest;
    const tx = this.viewer?.textures;
    if (!m || !tx) return null;
    const s = this.state;
    const texRange = textureRange(m.voxel, m.valueRange);
    const wl = s.windowLevel ?? { width: 1, center: 0.5 };
    const win = windowInTextureUnits(wl, texRange);
    const tfWin = windowInTextureUnits(this.presetWindow(s.tf ?? 'grey'), texRange);
    const roi = s.roi ?? fullBox(m.dims);
    const cursor: Vec3 = s.cursor
      ? [s.cursor[0], s.cursor[1], s.cursor[2]]
      : [
          Math.floor((roi[0] + roi[3]) / 2),
          Math.floor((roi[1] + roi[4]) / 2),
          Math.floor((roi[2] + roi[5]) / 2),
        ];
    return {
      mode: s.mode,
      transparency: s.transparency,
      opacity: s.opacity,
      threshold: valueToTexture(s.threshold ?? 0, texRange),
      window: win,
      tfWindow: tfWin,
      xrayGain: xrayGain(m.histogram, m.histogramRange, wl),
      lut: buildLut(this.points()),
      shade: s.shade,
      seed: s.seed,
      roi: s.roi,
      showRoi: true,
      windowLabel: `W ${Math.round(wl.width)}  L ${Math.round(wl.center)}${this.modality === 'ct' ? ' HU' : ''}`,
      cursor,
      oblique: s.oblique,
    };
  }

  // ---- panel ---------------------------------------------------------------

  private buildPanel(): void {
    const modes = $('modes');
    RENDER_MODES.forEach((mode, i) => {
      const b = document.createElement('button');
      b.textContent = MODE_LABELS[mode];
      b.setAttribute('role', 'radio');
      b.dataset['mode'] = mode;
      b.title = `${MODE_LABELS[mode]} (${i + 1})`;
      b.onclick = () => this.setMode(mode);
      modes.appendChild(b);
    });
    const tr = $('transparency');
    (['scalar', 'binary'] as Transparency[]).forEach((t) => {
      const b = document.createElement('button');
      b.textContent = t === 'scalar' ? 'Scalar' : 'Binary';
      b.setAttribute('role', 'radio');
      b.dataset['transparency'] = t;
      b.onclick = () => {
        this.state.transparency = t;
        this.changed();
      };
      tr.appendChild(b);
    });
    const op = $<HTMLInputElement>('opacity');
    op.oninput = () => {
      this.state.opacity = Number(op.value);
      this.changed();
    };
    const th = $<HTMLInputElement>('threshold');
    th.oninput = () => {
      this.state.threshold = Number(th.value);
      this.changed();
    };
    const sh = $<HTMLInputElement>('shade');
    sh.onchange = () => {
      this.state.shade = sh.checked;
      this.changed();
    };
    const sel = $<HTMLSelectElement>('tf-preset');
    for (const id of PRESET_IDS) {
      const o = document.createElement('option');
      o.value = id;
      o.textContent = PRESETS[id].label;
      sel.appendChild(o);
    }
    sel.onchange = () => this.applyPreset(sel.value as PresetId);
    const chips = $('wl-presets');
    for (const id of PRESET_IDS) {
      const b = document.createElement('button');
      b.textContent = PRESETS[id].label.replace('CT ', '');
      b.dataset['preset'] = id;
      b.title = `Window/level of the ${PRESETS[id].label} preset`;
      b.onclick = () => {
        if (!this.manifest) return;
        this.state.windowLevel = this.presetWindow(id);
        this.changed();
      };
      chips.appendChild(b);
    }
    const ww = $<HTMLInputElement>('wl-width');
    const wc = $<HTMLInputElement>('wl-center');
    const wlInput = (): void => {
      const w = Number(ww.value);
      const c = Number(wc.value);
      if (Number.isFinite(w) && w > 0 && Number.isFinite(c)) {
        this.state.windowLevel = { width: w, center: c };
        this.changed();
      }
    };
    ww.onchange = wlInput;
    wc.onchange = wlInput;
    const grid = $('roi-inputs');
    ['x', 'y', 'z'].forEach((axis, a) => {
      const l = document.createElement('span');
      l.className = 'axis';
      l.textContent = axis;
      grid.appendChild(l);
      for (const side of [0, 1]) {
        const inp = document.createElement('input');
        inp.type = 'number';
        inp.min = '0';
        inp.step = '1';
        inp.id = `roi-${axis}${side}`;
        inp.setAttribute('aria-label', `ROI ${axis} ${side ? 'end' : 'start'}`);
        inp.onchange = () => {
          const m = this.manifest;
          if (!m || !this.state.roi) return;
          const b = [...this.state.roi] as number[];
          b[a + side * 3] = Number(inp.value);
          this.setRoi(b as unknown as Box);
        };
        grid.appendChild(inp);
      }
    });
    $('roi-edit').onclick = () => {
      this.roiEdit = !this.roiEdit;
      this.syncPanel();
    };
    $('roi-centre').onclick = () => this.manifest && this.setRoi(centredBox(this.manifest.dims, 0.5));
    $('roi-whole').onclick = () => this.manifest && this.setRoi(fullBox(this.manifest.dims));
    $('spin').onclick = () => this.toggleSpin();
    $('flip').onclick = () => {
      this.state.flip = !this.state.flip;
      this.changed();
    };
    $('reset').onclick = () => this.resetView();
    $('copy-link').onclick = () => {
      if (this.viewer) this.state.camera = this.viewer.orbit.get();
      const url = `${location.origin}${location.pathname}?${formatUrlState(this.state)}`;
      history.replaceState(null, '', url);
      navigator.clipboard?.writeText(url).then(
        () => this.notice('Link to this view copied.', false, 2500),
        () => this.notice(`Link: ${url}`, false, 8000),
      );
    };
  }

  private buildThreshold(): void {
    const m = this.manifest;
    if (!m) return;
    const th = $<HTMLInputElement>('threshold');
    th.min = String(m.valueRange[0]);
    th.max = String(m.valueRange[1]);
    th.step = isIntegerVoxel(m.voxel) ? '1' : 'any';
  }

  setMode(mode: RenderMode): void {
    this.state.mode = mode;
    this.changed();
  }

  private applyPreset(id: PresetId): void {
    this.state.tf = id;
    this.state.tfPoints = null;
    this.changed();
  }

  setRoi(b: Box): void {
    const m = this.manifest;
    if (!m) return;
    this.state.roi = clampBox(b, m.dims);
    this.changed({ roi: true });
  }

  private toggleSpin(): void {
    this.state.spin = !this.state.spin;
    if (this.viewer) {
      this.viewer.orbit.spin = this.state.spin;
      if (this.state.quality !== null) {
        this.viewer.quality = this.state.quality;
        this.viewer.fixedQuality = true;
      }
      this.viewer.requestRender();
    }
    this.changed();
  }

  private resetView(): void {
    this.viewMoved();
    this.viewer?.orbit.set(cameraFor(this.manifest?.orientation != null));
    this.state.spin = false;
    if (this.viewer) this.viewer.orbit.spin = false;
    const m = this.manifest;
    if (m) this.state.windowLevel = defaultDisplayWindow(this.modality, m.histogram, m.histogramRange);
    this.state.cursor = null;
    this.changed();
  }

  /** State to panel, and new render parameters to the viewer. */
  private syncPanel(): void {
    const s = this.state;
    document.querySelectorAll<HTMLButtonElement>('#modes button').forEach((b) => {
      b.setAttribute('aria-checked', String(b.dataset['mode'] === s.mode));
    });
    document.querySelectorAll<HTMLButtonElement>('#transparency button').forEach((b) => {
      b.setAttribute('aria-checked', String(b.dataset['transparency'] === s.transparency));
    });
    $('slices-controls').hidden = s.mode !== 'slices';
    $('opacity-row').hidden = s.transparency !== 'scalar';
    $('threshold-row').hidden = !((s.mode === 'slices' && s.transparency === 'binary') || s.mode === 'iso');
    $('tf-section').hidden = s.mode !== 'raycast';
    $<HTMLInputElement>('shade').parentElement!.hidden = !(
      s.mode === 'raycast' ||
      (s.mode === 'slices' && s.transparency === 'binary')
    );
    const op = $<HTMLInputElement>('opacity');
    op.value = String(s.opacity);
    $('opacity-out').textContent = s.opacity.toFixed(3);
    const th = $<HTMLInputElement>('threshold');
    if (s.threshold !== null) {
      th.value = String(s.threshold);
      $('threshold-out').textContent = String(Math.round(s.threshold * 10) / 10);
    }
    $<HTMLInputElement>('shade').checked = s.shade;
    $<HTMLSelectElement>('tf-preset').value = s.tf ?? 'grey';
    if (s.windowLevel) {
      $<HTMLInputElement>('wl-width').value = String(Math.round(s.windowLevel.width * 10) / 10);
      $<HTMLInputElement>('wl-center').value = String(Math.round(s.windowLevel.center * 10) / 10);
    }
    if (s.roi) {
      ['x', 'y', 'z'].forEach((axis, a) => {
        $<HTMLInputElement>(`roi-${axis}0`).value = String(s.roi![a]);
        $<HTMLInputElement>(`roi-${axis}1`).value = String(s.roi![a + 3]);
      });
    }
    $('roi-edit').setAttribute('aria-pressed', String(this.roiEdit));
    $('spin').setAttribute('aria-pressed', String(s.spin));
    $('flip').setAttribute('aria-pressed', String(s.flip));
    if (this.viewer) this.viewer.flipped = s.flip;
    $('mode-label').textContent =
      s.mode === 'slices'
        ? `Slices · ${s.transparency === 'binary' ? 'binary transparency (alpha test)' : `scalar transparency α ${s.opacity.toFixed(3)}`}`
        : MODE_LABELS[s.mode];
    const m = this.manifest;
    if (m) {
      const tfw = this.presetWindow(s.tf ?? 'grey');
      const hr = m.histogramRange;
      const span = hr[1] - hr[0] || 1;
      const lo = (tfw.center - tfw.width / 2 - hr[0]) / span;
      const hi = (tfw.center + tfw.width / 2 - hr[0]) / span;
      this.tf.set(this.points(), m.histogram, [lo, hi]);
      $('tf-range').textContent =
        `Spans ${Math.round(tfw.center - tfw.width / 2)} to ${Math.round(tfw.center + tfw.width / 2)}${this.modality === 'ct' ? ' HU' : ''}`;
    }
    const p = this.renderParams();
    if (p) this.viewer?.setParams(p);
    this.syncInfo();
  }

  /** Levels, fidelity badge. */
  private syncInfo(): void {
    const m = this.manifest;
    const tx = this.viewer?.textures;
    const badge = $('fidelity');
    if (!m || !tx || !tx.hasContext) {
      badge.hidden = true;
      $('levels').textContent = '';
      return;
    }
    const roi = this.state.roi ?? fullBox(m.dims);
    const inLevel = this.displayedRoiLevel();
    const lossless = inLevel === 0 && (this.progress?.roiComplete ?? 1) === 0;
    badge.hidden = false;
    if (lossless) {
      badge.className = 'badge lossless';
      badge.textContent = 'LOSSLESS';
      badge.title = 'The whole ROI is complete at level 0: every voxel shown is bit-exact.';
    } else {
      const d = boxSize(boxAtLevel(roi, inLevel));
      badge.className = 'badge partial';
      badge.textContent = `LEVEL ${inLevel} · 1/${2 ** inLevel} RES · ${formatDims(d)}`;
      badge.title = `Inside the ROI the view shows level ${inLevel}: ${formatDims(d)} samples for ${formatDims(boxSize(roi))} voxels.`;
    }
    const r = this.req;
    const ctxL = tx.contextLevel;
    const lines = [
      `Inside ROI: <b>level ${inLevel}</b> · ${formatDims(boxSize(boxAtLevel(roi, inLevel)))}`,
      `Outside: <b>level ${ctxL}</b> · ${formatDims(levelDims(m.dims, ctxL))}`,
      r
        ? `Target: ROI ${r.roiLevel}, context ${r.contextLevel}${r.roiLimited ? ' (limited by texture size/memory)' : ''}`
        : '',
      `Levels 0–${m.levels} · brick ${m.brick}³ · max 3-D texture ${this.limits.max3DTextureSize}`,
      `Orientation: ${m.orientation ? `<b>${shownCode(m.orientation, this.state.flip)}</b> (${m.orientation.space.toUpperCase()} header${this.state.flip ? `, ${orientationCode(m.orientation)} turned over` : ''})` : 'unknown (voxel axes shown as x, y, z)'}${m.spacing ? ` · ${m.spacing.map((v) => +v.toFixed(3)).join(' × ')} mm` : ''}`,
    ];
    $('levels').innerHTML = lines.filter(Boolean).join('<br>');
  }

  /** The level shown inside the current ROI box. */
  private displayedRoiLevel(): number {
    const tx = this.viewer?.textures;
    if (!tx || !this.manifest) return -1;
    const roi = this.state.roi ?? fullBox(this.manifest.dims);
    const rb = tx.roiBox;
    if (rb && tx.roiLevel < tx.contextLevel && boxContains(rb, roi)) return tx.roiLevel;
    return tx.contextLevel;
  }

  private setStatus(state: 'loading' | 'refining' | 'exact' | 'error'): void {
    const el = $('status');
    el.dataset['state'] = state;
  }

  /**
   * Hides the preview once the first frame is drawn (it fades out over it),
   * or as soon as it no longer shows what the view will: another dataset,
   * a mode or a turn it does not draw, an error.
   */
  private syncPreview(): void {
    const p = this.preview;
    if (!p || p.state === 'fading' || p.state === 'hidden') return;
    const s = this.state;
    if (
      this.viewer?.firstImageDrawn ||
      this.failed ||
      !previewFits(s) ||
      (s.dataset !== null && p.dataset !== null && s.dataset !== p.dataset)
    )
      p.hide();
  }

  /** The camera moved before the first frame: the preview shows another view. */
  private viewMoved(): void {
    this.preview?.hide();
  }

  /** Keeps #status current: state, level, bytes, fps. */
  updateStatus(): void {
    this.syncPreview();
    const el = $('status');
    const tx = this.viewer?.textures;
    let state: 'loading' | 'refining' | 'exact' | 'error';
    const r = this.req;
    if (this.failed) state = 'error';
    else if (!tx || !tx.hasContext || !this.manifest) state = 'loading';
    else {
      const p = this.progress;
      const inLevel = this.displayedRoiLevel();
      const targetIn = r ? Math.min(r.roiLevel, r.contextLevel) : 0;
      const exact =
        r !== null &&
        p !== null &&
        p.requestId === r.id &&
        p.done &&
        tx.contextLevel === r.contextLevel &&
        inLevel === targetIn;
      state = exact ? 'exact' : 'refining';
    }
    const level = this.manifest && tx?.hasContext ? this.displayedRoiLevel() : -1;
    const fps = this.viewer ? Math.round(this.viewer.fps * 10) / 10 : 0;
    el.dataset['state'] = state;
    el.dataset['level'] = level >= 0 ? String(level) : '';
    el.dataset['bytes'] = String(this.bytesReceived);
    el.dataset['fps'] = String(fps);
    el.dataset['fading'] = tx?.fading ? '1' : '0';
    el.dataset['frames'] = String(this.viewer?.frames ?? 0);
    el.dataset['preview'] = this.preview?.state ?? 'off';
    el.dataset['waiting'] = this.waiting ? `${this.waiting.what} ${this.waiting.status}` : '';
    el.dataset['retries'] = String(this.retries);
    el.dataset['decodeWorkers'] = String(this.progress?.decodeWorkers ?? 0);
    el.dataset['decodedByWorkers'] = String(this.progress?.decodedByWorkers ?? 0);
    el.dataset['aborted'] = String(this.abortedStreams);
    const la = this.lastAborted;
    el.dataset['lastAborted'] = la
      ? `${la.requestId}:${la.phase}:${la.received}/${la.total}:${la.signalAborted ? 'signal' : 'nosignal'}`
      : '';
    const text = [
      this.waiting ? `${state}, waiting for the server` : state,
      level >= 0 ? `level ${level}` : '',
      `${formatBytes(this.bytesReceived)} received`,
      fps > 0 ? `${fps.toFixed(1)} fps` : '',
      this.viewer && this.viewer.gpuFrameMs > 0 ? `${this.viewer.gpuFrameMs.toFixed(0)} ms/frame` : '',
      this.viewer
        ? `scale ${this.viewer.quality.toFixed(2)}${this.viewer.software ? ' (software GL)' : ''}`
        : '',
    ]
      .filter(Boolean)
      .join(' · ');
    if (text !== this.lastStatus) {
      el.textContent = text;
      this.lastStatus = text;
    }
  }

  // ---- notices -------------------------------------------------------------

  notice(text: string, error = false, timeoutMs = 0): void {
    const box = $('notices');
    const n = document.createElement('div');
    n.className = error ? 'notice error' : 'notice';
    n.setAttribute('role', error ? 'alert' : 'status');
    const span = document.createElement('span');
    span.textContent = text;
    const x = document.createElement('button');
    x.textContent = '×';
    x.setAttribute('aria-label', 'Dismiss');
    x.onclick = () => n.remove();
    n.append(span, x);
    box.appendChild(n);
    while (box.children.length > 5) box.firstElementChild?.remove();
    if (timeoutMs > 0) setTimeout(() => n.remove(), timeoutMs);
  }

  private fatal(text: string): void {
    this.failed = true;
    if (this.waiting) this.setWaiting(null);
    $('spinner').hidden = true;
    this.notice(text, true);
    this.setStatus('error');
    this.updateStatus();
  }

  // ---- gestures ------------------------------------------------------------

  private gestures(): GestureHandler {
    const v = this.viewer!;
    const canvasH = (): number => v.canvas.clientHeight;
    return {
      begin: (x, y, e): DragKind => {
        const s = this.state;
        if (s.mode === 'mpr') {
          const hit = v.mprPick(x, y);
          if (!hit) return 'none';
          if (e.button === 2 || e.ctrlKey || e.metaKey) return 'window';
          if (hit.view === 'oblique') return 'oblique';
          if (this.roiEdit || e.shiftKey) {
            this.roiDrawStart = hit.p;
            return 'roi-draw';
          }
          this.moveCursor(hit.p);
          return 'cursor';
        }
        if (e.ctrlKey || e.metaKey) return 'window';
        if (e.button === 2 || e.button === 1 || e.shiftKey) {
          if (this.roiEdit && e.shiftKey && this.pickRoiFace(x, y, true)) return 'roi';
          return 'pan';
        }
        if (this.roiEdit && this.pickRoiFace(x, y, false)) return 'roi';
        return 'rotate';
      },
      drag: (kind, x, y, dx, dy) => {
        v.interacting();
        switch (kind) {
          case 'rotate':
            v.orbit.rotate(dx, dy, canvasH());
            this.viewMoved();
            break;
          case 'pan':
            v.orbit.pan(dx, dy, canvasH(), v.camera.fov);
            this.viewMoved();
            break;
          case 'window': {
            const m = this.manifest;
            if (m && this.state.windowLevel) {
              this.state.windowLevel = dragWindow(this.state.windowLevel, dx, dy, m.valueRange);
              this.syncPanel();
            }
            break;
          }
          case 'roi':
            this.dragRoiFace(x, y, dx, dy);
            break;
          case 'cursor': {
            const hit = v.mprPick(x, y);
            if (hit) this.moveCursor(hit.p, hit.view);
            break;
          }
          case 'oblique': {
            const o = this.state.oblique;
            this.state.oblique = [o[0] + dx * 0.4, Math.max(-89, Math.min(89, o[1] - dy * 0.4))];
            this.syncPanel();
            break;
          }
          case 'roi-draw': {
            const hit = v.mprPick(x, y);
            if (hit && this.roiDrawStart) this.drawRoi(hit.view, this.roiDrawStart, hit.p);
            break;
          }
          case 'none':
            break;
        }
        v.requestRender();
      },
      end: () => {
        this.roiFace = null;
        this.roiDrawStart = null;
        this.scheduleUrl();
      },
      wheel: (x, y, delta) => {
        if (this.state.mode === 'mpr') {
          const hit = v.mprPick(x, y);
          if (hit) this.stepCursor(hit.view, delta > 0 ? -1 : 1);
          return;
        }
        v.interacting();
        v.orbit.zoom(Math.exp(delta * 0.0012));
        this.viewMoved();
        v.requestRender();
        this.scheduleUrl();
      },
      pinch: (scale, dx, dy) => {
        v.interacting();
        v.orbit.zoom(scale);
        v.orbit.pan(dx, dy, canvasH(), v.camera.fov);
        this.viewMoved();
        v.requestRender();
        this.scheduleUrl();
      },
      key: (e) => this.key(e),
    };
  }

  private key(e: KeyboardEvent): boolean {
    const v = this.viewer;
    if (!v) return false;
    const step = 18;
    const k = e.key;
    const h = v.canvas.clientHeight;
    if (k >= '1' && k <= '6') {
      this.setMode(RENDER_MODES[Number(k) - 1]!);
      return true;
    }
    if (this.state.mode === 'mpr' && (k === 'PageUp' || k === 'PageDown')) {
      this.stepCursor('axial', k === 'PageUp' ? 1 : -1);
      return true;
    }
    switch (k) {
      case 'ArrowLeft':
      case 'ArrowRight':
      case 'ArrowUp':
      case 'ArrowDown': {
        const dx = k === 'ArrowLeft' ? -step : k === 'ArrowRight' ? step : 0;
        const dy = k === 'ArrowUp' ? -step : k === 'ArrowDown' ? step : 0;
        if (e.shiftKey) v.orbit.pan(dx, dy, h, v.camera.fov);
        else v.orbit.rotate(dx, dy, h);
        break;
      }
      case '+':
      case '=':
        v.orbit.zoom(0.9);
        break;
      case '-':
      case '_':
        v.orbit.zoom(1 / 0.9);
        break;
      case ' ':
        this.toggleSpin();
        return true;
      case 'r':
      case 'R':
        this.resetView();
        return true;
      case 'b':
        this.state.transparency = this.state.transparency === 'binary' ? 'scalar' : 'binary';
        this.changed();
        return true;
      default:
        return false;
    }
    this.viewMoved();
    v.requestRender();
    this.scheduleUrl();
    return true;
  }

  // ---- MPR cursor and ROI drawing -------------------------------------------

  private cursorVec(): Vec3 {
    return this.renderParams()?.cursor ?? [0, 0, 0];
  }

  private moveCursor(p: THREE.Vector3, view?: string): void {
    const m = this.manifest;
    if (!m) return;
    const c = this.cursorVec();
    const n = [p.x, p.y, p.z].map((v, i) =>
      Math.max(0, Math.min(m.dims[i]! - 1, Math.floor(v * m.dims[i]!))),
    );
    // Keep the coordinate the view cannot change.
    const v = this.viewer;
    if (v && (view === 'axial' || view === 'coronal' || view === 'sagittal')) {
      const a = v.mpr[view].normalAxis;
      n[a] = c[a]!;
    }
    this.state.cursor = [n[0]!, n[1]!, n[2]!];
    this.changed();
  }

  private stepCursor(view: string, dir: number): void {
    const m = this.manifest;
    if (!m) return;
    const c: number[] = [...this.cursorVec()];
    const v = this.viewer;
    const a: number =
      v && (view === 'axial' || view === 'coronal' || view === 'sagittal') ? v.mpr[view].normalAxis : -1;
    if (a < 0) {
      const o = this.state.oblique;
      this.state.oblique = [o[0], Math.max(-89, Math.min(89, o[1] + dir * 2))];
    } else {
      c[a] = Math.max(0, Math.min(m.dims[a]! - 1, c[a]! + dir));
      this.state.cursor = [c[0]!, c[1]!, c[2]!];
    }
    this.changed();
  }

  private drawRoi(view: string, a: THREE.Vector3, b: THREE.Vector3): void {
    const m = this.manifest;
    const roi = this.state.roi;
    if (!m || !roi) return;
    const v = this.viewer;
    if (!v || !(view === 'axial' || view === 'coronal' || view === 'sagittal')) return;
    const axes = [v.mpr[view].rightAxis, v.mpr[view].upAxis];
    const nb = [...roi];
    for (const ax of axes) {
      const va = [a.x, a.y, a.z][ax]! * m.dims[ax]!;
      const vb = [b.x, b.y, b.z][ax]! * m.dims[ax]!;
      nb[ax] = Math.floor(Math.min(va, vb));
      nb[ax + 3] = Math.ceil(Math.max(va, vb));
    }
    this.setRoi(nb as unknown as Box);
  }

  // ---- 3-D ROI editing -----------------------------------------------------

  private roiWorldBox(): THREE.Box3 | null {
    const v = this.viewer;
    const m = this.manifest;
    const r = this.state.roi;
    if (!v || !m || !r) return null;
    const d = m.dims;
    const lo = v.toWorld(new THREE.Vector3(r[0] / d[0], r[1] / d[1], r[2] / d[2]));
    const hi = v.toWorld(new THREE.Vector3(r[3] / d[0], r[4] / d[1], r[5] / d[2]));
    return new THREE.Box3(lo.clone().min(hi), lo.clone().max(hi));
  }

  private pickRoiFace(x: number, y: number, move: boolean): boolean {
    const v = this.viewer!;
    const m = this.manifest;
    const box = this.roiWorldBox();
    const r = this.state.roi;
    if (!box || !m || !r) return false;
    const ndc = new THREE.Vector2((x / v.canvas.clientWidth) * 2 - 1, -(y / v.canvas.clientHeight) * 2 + 1);
    const ray = new THREE.Raycaster();
    ray.setFromCamera(ndc, v.camera);
    const hit = ray.ray.intersectBox(box, new THREE.Vector3());
    if (!hit) return false;
    // The face nearest the hit, in the volume's own axes (it may be turned over).
    const p = v.toVolume(hit);
    let best = { axis: 0, side: 0 as 0 | 1, d: Infinity };
    for (let a = 0; a < 3; a++) {
      const span = v.extent.getComponent(a);
      const lo = Math.abs(p.getComponent(a) - r[a]! / m.dims[a]!) * span;
      const hi = Math.abs(p.getComponent(a) - r[a + 3]! / m.dims[a]!) * span;
      if (lo < best.d) best = { axis: a, side: 0, d: lo };
      if (hi < best.d) best = { axis: a, side: 1, d: hi };
    }
    this.roiFace = { axis: best.axis, side: best.side, move, box: [...r] };
    return true;
  }

  private dragRoiFace(_x: number, _y: number, dx: number, dy: number): void {
    const v = this.viewer!;
    const m = this.manifest;
    const f = this.roiFace;
    const r = this.state.roi;
    if (!m || !f || !r) return;
    // Screen direction of the face's axis (the volume's axis, through its transform).
    const d = m.dims;
    const cl = new THREE.Vector3(
      (r[0] + r[3]) / 2 / d[0],
      (r[1] + r[4]) / 2 / d[1],
      (r[2] + r[5]) / 2 / d[2],
    );
    const p0 = v.toWorld(cl).project(v.camera);
    const p1 = v.toWorld(cl.clone().setComponent(f.axis, cl.getComponent(f.axis) + 0.5)).project(v.camera);
    const sx = ((p1.x - p0.x) * v.canvas.clientWidth) / 2;
    const sy = (-(p1.y - p0.y) * v.canvas.clientHeight) / 2;
    const len2 = sx * sx + sy * sy;
    if (len2 < 1) return;
    // Pixels along the axis to voxels (0.5 in normalised units = half the volume).
    const t = (dx * sx + dy * sy) / len2;
    const voxels = t * 0.5 * m.dims[f.axis]!;
    // The box is kept fractional while dragging so slow motion adds up.
    const nb = f.box;
    if (f.move) {
      const w = nb[f.axis + 3]! - nb[f.axis]!;
      const lo = Math.max(0, Math.min(m.dims[f.axis]! - w, nb[f.axis]! + voxels));
      nb[f.axis] = lo;
      nb[f.axis + 3] = lo + w;
    } else {
      const i = f.axis + f.side * 3;
      nb[i] = Math.max(0, Math.min(m.dims[f.axis]!, nb[i]! + voxels));
    }
    const clamped = clampBox(nb as unknown as Box, m.dims);
    if (clamped.some((val, i) => val !== r[i])) this.setRoi(clamped);
  }
}

export type { CameraState };
