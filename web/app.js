// Polls /api/v1/status with the operator's token and shows it. The token comes from the
// address (`#token=…`, then removed from it), or is asked for, and is kept for this tab only.
const $ = (id) => document.getElementById(id);
const fromHash = new URLSearchParams(location.hash.slice(1)).get("token");
if (fromHash) {
  sessionStorage.setItem("token", fromHash);
  history.replaceState(null, "", location.pathname);
}
$("login").addEventListener("submit", (e) => {
  e.preventDefault();
  sessionStorage.setItem("token", $("token").value.trim());
  $("login").hidden = true;
});
const fmt = (x, d = 1) => (x === null || x === undefined ? "—" : Number(x).toFixed(d));

function show(status) {
  const link = status.link;
  const badge = $("link");
  badge.textContent = `link ${link.state}`;
  badge.className = `badge ${link.state === "up" ? "up" : "down"}`;
  $("transport").textContent = link.transport;
  $("rtt").textContent = fmt(link.rtt_ms, 2);
  $("frames").textContent = `${link.total.frames_rx} / ${link.total.frames_tx}`;
  $("errors").textContent = `${link.total.crc_errors} / ${link.total.frames_lost}`;
  $("last-error").textContent = link.last_error ?? "—";
  const t = status.telemetry;
  if (!t) return;
  $("mode").textContent = t.mode;
  $("failsafes").textContent = t.failsafes.length ? t.failsafes.join(", ") : "none";
  $("odometry").textContent = fmt(t.odometry_m, 2);
  $("speed").textContent = fmt(t.speed_m_min, 2);
  $("robot-time").textContent = fmt(t.robot_time_s, 1);
  $("voltage").textContent = fmt(t.supply_voltage_v, 0);
  $("power").textContent = fmt(t.supply_power_w, 0);
  $("arm").textContent = fmt(t.arm_rpm, 0);
  $("jet").textContent = fmt(t.jet_pressure_bar, 0);
  const rows = t.wheels.map((w, i) =>
    `<tr><td>${i + 1}</td><td>${fmt(w.speed_m_min, 2)}</td><td>${fmt(w.torque_nm, 1)}</td>` +
    `<td>${fmt(w.compression_mm, 2)}</td><td>${fmt(w.normal_force_n, 0)}</td></tr>`);
  document.querySelector("#wheels tbody").innerHTML = rows.join("");
}

async function poll() {
  try {
    const token = sessionStorage.getItem("token") ?? "";
    const r = await fetch("/api/v1/status", { cache: "no-store", headers: { Authorization: `Bearer ${token}` } });
    if (r.status === 401) {
      $("login").hidden = false;
      throw new Error("a token is needed");
    }
    if (!r.ok) throw new Error(`HTTP ${r.status}`);
    show(await r.json());
  } catch (e) {
    const badge = $("link");
    badge.textContent = `station unreachable (${e.message})`;
    badge.className = "badge down";
  }
  setTimeout(poll, 500);
}
poll();
