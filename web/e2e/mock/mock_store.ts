/**
 * MOCK DATA (tests and e2e only): a synthetic store in the shape the server
 * will serve: manifest JSON with a packet index, and packet bytes. Packets
 * carry a small self-checking header and filler of a plausible length; the
 * mock decoder generates voxels from the phantom instead of decoding them.
 */
import { levelDims } from '../../src/base/roi';
import { packetIndex } from '../../src/base/manifest';
import type { PacketInfo, Vec3, VoxelType } from '../../src/base/types';
import { voxelBytes } from '../../src/base/types';
import { headPhantom, phantomAtLevel } from './phantom';

export interface MockManifestJson {
  readonly format: 'volstream';
  readonly version: 2;
  readonly dims: { x: number; y: number; z: number };
  readonly voxel: VoxelType;
  readonly spacing: Vec3 | null;
  readonly levels: number;
  readonly brick: number;
  readonly value_range: [number, number];
  readonly histogram: { source: 'value'; min: number; max: number; counts: number[] };
  readonly coarse_split: false;
  readonly packet_lengths: number[];
  readonly original_bytes: number;
  readonly compressed_bytes: number;
}

export interface MockDatasetSpec {
  readonly id: string;
  readonly name: string;
  readonly dims: Vec3;
  readonly voxel: 'u8' | 'i16';
  readonly spacing?: Vec3;
  readonly brick?: number;
}

/** Smallest L with every axis of level L at most 64 (issue 02's default). */
export function defaultLevels(dims: Vec3): number {
  let l = 0;
  while (levelDims(dims, l).some((n) => n > 64)) l++;
  return l;
}

export function mockManifest(spec: MockDatasetSpec): MockManifestJson {
  const brick = spec.brick ?? 32;
  const levels = defaultLevels(spec.dims);
  const bpv = voxelBytes(spec.voxel);
  const lengths: number[] = [];
  let offset = 0;
  // Packets in the canonical order (coarse, then levels L..1 in raster
  // order): the client rebuilds their keys from the lengths.
  const add = (level: number, kind: 'coarse' | 'detail', positions: number): void => {
    const ratio = kind === 'coarse' ? 2 : 3 + level;
    const length = 64 + Math.ceil((positions * (kind === 'coarse' ? 1 : 7) * bpv) / ratio);
    lengths.push(length);
    offset += length;
  };
  const top = levelDims(spec.dims, levels);
  add(levels, 'coarse', top[0] * top[1] * top[2]);
  for (let k = levels; k >= 1; k--) {
    const d = levelDims(spec.dims, k);
    for (let z = 0; z * brick < d[2]; z++) {
      for (let y = 0; y * brick < d[1]; y++) {
        for (let x = 0; x * brick < d[0]; x++) {
          const n =
            (Math.min(brick, d[0] - x * brick) *
              Math.min(brick, d[1] - y * brick) *
              Math.min(brick, d[2] - z * brick)) |
            0;
          add(k, 'detail', n);
        }
      }
    }
  }
  const range: [number, number] = spec.voxel === 'u8' ? [0, 255] : [-1024, 3071];
  // Histogram from a coarse sampling of the phantom.
  const ph = headPhantom(spec.dims, spec.voxel);
  const hist = new Array<number>(256).fill(0);
  const hl = Math.min(levels, 2);
  const hd = levelDims(spec.dims, hl);
  for (let z = 0; z < hd[2]; z++) {
    for (let y = 0; y < hd[1]; y++) {
      for (let x = 0; x < hd[0]; x++) {
        const v = phantomAtLevel(ph, hl, x, y, z);
        const bin = Math.min(
          255,
          Math.max(0, Math.floor(((v - range[0]) / (range[1] - range[0] + 1)) * 256)),
        );
        hist[bin]! += 1;
      }
    }
  }
  return {
    format: 'volstream',
    version: 2,
    dims: { x: spec.dims[0], y: spec.dims[1], z: spec.dims[2] },
    voxel: spec.voxel,
    spacing: spec.spacing ?? null,
    levels,
    brick,
    value_range: range,
    histogram: { source: 'value', min: range[0], max: range[1], counts: hist },
    coarse_split: false,
    packet_lengths: lengths,
    original_bytes: spec.dims[0] * spec.dims[1] * spec.dims[2] * bpv,
    compressed_bytes: offset,
  };
}

export const MOCK_MAGIC = 0x4b434f4d; // "MOCK" little endian

const indexes = new WeakMap<MockManifestJson, PacketInfo[]>();

/** The packet index of a mock manifest (as the client rebuilds it). */
export function mockPackets(m: MockManifestJson): PacketInfo[] {
  let ix = indexes.get(m);
  if (!ix) {
    ix = packetIndex([m.dims.x, m.dims.y, m.dims.z], m.levels, m.brick, false, m.packet_lengths);
    indexes.set(m, ix);
  }
  return ix;
}

/** The bytes of packet `index`: header (magic, index, level, kind, brick) and filler. */
export function mockPacket(m: MockManifestJson, index: number): Uint8Array {
  const p = mockPackets(m)[index]!;
  const out = new Uint8Array(p.length);
  const dv = new DataView(out.buffer);
  dv.setUint32(0, MOCK_MAGIC, true);
  dv.setUint32(4, index, true);
  dv.setUint32(8, p.level, true);
  dv.setUint32(12, p.kind === 'coarse' ? 0 : 1, true);
  dv.setUint32(16, p.brick[0], true);
  dv.setUint32(20, p.brick[1], true);
  dv.setUint32(24, p.brick[2], true);
  let s = (index * 2654435761) >>> 0;
  for (let i = 28; i < out.length; i++) {
    s = (Math.imul(s, 1103515245) + 12345) >>> 0;
    out[i] = s >>> 24;
  }
  return out;
}
