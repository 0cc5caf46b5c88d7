/**
 * The three.js side: one WebGL2 renderer, the volume box for the ray-cast
 * modes, the slice stacks, the MPR planes and the ROI box. Renders on
 * demand (and continuously only while fading or spinning), at reduced
 * resolution while the user drags.
 */
import * as THREE from 'three';
import type { VolumeMessage } from '../../base/messages';
import {
  applyTranspose,
  displayRotation,
  mprLayout,
  worldAxes,
  type Columns,
  type MprLayout,
  type MprViewName,
} from '../../base/orientation';
import type { Box, Manifest, Orientation, RenderMode, Transparency, Vec3 } from '../../base/types';
import { isColour } from '../../base/types';
import {
  glsl_boxVertex,
  glsl_lighting,
  glsl_planeFragment,
  glsl_planeVertex,
  glsl_raycastFragment,
  glsl_sampleVolume,
  glsl_slicesFragment,
  glsl_volumeUniforms,
} from './glsl';
import { Orbit, defaultCamera } from './orbit';
import { buildStacks, type Stack } from './slices';
import { VolumeTextures } from './volume_textures';

export interface RenderParams {
  readonly mode: RenderMode;
  readonly transparency: Transparency;
  readonly opacity: number;
  /** Threshold in texture units. */
  readonly threshold: number;
  /** Display window [low, high] in texture units. */
  readonly window: readonly [number, number];
  /** Range the transfer function spans, in texture units. */
  readonly tfWindow: readonly [number, number];
  /** X-ray exposure: the film response is 1 - exp(-gain * mean windowed value). */
  readonly xrayGain: number;
  readonly lut: Uint8Array;
  readonly shade: boolean;
  readonly seed: number;
  /** ROI in level-0 voxels (drawn as a box / rectangles). */
  readonly roi: Box | null;
  readonly showRoi: boolean;
  /** "W 1600  L 300 HU": the display window, drawn in the view's corner. */
  readonly windowLabel: string;
  /** MPR crosshair in level-0 voxels. */
  readonly cursor: Vec3;
  readonly oblique: readonly [number, number];
}

export type MprView = 'axial' | 'coronal' | 'sagittal' | 'oblique';
export const MPR_VIEWS: readonly MprView[] = ['axial', 'coronal', 'sagittal', 'oblique'];
export const MPR_COLORS: Record<MprView, string> = {
  axial: '#e0524a',
  coronal: '#4fb86a',
  sagittal: '#e2c044',
  oblique: '#5aa0e6',
};

/** A plane in normalised volume coordinates: p = origin + u * axisU + v * axisV, u, v in [0, 1]. */
export interface PlaneMap {
  readonly origin: THREE.Vector3;
  readonly axisU: THREE.Vector3;
  readonly axisV: THREE.Vector3;
  /** Viewport in CSS pixels, origin top-left. */
  readonly rect: { x: number; y: number; w: number; h: number };
}

const BACKGROUND = new THREE.Color(0x0b0d11);

export class Viewer {
  readonly renderer: THREE.WebGLRenderer;
  readonly camera = new THREE.PerspectiveCamera(30, 1, 0.01, 50);
  readonly orbit = new Orbit(defaultCamera());
  readonly scene = new THREE.Scene();
  readonly volume = new THREE.Group();
  textures: VolumeTextures | null = null;
  /** Model extent per axis (largest = 1). */
  readonly extent = new THREE.Vector3(1, 1, 1);
  private dims: Vec3 = [1, 1, 1];
  private rgba = false;
  /** Patient orientation of the dataset (null: voxel axes are world axes). */
  private orientation: Orientation | null = null;
  /** Physical voxel axes to world (RAS when oriented), flip included. */
  private rotation: Columns = [
    [1, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
  ];
  /** The MPR views' directions for the current orientation and flip. */
  mpr: Record<MprViewName, MprLayout> = mprLayout(null, false);
  private params: RenderParams | null = null;
  private boxMesh: THREE.Mesh | null = null;
  private rayMaterials = new Map<string, THREE.ShaderMaterial>();
  private sliceMaterial: THREE.ShaderMaterial | null = null;
  private sliceMesh: THREE.Mesh | null = null;
  private stacks: Stack[] | null = null;
  private stackKey = '';
  private planeMaterial: THREE.ShaderMaterial | null = null;
  private planeMesh: THREE.Mesh | null = null;
  private planeScene = new THREE.Scene();
  private planeCamera = new THREE.OrthographicCamera(-1, 1, 1, -1, 0, 1);
  private roiLines: THREE.LineSegments;
  private pending = false;
  private lastFrame = 0;
  private interactUntil = 0;
  private scale = 1;
  frames = 0;
  fps = 0;
  lastFrameMs = 0;
  /** GPU time of the last measured frame (fence to completion), ms. */
  gpuFrameMs = 0;
  /** Render scale: fixed when `fixedQuality`, else adapted to the GPU time. */
  quality = 1;
  fixedQuality = false;
  /** True on a software rasteriser (SwiftShader, llvmpipe). */
  readonly software: boolean;
  private fence: { sync: WebGLSync; t: number; first: boolean } | null = null;
  private firstImage = false;
  /** The next fence is the first image's: its completion is marked. */
  private firstFence = false;
  /** The first frame with data has been drawn (its GPU work is done). */
  firstImageDrawn = false;
  /** Called after each frame. */
  onFrame: (() => void) | null = null;
  planes: Record<MprView, PlaneMap> | null = null;
  readonly maxTextureSize: number;

  constructor(
    readonly canvas: HTMLCanvasElement,
    private readonly overlay: HTMLCanvasElement,
  ) {
    this.renderer = new THREE.WebGLRenderer({
      canvas,
      antialias: false,
      alpha: false,
      powerPreference: 'high-performance',
      preserveDrawingBuffer: true,
    });
    this.renderer.setClearColor(BACKGROUND, 1);
    this.renderer.autoClear = true;
    const gl = this.renderer.getContext() as WebGL2RenderingContext;
    this.maxTextureSize = gl.getParameter(gl.MAX_3D_TEXTURE_SIZE) as number;
    const info = gl.getExtension('WEBGL_debug_renderer_info');
    const renderer = String(
      info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER),
    );
    this.software = /swiftshader|llvmpipe|software/i.test(renderer);
    this.quality = this.software ? 0.5 : 1;
    this.volume.matrixAutoUpdate = false;
    this.scene.add(this.volume);
    const edges = new THREE.EdgesGeometry(new THREE.BoxGeometry(1, 1, 1));
    this.roiLines = new THREE.LineSegments(
      edges,
      new THREE.LineBasicMaterial({ color: 0xffc857, transparent: true, opacity: 0.85, depthTest: false }),
    );
    this.roiLines.renderOrder = 10;
    this.roiLines.visible = false;
    this.volume.add(this.roiLines);
    const frame = new THREE.LineSegments(
      edges,
      new THREE.LineBasicMaterial({ color: 0x5a6270, transparent: true, opacity: 0.35, depthWrite: false }),
    );
    // Drawn first: the volume composites over it.
    frame.renderOrder = -1;
    this.volume.add(frame);
  }

