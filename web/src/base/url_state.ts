/**
 * The shareable view state in the URL, e.g.
 * `/?dataset=ID&mode=slices&transparency=binary&threshold=90&roi=X0,Y0,Z0,X1,Y1,Z1`.
 *
 * Parsing never throws: parameters the page does not know are ignored, and a
 * bad value falls back to its default with a notice the page shows. Values
 * that depend on the dataset (the ROI against its extent) are checked later,
 * by the page, once the manifest is in.
 */
import { formatBox, parseBox } from './roi';
import type { ControlPoint, PresetId } from './transfer_function';
import { formatPoints, isPresetId, parsePoints } from './transfer_function';
import type { Box, RenderMode, Transparency } from './types';
import { RENDER_MODES, TRANSPARENCIES } from './types';
import type { WindowLevel } from './window_level';
import { formatWindowLevel, parseWindowLevel } from './window_level';

/** Orbit camera: orientation quaternion, distance and target (volume units). */
export interface CameraState {
  readonly quaternion: readonly [number, number, number, number];
  /** Distance from the target in units of the volume's largest extent. */
  readonly distance: number;
  /** Target in normalised volume coordinates (-0.5..0.5 spans the box). */
  readonly target: readonly [number, number, number];
}

export interface ViewState {
  readonly dataset: string | null;
  readonly mode: RenderMode;
  readonly transparency: Transparency;
  /** Scalar transparency: opacity of every slice, 0..1. */
  readonly opacity: number;
  /** Threshold in the dataset's value units (binary transparency, iso). */
  readonly threshold: number | null;
  readonly tf: PresetId | null;
  readonly tfPoints: readonly ControlPoint[] | null;
  readonly windowLevel: WindowLevel | null;
  readonly roi: Box | null;
  readonly camera: CameraState | null;
  readonly spin: boolean;
  /**
   * Turn the volume over for display (180° about x: head and feet, front and
   * back swap; no mirroring), for data stored head first along +z whatever
   * its header says.
   */
  readonly flip: boolean;
  /** Gradient lighting in the slices and ray-cast modes. */
  readonly shade: boolean;
  /** MPR crosshair in level-0 voxels. */
  readonly cursor: readonly [number, number, number] | null;
  /** MPR oblique plane: yaw and pitch of its normal, degrees. */
  readonly oblique: readonly [number, number];
  /** Seed of the ray jitter; fixed seeds give reproducible images. */
  readonly seed: number;
  /** Where the data comes from: the API base URL (default same origin). */
  readonly api: string | null;
  /** The datasets' access token (`volstream serve --tokens`), sent with every request. */
  readonly token: string | null;
  /** URL of the decoder ES module (default: the bundled WASM decoder). */
  readonly decoder: string | null;
  /** Caps MAX_3D_TEXTURE_SIZE below the device's (testing the multi-resolution path). */
  readonly maxTexture: number | null;
  /** Texture memory budget per layer in MiB (default: from the device). */
  readonly budget: number | null;
  /** Fixed render scale (0.1..2); null adapts to the measured frame time. */
  readonly quality: number | null;
}

export const DEFAULT_STATE: ViewState = {
  dataset: null,
  mode: 'raycast',
  transparency: 'scalar',
  opacity: 0.15,
  threshold: null,
  tf: null,
  tfPoints: null,
  windowLevel: null,
  roi: null,
  camera: null,
  spin: false,
  flip: false,
  shade: true,
  cursor: null,
  oblique: [30, 20],
  seed: 1,
  api: null,
  token: null,
  decoder: null,
  maxTexture: null,
  budget: null,
  quality: null,
};

export interface ParsedState {
  readonly state: ViewState;
  /** One line per bad value, for the page to show. */
  readonly notices: string[];
}

function numbers(s: string, n: number): number[] | null {
  const p = s.split(',');
  if (p.length !== n || p.some((x) => x.trim() === '')) return null;
  const v = p.map(Number);
  return v.every(Number.isFinite) ? v : null;
}

