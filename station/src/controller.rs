//! The control task: owns the sans-IO [`Core`] and does its I/O. Every 100 ms of the
//! station's clock it asks the link for a heartbeat (so a stalled controller looks like a lost
//! link to the robot), polls the winch driver and ticks the core; telemetry, link changes and
//! operator commands are fed as they come. Outputs go to the link's command table, the winch
//! driver, the store (SQLite, through its writer task) and the MCAP recorder (its own thread).
//!
//! Invariant: nothing here waits on the disk. The store and the recorder take records through
//! channels without blocking; a full disk becomes an alarm, not a stalled control loop.

use crate::commands::CommandResult;
use crate::control::mission::{Checkpoint, State};
use crate::control::{Alarm, AlarmPhase, Core, Input, Operator, Output, Snapshot};
use crate::http::status::TelemetryJson;
use crate::link::{LinkHandle, LinkState};
use crate::store::mcap_rec::{CommandRecord, Recorder, RobotEventRecord, Topic};
use crate::store::{AuditRow, EventRow, Record, Store, SummaryRow};
use crate::winch::WinchDriver;
use robot_stub::clock::Clock;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::time::Duration;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;

/// The control period.
pub const PERIOD: Duration = Duration::from_millis(100);

/// The control task as the rest of the station sees it.
#[derive(Clone)]
pub struct ControlHandle {
    /// The core's latest snapshot.
    pub snapshot: watch::Receiver<Snapshot>,
    /// Operator commands.
    ops: mpsc::Sender<Request>,
    /// Recent alarm events (newest last, bounded), with how many there have been.
    pub alarms: watch::Receiver<AlarmLog>,
    /// The run in progress (running or paused), if any.
    pub run: watch::Receiver<Option<i64>>,
    /// The loop's timing, for `/metrics`.
    pub stats: std::sync::Arc<LoopStats>,
}

/// The control loop's timing.
#[derive(Default, Debug)]
pub struct LoopStats {
    ticks: AtomicU64,
    overruns: AtomicU64,
    max_step_us: AtomicU64,
    last_step_us: AtomicU64,
}

/// A copy of [`LoopStats`].
#[derive(Debug, Clone, Copy)]
pub struct LoopStatsSnapshot {
    /// Control periods run.
    pub ticks: u64,
    /// Periods that began more than half a period late.
    pub overruns: u64,
    /// Longest step (core plus its outputs), µs of wall time.
    pub max_step_us: u64,
    /// Latest step, µs of wall time.
    pub last_step_us: u64,
}

impl LoopStats {
    /// Read them.
    pub fn snapshot(&self) -> LoopStatsSnapshot {
        LoopStatsSnapshot {
            ticks: self.ticks.load(Relaxed),
            overruns: self.overruns.load(Relaxed),
            max_step_us: self.max_step_us.load(Relaxed),
            last_step_us: self.last_step_us.load(Relaxed),
        }
    }

    fn tick(&self, late: bool, step: Duration) {
        self.ticks.fetch_add(1, Relaxed);
        if late {
            self.overruns.fetch_add(1, Relaxed);
        }
        let us = step.as_micros() as u64;
        self.last_step_us.store(us, Relaxed);
        self.max_step_us.fetch_max(us, Relaxed);
    }
}

/// What the control task is asked to do.
enum Request {
    Op(Operator),
    /// Start a stored mission on its pipeline: the run is linked to the mission, and the
    /// core plans with the pipeline's profile.
    Start {
        mission_id: i64,
        steps: Vec<crate::control::mission::Step>,
        profile: robot_stub::profile::Profile,
    },
}

impl ControlHandle {
    /// Send an operator command.
    pub async fn operator(&self, op: Operator) {
        let _ = self.ops.send(Request::Op(op)).await;
    }