  /** Shown turned over (180° about A-P when oriented, about x otherwise), see ViewState.flip. */
  get flipped(): boolean {
    return this.flip;
  }
  set flipped(v: boolean) {
    if (v === this.flip) return;
    this.flip = v;
    this.updateTransform();
    this.requestRender();
  }
  private flip = false;

  /** True when the dataset says how its voxel axes lie in the patient. */
  get oriented(): boolean {
    return this.orientation !== null;
  }

  /** volume.matrix = rotation (voxel axes to world, flip) · scale (extent). */
  private updateTransform(): void {
    this.rotation = displayRotation(this.orientation, this.flip);
    const r = this.rotation;
    const e = this.extent;
    this.volume.matrix.set(
      r[0][0] * e.x,
      r[1][0] * e.y,
      r[2][0] * e.z,
      0,
      r[0][1] * e.x,
      r[1][1] * e.y,
      r[2][1] * e.z,
      0,
      r[0][2] * e.x,
      r[1][2] * e.y,
      r[2][2] * e.z,
      0,
      0,
      0,
      0,
      1,
    );
    this.volume.updateMatrixWorld(true);
    this.mpr = mprLayout(this.orientation, this.flip);
  }

  /** A world direction in the volume's own (physical, unscaled) axes. */
  private toVolumeAxes(v: THREE.Vector3): THREE.Vector3 {
    const r = applyTranspose(this.rotation, [v.x, v.y, v.z]);
    return new THREE.Vector3(r[0], r[1], r[2]);
  }

  /**
   * Compiles the shaders of a mode before any dataset is known (page load),
   * so the first image does not wait for them: the programs stay in three's
   * cache and the dataset's materials, made the same way, find them there.
   */
  warmUp(mode: RenderMode): void {
    // Data on screen: its frame has compiled them. Before the dataset is
    // known, placeholder textures; after, the dataset's (the same programs).
    if (this.textures?.hasContext) return;
    this.textures ??= new VolumeTextures([1, 1, 1]);
    const mats =
      mode === 'slices' ? [this.sliceMat()] : mode === 'mpr' ? [this.planeMat()] : [this.rayMaterial(mode)];
    const warm = new THREE.Scene();
    const geometry = new THREE.BoxGeometry(1, 1, 1);
    for (const mat of mats) {
      const mesh = new THREE.Mesh(geometry, mat);
      mesh.frustumCulled = false;
      warm.add(mesh);
    }
    // One real draw into a 1-pixel corner: software GL (SwiftShader) builds
    // its draw routines at the first draw, not at link time.
    const t0 = performance.now();
    this.camera.position.set(0, 0, 3);
    this.camera.lookAt(0, 0, 0);
    this.camera.updateMatrixWorld();
    this.renderer.setScissorTest(true);
    this.renderer.setScissor(0, 0, 1, 1);
    this.renderer.setViewport(0, 0, 1, 1);
    this.renderer.render(warm, this.camera);
    this.renderer.setScissorTest(false);
    performance.measure('volstream:warm-up', { start: t0, end: performance.now() });
    geometry.dispose();
  }

