/**
 * Patient orientation: the manifest's voxel-axis directions (RAS or LPS) to
 * what the viewer shows, as 3D Slicer and OHIF do.
 *
 * - The 3-D world of an oriented volume is RAS (x toward the patient's
 *   right, y anterior, z superior); the default camera looks from anterior,
 *   superior up, so the patient's left is on the viewer's right.
 * - MPR views by convention (Slicer's slice-to-RAS, OHIF's markers): axial
 *   screen right = patient left, up = anterior (radiological: seen from the
 *   feet); coronal right = left, up = superior (seen from the front);
 *   sagittal right = posterior, up = superior (the face looks left).
 * - `flip` (the "Turn over" button) turns the volume 180° about the
 *   anterior-posterior axis for an oriented volume (head and feet, left and
 *   right swapped, no mirroring), about x otherwise, as before. For an
 *   oriented volume it corrects the header (data stored turned over, such
 *   as the bundled samples): the MPR views and markers follow the turned
 *   volume, so they stay conventional and name what is shown.
 *
 * Without an orientation the voxel axes are the world axes, as before.
 * No DOM and no three.js here: unit-tested in node.
 */
import type { Orientation, Vec3 } from './types';

/** A 3×3 matrix as its three columns: `cols[a]` is where axis a goes. */
export type Columns = readonly [Vec3, Vec3, Vec3];

export type MprViewName = 'axial' | 'coronal' | 'sagittal';
export const MPR_VIEW_NAMES: readonly MprViewName[] = ['axial', 'coronal', 'sagittal'];

const dot = (a: Vec3, b: Vec3): number => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const scale = (a: Vec3, k: number): Vec3 => [a[0] * k, a[1] * k, a[2] * k];
const sub = (a: Vec3, b: Vec3): Vec3 => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const cross = (a: Vec3, b: Vec3): Vec3 => [
  a[1] * b[2] - a[2] * b[1],
  a[2] * b[0] - a[0] * b[2],
  a[0] * b[1] - a[1] * b[0],
];
const norm = (a: Vec3): Vec3 => scale(a, 1 / (Math.hypot(a[0], a[1], a[2]) || 1));
const tidy = (x: number): number => (Math.abs(x) < 1e-12 ? 0 : x);
/** Rounds away -0 and float dust, so tests and markers see clean axes. */
const clean = (a: Vec3): Vec3 => [tidy(a[0]), tidy(a[1]), tidy(a[2])];

export const IDENTITY: Columns = [
  [1, 0, 0],
  [0, 1, 0],
  [0, 0, 1],
];

export function determinant(m: Columns): number {
  return dot(m[0], cross(m[1], m[2]));
}

/** m · v (m by columns). */
export function apply(m: Columns, v: Vec3): Vec3 {
  return [
    m[0][0] * v[0] + m[1][0] * v[1] + m[2][0] * v[2],
    m[0][1] * v[0] + m[1][1] * v[1] + m[2][1] * v[2],
    m[0][2] * v[0] + m[1][2] * v[1] + m[2][2] * v[2],
  ];
}

/** mᵀ · v: for an orthonormal m, the inverse. */
export function applyTranspose(m: Columns, v: Vec3): Vec3 {
  return [dot(m[0], v), dot(m[1], v), dot(m[2], v)];
}

/** a · b. */
export function multiply(a: Columns, b: Columns): Columns {
  return [apply(a, b[0]), apply(a, b[1]), apply(a, b[2])];
}

/** A direction in `space` to RAS: LPS negates x and y. */
export function toRas(v: Vec3, space: 'ras' | 'lps'): Vec3 {
  return space === 'lps' ? clean([-v[0], -v[1], v[2]]) : v;
}

/**
 * Voxel axes to RAS, orthonormalised (Gram-Schmidt from axis x, keeping the
 * handedness: a sheared acquisition is shown unsheared). Columns: the RAS
 * direction of voxel axes x, y, z.
 */
