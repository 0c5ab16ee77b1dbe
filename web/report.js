// @ts-check
// A run's report: what was done, where, by whom, from the station's records (the run, its
// mission and pipeline, the 1 Hz history, events, audit, recordings). Printable to A4.
import { $, api, token, num, kN, hms, clock, dateTime, esc, pipelineStrip, cleanedStretches, words } from "./common.js";

const SHAPE = { info: "·", warning: "▲", error: "◆", critical: "■" };

// The chainage at a moment, from the history (the last sample at or before it).
function chainageAt(history, ms) {
  let c = history.length ? history[0].chainage_m : null;
  for (const h of history) {
    if (h.at_ms > ms) break;
    c = h.chainage_m;
  }
  return c;
}

// An operator's action in words (the audit keeps the request's JSON).
export function actionWords(a) {
  let d = {};
  try {
    d = a.detail ? JSON.parse(a.detail) : {};
  } catch {
    d = { text: a.detail };
  }
  const v = (x, unit, digits = 1) => (x === undefined || x === null ? "" : `${num(x, digits)} ${unit}`);
  const said = {
    take_lease: () => `took the control lease${a.detail ? `: “${a.detail}”` : ""}`,
    release_lease: () => "gave the control lease back",
    emergency_stop: () => "EMERGENCY STOP",
    drive: () => (d.velocity_m_min ? `drove by hand at ${v(d.velocity_m_min, "m/min")}` : "stopped driving by hand"),
    stop: () => "stopped the robot",
    set_preload: () => `set the ${d.frame ?? ""} preload to ${d.compression_mm !== undefined ? v(d.compression_mm, "mm") : v(d.normal_force_n, "N", 0)}`,
    set_arm: () => (d.rpm ? `ran the arm at ${v(d.rpm, "rpm", 0)}` : "stopped the arm"),
    set_jet: () => (d.on ? `opened the jet at ${v(d.pressure_bar, "bar", 0)}` : "closed the jet"),
    winch_mode: () => `set the winch to ${d.mode ?? "?"}${d.speed_m_min !== undefined ? ` at ${v(d.speed_m_min, "m/min")}` : ""}`,
    clear_failsafe: () => `cleared the robot's ${(d.failsafes ?? []).join(", ").replaceAll("_", " ")}${d.reason ? `: “${d.reason}”` : ""}`,
    clear_alarm: () => `cleared the ${String(d.kind ?? "").replaceAll("_", " ")} alarm${d.reason ? `: “${d.reason}”` : ""}`,
    start_mission: () => `started mission ${d.mission_id ?? ""}${d.override_reason ? ` despite the dry run: “${d.override_reason}”` : ""}`,
    pause: () => "paused the run",
    resume: () => "resumed the run",
    abort: () => "aborted the run",
    add_observation: () => `noted ${String(d.observation?.code ?? "").replaceAll("_", " ")}`,
    set_param: () => `set ${a.detail}`,
    create_mission: () => `created mission ${a.detail}`,
    create_pipeline: () => `stored pipeline ${a.detail}`,
  }[a.action];
  return said ? said() : `${a.action.replaceAll("_", " ")} ${a.detail}`;
}

/** The coverage of the planned length, its gaps with their causes, and the re-clean button. */
function showCoverage(runId, c) {
  const share = c && c.planned_m > 0 ? c.cleaned_m / c.planned_m : null;
  $("coverage-said").textContent = c
    ? `${share === null ? "nothing planned" : `${num(share * 100, 0)} % of the planned ${num(c.planned_m, 1)} m cleaned (${num(c.cleaned_m, 1)} m)`}; ${c.gaps.length ? `${c.gaps.length} gap${c.gaps.length === 1 ? "" : "s"}` : "no gaps"}`
    : "not known (a run without a mission)";
  $("report-gaps").innerHTML =
    (c?.gaps ?? []).map((g) => `<tr data-cause="${esc(g.cause)}"><td>${num(g.from_m, 1)}</td><td>${num(g.to_m, 1)}</td><td>${num(g.cleaned_fraction * 100, 0)} %</td><td>${esc(g.why)}</td></tr>`).join("") ||
    `<tr><td colspan="4">none: every planned metre is at least 95 % cleaned</td></tr>`;
  $("reclean").hidden = !c?.gaps.length;
  $("reclean").dataset.run = String(runId);
}