  /** Sets up for a dataset: extent from dims and spacing, fresh textures. */
  setDataset(m: Manifest): void {
    this.textures?.dispose();
    this.dims = m.dims;
    const rgba = isColour(m.voxel);
    const sameShaders = rgba === this.rgba;
    this.rgba = rgba;
    this.orientation = m.orientation;
    this.textures = new VolumeTextures(m.dims);
    const sp = m.spacing ?? [1, 1, 1];
    const phys = [m.dims[0] * sp[0], m.dims[1] * sp[1], m.dims[2] * sp[2]];
    const mx = Math.max(...phys);
    this.extent.set(phys[0]! / mx, phys[1]! / mx, phys[2]! / mx);
    this.updateTransform();
    const mats = [...this.rayMaterials.values(), this.sliceMaterial, this.planeMaterial];
    if (sameShaders) {
      // Same programs: point the materials at the new textures' uniforms.
      for (const mat of mats) {
        if (!mat) continue;
        for (const [k, u] of Object.entries(this.textures.uniforms)) mat.uniforms[k] = u;
      }
    } else {
      for (const mat of mats) mat?.dispose();
      this.rayMaterials.clear();
      this.sliceMaterial = null;
      this.planeMaterial = null;
    }
    this.stackKey = '';
    this.requestRender();
  }

  accept(m: VolumeMessage): void {
    if (!this.textures) return;
    // The first image (the overview) is drawn at once, not at the next
    // animation frame, and at the current render scale: a lower scale for
    // it would resize the drawing buffer twice, which costs more on
    // software GL than the pixels it saves (measured: 250-700 ms).
    const first = !this.textures.hasContext;
    this.textures.accept(m, performance.now());
    if (first && this.params) {
      if (this.pending) cancelAnimationFrame(this.raf);
      this.frame(performance.now());
      return;
    }
    this.requestRender();
  }

  setParams(p: RenderParams): void {
    this.params = p;
    this.textures?.setLut(p.lut);
    this.requestRender();
  }

  /** Marks the user as interacting: render at half resolution for a moment. */
  interacting(): void {
    this.interactUntil = performance.now() + 250;
    this.requestRender();
  }

  resize(): void {
    this.requestRender();
  }

  requestRender(): void {
    if (this.pending) return;
    this.pending = true;
    this.raf = requestAnimationFrame((t) => this.frame(t));
  }
  private raf = 0;

  private commonDefines(): Record<string, string> {
    return this.rgba ? { RGBA_VOLUME: '1' } : {};
  }

  private rayMaterial(mode: RenderMode): THREE.ShaderMaterial {
    const define =
      mode === 'mip' ? 'MODE_MIP' : mode === 'xray' ? 'MODE_XRAY' : mode === 'iso' ? 'MODE_ISO' : 'MODE_DVR';
    let m = this.rayMaterials.get(define);
    if (!m) {
      m = new THREE.ShaderMaterial({
        glslVersion: THREE.GLSL3,
        defines: { ...this.commonDefines(), [define]: '1' },
        uniforms: {
          ...this.textures!.uniforms,
          uCameraMC: { value: new THREE.Vector3() },
          uOrtho: { value: false },
          uViewDirMC: { value: new THREE.Vector3(0, 0, -1) },
          uStep: { value: 0.004 },
          uRefStep: { value: 1 / 256 },
          uSeed: { value: 1 },
          uShade: { value: true },
          uIsoColor: { value: new THREE.Color(0xefe6d6) },
          uLightDirMC: { value: new THREE.Vector3(0, 0, 1) },
          uScaleMC: { value: this.extent },
          uXrayGain: { value: 3 },
        },
        vertexShader: glsl_boxVertex,
        fragmentShader: glsl_volumeUniforms + glsl_sampleVolume + glsl_lighting + glsl_raycastFragment,
        side: THREE.BackSide,
        transparent: true,
        depthWrite: false,
        depthTest: false,
        blending: THREE.CustomBlending,
        blendSrc: THREE.OneFactor,
        blendDst: THREE.OneMinusSrcAlphaFactor,
      });
      this.rayMaterials.set(define, m);
    }
    return m;
  }

  private sliceMat(): THREE.ShaderMaterial {
    if (!this.sliceMaterial) {
      this.sliceMaterial = new THREE.ShaderMaterial({
        glslVersion: THREE.GLSL3,
        defines: this.commonDefines(),
        uniforms: {
          ...this.textures!.uniforms,
          uBinary: { value: false },
          uAlpha: { value: 0.05 },
          uRoiDensity: { value: 1 },
          uShade: { value: true },
          uCameraMC: { value: new THREE.Vector3() },
          uLightDirMC: { value: new THREE.Vector3(0, 0, 1) },
          uScaleMC: { value: this.extent },
          uXrayGain: { value: 3 },
        },
        vertexShader: glsl_boxVertex,
        fragmentShader: glsl_volumeUniforms + glsl_sampleVolume + glsl_lighting + glsl_slicesFragment,
        side: THREE.DoubleSide,
        transparent: true,
        blending: THREE.CustomBlending,
        blendSrc: THREE.OneFactor,
        blendDst: THREE.OneMinusSrcAlphaFactor,
      });
    }
    return this.sliceMaterial;
  }

