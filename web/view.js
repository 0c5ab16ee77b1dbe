// @ts-check
// What the station says, on screen: telemetry, the control core (traction, winch, alarms,
// mission), the link and its staleness, the alarm banner and the ordered recovery steps.
import { $, api, num, kN, hms, clock, esc, pipelineStrip, cleanedStretches, words } from "./common.js";
import { act, canCommand, refreshControls, toast } from "./controls.js";
import { loadRuns } from "./missions.js";
import { sample } from "./plots.js";
import { loadStatus } from "./socket.js";
import { STALE_SOCKET_MS, STALE_TELEMETRY_MS, st } from "./state.js";
import { viewOf, wireStrip } from "./strip.js";

// ---------- telemetry ----------

export function onTelemetry(t) {
  st.telemetry = t;
  st.telemetryAt = performance.now();
  $("chainage").textContent = num(chainage(), 2);
  $("top-chainage").textContent = num(chainage(), 1);
  $("speed").textContent = num(t.speed_m_min, 2);
  $("mode").textContent = t.mode;
  $("robot-time").textContent = num(t.robot_time_s, 2);
  $("failsafes").textContent = t.failsafes.length ? t.failsafes.map(words).join(", ") : "none";
  $("failsafes").className = t.failsafes.length ? "bad-text" : "";
  $("pitch").textContent = num(t.pitch_deg, 1);
  $("roll").textContent = num(t.roll_deg, 1);
  $("arm").textContent = num(t.arm_rpm, 0);
  $("jet").textContent = num(t.jet_pressure_bar, 0);
  $("voltage").textContent = num(t.supply_voltage_v, 0);
  $("power").textContent = num(t.supply_power_w / 1000, 2);
  $("temps").textContent = t.cabin_temp_c.map((c) => num(c, 0)).join(" / ");
  $("leak").textContent = t.leak ? "WET" : "dry";
  $("leak").className = t.leak ? "bad-text" : "";
  $("slip").textContent = num(t.slip_ratio * 100, 1);
  drawWheels(t);
  renderRobotBadge();
  sample();
}

/** The station's clock at `ms` (UNIX ms), heard now. @param {number} ms */
export function heard(ms) {
  st.stationMs = ms;
  st.stationMsAt = performance.now();
}

/** The station's clock now, UNIX s: its latest word, and the time passed here since. */
export function stationNow() {
  return st.stationMs ? (st.stationMs + performance.now() - st.stationMsAt) / 1000 : Date.now() / 1000;
}

export function chainage() {
  return st.control?.traction?.chainage_m ?? st.telemetry?.odometry_m ?? null;
}

// Wheels 1–3 front, 4–6 rear, at φ, φ−120°, φ+120° clockwise from the top (MODEL.md), φ = roll.
export function drawWheels(t) {
  const parts = [];
  const v = t.speed_m_min;
  /** @type {[string, number, number][]} */
  const frames = [["front", 100, 0], ["rear", 300, 3]];
  frames.forEach(([label, cx, first]) => {
    parts.push(`<circle class="pipe" cx="${cx}" cy="100" r="78"/><text class="frame" x="${cx}" y="104">${label}</text>`);
    [0, -120, 120].forEach((off, i) => {
      const w = t.wheels[first + i];
      if (!w) return;
      const a = ((t.roll_deg + off) * Math.PI) / 180;
      const x = cx + 62 * Math.sin(a);
      const y = 100 - 62 * Math.cos(a);
      const load = Math.min(1, w.normal_force_n / 6000);
      const slip = Math.abs(w.speed_m_min) > 0.05 ? (w.speed_m_min - v) / Math.abs(w.speed_m_min) : 0;
      const warn = Math.abs(slip) > 0.1;
      parts.push(`<g class="wheel${warn ? " slipping" : ""}" transform="translate(${x},${y}) rotate(${(a * 180) / Math.PI})">
        <rect x="-13" y="-7" width="26" height="14" rx="3" style="fill: hsl(${200 - load * 200}, 70%, 45%)"/></g>
        <text class="wnum" x="${x}" y="${y + 4}">${first + i + 1}</text>
        <text class="wval" x="${x}" y="${y + (y < 100 ? -12 : 22)}">${num(w.normal_force_n / 1000, 2)} kN${warn ? ` slip ${num(slip * 100, 0)}%` : ""}</text>
        <title>wheel ${first + i + 1}: wall ${num(w.normal_force_n, 0)} N, ${num(w.speed_m_min, 2)} m/min, torque ${num(w.torque_nm, 0)} N·m, compression ${num(w.compression_mm, 1)} mm</title>`);
    });
  });
  $("wheels").innerHTML = parts.join("");
}

