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
use crate::control::{Alarm, Core, Input, Operator, Output, Refusal, Snapshot, WinchReading, WinchSetpoint};
use crate::ids::{MissionId, RecordingState, RunId, RunState, Timeline};
use crate::link::{LinkHandle, LinkState};
use crate::store::mcap_rec::{CommandRecord, Recorder, RobotEventRecord, Topic};
use crate::store::{AuditRow, EventRow, Record, Store, SummaryRow};
use crate::views::{ControlJson, TelemetryJson};
use domain::clock::Clock;
use futures::StreamExt;
use futures::future::BoxFuture;
use futures::stream::FuturesUnordered;
use protocol::Command;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot, watch};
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
    pub run: watch::Receiver<Option<RunId>>,
    /// The loop's timing, for `/metrics`.
    pub stats: std::sync::Arc<LoopStats>,
    /// The winch link's counters (none without a winch).
    pub winch_stats: Option<std::sync::Arc<crate::winch::WinchStats>>,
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
    /// An operator's command, answered with its outcome (`None`: nobody waits).
    Op(Operator, Option<oneshot::Sender<OpOutcome>>),
    /// Start a stored mission on its pipeline: the run is linked to the mission, and the
    /// core plans with the pipeline's profile.
    Start {
        mission_id: MissionId,
        steps: Vec<crate::control::mission::Step>,
        profile: domain::profile::Profile,
        reply: oneshot::Sender<OpOutcome>,
    },
}

/// How an operator's command ended.
#[derive(Debug, Clone, PartialEq)]
pub enum OpOutcome {
    /// Taken, and every robot command it led to ended done.
    Done,
    /// The control core refused it, saying why; nothing was sent.
    Refused(Refusal),
    /// A robot command it led to did not end done.
    Robot {
        /// The command.
        command: Command,
        /// How it ended.
        result: CommandResult,
    },
    /// The control task is gone (the station is shutting down).
    Unavailable,
}

impl ControlHandle {
    /// Give the control core an operator's command and wait for its outcome: refused by the
    /// core, or taken and carried out (the robot's results included). The one door through
    /// which operators reach the robot, so the core always knows what the robot was told.
    pub async fn command(&self, op: Operator) -> OpOutcome {
        let (tx, rx) = oneshot::channel();
        if self.ops.send(Request::Op(op, Some(tx))).await.is_err() {
            return OpOutcome::Unavailable;
        }
        rx.await.unwrap_or(OpOutcome::Unavailable)
    }

    /// Give the core an operator's command without waiting for its outcome.
    pub async fn operator(&self, op: Operator) {
        let _ = self.ops.send(Request::Op(op, None)).await;
    }

    /// Start a stored mission; returns the new run's id once the control task has opened it
    /// (`Err` with the core's refusal, or `Unavailable` if it did not within `wait`).
    pub async fn start_mission(
        &self,
        mission_id: MissionId,
        steps: Vec<crate::control::mission::Step>,
        profile: domain::profile::Profile,
        wait: Duration,
    ) -> Result<RunId, OpOutcome> {
        let mut run = self.run.clone();
        run.mark_unchanged();
        let before = *run.borrow();
        let (tx, rx) = oneshot::channel();
        if self.ops.send(Request::Start { mission_id, steps, profile, reply: tx }).await.is_err() {
            return Err(OpOutcome::Unavailable);
        }
        match rx.await.unwrap_or(OpOutcome::Unavailable) {
            OpOutcome::Done => {}
            other => return Err(other),
        }
        let opened = tokio::time::timeout(wait, run.wait_for(|r| r.is_some() && *r != before)).await;
        opened.ok().and_then(|r| r.ok()).and_then(|r| *r).ok_or(OpOutcome::Unavailable)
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
    /// The records' timeline.
    pub timeline: Timeline,
    /// The next run id to use.
    pub next_run: RunId,
    /// A run carried over from before a restart (interrupted), with its checkpoint.
    pub resumed: Option<(RunId, Checkpoint)>,
}

struct Books {
    rec: Recording,
    run: Option<RunId>,
    recording_open: bool,
    part: u32,
    last_summary_s: f64,
    last_control_s: f64,
    recorder_fault: bool,
    /// The stored mission the next run starts (none: an ad-hoc mission).
    pending_mission: Option<MissionId>,
    /// The station is shutting down: a paused run is recorded as `stopped`.
    stopping: bool,
}

impl Books {
    fn at_ms(&self, clock: Clock) -> i64 {
        self.rec.timeline.ms_at(clock.now())
    }