  private planeMat(): THREE.ShaderMaterial {
    if (!this.planeMaterial) {
      this.planeMaterial = new THREE.ShaderMaterial({
        glslVersion: THREE.GLSL3,
        defines: this.commonDefines(),
        uniforms: {
          ...this.textures!.uniforms,
          uOrigin: { value: new THREE.Vector3() },
          uAxisU: { value: new THREE.Vector3() },
          uAxisV: { value: new THREE.Vector3() },
          uBackground: { value: new THREE.Color(0x050608) },
        },
        vertexShader: glsl_planeVertex,
        fragmentShader: glsl_volumeUniforms + glsl_sampleVolume + glsl_planeFragment,
        depthTest: false,
        depthWrite: false,
      });
    }
    return this.planeMaterial;
  }

  private frame(now: number): void {
    this.pending = false;
    const p = this.params;
    const tx = this.textures;
    const w = this.canvas.clientWidth;
    const h = this.canvas.clientHeight;
    this.pollFence();
    const scale = (now < this.interactUntil ? 0.5 : 1) * this.quality;
    if (w === 0 || h === 0) return;
    const dpr = Math.min(window.devicePixelRatio || 1, 1.5) * scale;
    if (scale !== this.scale || this.renderer.getPixelRatio() !== dpr) {
      this.scale = scale;
      this.renderer.setPixelRatio(dpr);
    }
    const size = this.renderer.getSize(new THREE.Vector2());
    if (size.x !== w || size.y !== h) this.renderer.setSize(w, h, false);
    const dt = this.lastFrame ? now - this.lastFrame : 16;
    let again = false;
    if (tx) again = tx.tick(now) || again;
    if (this.orbit.tick(Math.min(dt, 100))) again = true;
    const t0 = performance.now();
    if (!p || !tx || !tx.hasContext) {
      this.renderer.setScissorTest(false);
      this.renderer.clear();
      this.clearOverlay();
    } else {
      if (!this.firstImage) performance.mark('volstream:first-frame-start');
      if (p.mode === 'mpr') this.renderMpr(p, w, h);
      else this.render3D(p, w, h);
      if (!this.firstImage) {
        this.firstImage = true;
        performance.mark('volstream:first-frame');
        this.firstFence = true;
      }
    }
    this.lastFrameMs = performance.now() - t0;
    this.startFence();
    this.lastFrame = now;
    this.frames++;
    if (scale < this.quality) again = true; // come back at full resolution
    this.onFrame?.();
    if (again) this.requestRender();
    else this.lastFrame = 0;
  }

  /** Starts timing the GPU work just submitted (one frame in flight). */
  private startFence(): void {
    if (this.fence) return;
    const gl = this.renderer.getContext() as WebGL2RenderingContext;
    const sync = gl.fenceSync(gl.SYNC_GPU_COMMANDS_COMPLETE, 0);
    if (!sync) return;
    gl.flush();
    this.fence = { sync, t: performance.now(), first: this.firstFence };
    this.firstFence = false;
    const poll = (): void => {
      if (this.pollFence()) return;
      setTimeout(poll, 4);
    };
    setTimeout(poll, 0);
  }

  /** True when no fence is pending (it completed now or earlier). */
  private pollFence(): boolean {
    const f = this.fence;
    if (!f) return true;
    const gl = this.renderer.getContext() as WebGL2RenderingContext;
    const st = gl.clientWaitSync(f.sync, 0, 0);
    if (st === gl.TIMEOUT_EXPIRED) return false;
    gl.deleteSync(f.sync);
    this.fence = null;
    if (f.first) {
      performance.mark('volstream:first-frame-done');
      this.firstImageDrawn = true;
    }
    const ms = performance.now() - f.t + this.lastFrameMs;
    this.gpuFrameMs = ms;
    this.fps = 1000 / Math.max(1, ms);
    if (!this.fixedQuality && performance.now() >= this.interactUntil) this.adapt(ms);
    this.onFrame?.();
    return true;
  }

  /** Lowers the render scale when frames are slow, raises it when fast. */
  private adapt(ms: number): void {
    const q = this.quality;
    if (ms > 140 && q > 0.3) this.quality = Math.max(0.3, q * 0.75);
    else if (ms < 25 && q < 1) this.quality = Math.min(1, q / 0.75);
    if (this.quality !== q) this.requestRender();
  }

