/**
 * A colour test volume for the real suite: a NIfTI-1 RGB24 file (datatype
 * 128, which volstream reads as rgba8 with alpha 255) of four coloured balls
 * (red, green, blue, yellow) in black, written into a temporary repository.
 */
import { mkdtempSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';

export const COLOUR_DIMS: readonly [number, number, number] = [80, 72, 64];

/** Ball centres (fractions of the extent), radii (voxels) and colours. */
const BALLS: ReadonlyArray<{ c: [number, number, number]; r: number; rgb: [number, number, number] }> = [
  { c: [0.3, 0.35, 0.35], r: 14, rgb: [235, 50, 40] },
  { c: [0.7, 0.35, 0.5], r: 13, rgb: [50, 215, 70] },
  { c: [0.35, 0.7, 0.6], r: 13, rgb: [70, 110, 255] },
  { c: [0.68, 0.68, 0.68], r: 11, rgb: [245, 215, 40] },
];

/** The RGB24 NIfTI-1 bytes (uncompressed; no qform/sform: orientation unknown). */
export function colourNifti(): Buffer {
  const [nx, ny, nz] = COLOUR_DIMS;
  const h = Buffer.alloc(352);
  h.writeInt32LE(348, 0);
  const dim = [3, nx, ny, nz, 1, 1, 1, 1];
  dim.forEach((d, i) => h.writeInt16LE(d, 40 + 2 * i));
  h.writeInt16LE(128, 70); // DT_RGB24
  h.writeInt16LE(24, 72); // bitpix
  [1, 1, 1, 1, 1, 1, 1, 1].forEach((p, i) => h.writeFloatLE(p, 76 + 4 * i));
  h.writeFloatLE(352, 108); // vox_offset
  h.writeFloatLE(1, 112); // scl_slope
  h.write('n+1\0', 344, 'latin1');
  const data = Buffer.alloc(nx * ny * nz * 3);
  for (let z = 0; z < nz; z++) {
    for (let y = 0; y < ny; y++) {
      for (let x = 0; x < nx; x++) {
        const i = 3 * (x + nx * (y + ny * z));
        for (const b of BALLS) {
          const dx = x - b.c[0] * nx;
          const dy = y - b.c[1] * ny;
          const dz = z - b.c[2] * nz;
          const d = Math.sqrt(dx * dx + dy * dy + dz * dz);
          if (d <= b.r) {
            // A little shading toward the rim, so surfaces have gradients.
            const k = 0.75 + 0.25 * (1 - d / b.r);
            data[i] = Math.round(b.rgb[0] * k);
            data[i + 1] = Math.round(b.rgb[1] * k);
            data[i + 2] = Math.round(b.rgb[2] * k);
            break;
          }
        }
      }
    }
  }
  return Buffer.concat([h, data]);
}

/** A temporary repository holding `colour_balls_rgb24.nii`; returns its folder. */
export function writeColourRepo(): string {
  const dir = mkdtempSync(join(tmpdir(), 'volstream-e2e-colour-'));
  writeFileSync(join(dir, 'colour_balls_rgb24.nii'), colourNifti());
  return dir;
}

/** Fraction of pixels that are clearly coloured (channels far apart) and how many of each hue. */
export function colourfulness(rgba: Uint8Array | Buffer): {
  fraction: number;
  red: number;
  green: number;
  blue: number;
} {
  let n = 0;
  let red = 0;
  let green = 0;
  let blue = 0;
  const px = rgba.length / 4;
  for (let i = 0; i < px; i++) {
    const r = rgba[i * 4]!;
    const g = rgba[i * 4 + 1]!;
    const b = rgba[i * 4 + 2]!;
    const hi = Math.max(r, g, b);
    const lo = Math.min(r, g, b);
    if (hi - lo < 60 || hi < 60) continue;
    n++;
    if (r === hi && r - Math.max(g, b) > 40) red++;
    else if (g === hi && g - Math.max(r, b) > 40) green++;
    else if (b === hi && b - Math.max(r, g) > 40) blue++;
  }
  return { fraction: n / px, red: red / px, green: green / px, blue: blue / px };
}

/** NIfTI datatype codes and value ranges of the integer types added in issue 05. */
const SCALAR_TYPES = [
  { name: 'i8', code: 256, bytes: 1, lo: -100, hi: 120 },
  { name: 'u32', code: 768, bytes: 4, lo: 3_000_000_000, hi: 3_000_400_000 },
  { name: 'i32', code: 8, bytes: 4, lo: -2_000_000_000, hi: -1_999_000_000 },
] as const;

/** A scalar NIfTI-1 of one ball (value `hi` at its centre, falling to `lo` outside). */
function scalarNifti(code: number, bytes: number, lo: number, hi: number): Buffer {
  const [nx, ny, nz] = [48, 40, 36];
  const h = Buffer.alloc(352);
  h.writeInt32LE(348, 0);
  [3, nx, ny, nz, 1, 1, 1, 1].forEach((d, i) => h.writeInt16LE(d, 40 + 2 * i));
  h.writeInt16LE(code, 70);
  h.writeInt16LE(bytes * 8, 72);
  [1, 1, 1, 1, 1, 1, 1, 1].forEach((p, i) => h.writeFloatLE(p, 76 + 4 * i));
  h.writeFloatLE(352, 108);
  h.writeFloatLE(1, 112);
  h.write('n+1\0', 344, 'latin1');
  const data = Buffer.alloc(nx * ny * nz * bytes);
  for (let z = 0; z < nz; z++) {
    for (let y = 0; y < ny; y++) {
      for (let x = 0; x < nx; x++) {
        const d = Math.hypot(x - nx / 2, y - ny / 2, z - nz / 2) / 14;
        const v = Math.round(lo + (hi - lo) * Math.max(0, 1 - d));
        const o = bytes * (x + nx * (y + ny * z));
        if (code === 256) data.writeInt8(v, o);
        else if (code === 768) data.writeUInt32LE(v, o);
        else data.writeInt32LE(v, o);
      }
    }
  }
  return Buffer.concat([h, data]);
}

/** A temporary repository with one ball volume per type (`ball_<type>.nii`). */
export function writeScalarTypesRepo(): { dir: string; types: readonly string[] } {
  const dir = mkdtempSync(join(tmpdir(), 'volstream-e2e-types-'));
  for (const t of SCALAR_TYPES)
    writeFileSync(join(dir, `ball_${t.name}.nii`), scalarNifti(t.code, t.bytes, t.lo, t.hi));
  return { dir, types: SCALAR_TYPES.map((t) => t.name) };
}

/** Fractions of the pixels that are bright (all channels >= 150) and dark (all < 40). */
export function brightness(rgba: Uint8Array | Buffer): { bright: number; dark: number } {
  let bright = 0;
  let dark = 0;
  const px = rgba.length / 4;
  for (let i = 0; i < px; i++) {
    const r = rgba[i * 4]!;
    const g = rgba[i * 4 + 1]!;
    const b = rgba[i * 4 + 2]!;
    if (r >= 150 && g >= 150 && b >= 150) bright++;
    else if (r < 40 && g < 40 && b < 40) dark++;
  }
  return { bright: bright / px, dark: dark / px };
}