    /// Start a stored mission; returns the new run's id once the control task has opened it
    /// (`None` if it did not within `wait`).
    pub async fn start_mission(
        &self,
        mission_id: i64,
        steps: Vec<crate::control::mission::Step>,
        profile: robot_stub::profile::Profile,
        wait: Duration,
    ) -> Option<i64> {
        let mut run = self.run.clone();
        run.mark_unchanged();
        let before = *run.borrow();
        if self.ops.send(Request::Start { mission_id, steps, profile }).await.is_err() {
            return None;
        }
        let opened = tokio::time::timeout(wait, run.wait_for(|r| r.is_some() && *r != before)).await;
        opened.ok()?.ok().and_then(|r| *r)
    }
}

/// Alarm events kept for the status document.
const RECENT_ALARMS: usize = 50;

/// The latest alarm events and a count of all of them, so a reader that last saw `seen`
/// events can tell which are new even after the oldest have been dropped.
#[derive(Debug, Clone, Default)]
pub struct AlarmLog {
    /// Alarm events since the station started.
    pub total: u64,
    /// The latest of them, newest last, at most [`RECENT_ALARMS`].
    pub recent: Vec<Alarm>,
}

impl AlarmLog {
    fn push(&mut self, a: Alarm) {
        self.total += 1;
        self.recent.push(a);
        if self.recent.len() > RECENT_ALARMS {
            self.recent.remove(0);
        }
    }

    /// The events after the first `seen` (those dropped from the log are not returned).
    pub fn since(&self, seen: u64) -> &[Alarm] {
        let new = self.total.saturating_sub(seen).min(self.recent.len() as u64) as usize;
        &self.recent[self.recent.len() - new..]
    }
}

/// Where records go.
pub struct Recording {
    /// The database.
    pub store: Store,
    /// The MCAP writer.
    pub recorder: Recorder,
    /// Where recordings are written.
    pub dir: PathBuf,
    /// UNIX time (ms) at the clock's zero.
    pub epoch_ms: i64,
    /// The next run id to use.
    pub next_run: i64,
    /// A run carried over from before a restart (interrupted), with its checkpoint.
    pub resumed: Option<(i64, Checkpoint)>,
}

struct Books {
    rec: Recording,
    run: Option<i64>,
    recording_open: bool,
    part: u32,
    last_summary_s: f64,
    last_control_s: f64,
    recorder_fault: bool,
    /// The stored mission the next run starts (none: an ad-hoc mission).
    pending_mission: Option<i64>,
}

impl Books {
    fn at_ms(&self, clock: Clock) -> i64 {
        self.rec.epoch_ms + (clock.now().0 / 1000) as i64
    }

    fn ns(&self, clock: Clock) -> u64 {
        (self.rec.epoch_ms as u64) * 1_000_000 + clock.now().0 * 1000
    }

    fn open_recording(&mut self, run: i64, clock: Clock) {
        let name = if self.part == 0 {
            format!("run-{run}.mcap")
        } else {
            format!("run-{run}.part{}.mcap", self.part)
        };
        self.part += 1;
        let path = self.rec.dir.join(name);
        self.rec.recorder.open(path.clone());
        self.recording_open = true;
        let at_ms = self.at_ms(clock);
        self.rec.store.record(Record::RecordingOpened {
            run_id: run,
            path: path.display().to_string(),
            at_ms,
        });
    }

    fn close_recording(&mut self, clock: Clock) {
        if !std::mem::take(&mut self.recording_open) {
            return;
        }
        let rec = self.rec.recorder.clone();
        let store = self.rec.store.clone();
        let at_ms = self.at_ms(clock);
        let Some(run) = self.run else { return };
        let dir = self.rec.dir.clone();
        let part = self.part - 1;
        tokio::task::spawn_blocking(move || {
            let bytes = rec.close_and_wait().unwrap_or(0) as i64;
            let name =
                if part == 0 { format!("run-{run}.mcap") } else { format!("run-{run}.part{part}.mcap") };
            store.record(Record::RecordingClosed {
                path: dir.join(name).display().to_string(),
                at_ms,
                bytes,
                state: "closed",
            });
        });
    }

