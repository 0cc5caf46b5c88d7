/**
 * Loads the decoder ES module by URL (the WASM decoder of crates/wasm,
 * served next to the page as decoder/decoder.js with decoder/volstream_wasm.wasm)
 * and adapts it to VolumeDecoder.
 */
import type {
  DecoderModule,
  ModuleDecoderHandle,
  ModuleInstance,
  VolumeDecoder,
  VoxelArray,
} from '../base/decoder';
import type { Box, Manifest, VoxelType } from '../base/types';

export class DecoderError extends Error {
  constructor(message: string) {
    super(message);
    this.name = 'DecoderError';
  }
}

/** Name of the .wasm next to decoder.js. */
export const WASM_NAME = 'volstream_wasm.wasm';

function isModule(m: unknown): m is DecoderModule {
  return (
    typeof m === 'object' &&
    m !== null &&
    typeof (m as { loadVolstream?: unknown }).loadVolstream === 'function'
  );
}

const loaded = new Map<string, Promise<ModuleInstance>>();
/** The compiled .wasm of each decoder URL, for decode workers (a module posts without recompiling). */
const compiledModules = new Map<string, Promise<WebAssembly.Module | null>>();

/** The compiled .wasm beside the decoder module `url` once loaded, or null (a mock, a failed compile). */
export function compiledWasm(url: string): Promise<WebAssembly.Module | null> {
  return compiledModules.get(url) ?? Promise.resolve(null);
}

function message(e: unknown): string {
  return e instanceof Error ? e.message : String(e);
}

/**
 * Compiles the .wasm while it downloads (`compileStreaming`; a server that
 * does not say `application/wasm` gets the plain compile of the bytes).
 */
async function compileWasm(url: string): Promise<WebAssembly.Module> {
  const get = (): Promise<Response> =>
    fetch(url).then((r) => {
      if (!r.ok) throw new Error(`${url}: HTTP ${r.status}`);
      return r;
    });
  if (typeof WebAssembly.compileStreaming === 'function') {
    try {
      return await WebAssembly.compileStreaming(get());
    } catch (e) {
      if (!(e instanceof TypeError)) throw e;
    }
  }
  return WebAssembly.compile(await (await get()).arrayBuffer());
}

/**
 * The decoder module, loaded once per URL: its ES module imported and its
 * .wasm fetched and compiled at the same time. Called at page load (the
 * worker's `preload`), so the compile overlaps the manifest and the stream.
 */
export function loadDecoderModule(url: string): Promise<ModuleInstance> {
  let p = loaded.get(url);
  if (!p) {
    p = (async () => {
      const wasm = new URL(WASM_NAME, url).href;
      const compiled = compileWasm(wasm);
      compiled.catch(() => undefined); // reported below, after the module's own error
      compiledModules.set(
        url,
        compiled.catch(() => null),
      );
      let m: unknown;
      try {
        m = await import(/* @vite-ignore */ url);
      } catch (e) {
        throw new DecoderError(`cannot load the decoder module ${url}: ${message(e)}`);
      }
      if (!isModule(m)) throw new DecoderError(`${url} does not export loadVolstream`);
      // A failed compile (no .wasm beside a mock module, a bad file) hands
      // the module the plain fetch, so that it says what is wrong itself.
      const source = await compiled.catch(() => null);
      try {
        return await m.loadVolstream(
          source ??
            fetch(wasm).then((r) => {
              if (!r.ok) throw new Error(`${wasm}: HTTP ${r.status}`);
              return r;
            }),
        );
      } catch (e) {
        throw new DecoderError(`cannot instantiate the decoder: ${message(e)}`);
      }
    })();
    loaded.set(url, p);
    p.catch(() => loaded.delete(url));
  }
  return p;
}

