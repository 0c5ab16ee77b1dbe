//! The control task's records: the run in progress, its rows in the store (runs, events,
//! audit, 1 Hz history) and its MCAP recording, written without waiting on the disk.

use super::command_args;
use super::command_name;
use crate::commands::CommandResult;
use crate::control::Alarm;
use crate::control::mission::{Checkpoint, State};
use crate::ids::{MissionId, RecordingState, RunId, RunState, Timeline};
use crate::recorder::{CommandRecord, FoxgloveLog, Recorder, RobotEventRecord, Rotated, Topic};
use crate::store::{AuditRow, EventRow, Record, Store};
use clock::Clock;
use protocol::{Command, Micros};
use std::path::PathBuf;

/// Where records go.
pub struct Recording {
    /// The database.
    pub store: Store,
    /// The MCAP writer.
    pub recorder: Recorder,
    /// Where recordings are written.
    pub dir: PathBuf,
    /// The records' timeline.
    pub timeline: Timeline,
    /// The next run id to use.
    pub next_run: RunId,
    /// A run carried over from before a restart (interrupted), with its checkpoint.
    pub resumed: Option<(RunId, Checkpoint)>,
    /// What that run brings with it: its pipeline's profile and the coverage it stored.
    pub carried: Carried,
    /// The jet head the runs' coverage is mapped with.
    pub jet: domain::coverage::JetHead,
    /// The Foxglove live server, handed every channel's messages as the recorder is, run or
    /// no run (none without `--foxglove`).
    pub live: Option<crate::live::Live>,
}

/// What a run carried over from before a restart brings with it.
#[derive(Debug, Default)]
pub struct Carried {
    /// Its pipeline's profile (none: its mission has no pipeline, or it cannot be read).
    pub profile: Option<domain::profile::Profile>,
    /// Its coverage map's rows, as the earlier station stored them.
    pub coverage: Vec<crate::store::CoverageRow>,
}

/// The run in progress and where its records go.
pub(super) struct Books {
    /// Where records go.
    pub(super) rec: Recording,
    /// The run in progress (running or paused).
    pub(super) run: Option<RunId>,
    /// The last run started by this station (kept after it ends).
    pub(super) last_started: Option<RunId>,
    /// An MCAP file of the run is open.
    pub(super) recording_open: bool,
    /// The next part number of the run's recording (files rotate and resume in parts).
    pub(super) part: u32,
    /// When the last 1 Hz summary was stored (station clock, s).
    pub(super) last_summary_s: f64,
    /// When the last control snapshot was recorded (station clock, s).
    pub(super) last_control_s: f64,
    /// The recorder's failure was already raised as an alarm.
    pub(super) recorder_fault: bool,
    /// The database's trouble was raised: while its writes fail, and the losses counted then.
    pub(super) store_fault: (bool, u64),
    /// The stored mission the next run starts (none: an ad-hoc mission).
    pub(super) pending_mission: Option<MissionId>,
    /// The station is shutting down: a paused run is recorded as `stopped`.
    pub(super) stopping: bool,
    /// The run's state as last said in the event log.
    pub(super) said_state: Option<(RunId, State)>,
    /// Recordings being finished on blocking threads (awaited at shutdown, so none is cut).
    pub(super) closing: Vec<tokio::task::JoinHandle<()>>,
    /// The link, told where to hand its frames and samples while a file is open.
    pub(super) link: crate::link::LinkHandle,
    /// The latest events, published as they are stored (the WebSocket's `events`).
    pub(super) events: tokio::sync::watch::Sender<super::EventLog>,
    /// The recorder's losses already raised as an alarm.
    pub(super) recorder_lost_seen: u64,
    /// When each alarm was last said (wall clock): a repeat comes at most every 10 s of it.
    pub(super) repeated_at: std::collections::HashMap<crate::control::AlarmKind, std::time::Instant>,
    /// The run's coverage map (none outside a run).
    pub(super) coverage: Option<super::coverage::Live>,
    /// Its changes, published (the WebSocket's `coverage`).
    pub(super) coverage_news: tokio::sync::watch::Sender<super::coverage::CoverageFeed>,
}

