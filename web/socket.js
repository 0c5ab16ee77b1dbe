// @ts-check
// The live stream: the WebSocket (`/api/v1/ws`, token as the subprotocol `bearer.<token>`), its
// messages (`WsMessage` of the OpenAPI document) and the status document read at start.
import { $, api, token } from "./common.js";
import { showLogin } from "./app.js";
import { estop, renderLease } from "./controls.js";
import { addEvents, catchUpEvents } from "./events.js";
import { RATE_HZ, st } from "./state.js";
import { heard, onControl, onCoverage, onTelemetry, refreshStale, renderLink } from "./view.js";

// ---------- the live stream ----------

export function connect() {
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
      case "coverage":
        onCoverage(m);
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

export async function loadStatus() {
  const s = await api("/status");
  st.link = { link: s.link, telemetry_age_ms: s.telemetry_age_ms, station_time_s: s.station_time_s };
  st.linkAt = performance.now();
  st.lease = s.lease;
  if (s.telemetry) onTelemetry(s.telemetry);
  onControl({ ...s.control, winch: s.winch });
  renderLink();
  renderLease();
}