/** Reinterprets little-endian bytes as the voxel type's array (copying if unaligned). */
export function asVoxelArray(a: VoxelArray, voxel: VoxelType): VoxelArray {
  if (!(a instanceof Uint8Array) || voxel === 'u8' || voxel === 'rgba8') return a;
  if (voxel === 'i8') return new Int8Array(a.buffer, a.byteOffset, a.byteLength);
  const size = voxel === 'f32' || voxel === 'i32' || voxel === 'u32' ? 4 : 2;
  const bytes = a.byteOffset % size === 0 ? a : a.slice();
  const n = bytes.byteLength / size;
  switch (voxel) {
    case 'i32':
      return new Int32Array(bytes.buffer, bytes.byteOffset, n);
    case 'u32':
      return new Uint32Array(bytes.buffer, bytes.byteOffset, n);
    case 'i16':
      return new Int16Array(bytes.buffer, bytes.byteOffset, n);
    case 'u16':
    case 'rgbab64':
      return new Uint16Array(bytes.buffer, bytes.byteOffset, n);
    case 'f32':
      return new Float32Array(bytes.buffer, bytes.byteOffset, n);
  }
}

const roi = (b: Box): { min: [number, number, number]; max: [number, number, number] } => ({
  min: [b[0], b[1], b[2]],
  max: [b[3], b[4], b[5]],
});

export class ModuleDecoder implements VolumeDecoder {
  constructor(
    private readonly handle: ModuleDecoderHandle,
    private readonly voxel: VoxelType,
  ) {}

  push(packetIndex: number, bytes: Uint8Array): void {
    let got: number;
    try {
      got = this.handle.pushPacket(bytes);
    } catch (e) {
      throw new DecoderError(`packet ${packetIndex}: ${message(e)}`);
    }
    if (got !== packetIndex) {
      throw new DecoderError(`the stream framed packet ${packetIndex}, but its bytes are packet ${got}`);
    }
  }

  completeLevel(b: Box): number {
    return this.handle.availableLevel(roi(b)) ?? -1;
  }

  /** A packet pushed before its coarser ones waits in the module until they arrive. */
  isDecoded(packetIndex: number): boolean {
    return this.handle.isDecoded?.(packetIndex) ?? true;
  }

  extract(b: Box, level: number): VoxelArray {
    try {
      // A view, not a copy: the caller packs it into a texture at once.
      const h = this.handle;
      const out = h.extractView ? h.extractView(roi(b), level) : h.extract(roi(b), level);
      return asVoxelArray(out.data, this.voxel);
    } catch (e) {
      throw new DecoderError(`extracting level ${level}: ${message(e)}`);
    }
  }

  dispose(): void {
    this.handle.free();
  }
}

/**
 * A decoder that is still being made: the session can be set up (and its
 * stream opened) before the WASM module is ready; calls before then throw.
 */
export class DeferredDecoder implements VolumeDecoder {
  private real: VolumeDecoder | null = null;
  private disposed = false;
  private readonly listeners: Array<() => void> = [];

  constructor(made: Promise<VolumeDecoder>) {
    made.then(
      (d) => {
        if (this.disposed) d.dispose();
        else {
          this.real = d;
          this.listeners.forEach((l) => d.listen?.(l));
        }
      },
      () => undefined, // the session's `ready` reports it
    );
  }

  private get d(): VolumeDecoder {
    if (!this.real) throw new DecoderError('the decoder is not ready');
    return this.real;
  }

  push(packetIndex: number, bytes: Uint8Array): void {
    this.d.push(packetIndex, bytes);
  }

  completeLevel(b: Box): number {
    return this.real ? this.real.completeLevel(b) : -1;
  }

  extract(b: Box, level: number): VoxelArray {
    return this.d.extract(b, level);
  }

  isDecoded(packetIndex: number): boolean {
    return this.real?.isDecoded?.(packetIndex) ?? this.real !== null;
  }

  settled(): Promise<void> {
    return this.real?.settled?.() ?? Promise.resolve();
  }

  listen(listener: () => void): void {
    this.listeners.push(listener);
    this.real?.listen?.(listener);
  }

  helpers(): { workers: number; decoded: number } {
    return this.real?.helpers?.() ?? { workers: 0, decoded: 0 };
  }

  dispose(): void {
    this.disposed = true;
    this.real?.dispose();
    this.real = null;
  }
}

/** The decoder module at `url` (loaded once) and its decoder for the manifest. */
export async function openModuleDecoder(url: string, manifest: Manifest): Promise<ModuleDecoderHandle> {
  const vs = await loadDecoderModule(url);
  try {
    return vs.decoder(manifest.text);
  } catch (e) {
    throw new DecoderError(`the decoder refused the manifest: ${message(e)}`);
  }
}
