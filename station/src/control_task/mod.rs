//! The control task: owns the sans-IO [`Core`] and does its I/O. Every 100 ms of the
//! station's clock it asks the link for a heartbeat (so a stalled controller looks like a lost
//! link to the robot), polls the winch driver and ticks the core; telemetry, link changes and
//! operator commands are fed as they come. Outputs go to the link's command table, the winch
//! driver, the store (SQLite, through its writer task) and the MCAP recorder (its own thread).
//!
//! Invariant: nothing here waits on the disk. The store and the recorder take records through
//! channels without blocking; a full disk becomes an alarm, not a stalled control loop.

mod alarm_log;
mod records;

pub use alarm_log::AlarmLog;
use records::Books;
pub use records::Recording;

use crate::commands::CommandResult;
use crate::control::{Core, Input, Operator, Output, Refusal, Snapshot, WinchReading, WinchSetpoint};
use crate::ids::{MissionId, RunId};
use crate::link::{LinkHandle, LinkState};
use crate::store::mcap_rec::Topic;
use crate::store::{Record, SummaryRow};
use crate::views::ControlJson;
use clock::Clock;
use futures::StreamExt;
use futures::future::BoxFuture;
use futures::stream::FuturesUnordered;
use protocol::Command;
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
    /// The last run started since the station started, kept after it ends (a mission that
    /// completes at once starts and ends a run within one step).
    pub started: watch::Receiver<Option<RunId>>,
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
        let mut run = self.started.clone();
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
        last_started: None,
        recording_open: false,
        part: 0,
        last_summary_s: f64::NEG_INFINITY,
        last_control_s: f64::NEG_INFINITY,
        recorder_fault: false,
        store_fault: (false, 0),
        pending_mission: None,
        stopping: false,
        closing: Vec::new(),
        link: link.clone(),
        recorder_lost_seen: 0,
        repeated_at: std::collections::HashMap::new(),
    };
    if let Some(id) = books.run {
        // A run resumed after a restart keeps its earlier files: it goes on in the next part.
        while books.part_path(id, books.part).exists() {
            books.part += 1;
        }
    }
    let (run_tx, run_rx) = watch::channel(books.run);
    let (started_tx, started_rx) = watch::channel(None);
    let stats = std::sync::Arc::new(LoopStats::default());
    let loop_stats = stats.clone();
    let winch_stats = winch.as_ref().map(|w| w.stats.clone());
    let task = async move {
        // Whatever happens here, the link and the rest stop after this task.
        let _after = after.drop_guard();
        let mut telemetry = link.telemetry.clone();
        let mut status = link.status.clone();
        let mut robot_events = link.robot_events();
        let (setpoint, mut readings, mut winch_written, winch_reset) = match winch {
            Some(w) => (Some(w.setpoint), Some(w.readings), Some(w.written), Some(w.reset)),
            None => (None, None, None, None),
        };
        let mut in_flight: FuturesUnordered<InFlight> = FuturesUnordered::new();
        let mut was_up = false;
        let mut tick = clock.interval(PERIOD);
        // On a paced clock (`--sim`), time waits for the control loop's next period.
        let keeper = clock.keeper();
        keeper.owe_next(PERIOD);
        let mut beat = clock.interval(timing.heartbeat);
        let mut last_tick_s = f64::INFINITY;
        let mut tick_started = None;
        let mut io = Io {
            link: &link,
            setpoint: setpoint.as_ref(),
            reset: winch_reset.as_ref(),
            alarms: &alarms_tx,
            clock,
        };
        loop {
            let input = tokio::select! {
                _ = shutdown.cancelled() => break,
                _ = beat.tick() => {
                    link.heartbeat();
                    continue;
                }
                _ = tick.tick() => {
                    keeper.owe_next(PERIOD);
                    let started = std::time::Instant::now();
                    let now_s = clock.now().as_secs_f64();
                    // Late: more than one and a half periods since the last tick began.
                    let late = now_s - last_tick_s > PERIOD.as_secs_f64() * 1.5;
                    last_tick_s = now_s;
                    tick_started = Some((started, late));
                    match books.rec.recorder.error() {
                        Some(e) if !books.recorder_fault => {
                            books.recorder_fault = true;
                            Input::RecorderFault(e)
                        }
                        error => {
                            // A recorder that writes again (a new file after space returned)
                            // raises its alarm again the next time it fails.
                            books.recorder_fault &= error.is_some();
                            books
                                .store_news()
                                .or_else(|| books.recorder_losses().map(Input::RecordsLost))
                                .unwrap_or(Input::Tick)
                        }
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
                                // The core's chainage (odometry carried over robot restarts).
                                chainage_m: tr.map_or(f64::from(t.odometry_m), |x| x.chainage_m),
                                speed_m_min: f64::from(t.speed_m_s) * 60.0,
                                tension_n: snap.winch.map(|w| w.tension_n),
                                payout_m: snap.winch.map(|w| w.payout_m),
                                traction_n: tr.map(|x| x.available_n),
                                load_n: tr.map(|x| x.load_n),
                                margin_n: tr.map(|x| x.margin_n),
                                slip_ratio: f64::from(t.slip),
                                pitch_deg: f64::from(t.pitch_rad).to_degrees(),
                                roll_deg: f64::from(t.roll_rad).to_degrees(),
                                supply_voltage_v: Some(f64::from(t.supply_voltage_v)),
                                supply_power_w: Some(f64::from(t.supply_power_w)),
                                arm_rpm: Some(f64::from(t.arm_rpm)),
                                jet_pressure_bar: Some(f64::from(t.jet_pressure_pa) / 1e5),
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
                    publish(&core, &books, &snap_tx, &run_tx, &started_tx);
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
            publish(&core, &books, &snap_tx, &run_tx, &started_tx);
            if let Some((started, late)) = tick_started.take() {
                loop_stats.tick(late, started.elapsed());
            }
        }
        // The loop is over: the clock no longer waits for it (the robot needs clock time to
        // come to a stand below).
        keeper.owe(None);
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
            // The robot stands (or did not say so in time): now brake the winch.
            let outs = core.lock_winch_for_shutdown(clock.now().as_secs_f64());
            let _ = io.carry_out(outs, &mut books, None).await;
            // The winch held: wait for the drive to acknowledge LOCK, and a period to act on it.
            if let Some(w) = winch_written.as_mut() {
                let locked = async { w.wait_for(|sp| *sp == Some(WinchSetpoint::Lock)).await.is_ok() };
                if tokio::time::timeout(SHUTDOWN_WAIT, locked).await == Ok(true) {
                    clock.sleep(PERIOD).await;
                } else {
                    tracing::warn!("shutting down: the winch drive did not acknowledge LOCK");
                }
            }
            publish(&core, &books, &snap_tx, &run_tx, &started_tx);
            if let Some(closing) = books.close_recording(clock) {
                books.closing.push(closing);
            }
            for closing in std::mem::take(&mut books.closing) {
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
    (ControlHandle { snapshot, ops, alarms, run: run_rx, started: started_rx, stats, winch_stats }, task)
}

fn publish(
    core: &Core,
    books: &Books,
    snap_tx: &watch::Sender<Snapshot>,
    run_tx: &watch::Sender<Option<RunId>>,
    started_tx: &watch::Sender<Option<RunId>>,
) {
    snap_tx.send_replace(core.snapshot());
    run_tx.send_if_modified(|r| std::mem::replace(r, books.run) != books.run);
    started_tx.send_if_modified(|r| std::mem::replace(r, books.last_started) != books.last_started);
}

/// The next winch reading, or never without a winch.
async fn next_reading(rx: &mut Option<mpsc::Receiver<WinchReading>>) -> Option<WinchReading> {
    match rx {
        Some(r) => r.recv().await,
        None => std::future::pending().await,
    }
}

/// Where the core's outputs go.
/// An active alarm is said again (logged, stored, published) at most this often in wall time.
const REPEAT_WALL: Duration = Duration::from_secs(10);

struct Io<'a> {
    link: &'a LinkHandle,
    setpoint: Option<&'a watch::Sender<Option<WinchSetpoint>>>,
    reset: Option<&'a mpsc::Sender<()>>,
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
                    // An alarm still active is said again at most every REPEAT_WALL of wall
                    // time, whatever the clock's speedup: at 100× the core's 10 s are 0.1 s,
                    // and the log and the event table would fill with the same line.
                    let now = std::time::Instant::now();
                    if a.phase == crate::control::AlarmPhase::Repeated {
                        if books
                            .repeated_at
                            .get(&a.kind)
                            .is_some_and(|t| now.duration_since(*t) < REPEAT_WALL)
                        {
                            continue;
                        }
                        books.repeated_at.insert(a.kind, now);
                    } else {
                        books.repeated_at.insert(a.kind, now);
                    }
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
                Output::WinchResetFaults => {
                    if let Some(tx) = self.reset {
                        let _ = tx.try_send(());
                    }
                }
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
        Command::SetBend { curvature_per_m, centre_rad } => {
            json!({ "curvature_per_m": f64::from(*curvature_per_m), "centre_deg": f64::from(*centre_rad).to_degrees() })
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
        SetBend { .. } => "set_bend",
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
