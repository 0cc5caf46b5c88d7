/**
 * Mouse, touch and keyboard on the view canvas. Gestures are turned into
 * calls on a small handler interface so the app decides what they mean in
 * each mode.
 */

export interface GestureHandler {
  /** A one-pointer drag started; returns the kind of drag it becomes. */
  begin(x: number, y: number, e: PointerEvent): DragKind;
  drag(kind: DragKind, x: number, y: number, dx: number, dy: number): void;
  end(kind: DragKind): void;
  wheel(x: number, y: number, delta: number, e: WheelEvent): void;
  pinch(scale: number, dx: number, dy: number): void;
  key(e: KeyboardEvent): boolean;
}

export type DragKind = 'rotate' | 'pan' | 'window' | 'roi' | 'cursor' | 'roi-draw' | 'oblique' | 'none';

export function attachInput(canvas: HTMLCanvasElement, h: GestureHandler): void {
  const pointers = new Map<number, { x: number; y: number }>();
  let kind: DragKind = 'none';
  let last = { x: 0, y: 0 };
  let pinchDist = 0;
  let pinchMid = { x: 0, y: 0 };
  const local = (e: PointerEvent | WheelEvent): { x: number; y: number } => {
    const r = canvas.getBoundingClientRect();
    return { x: e.clientX - r.left, y: e.clientY - r.top };
  };
  const two = (): [{ x: number; y: number }, { x: number; y: number }] => {
    const v = [...pointers.values()];
    return [v[0]!, v[1]!];
  };
  canvas.addEventListener('contextmenu', (e) => e.preventDefault());
  canvas.addEventListener('pointerdown', (e) => {
    canvas.focus({ preventScroll: true });
    canvas.setPointerCapture(e.pointerId);
    const p = local(e);
    pointers.set(e.pointerId, p);
    if (pointers.size === 2) {
      if (kind !== 'none') h.end(kind);
      kind = 'none';
      const [a, b] = two();
      pinchDist = Math.hypot(a.x - b.x, a.y - b.y);
      pinchMid = { x: (a.x + b.x) / 2, y: (a.y + b.y) / 2 };
      return;
    }
    if (pointers.size > 2) return;
    last = p;
    kind = h.begin(p.x, p.y, e);
  });
  canvas.addEventListener('pointermove', (e) => {
    if (!pointers.has(e.pointerId)) return;
    const p = local(e);
    pointers.set(e.pointerId, p);
    if (pointers.size === 2) {
      const [a, b] = two();
      const d = Math.hypot(a.x - b.x, a.y - b.y);
      const mid = { x: (a.x + b.x) / 2, y: (a.y + b.y) / 2 };
      if (pinchDist > 0) h.pinch(pinchDist / Math.max(1, d), mid.x - pinchMid.x, mid.y - pinchMid.y);
      pinchDist = d;
      pinchMid = mid;
      return;
    }
    if (kind === 'none') return;
    h.drag(kind, p.x, p.y, p.x - last.x, p.y - last.y);
    last = p;
  });
  const up = (e: PointerEvent): void => {
    pointers.delete(e.pointerId);
    if (pointers.size === 0) {
      if (kind !== 'none') h.end(kind);
      kind = 'none';
      pinchDist = 0;
    }
  };
  canvas.addEventListener('pointerup', up);
  canvas.addEventListener('pointercancel', up);
  canvas.addEventListener(
    'wheel',
    (e) => {
      e.preventDefault();
      const p = local(e);
      const delta = e.deltaMode === 1 ? e.deltaY * 16 : e.deltaY;
      h.wheel(p.x, p.y, delta, e);
    },
    { passive: false },
  );
  window.addEventListener('keydown', (e) => {
    const t = e.target as HTMLElement | null;
    if (t && (t.tagName === 'INPUT' || t.tagName === 'SELECT' || t.tagName === 'TEXTAREA')) return;
    if (h.key(e)) e.preventDefault();
  });
}
