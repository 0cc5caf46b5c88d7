import { describe, expect, it } from 'vitest';
import { parseManifest } from '../src/base/manifest';
import { boxAtLevel, brickRange, fullBox } from '../src/base/roi';
import { chooseLevels, PacketTable } from '../src/base/schedule';
import type { Box } from '../src/base/types';
import { mockManifest } from '../e2e/mock/mock_store';

const raw = mockManifest({ id: 'm', name: 'm', dims: [200, 150, 90], voxel: 'i16', brick: 16 });
const m = parseManifest(raw, 'm');
const table = new PacketTable(m);

describe('packet scheduling', () => {
  it('mock store layout follows issue 02 (levels until <= 64, bricks per level)', () => {
    expect(m.levels).toBe(2);
    const perLevel = (k: number): number =>
      m.packets.filter((p) => p.kind === 'detail' && p.level === k).length;
    // level 1: 100x75x45 -> 7x5x3 bricks of 16; level 2: 50x38x23 -> 4x3x2.
    expect(perLevel(1)).toBe(7 * 5 * 3);
    expect(perLevel(2)).toBe(4 * 3 * 2);
    expect(table.coarse).toHaveLength(1);
  });

  it('needs the coarse band and the detail bricks meeting the box per level', () => {
    const roi: Box = [40, 40, 20, 80, 70, 50];
    const need = table.needed(roi, 0);
    for (let k = 1; k <= 2; k++) {
      const r = brickRange(boxAtLevel(roi, k), 16);
      const n = (r[3] - r[0]) * (r[4] - r[1]) * (r[5] - r[2]);
      expect(need.filter((i) => m.packets[i]!.level === k && m.packets[i]!.kind === 'detail')).toHaveLength(
        n,
      );
    }
    expect(table.needed(roi, 2)).toEqual([...table.coarse]);
    expect(new Set(table.needed(fullBox(m.dims), 0)).size).toBe(m.packets.length);
  });

  it('orders the stream coarse first, then level by level, ROI first, each packet once', () => {
    const roi: Box = [40, 40, 20, 80, 70, 50];
    const order = table.streamOrder(roi, 0, 1);
    expect(new Set(order).size).toBe(order.length);
    expect(m.packets[order[0]!]!.kind).toBe('coarse');
    const levels = order.map((i) => m.packets[i]!.level);
    for (let i = 1; i < levels.length; i++) expect(levels[i]!).toBeLessThanOrEqual(levels[i - 1]!);
    // Everything the ROI needs at 0 and the whole volume needs at 1 is in it.
    const want = new Set([...table.needed(roi, 0), ...table.needed(fullBox(m.dims), 1)]);
    expect(new Set(order)).toEqual(want);
    // Within level 2, the ROI's bricks come before the rest.
    const l2 = order.filter((i) => m.packets[i]!.level === 2 && m.packets[i]!.kind === 'detail');
    const roiL2 = new Set(table.detailFor(roi, 2));
    const firstOther = l2.findIndex((i) => !roiL2.has(i));
    expect(l2.slice(0, firstOther).every((i) => roiL2.has(i))).toBe(true);
    expect(l2.slice(firstOther).some((i) => roiL2.has(i))).toBe(false);
  });

  it('finds the finest complete level from what is held', () => {
    const roi: Box = [40, 40, 20, 80, 70, 50];
    const held = new Set<number>();
    const has = (i: number): boolean => held.has(i);
    expect(table.completeLevel(roi, has)).toBe(-1);
    table.coarse.forEach((i) => held.add(i));
    expect(table.completeLevel(roi, has)).toBe(2);
    table.detailFor(roi, 2).forEach((i) => held.add(i));
    expect(table.completeLevel(roi, has)).toBe(1);
    expect(table.completeLevel(fullBox(m.dims), has)).toBe(2);
    const l1 = table.detailFor(roi, 1);
    l1.slice(1).forEach((i) => held.add(i));
    expect(table.completeLevel(roi, has)).toBe(1);
    held.add(l1[0]!);
    expect(table.completeLevel(roi, has)).toBe(0);
    expect(table.bytesMissing(table.needed(roi, 0), has)).toBe(0);
    expect(table.bytesMissing(table.needed(fullBox(m.dims), 0), has)).toBeGreaterThan(0);
  });

  it('chooses levels from texture size and memory limits', () => {
    const roi: Box = [0, 0, 0, 100, 100, 90];
    const big = { max3DTextureSize: 2048, contextBytes: 1 << 30, roiBytes: 1 << 30 };
    expect(chooseLevels(m.dims, m.levels, roi, 2, big)).toEqual({ context: 1, roi: 0, roiLimited: false });
    expect(chooseLevels([8, 8, 8], 0, [0, 0, 0, 8, 8, 8], 1, big)).toEqual({
      context: 0,
      roi: 0,
      roiLimited: false,
    });
    const small = { max3DTextureSize: 128, contextBytes: 1 << 30, roiBytes: 1 << 30 };
    expect(chooseLevels(m.dims, m.levels, roi, 2, small)).toEqual({ context: 1, roi: 0, roiLimited: false });
    const mem = { max3DTextureSize: 2048, contextBytes: 200 * 150 * 90, roiBytes: 100 * 100 * 45 * 2 };
    expect(chooseLevels(m.dims, m.levels, roi, 2, mem)).toEqual({ context: 2, roi: 1, roiLimited: true });
    const tiny = { max3DTextureSize: 8, contextBytes: 10, roiBytes: 10 };
    expect(chooseLevels(m.dims, m.levels, roi, 2, tiny).context).toBe(m.levels);
  });
});