// ---------- the control core: traction, winch, alarms, mission ----------

export function onControl(c) {
  const prevMission = st.control?.mission;
  st.control = c;
  const tr = c.traction;
  const w = c.winch;
  $("margin").textContent = kN(tr?.margin_n);
  $("margin").className = `big ${tr && tr.margin_n < 1000 ? "bad-text" : tr && tr.margin_n < 2500 ? "warn-text" : ""}`;
  $("available").textContent = kN(tr?.available_n);
  $("load").textContent = kN(tr?.load_n);
  // Within half a kilonewton the drive pulls what the model says; beyond, by how much.
  const ex = tr?.effort_excess_n;
  $("excess").textContent = ex === undefined || ex === null ? "—" : Math.abs(ex) < 500 ? "as modelled (within 0.5 kN)" : `${kN(Math.abs(ex))} kN ${ex > 0 ? "above" : "below"} the model`;
  $("excess").className = ex > 1000 ? "warn-text" : "";
  $("reach").textContent = tr?.reach_m === null || tr?.reach_m === undefined ? "the whole pipeline" : `margin gone at ${num(tr.reach_m, 0)} m`;
  $("tether-model").textContent = kN(tr?.tether_load_n);
  $("advice").innerHTML = (c.advice ?? []).map((a) => `<li>${esc(a)}</li>`).join("");
  const pw = c.power;
  $("power-headroom").textContent = pw
    ? `${num(pw.power_headroom_w / 1000, 2)} kW (minimum ${num(pw.min_input_v, 0)} V; 50 m ahead ${pw.predicted_voltage_v === null ? "the tether cannot carry it" : `${num(pw.predicted_voltage_v, 0)} V`})`
    : "—";
  $("power-headroom").className = pw && (pw.predicted_voltage_v === null || pw.predicted_voltage_v < pw.min_input_v + 15) ? "bad-text" : "";
  if (tr) {
    st.marginTrend.push(tr.margin_n);
    if (st.marginTrend.length > 600) st.marginTrend.shift();
    const old = st.marginTrend[0];
    const d = tr.margin_n - old;
    $("margin-trend").textContent = st.marginTrend.length < 20 ? "" : Math.abs(d) < 50 ? "steady" : d < 0 ? `▼ ${kN(-d)} kN in the last minute` : `▲ ${kN(d)} kN`;
  }
  $("payout").textContent = num(w?.payout_m, 2);
  $("top-payout").textContent = num(w?.payout_m, 1);
  $("slack").textContent = num(w?.slack_m, 2);
  // The slack alarm is latched: said beside the figure, so that a figure taken back below the
  // limit and an alarm still standing do not contradict each other.
  const slackAlarm = (c.alarms ?? []).find((a) => a.kind === "slack");
  $("slack-alarm").textContent = slackAlarm ? ` · the alarm stands (${slackAlarm.reason}): clear it once it is taken back` : "";
  $("slack").closest("dd")?.classList.toggle("bad-text", !!slackAlarm);
  $("line-speed").textContent = num(w?.line_speed_m_min, 2);
  $("tension").textContent = kN(w?.tension_n);
  $("winch-mode").textContent = w?.mode ?? modeName(c.winch_mode);
  $("winch-commanded").textContent = w?.commanded
    ? `${w.commanded}${w.commanded_speed_m_min !== null && w.commanded_speed_m_min !== undefined ? ` ${num(w.commanded_speed_m_min, 2)} m/min` : ""}${w.commanded_tension_n ? ` ${kN(w.commanded_tension_n)} kN` : ""}`
    : "—";
  $("winch-faults").textContent = w?.faults?.length ? w.faults.join(", ") : "none";
  // A drive that stopped answering: its last reading is shown as such.
  const winchStale = (w?.age_ms ?? 0) > 1000;
  document.querySelector("#tether-h").closest("section").classList.toggle("stale-panel", winchStale);
  $("winch-age").textContent = winchStale ? ` (no reading for ${num(w.age_ms / 1000, 1)} s)` : "";
  $("winch-faults").className = w?.faults?.length ? "bad-text" : "";
  renderMission();
  renderBanner();
  renderRecovery();
  refreshControls();
  const stateChanged = (prevMission?.state ?? null) !== (c.mission?.state ?? null);
  if (stateChanged) loadRuns();
}

