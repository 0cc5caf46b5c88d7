/**
 * Packet scheduling: which packets a view needs, in which order, how many
 * bytes that is, and which level a box is complete at given the packets held.
 *
 * Packet model (issue 02): the coarse band of level L is one or a few
 * `coarse` packets; the detail subbands of cycle k (k = L..1) are cut into
 * bricks of B^3 level-k positions, one `detail` packet each. A box at level T
 * needs every coarse packet and, for k = L down to T+1, the level-k detail
 * bricks that meet the box at level k. A brick the manifest does not list is
 * taken as absent from the store (nothing to fetch) and so never blocks.
 */
import { boxAtLevel, boxSize, brickRange, fullBox, levelDims } from './roi';
import type { Box, Manifest, Vec3 } from './types';

/** Lookup of a manifest's packets by (level, brick). */
export class PacketTable {
  readonly coarse: readonly number[];
  private readonly detail = new Map<number, number>();

  constructor(readonly manifest: Manifest) {
    const coarse: number[] = [];
    manifest.packets.forEach((p, i) => {
      if (p.kind === 'coarse') coarse.push(i);
      else this.detail.set(PacketTable.key(p.level, p.brick), i);
    });
    this.coarse = coarse;
  }

  private static key(level: number, b: Vec3): number {
    return ((level * 2048 + b[2]) * 2048 + b[1]) * 2048 + b[0];
  }

  /** Index of the detail packet of `level` at brick `b`, or -1. */
  detailAt(level: number, b: Vec3): number {
    return this.detail.get(PacketTable.key(level, b)) ?? -1;
  }

  /**
   * The detail packets of level k meeting the level-0 box `box0`, nearest
   * to the box centre first (centre-out, so the middle of an ROI sharpens
   * first).
   */
  detailFor(box0: Box, level: number): number[] {
    const bl = boxAtLevel(box0, level);
    const r = brickRange(bl, this.manifest.brick);
    const cx = (r[0] + r[3] - 1) / 2;
    const cy = (r[1] + r[4] - 1) / 2;
    const cz = (r[2] + r[5] - 1) / 2;
    const out: Array<[number, number]> = [];
    for (let z = r[2]; z < r[5]; z++) {
      for (let y = r[1]; y < r[4]; y++) {
        for (let x = r[0]; x < r[3]; x++) {
          const i = this.detailAt(level, [x, y, z]);
          if (i >= 0) out.push([i, (x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2]);
        }
      }
    }
    out.sort((a, b) => a[1] - b[1] || a[0] - b[0]);
    return out.map((e) => e[0]);
  }

  /** Packets the level-0 box needs at level T (unordered set semantics). */
  needed(box0: Box, target: number): number[] {
    const out = [...this.coarse];
    for (let k = this.manifest.levels; k > target; k--) out.push(...this.detailFor(box0, k));
    return out;
  }

  /**
   * The send order of a stream request: the coarse band, then level by
   * level from L down, the ROI's bricks first (centre-out) and then the rest
   * of the context's bricks of that level. Each packet once.
   */
  streamOrder(roi: Box, roiLevel: number, contextLevel: number): number[] {
    const m = this.manifest;
    const seen = new Set<number>();
    const out: number[] = [];
    const add = (i: number): void => {
      if (!seen.has(i)) {
        seen.add(i);
        out.push(i);
      }
    };
    this.coarse.forEach(add);
    const whole = fullBox(m.dims);
    for (let k = m.levels; k > Math.min(roiLevel, contextLevel); k--) {
      if (k > roiLevel) this.detailFor(roi, k).forEach(add);
      if (k > contextLevel) this.detailFor(whole, k).forEach(add);
    }
    return out;
  }

  /** Sum of the lengths of the listed packets that `held` lacks. */
  bytesMissing(indices: readonly number[], held: (i: number) => boolean): number {
    let s = 0;
    for (const i of indices) if (!held(i)) s += this.manifest.packets[i]!.length;
    return s;
  }

  /**
   * The finest level at which the level-0 box can be reconstructed from the
   * held packets, or -1 while the coarse band is incomplete.
   */
  completeLevel(box0: Box, held: (i: number) => boolean): number {
    if (!this.coarse.every(held)) return -1;
    let level = this.manifest.levels;
    while (level > 0) {
      const bl = boxAtLevel(box0, level);
      const r = brickRange(bl, this.manifest.brick);
      for (let z = r[2]; z < r[5]; z++) {
        for (let y = r[1]; y < r[4]; y++) {
          for (let x = r[0]; x < r[3]; x++) {
            const i = this.detailAt(level, [x, y, z]);
            if (i >= 0 && !held(i)) return level;
          }
        }
      }
      level--;
    }
    return 0;
  }
}

/** What the device allows (MAX_3D_TEXTURE_SIZE and a memory budget). */
export interface DeviceLimits {
  readonly max3DTextureSize: number;
  /** Texture bytes allowed for the whole-volume context texture. */
  readonly contextBytes: number;
  /** Texture bytes allowed for the ROI texture. */
  readonly roiBytes: number;
}

export interface LevelChoice {
  /** Level of the whole-volume context texture. */
  readonly context: number;
  /** Level of the ROI texture (<= context). */
  readonly roi: number;
  /** True when the ROI cannot reach level 0 because of the limits. */
  readonly roiLimited: boolean;
}

function fits(size: Vec3, bytesPerTexel: number, maxSize: number, budget: number): boolean {
  return (
    size[0] <= maxSize &&
    size[1] <= maxSize &&
    size[2] <= maxSize &&
    size[0] * size[1] * size[2] * bytesPerTexel <= budget
  );
}

/**
 * The finest context level whose whole volume fits one 3-D texture within
 * the budget (at least one level coarser than the ROI), and the finest ROI
 * level that fits; never coarser than L.
 */
export function chooseLevels(
  dims: Vec3,
  levels: number,
  roi: Box,
  bytesPerTexel: number,
  limits: DeviceLimits,
): LevelChoice {
  let context = 0;
  while (
    context < levels &&
    !fits(levelDims(dims, context), bytesPerTexel, limits.max3DTextureSize, limits.contextBytes)
  ) {
    context++;
  }
  let r = 0;
  while (
    r < context &&
    !fits(boxSize(boxAtLevel(roi, r)), bytesPerTexel, limits.max3DTextureSize, limits.roiBytes)
  ) {
    r++;
  }
  // The context is coarser than the ROI (the protocol's T < C), the paper's
  // focus plus context; a single-level store has only the one level.
  context = Math.max(context, Math.min(levels, r + 1));
  return { context, roi: r, roiLimited: r > 0 };
}