function parseCamera(s: string): CameraState | null {
  const v = numbers(s, 8);
  if (!v) return null;
  const [qx, qy, qz, qw, d, tx, ty, tz] = v as [
    number,
    number,
    number,
    number,
    number,
    number,
    number,
    number,
  ];
  const len = Math.hypot(qx, qy, qz, qw);
  if (len < 1e-6 || d <= 0 || d > 100) return null;
  return {
    quaternion: [qx / len, qy / len, qz / len, qw / len],
    distance: d,
    target: [tx, ty, tz],
  };
}

/** The `camera=` value: qx,qy,qz,qw,distance,tx,ty,tz, to 4 decimals (also the preview's). */
export function formatCamera(c: CameraState): string {
  const r = (v: number): number => Math.round(v * 10000) / 10000;
  return [...c.quaternion, c.distance, ...c.target].map(r).join(',');
}

/** Reads the view state from a query string (with or without '?'). */
export function parseUrlState(search: string): ParsedState {
  const q = new URLSearchParams(search);
  const notices: string[] = [];
  const bad = (name: string, value: string, why: string): void => {
    notices.push(`Ignored ${name}=${value.slice(0, 60)}: ${why}; using the default.`);
  };
  const s: { -readonly [K in keyof ViewState]: ViewState[K] } = { ...DEFAULT_STATE };
  const get = (k: string): string | null => {
    const v = q.get(k);
    return v === null ? null : v.trim();
  };

  const dataset = get('dataset');
  if (dataset !== null && dataset !== '') s.dataset = dataset;

  const mode = get('mode');
  if (mode !== null) {
    if ((RENDER_MODES as readonly string[]).includes(mode)) s.mode = mode as RenderMode;
    else bad('mode', mode, `expected one of ${RENDER_MODES.join(', ')}`);
  }
  const tr = get('transparency');
  if (tr !== null) {
    if ((TRANSPARENCIES as readonly string[]).includes(tr)) s.transparency = tr as Transparency;
    else bad('transparency', tr, 'expected scalar or binary');
  }
  const op = get('opacity');
  if (op !== null) {
    const v = Number(op);
    if (op !== '' && Number.isFinite(v) && v >= 0 && v <= 1) s.opacity = v;
    else bad('opacity', op, 'expected a number from 0 to 1');
  }
  const th = get('threshold');
  if (th !== null) {
    const v = Number(th);
    if (th !== '' && Number.isFinite(v)) s.threshold = v;
    else bad('threshold', th, 'expected a number');
  }
  const tf = get('tf');
  if (tf !== null) {
    if (isPresetId(tf)) s.tf = tf;
    else bad('tf', tf, 'unknown transfer-function preset');
  }
  const tfp = get('tfpts');
  if (tfp !== null) {
    const p = parsePoints(tfp);
    if (p) s.tfPoints = p;
    else bad('tfpts', tfp, 'expected x:rrggbb:a points joined by ~');
  }
  const wl = get('wl');
  if (wl !== null) {
    const v = parseWindowLevel(wl);
    if (v) s.windowLevel = v;
    else bad('wl', wl, 'expected WIDTH,CENTER with WIDTH > 0');
  }
  const roi = get('roi');
  if (roi !== null) {
    const b = parseBox(roi);
    if (b && b[0] < b[3] && b[1] < b[4] && b[2] < b[5]) s.roi = b;
    else bad('roi', roi, 'expected X0,Y0,Z0,X1,Y1,Z1 with each start below its end');
  }
  const cam = get('camera');
  if (cam !== null) {
    const c = parseCamera(cam);
    if (c) s.camera = c;
    else bad('camera', cam, 'expected qx,qy,qz,qw,distance,tx,ty,tz');
  }
  const spin = get('spin');
  if (spin !== null) {
    if (spin === '1' || spin === 'true') s.spin = true;
    else if (spin === '0' || spin === 'false') s.spin = false;
    else bad('spin', spin, 'expected 0 or 1');
  }
  const flip = get('flip');
  if (flip !== null) {
    if (flip === '1' || flip === 'true') s.flip = true;
    else if (flip === '0' || flip === 'false') s.flip = false;
    else bad('flip', flip, 'expected 0 or 1');
  }
  const shade = get('shade');
  if (shade !== null) {
    if (shade === '1' || shade === 'true') s.shade = true;
    else if (shade === '0' || shade === 'false') s.shade = false;
    else bad('shade', shade, 'expected 0 or 1');
  }
  const cursor = get('cursor');
  if (cursor !== null) {
    const v = numbers(cursor, 3);
    if (v && v.every((x) => Number.isInteger(x) && x >= 0)) s.cursor = [v[0]!, v[1]!, v[2]!];
    else bad('cursor', cursor, 'expected X,Y,Z voxel indices');
  }
  const ob = get('oblique');
  if (ob !== null) {
    const v = numbers(ob, 2);
    if (v) s.oblique = [v[0]!, v[1]!];
    else bad('oblique', ob, 'expected YAW,PITCH in degrees');
  }
  const seed = get('seed');
  if (seed !== null) {
    const v = Number(seed);
    if (seed !== '' && Number.isInteger(v) && v >= 0) s.seed = v;
    else bad('seed', seed, 'expected a non-negative integer');
  }
  const api = get('api');
  if (api !== null && api !== '') s.api = api;
  const token = get('token');
  if (token !== null && token !== '') s.token = token;
  const dec = get('decoder');
  if (dec !== null && dec !== '') s.decoder = dec;
  const mt = get('maxtex');
  if (mt !== null) {
    const v = Number(mt);
    if (mt !== '' && Number.isInteger(v) && v >= 8) s.maxTexture = v;
    else bad('maxtex', mt, 'expected an integer >= 8');
  }
  const bu = get('budget');
  if (bu !== null) {
    const v = Number(bu);
    if (bu !== '' && Number.isFinite(v) && v > 0) s.budget = v;
    else bad('budget', bu, 'expected a positive number of MiB');
  }
  const ql = get('quality');
  if (ql !== null) {
    const v = Number(ql);
    if (ql !== '' && Number.isFinite(v) && v >= 0.1 && v <= 2) s.quality = v;
    else bad('quality', ql, 'expected a render scale from 0.1 to 2');
  }
  return { state: s, notices };
}

