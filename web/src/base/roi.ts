/**
 * ROI arithmetic on half-open boxes in level-0 voxels (the same rules as
 * crates/volume `Box3`): the box at level k has its start divided by 2^k
 * rounding down and its end rounding up, so it covers every level-k sample
 * whose footprint meets the level-0 box.
 */
import type { Box, Vec3 } from './types';

/** Extent of a volume of `dims` at level k: ceil(n / 2^k) per axis. */
export function levelDims(dims: Vec3, level: number): Vec3 {
  const f = 2 ** level;
  return [Math.ceil(dims[0] / f), Math.ceil(dims[1] / f), Math.ceil(dims[2] / f)];
}

/** The box at level k: floor(start / 2^k), ceil(end / 2^k). */
export function boxAtLevel(b: Box, level: number): Box {
  const f = 2 ** level;
  return [
    Math.floor(b[0] / f),
    Math.floor(b[1] / f),
    Math.floor(b[2] / f),
    Math.ceil(b[3] / f),
    Math.ceil(b[4] / f),
    Math.ceil(b[5] / f),
  ];
}

/** The level-0 footprint of a level-k box, clipped to the volume. */
export function boxToLevel0(b: Box, level: number, dims: Vec3): Box {
  const f = 2 ** level;
  return [
    Math.min(b[0] * f, dims[0]),
    Math.min(b[1] * f, dims[1]),
    Math.min(b[2] * f, dims[2]),
    Math.min(b[3] * f, dims[0]),
    Math.min(b[4] * f, dims[1]),
    Math.min(b[5] * f, dims[2]),
  ];
}

/** The whole volume as a box. */
export function fullBox(dims: Vec3): Box {
  return [0, 0, 0, dims[0], dims[1], dims[2]];
}

/** Extent per axis (zero for an inverted axis). */
export function boxSize(b: Box): Vec3 {
  return [Math.max(0, b[3] - b[0]), Math.max(0, b[4] - b[1]), Math.max(0, b[5] - b[2])];
}

/** Number of voxels. */
export function boxVoxels(b: Box): number {
  const s = boxSize(b);
  return s[0] * s[1] * s[2];
}

export function boxIsEmpty(b: Box): boolean {
  return b[0] >= b[3] || b[1] >= b[4] || b[2] >= b[5];
}

export function boxIntersect(a: Box, b: Box): Box {
  return [
    Math.max(a[0], b[0]),
    Math.max(a[1], b[1]),
    Math.max(a[2], b[2]),
    Math.min(a[3], b[3]),
    Math.min(a[4], b[4]),
    Math.min(a[5], b[5]),
  ];
}

export function boxEquals(a: Box, b: Box): boolean {
  return a.every((v, i) => v === b[i]);
}

/** True when `inner` lies inside `outer`. */
export function boxContains(outer: Box, inner: Box): boolean {
  return (
    inner[0] >= outer[0] &&
    inner[1] >= outer[1] &&
    inner[2] >= outer[2] &&
    inner[3] <= outer[3] &&
    inner[4] <= outer[4] &&
    inner[5] <= outer[5]
  );
}

/** Why a string is not a valid ROI for a volume, or null when it is. */
export function roiProblem(b: Box, dims: Vec3): string | null {
  const axes = ['x', 'y', 'z'];
  for (let a = 0; a < 3; a++) {
    const lo = b[a] ?? 0;
    const hi = b[a + 3] ?? 0;
    if (!Number.isInteger(lo) || !Number.isInteger(hi) || lo < 0) {
      return `ROI is malformed along ${axes[a]}: expected non-negative integers`;
    }
    if (lo >= hi) return `ROI is empty along ${axes[a]}: start ${lo} is not below end ${hi}`;
    if (hi > dims[a]!) return `ROI end ${hi} along ${axes[a]} is beyond the extent ${dims[a]}`;
  }
  return null;
}

/** Parses "X0,Y0,Z0,X1,Y1,Z1" (six non-negative integers), or null. */
export function parseBox(s: string): Box | null {
  const parts = s.split(',');
  if (parts.length !== 6) return null;
  const v: number[] = [];
  for (const p of parts) {
    if (!/^\d+$/.test(p.trim())) return null;
    v.push(Number(p.trim()));
  }
  return [v[0]!, v[1]!, v[2]!, v[3]!, v[4]!, v[5]!];
}

export function formatBox(b: Box): string {
  return b.join(',');
}

/** Clamps a box into the volume keeping it at least one voxel thick. */
export function clampBox(b: Box, dims: Vec3): Box {
  const out: number[] = [0, 0, 0, 0, 0, 0];
  for (let a = 0; a < 3; a++) {
    const n = dims[a]!;
    const lo = Math.max(0, Math.min(n - 1, Math.round(Math.min(b[a]!, b[a + 3]!))));
    const hi = Math.max(lo + 1, Math.min(n, Math.round(Math.max(b[a]!, b[a + 3]!))));
    out[a] = lo;
    out[a + 3] = hi;
  }
  return [out[0]!, out[1]!, out[2]!, out[3]!, out[4]!, out[5]!];
}

/** A centred box of `fraction` of the extent per axis (the default ROI). */
export function centredBox(dims: Vec3, fraction: number): Box {
  const lo = dims.map((n) => Math.floor((n * (1 - fraction)) / 2));
  const hi = dims.map((n, i) => Math.max(lo[i]! + 1, Math.ceil(n - (n * (1 - fraction)) / 2)));
  return [lo[0]!, lo[1]!, lo[2]!, hi[0]!, hi[1]!, hi[2]!];
}

/**
 * The bricks of edge `brick` (in level-k positions) that meet the level-k
 * box `b`, as [bx0, by0, bz0, bx1, by1, bz1) brick-index ranges.
 */
export function brickRange(b: Box, brick: number): Box {
  return [
    Math.floor(b[0] / brick),
    Math.floor(b[1] / brick),
    Math.floor(b[2] / brick),
    Math.ceil(b[3] / brick),
    Math.ceil(b[4] / brick),
    Math.ceil(b[5] / brick),
  ];
}
