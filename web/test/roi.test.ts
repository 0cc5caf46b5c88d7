import { describe, expect, it } from 'vitest';
import {
  boxAtLevel,
  boxContains,
  boxIntersect,
  boxToLevel0,
  brickRange,
  centredBox,
  clampBox,
  formatBox,
  levelDims,
  parseBox,
  roiProblem,
} from '../src/base/roi';
import type { Box } from '../src/base/types';

describe('ROI arithmetic', () => {
  it('level dims round up', () => {
    expect(levelDims([512, 512, 231], 0)).toEqual([512, 512, 231]);
    expect(levelDims([512, 512, 231], 1)).toEqual([256, 256, 116]);
    expect(levelDims([512, 512, 231], 3)).toEqual([64, 64, 29]);
    expect(levelDims([1, 1, 1], 5)).toEqual([1, 1, 1]);
  });

  it('box at level floors the start and ceils the end', () => {
    expect(boxAtLevel([3, 4, 5, 9, 16, 17], 1)).toEqual([1, 2, 2, 5, 8, 9]);
    expect(boxAtLevel([3, 4, 5, 9, 16, 17], 2)).toEqual([0, 1, 1, 3, 4, 5]);
    expect(boxAtLevel([0, 0, 0, 1, 1, 1], 4)).toEqual([0, 0, 0, 1, 1, 1]);
  });

  it('box at level k+1 is the box at level k taken one more level', () => {
    for (let t = 0; t < 200; t++) {
      const r = (n: number): number => Math.floor(Math.random() * n);
      const lo = [r(100), r(100), r(100)];
      const b: Box = [lo[0]!, lo[1]!, lo[2]!, lo[0]! + 1 + r(60), lo[1]! + 1 + r(60), lo[2]! + 1 + r(60)];
      for (let k = 0; k < 5; k++) expect(boxAtLevel(boxAtLevel(b, k), 1)).toEqual(boxAtLevel(b, k + 1));
    }
  });

  it('level-0 footprint covers the box and clips to the volume', () => {
    const dims = [100, 100, 51] as const;
    const b: Box = [3, 4, 5, 9, 16, 51];
    const f = boxToLevel0(boxAtLevel(b, 2), 2, dims);
    expect(boxContains(f, b)).toBe(true);
    expect(f).toEqual([0, 4, 4, 12, 16, 51]);
  });

  it('parses, formats and validates', () => {
    expect(parseBox('1,2,3,4,5,6')).toEqual([1, 2, 3, 4, 5, 6]);
    expect(parseBox(' 1, 2,3,4,5,6')).toEqual([1, 2, 3, 4, 5, 6]);
    expect(parseBox('1,2,3,4,5')).toBeNull();
    expect(parseBox('1,2,3,4,5,-6')).toBeNull();
    expect(parseBox('1,2,3,4,5,6.5')).toBeNull();
    expect(formatBox([1, 2, 3, 4, 5, 6])).toBe('1,2,3,4,5,6');
    expect(roiProblem([0, 0, 0, 10, 10, 10], [10, 10, 10])).toBeNull();
    expect(roiProblem([0, 0, 0, 10, 10, 11], [10, 10, 10])).toMatch(/beyond the extent 10/);
    expect(roiProblem([5, 0, 0, 5, 10, 10], [10, 10, 10])).toMatch(/empty along x/);
  });

  it('intersects, clamps, centres and finds bricks', () => {
    expect(boxIntersect([0, 0, 0, 10, 10, 10], [5, -5, 2, 20, 8, 3])).toEqual([5, 0, 2, 10, 8, 3]);
    expect(clampBox([-5, 3, 9, 200, 3, 4], [100, 50, 10])).toEqual([0, 3, 4, 100, 4, 9]);
    expect(centredBox([100, 100, 100], 0.5)).toEqual([25, 25, 25, 75, 75, 75]);
    expect(brickRange([0, 31, 32, 33, 64, 65], 32)).toEqual([0, 0, 1, 2, 2, 3]);
  });
});
