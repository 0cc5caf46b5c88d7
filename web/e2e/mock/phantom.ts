/**
 * MOCK DATA (tests and e2e only): a synthetic CT head phantom in Hounsfield
 * units, evaluated at any point, so any level of any box can be generated
 * without storing a volume. Never part of the shipped page.
 */
import type { Vec3, VoxelType } from '../../src/base/types';

function hash3(x: number, y: number, z: number): number {
  let h = Math.imul(x | 0, 374761393) ^ Math.imul(y | 0, 668265263) ^ Math.imul(z | 0, 2147483647);
  h = Math.imul(h ^ (h >>> 13), 1274126177);
  return ((h ^ (h >>> 16)) >>> 0) / 4294967296;
}

function ell(
  x: number,
  y: number,
  z: number,
  cx: number,
  cy: number,
  cz: number,
  rx: number,
  ry: number,
  rz: number,
): number {
  const a = (x - cx) / rx;
  const b = (y - cy) / ry;
  const c = (z - cz) / rz;
  return a * a + b * b + c * c;
}

/** 1 inside, 0 outside, a linear ramp one `edge` wide across the surface e = 1 of mean radius r. */
function soft(e: number, r: number, edge: number): number {
  const d = (Math.sqrt(e) - 1) * r;
  return Math.min(1, Math.max(0, 0.5 - d / edge));
}

const mix = (a: number, b: number, t: number): number => a + (b - a) * t;

/**
 * HU at normalised position (u, v, w) in [-1, 1]^3: x left-right, y
 * anterior (-) to posterior (+), z feet (-) to head (+). Boundaries are
 * ramps `edge` wide (about one voxel), like a scanner's partial-volume edges.
 */
export function headHU(u: number, v: number, w: number, edge = 0.012): number {
  let hu = -1000;
  // Neck: soft tissue with a vertebra behind and the trachea in front.
  const neckTop = Math.min(1, Math.max(0, 0.5 - (w + 0.5) / edge));
  if (neckTop > 0) {
    const neck = soft((u / 0.42) ** 2 + ((v - 0.05) / 0.4) ** 2, 0.41, edge) * neckTop;
    hu = mix(hu, 45, neck);
    const vert = (u / 0.12) ** 2 + ((v - 0.22) / 0.11) ** 2;
    hu = mix(hu, 1100, soft(vert, 0.115, edge) * neckTop);
    hu = mix(hu, 350, soft(vert / 0.55, 0.085, edge) * neckTop);
    hu = mix(hu, -950, soft((u / 0.07) ** 2 + ((v + 0.18) / 0.07) ** 2, 0.07, edge) * neckTop);
  }
  const head = ell(u, v, w, 0, 0, 0.08, 0.74, 0.88, 0.84);
  if (head > 1.4 && w > -0.5) return hu;
  const inHead = soft(head, 0.82, edge);
  hu = mix(hu, -90, inHead); // fat under the skin
  hu = mix(hu, 40, soft(head / 0.94, 0.8, edge)); // tissue
  // Nose.
  const noseE = (u / 0.09) ** 2 + ((w + 0.12) / 0.16) ** 2 + ((v + 0.86) / 0.12) ** 2;
  hu = mix(hu, 20, soft(noseE, 0.12, edge));
  // Face bones below the skull: maxilla and jaw as a shell, the sinus air inside.
  const jaw = ell(u, v, w, 0, -0.25, -0.42, 0.5, 0.55, 0.16);
  const jawShell = soft(jaw, 0.4, edge) * (1 - soft(jaw / 0.62, 0.32, edge)) * (v < 0.15 ? 1 : 0);
  hu = mix(hu, 1250, jawShell);
  hu = mix(hu, -980, soft(ell(u, v, w, 0, -0.45, -0.22, 0.32, 0.2, 0.1), 0.2, edge));
  // Skull: a shell with diploe, open at the orbits and the foramen magnum.
  const outer = ell(u, v, w, 0, 0.03, 0.1, 0.67, 0.8, 0.76);
  const inner = ell(u, v, w, 0, 0.03, 0.1, 0.6, 0.72, 0.68);
  const diploeE = ell(u, v, w, 0, 0.03, 0.1, 0.635, 0.76, 0.72);
  const orbit = Math.min(
    ell(u, v, w, -0.3, -0.66, -0.05, 0.21, 0.25, 0.21),
    ell(u, v, w, 0.3, -0.66, -0.05, 0.21, 0.25, 0.21),
  );
  const foramen = (u / 0.12) ** 2 + ((v - 0.2) / 0.14) ** 2;
  const holes = Math.max(soft(orbit, 0.22, edge), soft(foramen, 0.13, edge) * (w < -0.35 ? 1 : 0));
  const shell = soft(outer, 0.74, edge) * (1 - soft(inner, 0.66, edge)) * (1 - holes);
  // Cortical bone density varies over the skull; the diploe between is lighter.
  const cortex = 1250 + 260 * Math.sin(u * 7 + 1) * Math.sin(v * 5) * Math.cos(w * 6 - 0.5);
  const diploe = Math.abs(Math.sqrt(diploeE) - 1) < 0.018 ? 620 : cortex;
  hu = mix(hu, diploe, shell);
  // Eyes with lenses.
  for (const x0 of [-0.3, 0.3]) {
    const eye = ell(u, v, w, x0, -0.66, -0.05, 0.15, 0.15, 0.15);
    hu = mix(hu, 10, soft(eye, 0.15, edge));
    hu = mix(hu, 120, soft(ell(u, v, w, x0, -0.79, -0.05, 0.06, 0.025, 0.06), 0.05, edge));
  }
  // Brain.
  const brain = soft(inner, 0.66, edge);
  if (brain > 0) {
    const gyri = 4 * Math.sin(u * 38) * Math.sin(v * 31) * Math.sin(w * 35);
    let b = 40 + gyri;
    b = mix(b, 28 + gyri * 0.5, soft(ell(u, v, w, 0, 0.03, 0.12, 0.46, 0.58, 0.52), 0.52, edge * 2));
    for (const x0 of [-0.1, 0.1])
      b = mix(b, 6, soft(ell(u, v, w, x0, 0.05, 0.18, 0.07, 0.3, 0.14), 0.15, edge));
    // A calcified lesion: a dense rim around a brighter core.
    const tumor = ell(u, v, w, 0.28, 0.12, 0.3, 0.13, 0.13, 0.13);
    b = mix(b, 420, soft(tumor, 0.13, edge));
    b = mix(b, 75, soft(tumor / 0.72, 0.11, edge));
    hu = mix(hu, b, brain);
  }
  return hu;
}