  private render3D(p: RenderParams, w: number, h: number): void {
    const tx = this.textures!;
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.orbit.apply(this.camera);
    this.renderer.setScissorTest(false);
    this.renderer.setViewport(0, 0, w, h);
    const camMC = this.volume.worldToLocal(this.camera.position.clone());
    // A headlight a little above and right of the eye, in the volume's own
    // axes (it may be turned over), then to model units.
    const light = this.toVolumeAxes(new THREE.Vector3(0.35, 0.45, 1).applyQuaternion(this.camera.quaternion));
    const lightMC = new THREE.Vector3(
      light.x / this.extent.x,
      light.y / this.extent.y,
      light.z / this.extent.z,
    ).normalize();
    tx.uniforms['uWindow']!.value = new THREE.Vector2(p.window[0], p.window[1]);
    tx.uniforms['uTfWindow']!.value = new THREE.Vector2(p.tfWindow[0], p.tfWindow[1]);
    tx.uniforms['uThreshold']!.value = p.threshold;
    if (this.boxMesh) this.boxMesh.visible = false;
    if (this.sliceMesh) this.sliceMesh.visible = false;
    if (p.mode === 'slices') {
      const mat = this.sliceMat();
      const stacks = this.ensureStacks();
      // The view direction along the volume's own axes (it may be turned over).
      const localDir = this.toVolumeAxes(this.camera.position.clone().sub(this.volume.position));
      const dir = [localDir.x, localDir.y, localDir.z];
      let axis = 0;
      for (let a = 1; a < 3; a++) if (Math.abs(dir[a]!) > Math.abs(dir[axis]!)) axis = a;
      const st = stacks[axis]!;
      st.geometry.setIndex(dir[axis]! > 0 ? st.ascending : st.descending);
      if (!this.sliceMesh) {
        this.sliceMesh = new THREE.Mesh(st.geometry, mat);
        this.sliceMesh.frustumCulled = false;
        this.volume.add(this.sliceMesh);
      }
      this.sliceMesh.geometry = st.geometry;
      this.sliceMesh.material = mat;
      this.sliceMesh.visible = true;
      const binary = p.transparency === 'binary';
      mat.uniforms['uBinary']!.value = binary;
      mat.uniforms['uAlpha']!.value = p.opacity;
      mat.uniforms['uRoiDensity']!.value = st.roiDensity;
      mat.uniforms['uShade']!.value = p.shade;
      (mat.uniforms['uCameraMC']!.value as THREE.Vector3).copy(camMC);
      (mat.uniforms['uLightDirMC']!.value as THREE.Vector3).copy(lightMC);
      mat.transparent = !binary;
      mat.depthWrite = binary;
      mat.depthTest = binary;
      mat.blending = binary ? THREE.NoBlending : THREE.CustomBlending;
    } else {
      const mat = this.rayMaterial(p.mode);
      if (!this.boxMesh) {
        this.boxMesh = new THREE.Mesh(new THREE.BoxGeometry(1, 1, 1), mat);
        this.boxMesh.frustumCulled = false;
        this.volume.add(this.boxMesh);
      }
      this.boxMesh.material = mat;
      this.boxMesh.visible = true;
      (mat.uniforms['uCameraMC']!.value as THREE.Vector3).copy(camMC);
      (mat.uniforms['uLightDirMC']!.value as THREE.Vector3).copy(lightMC);
      // About one sample per fine voxel along the ray, capped for speed.
      let fine = Math.max(...(tx.contextSize ?? [64, 64, 64]));
      const rs = tx.roiSize;
      const rb = tx.roiBox;
      if (rs && rb && tx.roiLevel < tx.contextLevel) {
        for (let i = 0; i < 3; i++)
          fine = Math.max(fine, (rs[i]! * this.dims[i]!) / Math.max(1, rb[i + 3]! - rb[i]!));
      }
      const samples = Math.min(this.scale < 1 ? 160 : 640, Math.max(64, fine * 1.2));
      mat.uniforms['uStep']!.value = 1 / samples;
      mat.uniforms['uSeed']!.value = p.seed;
      mat.uniforms['uShade']!.value = p.shade;
      mat.uniforms['uXrayGain']!.value = p.xrayGain;
    }
    this.roiLines.visible = p.showRoi && p.roi !== null;
    if (p.roi) this.placeRoiLines(p.roi);
    this.renderer.render(this.scene, this.camera);
    this.drawOverlay3D(w, h, p.mode === 'raycast' || p.mode === 'iso' ? '' : p.windowLabel);
  }

  private ensureStacks(): Stack[] {
    const tx = this.textures!;
    const ctx = tx.contextSize ?? [1, 1, 1];
    const rb = tx.roiLevel < tx.contextLevel ? tx.roiBox : null;
    const d = this.dims;
    const roiN: Box | null = rb
      ? [rb[0] / d[0], rb[1] / d[1], rb[2] / d[2], rb[3] / d[0], rb[4] / d[1], rb[5] / d[2]]
      : null;
    const key = JSON.stringify([
      ctx,
      roiN,
      rb ? tx.roiSize : null,
      this.quality >= 0.9,
      this.quality >= 0.45,
    ]);
    if (!this.stacks || key !== this.stackKey) {
      this.stacks?.forEach((s) => s.geometry.dispose());
      const maxSlices = this.quality >= 0.9 ? 512 : this.quality >= 0.45 ? 192 : 96;
      this.stacks = buildStacks({ ctxSize: ctx, roi: roiN, roiSize: rb ? tx.roiSize : null, maxSlices });
      this.stackKey = key;
    }
    return this.stacks;
  }

