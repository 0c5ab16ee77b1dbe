//! The control task: owns the sans-IO [`Core`] and does its I/O. Every 100 ms of the
//! station's clock it asks the link for a heartbeat (so a stalled controller looks like a lost
//! link to the robot), polls the winch driver and ticks the core; telemetry, link changes and
//! operator commands are fed as they come. Outputs go to the link's command table, the winch
//! driver, the store (SQLite, through its writer task) and the MCAP recorder (its own thread).
//!
//! Invariant: nothing here waits on the disk. The store and the recorder take records through
//! channels without blocking; a full disk becomes an alarm, not a stalled control loop.

mod alarm_log;
mod coverage;
mod publish;
mod records;
mod task;

pub use alarm_log::{AlarmLog, EventLog, Recent};
pub use coverage::CoverageFeed;
use records::Books;
pub use records::{Carried, Recording};

use crate::commands::CommandResult;
use crate::control::{Core, Input, Operator, Output, Refusal, Snapshot, WinchReading, WinchSetpoint};
use crate::ids::{MissionId, RunId};
use crate::link::{LinkHandle, LinkState};
use crate::recorder::Topic;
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
    /// How many snapshots have been published (a key for what is made of one).
    pub snapshot_seq: std::sync::Arc<AtomicU64>,
    /// Operator commands.
    ops: mpsc::Sender<Request>,
    /// Recent alarm events (newest last, bounded), with how many there have been.
    pub alarms: watch::Receiver<AlarmLog>,
    /// The latest events of the log, as they are stored.
    pub events: watch::Receiver<EventLog>,
    /// The run's coverage as it changes, once a second.
    pub coverage: watch::Receiver<CoverageFeed>,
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
    /// An operator's observation: stored, in the event log and, in the run in progress, in
    /// its recording's `/observations`; answered once queued.
    Observe(crate::store::ObservationRow, oneshot::Sender<()>),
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

    /// Record an operator's observation (the store, the event log, the run's recording);
    /// `false` if the control task is gone.
    pub async fn observe(&self, row: crate::store::ObservationRow) -> bool {
        let (tx, rx) = oneshot::channel();
        self.ops.send(Request::Observe(row, tx)).await.is_ok() && rx.await.is_ok()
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
        // Planned on its own pipeline, as when it started.
        if let Some(profile) = rec.carried.profile.clone() {
            let _ = core.operate(0.0, Operator::Plan(profile));
        }
        core.restore(cp);
        run = Some(id);
    }
    let (snap_tx, snapshot) = watch::channel(core.snapshot());
    let snapshot_seq = std::sync::Arc::new(AtomicU64::new(0));
    let (alarms_tx, alarms) = watch::channel(AlarmLog::default());
    let (events_tx, events) = watch::channel(EventLog::default());
    let (coverage_tx, coverage) = watch::channel(CoverageFeed::default());
    let (ops, ops_rx) = mpsc::channel(32);
    let mut books = Books::new(rec, run, link.clone(), events_tx, coverage_tx);
    // The live server sees the link from the start, run or no run.
    books.set_tap();
    if let Some(id) = books.run {
        // A run resumed after a restart keeps its earlier files: it goes on in the next part.
        while books.part_path(id, books.part).exists() {
            books.part += 1;
        }
    }
    let (run_tx, run_rx) = watch::channel(books.run);
    let (started_tx, started_rx) = watch::channel(None);
    let stats = std::sync::Arc::new(LoopStats::default());
    let winch_stats = winch.as_ref().map(|w| w.stats.clone());
    let (setpoint, readings, written, reset) = match winch {
        Some(w) => (Some(w.setpoint), Some(w.readings), Some(w.written), Some(w.reset)),
        None => (None, None, None, None),
    };
    let control = task::ControlTask {
        core,
        books,
        link,
        clock,
        setpoint,
        reset,
        published: task::Published {
            snapshot: snap_tx,
            seq: snapshot_seq.clone(),
            run: run_tx,
            started: started_tx,
            alarms: alarms_tx,
        },
        stats: stats.clone(),
        in_flight: FuturesUnordered::new(),
        was_up: false,
        last_tick_s: f64::INFINITY,
        tick_started: None,
    };
    let waits = task::Waits { ops: ops_rx, readings, written, heartbeat: timing.heartbeat, shutdown };
    let task = async move {
        // Whatever happens here, the link and the rest stop after this task.
        let _after = after.drop_guard();
        control.run(waits).await;
    };
    (
        ControlHandle {
            snapshot,
            snapshot_seq,
            ops,
            alarms,
            events,
            coverage,
            run: run_rx,
            started: started_rx,
            stats,
            winch_stats,
        },
        task,
    )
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

pub use crate::views::{command_args, command_name};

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
