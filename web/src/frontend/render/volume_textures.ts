/**
 * The multi-resolution textures of the paper: a coarse context texture of
 * the whole volume and a fine ROI texture, each with its predecessor kept
 * for a short cross-fade when a refinement arrives. Owns the uniforms every
 * volume material shares.
 */
import * as THREE from 'three';
import type { Layer, TextureFormat, VolumeMessage } from '../../base/messages';
import type { Box, Vec3 } from '../../base/types';

export const FADE_MS = 350;

interface Placed {
  readonly tex: THREE.Data3DTexture;
  readonly level: number;
  /** Level-0 box it covers (clipped) and its unclipped footprint. */
  readonly box0: Box;
  readonly min: THREE.Vector3;
  readonly ext: THREE.Vector3;
  readonly in0: THREE.Vector3;
  readonly in1: THREE.Vector3;
  readonly texel: THREE.Vector3;
  readonly size: Vec3;
}

function makeTexture(format: TextureFormat, size: Vec3, data: ArrayBuffer): THREE.Data3DTexture {
  let tex: THREE.Data3DTexture;
  if (format === 'r8') {
    tex = new THREE.Data3DTexture(new Uint8Array(data), size[0], size[1], size[2]);
    tex.format = THREE.RedFormat;
    tex.type = THREE.UnsignedByteType;
  } else if (format === 'r16f') {
    tex = new THREE.Data3DTexture(new Uint16Array(data), size[0], size[1], size[2]);
    tex.format = THREE.RedFormat;
    tex.type = THREE.HalfFloatType;
    tex.internalFormat = 'R16F';
  } else {
    tex = new THREE.Data3DTexture(new Uint8Array(data), size[0], size[1], size[2]);
    tex.format = THREE.RGBAFormat;
    tex.type = THREE.UnsignedByteType;
  }
  tex.minFilter = THREE.LinearFilter;
  tex.magFilter = THREE.LinearFilter;
  tex.wrapS = tex.wrapT = tex.wrapR = THREE.ClampToEdgeWrapping;
  tex.unpackAlignment = 1;
  tex.generateMipmaps = false;
  tex.needsUpdate = true;
  return tex;
}

export type VolumeUniforms = Record<string, THREE.IUniform>;

export class VolumeTextures {
  readonly uniforms: VolumeUniforms;
  private ctx: Placed | null = null;
  private ctxPrev: Placed | null = null;
  private roi: Placed | null = null;
  private roiPrev: Placed | null = null;
  private ctxFadeStart = -Infinity;
  private roiFadeStart = -Infinity;
  private readonly dummy: THREE.Data3DTexture;
  private readonly lut: THREE.DataTexture;
  format: TextureFormat = 'r8';
  /** Texel value range of the current textures. */
  range: readonly [number, number] = [0, 255];

  constructor(private readonly dims: Vec3) {
    this.dummy = makeTexture('r8', [1, 1, 1], new Uint8Array(1).buffer);
    this.lut = new THREE.DataTexture(new Uint8Array(256 * 4), 256, 1, THREE.RGBAFormat);
    this.lut.minFilter = this.lut.magFilter = THREE.LinearFilter;
    this.lut.needsUpdate = true;
    const v = (): THREE.IUniform => ({ value: new THREE.Vector3() });
    this.uniforms = {
      uCtx: { value: this.dummy },
      uCtxPrev: { value: this.dummy },
      uRoi: { value: this.dummy },
      uRoiPrev: { value: this.dummy },
      uLut: { value: this.lut },
      uCtxMin: v(),
      uCtxExt: { value: new THREE.Vector3(1, 1, 1) },
      uCtxPrevMin: v(),
      uCtxPrevExt: { value: new THREE.Vector3(1, 1, 1) },
      uRoiMin: v(),
      uRoiExt: { value: new THREE.Vector3(1, 1, 1) },
      uRoiIn0: v(),
      uRoiIn1: v(),
      uRoiPrevMin: v(),
      uRoiPrevExt: { value: new THREE.Vector3(1, 1, 1) },
      uRoiPrevIn0: v(),
      uRoiPrevIn1: v(),
      uCtxFade: { value: 1 },
      uRoiFade: { value: 1 },
      uHasRoi: { value: false },
      uHasRoiPrev: { value: false },
      uCtxTexel: { value: new THREE.Vector3(0.01, 0.01, 0.01) },
      uRoiTexel: { value: new THREE.Vector3(0.01, 0.01, 0.01) },
      uWindow: { value: new THREE.Vector2(0, 1) },
      uTfWindow: { value: new THREE.Vector2(0, 1) },
      uThreshold: { value: 0.5 },
    };
  }