impl Books {
    /// The books of a station that starts, `run` carried over from before a restart.
    pub(super) fn new(
        rec: Recording,
        run: Option<RunId>,
        link: crate::link::LinkHandle,
        events: tokio::sync::watch::Sender<super::EventLog>,
        coverage_news: tokio::sync::watch::Sender<super::coverage::CoverageFeed>,
    ) -> Books {
        Books {
            coverage: None,
            coverage_news,
            rec,
            events,
            run,
            last_started: None,
            recording_open: false,
            part: 0,
            last_summary_s: f64::NEG_INFINITY,
            last_control_s: f64::NEG_INFINITY,
            recorder_fault: false,
            store_fault: (false, 0),
            pending_mission: None,
            stopping: false,
            said_state: None,
            closing: Vec::new(),
            link,
            recorder_lost_seen: 0,
            repeated_at: std::collections::HashMap::new(),
        }
    }

    /// News of the database: a trouble to raise (writes began to fail, or records were
    /// dropped), or its end (writes succeed again, nothing waits).
    pub(super) fn store_news(&mut self) -> Option<crate::control::Input> {
        use crate::store::StoreHealth;
        let h = self.rec.store.health();
        let (failing, lost_seen) = self.store_fault;
        let lost = h.lost_total();
        // Failing from the first failed write until everything that waited is written.
        let written = h.error.is_none() && h.waiting_total() == 0 && h.spooled == 0;
        self.store_fault = (h.error.is_some() || (failing && !written), lost);
        if failing && written {
            return Some(crate::control::Input::StoreRecovered(
                "the database takes writes again; everything that waited is written".into(),
            ));
        }
        let newly = (h.error.is_some() && !failing) || lost > lost_seen;
        newly.then(|| match &h.error {
            Some(e) => format!(
                "database writes fail: {e}; waiting to be written: {} in memory, {} in the spool; lost: {}",
                StoreHealth::describe(&h.waiting),
                h.spooled,
                StoreHealth::describe(&h.lost)
            ),
            None => {
                format!("records could not be written and were dropped: {}", StoreHealth::describe(&h.lost))
            }
        })
        .map(crate::control::Input::StoreFault)
    }

    /// New recorder losses to raise: the count since the station started, by topic (the
    /// alarm is raised once while active; `/metrics` and each file's row keep counting).
    pub(super) fn recorder_losses(&mut self) -> Option<String> {
        let lost = self.rec.recorder.lost_total();
        if lost <= self.recorder_lost_seen {
            return None;
        }
        self.recorder_lost_seen = lost;
        let h = self.rec.recorder.health();
        Some(format!(
            "records lost: {} messages not recorded ({}); the recorder fell behind or could not write",
            h.lost,
            h.describe_lost()
        ))
    }

    pub(super) fn at_ms(&self, clock: Clock) -> i64 {
        self.rec.timeline.ms_at(clock.now())
    }

    pub(super) fn ns(&self, clock: Clock) -> u64 {
        self.rec.timeline.ns_at(clock.now())
    }

    /// The file of part `part` of run `run`'s recording.
    pub(super) fn part_path(&self, run: RunId, part: u32) -> PathBuf {
        let name = if part == 0 { format!("run-{run}.mcap") } else { format!("run-{run}.part{part}.mcap") };
        self.rec.dir.join(name)
    }

    pub(super) fn open_recording(&mut self, run: RunId, clock: Clock) {
        let path = self.part_path(run, self.part);
        self.part += 1;
        // A file filled to the rotation size is finished and the next one opened on the
        // recorder's thread: both are registered, so every file of the run is listed,
        // downloadable and repaired like the first.
        let store = self.rec.store.clone();
        self.rec.recorder.open_notifying(
            path.clone(),
            Box::new(move |r: Rotated| {
                let at_ms = (r.at_ns / 1_000_000) as i64;
                if r.clean {
                    store.record(Record::RecordingClosed {
                        path: r.finished.display().to_string(),
                        at_ms,
                        bytes: r.bytes as i64,
                        state: RecordingState::Closed,
                        messages: Some(r.messages as i64),
                        lost_messages: Some(r.lost_messages as i64),
                    });
                }
                // (Unclean: left `open`, so the next start repairs it.)
                store.record(Record::RecordingOpened {
                    run_id: run,
                    path: r.next.display().to_string(),
                    at_ms,
                });
            }),
        );
        self.recording_open = true;
        // After the open (the same queue): every frame and sample from here on is this file's.
        self.set_tap();
        let at_ms = self.at_ms(clock);
        self.rec.store.record(Record::RecordingOpened {
            run_id: run,
            path: path.display().to_string(),
            at_ms,
        });
    }