export const modeName = (m) => (typeof m === "string" ? m : m && "manual" in m ? "manual" : "—");

export function renderMission() {
  const m = st.control?.mission;
  const badge = $("run-state");
  if (!m) {
    badge.textContent = "no run";
    badge.className = "badge quiet";
    $("progress").textContent = "No run in progress.";
    $("progress-bar").style.width = "0";
  } else {
    const id = st.run ? `run ${st.run.id} ` : "";
    const word = { running: "RUNNING", paused: "PAUSED", aborted: "aborted", completed: "completed", stopped: "stopped" }[m.state] ?? m.state;
    const going = m.state === "running" || m.state === "paused";
    badge.textContent = `${id}${word}${going ? ` · step ${m.step + 1}/${m.steps} · ETA ${hms(m.eta_s)}` : ""}`;
    badge.className = `badge ${m.state === "paused" ? "warn" : m.state === "running" ? "good" : "quiet"}`;
    const name = st.runMission ? `“${st.runMission.name}”: ` : "";
    const step = st.runMission?.steps?.[m.step];
    const what = step ? describeStep(step) : "";
    const live = m.state === "running" || m.state === "paused";
    $("progress").innerHTML = `${esc(name)}step ${Math.min(m.step + 1, m.steps)} of ${m.steps}${what ? ` (${esc(what)})` : ""}, ${esc(m.state)}${m.reason ? `: <b>${esc(m.reason)}</b>` : ""}.${live ? ` ETA ${hms(m.eta_s)}` : ""}`;
    const done = m.state === "completed" ? 1 : m.steps ? m.step / m.steps : 0;
    $("progress-bar").style.width = `${Math.round(done * 100)}%`;
  }
  drawStrip();
}

export function describeStep(s) {
  switch (s.kind) {
    case "advance":
      return `advance to ${s.to_m} m at ${s.speed_m_min} m/min`;
    case "clean":
      return `clean ${s.from_m}–${s.to_m} m at ${s.speed_m_min} m/min`;
    case "hold":
      return `hold ${s.secs} s`;
    case "return":
      return `return at ${s.speed_m_min} m/min`;
    default:
      return s.kind;
  }
}

export function drawStrip() {
  const pipeline = st.pipelines.find((p) => p.id === (st.runMission?.pipeline_id ?? Number($("pipeline").value))) ?? st.pipelines[0];
  if (!pipeline) return;
  $("pipe-name").textContent = `${pipeline.name}, ${num(pipeline.length_m, 0)} m`;
  const m = st.control?.mission;
  const stretches = cleanedStretches(st.runMission?.steps, m?.step ?? 0, chainage(), m?.state === "completed");
  const v = viewOf(pipeline.length_m, chainage());
  // What the station says was cleaned (by metre, from the jet's sweeps), for the run shown.
  const coverage = st.coverage && st.run && st.coverage.run_id === st.run.id ? st.coverage.bins : undefined;
  if (st.run && !coverage) {
    // Until the station's coverage of this run is in, nothing is drawn as cleaned (what the
    // steps alone suggest was shown green for a moment after a reload).
    stretches.cleaned = [];
    if (coverageAsked !== st.run.id) {
      coverageAsked = st.run.id;
      loadCoverage().catch(() => {});
    }
  }
  pipelineStrip($("strip"), pipeline, { robot_m: chainage(), reach_m: st.control?.traction?.reach_m ?? null, observations: st.observations, view: v, ...stretches, coverage });
  pipelineStrip($("minimap"), pipeline, { robot_m: chainage(), ...stretches, coverage, window: v[1] - v[0] < pipeline.length_m ? v : undefined });
  $("coverage-said").textContent = coverage
    ? `coverage: ${num(st.coverage.cleaned_m, 1)} of ${num(st.coverage.planned_m, 1)} m planned cleaned${st.coverage.gaps.length ? `; ${st.coverage.gaps.length} gap${st.coverage.gaps.length === 1 ? "" : "s"}: ${st.coverage.gaps.slice(0, 3).map((g) => `${num(g.from_m, 0)}–${num(g.to_m, 0)} m ${g.why}`).join("; ")}` : ""}`
    : "";
}