  private placeRoiLines(roi: Box): void {
    const d = this.dims;
    const s = [(roi[3] - roi[0]) / d[0], (roi[4] - roi[1]) / d[1], (roi[5] - roi[2]) / d[2]];
    const c = [
      (roi[3] + roi[0]) / 2 / d[0] - 0.5,
      (roi[4] + roi[1]) / 2 / d[1] - 0.5,
      (roi[5] + roi[2]) / 2 / d[2] - 0.5,
    ];
    this.roiLines.scale.set(s[0]!, s[1]!, s[2]);
    this.roiLines.position.set(c[0]!, c[1]!, c[2]);
  }

  /** Normalised volume coordinates to world. */
  toWorld(p: THREE.Vector3): THREE.Vector3 {
    return this.volume.localToWorld(p.clone().subScalar(0.5));
  }

  /** World to normalised volume coordinates. */
  toVolume(p: THREE.Vector3): THREE.Vector3 {
    return this.volume.worldToLocal(p.clone()).addScalar(0.5);
  }

  // ---- MPR ---------------------------------------------------------------

  /** Plane maps for a viewport split 2x2 (axial, coronal / sagittal, oblique). */
  layoutPlanes(p: RenderParams, w: number, h: number): Record<MprView, PlaneMap> {
    const d = this.dims;
    const c = new THREE.Vector3(
      (p.cursor[0] + 0.5) / d[0],
      (p.cursor[1] + 0.5) / d[1],
      (p.cursor[2] + 0.5) / d[2],
    );
    const e = this.extent;
    const hw = Math.floor(w / 2);
    const hh = Math.floor(h / 2);
    const rects = {
      axial: { x: 0, y: 0, w: hw, h: hh },
      coronal: { x: hw, y: 0, w: w - hw, h: hh },
      sagittal: { x: 0, y: hh, w: hw, h: h - hh },
      oblique: { x: hw, y: hh, w: w - hw, h: h - hh },
    };
    // Physical unit directions of each view (screen right, screen up) and the centre.
    const yawR = (p.oblique[0] * Math.PI) / 180;
    const pitchR = (p.oblique[1] * Math.PI) / 180;
    const n = new THREE.Vector3(
      Math.sin(yawR) * Math.cos(pitchR),
      -Math.cos(yawR) * Math.cos(pitchR),
      Math.sin(pitchR),
    );
    const ou = new THREE.Vector3(0, 0, 1).cross(n);
    if (ou.lengthSq() < 1e-6) ou.set(1, 0, 0);
    ou.normalize();
    const ov = n.clone().cross(ou).normalize();
    if (this.oriented) {
      // Patient world: yaw 0, pitch 0 is a coronal plane seen from the front
      // (screen right = the patient's left), as the coronal view.
      for (const a of [ou, ov]) a.set(-a.x, -a.y, a.z);
    }
    const vec = (v: Vec3): THREE.Vector3 => new THREE.Vector3(v[0], v[1], v[2]);
    const ax = (i: number): number => e.getComponent(i);
    const plane = (
      view: MprViewName,
    ): {
      u: THREE.Vector3;
      v: THREE.Vector3;
      size: [number, number];
      centre: THREE.Vector3;
    } => {
      const l = this.mpr[view];
      const centre = new THREE.Vector3(0.5, 0.5, 0.5);
      centre.setComponent(l.normalAxis, c.getComponent(l.normalAxis));
      return { u: vec(l.right), v: vec(l.up), size: [ax(l.rightAxis), ax(l.upAxis)], centre };
    };
    const defs: Record<
      MprView,
      { u: THREE.Vector3; v: THREE.Vector3; size: [number, number]; centre: THREE.Vector3 }
    > = {
      axial: plane('axial'),
      coronal: plane('coronal'),
      sagittal: plane('sagittal'),
      // The oblique plane is set in the displayed world: back to the volume's axes.
      oblique: {
        u: this.toVolumeAxes(ou),
        v: this.toVolumeAxes(ov),
        size: [e.length(), e.length()],
        centre: c.clone(),
      },
    };
    const out = {} as Record<MprView, PlaneMap>;
    for (const view of MPR_VIEWS) {
      const def = defs[view];
      const r = rects[view];
      const margin = 0.94;
      const s = Math.max(def.size[0] / (r.w * margin), def.size[1] / (r.h * margin));
      // Physical extent shown across the viewport, then to normalised coordinates.
      const au = def.u
        .clone()
        .multiplyScalar(r.w * s)
        .divide(e);
      const av = def.v
        .clone()
        .multiplyScalar(r.h * s)
        .divide(e);
      const origin = def.centre.clone().addScaledVector(au, -0.5).addScaledVector(av, -0.5);
      out[view] = { origin, axisU: au, axisV: av, rect: r };
    }
    return out;
  }

