/**
 * Shared types of the volstream client: the server's JSON shapes and the
 * geometry every thread speaks. No I/O here (neuroglancer's `base` layer).
 */

/** Voxel types of the volstream store (crates/volume `VoxelType`). */
export type VoxelType = 'u8' | 'i8' | 'i16' | 'u16' | 'i32' | 'u32' | 'f32' | 'rgba8' | 'rgbab64';

export const VOXEL_TYPES: readonly VoxelType[] = [
  'u8',
  'i8',
  'i16',
  'u16',
  'i32',
  'u32',
  'f32',
  'rgba8',
  'rgbab64',
];

/** Patient coordinate frame of a manifest's `orientation`. */
export type PatientSpace = 'ras' | 'lps';

/**
 * `orientation` of a manifest: `directions[a]` is the unit vector, in
 * `space`, along which voxel axis a (x, y, z) increases.
 */
export interface Orientation {
  readonly space: PatientSpace;
  readonly directions: readonly [Vec3, Vec3, Vec3];
}

/** Three numbers along x, y, z. */
export type Vec3 = readonly [number, number, number];

/**
 * A half-open box `[X0,X1) x [Y0,Y1) x [Z0,Z1)` in voxel indices, written
 * like the ROI syntax: X0,Y0,Z0,X1,Y1,Z1.
 */
export type Box = readonly [number, number, number, number, number, number];

/** One entry of `GET /api/datasets`. */
export interface DatasetSummary {
  readonly id: string;
  readonly name: string;
  /** "queued", "ingesting", "ready" or "failed". */
  readonly status: string;
  /** 0..1 while ingesting. */
  readonly progress: number;
  /** Null until ingest has read the header. */
  readonly dims: Vec3 | null;
  readonly voxel: VoxelType | null;
  readonly spacing: Vec3 | null;
  readonly originalBytes: number;
  readonly compressedBytes: number;
  /** Why ingest failed, when it did. */
  readonly error: string | null;
}

export type PacketKind = 'coarse' | 'detail';

/**
 * One packet of the store. A `coarse` packet holds (a brick of) the low band
 * of the coarsest level L. A `detail` packet of level k holds the seven detail
 * subbands of cycle k inside one brick of B^3 level-k coefficient positions:
 * with the level-k low band it reconstructs level k-1 there.
 */
export interface PacketInfo {
  readonly level: number;
  readonly kind: PacketKind;
  readonly brick: Vec3;
  readonly offset: number;
  readonly length: number;
}

/** `GET /api/datasets/{id}`. */
export interface Manifest {
  readonly id: string;
  readonly name: string;
  readonly dims: Vec3;
  readonly voxel: VoxelType;
  readonly spacing: Vec3 | null;
  /** Position of voxel (0, 0, 0) in patient space, where known. */
  readonly origin: Vec3 | null;
  /** Directions of the voxel axes in patient space; null when unknown. */
  readonly orientation: Orientation | null;
  /** Number of cycles L: level 0 is full resolution, level L the coarsest band. */
  readonly levels: number;
  /** Brick edge B in coefficient positions. */
  readonly brick: number;
  readonly valueRange: readonly [number, number];
  /** Counts in equal bins over histogramRange. */
  readonly histogram: readonly number[];
  readonly histogramRange: readonly [number, number];
  readonly packets: readonly PacketInfo[];
  /** Free-form modality hint when the server knows it ("CT", "MR", ...). */
  readonly modality: string | null;
  /** The manifest as parsed JSON. */
  readonly raw: unknown;
  /** The manifest text exactly as received (the decoder checks its checksum). */
  readonly text: string;
}

/** Components per voxel. */
export function voxelComponents(v: VoxelType): number {
  return v === 'rgba8' ? 4 : v === 'rgbab64' ? 5 : 1;
}

/** Bytes per voxel in memory (little endian). */
export function voxelBytes(v: VoxelType): number {
  switch (v) {
    case 'u8':
    case 'i8':
      return 1;
    case 'i16':
    case 'u16':
      return 2;
    case 'i32':
    case 'u32':
    case 'f32':
    case 'rgba8':
      return 4;
    case 'rgbab64':
      return 10;
  }
}

/** The viewer's rendering modes (issue 04 item 3). */
export type RenderMode = 'slices' | 'raycast' | 'mip' | 'xray' | 'iso' | 'mpr';
export const RENDER_MODES: readonly RenderMode[] = ['slices', 'raycast', 'mip', 'xray', 'iso', 'mpr'];

/** Transparency of the `slices` mode: the paper's two kinds. */
export type Transparency = 'scalar' | 'binary';
export const TRANSPARENCIES: readonly Transparency[] = ['scalar', 'binary'];

/** True for the colour types (RGBA8 textures). */
export function isColour(v: VoxelType): boolean {
  return v === 'rgba8' || v === 'rgbab64';
}

/**
 * Bytes per texel of the texture a voxel type becomes: u8 and i8 (through a
 * 256-entry table over the value range) as R8; i16, u16, i32, u32 and f32
 * normalised over the value range as R16F; colour as RGBA8.
 */
export function texelBytes(v: VoxelType): number {
  return v === 'u8' || v === 'i8' ? 1 : isColour(v) ? 4 : 2;
}

/** True for integer voxel types (thresholds and windows step by 1). */
export function isIntegerVoxel(v: VoxelType): boolean {
  return v !== 'f32';
}

/** What texel values 0..1 stand for: u8 and colour as bytes, the rest over the value range. */
export function textureRange(v: VoxelType, valueRange: readonly [number, number]): readonly [number, number] {
  return v === 'u8' || v === 'rgba8' || v === 'rgbab64' ? [0, 255] : valueRange;
}
