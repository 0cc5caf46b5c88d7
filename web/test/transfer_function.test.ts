import { describe, expect, it } from 'vitest';
import {
  buildLut,
  defaultPreset,
  evaluate,
  formatPoints,
  parsePoints,
  PRESET_IDS,
  PRESETS,
  presetWindow,
} from '../src/base/transfer_function';

describe('transfer functions', () => {
  it('builds a 256-entry RGBA table by linear interpolation', () => {
    const lut = buildLut([
      { x: 0, r: 0, g: 0, b: 0, a: 0 },
      { x: 1, r: 1, g: 0.5, b: 0, a: 1 },
    ]);
    expect(lut).toHaveLength(1024);
    expect(Array.from(lut.slice(0, 4))).toEqual([0, 0, 0, 0]);
    expect(Array.from(lut.slice(1020))).toEqual([255, 128, 0, 255]);
    expect(lut[128 * 4 + 3]).toBe(128);
  });

  it('is constant beyond the end points and sorts points', () => {
    const pts = [
      { x: 0.8, r: 1, g: 1, b: 1, a: 1 },
      { x: 0.2, r: 0, g: 0, b: 0, a: 0.5 },
    ];
    const lut = buildLut(pts);
    expect(lut[3]).toBe(128);
    expect(lut[1023]).toBe(255);
    expect(evaluate([pts[1]!, pts[0]!], 0.5).a).toBeCloseTo(0.75);
  });

  it('every preset is monotone in x and starts transparent', () => {
    for (const id of PRESET_IDS) {
      const p = PRESETS[id];
      for (let i = 1; i < p.points.length; i++) expect(p.points[i]!.x).toBeGreaterThan(p.points[i - 1]!.x);
      if (id !== 'grey') expect(p.points[0]!.a).toBe(0);
    }
  });

  it('uses HU windows for CT and histogram quantiles otherwise', () => {
    const hist = new Array<number>(256).fill(1);
    expect(presetWindow(PRESETS['ct-soft'], 'ct', hist, [-1024, 3071])).toEqual({ width: 600, center: 60 });
    const w = presetWindow(PRESETS.mr, 'mr', hist, [0, 256]);
    expect(w.center - w.width / 2).toBeCloseTo(0.05 * 256, 0);
    expect(w.center + w.width / 2).toBeCloseTo(0.995 * 256, 0);
    expect(defaultPreset('ct')).toBe('ct-bone');
    expect(defaultPreset('mr')).toBe('mr');
    // Data not in HU: the name decides (CT bone over the histogram's quantiles), else grey.
    expect(defaultPreset('generic', 'ct')).toBe('ct-bone');
    expect(defaultPreset('generic', 'mr')).toBe('mr');
    expect(defaultPreset('generic')).toBe('grey');
  });

  it('round-trips points through the URL form', () => {
    const pts = PRESETS['ct-bone'].points;
    const back = parsePoints(formatPoints(pts))!;
    expect(back).toHaveLength(pts.length);
    back.forEach((p, i) => {
      expect(p.x).toBeCloseTo(pts[i]!.x, 3);
      expect(p.a).toBeCloseTo(pts[i]!.a, 3);
      expect(p.r).toBeCloseTo(pts[i]!.r, 2);
    });
    expect(parsePoints('0:000000:0')).toBeNull();
    expect(parsePoints('0:zz0000:0~1:ffffff:1')).toBeNull();
  });
});
