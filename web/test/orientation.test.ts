import { describe, expect, it } from 'vitest';
import { parseOrientation } from '../src/base/manifest';
import {
  apply,
  applyTranspose,
  determinant,
  directionLetters,
  displayRotation,
  mprLayout,
  orientationCode,
  shownCode,
  snapAxes,
  toRas,
  voxelToRas,
  worldAxes,
} from '../src/base/orientation';
import type { Orientation, Vec3 } from '../src/base/types';

const ras = (d: [Vec3, Vec3, Vec3]): Orientation => ({ space: 'ras', directions: d });
const lps = (d: [Vec3, Vec3, Vec3]): Orientation => ({ space: 'lps', directions: d });
const ID: [Vec3, Vec3, Vec3] = [
  [1, 0, 0],
  [0, 1, 0],
  [0, 0, 1],
];

function close(a: Vec3, b: Vec3): void {
  for (let i = 0; i < 3; i++) expect(a[i]).toBeCloseTo(b[i]!, 9);
}

describe('voxel axes to RAS', () => {
  it('RAS identity is the identity; LPS identity negates x and y', () => {
    expect(voxelToRas(ras(ID))).toEqual(ID);
    expect(voxelToRas(lps(ID))).toEqual([
      [-1, 0, 0],
      [0, -1, 0],
      [0, 0, 1],
    ]);
    expect(toRas([0.6, -0.8, 0.5], 'lps')).toEqual([-0.6, 0.8, 0.5]);
    expect(orientationCode(ras(ID))).toBe('RAS');
    expect(orientationCode(lps(ID))).toBe('LPS');
  });

  it('permuted and flipped axes (a sagittal acquisition stored P, I, L)', () => {
    // voxel x runs posterior, y inferior, z toward the left (LPS frame).
    const o = lps([
      [0, 1, 0],
      [0, 0, -1],
      [1, 0, 0],
    ]);
    const m = voxelToRas(o);
    expect(m).toEqual([
      [0, -1, 0],
      [0, 0, -1],
      [-1, 0, 0],
    ]);
    expect(orientationCode(o)).toBe('PIL');
    expect(snapAxes(m)).toEqual({ axis: [1, 2, 0], sign: [-1, -1, -1] });
    // P x I = (0,-1,0) x (0,0,-1) = (1,0,0) = R, but z is L: a left-handed grid, kept (mirror).
    expect(determinant(m)).toBe(-1);
  });

  it('orthonormalises sheared directions, keeps handedness, snaps to the nearest axes', () => {
    const o = ras([
      [1, 0, 0],
      [0, 0.995, 0.0998],
      [0, 0.2, -0.98],
    ]);
    const m = voxelToRas(o);
    for (let a = 0; a < 3; a++) expect(Math.hypot(...m[a]!)).toBeCloseTo(1, 9);
    expect(m[0][0] * m[1][0] + m[0][1] * m[1][1] + m[0][2] * m[1][2]).toBeCloseTo(0, 9);
    expect(determinant(m)).toBeCloseTo(-1, 9);
    expect(snapAxes(m)).toEqual({ axis: [0, 1, 2], sign: [1, 1, -1] });
    expect(orientationCode(o)).toBe('RAI');
  });

  it('letters of directions', () => {
    expect(directionLetters([1, 0, 0])).toBe('R');
    expect(directionLetters([0, -1, 0])).toBe('P');
    expect(directionLetters([0, 0, -2])).toBe('I');
    expect(directionLetters([-0.6, 0.8, 0])).toBe('AL');
  });
});

describe('3-D display', () => {
  it('oriented: the world is RAS, flip turns 180° about A-P', () => {
    // The bundled samples' header: RAS identity.
    expect(displayRotation(ras(ID), false)).toEqual(ID);
    const f = displayRotation(ras(ID), true);
    expect(f).toEqual([
      [-1, 0, 0],
      [0, 1, 0],
      [0, 0, -1],
    ]);
    expect(determinant(f)).toBe(1); // a turn, no mirror
    // LPS data: voxel +x (L) shows toward world -x (the patient's left).
    close(apply(displayRotation(lps(ID), false), [1, 0, 0]), [-1, 0, 0]);
    close(apply(displayRotation(lps(ID), false), [0, 1, 0]), [0, -1, 0]);
  });

  it('not oriented: voxel axes are the world, flip turns about x (as before)', () => {
    expect(displayRotation(null, false)).toEqual(ID);
    expect(displayRotation(null, true)).toEqual([
      [1, 0, 0],
      [0, -1, 0],
      [0, 0, -1],
    ]);
    expect(worldAxes(null, false).map((a) => a.label)).toEqual(['X', 'Y', 'Z']);
    expect(worldAxes(ras(ID), false).map((a) => a.label)).toEqual(['R', 'A', 'S']);
  });

  it('the inverse of the rotation takes world directions back to voxel axes', () => {
    const m = displayRotation(
      lps([
        [0, 1, 0],
        [0, 0, -1],
        [1, 0, 0],
      ]),
      true,
    );
    const v: Vec3 = [0.3, -0.5, 0.8];
    close(applyTranspose(m, apply(m, v)), v);
  });
});