  get hasContext(): boolean {
    return this.ctx !== null;
  }
  get contextLevel(): number {
    return this.ctx?.level ?? -1;
  }
  /** Level shown inside the ROI (the ROI texture, or the context). */
  get roiLevel(): number {
    return this.roi && this.roi.level < this.contextLevel ? this.roi.level : this.contextLevel;
  }
  get roiBox(): Box | null {
    return this.roi?.box0 ?? null;
  }
  get contextSize(): Vec3 | null {
    return this.ctx?.size ?? null;
  }
  get roiSize(): Vec3 | null {
    return this.roi?.size ?? null;
  }

  setLut(rgba: Uint8Array): void {
    (this.lut.image.data as Uint8Array).set(rgba);
    this.lut.needsUpdate = true;
  }

  /** Takes a volume from the worker; the old texture fades out. */
  accept(m: VolumeMessage, now: number): void {
    this.format = m.format;
    this.range = m.range;
    const f = 2 ** m.level;
    const d = this.dims;
    const bl: Vec3 = [m.box0[0] / f, m.box0[1] / f, m.box0[2] / f];
    const placed: Placed = {
      tex: makeTexture(m.format, m.size, m.data),
      level: m.level,
      box0: m.box0,
      min: new THREE.Vector3((bl[0] * f) / d[0], (bl[1] * f) / d[1], (bl[2] * f) / d[2]),
      ext: new THREE.Vector3((m.size[0] * f) / d[0], (m.size[1] * f) / d[1], (m.size[2] * f) / d[2]),
      in0: new THREE.Vector3(m.box0[0] / d[0], m.box0[1] / d[1], m.box0[2] / d[2]),
      in1: new THREE.Vector3(m.box0[3] / d[0], m.box0[4] / d[1], m.box0[5] / d[2]),
      texel: new THREE.Vector3(f / d[0], f / d[1], f / d[2]),
      size: m.size,
    };
    this.place(m.layer, placed, now);
  }

  private place(layer: Layer, p: Placed, now: number): void {
    if (layer === 'context') {
      this.ctxPrev?.tex.dispose();
      // The very first texture appears at once: nothing to fade from.
      this.ctxPrev = this.ctx;
      this.ctx = p;
      this.ctxFadeStart = this.ctxPrev ? now : -Infinity;
    } else {
      this.roiPrev?.tex.dispose();
      this.roiPrev = this.roi;
      this.roi = p;
      this.roiFadeStart = now;
    }
    this.bind();
  }

  private bind(): void {
    const u = this.uniforms;
    const set = (name: string, v: THREE.Vector3): void => {
      (u[name]!.value as THREE.Vector3).copy(v);
    };
    if (this.ctx) {
      u['uCtx']!.value = this.ctx.tex;
      set('uCtxMin', this.ctx.min);
      set('uCtxExt', this.ctx.ext);
      set('uCtxTexel', this.ctx.texel);
    }
    const cp = this.ctxPrev ?? this.ctx;
    if (cp) {
      u['uCtxPrev']!.value = cp.tex;
      set('uCtxPrevMin', cp.min);
      set('uCtxPrevExt', cp.ext);
    }
    const roiUseful = this.roi !== null && this.roi.level < this.contextLevel;
    u['uHasRoi']!.value = roiUseful;
    if (this.roi && roiUseful) {
      u['uRoi']!.value = this.roi.tex;
      set('uRoiMin', this.roi.min);
      set('uRoiExt', this.roi.ext);
      set('uRoiIn0', this.roi.in0);
      set('uRoiIn1', this.roi.in1);
      set('uRoiTexel', this.roi.texel);
    }
    const rp = this.roiPrev;
    const prevUseful = rp !== null && rp.level < this.contextLevel;
    u['uHasRoiPrev']!.value = prevUseful;
    if (rp && prevUseful) {
      u['uRoiPrev']!.value = rp.tex;
      set('uRoiPrevMin', rp.min);
      set('uRoiPrevExt', rp.ext);
      set('uRoiPrevIn0', rp.in0);
      set('uRoiPrevIn1', rp.in1);
    }
  }

  /** Advances the fades; true while one is still running. */
  tick(now: number): boolean {
    const cf = Math.min(1, Math.max(0, (now - this.ctxFadeStart) / FADE_MS));
    const rf = Math.min(1, Math.max(0, (now - this.roiFadeStart) / FADE_MS));
    this.uniforms['uCtxFade']!.value = cf;
    this.uniforms['uRoiFade']!.value = rf;
    if (cf >= 1 && this.ctxPrev) {
      this.ctxPrev.tex.dispose();
      this.ctxPrev = null;
      this.bind();
    }
    if (rf >= 1 && this.roiPrev) {
      this.roiPrev.tex.dispose();
      this.roiPrev = null;
      this.bind();
    }
    return cf < 1 || rf < 1;
  }

  get fading(): boolean {
    return this.ctxPrev !== null || this.roiPrev !== null;
  }

  dispose(): void {
    for (const p of [this.ctx, this.ctxPrev, this.roi, this.roiPrev]) p?.tex.dispose();
    this.dummy.dispose();
    this.lut.dispose();
  }
}
