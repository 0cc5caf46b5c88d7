import { describe, expect, it } from 'vitest';
import {
  ManifestError,
  packetIndex,
  parseDatasetList,
  parseManifest,
  parseManifestText,
} from '../src/base/manifest';

const store = {
  format: 'volstream',
  version: 2,
  dims: { x: 64, y: 64, z: 93 },
  voxel: 'i16',
  spacing: [3.2, 3.2, 1.5],
  levels: 1,
  brick: 32,
  value_range: [0, 3926],
  histogram: { source: 'value', min: 0, max: 3926, counts: [1, 2, 3] },
  coarse_split: false,
  // The coarse packet, then the 1x1x2 detail bricks of level 1 (32x32x47).
  packet_lengths: [10, 20, 21],
  checksum: 'abcd1234',
};

describe('manifest and dataset list', () => {
  it("reads the store's manifest (dims object, histogram object) and keeps the text", () => {
    const text = JSON.stringify(store);
    const m = parseManifestText(text, 'ct');
    expect(m.dims).toEqual([64, 64, 93]);
    expect(m.histogram).toEqual([1, 2, 3]);
    expect(m.histogramRange).toEqual([0, 3926]);
    expect(m.valueRange).toEqual([0, 3926]);
    expect(m.spacing).toEqual([3.2, 3.2, 1.5]);
    expect(m.packets[1]!.kind).toBe('detail');
    expect(m.packets[0]).toEqual({ level: 1, kind: 'coarse', brick: [0, 0, 0], offset: 0, length: 10 });
    expect(m.packets[2]).toEqual({ level: 1, kind: 'detail', brick: [0, 0, 1], offset: 30, length: 21 });
    expect(m.text).toBe(text);
  });

  it('reads the array forms too', () => {
    const m = parseManifest({ ...store, dims: [4, 5, 6], histogram: [7, 8], packet_lengths: [10, 20] }, 'x');
    expect(m.dims).toEqual([4, 5, 6]);
    expect(m.histogram).toEqual([7, 8]);
    expect(m.histogramRange).toEqual([0, 3926]);
  });

  it('names the path of a bad field', () => {
    expect(() => parseManifest({ ...store, voxel: 'f64' }, 'x')).toThrow(
      /manifest.voxel: unknown voxel type/,
    );
    expect(() => parseManifest({ ...store, dims: { x: 0, y: 1, z: 1 } }, 'x')).toThrow(/manifest.dims\[0\]/);
    const bad = { ...store, packet_lengths: [10, 20] };
    expect(() => parseManifest(bad, 'x')).toThrow(/packet_lengths: 2 entries, the geometry has 3 packets/);
    expect(() => parseManifest({ ...store, packet_lengths: [10, -1, 5] }, 'x')).toThrow(ManifestError);
    // A huge claimed geometry is refused by its count, not listed.
    const huge = { ...store, dims: { x: 1 << 20, y: 1 << 20, z: 1 << 20 } };
    expect(() => parseManifest(huge, 'x')).toThrow(/packet_lengths/);
    expect(() => parseManifestText('{', 'x')).toThrow(/not JSON/);
  });

  it('rebuilds a split coarse band: its bricks first, then each level raster order', () => {
    // 300^3 at one level: a coarse band of 150^3 (> 64^3) cut into 5^3 bricks of 32.
    const ix = packetIndex([300, 300, 300], 1, 32, true, new Array<number>(250).fill(100));
    expect(ix).toHaveLength(250);
    expect(ix[0]).toEqual({ level: 1, kind: 'coarse', brick: [0, 0, 0], offset: 0, length: 100 });
    expect(ix[1]!.brick).toEqual([1, 0, 0]);
    expect(ix[124]).toMatchObject({ kind: 'coarse', brick: [4, 4, 4] });
    expect(ix[125]).toMatchObject({ kind: 'detail', level: 1, brick: [0, 0, 0], offset: 12500 });
    expect(() => packetIndex([300, 300, 300], 1, 32, false, new Array<number>(250).fill(100))).toThrow(
      /126 packets/,
    );
  });

  it('accepts list entries still being ingested', () => {
    const list = parseDatasetList([
      {
        id: 'a',
        name: 'A',
        status: 'queued',
        progress: 0,
        dims: null,
        voxel: null,
        spacing: null,
        original_bytes: null,
        compressed_bytes: null,
      },
      { id: 'b', name: 'B', status: 'failed', progress: 0, error: 'not a volume', dims: null, voxel: null },
      {
        id: 'c',
        name: 'C',
        status: 'ready',
        progress: 1,
        dims: [1, 2, 3],
        voxel: 'u8',
        spacing: [1, 1, 2],
        original_bytes: 6,
        compressed_bytes: 3,
      },
    ]);
    expect(list.map((d) => d.status)).toEqual(['queued', 'failed', 'ready']);
    expect(list[0]!.dims).toBeNull();
    expect(list[1]!.error).toBe('not a volume');
    expect(list[2]!.dims).toEqual([1, 2, 3]);
  });
});
