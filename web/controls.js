// @ts-check
// What an operator may press and what it does: the lease, the enabled controls, toasts,
// the e-stop (REST and the open socket), hold-to-run drive, the robot's settings.
import { $, api, esc, words } from "./common.js";
import { loadStatus } from "./socket.js";
import { st } from "./state.js";
import { chainage, linkUp, refreshRecoveryButtons, renderRecovery, robotFailsafes } from "./view.js";

// ---------- the lease ----------

export function renderLease() {
  const l = st.lease;
  $("lease").textContent = l ? `${l.holder}${l.holder === st.me?.name ? " (you)" : ""}: “${l.reason}”` : "Nobody holds the lease.";
  renderRecovery();
  refreshControls();
}

$("lease-take").addEventListener("click", (e) =>
  act(e.target, async () => {
    st.lease = await api("/control/lease", { method: "POST", body: { reason: $("lease-reason").value.trim() } });
    renderLease();
  }),
);
$("lease-release").addEventListener("click", (e) =>
  act(e.target, async () => {
    await api("/control/lease", { method: "DELETE" });
    st.lease = null;
    renderLease();
  }),
);

// ---------- what may be pressed ----------

export function canCommand(need) {
  if (!st.me || st.me.role === "viewer" || !st.socketOpen) return false;
  if (need === "operator") return true;
  return st.lease?.holder === st.me.name;
}

export function refreshControls() {
  const m = st.control?.mission;
  const active = m && (m.state === "running" || m.state === "paused");
  const up = linkUp();
  for (const b of /** @type {NodeListOf<HTMLButtonElement>} */ (document.querySelectorAll("button.needs-lease, button.needs-operator"))) {
    const need = b.classList.contains("needs-lease") ? "lease" : "operator";
    let ok = canCommand(need);
    let why = !st.me || st.me.role === "viewer" ? "a viewer cannot command" : !st.socketOpen ? "no connection to the station" : need === "lease" && !ok ? "take the control lease first" : "";
    if (ok && b.classList.contains("needs-link") && !up) {
      ok = false;
      why = "the robot link is down";
    }
    b.disabled = !ok;
    b.title = why;
  }
  const sel = (id, cond, why) => {
    const b = $(id);
    if (!b.disabled && !cond) {
      b.disabled = true;
      b.title = why;
    }
  };
  const held = st.control?.blocking ? `the ${words(st.control.blocking)} alarm holds the robot: clear it first (Recovery)` : robotFailsafes().length ? "the robot has a failsafe latched: clear it first (Recovery)" : "";
  sel("dry-run", $("mission").value, "create or choose a mission first");
  sel("start", !active && $("mission").value && up && !held, active ? "a run is in progress" : !up ? "the robot link is down" : held || "choose a mission");
  sel("pause", m?.state === "running", "no run is running");
  sel("resume", m?.state === "paused" && !held, held || "no run is paused");
  sel("abort", active, "no run in progress");
  sel("return", up && !held && (chainage() ?? 0) > 0.5, held || (up ? "the robot is at the entrance" : "the robot link is down"));
  for (const id of ["drive", "preload", "arm-set", "jet-on"]) sel(id, !held, held);
  const mine = st.lease?.holder === st.me?.name;
  sel("lease-take", !mine, "you hold the lease");
  sel("lease-release", mine || (st.lease && st.me?.role === "admin"), st.lease ? `held by ${st.lease.holder}` : "nobody holds the lease");
  $("estop").disabled = !st.me || st.me.role === "viewer";
  $("estop").title = $("estop").disabled ? "a viewer cannot stop the robot" : "Emergency stop (Esc)";
  for (const i of /** @type {NodeListOf<HTMLInputElement>} */ (document.querySelectorAll("#console input, #console select"))) {
    if (i.classList.contains("sev") || i.classList.contains("local") || i.name === "plot-x") continue;
    i.disabled = !st.me || st.me.role === "viewer";
  }
  $("recovery-reason").disabled = !st.me || st.me.role === "viewer";
  // A viewer cannot store a mission: the form is not shown to one.
  $("new-mission-box").hidden = !st.me || st.me.role === "viewer";
  refreshRecoveryButtons();
  showReasons();
}

// Why a control is disabled, on a line under its row (a tablet has no hover).
function showReasons() {
  for (const row of /** @type {NodeListOf<HTMLElement>} */ (document.querySelectorAll("#console .row"))) {
    if (row.querySelector(":scope > .why:not(.auto)")) continue;
    const why = [...new Set([.../** @type {NodeListOf<HTMLButtonElement>} */ (row.querySelectorAll("button:disabled"))].map((b) => b.title).filter(Boolean))];
    let line = row.querySelector(":scope > .why.auto");
    if (!line) {
      line = document.createElement("span");
      line.className = "why auto";
      row.appendChild(line);
    }
    line.textContent = why.join("; ");
  }
}

