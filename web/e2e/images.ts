/** PNG comparison for the e2e screenshots (pngjs + pixelmatch). */
import { existsSync, readFileSync, writeFileSync } from 'node:fs';
import pixelmatch from 'pixelmatch';
import { PNG } from 'pngjs';

export interface ImageStats {
  readonly mean: number;
  readonly std: number;
  /** Fraction of pixels differing from the background colour. */
  readonly coverage: number;
}

export function decode(buf: Buffer): PNG {
  return PNG.sync.read(buf);
}

export function stats(img: PNG): ImageStats {
  const d = img.data;
  const n = img.width * img.height;
  let s = 0;
  let s2 = 0;
  let cov = 0;
  const bg = [d[0]!, d[1]!, d[2]!];
  for (let i = 0; i < n; i++) {
    const l = (d[i * 4]! + d[i * 4 + 1]! + d[i * 4 + 2]!) / 3;
    s += l;
    s2 += l * l;
    if (
      Math.abs(d[i * 4]! - bg[0]!) + Math.abs(d[i * 4 + 1]! - bg[1]!) + Math.abs(d[i * 4 + 2]! - bg[2]!) >
      24
    )
      cov++;
  }
  const mean = s / n;
  return { mean, std: Math.sqrt(Math.max(0, s2 / n - mean * mean)), coverage: cov / n };
}

/** Mean absolute difference per channel (0..255) of two same-size images. */
export function meanAbsDiff(a: PNG, b: PNG): number {
  if (a.width !== b.width || a.height !== b.height) return 255;
  let s = 0;
  for (let i = 0; i < a.data.length; i += 4) {
    s +=
      Math.abs(a.data[i]! - b.data[i]!) +
      Math.abs(a.data[i + 1]! - b.data[i + 1]!) +
      Math.abs(a.data[i + 2]! - b.data[i + 2]!);
  }
  return s / ((a.data.length / 4) * 3);
}

/**
 * Mean absolute difference over the pixels where either image is not its
 * background (the top-left pixel's colour): how different the content is.
 */
export function foregroundDiff(a: PNG, b: PNG): number {
  if (a.width !== b.width || a.height !== b.height) return 255;
  const fg = (d: Buffer, i: number): boolean =>
    Math.abs(d[i]! - d[0]!) + Math.abs(d[i + 1]! - d[1]!) + Math.abs(d[i + 2]! - d[2]!) > 24;
  let s = 0;
  let n = 0;
  for (let i = 0; i < a.data.length; i += 4) {
    if (!fg(a.data, i) && !fg(b.data, i)) continue;
    s +=
      Math.abs(a.data[i]! - b.data[i]!) +
      Math.abs(a.data[i + 1]! - b.data[i + 1]!) +
      Math.abs(a.data[i + 2]! - b.data[i + 2]!);
    n += 3;
  }
  return n > 0 ? s / n : 0;
}

/** Fraction of pixels that differ beyond pixelmatch's perceptual threshold. */
export function diffFraction(a: PNG, b: PNG, threshold = 0.12): number {
  if (a.width !== b.width || a.height !== b.height) return 1;
  const n = pixelmatch(a.data, b.data, null, a.width, a.height, { threshold });
  return n / (a.width * a.height);
}

/**
 * Compares with the committed baseline; writes it when missing or when
 * UPDATE_BASELINES=1. Returns the differing fraction (0 for a new baseline).
 */
export function compareBaseline(
  path: string,
  png: Buffer,
  threshold = 0.12,
): { fraction: number; created: boolean } {
  if (!existsSync(path) || process.env['UPDATE_BASELINES'] === '1') {
    writeFileSync(path, png);
    return { fraction: 0, created: true };
  }
  return { fraction: diffFraction(decode(readFileSync(path)), decode(png), threshold), created: false };
}

/**
 * How alike a server preview (RGBA, transparent outside the volume) and a
 * viewport screenshot are, with the preview placed as the page places it
 * (the viewport's height, horizontally centred): Pearson's correlation of
 * the luminance of `cell`-pixel squares. `mirror` flips the preview first
 * (left-right or upside down), for a baseline of a wrong orientation.
 */
export function previewCorrelation(
  preview: PNG,
  shot: PNG,
  mirror: 'none' | 'x' | 'y' = 'none',
  cell = 16,
): number {
  const k = preview.height / shot.height;
  const x0 = (shot.width - preview.width / k) / 2;
  const lumA = (x: number, y: number): number => {
    let px = Math.floor((x - x0) * k);
    let py = Math.floor(y * k);
    if (px < 0 || px >= preview.width || py < 0 || py >= preview.height) return 0;
    if (mirror === 'x') px = preview.width - 1 - px;
    if (mirror === 'y') py = preview.height - 1 - py;
    const i = (py * preview.width + px) * 4;
    const d = preview.data;
    return ((d[i]! + d[i + 1]! + d[i + 2]!) / 3) * (d[i + 3]! / 255);
  };
  const lumB = (x: number, y: number): number => {
    const i = (y * shot.width + x) * 4;
    return (shot.data[i]! + shot.data[i + 1]! + shot.data[i + 2]!) / 3;
  };
  const a: number[] = [];
  const b: number[] = [];
  for (let cy = 0; cy + cell <= shot.height; cy += cell) {
    for (let cx = 0; cx + cell <= shot.width; cx += cell) {
      let sa = 0;
      let sb = 0;
      for (let y = cy; y < cy + cell; y += 2) {
        for (let x = cx; x < cx + cell; x += 2) {
          sa += lumA(x, y);
          sb += lumB(x, y);
        }
      }
      a.push(sa);
      b.push(sb);
    }
  }
  const mean = (v: number[]): number => v.reduce((s, x) => s + x, 0) / v.length;
  const ma = mean(a);
  const mb = mean(b);
  let sab = 0;
  let saa = 0;
  let sbb = 0;
  for (let i = 0; i < a.length; i++) {
    sab += (a[i]! - ma) * (b[i]! - mb);
    saa += (a[i]! - ma) ** 2;
    sbb += (b[i]! - mb) ** 2;
  }
  return saa > 0 && sbb > 0 ? sab / Math.sqrt(saa * sbb) : 0;
}
