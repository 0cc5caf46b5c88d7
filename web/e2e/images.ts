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