// The run's coverage, from the station, every 5 s while there is a run (and at once when it
// changes).
/** @type {number | null} */
let coverageAsked = null;
/** When the coverage was last read (performance.now()). */
let coverageReadAt = 0;
export async function loadCoverage() {
  const id = st.run?.id;
  if (!id) {
    st.coverage = null;
    return;
  }
  coverageReadAt = performance.now();
  const c = await api(`/runs/${id}/coverage`).catch(() => null);
  if (c) st.coverage = { run_id: id, ...c };
  drawStrip();
}
setInterval(() => loadCoverage().catch(() => {}), 5000);

/**
 * The run's metres whose coverage changed (the WebSocket's `coverage`, once a second): merged
 * into what the station said, drawn at once; the gaps come with the next read.
 * @param {{run_id: number, planned_m: number, cleaned_m: number, bins: {from_m: number, to_m: number, cleaned_fraction: number, planned: boolean, reached: boolean}[]}} m
 */
export function onCoverage(m) {
  const c = st.coverage;
  if (!c || c.run_id !== m.run_id) {
    if (st.run?.id === m.run_id) loadCoverage().catch(() => {});
    return;
  }
  /** @type {Map<number, any>} */
  const byFrom = new Map(c.bins.map((/** @type {any} */ b) => [b.from_m, b]));
  for (const b of m.bins) byFrom.set(b.from_m, b);
  c.bins = [...byFrom.values()].sort((a, b) => a.from_m - b.from_m);
  c.planned_m = m.planned_m;
  c.cleaned_m = m.cleaned_m;
  drawStrip();
  // The gaps and their causes with it, at most every 2 s while metres change.
  if (m.bins.length && performance.now() - coverageReadAt > 2000) loadCoverage().catch(() => {});
}

const stripPipeline = () => st.pipelines.find((p) => p.id === (st.runMission?.pipeline_id ?? Number($("pipeline").value))) ?? st.pipelines[0];
wireStrip(drawStrip, () => stripPipeline()?.length_m ?? 1, chainage);

// ---------- link, staleness, alarms ----------

export function renderLink() {
  const l = st.link?.link;
  if (!l) return;
  const badge = $("link-state");
  const up = l.state === "up";
  badge.textContent = up ? "link up" : `LINK DOWN (${l.state})`;
  badge.className = `badge ${up ? "good" : "bad"}`;
  badge.dataset.up = String(up);
  $("transport").textContent = l.transport;
  $("link-since").textContent = `${l.state} for ${hms((st.link.station_time_s ?? 0) - l.state_since_s)}`;
  $("rtt").textContent = num(l.rtt_ms, 2);
  $("frames").textContent = `${l.total.frames_rx} / ${l.total.frames_tx}`;
  $("errors").textContent = `${l.total.crc_errors} / ${l.total.frames_lost}`;
  const c = l.commands;
  $("commands").textContent = c ? `${c.done} done, ${c.rejected} refused, ${c.no_answer + c.unfinished} unanswered` : "—";
  $("age").textContent = st.link.telemetry_age_ms === null ? "—" : num(st.link.telemetry_age_ms / 1000, 1);
  $("last-error").textContent = l.last_error ?? "—";
  renderRobotBadge();
  renderBanner();
  renderRecovery();
  refreshStale();
  refreshControls();
}