    /// A checkpoint: start, record or end the run.
    fn checkpoint(&mut self, cp: &Checkpoint, clock: Clock) {
        let at_ms = self.at_ms(clock);
        let running = cp.state == State::Running;
        if self.run.is_none() && running {
            let id = self.rec.next_run;
            self.rec.next_run += 1;
            self.run = Some(id);
            self.part = 0;
            self.rec.store.record(Record::RunStarted {
                id,
                mission_id: self.pending_mission.take(),
                steps_json: serde_json::to_string(&cp.steps).unwrap_or_default(),
                at_ms,
            });
        }
        let Some(run) = self.run else { return };
        if running && !self.recording_open {
            self.open_recording(run, clock);
        }
        let ended = matches!(cp.state, State::Completed | State::Aborted);
        let state = match cp.state {
            State::Running => "running",
            State::Paused => "paused",
            State::Aborted => "aborted",
            State::Completed => "completed",
        };
        self.rec.store.record(Record::RunState {
            run_id: run,
            state,
            checkpoint_json: serde_json::to_string(cp).unwrap_or_default(),
            at_ms,
            ended,
        });
        if ended {
            self.close_recording(clock);
            self.run = None;
        }
    }

    fn robot_event(&mut self, e: &protocol::Event, clock: Clock) {
        let severity = match e.severity {
            protocol::Severity::Info => "info",
            protocol::Severity::Warning => "warning",
            protocol::Severity::Error => "error",
            protocol::Severity::Critical => "critical",
        };
        let kind = format!("{:?}", e.kind);
        let at_ms = self.at_ms(clock);
        self.rec.store.record(Record::Event(EventRow {
            run_id: self.run,
            at_ms,
            source: "robot".into(),
            kind: kind.split([' ', '{']).next().unwrap_or("event").to_owned(),
            phase: "info".into(),
            severity: severity.into(),
            reason: kind.clone(),
        }));
        if self.recording_open {
            let r = RobotEventRecord {
                robot_time_s: e.robot_time.as_secs_f64(),
                severity: severity.into(),
                kind,
            };
            self.rec.recorder.message(Topic::RobotEvent, self.ns(clock), &r);
        }
    }

    fn alarm(&mut self, a: &Alarm, clock: Clock) {
        let severity = match a.severity {
            crate::control::Severity::Critical => "critical",
            crate::control::Severity::Warning => "warning",
        };
        let phase = match a.phase {
            AlarmPhase::Raised => "raised",
            AlarmPhase::Repeated => "repeated",
            AlarmPhase::Cleared => "cleared",
        };
        let at_ms = self.at_ms(clock);
        self.rec.store.record(Record::Event(EventRow {
            run_id: self.run,
            at_ms,
            source: "station".into(),
            kind: format!("{:?}", a.kind),
            phase: phase.into(),
            severity: severity.into(),
            reason: a.reason.clone(),
        }));
        if self.recording_open {
            self.rec.recorder.message(Topic::Alarm, self.ns(clock), a);
        }
    }
}

