// @ts-check
// Observations by chainage: the operator adds what they saw (a joint, a valve, tuberculation…)
// at the robot's chainage or another, with a note; the run's list is drawn on the strip and
// kept by the station (`POST/GET /api/v1/runs/{id}/observations`), in the event log, the
// recording's `/observations`, the report and its CSV.
import { $, api, num } from "./common.js";
import { act } from "./controls.js";
import { st } from "./state.js";
import { chainage, drawStrip } from "./view.js";

export const CODES = {
  joint: "joint",
  valve: "valve",
  service_connection: "service connection",
  tuberculation_light: "tuberculation, light",
  tuberculation_heavy: "tuberculation, heavy",
  deposit: "deposit",
  damage: "damage",
  other: "other",
};

$("obs-code").innerHTML = Object.entries(CODES).map(([k, w]) => `<option value="${k}">${w}</option>`).join("");

// The run's observations, from the station (on a new run, and when another console adds one).
export async function loadObservations() {
  const id = st.run?.id;
  st.observations = id ? await api(`/runs/${id}/observations`).catch(() => []) : [];
  drawStrip();
}

$("observe").addEventListener("submit", (e) => {
  e.preventDefault();
  const at = $("obs-at").value.trim();
  const note = $("obs-note").value.trim();
  /** @type {Record<string, string | number>} */
  const body = { code: $("obs-code").value };
  if (at !== "") body.chainage_m = Number(at);
  if (note !== "") body.note = note;
  act(/** @type {SubmitEvent} */ (e).submitter, async () => {
    if (!st.run) throw new Error("no run: an observation is kept with a run");
    const o = await api(`/runs/${st.run.id}/observations`, { method: "POST", body });
    $("obs-note").value = "";
    $("obs-at").value = "";
    await loadObservations();
    return { result: `${CODES[o.code]} at ${num(o.chainage_m, 1)} m added` };
  });
});

// The chainage field says where an empty one puts it.
export function refreshObservationForm() {
  const x = chainage();
  /** @type {HTMLInputElement} */ ($("obs-at")).placeholder = x === null || x === undefined ? "robot" : `robot ${num(x, 1)}`;
  const b = /** @type {HTMLButtonElement} */ ($("obs-add"));
  const why = b.disabled ? b.title : st.run ? "" : "no run: an observation is kept with a run";
  if (why) b.disabled = true;
  b.title = why;
  $("obs-why").textContent = why;
}
