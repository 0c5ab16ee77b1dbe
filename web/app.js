// @ts-check
// The operators' console. State comes live over the WebSocket (`/api/v1/ws`, token as the
// subprotocol `bearer.<token>`); every button is one REST call that goes through the station's
// control core, and a refusal is shown with the server's own reason. Nothing here decides
// what is safe: the page only disables what cannot work and says why.
// Modules: state.js, socket.js, view.js, controls.js, missions.js, plots.js, events.js,
// observations.js, mission_form.js, alarm_sound.js.
import { $, api, token, setToken } from "./common.js";
import { refreshControls } from "./controls.js";
import { loadJob, loadPipelines, loadRuns } from "./missions.js";
import { makePlots } from "./plots.js";
import { connect, loadStatus } from "./socket.js";
import { st } from "./state.js";
import { refreshStale } from "./view.js";
import { refreshObservationForm } from "./observations.js";
import "./mission_form.js";
import { refreshAlarmSound } from "./alarm_sound.js";

// ---------- login, role ----------

export function showLogin(message) {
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

export async function boot() {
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
  await Promise.allSettled([loadPipelines(), loadStatus(), loadJob()]);
  await loadRuns();
  connect();
  refreshControls();
}

// ---------- start ----------

setInterval(() => {
  refreshStale();
  refreshControls();
  refreshObservationForm();
  refreshAlarmSound();
}, 250);
makePlots();
boot();
