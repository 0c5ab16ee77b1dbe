// @ts-check
// The new-mission form: a list of steps (advance at transit speed, clean, hold, return) the
// operator adds, reorders and removes; each field is checked as it is typed against the
// limits the station's own OpenAPI document gives (`ApiStep`), and the chainages against the
// chosen pipeline's length. A stored mission loads into the form, to be saved as a new one.
import { $, api, esc, num } from "./common.js";
import { act } from "./controls.js";
import { loadMissions } from "./missions.js";
import { st } from "./state.js";

/** What each kind of step asks for: its fields, their labels and units. */
const FIELDS = {
  advance: [["to_m", "to", "m"], ["speed_m_min", "speed", "m/min"]],
  clean: [["from_m", "from", "m"], ["to_m", "to", "m"], ["speed_m_min", "speed", "m/min"], ["arm_rpm", "arm", "rpm"], ["jet_pressure_bar", "jet", "bar"]],
  hold: [["secs", "hold", "s"]],
  return: [["speed_m_min", "speed", "m/min"]],
};

/** A new step of a kind, with the values a first mission would use. */
const FRESH = {
  advance: { kind: "advance", to_m: 10, speed_m_min: 5 },
  clean: { kind: "clean", from_m: 0, to_m: 50, speed_m_min: 3, arm_rpm: 20, jet_pressure_bar: 150 },
  hold: { kind: "hold", secs: 60 },
  return: { kind: "return", speed_m_min: 3 },
};

/** The limits per kind and field, [min, max], from the station's document. */
let LIMITS = {
  advance: { to_m: [0, 1500], speed_m_min: [0.1, 5] },
  clean: { from_m: [0, 1500], to_m: [0, 1500], speed_m_min: [0.1, 5], arm_rpm: [10, 30], jet_pressure_bar: [0, 200] },
  hold: { secs: [0, 86400] },
  return: { speed_m_min: [0.1, 5] },
};

/** @type {Record<string, any>[]} */
let steps = [{ ...FRESH.clean }, { ...FRESH.return }];

// The limits as the station states them (one definition: the API's own schema).
async function loadLimits() {
  const doc = await fetch("/api/v1/openapi.json").then((r) => r.json());
  const variants = doc.components?.schemas?.ApiStep?.oneOf ?? [];
  /** @type {Record<string, Record<string, number[]>>} */
  const found = {};
  for (const v of variants) {
    const kind = v.properties?.kind?.enum?.[0];
    if (!kind) continue;
    found[kind] = {};
    for (const [field, p] of Object.entries(v.properties)) {
      if (p.minimum !== undefined && p.maximum !== undefined) found[kind][field] = [p.minimum, p.maximum];
    }
  }
  if (Object.keys(found).length) LIMITS = { ...LIMITS, ...found };
}

function pipelineLength() {
  return st.pipelines.find((p) => p.id === Number($("pipeline").value))?.length_m ?? null;
}

/** The limits of one field, the pipeline's length applied to chainages. */
function limits(kind, field, step) {
  let [lo, hi] = LIMITS[kind]?.[field] ?? [-Infinity, Infinity];
  const L = pipelineLength();
  if (L !== null && field.endsWith("_m")) hi = Math.min(hi, L);
  if (kind === "clean" && field === "to_m" && Number.isFinite(step.from_m)) lo = Math.max(lo, step.from_m);
  return [lo, hi];
}

/** What is wrong with a step, in words (empty: nothing). */
function problems(s) {
  const out = [];
  for (const [field, label, unit] of FIELDS[s.kind]) {
    const [lo, hi] = limits(s.kind, field, s);
    const v = s[field];
    if (!Number.isFinite(v)) out.push(`${label}: a number, ${num(lo, 1)}–${num(hi, 1)} ${unit}`);
    else if (v < lo || v > hi) out.push(`${label} ${num(v, 1)} ${unit} is outside ${num(lo, 1)}–${num(hi, 1)} ${unit}`);
  }
  return out;
}

function limitsText(s) {
  return FIELDS[s.kind]
    .map(([field, label, unit]) => {
      const [lo, hi] = limits(s.kind, field, s);
      return `${label} ${num(lo, lo % 1 ? 1 : 0)}–${num(hi, hi % 1 ? 1 : 0)} ${unit}`;
    })
    .join(" · ");
}

/** Draw the list from `steps`. */
export function renderSteps() {
  $("nm-steps").innerHTML = steps
    .map(
      (s, i) => `<li data-kind="${s.kind}" data-index="${i}"><b>${i + 1}. ${s.kind}</b>
      ${FIELDS[s.kind].map(([field, label, unit]) => `<label>${label} ${unit} <input data-field="${field}" type="number" step="any" value="${esc(String(s[field]))}"></label>`).join("")}
      <span class="step-buttons"><button type="button" data-move="-1" title="move up" ${i === 0 ? "disabled" : ""}>↑</button><button type="button" data-move="1" title="move down" ${i === steps.length - 1 ? "disabled" : ""}>↓</button><button type="button" data-remove title="remove" ${steps.length === 1 ? "disabled" : ""}>✕</button></span>
      <span class="why limits">${esc(limitsText(s))}</span><span class="why bad-text problems"></span>${s.kind === "clean" ? `<span class="why coverage"></span>` : ""}</li>`,
    )
    .join("");
  check();
}

