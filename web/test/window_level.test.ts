import { describe, expect, it } from 'vitest';
import { fromHalf, toHalf } from '../src/base/half_float';
import {
  applyWindow,
  detectModality,
  dragWindow,
  histogramQuantile,
  parseWindowLevel,
  valueToTexture,
  windowInTextureUnits,
} from '../src/base/window_level';

describe('window/level', () => {
  it('maps values through the window', () => {
    const wl = { width: 400, center: 40 };
    expect(applyWindow(-160, wl)).toBe(0);
    expect(applyWindow(40, wl)).toBe(0.5);
    expect(applyWindow(240, wl)).toBe(1);
    expect(applyWindow(1000, wl)).toBe(1);
  });

  it('expresses the window in texture units', () => {
    const [lo, hi] = windowInTextureUnits({ width: 400, center: 40 }, [-1024, 3071]);
    expect(lo).toBeCloseTo((-160 + 1024) / 4095);
    expect(hi).toBeCloseTo((240 + 1024) / 4095);
    expect(valueToTexture(3071, [-1024, 3071])).toBe(1);
  });

  it('finds histogram quantiles', () => {
    const h = new Array<number>(256).fill(0);
    h[10] = 50;
    h[200] = 50;
    expect(histogramQuantile(h, [0, 256], 0.25)).toBeCloseTo(10.5, 1);
    expect(histogramQuantile(h, [0, 256], 0.75)).toBeCloseTo(200.5, 1);
  });

  it('drags width and level', () => {
    const w = dragWindow({ width: 100, center: 50 }, 50, -50, [0, 500]);
    expect(w.width).toBe(150);
    expect(w.center).toBe(100);
    expect(dragWindow({ width: 1, center: 0 }, -1e6, 0, [0, 500]).width).toBeGreaterThan(0);
  });

  it('parses W,L and detects CT', () => {
    expect(parseWindowLevel('400,40')).toEqual({ width: 400, center: 40 });
    expect(parseWindowLevel('-1,40')).toBeNull();
    expect(parseWindowLevel('400,')).toBeNull();
    expect(detectModality({ modality: null, voxel: 'i16', valueRange: [-1024, 3071] })).toBe('ct');
    expect(detectModality({ modality: 'MR', voxel: 'u16', valueRange: [0, 900] })).toBe('mr');
    expect(detectModality({ modality: null, voxel: 'u8', valueRange: [0, 255] })).toBe('generic');
    expect(detectModality({ modality: 'CT', voxel: 'u8', valueRange: [0, 255] })).toBe('generic');
    expect(detectModality({ modality: 'CT', voxel: 'i16', valueRange: [-1024, 2000] })).toBe('ct');
  });

  it('half floats round-trip and round to nearest', () => {
    for (const v of [0, 1, 0.5, 0.333, 1e-5, 65504, -2.5]) {
      expect(fromHalf(toHalf(v))).toBeCloseTo(v, v > 1000 ? -2 : 3);
    }
    expect(toHalf(1)).toBe(0x3c00);
    expect(toHalf(Infinity)).toBe(0x7c00);
    for (let i = 0; i <= 4096; i++) {
      const v = i / 4096;
      expect(Math.abs(fromHalf(toHalf(v)) - v)).toBeLessThanOrEqual(2 ** -12);
    }
  });
});

describe('default display window', () => {
  it('ignores a dominant background bin', async () => {
    const { defaultDisplayWindow } = await import('../src/base/window_level');
    const h = new Array<number>(256).fill(10);
    h[0] = 100000;
    const w = defaultDisplayWindow('generic', h, [0, 256]);
    expect(w.center - w.width / 2).toBeGreaterThan(1);
    expect(defaultDisplayWindow('ct', h, [-1024, 3071])).toEqual({ width: 1600, center: 300 });
  });
});

describe('defaults from the histogram', () => {
  it("Otsu's threshold splits two classes, leaving out the background bin", async () => {
    const { otsuThreshold } = await import('../src/base/window_level');
    // Background spike at 0, tissue around 1000, bone around 2000 (bins of 16 over 0..4096).
    const h = new Array<number>(256).fill(0);
    h[0] = 1_000_000;
    for (let i = 60; i < 68; i++) h[i] = 5000;
    for (let i = 120; i < 128; i++) h[i] = 1000;
    const t = otsuThreshold(h, [0, 4096]);
    expect(t).toBeGreaterThanOrEqual(68 * 16);
    expect(t).toBeLessThan(120 * 16);
    // Flat or empty histograms give the middle of the range.
    expect(otsuThreshold([], [0, 10])).toBe(5);
    expect(otsuThreshold([0, 0, 0], [0, 30])).toBe(15);
  });

  it('reads a modality from a name only as a whole word', async () => {
    const { modalityHint } = await import('../src/base/window_level');
    expect(modalityHint('ct_chest_lidc2_vtkjs_256x256x133_uint8.nii.gz')).toBe('ct');
    expect(modalityHint('Head CT angio')).toBe('ct');
    expect(modalityHint('brain-MRI-T1.nii')).toBe('mr');
    expect(modalityHint('sub-01_T2w')).toBe('mr');
    expect(modalityHint('abstract_volume')).toBeNull();
    expect(modalityHint('octopus')).toBeNull();
    expect(modalityHint(null)).toBeNull();
  });

  it('sets the X-ray exposure from the mean windowed value', async () => {
    const { meanWindowed, xrayGain } = await import('../src/base/window_level');
    const wl = { width: 256, center: 128 };
    const sparse = new Array<number>(256).fill(0);
    sparse[0] = 900;
    sparse[255] = 100;
    expect(meanWindowed(sparse, [0, 256], wl)).toBeCloseTo(0.1, 2);
    const dense = new Array<number>(256).fill(1);
    expect(meanWindowed(dense, [0, 256], wl)).toBeCloseTo(0.5, 2);
    // Sparser data gets more exposure; the response 1 - exp(-gain * mean) is the same for both.
    const gs = xrayGain(sparse, [0, 256], wl);
    const gd = xrayGain(dense, [0, 256], wl);
    expect(gs).toBeGreaterThan(gd);
    expect(gs * meanWindowed(sparse, [0, 256], wl)).toBeCloseTo(gd * meanWindowed(dense, [0, 256], wl), 2);
    expect(xrayGain(new Array<number>(256).fill(0), [0, 256], wl)).toBeGreaterThan(0);
  });
});
