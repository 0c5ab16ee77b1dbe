// @ts-check
// The operators' console. State comes live over the WebSocket (`/api/v1/ws`, token as the
// subprotocol `bearer.<token>`); every button is one REST call that goes through the station's
// control core, and a refusal is shown with the server's own reason. Nothing here decides
// what is safe: the page only disables what cannot work and says why.
import { $, api, ApiError, token, setToken, num, kN, hms, clock, esc, pipelineStrip, cleanedStretches } from "./common.js";

const RATE_HZ = 10;
const STALE_TELEMETRY_MS = 1000; // the robot sends at 50 Hz; a second without a sample is stale
const STALE_SOCKET_MS = 2000; // the station sends the link's state twice a second
const PLOT_POINTS = 3600; // one hour at 1 Hz over time
const BIN_M = 0.5; // over chainage

const st = {
  me: null,
  link: null, // the last `link` message
  linkAt: 0, // when it came (page clock, ms)
  telemetry: null,
  control: null,
  lease: null,
  socket: null,
  socketOpen: false,
  retries: 0,
  pipelines: [],
  missions: [],
  run: null, // the run in progress (row), if any
  runMission: null, // its mission
  events: [],
  /** @type {Set<string>} */
  eventKeys: new Set(),
  lastEventMs: 0,
  stationMs: 0, // the station's clock (UNIX ms) in its latest message
  stationMsAt: 0, // and when that message came (performance.now())
  plots: [],
  series: { t: [], speed: [], tension: [], margin: [] },
  byChainage: new Map(),
  lastPlotAt: 0,
  marginTrend: [],
};

// ---------- login, role ----------

function showLogin(message) {
  $("login").hidden = false;
  $("console").classList.add("locked");
  $("login-error").textContent = message ?? "";
  $("token").focus();
}

$("login").addEventListener("submit", (e) => {
  e.preventDefault();
  setToken($("token").value.trim());
  $("token").value = "";
  boot();
});

$("logout").addEventListener("click", () => {
  setToken("");
  st.socket?.close();
  st.me = null;
  showLogin("Logged out.");
  refreshControls();
});

async function boot() {
  if (!token()) return showLogin();
  try {
    st.me = await api("/me");
  } catch (e) {
    st.me = null;
    return showLogin(e.status === 401 ? "This token is not known to the station." : `The station does not answer: ${e.message}`);
  }
  $("login").hidden = true;
  $("console").classList.remove("locked");
  $("who").textContent = `${st.me.name} · ${st.me.role}`;
  await Promise.allSettled([loadPipelines(), loadStatus()]);
  await loadRuns();
  connect();
  refreshControls();
}

// ---------- the live stream ----------

function connect() {
  st.socket?.close();
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${proto}://${location.host}/api/v1/ws?rate_hz=${RATE_HZ}`, [`bearer.${localStorage.getItem("token")}`]);
  st.socket = ws;
  ws.onopen = () => {
    st.socketOpen = true;
    st.retries = 0;
    refreshStale();
    // What the log holds that this page has not seen (the station was away, or the page
    // just opened); from now on events come on the socket.
    catchUpEvents();
  };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    switch (m.type) {
      case "telemetry":
        heard(m.received_at_ms);
        onTelemetry(m.telemetry);
        break;
      case "control":
        onControl(m);
        break;
      case "link":
        heard(m.at_ms);
        st.link = m;
        st.linkAt = performance.now();
        renderLink();
        break;
      case "events":
        addEvents(m.events);
        break;
      case "lease":
        st.lease = m.lease;
        renderLease();
        break;
      case "estop": {
        const waiting = st.estopWaiters || [];
        st.estopWaiters = [];
        for (const w of waiting) w(m);
        break;
      }
      default:
        break;
    }
  };
  ws.onclose = () => {
    if (st.socket !== ws) return;
    st.socketOpen = false;
    refreshStale();
    if (!st.me) return;
    st.retries += 1;
    const wait = Math.min(5000, 250 * 2 ** Math.min(st.retries, 5));
    setTimeout(async () => {
      if (st.socket !== ws) return;
      try {
        await api("/me");
        connect();
      } catch (e) {
        if (e.status === 401) showLogin("The station no longer knows this token.");
        else setTimeout(() => ws.onclose?.(new CloseEvent("close")), 0);
      }
    }, wait);
  };
}