export function voxelToRas(o: Orientation): Columns {
  const d = o.directions.map((v) => norm(toRas(v, o.space))) as unknown as Columns;
  const x = d[0];
  const y = norm(sub(d[1], scale(x, dot(d[1], x))));
  const hand = determinant(d) < 0 ? -1 : 1;
  const z = scale(cross(x, y), hand);
  return [clean(x), clean(y), clean(z)];
}

/**
 * The nearest signed permutation: for each voxel axis a, the RAS axis it
 * runs along most (`axis[a]`, 0 = R-L, 1 = A-P, 2 = S-I) and its sign. Axes
 * are taken greedily by the largest cosine, so the result is a permutation.
 */
export function snapAxes(m: Columns): { axis: [number, number, number]; sign: [number, number, number] } {
  const axis: [number, number, number] = [-1, -1, -1];
  const sign: [number, number, number] = [1, 1, 1];
  const pairs: Array<[number, number, number]> = [];
  for (let a = 0; a < 3; a++) for (let w = 0; w < 3; w++) pairs.push([Math.abs(m[a]![w]!), a, w]);
  pairs.sort((p, q) => q[0] - p[0] || p[1] - q[1] || p[2] - q[2]);
  const usedW = [false, false, false];
  for (const [, a, w] of pairs) {
    if (axis[a] !== -1 || usedW[w]) continue;
    axis[a] = w;
    usedW[w] = true;
    sign[a] = m[a]![w]! < 0 ? -1 : 1;
  }
  return { axis, sign };
}

/** The signed permutation of snapAxes as columns. */
export function snapped(m: Columns): Columns {
  const { axis, sign } = snapAxes(m);
  return [0, 1, 2].map((a) => {
    const v: [number, number, number] = [0, 0, 0];
    v[axis[a]!] = sign[a]!;
    return v;
  }) as unknown as Columns;
}

/** The turn of `flip`: 180° about y (A-P) for an oriented volume, about x otherwise. */
export function flipTurn(oriented: boolean, flip: boolean): Columns {
  if (!flip) return IDENTITY;
  return oriented
    ? [
        [-1, 0, 0],
        [0, 1, 0],
        [0, 0, -1],
      ]
    : [
        [1, 0, 0],
        [0, -1, 0],
        [0, 0, -1],
      ];
}

/**
 * The rotation (or rotation with reflection, for a left-handed voxel grid)
 * from the volume's physical voxel axes to the 3-D world: RAS for an
 * oriented volume, turned by `flip`.
 */
export function displayRotation(o: Orientation | null, flip: boolean): Columns {
  const base = o ? voxelToRas(o) : IDENTITY;
  return multiply(flipTurn(o !== null, flip), base);
}

/** The voxel axes in RAS as shown: the header's, turned over by `flip`. */
export function shownRas(o: Orientation, flip: boolean): Columns {
  return multiply(flipTurn(true, flip), voxelToRas(o));
}

/** The orientation code as shown (see orientationCode): "LAI" for a turned-over RAS header. */
export function shownCode(o: Orientation, flip: boolean): string {
  return snapped(shownRas(o, flip))
    .map((c) => directionLetters(c))
    .join('');
}

const LETTERS: ReadonlyArray<[string, string]> = [
  ['R', 'L'],
  ['A', 'P'],
  ['S', 'I'],
];

/**
 * The anatomical letters of a RAS direction, strongest first (a component
 * under 0.3 is left out): (1,0,0) "R", (0,-1,0) "P", (0.7,0.7,0) "RA".
 */
export function directionLetters(v: Vec3): string {
  const n = norm(v);
  return [0, 1, 2]
    .filter((i) => Math.abs(n[i]!) >= 0.3)
    .sort((i, j) => Math.abs(n[j]!) - Math.abs(n[i]!) || i - j)
    .map((i) => LETTERS[i]![n[i]! >= 0 ? 0 : 1])
    .join('');
}

/**
 * The orientation code of the voxel axes, each axis named by the direction
 * it runs toward (as ITK and Slicer name them): RAS identity is "RAS", LPS
 * identity "LPS", the bundled samples' identity sform "RAS".
 */
export function orientationCode(o: Orientation): string {
  const m = snapped(voxelToRas(o));
  return m.map((c) => directionLetters(c)).join('');
}