/// Start the control task; returns its handle and its future (spawn it).
pub fn start(
    mut core: Core,
    link: LinkHandle,
    mut winch: Option<Box<dyn WinchDriver>>,
    mut rec: Recording,
    clock: Clock,
    shutdown: CancellationToken,
) -> (ControlHandle, impl std::future::Future<Output = ()> + Send) {
    let mut run = None;
    if let Some((id, cp)) = rec.resumed.take() {
        tracing::info!("run {id} was interrupted; its mission is back, paused (step {})", cp.step);
        core.restore(cp);
        run = Some(id);
    }
    let (snap_tx, snapshot) = watch::channel(core.snapshot());
    let (alarms_tx, alarms) = watch::channel(AlarmLog::default());
    let (ops, mut ops_rx) = mpsc::channel(32);
    let mut books = Books {
        rec,
        run,
        recording_open: false,
        part: 0,
        last_summary_s: f64::NEG_INFINITY,
        last_control_s: f64::NEG_INFINITY,
        recorder_fault: false,
        pending_mission: None,
    };
    let (run_tx, run_rx) = watch::channel(books.run);
    let stats = std::sync::Arc::new(LoopStats::default());
    let loop_stats = stats.clone();
    let task = async move {
        let mut telemetry = link.telemetry.clone();
        let mut status = link.status.clone();
        let mut robot_events = link.robot_events();
        // Subscribed only while a recording is open: the link re-encodes frames only for
        // subscribers, so outside a run the hot path does no extra work.
        let mut raw_frames: Option<tokio::sync::broadcast::Receiver<crate::link::RawFrame>> = None;
        let mut was_up = false;
        let mut tick = clock.interval(PERIOD);
        let mut last_tick_s = f64::INFINITY;
        let mut tick_started = None;
        loop {
            match (books.recording_open, raw_frames.is_some()) {
                (true, false) => raw_frames = Some(link.raw_frames()),
                (false, true) => raw_frames = None,
                _ => {}
            }
            let input = tokio::select! {
                _ = shutdown.cancelled() => break,
                _ = tick.tick() => {
                    let started = std::time::Instant::now();
                    let now_s = clock.now().as_secs_f64();
                    // Late: more than one and a half periods since the last tick began.
                    let late = now_s - last_tick_s > PERIOD.as_secs_f64() * 1.5;
                    last_tick_s = now_s;
                    link.heartbeat();
                    if let Some(w) = winch.as_mut() {
                        match tokio::time::timeout(clock.wall_duration(PERIOD * 5), w.read()).await {
                            Ok(Ok(r)) => {
                                if books.recording_open {
                                    books.rec.recorder.message(Topic::Winch, books.ns(clock), &r);
                                }
                                let outs = core.step(clock.now().as_secs_f64(), Input::Winch(r));
                                carry_out(outs, &link, &mut winch, &mut books, &alarms_tx, clock).await;
                            }
                            Ok(Err(e)) => tracing::warn!("winch read failed: {e}"),
                            Err(_) => tracing::warn!("winch read timed out"),
                        }
                    }
                    tick_started = Some((started, late));
                    match books.rec.recorder.health().error {
                        Some(e) if !books.recorder_fault => {
                            books.recorder_fault = true;
                            Input::RecorderFault(e)
                        }
                        _ => Input::Tick,
                    }
                }
                Ok(()) = telemetry.changed() => match *telemetry.borrow_and_update() {
                    Some(s) => {
                        let now_s = clock.now().as_secs_f64();
                        if books.recording_open {
                            books.rec.recorder.message(Topic::Telemetry, books.ns(clock), &TelemetryJson::from(&s.telemetry));
                        }
                        if let Some(run_id) = books.run
                            && now_s - books.last_summary_s >= 1.0
                        {
                            books.last_summary_s = now_s;
                            let snap = core.snapshot();
                            let t = &s.telemetry;
                            let tr = snap.traction;
                            books.rec.store.record(Record::Summary(SummaryRow {
                                run_id,
                                // The same instant as the one-second check above.
                                at_ms: books.rec.epoch_ms + (now_s * 1000.0).floor() as i64,
                                chainage_m: f64::from(t.odometry_m),
                                speed_m_min: f64::from(t.speed_m_s) * 60.0,
                                tension_n: None,
                                payout_m: None,
                                traction_n: tr.map(|x| x.available_n),
                                load_n: tr.map(|x| x.load_n),
                                margin_n: tr.map(|x| x.margin_n),
                                slip_ratio: f64::from(t.slip),
                                pitch_deg: f64::from(t.pitch_rad).to_degrees(),
                                roll_deg: f64::from(t.roll_rad).to_degrees(),
                            }));
                        }
                        Input::Telemetry(s.telemetry)
                    }
                    None => continue,
                },
                Ok(()) = status.changed() => {
                    let up = status.borrow_and_update().state == LinkState::Up;
                    if up == was_up {
                        continue;
                    }
                    was_up = up;
                    if up { Input::LinkUp } else { Input::LinkDown }
                }
                frame = next_raw(&mut raw_frames) => {
                    match frame {
                        Ok(f) if books.recording_open => {
                            let ns = books.rec.epoch_ms as u64 * 1_000_000 + f.at.0 * 1000;
                            // One byte of direction (1 up, 0 down), then the frame as on the wire.
                            let mut data = Vec::with_capacity(f.bytes.len() + 1);
                            data.push(u8::from(f.uplink));
                            data.extend_from_slice(&f.bytes);
                            books.rec.recorder.raw(Topic::RawFrames, ns, data);
                        }
                        Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                            tracing::warn!("recorder missed {n} raw frames");
                        }
                        _ => {}
                    }
                    continue;
                }
                ev = robot_events.recv() => {
                    if let Ok(e) = ev {
                        books.robot_event(&e, clock);
                    }
                    continue;
                }
                Some(req) = ops_rx.recv() => {
                    let op = match req {
                        Request::Op(op) => op,
                        Request::Start { mission_id, steps, profile } => {
                            let busy = core.snapshot().mission.is_some_and(|m| matches!(m.state, State::Running | State::Paused));
                            if busy {
                                tracing::warn!("mission {mission_id} not started: a run is in progress");
                                continue;
                            }
                            books.pending_mission = Some(mission_id);
                            let outs = core.step(clock.now().as_secs_f64(), Input::Operator(Operator::Plan(profile)));
                            carry_out(outs, &link, &mut winch, &mut books, &alarms_tx, clock).await;
                            Operator::StartMission(steps)
                        }
                    };
                    let at_ms = books.at_ms(clock);
                    books.rec.store.record(Record::Audit(AuditRow {
                        at_ms,
                        who: "operator".into(),
                        action: "operator".into(),
                        detail: format!("{op:?}"),
                        result: "accepted".into(),
                    }));
                    Input::Operator(op)
                }
            };
            let outs = core.step(clock.now().as_secs_f64(), input);
            carry_out(outs, &link, &mut winch, &mut books, &alarms_tx, clock).await;
            let snap = core.snapshot();
            let now_s = clock.now().as_secs_f64();
            if books.recording_open && now_s - books.last_control_s >= 1.0 {
                books.last_control_s = now_s;
                books.rec.recorder.message(Topic::Control, books.ns(clock), &snap);
            }
            snap_tx.send_replace(snap);
            run_tx.send_if_modified(|r| std::mem::replace(r, books.run) != books.run);
            if let Some((started, late)) = tick_started.take() {
                loop_stats.tick(late, started.elapsed());
            }
        }
        // Shutting down: finish the recording properly.
        if books.recording_open {
            let rec = books.rec.recorder.clone();
            let _ = tokio::task::spawn_blocking(move || rec.close_and_wait()).await;
        }
    };
    (ControlHandle { snapshot, ops, alarms, run: run_rx, stats }, task)
}