// ---------- acting ----------

/** @type {ReturnType<typeof setTimeout> | undefined} */
export let toastTimer;
// What was done, for a few seconds; a refusal stays until it is read (a click on it).
export function toast(text, bad = false) {
  const t = $("toast");
  t.textContent = bad ? `${text} (click to close)` : text;
  t.className = `toast ${bad ? "bad" : "good"}`;
  t.hidden = false;
  clearTimeout(toastTimer);
  if (!bad) toastTimer = setTimeout(() => (t.hidden = true), 4000);
}
$("toast").addEventListener("click", () => ($("toast").hidden = true));

// Run one command from a button: the button is busy meanwhile; `said` is what was done, in
// words ("Jet on at 150 bar"), or the server's answer is shown.
export async function act(button, call, said) {
  const was = button?.dataset.label ?? button?.textContent;
  if (button) button.disabled = true;
  // Something slow (a start, a dry run) says at once that it is under way.
  const slow = setTimeout(() => toast(`${was ?? "command"}: under way…`), 300);
  try {
    const r = (await call()) ?? {};
    const answer = r.result && r.result !== "done" && r.result.toLowerCase() !== (was ?? "").toLowerCase() ? r.result : "done";
    toast(said ?? `${was ?? "command"}: ${answer}`);
    return r;
  } catch (e) {
    toast(`${was ?? "command"} refused: ${e.message}`, true);
    return undefined;
  } finally {
    clearTimeout(slow);
    if (button) button.disabled = false;
    refreshControls();
  }
}

// A step that cannot be undone (abort, return, jet on, a preload, the winch's mode) asks to be
// confirmed by sliding a slider to its end, which says what will happen: a double click cannot
// do it (QGroundControl's slide-to-confirm). The keyboard's End key slides it too. The slider
// goes on Cancel, Esc (which also stops everything), another confirmation, or after 10 s.
/** @type {{ box: HTMLElement, timer: number } | null} */
let asking = null;
export function closeConfirm() {
  if (!asking) return;
  clearTimeout(asking.timer);
  asking.box.remove();
  asking = null;
}
/** @param {EventTarget | null} target the button pressed @param {string} what @param {() => void} then */
export function confirmThen(target, what, then) {
  const button = /** @type {HTMLElement} */ (target);
  closeConfirm();
  const box = document.createElement("div");
  box.className = "slide-confirm";
  box.dataset.for = button.id;
  box.setAttribute("role", "group");
  box.innerHTML = `<label>Slide to confirm: <b>${esc(what)}</b> <input type="range" min="0" max="100" step="5" value="0"></label> <button type="button">Cancel</button> <span class="why">drag the handle to the end (or the arrow keys, End); closes in 20 s; Esc is the emergency stop</span>`;
  (button.closest(".row") ?? button).after(box);
  const slider = /** @type {HTMLInputElement} */ (box.querySelector("input"));
  slider.setAttribute("aria-label", `slide to the end to confirm ${what}`);
  // Only a drag from the handle moves it: a click on the track does not jump it to the end.
  let dragging = false;
  slider.addEventListener("pointerdown", (e) => {
    const r = slider.getBoundingClientRect();
    dragging = (e.clientX - r.left) / r.width <= 0.15;
    if (!dragging) e.preventDefault();
  });
  // Let go before the end and it springs back (the keyboard's steps stay).
  slider.addEventListener("change", () => {
    if (Number(slider.value) < 100) {
      if (dragging) slider.value = "0";
      dragging = false;
      return;
    }
    closeConfirm();
    then();
  });
  /** @type {HTMLButtonElement} */ (box.querySelector("button")).addEventListener("click", closeConfirm);
  asking = {
    box,
    timer: window.setTimeout(() => {
      closeConfirm();
      toast(`Not confirmed in 20 s: ${what} was not done (press the button again)`);
    }, 20000),
  };
  slider.focus();
}

// The e-stop on the open WebSocket: it needs no new connection (the station's may all be
// taken); answered by an "estop" message.
export function estopOnSocket() {
  const ws = st.socket;
  if (!ws || ws.readyState !== WebSocket.OPEN) return Promise.reject(new Error("no live connection"));
  return new Promise((resolve, reject) => {
    const timer = setTimeout(() => reject(new Error("no answer on the live connection")), 3000);
    (st.estopWaiters ||= []).push((m) => {
      clearTimeout(timer);
      if (m.error) reject(new Error(m.error));
      else resolve(m);
    });
    ws.send(JSON.stringify({ type: "estop" }));
  });
}