export interface Phantom {
  readonly dims: Vec3;
  readonly voxel: VoxelType;
  /** Level-0 voxel value at integer position. */
  voxelAt(x: number, y: number, z: number): number;
}

/** The head phantom on a grid of `dims`, as i16 HU or u8 (HU mapped to 0..255). */
export function headPhantom(dims: Vec3, voxel: VoxelType): Phantom {
  const [nx, ny, nz] = dims;
  // About 2.5 voxels, in normalised units: a scanner-like blur.
  const edge = (2 / Math.min(nx, ny, nz)) * 2.5;
  return {
    dims,
    voxel,
    voxelAt(x, y, z) {
      const hu = headHU(((x + 0.5) / nx) * 2 - 1, ((y + 0.5) / ny) * 2 - 1, ((z + 0.5) / nz) * 2 - 1, edge);
      const noisy = hu + (hash3(x, y, z) - 0.5) * (hu < -900 ? 6 : 16);
      if (voxel === 'u8') return Math.max(0, Math.min(255, Math.round(((noisy + 1000) / 2400) * 255)));
      return Math.max(-1024, Math.min(3071, Math.round(noisy)));
    },
  };
}

/**
 * The level-k sample over the 2^k cell at (x, y, z) of level k: the mean of
 * up to 8 level-0 voxels spread over the cell (an approximation of the Haar
 * low band, good enough for a mock).
 */
export function phantomAtLevel(p: Phantom, level: number, x: number, y: number, z: number): number {
  if (level === 0) return p.voxelAt(x, y, z);
  const f = 2 ** level;
  const q = f / 4;
  let s = 0;
  let n = 0;
  for (let dz = 0; dz < 2; dz++) {
    for (let dy = 0; dy < 2; dy++) {
      for (let dx = 0; dx < 2; dx++) {
        const X = Math.min(p.dims[0] - 1, Math.floor(x * f + q + dx * 2 * q));
        const Y = Math.min(p.dims[1] - 1, Math.floor(y * f + q + dy * 2 * q));
        const Z = Math.min(p.dims[2] - 1, Math.floor(z * f + q + dz * 2 * q));
        s += p.voxelAt(X, Y, Z);
        n++;
      }
    }
  }
  return Math.floor(s / n);
}