// The robot's latched failsafes: from telemetry, and from the link's last report of them.
export function robotFailsafes() {
  const set = new Set(st.telemetry?.failsafes ?? []);
  for (const f of st.link?.link?.robot_failsafes ?? []) set.add(f);
  return [...set];
}

export function renderRobotBadge() {
  const fs = robotFailsafes();
  const badge = $("robot-state");
  if (fs.length) {
    badge.textContent = `ROBOT FAILSAFE: ${fs.join(", ").replaceAll("_", " ")}`;
    badge.className = "badge bad";
  } else {
    const stale = st.link?.link?.state !== "up" || telemetryStale();
    badge.textContent = `robot ${st.telemetry?.mode ?? "—"}${st.telemetry && stale ? " (last known)" : ""}`;
    badge.className = "badge quiet";
  }
}

export function linkUp() {
  return st.socketOpen && st.link?.link?.state === "up" && !socketStale();
}

export const socketStale = () => performance.now() - st.linkAt > STALE_SOCKET_MS;
export const telemetryStale = () => !st.telemetryAt || performance.now() - st.telemetryAt > STALE_TELEMETRY_MS || (telemetryAgeMs() ?? 0) > STALE_TELEMETRY_MS;
/** The station cannot be heard: its socket closed, or silent. */
export const stationAway = () => !!st.me && (!st.socketOpen || socketStale());
/** The latest telemetry's age now, ms: as the station last said it, counted on from then. */
export function telemetryAgeMs() {
  const said = st.link?.telemetry_age_ms;
  return said === null || said === undefined ? null : said + (performance.now() - st.linkAt);
}

/** With the station away nothing it said can be trusted as now: every chip says unknown. */
function showUnknown() {
  for (const [id, word] of [["link-state", "link: unknown (no word from the station)"], ["run-state", "run: unknown"], ["robot-state", "robot: unknown"]]) {
    const b = $(id);
    b.textContent = word;
    b.className = "badge quiet";
    b.dataset.up = "unknown";
  }
}

export function refreshStale() {
  const notes = [];
  const sock = $("socket-state");
  if (!st.me) {
    sock.textContent = "not logged in";
    sock.className = "badge quiet";
    $("stale").hidden = true;
    document.body.classList.remove("stale-data");
    return;
  }
  const since = st.linkAt ? ` for ${num((performance.now() - st.linkAt) / 1000, 1)} s` : "";
  if (!st.socketOpen) {
    notes.push(`No connection to the station${since}: reconnecting. Values shown are from before.`);
    sock.textContent = "station: reconnecting";
    sock.className = "badge bad";
  } else if (socketStale()) {
    notes.push(`No word from the station for ${num((performance.now() - st.linkAt) / 1000, 1)} s.`);
    sock.textContent = "station: silent";
    sock.className = "badge bad";
  } else {
    sock.textContent = "station live";
    sock.className = "badge good";
  }
  if (st.link && st.link.link.state !== "up") notes.push("The robot link is down: robot values are its last ones.");
  else if (st.telemetry && telemetryStale()) notes.push(`Telemetry is stale (${num((telemetryAgeMs() ?? 0) / 1000, 1)} s old).`);
  const age = telemetryAgeMs();
  $("age").textContent = age === null ? "—" : num(age / 1000, 1);
  if (stationAway()) showUnknown();
  const stale = notes.length > 0;
  $("stale").hidden = !stale;
  $("stale").textContent = notes.join(" ");
  document.body.classList.toggle("stale-data", stale);
}

export function renderBanner() {
  const items = [];
  const l = st.link?.link;
  if (l && l.state !== "up") items.push(["critical", "LINK DOWN", `the robot stops on its own link-loss failsafe${l.last_error ? `; ${l.last_error}` : ""}`]);
  for (const f of robotFailsafes()) items.push(["critical", "ROBOT FAILSAFE", f.replaceAll("_", " ")]);
  for (const a of st.control?.alarms ?? []) {
    items.push([a.severity, a.severity === "critical" ? "ALARM" : "WARNING", `${a.kind.replaceAll("_", " ")}: ${a.reason}`]);
  }
  const banner = $("banner");
  banner.hidden = items.length === 0;
  const worst = items.some((i) => i[0] === "critical") ? "critical" : "warning";
  banner.className = `banner ${worst}`;
  banner.innerHTML = items
    .map(([sev, word, text]) => `<div class="alarm ${sev}"><span class="shape">${sev === "critical" ? "■" : "▲"}</span> <b>${word}</b> ${esc(text)}</div>`)
    .join("");
}

