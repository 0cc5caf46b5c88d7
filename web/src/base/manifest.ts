/**
 * Validation of the server's JSON (`GET /api/datasets`, `GET
 * /api/datasets/{id}`). Errors name the property path, like neuroglancer's
 * JSON verifiers, so a bad server answer is reported in the page precisely.
 */
import type { DatasetSummary, Manifest, Orientation, PacketInfo, Vec3, VoxelType } from './types';
import { VOXEL_TYPES } from './types';
import { levelDims } from './roi';

export class ManifestError extends Error {
  constructor(path: string, message: string) {
    super(`${path}: ${message}`);
    this.name = 'ManifestError';
  }
}

type Json = unknown;

function obj(v: Json, path: string): Record<string, Json> {
  if (typeof v !== 'object' || v === null || Array.isArray(v)) {
    throw new ManifestError(path, `expected an object, got ${JSON.stringify(v)?.slice(0, 40)}`);
  }
  return v as Record<string, Json>;
}

function num(v: Json, path: string): number {
  if (typeof v !== 'number' || !Number.isFinite(v)) {
    throw new ManifestError(path, `expected a number, got ${JSON.stringify(v)?.slice(0, 40)}`);
  }
  return v;
}

function int(v: Json, path: string, min = 0): number {
  const n = num(v, path);
  if (!Number.isInteger(n) || n < min) {
    throw new ManifestError(path, `expected an integer >= ${min}, got ${n}`);
  }
  return n;
}

function str(v: Json, path: string): string {
  if (typeof v !== 'string') throw new ManifestError(path, `expected a string`);
  return v;
}

function vec3(v: Json, path: string, min: number, integer: boolean): Vec3 {
  // The store writes dims as {"x":..,"y":..,"z":..}; the list as [x, y, z].
  if (typeof v === 'object' && v !== null && !Array.isArray(v)) {
    const o = v as Record<string, Json>;
    v = [o['x'], o['y'], o['z']];
  }
  if (!Array.isArray(v) || v.length !== 3) {
    throw new ManifestError(path, 'expected an array of three numbers');
  }
  const f = integer ? (x: Json, p: string) => int(x, p, min) : (x: Json, p: string) => num(x, p);
  return [f(v[0], `${path}[0]`), f(v[1], `${path}[1]`), f(v[2], `${path}[2]`)];
}

function voxel(v: Json, path: string): VoxelType {
  const s = str(v, path);
  if (!(VOXEL_TYPES as readonly string[]).includes(s)) {
    throw new ManifestError(path, `unknown voxel type ${JSON.stringify(s)}`);
  }
  return s as VoxelType;
}

function spacing(v: Json, path: string): Vec3 | null {
  if (v === null || v === undefined) return null;
  const s = vec3(v, path, 0, false);
  return s.every((x) => x > 0) ? s : null;
}

function origin(v: Json, path: string): Vec3 | null {
  if (v === null || v === undefined) return null;
  return vec3(v, path, 0, false);
}

/**
 * `orientation: {"space": "ras"|"lps", "directions": [[x,y,z] x3]}`; absent
 * or null: unknown. Directions must be finite, non-zero and not coplanar.
 */
export function parseOrientation(v: Json, path = 'manifest.orientation'): Orientation | null {
  if (v === null || v === undefined) return null;
  const o = obj(v, path);
  const space = str(o['space'], `${path}.space`).toLowerCase();
  if (space !== 'ras' && space !== 'lps') {
    throw new ManifestError(`${path}.space`, `expected "ras" or "lps", got ${JSON.stringify(space)}`);
  }
  const d = o['directions'];
  if (!Array.isArray(d) || d.length !== 3) {
    throw new ManifestError(`${path}.directions`, 'expected three [x, y, z] vectors');
  }
  const dirs = d.map((e: Json, i: number) => vec3(e, `${path}.directions[${i}]`, 0, false)) as [
    Vec3,
    Vec3,
    Vec3,
  ];
  const [a, b, c] = dirs;
  const det =
    a[0] * (b[1] * c[2] - b[2] * c[1]) -
    a[1] * (b[0] * c[2] - b[2] * c[0]) +
    a[2] * (b[0] * c[1] - b[1] * c[0]);
  const norms = dirs.map((x) => Math.hypot(x[0], x[1], x[2]));
  if (norms.some((n) => n < 1e-9) || Math.abs(det) < 1e-6 * norms[0]! * norms[1]! * norms[2]!) {
    throw new ManifestError(`${path}.directions`, 'the axes are degenerate (zero or coplanar)');
  }
  return { space, directions: dirs };
}

