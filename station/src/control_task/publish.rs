//! What the control task hands on besides the store's rows: the channels of the recording
//! (and the live server), the coverage map's changes, the run's state in the event log.

use super::records::Books;
use crate::control::mission::{Checkpoint, State};
use crate::ids::RunId;
use crate::recorder::Topic;
use crate::store::Record;
use clock::Clock;

impl Books {
    /// Where the link hands its frames and samples: the recorder while a file is open, the
    /// live server always (with `--foxglove`).
    pub(super) fn set_tap(&self) {
        let recorder = self.recording_open.then(|| self.rec.recorder.clone());
        let live = self.rec.live.clone();
        let tap = (recorder.is_some() || live.is_some()).then(|| crate::link::Tap {
            recorder,
            live,
            timeline: self.rec.timeline,
        });
        self.link.set_tap(tap);
    }

    /// One message of a channel of the recording, at `ns`: to the open file and to the live
    /// server's clients that subscribe to it, encoded once for both (not at all for neither).
    pub(super) fn publish<T: serde::Serialize>(&self, topic: Topic, ns: u64, value: &T) {
        let live = self.rec.live.as_ref().filter(|l| l.wants(topic));
        if !self.recording_open && live.is_none() {
            return;
        }
        let data = serde_json::to_vec(value).expect("JSON");
        match (live, self.recording_open) {
            (Some(l), true) => {
                l.bytes(topic, ns, data.clone());
                self.rec.recorder.raw(topic, ns, data);
            }
            (Some(l), false) => l.bytes(topic, ns, data),
            (None, _) => self.rec.recorder.raw(topic, ns, data),
        }
    }

    /// Whether a message of `topic` goes anywhere now (see [`Books::publish`]).
    pub(super) fn publishing(&self, topic: Topic) -> bool {
        self.recording_open || self.rec.live.as_ref().is_some_and(|l| l.wants(topic))
    }

    /// The coverage map's changes since they were last handed on: into the store, the
    /// recording's `/coverage` and the WebSocket's feed (a message each time, changes or none).
    pub(super) fn coverage_changes(&mut self, clock: Clock) {
        let (at_ms, ns) = (self.at_ms(clock), self.ns(clock));
        let Some(live) = self.coverage.as_mut() else { return };
        let (rows, news) = live.take(at_ms);
        for r in rows {
            self.rec.store.record(Record::Coverage(r));
        }
        self.publish(Topic::Coverage, ns, &news);
        self.coverage_news.send_modify(|f| f.push(news));
    }

    /// The run's state in the event log when it changes: started (`fresh`: the run begins
    /// now), paused (and why), resumed (after a restart too), completed, aborted, stopped with
    /// the station.
    pub(super) fn run_event(&mut self, run: RunId, cp: &Checkpoint, fresh: bool, clock: Clock) {
        let before = self.said_state.filter(|(r, _)| *r == run).map(|(_, s)| s);
        if before == Some(cp.state) {
            return;
        }
        self.said_state = Some((run, cp.state));
        let step = format!("step {} of {}", (cp.step + 1).min(cp.steps.len()), cp.steps.len());
        let why = cp.reason.as_deref().map(|r| format!(": {r}")).unwrap_or_default();
        let (kind, text) = match (before, cp.state) {
            (_, State::Running) if fresh => {
                ("run_started", format!("run {run} started ({} steps)", cp.steps.len()))
            }
            (_, State::Running) => ("run_resumed", format!("run {run} resumed at {step}")),
            (_, State::Paused) if self.stopping => {
                ("run_stopped", format!("run {run} stopped with the station at {step}; it comes back paused"))
            }
            (_, State::Paused) => ("run_paused", format!("run {run} paused at {step}{why}")),
            (_, State::Completed) => ("run_completed", format!("run {run} completed")),
            (_, State::Aborted) => ("run_aborted", format!("run {run} aborted at {step}{why}")),
        };
        self.station_event(clock.now(), kind, "info", "info", &text);
    }
}