// After an e-stop or a failsafe: what is latched, and the steps to clear and resume, in order.
export function renderRecovery() {
  const fs = robotFailsafes();
  const alarms = st.control?.alarms ?? [];
  const m = st.control?.mission;
  const paused = m?.state === "paused";
  const steps = [];
  const holder = st.lease?.holder === st.me?.name;
  if ((fs.length || alarms.length || paused) && !holder) {
    steps.push({ text: st.lease ? `The lease is held by ${st.lease.holder}: they clear and resume.` : "Take the control lease.", action: st.lease ? null : "lease" });
  }
  if (fs.length) {
    const said = fs.join(", ").replaceAll("_", " ");
    steps.push({ text: `The robot latched ${said}. Find and remove the cause, then clear it on the robot.`, action: "failsafes", label: `Clear the robot's ${said}` });
  }
  // The drive first (its reset, its link), the tether's state last (its tension must have
  // come down, which the winch does once its drive answers).
  const order = ["emergency_stop", "leak", "robot_failsafe", "link_loss", "winch_fault", "winch_link"];
  const rank = (k) => (order.includes(k) ? order.indexOf(k) : order.length);
  for (const a of [...alarms].sort((x, y) => rank(x.kind) - rank(y.kind))) {
    const words = a.kind.replaceAll("_", " ");
    steps.push({ text: `Station alarm ${words} (${a.severity}): ${a.reason}.`, action: `alarm:${a.kind}`, label: `Clear the ${words} alarm` });
  }
  if (paused) steps.push({ text: `Run paused${m.reason ? `: ${m.reason}` : ""}.`, action: "resume", label: "Resume the run" });
  const box = $("recovery");
  box.hidden = steps.length === 0;
  // One reason serves one recovery; the next incident needs its own.
  if (steps.length === 0) $("recovery-reason").value = "";
  // Only the first step can be done now; the ones after wait for it.
  const key = JSON.stringify(steps);
  if (box.dataset.key === key) return refreshRecoveryButtons();
  box.dataset.key = key;
  $("recovery-steps").innerHTML = steps
    .map((s, i) => `<li>${esc(s.text)} ${s.action ? `<button type="button" data-step="${i}" data-action="${esc(s.action)}" class="recovery-step">${esc(s.label ?? "Take the lease")}</button>` : ""}</li>`)
    .join("");
  refreshRecoveryButtons();
}

export function refreshRecoveryButtons() {
  const buttons = /** @type {HTMLButtonElement[]} */ ([...document.querySelectorAll(".recovery-step")]);
  buttons.forEach((b, i) => {
    b.disabled = i !== 0 || !canCommand(b.dataset.action === "lease" ? "operator" : "lease");
  });
}

$("recovery-steps").addEventListener("click", async (e) => {
  const b = /** @type {HTMLElement | null} */ (/** @type {HTMLElement} */ (e.target).closest("button.recovery-step"));
  if (!b) return;
  const action = b.dataset.action;
  const reason = $("recovery-reason").value.trim();
  if (action !== "lease" && action !== "resume" && !reason) {
    toast("Give a reason first: it is audited with the clear.", true);
    $("recovery-reason").focus();
    return;
  }
  if (action === "lease") await act(b, () => api("/control/lease", { method: "POST", body: { reason: $("lease-reason").value.trim() || "recovery" } }));
  else if (action === "failsafes") await act(b, () => api("/robot/failsafes/clear", { method: "POST", body: { failsafes: robotFailsafes(), reason } }));
  else if (action.startsWith("alarm:")) await act(b, () => api(`/alarms/${action.slice(6)}/clear`, { method: "POST", body: { reason } }));
  else if (action === "resume" && st.run) await act(b, () => api(`/runs/${st.run.id}/resume`, { method: "POST" }), "Run resumed");
  await loadStatus().catch(() => {});
});