/** Screen right and up of each MPR view, in RAS, before the flip (Slicer's slice-to-RAS). */
export const VIEW_DIRECTIONS: Record<MprViewName, { right: Vec3; up: Vec3; normal: Vec3 }> = {
  axial: { right: [-1, 0, 0], up: [0, 1, 0], normal: [0, 0, 1] },
  coronal: { right: [-1, 0, 0], up: [0, 0, 1], normal: [0, 1, 0] },
  sagittal: { right: [0, -1, 0], up: [0, 0, 1], normal: [1, 0, 0] },
};

/** Without orientation: screen right and up of each view along the voxel axes (as before). */
const VOXEL_VIEWS: Record<MprViewName, { right: Vec3; up: Vec3 }> = {
  axial: { right: [1, 0, 0], up: [0, -1, 0] },
  coronal: { right: [1, 0, 0], up: [0, 0, 1] },
  sagittal: { right: [0, 1, 0], up: [0, 0, 1] },
};

export interface MprLayout {
  /** Screen right and up as unit directions along the voxel axes (physical units). */
  readonly right: Vec3;
  readonly up: Vec3;
  /** The voxel axis the view's slice is taken across (the cursor coordinate it shows). */
  readonly normalAxis: number;
  /** The voxel axes along screen right and up. */
  readonly rightAxis: number;
  readonly upAxis: number;
  /** Edge markers (left, right, top, bottom): patient directions; null without orientation. */
  readonly markers: { left: string; right: string; top: string; bottom: string } | null;
}

const dominant = (v: Vec3): number =>
  Math.abs(v[0]) >= Math.abs(v[1]) && Math.abs(v[0]) >= Math.abs(v[2])
    ? 0
    : Math.abs(v[1]) >= Math.abs(v[2])
      ? 1
      : 2;

/**
 * The axial, coronal and sagittal views of a volume. Oriented: the
 * convention's directions onto the nearest voxel axes of the volume as
 * shown (turned over by `flip`); the views stay voxel planes, as OHIF shows
 * acquisition planes. Not oriented: the voxel axes as before, `flip`
 * turning them 180° about x.
 */
export function mprLayout(o: Orientation | null, flip: boolean): Record<MprViewName, MprLayout> {
  const out = {} as Record<MprViewName, MprLayout>;
  const turn = flipTurn(false, flip);
  const snap = o ? snapped(shownRas(o, flip)) : null;
  for (const view of MPR_VIEW_NAMES) {
    let right: Vec3;
    let up: Vec3;
    let markers: MprLayout['markers'] = null;
    if (snap) {
      const r = VIEW_DIRECTIONS[view].right;
      const u = VIEW_DIRECTIONS[view].up;
      right = clean(applyTranspose(snap, r));
      up = clean(applyTranspose(snap, u));
      markers = {
        left: directionLetters(scale(r, -1)),
        right: directionLetters(r),
        top: directionLetters(u),
        bottom: directionLetters(scale(u, -1)),
      };
    } else {
      right = clean(apply(turn, VOXEL_VIEWS[view].right));
      up = clean(apply(turn, VOXEL_VIEWS[view].up));
    }
    const rightAxis = dominant(right);
    const upAxis = dominant(up);
    out[view] = { right, up, rightAxis, upAxis, normalAxis: 3 - rightAxis - upAxis, markers };
  }
  return out;
}

/**
 * Orientation-marker axes of the 3-D view: the patient's R, A and S (the
 * RAS world; with flip, of the volume as shown) for an oriented volume,
 * else the voxel axes x, y, z (turned by flip).
 */
export function worldAxes(
  o: Orientation | null,
  flip: boolean,
): Array<{ label: string; dir: Vec3; colour: string }> {
  const colours = ['#e0524a', '#4fb86a', '#5aa0e6'];
  const m = o ? IDENTITY : displayRotation(null, flip);
  const labels = o ? ['R', 'A', 'S'] : ['X', 'Y', 'Z'];
  return [0, 1, 2].map((a) => ({ label: labels[a]!, dir: m[a]!, colour: colours[a]! }));
}
