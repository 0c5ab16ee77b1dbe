// @ts-check
// The event log: events from the socket, one catch-up from `/events` per connection.
import { $, api, clock, esc, words } from "./common.js";
import { loadObservations } from "./observations.js";
import { st } from "./state.js";

// ---------- events ----------

/** @param {{at_ms: number, source: string, kind: string, phase: string, reason: string}} e */
export const eventKey = (e) => `${e.at_ms}|${e.source}|${e.kind}|${e.phase}|${e.reason}`;

/** Events from the socket or the log, each kept once, in time order, the latest 500. @param {any[]} rows */
export function addEvents(rows) {
  let added = false;
  let observed = false;
  for (const r of rows) {
    const k = eventKey(r);
    if (st.eventKeys.has(k)) continue;
    st.eventKeys.add(k);
    st.events.push(r);
    st.lastEventMs = Math.max(st.lastEventMs, r.at_ms);
    added = true;
    observed ||= r.kind === "observation" && r.run_id === st.run?.id;
  }
  if (!added) return;
  // (Another console's observation: the strip shows it too.)
  if (observed) loadObservations();
  st.events.sort((a, b) => a.at_ms - b.at_ms);
  for (const gone of st.events.splice(0, Math.max(0, st.events.length - 500))) st.eventKeys.delete(eventKey(gone));
  renderEvents();
}

/** The log's events since the latest this page holds (one request, at each connection). */
export async function catchUpEvents() {
  try {
    addEvents(await api(`/events?from_ms=${st.lastEventMs}&severity=info`));
  } catch {
    // without a database the socket's events are all there is
  }
}

export const SHAPE = { info: "·", warning: "▲", error: "◆", critical: "■" };

export function renderEvents() {
  const checked = /** @type {NodeListOf<HTMLInputElement>} */ (document.querySelectorAll("input.sev:checked"));
  const show = new Set([...checked].map((i) => i.value));
  $("events").innerHTML = st.events
    .filter((e) => show.has(e.severity))
    .slice(-200)
    .reverse()
    .map(
      (e) =>
        `<tr class="sev-${esc(e.severity)}"><td>${clock(e.at_ms)}</td><td>${SHAPE[e.severity] ?? ""} ${esc(e.severity)}</td><td>${esc(words(e.source))}</td><td>${esc(words(e.kind))}${e.phase && e.phase !== "info" ? ` (${esc(e.phase === "repeated" ? "still active" : e.phase)})` : ""}</td><td>${esc(e.reason)}</td></tr>`,
    )
    .join("");
}
for (const c of document.querySelectorAll("input.sev")) c.addEventListener("change", renderEvents);
