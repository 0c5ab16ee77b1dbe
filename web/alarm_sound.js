// @ts-check
// An alarm is heard: while a critical alarm stands that this console has not acknowledged,
// it beeps (Web Audio, no file). Acknowledging stops the sound here and is audited
// (`POST /api/v1/alarms/{kind}/acknowledge`); the alarm stands until it is cleared. The sound
// can be muted in this browser, never for the emergency stop.
import { $, api } from "./common.js";
import { toast } from "./controls.js";
import { st } from "./state.js";

/** Kinds acknowledged here while they stand (forgotten once cleared, so a new one sounds). */
const acked = new Set();
/** @type {AudioContext | null} */
let audio = null;
let lastBeep = 0;

/** @type {HTMLInputElement} */ ($("mute-alarms")).checked = localStorage.getItem("mute_alarms") === "1";
$("mute-alarms").addEventListener("change", (e) => {
  localStorage.setItem("mute_alarms", /** @type {HTMLInputElement} */ (e.target).checked ? "1" : "0");
});

// A browser lets a page sound only after a gesture: the first press anywhere makes the context.
window.addEventListener("pointerdown", () => {
  audio ??= new AudioContext();
  if (audio.state === "suspended") audio.resume();
}, { capture: true });

function beep() {
  if (!audio || audio.state !== "running") return;
  const osc = audio.createOscillator();
  const gain = audio.createGain();
  osc.type = "square";
  osc.frequency.value = 880;
  gain.gain.value = 0.15;
  osc.connect(gain).connect(audio.destination);
  osc.start();
  osc.stop(audio.currentTime + 0.25);
}

/** The critical alarms that sound now, by kind. */
function sounding() {
  const muted = /** @type {HTMLInputElement} */ ($("mute-alarms")).checked;
  const active = (st.control?.alarms ?? []).filter((a) => a.severity === "critical").map((a) => a.kind);
  for (const k of [...acked]) if (!active.includes(k)) acked.delete(k);
  return active.filter((k) => !acked.has(k) && (!muted || k === "emergency_stop"));
}

/** Called four times a second: beep once a second while an alarm sounds. */
export function refreshAlarmSound() {
  const kinds = sounding();
  document.body.dataset.sounding = kinds.join(" ");
  $("alarm-sound").hidden = kinds.length === 0;
  $("alarm-sound-text").textContent = kinds.length ? `Alarm sounding: ${kinds.map((k) => k.replaceAll("_", " ")).join(", ")}.` : "";
  const now = performance.now();
  if (kinds.length && now - lastBeep >= 1000) {
    lastBeep = now;
    beep();
  }
}

$("alarm-ack").addEventListener("click", async () => {
  const kinds = sounding();
  for (const k of kinds) acked.add(k);
  refreshAlarmSound();
  // (Audited at the station; the sound stops here whether or not the station answers.)
  const said = await Promise.allSettled(kinds.map((k) => api(`/alarms/${k}/acknowledge`, { method: "POST" })));
  const failed = said.filter((r) => r.status === "rejected").length;
  toast(failed ? `Acknowledged here; the station did not record ${failed} of them` : `Acknowledged: ${kinds.map((k) => k.replaceAll("_", " ")).join(", ")} (the alarm stands until cleared)`, failed > 0);
});