$("reclean").addEventListener("click", async () => {
  const b = $("reclean");
  b.disabled = true;
  try {
    const r = await api(`/runs/${b.dataset.run}/reclean`, { method: "POST" });
    $("reclean-said").textContent = `Mission ${r.mission_id} made: ${r.gaps} clean step${r.gaps === 1 ? "" : "s"} over the gaps; start it from the console.`;
  } catch (e) {
    $("reclean-said").textContent = `The re-clean: ${e.message}`;
  } finally {
    b.disabled = false;
  }
});

async function show(runId) {
  const d = await api(`/runs/${runId}`);
  const run = d.run;
  const [mission, history, recordings, passes, observations, coverage] = await Promise.all([
    run.mission_id ? api(`/missions/${run.mission_id}`).catch(() => null) : null,
    api(`/runs/${runId}/history`),
    api(`/runs/${runId}/recordings`).catch(() => []),
    api(`/runs/${runId}/passes`).catch(() => []),
    api(`/runs/${runId}/observations`).catch(() => []),
    api(`/runs/${runId}/coverage`).catch(() => null),
  ]);
  const pipeline = mission ? await api(`/pipelines/${mission.pipeline_id}`).catch(() => null) : null;
  const to = run.ended_at_ms ?? Date.now();
  // The run's actions include those just after its end (an abort answered as it ended).
  const [events, audit] = await Promise.all([
    api(`/events?run_id=${run.id}&severity=info`).catch(() => []),
    api(`/audit?from_ms=${run.started_at_ms}&to_ms=${to + 10_000}`).catch(() => []),
  ]);
  $("title").textContent = `Run ${run.id}${mission ? `: ${mission.name}` : ""}`;
  document.title = `IPCR run ${run.id} report`;

  // Energy: the power samples integrated over their 1 s steps.
  let energyWh = 0;
  let haveEnergy = false;
  for (let i = 1; i < history.length; i++) {
    const p = history[i].supply_power_w;
    if (p === null || p === undefined) continue;
    haveEnergy = true;
    energyWh += (p * (history[i].at_ms - history[i - 1].at_ms)) / 3.6e6;
  }
  const far = history.reduce((m, h) => Math.max(m, h.chainage_m), 0);
  let travelled = 0;
  for (let i = 1; i < history.length; i++) travelled += Math.abs(history[i].chainage_m - history[i - 1].chainage_m);
  const margins = history.filter((h) => h.margin_n !== null && h.margin_n !== undefined);
  const least = margins.reduce((m, h) => (!m || h.margin_n < m.margin_n ? h : m), null);
  const tensions = history.map((h) => h.tension_n).filter((t) => t !== null && t !== undefined);
  const volts = history.map((h) => h.supply_voltage_v).filter((v) => v !== null && v !== undefined);
  const moving = history.filter((h) => Math.abs(h.speed_m_min) > 0.05).length;
  const clean = passes.map((p) => [Math.min(p.from_m, p.to_m), Math.max(p.from_m, p.to_m)]);
  const cleanedM = clean.reduce((s, [a, b]) => s + (b - a), 0);
  // Raised, not their 10 s repeats or their clears.
  const alarms = events.filter((e) => (e.severity === "critical" || e.severity === "warning") && e.phase === "raised");
  const row = (k, v) => `<dt>${esc(k)}</dt><dd>${v}</dd>`;
  // The job it was started under; the asset's diameter from its pipeline, the date from the run.
  const job = d.job ?? {};
  const bores = [...new Set((pipeline?.sections ?? []).map((s) => s.diameter_mm))].map((x) => num(x, 0));
  $("job").innerHTML = [
    row("Reference", esc(job.reference ?? "—")),
    row("Client", esc(job.client ?? "—")),
    row("Asset", esc(job.asset_id ?? "—")),
    row("From", esc(job.from_access ?? "—")),
    row("To", esc(job.to_access ?? "—")),
    row("Direction", esc(job.direction ?? "—")),
    row("Diameter", bores.length ? `${bores.join(", ")} mm` : "—"),
    row("Material", esc(job.material ?? "—")),
    row("Operator", esc(job.operator_name ?? "—")),
    row("Date", dateTime(run.started_at_ms)),
  ].join("");
  $("summary").innerHTML = [
    row("State", esc(run.state)),
    row("Pipeline", esc(pipeline?.name ?? "—")),
    row("Started", dateTime(run.started_at_ms)),
    row("Ended", run.ended_at_ms ? dateTime(run.ended_at_ms) : "in progress"),
    row("Duration", hms((to - run.started_at_ms) / 1000)),
    row("Moving", hms(moving)),
    row("Farthest", `${num(far, 1)} m`),
    row("Travelled", `${num(travelled, 1)} m`),
    row("Cleaned", coverage ? `${num(coverage.cleaned_m, 1)} m of ${num(coverage.planned_m, 1)} m planned` : `${num(cleanedM, 1)} m swept`),
    row("Least margin", least ? `${kN(least.margin_n)} kN at ${num(least.chainage_m, 1)} m` : "—"),
    row("Highest tension", tensions.length ? `${kN(Math.max(...tensions))} kN` : "—"),
    row("Lowest supply", volts.length ? `${num(Math.min(...volts), 0)} V` : "—"),
    row("Energy", haveEnergy ? `${num(energyWh / 1000, 2)} kWh` : "not recorded"),
    row("Warnings / alarms", String(alarms.length)),
    row("Operator actions", String(audit.filter((a) => a.who !== "control").length)),
  ].join("");

  if (pipeline) {
    $("pipe-name").textContent = `${pipeline.name}, ${num(pipeline.length_m, 0)} m`;
    const planned = cleanedStretches(mission?.steps, 0, null, false).planned;
    pipelineStrip($("strip"), pipeline, { robot_m: far, cleaned: clean, planned, observations, coverage: coverage?.bins });
  }

  const box = $("plots");
  box.innerHTML = "";
  const xs = history.map((h) => h.chainage_m);
  const order = xs.map((_, i) => i).sort((a, b) => xs[a] - xs[b]);
  // Out and back are separate series over chainage (standing keeps the last direction).
  let dir = "out";
  const dirs = history.map((h) => (dir = h.speed_m_min > 0.05 ? "out" : h.speed_m_min < -0.05 ? "back" : dir));
  const col = (f, want) => order.map((i) => (want === undefined || dirs[i] === want ? f(history[i]) : null));
  const x = col((h) => h.chainage_m);
  [
    ["speed m/min", "#39f", (h) => h.speed_m_min],
    ["tension kN", "#c80", (h) => (h.tension_n === null ? null : h.tension_n / 1000)],
    ["margin kN", "#2a2", (h) => (h.margin_n === null ? null : h.margin_n / 1000)],
  ].forEach(([label, stroke, f]) => {
    const div = document.createElement("div");
    box.appendChild(div);
    new uPlot(
      {
        // Three in a row, on a screen and on A4.
        width: Math.max(180, Math.min(300, Math.floor(box.clientWidth / 3) - 16)),
        height: 150,
        scales: { x: { time: false } },
        series: [
          { label: "chainage m" },
          { label: `${label} out`, stroke, width: 1.5, spanGaps: true, points: { show: false } },
          { label: `${label} back`, stroke: "#a3a", dash: [5, 3], width: 1.5, spanGaps: true, points: { show: false } },
        ],
        axes: [{ values: (u, v) => v.map((m) => `${m} m`) }, {}],
      },
      [x, col(f, "out"), col(f, "back")],
      div,
    );
  });

  $("report-passes").innerHTML = passes
    .map((p) => `<tr><td>${num(p.from_m, 1)}</td><td>${num(p.to_m, 1)}</td><td>${esc(p.direction.replace("_", " "))}</td><td>${num(p.speed_m_min, 2)}</td><td>${num(p.arm_rpm, 0)}</td><td>${num(p.jet_bar, 0)}</td><td>${clock(p.started_at_ms)}</td></tr>`)
    .join("") || `<tr><td colspan="7">none: the arm and the jet were not on together</td></tr>`;
  showCoverage(run.id, coverage);
  $("report-observations").innerHTML = observations
    .map((o) => `<tr><td>${num(o.chainage_m, 1)}</td><td>${esc(o.code.replaceAll("_", " "))}</td><td>${esc(o.note)}</td><td>${esc(o.who)}</td><td>${clock(o.at_ms)}</td></tr>`)
    .join("") || `<tr><td colspan="5">none</td></tr>`;
  // By chainage, as the heading says (in time order where the chainage is the same).
  const at = (e) => chainageAt(history, e.at_ms) ?? 0;
  const byChainage = events.map((e) => [at(e), e]).sort((a, b) => a[0] - b[0] || a[1].at_ms - b[1].at_ms);
  $("report-events").innerHTML = byChainage
    .map(([, e]) => e)
    .map((e) => `<tr><td>${clock(e.at_ms)}</td><td>${num(chainageAt(history, e.at_ms), 1)}</td><td>${SHAPE[e.severity] ?? ""} ${esc(e.severity)}</td><td>${esc(words(e.kind))}${e.phase && e.phase !== "info" ? ` (${esc(e.phase === "repeated" ? "still active" : words(e.phase))})` : ""}</td><td>${esc(e.reason)}</td></tr>`)
    .join("") || `<tr><td colspan="5">none</td></tr>`;
  $("report-audit").innerHTML = audit
    .filter((a) => a.who !== "control")
    .map((a) => `<tr><td>${clock(a.at_ms)}</td><td>${num(chainageAt(history, a.at_ms), 1)}</td><td>${esc(a.who)}</td><td>${esc(actionWords(a))}</td><td>${esc(a.result)}</td></tr>`)
    .join("") || `<tr><td colspan="5">none</td></tr>`;
  $("recordings").innerHTML = recordings
    .map((r) => `<li>${esc(r.path.split("/").pop())}: ${esc(r.state)}${r.bytes ? `, ${num(r.bytes / 1e6, 1)} MB` : ""}${r.messages != null ? `, ${r.messages} messages` : ""}${r.lost_messages != null ? `, ${r.lost_messages} lost` : r.state === "repaired" ? ", losses unknown (repaired after a crash)" : ""} (recording ${r.id}<span class="noprint">, <code>GET /api/v1/recordings/${r.id}</code></span>)</li>`)
    .join("") || "<li>none</li>";
  document.body.dataset.ready = "true";
}

