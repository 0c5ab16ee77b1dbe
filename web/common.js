// @ts-check
// What the console (app.js) and the run report (report.js) share: the token, API calls,
// formatting in the units an operator uses, and the pipeline strip.

/**
 * The page's element with this id (the pages' ids are fixed: each one exists, and is an
 * input, a select, a button or a plain element, read through the fields they share).
 * @param {string} id
 * @returns {HTMLInputElement}
 */
export const $ = (id) => /** @type {HTMLInputElement} */ (document.getElementById(id));

// The token: from the address (`#token=…`, then taken out of the address bar so it is not
// shown over a shoulder), else this tab's session.
export function token() {
  const fromHash = new URLSearchParams(location.hash.slice(1)).get("token");
  if (fromHash) {
    localStorage.setItem("token", fromHash);
    history.replaceState(null, "", location.pathname + location.search);
  }
  return localStorage.getItem("token") ?? "";
}

export function setToken(t) {
  if (t) localStorage.setItem("token", t);
  else localStorage.removeItem("token");
}

// An API error: the server's JSON body is kept so its reason can be shown as it is.
export class ApiError extends Error {
  constructor(status, body) {
    super(describe(status, body));
    this.status = status;
    this.body = body;
  }
}

function describe(status, body) {
  if (!body || typeof body !== "object") return `HTTP ${status}`;
  const { error, reason } = body;
  let s = error || reason || `HTTP ${status}`;
  if (error && reason && !error.includes(reason)) s = reason.includes(error) ? reason : `${error}: ${reason}`;
  if (body.holder) s += ` (lease held by ${body.holder})`;
  if (body.failsafes?.length) s += ` [${body.failsafes.join(", ")}]`;
  return s;
}

/**
 * Call `/api/v1{path}`; resolves with the parsed JSON, rejects with an ApiError.
 * @param {string} path
 * @param {{ method?: string, body?: unknown }} [options]
 * @returns {Promise<any>}
 */