/** Mark what is out of its limits, as the operator types; true if the steps can be sent. */
function check() {
  let ok = true;
  for (const li of /** @type {NodeListOf<HTMLElement>} */ (document.querySelectorAll("#nm-steps li"))) {
    const s = steps[Number(li.dataset.index)];
    const bad = problems(s);
    ok &&= bad.length === 0;
    /** @type {HTMLElement} */ (li.querySelector(".problems")).textContent = bad.join("; ");
    /** @type {HTMLElement} */ (li.querySelector(".limits")).textContent = limitsText(s);
    for (const input of /** @type {NodeListOf<HTMLInputElement>} */ (li.querySelectorAll("input[data-field]"))) {
      const [lo, hi] = limits(s.kind, input.dataset.field, s);
      const v = s[input.dataset.field ?? ""];
      input.classList.toggle("bad", !(Number.isFinite(v) && v >= lo && v <= hi));
    }
  }
  $("nm-check").textContent = ok ? `${steps.length} step${steps.length === 1 ? "" : "s"}${predicted ? `; ${predicted}` : ""}` : "fix the steps marked before creating the mission";
  if (ok) predictSoon();
  return ok;
}

// What each clean step would clean on the chosen pipeline (the station's closed form), and
// the speed or pressure that would clean all of it: asked as the operator types, once they pause.
let predictTimer = 0;
/** The whole mission's predicted cleaning, in words ("" before it is known). */
let predicted = "";
function predictSoon() {
  clearTimeout(predictTimer);
  predictTimer = window.setTimeout(async () => {
    const id = Number($("pipeline").value);
    if (!id) return;
    const asked = JSON.stringify(steps);
    // The clean steps alone (what they clean does not depend on the others), each checked above.
    /** @type {[Record<string, any>, number][]} */
    const cleans = [];
    steps.forEach((x, i) => x.kind === "clean" && cleans.push([x, i]));
    // Checked again as they are now (the operator may have typed on): nothing invalid is sent.
    if (!cleans.length || cleans.some(([x]) => problems(x).length)) return;
    const plan = await api(`/pipelines/${id}/coverage`, { method: "POST", body: { steps: cleans.map(([x]) => x) } }).catch(() => null);
    if (!plan || asked !== JSON.stringify(steps)) return;
    predicted = plan.steps.length ? `it would clean ${num(plan.predicted_cleaned_m, 1)} of the ${num(plan.planned_clean_m, 1)} m its clean steps cover` : "";
    const total = $("nm-check").textContent ?? "";
    if (!total.startsWith("fix")) $("nm-check").textContent = `${steps.length} step${steps.length === 1 ? "" : "s"}${predicted ? `; ${predicted}` : ""}`;
    for (const li of /** @type {NodeListOf<HTMLElement>} */ (document.querySelectorAll("#nm-steps li"))) {
      const out = li.querySelector(".coverage");
      if (!out) continue;
      const p = plan.steps.find((x) => cleans[x.step]?.[1] === Number(li.dataset.index));
      out.textContent = p ? p.said : "";
      out.classList.toggle("warn-text", !!p && p.coverage_fraction < 0.995);
    }
  }, 300);
}

$("nm-steps").addEventListener("input", (e) => {
  const input = /** @type {HTMLInputElement} */ (e.target);
  const li = /** @type {HTMLElement | null} */ (input.closest("li"));
  if (!li || !input.dataset.field) return;
  steps[Number(li.dataset.index)][input.dataset.field] = input.value.trim() === "" ? NaN : Number(input.value);
  check();
});

$("nm-steps").addEventListener("click", (e) => {
  const b = /** @type {HTMLElement} */ (e.target);
  const li = /** @type {HTMLElement | null} */ (b.closest("li"));
  if (!li || b.tagName !== "BUTTON") return;
  const i = Number(li.dataset.index);
  if (b.dataset.move) {
    const j = i + Number(b.dataset.move);
    [steps[i], steps[j]] = [steps[j], steps[i]];
  } else if (b.dataset.remove !== undefined) {
    steps.splice(i, 1);
  }
  renderSteps();
});

for (const b of /** @type {NodeListOf<HTMLButtonElement>} */ (document.querySelectorAll("#nm-add button[data-add]"))) {
  b.addEventListener("click", () => {
    const kind = b.dataset.add ?? "clean";
    const fresh = { ...FRESH[kind] };
    // A clean after another starts where the last one ended.
    const last = [...steps].reverse().find((s) => s.kind === "clean" || s.kind === "advance");
    if (kind === "clean" && last) {
      fresh.from_m = last.to_m;
      fresh.to_m = last.to_m + 20;
    }
    const ret = steps.length && steps[steps.length - 1].kind === "return";
    if (ret && kind !== "return") steps.splice(steps.length - 1, 0, fresh);
    else steps.push(fresh);
    renderSteps();
  });
}

// A stored mission into the form, to change and save as a new one.
$("nm-load").addEventListener("click", () => {
  const m = st.missions.find((x) => String(x.id) === $("mission").value);
  if (!m) return;
  steps = m.steps.map((s) => ({ ...s }));
  $("nm-name").value = `${m.name} (copy)`.slice(0, 100);
  /** @type {HTMLDetailsElement} */ (document.getElementById("new-mission-box")).open = true;
  renderSteps();
});

$("pipeline").addEventListener("change", () => check());

$("new-mission").addEventListener("submit", (e) => {
  e.preventDefault();
  act(/** @type {SubmitEvent} */ (e).submitter, async () => {
    if (!check()) throw new Error($("nm-check").textContent ?? "");
    const m = await api("/missions", { method: "POST", body: { name: $("nm-name").value.trim(), pipeline_id: Number($("pipeline").value), steps } });
    await loadMissions(m.id);
    return { result: `mission ${m.id} created: ${steps.length} steps` };
  });
});

renderSteps();
loadLimits()
  .then(renderSteps)
  .catch(() => {});