    /// Finish the open recording (its summary and footer written) on a blocking thread.
    pub(super) fn close_recording(&mut self, clock: Clock) -> Option<tokio::task::JoinHandle<()>> {
        if !std::mem::take(&mut self.recording_open) {
            return None;
        }
        // Before the close (the same queue), so nothing tapped after it is taken for lost.
        self.set_tap();
        // The finish is queued here, before the next run's open can be: only the wait for it
        // goes to the blocking thread.
        let closed = self.rec.recorder.close();
        let store = self.rec.store.clone();
        let at_ms = self.at_ms(clock);
        let run = self.run?;
        let mut path = self.part_path(run, self.part - 1);
        Some(tokio::task::spawn_blocking(move || {
            let (bytes, state, messages, lost) =
                match closed.recv().map_err(|_| "recorder stopped".to_string()).and_then(|r| r) {
                    Ok(c) => {
                        // After rotations the last file is a later part than the one opened.
                        if !c.path.as_os_str().is_empty() {
                            path = c.path;
                        }
                        (c.bytes as i64, RecordingState::Closed, c.messages as i64, c.lost_messages as i64)
                    }
                    Err(e) => {
                        // Not a finished file (a full disk, say): left `open`, so the next start
                        // repairs it like a crashed one, rather than listed as closed.
                        tracing::error!(
                            "finishing {}: {e}; it stays open and is repaired at the next start",
                            path.display()
                        );
                        return;
                    }
                };
            store.record(Record::RecordingClosed {
                path: path.display().to_string(),
                at_ms,
                bytes,
                state,
                messages: Some(messages),
                lost_messages: Some(lost),
            });
        }))
    }

    /// A checkpoint: start, record or end the run.
    pub(super) fn checkpoint(&mut self, cp: &Checkpoint, clock: Clock) {
        let at_ms = self.at_ms(clock);
        let running = cp.state == State::Running;
        let fresh = self.run.is_none() && running;
        if fresh {
            let id = self.rec.next_run;
            self.rec.next_run = RunId(id.0 + 1);
            if let Some(data_dir) = self.rec.dir.parent().map(std::path::Path::to_owned) {
                // (For a start without the shared database: it numbers the next run from this.
                // A synced write: off the control loop.)
                tokio::task::spawn_blocking(move || crate::store::last_run::note(&data_dir, id));
            }
            self.run = Some(id);
            self.last_started = Some(id);
            self.part = 0;
            self.rec.store.record(Record::RunStarted {
                id,
                mission_id: self.pending_mission.take(),
                steps_json: crate::store::stored::steps_json(&cp.steps),
                at_ms,
            });
        }
        let Some(run) = self.run else { return };
        if running && !self.recording_open {
            self.open_recording(run, clock);
        }
        self.run_event(run, cp, fresh, clock);
        let ended = matches!(cp.state, State::Completed | State::Aborted);
        let state = match cp.state {
            State::Running => RunState::Running,
            State::Paused if self.stopping => RunState::Stopped,
            State::Paused => RunState::Paused,
            State::Aborted => RunState::Aborted,
            State::Completed => RunState::Completed,
        };
        self.rec.store.record(Record::RunState {
            run_id: run,
            state,
            checkpoint_json: crate::store::stored::checkpoint_json(cp),
            at_ms,
            ended,
        });
        if ended {
            // The map's last changes, in the run's rows and its recording before it closes.
            self.coverage_changes(clock);
            self.coverage = None;
            self.closing.retain(|h| !h.is_finished());
            if let Some(h) = self.close_recording(clock) {
                self.closing.push(h);
            }
            self.run = None;
        }
    }