export async function estop() {
  if ($("estop").disabled) return;
  // Both paths at once; the first that carries it out answers.
  try {
    const r = await Promise.any([estopOnSocket(), api("/estop", { method: "POST" })]);
    toast(`EMERGENCY STOP: ${r.result}`, true);
  } catch (e) {
    // It stays until the operator dismisses it: a stop that did not happen must not vanish.
    // (A browser says "Failed to fetch" for a station that does not answer.)
    const why = (e.errors || [e]).map((x) => (x instanceof TypeError ? "the station did not answer" : x.message)).join("; ");
    $("estop-failed-text").textContent = `EMERGENCY STOP failed at ${new Date().toLocaleTimeString()}: ${why}. Use the hardware stop.`;
    $("estop-failed").hidden = false;
  }
  loadStatus().catch(() => {});
}
$("estop").addEventListener("click", estop);
$("estop-failed-dismiss").addEventListener("click", () => ($("estop-failed").hidden = true));
document.addEventListener(
  "keydown",
  (e) => {
    if (e.key === "Escape") {
      e.preventDefault();
      closeConfirm();
      estop();
    }
  },
  true,
);

export const num$ = (id) => Number($(id).value);

// Hold to run: the robot drives only while the Drive button is held (pointer, or Space/Enter on
// the focused button). The drive is sent with a hold of HOLD_S and renewed over the WebSocket
// every HOLD_EVERY_MS; letting go, leaving the button, the window losing focus or the page
// hiding sends a stop. A console that is closed or loses its connection renews nothing: the
// station stops the robot within the hold, and at once when the WebSocket closes.
export const HOLD_S = 1;
export const HOLD_EVERY_MS = 250;
export let holding = null;
export function holdStart(e) {
  const button = $("drive");
  if (holding || button.disabled) return;
  e.preventDefault();
  button.classList.add("held");
  const renew = () => {
    if (st.socketOpen) st.socket.send(JSON.stringify({ type: "hold", hold_s: HOLD_S }));
  };
  holding = { timer: setInterval(renew, HOLD_EVERY_MS) };
  api("/robot/drive", { method: "POST", body: { velocity_m_min: num$("drive-v"), hold_s: HOLD_S } }).catch((err) => {
    toast(`Drive refused: ${err.message}`, true);
    holdEnd(false);
  });
}
export function holdEnd(stop = true) {
  if (!holding) return;
  clearInterval(holding.timer);
  holding = null;
  $("drive").classList.remove("held");
  if (stop) act($("stop"), () => api("/robot/stop", { method: "POST" }));
}
$("drive").addEventListener("pointerdown", holdStart);
for (const ev of ["pointerup", "pointercancel", "pointerleave"]) $("drive").addEventListener(ev, () => holdEnd());
$("drive").addEventListener("keydown", (e) => {
  if ((e.key === " " || e.key === "Enter") && !e.repeat) holdStart(e);
});
$("drive").addEventListener("keyup", (e) => {
  if (e.key === " " || e.key === "Enter") holdEnd();
});
window.addEventListener("blur", () => holdEnd());
document.addEventListener("visibilitychange", () => {
  if (document.hidden) holdEnd();
});
$("stop").addEventListener("click", (e) => act(e.target, () => api("/robot/stop", { method: "POST" }), "Robot stopped"));
// A preload, the jet and the winch's mode change what the robot presses, sprays or pulls: each
// asks for a second press that says what will happen (Esc still stops everything).
$("preload").addEventListener("click", (e) => {
  const frame = $("preload-frame").value;
  const mm = num$("preload-mm");
  confirmThen(e.target, `${frame} preload to ${mm} mm`, () =>
    act(e.target, () => api("/robot/preload", { method: "POST", body: { frame, compression_mm: mm } }), `Preload ${frame} set to ${mm} mm`),
  );
});
$("arm-set").addEventListener("click", (e) =>
  act(e.target, () => api("/robot/arm", { method: "POST", body: { rpm: num$("arm-rpm") } }), num$("arm-rpm") ? `Arm at ${num$("arm-rpm")} rpm` : "Arm stopped"),
);
$("jet-on").addEventListener("click", (e) => {
  const bar = num$("jet-bar");
  confirmThen(e.target, `jet on at ${bar} bar`, () =>
    act(e.target, () => api("/robot/jet", { method: "POST", body: { on: true, pressure_bar: bar } }), `Jet on at ${bar} bar`),
  );
});
$("jet-off").addEventListener("click", (e) => act(e.target, () => api("/robot/jet", { method: "POST", body: { on: false } }), "Jet off"));
$("winch-set").addEventListener("click", (e) => {
  const mode = $("winch-select").value;
  const body = mode === "manual" ? { mode, speed_m_min: num$("winch-speed") } : { mode };
  const what = `winch ${mode}${mode === "manual" ? ` at ${num$("winch-speed")} m/min` : ""}`;
  confirmThen(e.target, what, () => act(e.target, () => api("/winch", { method: "POST", body }), what[0].toUpperCase() + what.slice(1)));
});