export async function api(path, { method = "GET", body } = {}) {
  /** @type {Record<string, string>} */
  const headers = { Authorization: `Bearer ${localStorage.getItem("token") ?? ""}` };
  if (body !== undefined) headers["content-type"] = "application/json";
  const r = await fetch(`/api/v1${path}`, {
    method,
    headers,
    cache: "no-store",
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  const text = await r.text();
  let parsed = null;
  try {
    parsed = text ? JSON.parse(text) : null;
  } catch {
    parsed = { error: text };
  }
  if (!r.ok) throw new ApiError(r.status, parsed);
  return parsed;
}

const dash = "—";
export function num(x, d = 1) {
  if (x === null || x === undefined || !Number.isFinite(Number(x))) return dash;
  const s = Number(x).toFixed(d);
  return /^-0(\.0*)?$/.test(s) ? s.slice(1) : s; // no "−0.00"
}
export const kN = (n, d = 2) => (n === null || n === undefined ? dash : num(n / 1000, d));

// Seconds as h:mm:ss.
export function hms(s) {
  if (s === null || s === undefined || !Number.isFinite(s)) return dash;
  s = Math.max(0, Math.round(s));
  const h = Math.floor(s / 3600);
  const m = Math.floor((s % 3600) / 60);
  const sec = s % 60;
  return `${h}:${String(m).padStart(2, "0")}:${String(sec).padStart(2, "0")}`;
}

export const clock = (ms) => (ms ? new Date(ms).toLocaleTimeString([], { hour12: false }) : dash);
export const dateTime = (ms) => (ms ? new Date(ms).toLocaleString([], { hour12: false }) : dash);

// Text that is safe inside HTML.
/** A snake_case kind in words, as an operator reads it: `emergency_stop` → "emergency stop". */
export const words = (kind) => String(kind ?? "").replaceAll("_", " ");

export function esc(s) {
  return String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
}

// The pipeline's elevation at each section boundary, m, from the slopes.
function elevations(sections) {
  const pts = [{ x: 0, z: 0 }];
  let x = 0;
  let z = 0;
  for (const s of sections) {
    x += s.length_m;
    z += s.length_m * Math.sin(((s.slope_deg ?? 0) * Math.PI) / 180);
    pts.push({ x, z });
  }
  return pts;
}

// The pipeline as a horizontal strip (SVG): chainage axis, elevation profile, diameter by
// section, diameter steps, bends when the profile has them, the stretches cleaned, the
// robot's position and the predicted reach. `marks` = { robot_m, reach_m, cleaned: [[from, to]],
// planned: [[from, to]], observations, view: [from_m, to_m] (the stretch shown; default the
// whole main), window: [from_m, to_m] (drawn as a frame: the minimap's) }.
export function pipelineStrip(svg, pipeline, marks = {}) {
  // As wide as it is shown (one unit a pixel), so a wide screen's strip is not letterboxed.
  const W = Math.max(400, Math.round(svg.clientWidth || 1000));
  svg.dataset.w = String(W);
  const H = 130;
  const L = pipeline?.length_m || 1;
  const [va, vb] = marks.view ?? [0, L];
  const X = (m) => 10 + ((Math.min(Math.max(m, va - (vb - va)), vb + (vb - va)) - va) / (vb - va)) * (W - 20);
  svg.dataset.viewFrom = String(va);
  svg.dataset.viewTo = String(vb);
  const parts = [];
  // Diameter band: thicker where the bore is wider.
  let x0 = 0;
  for (const s of pipeline?.sections ?? []) {
    const h = 14 + ((s.diameter_mm - 1200) / 200) * 16;
    parts.push(`<rect class="bore" x="${X(x0)}" y="${80 - h / 2}" width="${X(x0 + s.length_m) - X(x0)}" height="${h}">
      <title>${esc(`${num(x0, 0)}–${num(x0 + s.length_m, 0)} m: ⌀ ${num(s.diameter_mm, 0)} mm, slope ${num(s.slope_deg ?? 0, 1)}°`)}</title></rect>`);
    if (s.deposit === "tubercles") {
      parts.push(`<rect class="tubercles" x="${X(x0)}" y="${80 + h / 2 - 4}" width="${Math.max(1, X(x0 + s.length_m) - X(x0))}" height="4">
        <title>${esc(`${num(x0, 0)}–${num(x0 + s.length_m, 0)} m: tubercles (tuberculated cast iron)`)}</title></rect>`);
    }
    if (s.tether_mu !== undefined && s.tether_mu !== null && s.tether_mu > 0.1) {
      parts.push(`<rect class="dirty" x="${X(x0)}" y="66" width="${Math.max(1, X(x0 + s.length_m) - X(x0))}" height="4">
        <title>${esc(`${num(x0, 0)}–${num(x0 + s.length_m, 0)} m: dirty wall, tether friction ${num(s.tether_mu, 2)}`)}</title></rect>`);
    }
    if (s.bend_deg) {
      const bx = X(x0 + s.length_m);
      parts.push(`<path class="bend" d="M${bx - 5},58 L${bx},50 L${bx + 5},58 Z"><title>bend ${num(s.bend_deg, 0)}° ${esc(s.bend_plane ?? "")}</title></path>`);
    }
    x0 += s.length_m;
  }
  for (const [from, to] of marks.planned ?? []) {
    parts.push(`<rect class="planned" x="${X(from)}" y="97" width="${Math.max(1, X(to) - X(from))}" height="5"><title>to clean ${num(from, 0)}–${num(to, 0)} m</title></rect>`);
  }
  // Coverage by metre, from the station (cleaned, partly, skipped; by shape as well as colour:
  // a full bar, a bar as high as the share cleaned, an empty dashed box), else what was swept.
  if (marks.coverage) {
    for (const c of coverageRuns(marks.coverage)) {
      const x = X(c.from_m);
      const w = Math.max(1, X(c.to_m) - x);
      const said = `${num(c.from_m, 0)}–${num(c.to_m, 0)} m: ${c.kind === "skipped" ? "skipped" : c.kind === "cleaned" ? "cleaned" : `partly cleaned, ${num(c.fraction * 100, 0)} %`}${c.planned ? "" : " (not planned)"}`;
      const h = c.kind === "partly" ? Math.max(2, 9 * c.fraction) : 9;
      parts.push(`<rect class="cov-${c.kind}" data-kind="${c.kind}" x="${x}" y="${104 - h}" width="${w}" height="${h}"><title>${esc(said)}</title></rect>`);
    }
  } else {
    for (const [from, to] of marks.cleaned ?? []) {
      parts.push(`<rect class="cleaned" x="${X(from)}" y="95" width="${Math.max(1, X(to) - X(from))}" height="9"><title>swept ${num(from, 1)}–${num(to, 1)} m</title></rect>`);
    }
  }
  for (const o of marks.observations ?? []) {
    const ox = X(o.chainage_m);
    const said = `${o.code.replaceAll("_", " ")} at ${num(o.chainage_m, 1)} m${o.note ? `: ${o.note}` : ""} (${o.who})`;
    parts.push(`<path class="observation" data-code="${esc(o.code)}" d="M${ox - 5},40 L${ox + 5},40 L${ox},48 Z"><title>${esc(said)}</title></path>`);
    // Zoomed in, each says what it is without a hover (a tablet has none).
    if (vb - va <= 200) parts.push(`<text class="observation" x="${ox}" y="36">${esc(o.code.replaceAll("_", " "))}</text>`);
  }
  for (const d of pipeline?.diameter_steps ?? []) {
    parts.push(`<line class="step" x1="${X(d.chainage_m)}" x2="${X(d.chainage_m)}" y1="64" y2="96"><title>diameter step ${num(d.height_mm, 0)} mm at ${num(d.chainage_m, 0)} m</title></line>`);
  }
  // Elevation profile above the band, scaled to its own range.
  const el = elevations(pipeline?.sections ?? []);
  const zs = el.map((p) => p.z);
  const zmin = Math.min(...zs);
  const zmax = Math.max(...zs);
  const Z = (z) => (zmax - zmin < 0.01 ? 30 : 44 - ((z - zmin) / (zmax - zmin)) * 30);
  parts.push(`<polyline class="elevation" points="${el.map((p) => `${X(p.x)},${Z(p.z)}`).join(" ")}"><title>elevation ${num(zmin, 1)} to ${num(zmax, 1)} m</title></polyline>`);
  // Chainage axis, its ticks for the stretch shown.
  const span = vb - va;
  const tick = span > 1000 ? 250 : span > 400 ? 100 : span > 100 ? 50 : span > 40 ? 10 : span > 15 ? 5 : 1;
  for (let m = Math.ceil(va / tick) * tick; m <= vb + 1e-9; m += tick) {
    // The labels at the strip's ends are kept inside it.
    const anchor = X(m) < 30 ? ` style="text-anchor: start"` : X(m) > W - 30 ? ` style="text-anchor: end"` : "";
    parts.push(`<line class="tick" x1="${X(m)}" x2="${X(m)}" y1="108" y2="113"/><text class="tick" x="${X(m)}" y="125"${anchor}>${m} m</text>`);
  }
  if (marks.window) {
    const [wa, wb] = marks.window;
    parts.push(`<rect class="window" x="${X(wa)}" y="2" width="${Math.max(2, X(wb) - X(wa))}" height="${H - 4}"><title>shown above: ${num(wa, 0)}–${num(wb, 0)} m</title></rect>`);
  }
  if (marks.reach_m !== null && marks.reach_m !== undefined) {
    const rx = X(marks.reach_m);
    const tx = Math.min(Math.max(rx, 45), W - 45);
    parts.push(`<line class="reach" x1="${rx}" x2="${rx}" y1="48" y2="108"/><text class="reach" x="${tx}" y="46">reach ${num(marks.reach_m, 0)} m</text>`);
  }
  if (marks.robot_m !== null && marks.robot_m !== undefined) {
    const rx = X(marks.robot_m);
    const tx = Math.min(Math.max(rx, 30), W - 30); // the label stays inside the strip
    parts.push(`<path class="robot" d="M${rx - 7},70 L${rx + 7},80 L${rx - 7},90 Z"/><text class="robot" x="${tx}" y="62">${num(marks.robot_m, 1)} m</text>`);
  }
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  // What lies outside the stretch shown is cut at its ends.
  const clip = `clip-${svg.id || "strip"}`;
  svg.innerHTML = `<defs><clipPath id="${clip}"><rect x="4" y="0" width="${W - 8}" height="${H}"/></clipPath></defs><g clip-path="url(#${clip})">${parts.join("")}</g>`;
}

/** Bins of a run's coverage joined into runs of one kind (and one tenth cleaned, if partly). */
export function coverageRuns(bins) {
  const out = [];
  for (const b of bins) {
    // Ahead of the robot (or beyond where its run ended) a planned metre is still to clean.
    const kind = b.cleaned_fraction >= 0.95 ? "cleaned" : b.cleaned_fraction < 0.05 ? (b.planned && b.reached !== false ? "skipped" : null) : "partly";
    if (!kind) continue;
    const fraction = Math.round(b.cleaned_fraction * 10) / 10;
    const last = out[out.length - 1];
    if (last && last.kind === kind && last.to_m === b.from_m && last.planned === b.planned && (kind !== "partly" || last.fraction === fraction)) last.to_m = b.to_m;
    else out.push({ kind, from_m: b.from_m, to_m: b.to_m, planned: b.planned, fraction });
  }
  return out;
}

// The stretches a mission's clean steps cover, and how much of them is done, given the step
// in progress and the robot's chainage.
export function cleanedStretches(steps, stepIndex, chainage, finished) {
  const planned = [];
  const cleaned = [];
  (steps ?? []).forEach((s, i) => {
    if (s.kind !== "clean") return;
    const lo = Math.min(s.from_m, s.to_m);
    const hi = Math.max(s.from_m, s.to_m);
    planned.push([lo, hi]);
    if (finished || i < stepIndex) cleaned.push([lo, hi]);
    else if (i === stepIndex && chainage !== null && chainage !== undefined && chainage > lo) cleaned.push([lo, Math.min(chainage, hi)]);
  });
  return { planned, cleaned };
}