/** Writes the state as a query string (no '?'); defaults are left out. */
export function formatUrlState(s: ViewState): string {
  const q = new URLSearchParams();
  const d = DEFAULT_STATE;
  if (s.dataset !== null) q.set('dataset', s.dataset);
  q.set('mode', s.mode);
  if (s.mode === 'slices' || s.transparency !== d.transparency) q.set('transparency', s.transparency);
  if (s.opacity !== d.opacity) q.set('opacity', String(Math.round(s.opacity * 1000) / 1000));
  if (s.threshold !== null) q.set('threshold', String(Math.round(s.threshold * 1000) / 1000));
  if (s.tf !== null) q.set('tf', s.tf);
  if (s.tfPoints !== null) q.set('tfpts', formatPoints(s.tfPoints));
  if (s.windowLevel !== null) q.set('wl', formatWindowLevel(s.windowLevel));
  if (s.roi !== null) q.set('roi', formatBox(s.roi));
  if (s.camera !== null) q.set('camera', formatCamera(s.camera));
  if (s.spin) q.set('spin', '1');
  if (s.flip) q.set('flip', '1');
  if (s.shade !== d.shade) q.set('shade', s.shade ? '1' : '0');
  if (s.cursor !== null) q.set('cursor', s.cursor.join(','));
  if (s.oblique[0] !== d.oblique[0] || s.oblique[1] !== d.oblique[1]) {
    q.set('oblique', s.oblique.map((v) => Math.round(v * 10) / 10).join(','));
  }
  if (s.seed !== d.seed) q.set('seed', String(s.seed));
  if (s.api !== null) q.set('api', s.api);
  if (s.token !== null) q.set('token', s.token);
  if (s.decoder !== null) q.set('decoder', s.decoder);
  if (s.maxTexture !== null) q.set('maxtex', String(s.maxTexture));
  if (s.budget !== null) q.set('budget', String(s.budget));
  if (s.quality !== null) q.set('quality', String(s.quality));
  // URLSearchParams encodes ',' and ':'; keep links readable.
  return q.toString().replace(/%2C/gi, ',').replace(/%3A/gi, ':').replace(/%7E/gi, '~');
}
