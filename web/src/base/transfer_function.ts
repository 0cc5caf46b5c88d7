/**
 * Transfer functions: colour and opacity per value (the per-voxel
 * transparency the paper asked for). Control points sit on the window
 * coordinate x in [0, 1] (x = 0 at the window's low edge, 1 at its high
 * edge), so a preset is a window/level plus a curve. `buildLut` samples the
 * curve into the 256-entry RGBA table the shaders read.
 */
import type { Modality, WindowLevel } from './window_level';
import { fullRangeWindow, histogramQuantile } from './window_level';

export interface ControlPoint {
  /** Position in window coordinates, 0..1. */
  readonly x: number;
  /** Colour, 0..1 each. */
  readonly r: number;
  readonly g: number;
  readonly b: number;
  /** Opacity, 0..1. */
  readonly a: number;
}

export type PresetId = 'ct-bone' | 'ct-soft' | 'ct-lung' | 'ct-skin' | 'mr' | 'grey';

export const PRESET_IDS: readonly PresetId[] = ['ct-bone', 'ct-soft', 'ct-lung', 'ct-skin', 'mr', 'grey'];

export interface Preset {
  readonly id: PresetId;
  readonly label: string;
  /** Window in HU, used for CT data. */
  readonly hu: WindowLevel | null;
  /** Window as quantiles of the histogram [lo, hi], used otherwise. */
  readonly quantiles: readonly [number, number];
  readonly points: readonly ControlPoint[];
}

function cp(x: number, hex: string, a: number): ControlPoint {
  const n = parseInt(hex, 16);
  return { x, r: ((n >> 16) & 255) / 255, g: ((n >> 8) & 255) / 255, b: (n & 255) / 255, a };
}

export const PRESETS: Readonly<Record<PresetId, Preset>> = {
  'ct-bone': {
    id: 'ct-bone',
    label: 'CT bone',
    hu: { width: 1800, center: 700 },
    quantiles: [0.75, 1],
    points: [
      cp(0, '000000', 0),
      cp(0.07, '000000', 0),
      cp(0.1, 'b86a58', 0.035),
      cp(0.14, 'b86a58', 0.02),
      cp(0.22, '8c3a1e', 0),
      cp(0.3, 'c9733f', 0.12),
      cp(0.48, 'e8d3a8', 0.55),
      cp(0.7, 'f6efe0', 0.85),
      cp(1, 'ffffff', 0.95),
    ],
  },
  'ct-soft': {
    id: 'ct-soft',
    label: 'CT soft tissue',
    hu: { width: 600, center: 60 },
    quantiles: [0.25, 0.85],
    points: [
      cp(0, '000000', 0),
      cp(0.25, '3d0c0c', 0),
      cp(0.42, 'b0413e', 0.1),
      cp(0.55, 'd97a5b', 0.25),
      cp(0.8, 'f0c8a0', 0.55),
      cp(1, 'ffffff', 0.9),
    ],
  },
  'ct-lung': {
    id: 'ct-lung',
    label: 'CT lung',
    hu: { width: 1500, center: -500 },
    quantiles: [0.02, 0.5],
    points: [
      cp(0, '000000', 0),
      cp(0.12, '1d3557', 0),
      cp(0.22, '5fa8d3', 0.08),
      cp(0.35, 'cae9ff', 0.18),
      cp(0.5, 'f1faee', 0),
      cp(0.75, 'e8a87c', 0.25),
      cp(1, 'ffffff', 0.9),
    ],
  },
  'ct-skin': {
    id: 'ct-skin',
    label: 'CT skin',
    hu: { width: 1000, center: -200 },
    quantiles: [0.1, 0.6],
    points: [
      cp(0, '000000', 0),
      cp(0.22, '6b3a2a', 0),
      cp(0.3, 'd9a07a', 0.6),
      cp(0.55, 'f1c9a5', 0.85),
      cp(1, 'fff3e6', 1),
    ],
  },
  mr: {
    id: 'mr',
    label: 'MR',
    hu: null,
    quantiles: [0.05, 0.995],
    points: [
      cp(0, '000000', 0),
      cp(0.2, '30204a', 0),
      cp(0.4, '8a5a9e', 0.08),
      cp(0.65, 'e2b07a', 0.35),
      cp(1, 'fff8e8', 0.8),
    ],
  },
  grey: {
    id: 'grey',
    label: 'Greyscale ramp',
    hu: null,
    quantiles: [0, 1],
    points: [cp(0, '000000', 0), cp(1, 'ffffff', 1)],
  },
};

