/**
 * MOCK DECODER (tests and e2e only): implements VolumeDecoder by checking
 * each mock packet's header and generating the phantom at the requested
 * level, refusing boxes whose packets have not all arrived, as the real
 * decoder must.
 */
import type { ModuleDecoderHandle, ModuleRoi, VolumeDecoder, VoxelArray } from '../../src/base/decoder';
import { parseManifest } from '../../src/base/manifest';
import { boxAtLevel, boxSize } from '../../src/base/roi';
import { PacketTable } from '../../src/base/schedule';
import type { Box, Manifest } from '../../src/base/types';
import { MOCK_MAGIC } from './mock_store';
import type { Phantom } from './phantom';
import { headPhantom, phantomAtLevel } from './phantom';

export class MockVolumeDecoder implements VolumeDecoder {
  readonly manifest: Manifest;
  private readonly table: PacketTable;
  private readonly held: Uint8Array;
  private readonly phantom: Phantom;
  /** Packets pushed, in order (for tests). */
  readonly pushed: number[] = [];

  constructor(manifestJson: string) {
    this.manifest = parseManifest(JSON.parse(manifestJson), 'mock');
    this.table = new PacketTable(this.manifest);
    this.held = new Uint8Array(this.manifest.packets.length);
    this.phantom = headPhantom(this.manifest.dims, this.manifest.voxel);
  }

  push(index: number, bytes: Uint8Array): void {
    const p = this.manifest.packets[index];
    if (!p) throw new Error(`packet index ${index} is beyond the manifest's ${this.held.length}`);
    if (bytes.byteLength !== p.length) {
      throw new Error(`packet ${index} has ${bytes.byteLength} bytes, expected ${p.length}`);
    }
    const dv = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
    if (dv.getUint32(0, true) !== MOCK_MAGIC || dv.getUint32(4, true) !== index) {
      throw new Error(`packet ${index} is corrupt: bad header`);
    }
    this.held[index] = 1;
    this.pushed.push(index);
  }

  completeLevel(b: Box): number {
    return this.table.completeLevel(b, (i) => this.held[i] === 1);
  }

  extract(b: Box, level: number): VoxelArray {
    const have = this.completeLevel(b);
    if (have < 0 || have > level) {
      throw new Error(`box ${b.join(',')} is complete at level ${have}, not ${level}`);
    }
    const bl = boxAtLevel(b, level);
    const [sx, sy, sz] = boxSize(bl);
    const out = this.manifest.voxel === 'u8' ? new Uint8Array(sx * sy * sz) : new Int16Array(sx * sy * sz);
    let i = 0;
    for (let z = bl[2]; z < bl[5]; z++) {
      for (let y = bl[1]; y < bl[4]; y++) {
        for (let x = bl[0]; x < bl[3]; x++) out[i++] = phantomAtLevel(this.phantom, level, x, y, z);
      }
    }
    return out;
  }

  dispose(): void {
    /* nothing held outside the JS heap */
  }
}

/** The same decoder behind the WASM module's JS API (crates/wasm/js/decoder.d.ts). */
export class MockDecoderHandle implements ModuleDecoderHandle {
  private readonly d: MockVolumeDecoder;
  constructor(manifestJson: string) {
    this.d = new MockVolumeDecoder(manifestJson);
  }
  pushPacket(bytes: Uint8Array): number {
    const index = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength).getUint32(4, true);
    this.d.push(index, bytes);
    return index;
  }
  availableLevel(roi: ModuleRoi | null): number | null {
    const k = this.d.completeLevel(this.box(roi));
    return k < 0 ? null : k;
  }
  extract(roi: ModuleRoi | null, level: number): { dims: number[]; level: number; data: Uint8Array } {
    const b = this.box(roi);
    const v = this.d.extract(b, level);
    return {
      dims: [...boxSize(boxAtLevel(b, level))],
      level,
      data: new Uint8Array(v.buffer, v.byteOffset, v.byteLength),
    };
  }
  free(): void {
    this.d.dispose();
  }
  private box(roi: ModuleRoi | null): Box {
    const d = this.d.manifest.dims;
    return roi
      ? [roi.min[0], roi.min[1], roi.min[2], roi.max[0], roi.max[1], roi.max[2]]
      : [0, 0, 0, d[0], d[1], d[2]];
  }
}
