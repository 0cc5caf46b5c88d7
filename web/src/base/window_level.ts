/**
 * Window/level in the dataset's value units (Hounsfield units for CT), and
 * their mapping onto normalised texture values.
 */
import type { Manifest } from './types';

export interface WindowLevel {
  /** Window width, > 0. */
  readonly width: number;
  /** Window centre (the "level"). */
  readonly center: number;
}

/** Values as the page sees them: CT in HU, anything else relative. */
export type Modality = 'ct' | 'mr' | 'generic';

export function detectModality(m: Pick<Manifest, 'modality' | 'voxel' | 'valueRange'>): Modality {
  const hint = (m.modality ?? '').toLowerCase();
  // HU windows only make sense for values in HU (negative air).
  if (hint === 'ct' && m.valueRange[0] < -500) return 'ct';
  if (hint === 'mr' || hint === 'mri') return 'mr';
  // CT in HU: signed 16- or 32-bit values reaching down to air.
  if ((m.voxel === 'i16' || m.voxel === 'i32') && m.valueRange[0] <= -900 && m.valueRange[1] >= 200)
    return 'ct';
  return 'generic';
}

/**
 * What a dataset's name says it is, for defaults only (NIfTI and raw files
 * carry no modality): "ct" or "mr" as a word of the name (ct_chest.nii,
 * head-MRI-T1), else null.
 */
export function modalityHint(name: string | null | undefined): 'ct' | 'mr' | null {
  const words = (name ?? '').toLowerCase().split(/[^a-z0-9]+/);
  if (words.includes('ct') || words.includes('cta')) return 'ct';
  if (words.some((w) => ['mr', 'mri', 't1', 't2', 't1w', 't2w', 'flair'].includes(w))) return 'mr';
  return null;
}

/**
 * Otsu's threshold of a histogram (the value that best splits it into two
 * classes), leaving out a background bin that holds most voxels: on CT the
 * skin (air against tissue) or, when the skin is windowed away, dense
 * tissue against soft; used as the default iso / alpha-test threshold.
 */
export function otsuThreshold(histogram: readonly number[], valueRange: readonly [number, number]): number {
  const h = withoutBackground(histogram);
  const [lo, hi] = valueRange;
  const total = h.reduce((a, b) => a + b, 0);
  if (total <= 0 || h.length < 2) return lo + 0.5 * (hi - lo);
  let sumAll = 0;
  for (let i = 0; i < h.length; i++) sumAll += i * h[i]!;
  let wb = 0;
  let sb = 0;
  let best = -1;
  let bestT = Math.floor(h.length / 2);
  for (let t = 0; t < h.length - 1; t++) {
    wb += h[t]!;
    sb += t * h[t]!;
    const wf = total - wb;
    if (wb === 0) continue;
    if (wf === 0) break;
    const d = sb / wb - (sumAll - sb) / wf;
    const v = wb * wf * d * d;
    if (v > best) {
      best = v;
      bestT = t;
    }
  }
  // The upper edge of the last bin of the lower class.
  return lo + ((bestT + 1) / h.length) * (hi - lo);
}

/** The histogram with a first bin that holds over 30 % of voxels (air, padding) emptied. */
function withoutBackground(histogram: readonly number[]): readonly number[] {
  const total = histogram.reduce((a, b) => a + b, 0);
  return histogram.length > 1 && histogram[0]! > 0.3 * total ? [0, ...histogram.slice(1)] : histogram;
}

/** The window as [low, high] value bounds. */
export function windowBounds(wl: WindowLevel): [number, number] {
  return [wl.center - wl.width / 2, wl.center + wl.width / 2];
}

/** Maps a value through the window to [0, 1] (clamped). */
export function applyWindow(v: number, wl: WindowLevel): number {
  const [lo] = windowBounds(wl);
  return Math.min(1, Math.max(0, (v - lo) / wl.width));
}

/**
 * The window expressed in normalised texture units, given the value range
 * the texture was normalised with (texel t stands for min + t * (max - min)).
 */
export function windowInTextureUnits(
  wl: WindowLevel,
  valueRange: readonly [number, number],
): [number, number] {
  const span = valueRange[1] - valueRange[0] || 1;
  const [lo, hi] = windowBounds(wl);
  return [(lo - valueRange[0]) / span, (hi - valueRange[0]) / span];
}

