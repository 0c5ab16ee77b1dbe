// @ts-check
// Pipelines, missions and runs: the lists, a run's history, the dry run, start, pause,
// resume, abort, return (the new-mission form is mission_form.js).
import { $, api, ApiError, num, kN, hms, esc } from "./common.js";
import { act, confirmThen, refreshControls } from "./controls.js";
import { loadObservations } from "./observations.js";
import { push, redrawPlots } from "./plots.js";
import { st } from "./state.js";
import { describeStep, drawStrip, renderMission } from "./view.js";

// ---------- missions and runs ----------

export async function loadPipelines() {
  st.pipelines = await api("/pipelines");
  const sel = $("pipeline");
  const keep = sel.value;
  sel.innerHTML = st.pipelines.map((p) => `<option value="${p.id}">${esc(p.name)} (${num(p.length_m, 0)} m)</option>`).join("");
  if (keep) sel.value = keep;
  await loadMissions();
}

export async function loadMissions(select) {
  st.missions = await api("/missions");
  const pid = Number($("pipeline").value);
  const sel = $("mission");
  const keep = select ?? sel.value;
  const mine = st.missions.filter((m) => m.pipeline_id === pid);
  sel.innerHTML = mine.length
    ? mine.map((m) => `<option value="${m.id}">${esc(m.name)}: ${m.steps.map(describeStep).map(esc).join(", ")}</option>`).join("")
    : `<option value="">no mission yet: create one below</option>`;
  if (keep && mine.some((m) => String(m.id) === String(keep))) sel.value = keep;
  drawStrip();
  refreshControls();
}

$("pipeline").addEventListener("change", () => loadMissions());
$("mission").addEventListener("change", () => refreshControls());

export async function loadRuns() {
  const runs = await api("/runs").catch(() => []);
  const active = runs.filter((r) => r.state === "running" || r.state === "paused").sort((a, b) => b.id - a.id)[0];
  const latest = runs.sort((a, b) => b.id - a.id)[0];
  const run = active ?? (st.control?.mission ? latest : null);
  const fresh = run && run.id !== st.run?.id;
  st.run = run ?? null;
  st.runMission = run ? (st.missions.find((m) => m.id === run.mission_id) ?? (await api(`/missions/${run.mission_id}`).catch(() => null))) : null;
  /** @type {HTMLAnchorElement} */ (/** @type {unknown} */ ($("report-link"))).href = run ? `/report.html?run=${run.id}` : latest ? `/report.html?run=${latest.id}` : "/report.html";
  if (fresh) await Promise.all([loadHistory(run.id), loadObservations()]);
  if (!run) st.observations = [];
  renderMission();
}

// Opening the page mid-run: the run so far, from its 1 Hz history.
export async function loadHistory(runId) {
  const rows = await api(`/runs/${runId}/history`).catch(() => []);
  const s = st.series;
  for (const k of Object.keys(s)) s[k].length = 0;
  st.byChainage.clear();
  st.byChainageBack.clear();
  st.plotDir = "out";
  for (const r of rows) push(r.at_ms / 1000, r.chainage_m, r.speed_m_min, r.tension_n, r.margin_n);
  redrawPlots();
}

