/**
 * Geometry of the paper's three axis-aligned slice stacks. Each stack holds
 * full quads at the context texture's sample positions and, inside the ROI's
 * slab, extra quads covering only the ROI rectangle at the ROI texture's
 * positions: the faces are split into regions of different resolution, as
 * the paper's C++ port does. Two index orders per stack give back-to-front
 * drawing from either side.
 */
import * as THREE from 'three';
import type { Box, Vec3 } from '../../base/types';

export interface StackSpec {
  /** Context texture size (samples per axis). */
  readonly ctxSize: Vec3;
  /** ROI box in normalised coordinates [x0,y0,z0,x1,y1,z1], or null. */
  readonly roi: Box | null;
  /** ROI texture size, when an ROI texture is shown. */
  readonly roiSize: Vec3 | null;
  /** Cap on slices per stack (a quality setting). */
  readonly maxSlices: number;
}

export interface Stack {
  readonly geometry: THREE.BufferGeometry;
  readonly ascending: THREE.BufferAttribute;
  readonly descending: THREE.BufferAttribute;
  /** Coarse slice spacing over the ROI's effective spacing (>= 1): alpha' = 1 - (1 - alpha)^(1 / d). */
  readonly roiDensity: number;
}

function positions(n: number, lo: number, hi: number, cap: number): number[] {
  const m = Math.max(1, Math.min(n, cap));
  const out: number[] = [];
  for (let i = 0; i < m; i++) out.push(lo + ((i + 0.5) / m) * (hi - lo));
  return out;
}

export function buildStacks(spec: StackSpec): Stack[] {
  const stacks: Stack[] = [];
  for (let a = 0; a < 3; a++) {
    const u = (a + 1) % 3;
    const v = (a + 2) % 3;
    const coarse = positions(spec.ctxSize[a]!, 0, 1, spec.maxSlices).map((p) => ({ p, roi: false }));
    let fine: Array<{ p: number; roi: boolean }> = [];
    let density = 1;
    const r = spec.roi;
    if (r && spec.roiSize) {
      const lo = r[a]!;
      const hi = r[a + 3]!;
      const n = Math.min(spec.roiSize[a]!, spec.maxSlices);
      const coarseIn = coarse.filter((c) => c.p >= lo && c.p < hi).length;
      // Only as many extra slices as make the ROI's spacing its texel spacing.
      const extra = Math.max(0, n - coarseIn);
      fine = positions(extra, lo, hi, extra).map((p) => ({ p, roi: true }));
      const coarseSpacing = 1 / Math.max(1, coarse.length);
      const eff = (hi - lo) / Math.max(1, coarseIn + extra);
      density = Math.max(1, coarseSpacing / eff);
    }
    const all = [...coarse, ...fine].sort((x, y) => x.p - y.p);
    const pos = new Float32Array(all.length * 4 * 3);
    const quad = (i: number, s: { p: number; roi: boolean }): void => {
      const u0 = s.roi && r ? r[u]! : 0;
      const u1 = s.roi && r ? r[u + 3]! : 1;
      const v0 = s.roi && r ? r[v]! : 0;
      const v1 = s.roi && r ? r[v + 3]! : 1;
      const corners: Array<[number, number]> = [
        [u0, v0],
        [u1, v0],
        [u1, v1],
        [u0, v1],
      ];
      corners.forEach(([cu, cv], k) => {
        const o = (i * 4 + k) * 3;
        pos[o + a] = s.p - 0.5;
        pos[o + u] = cu - 0.5;
        pos[o + v] = cv - 0.5;
      });
    };
    all.forEach((s, i) => quad(i, s));
    const n = all.length;
    const asc = new Uint32Array(n * 6);
    const desc = new Uint32Array(n * 6);
    const tri = (dst: Uint32Array, slot: number, i: number): void => {
      const b = i * 4;
      dst.set([b, b + 1, b + 2, b, b + 2, b + 3], slot * 6);
    };
    for (let i = 0; i < n; i++) {
      tri(asc, i, i);
      tri(desc, i, n - 1 - i);
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
    const ascending = new THREE.BufferAttribute(asc, 1);
    const descending = new THREE.BufferAttribute(desc, 1);
    g.setIndex(ascending);
    g.boundingSphere = new THREE.Sphere(new THREE.Vector3(), 1);
    stacks.push({ geometry: g, ascending, descending, roiDensity: density });
  }
  return stacks;
}