    fn ns(&self, clock: Clock) -> u64 {
        self.rec.timeline.ns_at(clock.now())
    }

    /// The file of part `part` of run `run`'s recording.
    fn part_path(&self, run: RunId, part: u32) -> PathBuf {
        let name = if part == 0 { format!("run-{run}.mcap") } else { format!("run-{run}.part{part}.mcap") };
        self.rec.dir.join(name)
    }

    fn open_recording(&mut self, run: RunId, clock: Clock) {
        let path = self.part_path(run, self.part);
        self.part += 1;
        self.rec.recorder.open(path.clone());
        self.recording_open = true;
        let at_ms = self.at_ms(clock);
        self.rec.store.record(Record::RecordingOpened {
            run_id: run,
            path: path.display().to_string(),
            at_ms,
        });
    }

    /// Finish the open recording (its summary and footer written) on a blocking thread.
    fn close_recording(&mut self, clock: Clock) -> Option<tokio::task::JoinHandle<()>> {
        if !std::mem::take(&mut self.recording_open) {
            return None;
        }
        let rec = self.rec.recorder.clone();
        let store = self.rec.store.clone();
        let at_ms = self.at_ms(clock);
        let run = self.run?;
        let path = self.part_path(run, self.part - 1);
        Some(tokio::task::spawn_blocking(move || {
            let (bytes, state) = match rec.close_and_wait() {
                Ok(b) => (b as i64, RecordingState::Closed),
                Err(e) => {
                    tracing::error!("finishing {}: {e}", path.display());
                    (std::fs::metadata(&path).map_or(0, |m| m.len() as i64), RecordingState::Closed)
                }
            };
            store.record(Record::RecordingClosed { path: path.display().to_string(), at_ms, bytes, state });
        }))
    }

    /// A checkpoint: start, record or end the run.
    fn checkpoint(&mut self, cp: &Checkpoint, clock: Clock) {
        let at_ms = self.at_ms(clock);
        let running = cp.state == State::Running;
        if self.run.is_none() && running {
            let id = self.rec.next_run;
            self.rec.next_run = RunId(id.0 + 1);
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
            State::Running => RunState::Running,
            State::Paused if self.stopping => RunState::Stopped,
            State::Paused => RunState::Paused,
            State::Aborted => RunState::Aborted,
            State::Completed => RunState::Completed,
        };
        self.rec.store.record(Record::RunState {
            run_id: run,
            state,
            checkpoint_json: serde_json::to_string(cp).unwrap_or_default(),
            at_ms,
            ended,
        });
        if ended {
            let _ = self.close_recording(clock);
            self.run = None;
        }
    }

    fn robot_event(&mut self, e: &protocol::Event, clock: Clock) {
        let severity = e.severity.name();
        let at_ms = self.at_ms(clock);
        self.rec.store.record(Record::Event(EventRow {
            run_id: self.run,
            at_ms,
            source: "robot".into(),
            kind: e.kind.name().into(),
            phase: "info".into(),
            severity: severity.into(),
            reason: e.kind.to_string(),
        }));
        if self.recording_open {
            let r = RobotEventRecord {
                robot_time_s: e.robot_time.as_secs_f64(),
                severity: severity.into(),
                kind: e.kind.name().into(),
                text: e.kind.to_string(),
            };
            self.rec.recorder.message(Topic::RobotEvent, self.ns(clock), &r);
        }
    }

