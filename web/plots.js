// @ts-check
// The plots: speed, tension and margin over the station's clock or over chainage (uPlot).
import { $, kN } from "./common.js";
import { BIN_M, PLOT_POINTS, st } from "./state.js";
import { chainage, stationNow } from "./view.js";

export function push(t, x, speed, tension, margin) {
  const s = st.series;
  s.t.push(t);
  s.speed.push(speed);
  s.tension.push(tension === null || tension === undefined ? null : tension / 1000);
  s.margin.push(margin === null || margin === undefined ? null : margin / 1000);
  if (s.t.length > PLOT_POINTS) for (const k of Object.keys(s)) s[k].shift();
  if (speed !== null && x !== null && x !== undefined) {
    // Out and back are separate series over chainage (one would zigzag over the other); a
    // robot standing keeps the direction it last moved in.
    if (speed > 0.05) st.plotDir = "out";
    else if (speed < -0.05) st.plotDir = "back";
    const map = st.plotDir === "back" ? st.byChainageBack : st.byChainage;
    map.set(Math.round(x / BIN_M), [speed, tension === null || tension === undefined ? null : tension / 1000, margin === null || margin === undefined ? null : margin / 1000]);
  }
}

export function sample() {
  const now = performance.now();
  if (now - st.lastPlotAt < 1000) return;
  st.lastPlotAt = now;
  if (document.body.classList.contains("stale-data")) {
    push(stationNow(), null, null, null, null); // a gap, not the last values drawn on
  } else {
    push(stationNow(), chainage(), st.telemetry?.speed_m_min ?? null, st.control?.winch?.tension_n ?? null, st.control?.traction?.margin_n ?? null);
  }
  redrawPlots();
}

export const overChainage = () =>
  /** @type {HTMLInputElement | null} */ (document.querySelector('input[name="plot-x"]:checked'))?.value === "chainage";

export function makePlots() {
  const box = $("plots");
  box.innerHTML = "";
  // Three in a row on a wide box, filling it (the gap is 0.5 rem); one per row on a narrow one.
  const gap = 8;
  const width = Math.max(260, Math.floor(box.clientWidth > 900 ? (box.clientWidth - 2 * gap) / 3 : box.clientWidth));
  box.dataset.width = String(box.clientWidth);
  const byX = overChainage();
  st.plots = [
    ["speed m/min", "#6cf"],
    ["tension kN", "#fc6"],
    ["margin kN", "#7e7"],
  ].map(([label, stroke]) => {
    const div = document.createElement("div");
    box.appendChild(div);
    return new uPlot(
      {
        width,
        height: 150,
        scales: { x: { time: !byX } },
        axes: [
          { stroke: "#aaa", grid: { stroke: "#333" }, space: 90, values: byX ? (u, v) => v.map((x) => `${x} m`) : undefined },
          { stroke: "#aaa", grid: { stroke: "#333" } },
        ],
        legend: { show: true },
        series: byX
          ? [{ label: "chainage m" }, { label: `${label}, out`, stroke, width: 2, spanGaps: false }, { label: `${label}, back`, stroke: "#e8e", width: 2, dash: [6, 4], spanGaps: false }]
          : [{ label: "time" }, { label, stroke, width: 2, spanGaps: false }],
      },
      byX ? [[], [], []] : [[], []],
      div,
    );
  });
  redrawPlots();
}

export function redrawPlots() {
  if (!st.plots.length || typeof uPlot === "undefined") return;
  let xs;
  let cols;
  if (overChainage()) {
    const keys = [...new Set([...st.byChainage.keys(), ...st.byChainageBack.keys()])].sort((a, b) => a - b);
    xs = keys.map((k) => k * BIN_M);
    const col = (map, i) => keys.map((k) => map.get(k)?.[i] ?? null);
    st.plots.forEach((p, i) => p.setData([xs, col(st.byChainage, i), col(st.byChainageBack, i)]));
  } else {
    xs = st.series.t;
    cols = [st.series.speed, st.series.tension, st.series.margin];
    st.plots.forEach((p, i) => p.setData([xs, cols[i]]));
  }
  $("plots").dataset.points = String(xs.length);
}

for (const r of document.querySelectorAll('input[name="plot-x"]')) r.addEventListener("change", makePlots);
// Made again when the box's width changes (a window resized, a tablet turned), once it settles.
export let resizeTimer;
new ResizeObserver(() => {
  if ($("plots").dataset.width === String($("plots").clientWidth)) return;
  clearTimeout(resizeTimer);
  resizeTimer = setTimeout(makePlots, 150);
}).observe($("plots"));