export function isPresetId(s: string): s is PresetId {
  return (PRESET_IDS as readonly string[]).includes(s);
}

/**
 * The preset a dataset opens with: by modality, else by what its name says
 * ("ct" in the name: CT bone over the histogram's quantiles), else grey.
 */
export function defaultPreset(modality: Modality, hint: 'ct' | 'mr' | null = null): PresetId {
  if (modality === 'ct') return 'ct-bone';
  if (modality === 'mr') return 'mr';
  return hint === 'ct' ? 'ct-bone' : hint === 'mr' ? 'mr' : 'grey';
}

/** The window a preset implies for a dataset. */
export function presetWindow(
  p: Preset,
  modality: Modality,
  histogram: readonly number[],
  valueRange: readonly [number, number],
): WindowLevel {
  if (modality === 'ct' && p.hu) return p.hu;
  if (p.quantiles[0] <= 0 && p.quantiles[1] >= 1) return fullRangeWindow(valueRange);
  const lo = histogramQuantile(histogram, valueRange, p.quantiles[0]);
  const hi = histogramQuantile(histogram, valueRange, p.quantiles[1]);
  const w = Math.max(hi - lo, (valueRange[1] - valueRange[0]) / 100, 1e-6);
  return { width: w, center: lo + w / 2 };
}

/** Points sorted by x, clamped to [0, 1]; at least one point. */
export function normalisePoints(points: readonly ControlPoint[]): ControlPoint[] {
  const c = (v: number): number => Math.min(1, Math.max(0, Number.isFinite(v) ? v : 0));
  const out = points.map((p) => ({ x: c(p.x), r: c(p.r), g: c(p.g), b: c(p.b), a: c(p.a) }));
  out.sort((a, b) => a.x - b.x);
  return out.length > 0 ? out : [cp(0, '000000', 0), cp(1, 'ffffff', 1)];
}

/** Evaluates the piecewise-linear curve at x (constant beyond the ends). */
export function evaluate(points: readonly ControlPoint[], x: number): ControlPoint {
  const first = points[0]!;
  const last = points[points.length - 1]!;
  if (x <= first.x) return { ...first, x };
  if (x >= last.x) return { ...last, x };
  for (let i = 1; i < points.length; i++) {
    const p1 = points[i]!;
    if (x <= p1.x) {
      const p0 = points[i - 1]!;
      const t = p1.x > p0.x ? (x - p0.x) / (p1.x - p0.x) : 1;
      return {
        x,
        r: p0.r + (p1.r - p0.r) * t,
        g: p0.g + (p1.g - p0.g) * t,
        b: p0.b + (p1.b - p0.b) * t,
        a: p0.a + (p1.a - p0.a) * t,
      };
    }
  }
  return { ...last, x };
}

/** A 256-entry RGBA8 table: entry i is the curve at x = i / 255. */
export function buildLut(points: readonly ControlPoint[]): Uint8Array {
  const pts = normalisePoints(points);
  const lut = new Uint8Array(256 * 4);
  for (let i = 0; i < 256; i++) {
    const p = evaluate(pts, i / 255);
    lut[i * 4] = Math.round(p.r * 255);
    lut[i * 4 + 1] = Math.round(p.g * 255);
    lut[i * 4 + 2] = Math.round(p.b * 255);
    lut[i * 4 + 3] = Math.round(p.a * 255);
  }
  return lut;
}

/** Compact text form for the URL: x:rrggbb:a joined by '~'. */
export function formatPoints(points: readonly ControlPoint[]): string {
  const h = (v: number): string =>
    Math.round(v * 255)
      .toString(16)
      .padStart(2, '0');
  const r3 = (v: number): string => String(Math.round(v * 1000) / 1000);
  return points.map((p) => `${r3(p.x)}:${h(p.r)}${h(p.g)}${h(p.b)}:${r3(p.a)}`).join('~');
}

export function parsePoints(s: string): ControlPoint[] | null {
  const out: ControlPoint[] = [];
  for (const part of s.split('~')) {
    const m = /^([0-9.]+):([0-9a-fA-F]{6}):([0-9.]+)$/.exec(part);
    if (!m) return null;
    const x = Number(m[1]);
    const a = Number(m[3]);
    if (!(x >= 0 && x <= 1 && a >= 0 && a <= 1)) return null;
    out.push(cp(x, m[2]!, a));
  }
  return out.length >= 2 ? normalisePoints(out) : null;
}
