// @ts-check
// The strip's zoom: a 20 m clean on a 1500 m main is 13 px at the whole main, so the strip
// shows a stretch (zoom with the buttons, the wheel, two fingers, or drag to pan) and follows
// the robot by default; the minimap under it shows the whole main and where the stretch is.
import { $, num } from "./common.js";

/** The ladder of spans, m (the whole main is above them). */
const SPANS = [1000, 500, 200, 100, 50, 20, 10];

export const view = {
  /** @type {number | null} the span shown, m (null: the whole main) */
  span_m: null,
  /** @type {number | null} its centre, m (null: the robot's chainage) */
  center_m: null,
};

/** The stretch to show, [from, to] m, in a main `L` m long with the robot at `robot_m`. */
export function viewOf(L, robot_m) {
  if (view.span_m === null || view.span_m >= L) return [0, L];
  const c = view.center_m ?? robot_m ?? 0;
  const a = Math.min(Math.max(c - view.span_m / 2, 0), L - view.span_m);
  return [a, a + view.span_m];
}

function said(L) {
  const [a, b] = viewOf(L, null);
  $("zoom-said").textContent = view.span_m === null || view.span_m >= L
    ? "the whole main"
    : `${num(view.span_m, 0)} m shown${view.center_m === null ? ", following the robot" : ` around ${num((a + b) / 2, 0)} m`}`;
  $("zoom-follow").setAttribute("aria-pressed", String(view.center_m === null));
}

/** Zoom in (`dir` 1) or out (−1) one step of the ladder, about `at_m` if given. */
function zoom(dir, L, at_m = null) {
  const now = view.span_m ?? Infinity;
  const next = dir > 0 ? SPANS.find((s) => s < now && s < L) : [...SPANS].reverse().find((s) => s > now);
  view.span_m = next === undefined ? (dir > 0 ? view.span_m : null) : next;
  if (at_m !== null) view.center_m = at_m;
}

/** Wire the controls; `redraw` draws the strip again, `length` is the main's length now. */
export function wireStrip(redraw, length, robot) {
  const act = (f) => () => {
    f();
    said(length());
    redraw();
  };
  $("zoom-in").addEventListener("click", act(() => zoom(1, length())));
  $("zoom-out").addEventListener("click", act(() => zoom(-1, length())));
  $("zoom-follow").addEventListener("click", act(() => (view.center_m = null)));
  $("zoom-all").addEventListener("click", act(() => ((view.span_m = null), (view.center_m = null))));
  const strip = /** @type {SVGSVGElement} */ (/** @type {unknown} */ ($("strip")));
  // The chainage under a point of the strip.
  const at = (clientX) => {
    const r = strip.getBoundingClientRect();
    const [a, b] = viewOf(length(), robot());
    const w = Number(strip.dataset.w) || 1000;
    const u = ((clientX - r.left) / r.width) * w;
    return a + ((u - 10) / (w - 20)) * (b - a);
  };
  strip.addEventListener("wheel", (e) => {
    e.preventDefault();
    act(() => zoom(e.deltaY < 0 ? 1 : -1, length(), at(e.clientX)))();
  }, { passive: false });
  // Drag to pan; two fingers apart or together to zoom.
  /** @type {Map<number, number>} */
  const pointers = new Map();
  let pinch = 0;
  strip.addEventListener("pointerdown", (e) => {
    pointers.set(e.pointerId, e.clientX);
    strip.setPointerCapture(e.pointerId);
    if (pointers.size === 2) pinch = Math.abs([...pointers.values()].reduce((x, y) => x - y));
  });
  strip.addEventListener("pointermove", (e) => {
    const was = pointers.get(e.pointerId);
    if (was === undefined) return;
    pointers.set(e.pointerId, e.clientX);
    if (pointers.size === 2) {
      const d = Math.abs([...pointers.values()].reduce((x, y) => x - y));
      if (pinch && Math.abs(d - pinch) > 40) {
        act(() => zoom(d > pinch ? 1 : -1, length()))();
        pinch = d;
      }
      return;
    }
    if (view.span_m === null) return;
    const [a, b] = viewOf(length(), robot());
    const w = Number(strip.dataset.w) || 1000;
    const dm = ((e.clientX - was) / strip.getBoundingClientRect().width) * (b - a) * (w / (w - 20));
    view.center_m = (a + b) / 2 - dm;
    said(length());
    redraw();
  });
  for (const ev of ["pointerup", "pointercancel"]) strip.addEventListener(ev, (e) => {
    pointers.delete(/** @type {PointerEvent} */ (e).pointerId);
    pinch = 0;
  });
  said(length());
}