describe('MPR views', () => {
  it('RAS identity: axial radiological (R on the left, A on top), coronal, sagittal (A on the left)', () => {
    const l = mprLayout(ras(ID), false);
    expect(l.axial).toMatchObject({ right: [-1, 0, 0], up: [0, 1, 0], normalAxis: 2 });
    expect(l.axial.markers).toEqual({ left: 'R', right: 'L', top: 'A', bottom: 'P' });
    expect(l.coronal).toMatchObject({ right: [-1, 0, 0], up: [0, 0, 1], normalAxis: 1 });
    expect(l.coronal.markers).toEqual({ left: 'R', right: 'L', top: 'S', bottom: 'I' });
    expect(l.sagittal).toMatchObject({ right: [0, -1, 0], up: [0, 0, 1], normalAxis: 0 });
    expect(l.sagittal.markers).toEqual({ left: 'A', right: 'P', top: 'S', bottom: 'I' });
  });

  it('LPS identity (DICOM axial) matches the unoriented layout', () => {
    const o = mprLayout(lps(ID), false);
    const n = mprLayout(null, false);
    expect(o.axial.right).toEqual(n.axial.right);
    expect(o.axial.up).toEqual(n.axial.up);
    expect(o.coronal.right).toEqual(n.coronal.right);
    expect(o.coronal.up).toEqual(n.coronal.up);
    expect(n.axial.markers).toBeNull();
    // Sagittal by convention: anterior (voxel -y in LPS) to the left, so screen right is +y.
    expect(o.sagittal.right).toEqual([0, 1, 0]);
  });

  it('permuted axes: each view finds the voxel axis it cuts across', () => {
    const l = mprLayout(
      lps([
        [0, 1, 0],
        [0, 0, -1],
        [1, 0, 0],
      ]),
      false,
    );
    // voxel x = P, y = I, z = L.
    expect(l.axial.normalAxis).toBe(1);
    expect(l.coronal.normalAxis).toBe(0);
    expect(l.sagittal.normalAxis).toBe(2);
    // Axial screen right = patient left = voxel +z; up = anterior = voxel -x.
    expect(l.axial.right).toEqual([0, 0, 1]);
    expect(l.axial.up).toEqual([-1, 0, 0]);
    expect(l.axial.markers).toEqual({ left: 'R', right: 'L', top: 'A', bottom: 'P' });
    // Sagittal: right = posterior = voxel +x, up = superior = voxel -y.
    expect(l.sagittal.right).toEqual([1, 0, 0]);
    expect(l.sagittal.up).toEqual([0, -1, 0]);
  });

  it('flip turns the volume over; the views follow it and stay conventional', () => {
    // The bundled samples: a RAS identity header on data stored L, A, I.
    expect(shownCode(ras(ID), true)).toBe('LAI');
    const l = mprLayout(ras(ID), true);
    expect(l.coronal.markers).toEqual({ left: 'R', right: 'L', top: 'S', bottom: 'I' });
    // Screen right (the patient's left) is now voxel +x, superior voxel -z.
    expect(l.coronal.right).toEqual([1, 0, 0]);
    expect(l.coronal.up).toEqual([0, 0, -1]);
    expect(l.axial.right).toEqual([1, 0, 0]);
    expect(l.axial.up).toEqual([0, 1, 0]);
    expect(l.sagittal.up).toEqual([0, 0, -1]);
    // Without orientation, flip turns the voxel views about x, as before.
    const n = mprLayout(null, true);
    expect(n.coronal.up).toEqual([0, 0, -1]);
    expect(n.axial.up).toEqual([0, 1, 0]);
  });
});

describe('manifest orientation', () => {
  it('parses, and rejects bad spaces and degenerate axes', () => {
    expect(parseOrientation(undefined)).toBeNull();
    expect(parseOrientation({ space: 'RAS', directions: ID })).toEqual({ space: 'ras', directions: ID });
    expect(() => parseOrientation({ space: 'xyz', directions: ID })).toThrow(/space/);
    expect(() =>
      parseOrientation({
        space: 'lps',
        directions: [
          [1, 0, 0],
          [2, 0, 0],
          [0, 0, 1],
        ],
      }),
    ).toThrow(/degenerate/);
    expect(() => parseOrientation({ space: 'lps', directions: [[1, 0, 0]] })).toThrow(/three/);
  });
});