// The dry run: the station's core against the simulator on the mission's pipeline.
export function dryRunText(d) {
  const verdict = {
    completes: "completes",
    stalls: `STALLS${d.stopped_at_m !== null ? ` (stopped at ${num(d.stopped_at_m, 1)} m)` : ""}`,
    browns_out: `BROWNS OUT${d.stopped_at_m !== null ? ` (stopped at ${num(d.stopped_at_m, 1)} m)` : ""}`,
    stops: "is stopped by an alarm",
    too_long: "does not finish in 40 h",
  }[d.outcome] ?? d.outcome;
  const stall = d.stall_chainage_m !== null ? `; the model's stall at ${num(d.stall_chainage_m, 1)} m` : "";
  return (
    `Dry run: ${verdict} in ${hms(d.duration_s)}; least margin ${kN(d.least_margin_n)} kN at ${num(d.least_margin_at_m, 0)} m${stall}; ` +
    `tension at most ${kN(d.max_tether_tension_n)} kN; lowest input ${num(d.min_voltage_v, 0)} V; ${num(d.energy_kwh, 2)} kWh` +
    (d.cause ? `. ${d.cause}` : "") +
    (d.coverage?.steps?.length
      ? `. Cleaning: ${num(d.coverage.predicted_cleaned_m, 1)} of ${num(d.coverage.planned_clean_m, 1)} m planned; ${d.coverage.steps.map((c) => c.said).join("; ")}`
      : "")
  );
}
$("dry-run").addEventListener("click", (e) =>
  act(e.target, async () => {
    const d = await api(`/missions/${$("mission").value}/dry-run`, { method: "POST" });
    $("dry-run-result").textContent = dryRunText(d);
    $("dry-run-result").classList.toggle("bad-text", d.outcome !== "completes");
    return { result: d.outcome.replace("_", " ") };
  }),
);
$("start").addEventListener("click", (e) =>
  act(e.target, async () => {
    const path = `/missions/${$("mission").value}/start`;
    let r;
    try {
      r = await api(path, { method: "POST" });
    } catch (err) {
      // A dry run that stalls or browns out refuses the start: the operator may go on with a
      // reason, which the audit keeps.
      if (!(err instanceof ApiError) || !String(err.body?.code ?? "").startsWith("dry_run_")) throw err;
      $("dry-run-result").textContent = err.body.reason;
      $("dry-run-result").classList.add("bad-text");
      const why = window.prompt(`${err.body.reason}\n\nStart anyway? Give the reason (audited):`);
      if (!why || !why.trim()) throw err;
      r = await api(path, { method: "POST", body: { override_reason: why.trim() } });
    }
    await loadRuns();
    return { result: `run ${r.run_id} started` };
  }),
);
$("pause").addEventListener("click", (e) => st.run && act(e.target, () => api(`/runs/${st.run.id}/pause`, { method: "POST" })));
$("resume").addEventListener("click", (e) => st.run && act(e.target, () => api(`/runs/${st.run.id}/resume`, { method: "POST" })));
$("abort").addEventListener("click", (e) => {
  const run = st.run;
  if (run) confirmThen(e.target, `abort run ${run.id}`, () => act(e.target, () => api(`/runs/${run.id}/abort`, { method: "POST" })));
});
// Return: end the run in progress, then a one-step mission that reverses to the entrance.
$("return").addEventListener("click", (e) => {
  confirmThen(e.target, "return to the entrance", () => act(e.target, async () => {
    const m = st.control?.mission;
    if (st.run && m && (m.state === "running" || m.state === "paused")) await api(`/runs/${st.run.id}/abort`, { method: "POST" });
    const pipeline_id = st.runMission?.pipeline_id ?? Number($("pipeline").value);
    const name = "return to the entrance";
    const known = (await api("/missions")).find((x) => x.pipeline_id === pipeline_id && x.name === name && x.steps.length === 1 && x.steps[0].kind === "return");
    const mission = known ?? (await api("/missions", { method: "POST", body: { name, pipeline_id, steps: [{ kind: "return", speed_m_min: 3 }] } }));
    const r = await api(`/missions/${mission.id}/start`, { method: "POST" });
    await loadMissions();
    await loadRuns();
    return { result: `run ${r.run_id}: returning` };
  }));
});

// ---------- the job ----------

// The station's current job, entered once per job: every run started after carries it.
export async function loadJob() {
  const job = await api("/job").catch(() => null);
  for (const i of /** @type {NodeListOf<HTMLInputElement>} */ (document.querySelectorAll("#job-form [data-job]"))) i.value = job?.[i.dataset.job ?? ""] ?? "";
  $("job-said").textContent = job ? [job.reference, job.client, job.asset_id].filter(Boolean).join(" · ") || "set" : "none set";
}
$("job-form").addEventListener("submit", (e) => {
  e.preventDefault();
  /** @type {Record<string, string>} */
  const body = {};
  for (const i of /** @type {NodeListOf<HTMLInputElement>} */ (document.querySelectorAll("#job-form [data-job]"))) {
    if (i.value.trim()) body[i.dataset.job ?? ""] = i.value.trim();
  }
  act(/** @type {SubmitEvent} */ (e).submitter, async () => {
    await api("/job", { method: "PUT", body });
    await loadJob();
  }, "Job set: the runs started from now on carry it");
});