    fn alarm(&mut self, a: &Alarm, clock: Clock) {
        let at_ms = self.at_ms(clock);
        self.rec.store.record(Record::Event(EventRow {
            run_id: self.run,
            at_ms,
            source: "station".into(),
            kind: a.kind.name().into(),
            phase: a.phase.name().into(),
            severity: a.severity.name().into(),
            reason: a.reason.clone(),
        }));
        if self.recording_open {
            self.rec.recorder.message(Topic::Alarm, self.ns(clock), &crate::views::AlarmJson::from(a));
        }
    }

    /// Something the core did on its own, for the event log.
    fn notice(&mut self, kind: &str, text: &str, clock: Clock) {
        let at_ms = self.at_ms(clock);
        self.rec.store.record(Record::Event(EventRow {
            run_id: self.run,
            at_ms,
            source: "station".into(),
            kind: kind.into(),
            phase: "info".into(),
            severity: "info".into(),
            reason: text.into(),
        }));
    }

    /// A robot command ended: audited and recorded.
    fn command_ended(&mut self, cmd: &Command, result: &CommandResult, clock: Clock) {
        let now = clock.now();
        self.rec.store.record(Record::Audit(AuditRow {
            at_ms: self.at_ms(clock),
            who: "control".into(),
            action: command_name(cmd).into(),
            detail: command_args(cmd).to_string(),
            result: result.to_string(),
        }));
        if self.recording_open {
            self.rec.recorder.message(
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

/// Robot commands in flight for one batch of the core's outputs, and who waits for them.
type InFlight = BoxFuture<'static, (Vec<(Command, CommandResult)>, Option<oneshot::Sender<OpOutcome>>)>;

/// How long a clean shutdown waits for the robot to confirm its stop, wall time.
const SHUTDOWN_WAIT: Duration = Duration::from_secs(2);

/// The control task's timing.
#[derive(Debug, Clone, Copy)]
pub struct ControlTiming {
    /// Station heartbeats are asked of the link this often (from this loop, so a stalled
    /// controller looks like a lost link to the robot).
    pub heartbeat: Duration,
}

impl Default for ControlTiming {
    fn default() -> Self {
        ControlTiming { heartbeat: crate::link::HEARTBEAT }
    }
}

/// Start the control task; returns its handle and its future (spawn it). When `shutdown` is
/// cancelled it stops the robot, holds the winch, pauses the mission (the run is `stopped`),
/// finishes the recording, and only then cancels `after`, which the link, the winch task and
/// the simulator stop on.
#[allow(clippy::too_many_arguments)]
pub fn start(
    mut core: Core,
    link: LinkHandle,
    winch: Option<crate::winch::WinchHandle>,
    mut rec: Recording,
    clock: Clock,
    timing: ControlTiming,
    shutdown: CancellationToken,
    after: CancellationToken,
) -> (ControlHandle, impl std::future::Future<Output = ()> + Send) {
    let mut run = None;
    if let Some((id, cp)) = rec.resumed.take() {
        tracing::info!("run {id} did not finish; its mission is back, paused (step {})", cp.step);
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
        stopping: false,
    };
    if let Some(id) = books.run {
        // A run resumed after a restart keeps its earlier files: it goes on in the next part.
        while books.part_path(id, books.part).exists() {
            books.part += 1;
        }
    }
    let (run_tx, run_rx) = watch::channel(books.run);
    let stats = std::sync::Arc::new(LoopStats::default());
    let loop_stats = stats.clone();
    let winch_stats = winch.as_ref().map(|w| w.stats.clone());
    let task = async move {
        // Whatever happens here, the link and the rest stop after this task.
        let _after = after.drop_guard();
        let mut telemetry = link.telemetry.clone();
        let mut status = link.status.clone();
        let mut robot_events = link.robot_events();
        let (setpoint, mut readings, mut winch_written) = match winch {
            Some(w) => (Some(w.setpoint), Some(w.readings), Some(w.written)),
            None => (None, None, None),
        };
        // Subscribed only while a recording is open: the link re-encodes frames only for
        // subscribers, so outside a run the hot path does no extra work.
        let mut raw_frames: Option<tokio::sync::broadcast::Receiver<crate::link::RawFrame>> = None;
        let mut in_flight: FuturesUnordered<InFlight> = FuturesUnordered::new();
        let mut was_up = false;
        let mut tick = clock.interval(PERIOD);
        let mut beat = clock.interval(timing.heartbeat);
        let mut last_tick_s = f64::INFINITY;
        let mut tick_started = None;
        let mut io = Io { link: &link, setpoint: setpoint.as_ref(), alarms: &alarms_tx, clock };
        loop {
            match (books.recording_open, raw_frames.is_some()) {
                (true, false) => raw_frames = Some(link.raw_frames()),
                (false, true) => raw_frames = None,
                _ => {}
            }
            let input = tokio::select! {
                _ = shutdown.cancelled() => break,
                _ = beat.tick() => {
                    link.heartbeat();
                    continue;
                }
                _ = tick.tick() => {
                    let started = std::time::Instant::now();
                    let now_s = clock.now().as_secs_f64();
                    // Late: more than one and a half periods since the last tick began.
                    let late = now_s - last_tick_s > PERIOD.as_secs_f64() * 1.5;
                    last_tick_s = now_s;
                    tick_started = Some((started, late));
                    match books.rec.recorder.health().error {
                        Some(e) if !books.recorder_fault => {
                            books.recorder_fault = true;
                            Input::RecorderFault(e)
                        }
                        _ => Input::Tick,
                    }
                }
                Some(r) = next_reading(&mut readings) => {
                    if books.recording_open {
                        books.rec.recorder.message(Topic::Winch, books.ns(clock), &r);
                    }
                    Input::Winch(r)
                }
                Some((ended, reply)) = in_flight.next(), if !in_flight.is_empty() => {
                    let outcome = ended
                        .iter()
                        .find(|(_, r)| *r != CommandResult::Done)
                        .map_or(OpOutcome::Done, |(c, r)| OpOutcome::Robot { command: *c, result: *r });
                    if let Some(reply) = reply {
                        let _ = reply.send(outcome);
                    }
                    for (cmd, result) in ended {
                        books.command_ended(&cmd, &result, clock);
                        if result != CommandResult::Done {
                            tracing::warn!("{}: {result}", command_name(&cmd));
                        }
                        let outs = core.step(clock.now().as_secs_f64(), Input::CommandEnded(cmd, result));
                        if let Some(f) = io.carry_out(outs, &mut books, None).await {
                            in_flight.push(f);
                        }
                    }
                    continue;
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
                                at_ms: books.rec.timeline.ms_at_secs(now_s),
                                chainage_m: f64::from(t.odometry_m),
                                speed_m_min: f64::from(t.speed_m_s) * 60.0,
                                tension_n: snap.winch.map(|w| w.tension_n),
                                payout_m: snap.winch.map(|w| w.payout_m),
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
                            let ns = books.rec.timeline.ns_at(f.at);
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
                    let (op, reply) = match req {
                        Request::Op(op, reply) => (op, reply),
                        Request::Start { mission_id, steps, profile, reply } => {
                            let now_s = clock.now().as_secs_f64();
                            let (planned, outs) = core.operate(now_s, Operator::Plan(profile));
                            if let Some(f) = io.carry_out(outs, &mut books, None).await {
                                in_flight.push(f);
                            }
                            if let Err(r) = planned {
                                let _ = reply.send(OpOutcome::Refused(r));
                                continue;
                            }
                            books.pending_mission = Some(mission_id);
                            (Operator::StartMission(steps), Some(reply))
                        }
                    };
                    let (verdict, outs) = core.operate(clock.now().as_secs_f64(), op);
                    let reply = match verdict {
                        Ok(()) => reply,
                        Err(r) => {
                            books.pending_mission = None;
                            if let Some(reply) = reply {
                                let _ = reply.send(OpOutcome::Refused(r));
                            }
                            None
                        }
                    };
                    // The reply waits for the robot commands the command led to; with none
                    // it is done at once.
                    if let Some(f) = io.carry_out(outs, &mut books, reply).await {
                        in_flight.push(f);
                    }
                    publish(&core, &books, &snap_tx, &run_tx);
                    continue;
                }
            };
            let outs = core.step(clock.now().as_secs_f64(), input);
            if let Some(f) = io.carry_out(outs, &mut books, None).await {
                in_flight.push(f);
            }
            let now_s = clock.now().as_secs_f64();
            if books.recording_open && now_s - books.last_control_s >= 1.0 {
                books.last_control_s = now_s;
                books.rec.recorder.message(
                    Topic::Control,
                    books.ns(clock),
                    &ControlJson::from(&core.snapshot()),
                );
            }
            publish(&core, &books, &snap_tx, &run_tx);
            if let Some((started, late)) = tick_started.take() {
                loop_stats.tick(late, started.elapsed());
            }
        }
        // Shutting down, the link still up: stop the robot, hold the winch, pause the
        // mission (recorded as `stopped`), then finish the recording. Heartbeats go on
        // meanwhile, so the robot sees an orderly stop rather than a lost link.
        books.stopping = true;
        let (_, outs) = core.operate(clock.now().as_secs_f64(), Operator::Shutdown);
        if let Some(f) = io.carry_out(outs, &mut books, None).await {
            in_flight.push(f);
        }
        let sequence = async {
            let drain = async {
                while let Some((ended, _)) = in_flight.next().await {
                    for (cmd, result) in ended {
                        books.command_ended(&cmd, &result, clock);
                    }
                }
            };
            if tokio::time::timeout(SHUTDOWN_WAIT, drain).await.is_err() {
                tracing::warn!("shutting down: the robot did not confirm its stop within {SHUTDOWN_WAIT:?}");
            }
            // The winch held: wait for the drive to acknowledge LOCK, and a period to act on it.
            if let Some(w) = winch_written.as_mut() {
                let locked = async { w.wait_for(|sp| *sp == Some(WinchSetpoint::Lock)).await.is_ok() };
                if tokio::time::timeout(SHUTDOWN_WAIT, locked).await == Ok(true) {
                    clock.sleep(PERIOD).await;
                } else {
                    tracing::warn!("shutting down: the winch drive did not acknowledge LOCK");
                }
            }
            publish(&core, &books, &snap_tx, &run_tx);
            if let Some(closing) = books.close_recording(clock) {
                let _ = closing.await;
            }
            if let Err(e) = books.rec.store.flush().await {
                tracing::error!("shutting down: the last records were not written: {e}");
            }
        };
        let beating = async {
            loop {
                beat.tick().await;
                link.heartbeat();
            }
        };
        tokio::select! {
            () = sequence => {}
            () = beating => {}
        }
    };
    (ControlHandle { snapshot, ops, alarms, run: run_rx, stats, winch_stats }, task)
}

fn publish(
    core: &Core,
    books: &Books,
    snap_tx: &watch::Sender<Snapshot>,
    run_tx: &watch::Sender<Option<RunId>>,
) {
    snap_tx.send_replace(core.snapshot());
    run_tx.send_if_modified(|r| std::mem::replace(r, books.run) != books.run);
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

/// The next winch reading, or never without a winch.
async fn next_reading(rx: &mut Option<mpsc::Receiver<WinchReading>>) -> Option<WinchReading> {
    match rx {
        Some(r) => r.recv().await,
        None => std::future::pending().await,
    }
}

/// Where the core's outputs go.
struct Io<'a> {
    link: &'a LinkHandle,
    setpoint: Option<&'a watch::Sender<Option<WinchSetpoint>>>,
    alarms: &'a watch::Sender<AlarmLog>,
    clock: Clock,
}

impl Io<'_> {
    /// Carry out the core's outputs. Robot commands are submitted to the link in order; the
    /// returned future ends when all of them have their results (and answers `reply`). With
    /// no robot command, `reply` is answered done at once.
    async fn carry_out(
        &mut self,
        outs: Vec<Output>,
        books: &mut Books,
        reply: Option<oneshot::Sender<OpOutcome>>,
    ) -> Option<InFlight> {
        let mut submitted = Vec::new();
        for o in outs {
            match o {
                Output::Robot(cmd) => submitted.push((cmd, self.link.submit(cmd).await)),
                Output::Winch(sp) => {
                    if let Some(tx) = self.setpoint {
                        tx.send_replace(Some(sp));
                    }
                }
                Output::Alarm(a) => {
                    match a.severity {
                        crate::control::Severity::Critical => {
                            tracing::error!("alarm {} {}: {}", a.kind.name(), a.phase.name(), a.reason)
                        }
                        crate::control::Severity::Warning => {
                            tracing::warn!("alarm {} {}: {}", a.kind.name(), a.phase.name(), a.reason)
                        }
                    }
                    books.alarm(&a, self.clock);
                    self.alarms.send_modify(|log| log.push(a));
                }
                Output::Checkpoint(cp) => books.checkpoint(&cp, self.clock),
                Output::Notice { kind, text } => {
                    tracing::info!("{kind}: {text}");
                    books.notice(kind, &text, self.clock);
                }
            }
        }
        if submitted.is_empty() {
            if let Some(reply) = reply {
                let _ = reply.send(OpOutcome::Done);
            }
            return None;
        }
        Some(Box::pin(async move {
            let mut ended = Vec::with_capacity(submitted.len());
            for (cmd, rx) in submitted {
                ended.push((cmd, rx.await.unwrap_or(CommandResult::LinkLost)));
            }
            (ended, reply)
        }))
    }
}

/// A command's fields as JSON, in SI units as sent (for the audit log and the MCAP).
pub fn command_args(c: &Command) -> serde_json::Value {
    use serde_json::json;
    let preload = |t: &protocol::PreloadTarget| match t {
        protocol::PreloadTarget::CompressionM(c) => json!({ "compression_m": f64::from(*c) }),
        protocol::PreloadTarget::NormalForceN(f) => json!({ "normal_force_n": f64::from(*f) }),
    };
    match c {
        Command::Drive { velocity_m_s } => json!({ "velocity_m_s": f64::from(*velocity_m_s) }),
        Command::Stop | Command::EmergencyStop => json!({}),
        Command::ClearFailsafe { failsafes } => json!({ "failsafes": failsafes.names().collect::<Vec<_>>() }),
        Command::SetPreload { frame, target } => {
            let mut v = preload(target);
            v["frame"] = json!(match frame {
                protocol::WheelFrame::Front => "front",
                protocol::WheelFrame::Rear => "rear",
            });
            v
        }
        Command::SetArm { rpm } => json!({ "rpm": f64::from(*rpm) }),
        Command::SetJet { on, pressure_pa } => json!({ "on": on, "pressure_pa": f64::from(*pressure_pa) }),
        Command::GetParam { id } => json!({ "id": id.0 }),
        Command::SetParam { id, value } => json!({ "id": id.0, "value": f64::from(*value) }),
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

/// Plain words: "done", "refused: a mission is running; …", "drive: rejected: …".
impl std::fmt::Display for OpOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            OpOutcome::Done => f.write_str("done"),
            OpOutcome::Refused(r) => write!(f, "refused: {}", r.reason),
            OpOutcome::Robot { command, result } => write!(f, "{}: {result}", command_name(command)),
            OpOutcome::Unavailable => f.write_str("the control task is not running"),
        }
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