/// The next raw frame, or never when not subscribed.
async fn next_raw(
    rx: &mut Option<tokio::sync::broadcast::Receiver<crate::link::RawFrame>>,
) -> Result<crate::link::RawFrame, tokio::sync::broadcast::error::RecvError> {
    match rx {
        Some(r) => r.recv().await,
        None => std::future::pending().await,
    }
}

async fn carry_out(
    outs: Vec<Output>,
    link: &LinkHandle,
    winch: &mut Option<Box<dyn WinchDriver>>,
    books: &mut Books,
    alarms: &watch::Sender<AlarmLog>,
    clock: Clock,
) {
    for o in outs {
        match o {
            Output::Robot(cmd) => {
                // Results come back asynchronously; the core reads their effect in telemetry.
                let link = link.clone();
                let store = books.rec.store.clone();
                let recorder = books.recording_open.then(|| books.rec.recorder.clone());
                let epoch_ms = books.rec.epoch_ms;
                tokio::spawn(async move {
                    let result = link.command(cmd).await;
                    if result != CommandResult::Done {
                        tracing::warn!("{cmd:?}: {result:?}");
                    }
                    let now = clock.now();
                    let text = format!("{result:?}");
                    store.record(Record::Audit(AuditRow {
                        at_ms: epoch_ms + (now.0 / 1000) as i64,
                        who: "control".into(),
                        action: command_name(&cmd).into(),
                        detail: format!("{cmd:?}"),
                        result: text.clone(),
                    }));
                    if let Some(r) = recorder {
                        let ns = epoch_ms as u64 * 1_000_000 + now.0 * 1000;
                        r.message(
                            Topic::Command,
                            ns,
                            &CommandRecord {
                                command: format!("{cmd:?}"),
                                result: text,
                                at_s: now.as_secs_f64(),
                            },
                        );
                    }
                });
            }
            Output::Winch(sp) => {
                if let Some(w) = winch.as_mut() {
                    match tokio::time::timeout(clock.wall_duration(PERIOD * 5), w.write(sp)).await {
                        Ok(Ok(())) => {}
                        Ok(Err(e)) => tracing::warn!("winch setpoint {sp:?} failed: {e}"),
                        Err(_) => tracing::warn!("winch setpoint {sp:?} timed out"),
                    }
                }
            }
            Output::Alarm(a) => {
                match a.severity {
                    crate::control::Severity::Critical => {
                        tracing::error!("alarm {:?} {:?}: {}", a.kind, a.phase, a.reason)
                    }
                    crate::control::Severity::Warning => {
                        tracing::warn!("alarm {:?} {:?}: {}", a.kind, a.phase, a.reason)
                    }
                }
                books.alarm(&a, clock);
                alarms.send_modify(|log| log.push(a));
            }
            Output::Checkpoint(cp) => books.checkpoint(&cp, clock),
        }
    }
}