    /// One row of the event log: into the database, and into the recording (when one is
    /// open) and to the live server as a `foxglove.Log` line at the same time, so the file's
    /// log is the run's.
    /// One of the station's own events (an alarm's phase, a notice) at `now`, in the run.
    pub(super) fn station_event(
        &mut self,
        now: Micros,
        kind: &str,
        phase: &str,
        severity: &str,
        reason: &str,
    ) {
        let row = EventRow {
            run_id: self.run,
            at_ms: self.rec.timeline.ms_at(now),
            source: "station".into(),
            kind: kind.into(),
            phase: phase.into(),
            severity: severity.into(),
            reason: reason.into(),
        };
        self.event(row, now);
    }

    fn event(&mut self, row: EventRow, now: Micros) {
        if self.publishing(Topic::Log) {
            let line = FoxgloveLog::event(
                self.rec.timeline.ns_at(now),
                &row.source,
                &row.kind,
                &row.phase,
                &row.severity,
                &row.reason,
            );
            self.publish(Topic::Log, self.rec.timeline.ns_at(now), &line);
        }
        self.events.send_modify(|log| log.push(row.clone()));
        self.rec.store.record(Record::Event(row));
    }

    /// An operator's observation: stored; in the event log in words; in the recording's
    /// `/observations` when it is the run in progress's.
    pub(super) fn observation(&mut self, o: crate::store::ObservationRow, now: Micros) {
        let Some(json) = crate::views::ObservationJson::of(&o) else { return };
        if self.run == Some(o.run_id) {
            self.publish(Topic::Observation, self.rec.timeline.ns_at(now), &json);
        }
        let mut reason = format!("{} at {:.1} m", json.code.words(), o.chainage_m);
        if !o.note.is_empty() {
            reason.push_str(&format!(": {}", o.note));
        }
        let row = EventRow {
            run_id: Some(o.run_id),
            at_ms: o.at_ms,
            source: "station".into(),
            kind: "observation".into(),
            phase: "info".into(),
            severity: "info".into(),
            reason: format!("{reason} ({})", o.who),
        };
        self.rec.store.record(Record::Observation(o));
        self.event(row, now);
    }

    pub(super) fn robot_event(&mut self, e: &protocol::Event, clock: Clock) {
        let severity = e.severity.name();
        let now = clock.now();
        self.event(
            EventRow {
                run_id: self.run,
                at_ms: self.rec.timeline.ms_at(now),
                source: "robot".into(),
                kind: e.kind.name().into(),
                phase: "info".into(),
                severity: severity.into(),
                reason: e.kind.to_string(),
            },
            now,
        );
        if self.publishing(Topic::RobotEvent) {
            let r = RobotEventRecord {
                robot_time_s: e.robot_time.as_secs_f64(),
                severity: severity.into(),
                kind: e.kind.name().into(),
                text: e.kind.to_string(),
            };
            self.publish(Topic::RobotEvent, self.rec.timeline.ns_at(now), &r);
        }
    }

    pub(super) fn alarm(&mut self, a: &Alarm, clock: Clock) {
        let now = clock.now();
        self.station_event(now, a.kind.name(), a.phase.name(), a.severity.name(), &a.reason);
        if self.publishing(Topic::Alarm) {
            let json = crate::views::AlarmJson::from(a);
            self.publish(Topic::Alarm, self.rec.timeline.ns_at(now), &json);
        }
    }

    /// Something the core did on its own, for the event log.
    pub(super) fn notice(&mut self, kind: &str, text: &str, clock: Clock) {
        self.station_event(clock.now(), kind, "info", "info", text);
    }

    /// A robot command ended: audited and recorded.
    pub(super) fn command_ended(&mut self, cmd: &Command, result: &CommandResult, clock: Clock) {
        let now = clock.now();
        self.rec.store.record(Record::Audit(AuditRow {
            at_ms: self.at_ms(clock),
            who: "control".into(),
            action: command_name(cmd).into(),
            detail: command_args(cmd).to_string(),
            result: result.to_string(),
        }));
        if self.publishing(Topic::Command) {
            self.publish(
                Topic::Command,
                self.ns(clock),
                &CommandRecord {
                    command: command_name(cmd).into(),
                    args: command_args(cmd),
                    result: result.name().into(),
                    reason: result.to_string(),
                    at_s: now.as_secs_f64(),
                },
            );
        }
    }
}