async function loadStatus() {
  const s = await api("/status");
  st.link = { link: s.link, telemetry_age_ms: s.telemetry_age_ms, station_time_s: s.station_time_s };
  st.linkAt = performance.now();
  st.lease = s.lease;
  if (s.telemetry) onTelemetry(s.telemetry);
  onControl({ ...s.control, winch: s.winch });
  renderLink();
  renderLease();
}

// ---------- telemetry ----------

function onTelemetry(t) {
  st.telemetry = t;
  st.telemetryAt = performance.now();
  $("chainage").textContent = num(chainage(), 2);
  $("speed").textContent = num(t.speed_m_min, 2);
  $("mode").textContent = t.mode;
  $("robot-time").textContent = num(t.robot_time_s, 2);
  $("failsafes").textContent = t.failsafes.length ? t.failsafes.join(", ") : "none";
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
function heard(ms) {
  st.stationMs = ms;
  st.stationMsAt = performance.now();
}

/** The station's clock now, UNIX s: its latest word, and the time passed here since. */
function stationNow() {
  return st.stationMs ? (st.stationMs + performance.now() - st.stationMsAt) / 1000 : Date.now() / 1000;
}

function chainage() {
  return st.control?.traction?.chainage_m ?? st.telemetry?.odometry_m ?? null;
}

// Wheels 1–3 front, 4–6 rear, at φ, φ−120°, φ+120° clockwise from the top (MODEL.md), φ = roll.
function drawWheels(t) {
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

function onControl(c) {
  const prevMission = st.control?.mission;
  st.control = c;
  const tr = c.traction;
  const w = c.winch;
  $("margin").textContent = kN(tr?.margin_n);
  $("margin").className = `big ${tr && tr.margin_n < 1000 ? "bad-text" : tr && tr.margin_n < 2500 ? "warn-text" : ""}`;
  $("available").textContent = kN(tr?.available_n);
  $("load").textContent = kN(tr?.load_n);
  $("excess").textContent = kN(tr?.effort_excess_n);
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
  $("slack").textContent = num(w?.slack_m, 2);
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

const modeName = (m) => (typeof m === "string" ? m : m && "manual" in m ? "manual" : "—");

function renderMission() {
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
    badge.textContent = `${id}${word}${m.state === "running" || m.state === "paused" ? ` · step ${m.step + 1}/${m.steps}` : ""}`;
    badge.className = `badge ${m.state === "paused" ? "warn" : m.state === "running" ? "good" : "quiet"}`;
    const name = st.runMission ? `“${st.runMission.name}”: ` : "";
    const step = st.runMission?.steps?.[m.step];
    const what = step ? describeStep(step) : "";
    const live = m.state === "running" || m.state === "paused";
    $("progress").innerHTML = `${esc(name)}step ${m.step + 1} of ${m.steps}${what ? ` (${esc(what)})` : ""}, ${esc(m.state)}${m.reason ? `: <b>${esc(m.reason)}</b>` : ""}.${live ? ` ETA ${hms(m.eta_s)}` : ""}`;
    const done = m.state === "completed" ? 1 : m.steps ? m.step / m.steps : 0;
    $("progress-bar").style.width = `${Math.round(done * 100)}%`;
  }
  drawStrip();
}

function describeStep(s) {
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

function drawStrip() {
  const pipeline = st.pipelines.find((p) => p.id === (st.runMission?.pipeline_id ?? Number($("pipeline").value))) ?? st.pipelines[0];
  if (!pipeline) return;
  $("pipe-name").textContent = `${pipeline.name}, ${num(pipeline.length_m, 0)} m`;
  const m = st.control?.mission;
  const stretches = cleanedStretches(st.runMission?.steps, m?.step ?? 0, chainage(), m?.state === "completed");
  pipelineStrip($("strip"), pipeline, { robot_m: chainage(), reach_m: st.control?.traction?.reach_m ?? null, ...stretches });
}

// ---------- link, staleness, alarms ----------

function renderLink() {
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
function robotFailsafes() {
  const set = new Set(st.telemetry?.failsafes ?? []);
  for (const f of st.link?.link?.robot_failsafes ?? []) set.add(f);
  return [...set];
}

function renderRobotBadge() {
  const fs = robotFailsafes();
  const badge = $("robot-state");
  if (fs.length) {
    badge.textContent = `ROBOT FAILSAFE: ${fs.join(", ")}`;
    badge.className = "badge bad";
  } else {
    const stale = st.link?.link?.state !== "up" || telemetryStale();
    badge.textContent = `robot ${st.telemetry?.mode ?? "—"}${st.telemetry && stale ? " (last known)" : ""}`;
    badge.className = "badge quiet";
  }
}

function linkUp() {
  return st.socketOpen && st.link?.link?.state === "up" && !socketStale();
}

const socketStale = () => performance.now() - st.linkAt > STALE_SOCKET_MS;
const telemetryStale = () => !st.telemetryAt || performance.now() - st.telemetryAt > STALE_TELEMETRY_MS || (st.link?.telemetry_age_ms ?? 0) > STALE_TELEMETRY_MS;

function refreshStale() {
  const notes = [];
  const sock = $("socket-state");
  if (!st.me) {
    sock.textContent = "not logged in";
    sock.className = "badge quiet";
    $("stale").hidden = true;
    document.body.classList.remove("stale-data");
    return;
  }
  if (!st.socketOpen) {
    notes.push("No connection to the station: reconnecting. Values shown are from before.");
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
  else if (st.telemetry && telemetryStale()) notes.push(`Telemetry is stale (${num((st.link?.telemetry_age_ms ?? 0) / 1000, 1)} s old).`);
  const stale = notes.length > 0;
  $("stale").hidden = !stale;
  $("stale").textContent = notes.join(" ");
  document.body.classList.toggle("stale-data", stale);
}

function renderBanner() {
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
function renderRecovery() {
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
    steps.push({ text: `The robot latched ${fs.join(", ")}. Find and remove the cause, then clear it on the robot.`, action: "failsafes", label: `Clear the robot's ${fs.join(", ")}` });
  }
  // The drive first (its reset, its link), the tether's state last (its tension must have
  // come down, which the winch does once its drive answers).
  const order = ["emergency_stop", "leak", "robot_failsafe", "link_loss", "winch_fault", "winch_link"];
  const rank = (k) => (order.includes(k) ? order.indexOf(k) : order.length);
  for (const a of [...alarms].sort((x, y) => rank(x.kind) - rank(y.kind))) {
    steps.push({ text: `Station alarm ${a.kind} (${a.severity}): ${a.reason}.`, action: `alarm:${a.kind}`, label: `Clear alarm ${a.kind}` });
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

function refreshRecoveryButtons() {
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
  else if (action === "resume" && st.run) await act(b, () => api(`/runs/${st.run.id}/resume`, { method: "POST" }));
  await loadStatus().catch(() => {});
});

// ---------- the lease ----------

function renderLease() {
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

function canCommand(need) {
  if (!st.me || st.me.role === "viewer" || !st.socketOpen) return false;
  if (need === "operator") return true;
  return st.lease?.holder === st.me.name;
}

function refreshControls() {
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
  const held = st.control?.blocking ? `the ${st.control.blocking} alarm holds the robot: clear it first (Recovery)` : robotFailsafes().length ? "the robot has a failsafe latched: clear it first (Recovery)" : "";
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
    if (i.classList.contains("sev") || i.name === "plot-x") continue;
    i.disabled = !st.me || st.me.role === "viewer";
  }
  $("recovery-reason").disabled = !st.me || st.me.role === "viewer";
  refreshRecoveryButtons();
}

// ---------- acting ----------

/** @type {ReturnType<typeof setTimeout> | undefined} */
let toastTimer;
function toast(text, bad = false) {
  const t = $("toast");
  t.textContent = text;
  t.className = `toast ${bad ? "bad" : "good"}`;
  t.hidden = false;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => (t.hidden = true), bad ? 10000 : 3000);
}

// Run one command from a button: the button is busy meanwhile, the server's answer is shown.
async function act(button, call, done = "done") {
  const was = button?.textContent;
  if (button) button.disabled = true;
  try {
    const r = (await call()) ?? {};
    const said = r.result && r.result.toLowerCase() !== (was ?? "").toLowerCase() ? r.result : done;
    toast(`${was ?? "command"}: ${said}`);
    return r;
  } catch (e) {
    toast(`${was ?? "command"} refused: ${e.message}`, true);
    return undefined;
  } finally {
    if (button) button.disabled = false;
    refreshControls();
  }
}

// A second press within 4 s confirms a step that cannot be undone.
function confirmed(button, what) {
  if (button.dataset.armed === "1") {
    delete button.dataset.armed;
    button.textContent = button.dataset.label;
    return true;
  }
  button.dataset.label = button.textContent;
  button.dataset.armed = "1";
  button.textContent = `Confirm ${what}?`;
  setTimeout(() => {
    if (button.dataset.armed === "1") {
      delete button.dataset.armed;
      button.textContent = button.dataset.label;
    }
  }, 4000);
  return false;
}

// The e-stop on the open WebSocket: it needs no new connection (the station's may all be
// taken); answered by an "estop" message.
function estopOnSocket() {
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

async function estop() {
  if ($("estop").disabled) return;
  // Both paths at once; the first that carries it out answers.
  try {
    const r = await Promise.any([estopOnSocket(), api("/estop", { method: "POST" })]);
    toast(`EMERGENCY STOP: ${r.result}`, true);
  } catch (e) {
    const why = (e.errors || [e]).map((x) => x.message).join("; ");
    toast(`EMERGENCY STOP failed: ${why}. Use the hardware stop.`, true);
  }
  loadStatus().catch(() => {});
}
$("estop").addEventListener("click", estop);
document.addEventListener(
  "keydown",
  (e) => {
    if (e.key === "Escape") {
      e.preventDefault();
      estop();
    }
  },
  true,
);

const num$ = (id) => Number($(id).value);

// Hold to run: the robot drives only while the Drive button is held (pointer, or Space/Enter on
// the focused button). The drive is sent with a hold of HOLD_S and renewed over the WebSocket
// every HOLD_EVERY_MS; letting go, leaving the button, the window losing focus or the page
// hiding sends a stop. A console that is closed or loses its connection renews nothing: the
// station stops the robot within the hold, and at once when the WebSocket closes.
const HOLD_S = 1;
const HOLD_EVERY_MS = 250;
let holding = null;
function holdStart(e) {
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
function holdEnd(stop = true) {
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
$("stop").addEventListener("click", (e) => act(e.target, () => api("/robot/stop", { method: "POST" })));
$("preload").addEventListener("click", (e) =>
  act(e.target, () => api("/robot/preload", { method: "POST", body: { frame: $("preload-frame").value, compression_mm: num$("preload-mm") } })),
);
$("arm-set").addEventListener("click", (e) => act(e.target, () => api("/robot/arm", { method: "POST", body: { rpm: num$("arm-rpm") } })));
$("jet-on").addEventListener("click", (e) => act(e.target, () => api("/robot/jet", { method: "POST", body: { on: true, pressure_bar: num$("jet-bar") } })));
$("jet-off").addEventListener("click", (e) => act(e.target, () => api("/robot/jet", { method: "POST", body: { on: false } })));
$("winch-set").addEventListener("click", (e) => {
  const mode = $("winch-select").value;
  const body = mode === "manual" ? { mode, speed_m_min: num$("winch-speed") } : { mode };
  act(e.target, () => api("/winch", { method: "POST", body }));
});

// ---------- missions and runs ----------

async function loadPipelines() {
  st.pipelines = await api("/pipelines");
  const sel = $("pipeline");
  const keep = sel.value;
  sel.innerHTML = st.pipelines.map((p) => `<option value="${p.id}">${esc(p.name)} (${num(p.length_m, 0)} m)</option>`).join("");
  if (keep) sel.value = keep;
  await loadMissions();
}

async function loadMissions(select) {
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

async function loadRuns() {
  const runs = await api("/runs").catch(() => []);
  const active = runs.filter((r) => r.state === "running" || r.state === "paused").sort((a, b) => b.id - a.id)[0];
  const latest = runs.sort((a, b) => b.id - a.id)[0];
  const run = active ?? (st.control?.mission ? latest : null);
  const fresh = run && run.id !== st.run?.id;
  st.run = run ?? null;
  st.runMission = run ? (st.missions.find((m) => m.id === run.mission_id) ?? (await api(`/missions/${run.mission_id}`).catch(() => null))) : null;
  /** @type {HTMLAnchorElement} */ (/** @type {unknown} */ ($("report-link"))).href = run ? `/report.html?run=${run.id}` : latest ? `/report.html?run=${latest.id}` : "/report.html";
  if (fresh) await loadHistory(run.id);
  renderMission();
}

// Opening the page mid-run: the run so far, from its 1 Hz history.
async function loadHistory(runId) {
  const rows = await api(`/runs/${runId}/history`).catch(() => []);
  const s = st.series;
  for (const k of Object.keys(s)) s[k].length = 0;
  st.byChainage.clear();
  for (const r of rows) push(r.at_ms / 1000, r.chainage_m, r.speed_m_min, r.tension_n, r.margin_n);
  redrawPlots();
}

// The dry run: the station's core against the simulator on the mission's pipeline.
function dryRunText(d) {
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
    (d.cause ? `. ${d.cause}` : "")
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
$("abort").addEventListener("click", (e) => st.run && confirmed(e.target, "abort") && act(e.target, () => api(`/runs/${st.run.id}/abort`, { method: "POST" })));
// Return: end the run in progress, then a one-step mission that reverses to the entrance.
$("return").addEventListener("click", (e) => {
  if (!confirmed(e.target, "return")) return;
  act(e.target, async () => {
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
  });
});

$("new-mission").addEventListener("submit", (e) => {
  e.preventDefault();
  act(e.submitter, async () => {
    const speed = num$("nm-speed");
    /** @type {Record<string, string | number>[]} */
    const steps = [{ kind: "clean", from_m: num$("nm-from"), to_m: num$("nm-to"), speed_m_min: speed, arm_rpm: num$("nm-rpm"), jet_pressure_bar: num$("nm-bar") }];
    if ($("nm-return").checked) steps.push({ kind: "return", speed_m_min: speed });
    const m = await api("/missions", { method: "POST", body: { name: $("nm-name").value.trim(), pipeline_id: Number($("pipeline").value), steps } });
    await loadMissions(m.id);
    return { result: `mission ${m.id} created` };
  });
});

// ---------- plots ----------

function push(t, x, speed, tension, margin) {
  const s = st.series;
  s.t.push(t);
  s.speed.push(speed);
  s.tension.push(tension === null || tension === undefined ? null : tension / 1000);
  s.margin.push(margin === null || margin === undefined ? null : margin / 1000);
  if (s.t.length > PLOT_POINTS) for (const k of Object.keys(s)) s[k].shift();
  if (speed !== null && x !== null && x !== undefined) {
    st.byChainage.set(Math.round(x / BIN_M), [speed, tension === null || tension === undefined ? null : tension / 1000, margin === null || margin === undefined ? null : margin / 1000]);
  }
}

function sample() {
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

const overChainage = () =>
  /** @type {HTMLInputElement | null} */ (document.querySelector('input[name="plot-x"]:checked'))?.value === "chainage";

function makePlots() {
  const box = $("plots");
  box.innerHTML = "";
  const width = Math.max(280, box.clientWidth / (box.clientWidth > 900 ? 3 : 1) - 16);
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
        series: [{ label: byX ? "chainage m" : "time" }, { label, stroke, width: 2, spanGaps: false }],
      },
      [[], []],
      div,
    );
  });
  redrawPlots();
}

function redrawPlots() {
  if (!st.plots.length || typeof uPlot === "undefined") return;
  let xs;
  let cols;
  if (overChainage()) {
    const keys = [...st.byChainage.keys()].sort((a, b) => a - b);
    xs = keys.map((k) => k * BIN_M);
    cols = [0, 1, 2].map((i) => keys.map((k) => st.byChainage.get(k)[i]));
  } else {
    xs = st.series.t;
    cols = [st.series.speed, st.series.tension, st.series.margin];
  }
  st.plots.forEach((p, i) => p.setData([xs, cols[i]]));
  $("plots").dataset.points = String(xs.length);
}

for (const r of document.querySelectorAll('input[name="plot-x"]')) r.addEventListener("change", makePlots);
let resizeTimer;
window.addEventListener("resize", () => {
  clearTimeout(resizeTimer);
  resizeTimer = setTimeout(makePlots, 200);
});

// ---------- events ----------

/** @param {{at_ms: number, source: string, kind: string, phase: string, reason: string}} e */
const eventKey = (e) => `${e.at_ms}|${e.source}|${e.kind}|${e.phase}|${e.reason}`;

/** Events from the socket or the log, each kept once, in time order, the latest 500. @param {any[]} rows */
function addEvents(rows) {
  let added = false;
  for (const r of rows) {
    const k = eventKey(r);
    if (st.eventKeys.has(k)) continue;
    st.eventKeys.add(k);
    st.events.push(r);
    st.lastEventMs = Math.max(st.lastEventMs, r.at_ms);
    added = true;
  }
  if (!added) return;
  st.events.sort((a, b) => a.at_ms - b.at_ms);
  for (const gone of st.events.splice(0, Math.max(0, st.events.length - 500))) st.eventKeys.delete(eventKey(gone));
  renderEvents();
}

/** The log's events since the latest this page holds (one request, at each connection). */
async function catchUpEvents() {
  try {
    addEvents(await api(`/events?from_ms=${st.lastEventMs}&severity=info`));
  } catch {
    // without a database the socket's events are all there is
  }
}

const SHAPE = { info: "·", warning: "▲", error: "◆", critical: "■" };

function renderEvents() {
  const checked = /** @type {NodeListOf<HTMLInputElement>} */ (document.querySelectorAll("input.sev:checked"));
  const show = new Set([...checked].map((i) => i.value));
  $("events").innerHTML = st.events
    .filter((e) => show.has(e.severity))
    .slice(-200)
    .reverse()
    .map(
      (e) =>
        `<tr class="sev-${esc(e.severity)}"><td>${clock(e.at_ms)}</td><td>${SHAPE[e.severity] ?? ""} ${esc(e.severity)}</td><td>${esc(e.source)}</td><td>${esc(e.kind)}${e.phase && e.phase !== "info" ? ` (${esc(e.phase)})` : ""}</td><td>${esc(e.reason)}</td></tr>`,
    )
    .join("");
}
for (const c of document.querySelectorAll("input.sev")) c.addEventListener("change", renderEvents);

// ---------- start ----------

setInterval(() => {
  refreshStale();
  refreshControls();
}, 250);
makePlots();
boot();