  private renderMpr(p: RenderParams, w: number, h: number): void {
    const tx = this.textures!;
    tx.uniforms['uWindow']!.value = new THREE.Vector2(p.window[0], p.window[1]);
    const mat = this.planeMat();
    if (!this.planeMesh) {
      this.planeMesh = new THREE.Mesh(new THREE.PlaneGeometry(1, 1), mat);
      this.planeMesh.frustumCulled = false;
      this.planeScene.add(this.planeMesh);
    }
    this.planeMesh.material = mat;
    this.planes = this.layoutPlanes(p, w, h);
    this.renderer.setScissorTest(true);
    for (const view of MPR_VIEWS) {
      const pl = this.planes[view];
      const r = pl.rect;
      const y = h - r.y - r.h;
      this.renderer.setViewport(r.x, y, r.w, r.h);
      this.renderer.setScissor(r.x, y, r.w, r.h);
      (mat.uniforms['uOrigin']!.value as THREE.Vector3).copy(pl.origin);
      (mat.uniforms['uAxisU']!.value as THREE.Vector3).copy(pl.axisU);
      (mat.uniforms['uAxisV']!.value as THREE.Vector3).copy(pl.axisV);
      this.renderer.render(this.planeScene, this.planeCamera);
    }
    this.renderer.setScissorTest(false);
    this.drawOverlayMpr(p, w, h);
  }

  /** Normalised volume position under a CSS pixel of an MPR view, or null. */
  mprPick(x: number, y: number): { view: MprView; p: THREE.Vector3 } | null {
    if (!this.planes) return null;
    for (const view of MPR_VIEWS) {
      const pl = this.planes[view];
      const r = pl.rect;
      if (x < r.x || x >= r.x + r.w || y < r.y || y >= r.y + r.h) continue;
      const u = (x - r.x) / r.w;
      const v = 1 - (y - r.y) / r.h;
      const p = pl.origin.clone().addScaledVector(pl.axisU, u).addScaledVector(pl.axisV, v);
      return { view, p };
    }
    return null;
  }

  /** CSS pixel of a normalised position in an MPR view. */
  mprProject(view: MprView, p: THREE.Vector3): [number, number] {
    const pl = this.planes![view];
    const d = p.clone().sub(pl.origin);
    const u = d.dot(pl.axisU) / pl.axisU.lengthSq();
    const v = d.dot(pl.axisV) / pl.axisV.lengthSq();
    return [pl.rect.x + u * pl.rect.w, pl.rect.y + (1 - v) * pl.rect.h];
  }

  // ---- 2-D overlay ------------------------------------------------------

  private overlayContext(w: number, h: number): CanvasRenderingContext2D | null {
    const o = this.overlay;
    const dpr = window.devicePixelRatio || 1;
    if (o.width !== Math.round(w * dpr) || o.height !== Math.round(h * dpr)) {
      o.width = Math.round(w * dpr);
      o.height = Math.round(h * dpr);
    }
    const g = o.getContext('2d');
    if (!g) return null;
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    return g;
  }

  private clearOverlay(): void {
    this.overlayContext(this.overlay.clientWidth, this.overlay.clientHeight);
  }

  private drawOverlay3D(w: number, h: number, windowLabel: string): void {
    const g = this.overlayContext(w, h);
    if (!g) return;
    if (windowLabel) {
      g.font = '600 12px Inter, system-ui, sans-serif';
      g.fillStyle = '#c9d1dc';
      g.textAlign = 'right';
      g.fillText(windowLabel, w - 12, h - 14);
      g.textAlign = 'start';
    }
    // Orientation marker in the corner: the patient's R, A, S (oriented
    // volumes, as Slicer's), else the voxel axes X, Y, Z. Axes pointing
    // away are drawn first and dimmer.
    const o = new THREE.Vector2(52, h - 52);
    const inv = this.camera.quaternion.clone().invert();
    const axes = worldAxes(this.orientation, this.flip).map((a) => ({
      ...a,
      v: new THREE.Vector3(a.dir[0], a.dir[1], a.dir[2]).applyQuaternion(inv),
    }));
    axes.sort((p, q) => p.v.z - q.v.z);
    g.lineWidth = 2.5;
    g.font = '700 12px Inter, system-ui, sans-serif';
    g.textAlign = 'center';
    g.textBaseline = 'middle';
    g.fillStyle = 'rgba(11, 13, 17, 0.55)';
    g.beginPath();
    g.arc(o.x, o.y, 44, 0, Math.PI * 2);
    g.fill();
    for (const a of axes) {
      g.globalAlpha = a.v.z < -0.2 ? 0.55 : 1;
      g.strokeStyle = a.colour;
      g.fillStyle = a.colour;
      g.beginPath();
      g.moveTo(o.x, o.y);
      g.lineTo(o.x + a.v.x * 28, o.y - a.v.y * 28);
      g.stroke();
      g.fillText(a.label, o.x + a.v.x * 37, o.y - a.v.y * 37);
    }
    g.globalAlpha = 1;
    g.textAlign = 'start';
    g.textBaseline = 'alphabetic';
  }