/// The protocol's name of a command, for the audit log.
pub fn command_name(c: &protocol::Command) -> &'static str {
    use protocol::Command::*;
    match c {
        Drive { .. } => "drive",
        Stop => "stop",
        EmergencyStop => "emergency_stop",
        ClearFailsafe { .. } => "clear_failsafe",
        SetPreload { .. } => "set_preload",
        SetArm { .. } => "set_arm",
        SetJet { .. } => "set_jet",
        GetParam { .. } => "get_param",
        SetParam { .. } => "set_param",
    }
}

#[cfg(test)]
mod tests {
    use super::{AlarmLog, RECENT_ALARMS};
    use crate::control::{Alarm, AlarmKind, AlarmPhase, Severity};

    fn alarm(i: usize) -> Alarm {
        Alarm {
            kind: AlarmKind::Slip,
            severity: Severity::Warning,
            reason: format!("{i}"),
            phase: AlarmPhase::Raised,
        }
    }

    #[test]
    fn a_reader_finds_the_new_alarms_after_the_log_is_full() {
        let mut log = AlarmLog::default();
        for i in 0..RECENT_ALARMS + 10 {
            log.push(alarm(i));
        }
        assert_eq!(log.recent.len(), RECENT_ALARMS);
        let seen = log.total;
        log.push(alarm(1000));
        log.push(alarm(1001));
        let new: Vec<_> = log.since(seen).iter().map(|a| a.reason.as_str()).collect();
        assert_eq!(new, ["1000", "1001"]);
        assert!(log.since(log.total).is_empty());
        assert_eq!(log.since(0).len(), RECENT_ALARMS, "what was dropped is not returned");
    }
}