export function parseDatasetList(v: Json): DatasetSummary[] {
  if (!Array.isArray(v)) throw new ManifestError('datasets', 'expected an array');
  return v.map((e, i) => {
    const p = `datasets[${i}]`;
    const o = obj(e, p);
    const opt = <T>(x: Json, f: (x: Json, path: string) => T, path: string): T | null =>
      x === null || x === undefined ? null : f(x, path);
    return {
      id: str(o['id'], `${p}.id`),
      name: typeof o['name'] === 'string' ? o['name'] : str(o['id'], `${p}.id`),
      status: typeof o['status'] === 'string' ? o['status'] : 'ready',
      progress: typeof o['progress'] === 'number' ? o['progress'] : 1,
      dims: opt(o['dims'], (x, q) => vec3(x, q, 1, true), `${p}.dims`),
      voxel: opt(o['voxel'], voxel, `${p}.voxel`),
      spacing: spacing(o['spacing'], `${p}.spacing`),
      originalBytes: typeof o['original_bytes'] === 'number' ? o['original_bytes'] : 0,
      compressedBytes: typeof o['compressed_bytes'] === 'number' ? o['compressed_bytes'] : 0,
      error: typeof o['error'] === 'string' ? o['error'] : null,
    };
  });
}

/** Parses manifest text, keeping it for the decoder. */
export function parseManifestText(text: string, id: string): Manifest {
  let v: Json;
  try {
    v = JSON.parse(text);
  } catch {
    throw new ManifestError('manifest', 'is not JSON');
  }
  return parseManifest(v, id, text);
}

/**
 * The packet index of a store from its packets' lengths (docs/codec.md
 * section 6): the coarse bricks, then the detail bricks of levels L down
 * to 1, bricks in raster order (x fastest), laid back to back from offset
 * 0. The count is checked against the geometry before anything is listed.
 */
export function packetIndex(
  dims: Vec3,
  levels: number,
  brick: number,
  coarseSplit: boolean,
  lengths: readonly number[],
): PacketInfo[] {
  const grid = (k: number): Vec3 => {
    const d = levelDims(dims, k);
    return [Math.ceil(d[0] / brick), Math.ceil(d[1] / brick), Math.ceil(d[2] / brick)];
  };
  const count = (g: Vec3): number => g[0] * g[1] * g[2];
  const coarseGrid: Vec3 = coarseSplit ? grid(levels) : [1, 1, 1];
  let expected = count(coarseGrid);
  for (let k = levels; k >= 1; k--) expected += count(grid(k));
  if (expected !== lengths.length) {
    throw new ManifestError(
      'manifest.packet_lengths',
      `${lengths.length} entries, the geometry has ${expected} packets`,
    );
  }
  const out: PacketInfo[] = [];
  let offset = 0;
  const push = (level: number, kind: 'coarse' | 'detail', g: Vec3): void => {
    for (let z = 0; z < g[2]; z++)
      for (let y = 0; y < g[1]; y++)
        for (let x = 0; x < g[0]; x++) {
          const length = lengths[out.length]!;
          out.push({ level, kind, brick: [x, y, z], offset, length });
          offset += length;
        }
  };
  push(levels, 'coarse', coarseGrid);
  for (let k = levels; k >= 1; k--) push(k, 'detail', grid(k));
  return out;
}

export function parseManifest(v: Json, id: string, text?: string): Manifest {
  const o = obj(v, 'manifest');
  const dims = vec3(o['dims'], 'manifest.dims', 1, true);
  const levels = int(o['levels'], 'manifest.levels', 0);
  const brick = int(o['brick'], 'manifest.brick', 1);
  const vr = o['value_range'];
  if (!Array.isArray(vr) || vr.length !== 2) {
    throw new ManifestError('manifest.value_range', 'expected [min, max]');
  }
  const valueRange: [number, number] = [
    num(vr[0], 'manifest.value_range[0]'),
    num(vr[1], 'manifest.value_range[1]'),
  ];
  // Either 256 counts over value_range, or the store's {min, max, counts}.
  let hist: number[] = [];
  let histogramRange: [number, number] = valueRange;
  const h = o['histogram'];
  if (Array.isArray(h)) {
    hist = h.map((c: Json, i: number) => num(c, `manifest.histogram[${i}]`));
  } else if (typeof h === 'object' && h !== null) {
    const ho = h as Record<string, Json>;
    const counts = ho['counts'];
    if (Array.isArray(counts))
      hist = counts.map((c: Json, i: number) => num(c, `manifest.histogram.counts[${i}]`));
    if (typeof ho['min'] === 'number' && typeof ho['max'] === 'number' && ho['max'] >= ho['min']) {
      histogramRange = [ho['min'], ho['max'] === ho['min'] ? ho['min'] + 1 : ho['max']];
    }
  }
  const rawLengths = o['packet_lengths'];
  if (!Array.isArray(rawLengths)) throw new ManifestError('manifest.packet_lengths', 'expected an array');
  const lengths = rawLengths.map((e: Json, i: number) => int(e, `manifest.packet_lengths[${i}]`, 0));
  const coarseSplit = o['coarse_split'] === true;
  const packets = packetIndex(dims, levels, brick, coarseSplit, lengths);
  return {
    id,
    name: typeof o['name'] === 'string' ? o['name'] : id,
    dims,
    voxel: voxel(o['voxel'], 'manifest.voxel'),
    spacing: spacing(o['spacing'], 'manifest.spacing'),
    origin: origin(o['origin'], 'manifest.origin'),
    orientation: parseOrientation(o['orientation']),
    levels,
    brick,
    valueRange,
    histogram: hist,
    histogramRange,
    packets,
    modality: typeof o['modality'] === 'string' ? o['modality'] : null,
    raw: v,
    text: text ?? JSON.stringify(v),
  };
}
