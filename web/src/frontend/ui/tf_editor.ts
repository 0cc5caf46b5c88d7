/**
 * Transfer-function editor: the histogram (log counts) under the window,
 * the opacity curve with draggable control points, and the colour bar.
 */
import type { ControlPoint } from '../../base/transfer_function';
import { buildLut, evaluate, normalisePoints } from '../../base/transfer_function';

const BAR = 14;
const PAD = 6;

export class TfEditor {
  private points: ControlPoint[] = [];
  private histogram: readonly number[] = [];
  /** Histogram bins to show, as [lo, hi] fractions of the value range (the window). */
  private windowFrac: readonly [number, number] = [0, 1];
  private drag = -1;
  onChange: ((points: ControlPoint[]) => void) | null = null;

  constructor(private readonly canvas: HTMLCanvasElement) {
    canvas.addEventListener('pointerdown', (e) => this.down(e));
    canvas.addEventListener('pointermove', (e) => this.move(e));
    canvas.addEventListener('pointerup', () => (this.drag = -1));
    canvas.addEventListener('pointercancel', () => (this.drag = -1));
    canvas.addEventListener('dblclick', (e) => this.add(e));
    canvas.addEventListener('contextmenu', (e) => {
      e.preventDefault();
      this.remove(e);
    });
  }

  set(
    points: readonly ControlPoint[],
    histogram: readonly number[],
    windowFrac: readonly [number, number],
  ): void {
    this.points = normalisePoints(points);
    this.histogram = histogram;
    this.windowFrac = windowFrac;
    this.draw();
  }

  private get plotH(): number {
    return this.canvas.clientHeight - BAR - PAD * 3;
  }

  private toXY(p: ControlPoint): [number, number] {
    const w = this.canvas.clientWidth - PAD * 2;
    return [PAD + p.x * w, PAD + (1 - p.a) * this.plotH];
  }

  private fromEvent(e: MouseEvent): { x: number; a: number; px: number; py: number } {
    const r = this.canvas.getBoundingClientRect();
    const px = e.clientX - r.left;
    const py = e.clientY - r.top;
    const w = r.width - PAD * 2;
    return {
      x: Math.min(1, Math.max(0, (px - PAD) / w)),
      a: Math.min(1, Math.max(0, 1 - (py - PAD) / this.plotH)),
      px,
      py,
    };
  }

  private nearest(px: number, py: number): number {
    let best = -1;
    let bd = 100;
    this.points.forEach((p, i) => {
      const [x, y] = this.toXY(p);
      const d = (x - px) ** 2 + (y - py) ** 2;
      if (d < bd) {
        bd = d;
        best = i;
      }
    });
    return best;
  }

  private down(e: PointerEvent): void {
    if (e.button !== 0) return;
    const { px, py } = this.fromEvent(e);
    this.drag = this.nearest(px, py);
    if (this.drag >= 0) this.canvas.setPointerCapture(e.pointerId);
  }

  private move(e: PointerEvent): void {
    if (this.drag < 0) return;
    const { x, a } = this.fromEvent(e);
    const i = this.drag;
    const lo = i > 0 ? this.points[i - 1]!.x + 0.002 : 0;
    const hi = i < this.points.length - 1 ? this.points[i + 1]!.x - 0.002 : 1;
    const p = this.points[i]!;
    this.points[i] = { ...p, x: Math.min(hi, Math.max(lo, x)), a };
    this.draw();
    this.onChange?.(this.points.slice());
  }

  private add(e: MouseEvent): void {
    const { x, a, px, py } = this.fromEvent(e);
    if (this.nearest(px, py) >= 0) return;
    const c = evaluate(this.points, x);
    this.points = normalisePoints([...this.points, { ...c, x, a }]);
    this.draw();
    this.onChange?.(this.points.slice());
  }

  private remove(e: MouseEvent): void {
    const { px, py } = this.fromEvent(e);
    const i = this.nearest(px, py);
    if (i < 0 || this.points.length <= 2) return;
    this.points.splice(i, 1);
    this.draw();
    this.onChange?.(this.points.slice());
  }

  draw(): void {
    const c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const W = c.clientWidth || 272;
    const H = c.clientHeight || 132;
    if (c.width !== Math.round(W * dpr)) {
      c.width = Math.round(W * dpr);
      c.height = Math.round(H * dpr);
    }
    const g = c.getContext('2d');
    if (!g) return;
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, W, H);
    const w = W - PAD * 2;
    const ph = this.plotH;
    // Histogram of the windowed range, log scale.
    const h = this.histogram;
    if (h.length > 0) {
      const [f0, f1] = this.windowFrac;
      const cols = Math.floor(w);
      const vals: number[] = [];
      for (let i = 0; i < cols; i++) {
        const f = f0 + ((i + 0.5) / cols) * (f1 - f0);
        const bin = Math.floor(f * h.length);
        vals.push(bin >= 0 && bin < h.length ? Math.log1p(h[bin]!) : 0);
      }
      const mx = Math.max(1e-6, ...vals);
      g.fillStyle = '#2a313b';
      vals.forEach((v, i) => {
        const bh = (v / mx) * ph;
        g.fillRect(PAD + i, PAD + ph - bh, 1, bh);
      });
    }
    // Grid.
    g.strokeStyle = '#1c2129';
    g.lineWidth = 1;
    for (let i = 1; i < 4; i++) {
      g.beginPath();
      g.moveTo(PAD, PAD + (ph * i) / 4 + 0.5);
      g.lineTo(PAD + w, PAD + (ph * i) / 4 + 0.5);
      g.stroke();
    }
    // Colour bar from the LUT.
    const lut = buildLut(this.points);
    for (let i = 0; i < w; i++) {
      const k = Math.min(255, Math.floor((i / w) * 256)) * 4;
      g.fillStyle = `rgb(${lut[k]},${lut[k + 1]},${lut[k + 2]})`;
      g.fillRect(PAD + i, H - PAD - BAR, 1, BAR);
    }
    // Opacity curve, filled.
    g.beginPath();
    g.moveTo(PAD, PAD + ph);
    for (const p of this.points) {
      const [x, y] = this.toXY(p);
      g.lineTo(x, y);
    }
    g.lineTo(PAD + w, this.toXY(this.points[this.points.length - 1]!)[1]);
    g.lineTo(PAD + w, PAD + ph);
    g.closePath();
    g.fillStyle = 'rgba(255, 200, 87, 0.10)';
    g.fill();
    g.beginPath();
    this.points.forEach((p, i) => {
      const [x, y] = this.toXY(p);
      if (i === 0) g.moveTo(x, y);
      else g.lineTo(x, y);
    });
    g.strokeStyle = '#ffc857';
    g.lineWidth = 1.5;
    g.stroke();
    for (const p of this.points) {
      const [x, y] = this.toXY(p);
      g.beginPath();
      g.arc(x, y, 4.5, 0, Math.PI * 2);
      g.fillStyle = `rgb(${Math.round(p.r * 255)},${Math.round(p.g * 255)},${Math.round(p.b * 255)})`;
      g.fill();
      g.strokeStyle = '#e9edf2';
      g.lineWidth = 1.2;
      g.stroke();
    }
  }
}