  private drawOverlayMpr(p: RenderParams, w: number, h: number): void {
    const g = this.overlayContext(w, h);
    if (!g || !this.planes) return;
    const d = this.dims;
    const c = new THREE.Vector3(
      (p.cursor[0] + 0.5) / d[0],
      (p.cursor[1] + 0.5) / d[1],
      (p.cursor[2] + 0.5) / d[2],
    );
    const names: readonly MprViewName[] = ['axial', 'coronal', 'sagittal'];
    for (const view of MPR_VIEWS) {
      const r = this.planes[view].rect;
      // The top row sits under the page's title bar.
      const top = r.y + (r.y === 0 ? 44 : 4);
      g.save();
      g.beginPath();
      g.rect(r.x, r.y, r.w, r.h);
      g.clip();
      const [cx, cy] = this.mprProject(view, c);
      g.lineWidth = 1;
      if (view !== 'oblique') {
        // The other two views' planes cross this one along the remaining voxel axis.
        const n = this.mpr[view].normalAxis;
        for (const other of names) {
          if (other === view) continue;
          const axis = 3 - n - this.mpr[other].normalAxis;
          if (axis < 0 || axis > 2 || axis === n) continue;
          const dir = new THREE.Vector3().setComponent(axis, 1);
          const a = this.mprProject(view, c.clone().addScaledVector(dir, -2));
          const b = this.mprProject(view, c.clone().addScaledVector(dir, 2));
          g.strokeStyle = MPR_COLORS[other];
          g.globalAlpha = 0.8;
          g.beginPath();
          // Leave a gap around the centre so the point itself stays visible.
          const len = Math.hypot(b[0] - a[0], b[1] - a[1]) || 1;
          const ux = (b[0] - a[0]) / len;
          const uy = (b[1] - a[1]) / len;
          g.moveTo(a[0], a[1]);
          g.lineTo(cx - ux * 10, cy - uy * 10);
          g.moveTo(cx + ux * 10, cy + uy * 10);
          g.lineTo(b[0], b[1]);
          g.stroke();
        }
      }
      g.globalAlpha = 1;
      if (p.showRoi && p.roi && view !== 'oblique') {
        const rb = p.roi;
        const lo = new THREE.Vector3(rb[0] / d[0], rb[1] / d[1], rb[2] / d[2]);
        const hi = new THREE.Vector3(rb[3] / d[0], rb[4] / d[1], rb[5] / d[2]);
        const n = this.mpr[view].normalAxis;
        const inside = c.getComponent(n) >= lo.getComponent(n) && c.getComponent(n) <= hi.getComponent(n);
        const [x0, y0] = this.mprProject(view, lo);
        const [x1, y1] = this.mprProject(view, hi);
        g.strokeStyle = '#ffc857';
        g.setLineDash(inside ? [] : [4, 4]);
        g.globalAlpha = inside ? 0.95 : 0.5;
        g.lineWidth = 1.5;
        g.strokeRect(Math.min(x0, x1), Math.min(y0, y1), Math.abs(x1 - x0), Math.abs(y1 - y0));
        g.setLineDash([]);
        g.globalAlpha = 1;
      }
      // Frame and label.
      g.strokeStyle = MPR_COLORS[view];
      g.lineWidth = 2;
      g.beginPath();
      g.moveTo(r.x + 1, top - 3);
      g.lineTo(r.x + 60, top - 3);
      g.stroke();
      g.font = '600 12px Inter, system-ui, sans-serif';
      g.fillStyle = MPR_COLORS[view];
      let label: string;
      if (view === 'oblique') {
        label = `Oblique  ${Math.round(p.oblique[0])}° / ${Math.round(p.oblique[1])}°`;
      } else {
        const n = this.mpr[view].normalAxis;
        const title = view[0]!.toUpperCase() + view.slice(1);
        label = `${title}  ${'xyz'[n]} ${p.cursor[n]! + 1}/${d[n]}`;
      }
      g.fillText(label, r.x + 8, top + 13);
      {
        g.font = '500 11px Inter, system-ui, sans-serif';
        g.fillStyle = '#aab4c2';
        g.textAlign = 'right';
        g.fillText(p.windowLabel, r.x + r.w - 8, r.y + r.h - 10);
        g.textAlign = 'start';
      }
      // Orientation markers at the middle of each edge (patient directions).
      const mk = view === 'oblique' ? null : this.mpr[view].markers;
      if (mk) {
        g.font = '700 13px Inter, system-ui, sans-serif';
        g.fillStyle = '#e8ecf2';
        g.shadowColor = 'rgba(0, 0, 0, 0.9)';
        g.shadowBlur = 3;
        g.textBaseline = 'middle';
        g.textAlign = 'left';
        g.fillText(mk.left, r.x + 8, r.y + r.h / 2);
        g.textAlign = 'right';
        g.fillText(mk.right, r.x + r.w - 8, r.y + r.h / 2);
        g.textAlign = 'center';
        g.fillText(mk.top, r.x + r.w / 2, top + 13);
        g.fillText(mk.bottom, r.x + r.w / 2, r.y + r.h - 12);
        g.textAlign = 'start';
        g.textBaseline = 'alphabetic';
        g.shadowBlur = 0;
      }
      g.restore();
    }
    // Split lines.
    g.strokeStyle = '#1f242c';
    g.lineWidth = 2;
    g.beginPath();
    g.moveTo(Math.floor(w / 2), 0);
    g.lineTo(Math.floor(w / 2), h);
    g.moveTo(0, Math.floor(h / 2));
    g.lineTo(w, Math.floor(h / 2));
    g.stroke();
  }

  dispose(): void {
    this.textures?.dispose();
    this.renderer.dispose();
  }
}