/** A value in texture units. */
export function valueToTexture(v: number, valueRange: readonly [number, number]): number {
  const span = valueRange[1] - valueRange[0] || 1;
  return (v - valueRange[0]) / span;
}

/** The value at a histogram quantile q in [0, 1] (bins span the value range). */
export function histogramQuantile(
  histogram: readonly number[],
  valueRange: readonly [number, number],
  q: number,
): number {
  const total = histogram.reduce((a, b) => a + b, 0);
  const [lo, hi] = valueRange;
  if (total <= 0 || histogram.length === 0) return lo + q * (hi - lo);
  const target = q * total;
  let acc = 0;
  for (let i = 0; i < histogram.length; i++) {
    const c = histogram[i]!;
    if (acc + c >= target) {
      const frac = c > 0 ? (target - acc) / c : 0;
      return lo + ((i + frac) / histogram.length) * (hi - lo);
    }
    acc += c;
  }
  return hi;
}

/** A full-range window. */
export function fullRangeWindow(valueRange: readonly [number, number]): WindowLevel {
  const w = Math.max(1e-6, valueRange[1] - valueRange[0]);
  return { width: w, center: valueRange[0] + w / 2 };
}

/**
 * Drag adjustment as in PACS viewers: horizontal motion changes the width,
 * vertical the level, scaled to the value range.
 */
export function dragWindow(
  wl: WindowLevel,
  dx: number,
  dy: number,
  valueRange: readonly [number, number],
): WindowLevel {
  const span = Math.max(1e-6, valueRange[1] - valueRange[0]);
  const k = span / 500;
  return { width: Math.max(span / 1000, wl.width + dx * k), center: wl.center - dy * k };
}

export function parseWindowLevel(s: string): WindowLevel | null {
  const p = s.split(',');
  if (p.length !== 2) return null;
  const w = Number(p[0]);
  const c = Number(p[1]);
  if (!Number.isFinite(w) || !Number.isFinite(c) || w <= 0 || p.some((x) => x.trim() === '')) {
    return null;
  }
  return { width: w, center: c };
}

export function formatWindowLevel(wl: WindowLevel): string {
  return `${round(wl.width)},${round(wl.center)}`;
}

function round(v: number): number {
  return Math.round(v * 1000) / 1000;
}

/**
 * The display window a dataset opens with (slices, MIP, X-ray, MPR): for CT
 * a wide window that shows soft tissue grey and bone white; otherwise the
 * 1st to 99.5th percentile of the histogram.
 */
export function defaultDisplayWindow(
  modality: Modality,
  histogram: readonly number[],
  valueRange: readonly [number, number],
): WindowLevel {
  if (modality === 'ct') return { width: 1600, center: 300 };
  // A background bin holding most voxels (air, padding) would pull the
  // window down to it: leave it out.
  const h = withoutBackground(histogram);
  const lo = histogramQuantile(h, valueRange, 0.01);
  const hi = histogramQuantile(h, valueRange, 0.995);
  const w = Math.max(hi - lo, (valueRange[1] - valueRange[0]) / 100, 1e-6);
  return { width: w, center: lo + w / 2 };
}

/** Mean of the windowed value (0..1) over the whole volume, from its histogram. */
export function meanWindowed(
  histogram: readonly number[],
  valueRange: readonly [number, number],
  wl: WindowLevel,
): number {
  const total = histogram.reduce((a, b) => a + b, 0);
  if (total <= 0 || histogram.length === 0) return 0.5;
  const [lo, hi] = valueRange;
  let s = 0;
  for (let i = 0; i < histogram.length; i++) {
    const v = lo + ((i + 0.5) / histogram.length) * (hi - lo);
    s += histogram[i]! * applyWindow(v, wl);
  }
  return s / total;
}

/**
 * The simulated X-ray's exposure for a window: the film response
 * 1 - exp(-gain * mean) puts a ray of the volume's mean density at about
 * 30 % grey (dense paths brighter), whatever the data's sparsity.
 */
export function xrayGain(
  histogram: readonly number[],
  valueRange: readonly [number, number],
  wl: WindowLevel,
): number {
  const m = meanWindowed(histogram, valueRange, wl);
  return Math.min(60, Math.max(0.5, 0.35 / Math.max(m, 1e-3)));
}
