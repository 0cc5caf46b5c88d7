import { describe, expect, it } from 'vitest';
import { DEFAULT_STATE, formatUrlState, parseUrlState } from '../src/base/url_state';

describe('URL state', () => {
  it('reads the example link of issue 04', () => {
    const { state, notices } = parseUrlState(
      '?dataset=ID&mode=slices&transparency=binary&threshold=90&roi=1,2,3,40,50,60',
    );
    expect(notices).toEqual([]);
    expect(state.dataset).toBe('ID');
    expect(state.mode).toBe('slices');
    expect(state.transparency).toBe('binary');
    expect(state.threshold).toBe(90);
    expect(state.roi).toEqual([1, 2, 3, 40, 50, 60]);
  });

  it('keeps an access token through a round trip', () => {
    const { state } = parseUrlState('?dataset=d&token=abc-123_XYZ.456~789');
    expect(state.token).toBe('abc-123_XYZ.456~789');
    expect(parseUrlState(`?${formatUrlState(state)}`).state.token).toBe('abc-123_XYZ.456~789');
    expect(parseUrlState('?token=').state.token).toBeNull();
  });

  it('ignores unknown parameters silently', () => {
    const { state, notices } = parseUrlState('?foo=bar&mode=mip&utm_source=x');
    expect(notices).toEqual([]);
    expect(state.mode).toBe('mip');
  });

  it('falls back to defaults with a notice for bad values', () => {
    const { state, notices } = parseUrlState(
      '?mode=hologram&transparency=half&opacity=3&threshold=abc&roi=1,2,3&tf=neon&wl=0,40&camera=1,2&spin=maybe&seed=-1',
    );
    expect(state.mode).toBe(DEFAULT_STATE.mode);
    expect(state.transparency).toBe(DEFAULT_STATE.transparency);
    expect(state.opacity).toBe(DEFAULT_STATE.opacity);
    expect(state.threshold).toBeNull();
    expect(state.roi).toBeNull();
    expect(state.tf).toBeNull();
    expect(state.windowLevel).toBeNull();
    expect(state.camera).toBeNull();
    expect(state.spin).toBe(false);
    expect(notices).toHaveLength(10);
    expect(notices[0]).toMatch(/mode=hologram/);
  });

  it('rejects inverted ROIs', () => {
    const { state, notices } = parseUrlState('?roi=10,0,0,5,5,5');
    expect(state.roi).toBeNull();
    expect(notices[0]).toMatch(/roi/);
  });

  it('round-trips every field', () => {
    const s = {
      ...DEFAULT_STATE,
      dataset: 'ct head',
      mode: 'iso' as const,
      transparency: 'binary' as const,
      opacity: 0.25,
      threshold: -400.5,
      tf: 'ct-lung' as const,
      tfPoints: [
        { x: 0, r: 0, g: 0, b: 0, a: 0 },
        { x: 0.5, r: 1, g: 0, b: 0, a: 0.2 },
        { x: 1, r: 1, g: 1, b: 1, a: 1 },
      ],
      windowLevel: { width: 400, center: 40 },
      roi: [1, 2, 3, 4, 5, 6] as const,
      camera: { quaternion: [0, 0.6, 0, 0.8] as const, distance: 2.5, target: [0.1, 0, -0.1] as const },
      spin: true,
      flip: true,
      shade: false,
      cursor: [10, 20, 30] as const,
      oblique: [45, -10] as const,
      seed: 7,
      api: 'http://127.0.0.1:9/api',
      decoder: '/x/decoder.js',
      maxTexture: 64,
      budget: 2.5,
      quality: 0.5,
    };
    const q = formatUrlState(s);
    expect(q).toContain('roi=1,2,3,4,5,6');
    const back = parseUrlState(q);
    expect(back.notices).toEqual([]);
    expect(back.state).toEqual(s);
  });

  it('writes the short form for defaults', () => {
    expect(formatUrlState({ ...DEFAULT_STATE, dataset: 'a' })).toBe('dataset=a&mode=raycast');
  });
});