async function main() {
  if (!token()) {
    $("error").textContent = "No token: open the console first and log in.";
    return;
  }
  try {
    const runs = (await api("/runs")).sort((a, b) => b.id - a.id);
    const want = Number(new URLSearchParams(location.search).get("run")) || runs[0]?.id;
    $("runs").innerHTML = runs.map((r) => `<option value="${r.id}">run ${r.id} (${esc(r.state)})</option>`).join("");
    if (!want) {
      $("error").textContent = "No runs yet.";
      return;
    }
    $("runs").value = String(want);
    await show(want);
  } catch (e) {
    $("error").textContent = `Cannot build the report: ${e.message}`;
  }
}
$("runs").addEventListener("change", () => {
  history.replaceState(null, "", `?run=${$("runs").value}`);
  show(Number($("runs").value)).catch((e) => ($("error").textContent = e.message));
});
$("print").addEventListener("click", () => window.print());
// The CSV needs the token, which a plain link cannot send: fetched, then saved.
$("csv").addEventListener("click", async () => {
  const id = $("runs").value;
  try {
    const r = await fetch(`/api/v1/runs/${id}/report.csv`, { headers: { Authorization: `Bearer ${token()}` } });
    if (!r.ok) throw new Error(`${r.status}: ${(await r.json().catch(() => ({}))).error ?? r.statusText}`);
    const a = document.createElement("a");
    a.href = URL.createObjectURL(await r.blob());
    a.download = `run-${id}-report.csv`;
    a.click();
    URL.revokeObjectURL(a.href);
  } catch (e) {
    $("error").textContent = `The CSV: ${e.message}`;
  }
});
main();
