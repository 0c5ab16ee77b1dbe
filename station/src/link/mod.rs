//! The link: owns the transport, connects with backoff, runs the handshake, sends heartbeats
//! and pings, watches for silence, and publishes the link's state, statistics and the latest
//! telemetry. One task; the rest of the station reads it through [`LinkHandle`].
//!
//! Invariant: nothing from the robot is acted on before an accepted handshake, and a
//! mismatched robot is refused with both sides' versions named.

mod session;

use session::{Link, add};

use crate::commands::{CommandResult, CommandTable, TableConfig, TableStats};
use crate::ids::Timeline;
use crate::recorder::{Recorder, Topic};
use clock::Clock;
use futures::future::BoxFuture;
use futures::{SinkExt, StreamExt};
use protocol::codec::{LinkCounters, StationCodec};
use protocol::transport::{self, BoxedStream, LinkAddr};
use protocol::*;
use std::convert::Infallible;
use std::io;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio_util::codec::Framed;
use tokio_util::sync::CancellationToken;

/// Opens a byte stream to the robot; called again on every reconnect.
pub trait Connector: Send + Sync + 'static {
    /// Open a fresh stream.
    fn connect(&self) -> BoxFuture<'_, io::Result<BoxedStream>>;
    /// What it connects to, for status and logs.
    fn describe(&self) -> String;
}

impl Connector for LinkAddr {
    fn connect(&self) -> BoxFuture<'_, io::Result<BoxedStream>> {
        Box::pin(transport::connect(self))
    }
    fn describe(&self) -> String {
        self.to_string()
    }
}

/// Station heartbeat period (WIRE.md's timer table; `--heartbeat-ms`).
pub const HEARTBEAT: Duration = Duration::from_millis(200);
/// Robot silence after which the link counts as down (`--link-timeout-ms`).
pub const LINK_TIMEOUT: Duration = Duration::from_millis(1000);
/// How long the station waits for `HelloAck` before it closes the transport and tries again
/// (a new connection and a new `Hello`) after the backoff.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(2);
/// First reconnect delay; doubles up to [`BACKOFF_MAX`].
pub const BACKOFF_MIN: Duration = Duration::from_millis(100);
/// Longest reconnect delay (also the retry delay for a refused robot).
pub const BACKOFF_MAX: Duration = Duration::from_secs(2);
/// One ping every this many heartbeats.
pub const PING_EVERY: u32 = 5;

/// Link timings.
#[derive(Debug, Clone, Copy)]
pub struct LinkConfig {
    /// Station heartbeat period.
    pub heartbeat: Duration,
    /// Silence from the robot after which the link counts as down.
    pub timeout: Duration,
    /// How long to wait for `HelloAck`.
    pub handshake_timeout: Duration,
    /// First reconnect delay; doubles up to `backoff_max`.
    pub backoff_min: Duration,
    /// Longest reconnect delay.
    pub backoff_max: Duration,
    /// One ping every this many heartbeats.
    pub ping_every: u32,
    /// Heartbeats come from the control loop ([`LinkHandle::heartbeat`]) rather than from the
    /// link's own timer.
    pub external_heartbeat: bool,
    /// The command table's timing.
    pub commands: TableConfig,
}

impl Default for LinkConfig {
    fn default() -> Self {
        LinkConfig {
            heartbeat: HEARTBEAT,
            timeout: LINK_TIMEOUT,
            handshake_timeout: HANDSHAKE_TIMEOUT,
            backoff_min: BACKOFF_MIN,
            backoff_max: BACKOFF_MAX,
            ping_every: PING_EVERY,
            external_heartbeat: false,
            commands: TableConfig::default(),
        }
    }
}

/// Where the link stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LinkState {
    /// Opening the transport or waiting for the handshake.
    #[default]
    Connecting,
    /// Handshake accepted, frames flowing.
    Up,
    /// Lost or not reachable; reconnecting with backoff.
    Down,
    /// The robot speaks another protocol version or schema; retrying slowly.
    Refused,
}

/// The robot's protocol identity, from its `HelloAck`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PeerInfo {
    /// Its protocol version.
    pub protocol_version: u16,
    /// Its schema fingerprint.
    pub schema: Fingerprint,
}

/// Everything the link publishes about itself (served as [`crate::views::LinkJson`]).
#[derive(Debug, Clone, Default)]
pub struct LinkStatus {
    /// Current state.
    pub state: LinkState,
    /// What the link connects to.
    pub transport: String,
    /// Station clock (s) when the state last changed.
    pub state_since_s: f64,
    /// The robot's identity, once a `HelloAck` was seen.
    pub peer: Option<PeerInfo>,
    /// Why the link last went down or was refused.
    pub last_error: Option<String>,
    /// Connection attempts so far.
    pub attempts: u64,
    /// Accepted handshakes so far.
    pub sessions: u64,
    /// Counters of the current (or last) session.
    pub session: LinkCounters,
    /// Counters summed over all sessions, the current one included.
    pub total: LinkCounters,
    /// Counters of the sessions that have ended.
    closed: LinkCounters,
    /// Latest round-trip time, ms.
    pub rtt_ms: Option<f64>,
    /// Robot clock minus station clock, ms, from the latest pong.
    pub clock_offset_ms: Option<f64>,
    /// Station clock (s) of the last good frame.
    pub last_rx_s: Option<f64>,
    /// Robot mode from its latest heartbeat.
    pub robot_mode: Option<Mode>,
    /// The command table's counters.
    pub commands: TableStats,
    /// Robot failsafes from its latest heartbeat, by name.
    pub robot_failsafes: Option<Failsafes>,
}

impl LinkStatus {
    fn publish_session(&mut self, c: LinkCounters) {
        self.session = c;
        self.total = self.closed;
        add(&mut self.total, &c);
    }
}

/// The latest telemetry and when it arrived (station clock).
#[derive(Debug, Clone, Copy)]
pub struct TelemetrySample {
    /// The sample.
    pub telemetry: Telemetry,
    /// Station clock at receipt.
    pub received: Micros,
    /// Samples received since the station started (1 for the first).
    pub count: u64,
}

/// Where the link hands every good frame (both directions, as on the wire) and every telemetry
/// sample while a run is recorded: straight to the recorder's queue, which never blocks and
/// counts what it cannot take. No channel in between drops anything unseen.
#[derive(Clone)]
pub struct Tap {
    /// The recorder (none: no run is recorded).
    pub recorder: Option<Recorder>,
    /// The Foxglove live server (none without `--foxglove`).
    pub live: Option<crate::live::Live>,
    /// The station clock's times as the recording's (UNIX ns).
    pub timeline: Timeline,
}

/// What reaches the link task from its handles.
type CommandRequest = (Command, oneshot::Sender<CommandResult>);

/// The link as the rest of the station sees it.
#[derive(Clone)]
pub struct LinkHandle {
    /// Link state and statistics.
    pub status: watch::Receiver<LinkStatus>,
    /// Latest telemetry.
    pub telemetry: watch::Receiver<Option<TelemetrySample>>,
    /// The robot's parameters as last reported (`Param` answers), by wire id.
    pub params: watch::Receiver<std::collections::BTreeMap<u16, ParamValue>>,
    /// The same, to drop a value that a command will bring afresh.
    params_tx: std::sync::Arc<watch::Sender<std::collections::BTreeMap<u16, ParamValue>>>,
    /// Commands to the robot.
    commands: mpsc::Sender<CommandRequest>,
    /// Heartbeat requests from the control loop.
    beats: mpsc::Sender<()>,
    /// Events the robot reports.
    events: broadcast::Sender<Event>,
    /// Where frames and samples are recorded (none: no run is recorded).
    tap: std::sync::Arc<watch::Sender<Option<Tap>>>,
}

impl LinkHandle {
    /// Record every frame and telemetry sample from now on (`Some`), or stop (`None`).
    pub fn set_tap(&self, tap: Option<Tap>) {
        self.tap.send_replace(tap);
    }

    /// Send a command and wait for its final result. A command submitted while the link is
    /// down ends at once as `LinkLost`: motion is never queued for a later session.
    pub async fn command(&self, command: Command) -> CommandResult {
        let (tx, rx) = oneshot::channel();
        if self.commands.send((command, tx)).await.is_err() {
            return CommandResult::LinkLost;
        }
        rx.await.unwrap_or(CommandResult::LinkLost)
    }

    /// Hand a command to the link now (so commands keep the order they were given in) and
    /// return where its final result will arrive.
    pub async fn submit(&self, command: Command) -> oneshot::Receiver<CommandResult> {
        let (tx, rx) = oneshot::channel();
        if let Err(mpsc::error::SendError((_, tx))) = self.commands.send((command, tx)).await {
            let _ = tx.send(CommandResult::LinkLost);
        }
        rx
    }

    /// Drop the cached value of a parameter (before a command that must bring a fresh one).
    pub fn forget_param(&self, id: ParamId) {
        self.params_tx.send_modify(|m| {
            m.remove(&id.0);
        });
    }

    /// Subscribe to the robot's events.
    pub fn robot_events(&self) -> broadcast::Receiver<Event> {
        self.events.subscribe()
    }

    /// Ask the link to send a heartbeat now (the control loop calls this every cycle, so a
    /// stalled controller looks like a lost link to the robot).
    pub fn heartbeat(&self) {
        let _ = self.beats.try_send(());
    }
}

/// Start the link task; returns its handle and the task's future (spawn it).
pub fn start(
    connector: Box<dyn Connector>,
    cfg: LinkConfig,
    clock: Clock,
    shutdown: CancellationToken,
) -> (LinkHandle, impl std::future::Future<Output = ()> + Send) {
    let (status_tx, status) =
        watch::channel(LinkStatus { transport: connector.describe(), ..Default::default() });
    let (telemetry_tx, telemetry) = watch::channel(None);
    let (params_tx, params) = watch::channel(Default::default());
    let params_tx = std::sync::Arc::new(params_tx);
    let (commands, commands_rx) = mpsc::channel(64);
    let (beats, beats_rx) = mpsc::channel(4);
    let (events, _) = broadcast::channel(256);
    let (tap, tap_rx) = watch::channel(None);
    let gone = Gone { status: status_tx.clone(), clock };
    let task = Link {
        table: CommandTable::new(cfg.commands),
        connector,
        cfg,
        clock,
        status: status_tx,
        telemetry: telemetry_tx,
        params: params_tx.clone(),
        shutdown,
        commands_rx,
        beats_rx,
        events: events.clone(),
        tap: tap_rx,
    }
    .run();
    // However the task ends (stopped, or a panic unwinding it), nobody reads `up` after it.
    let task = async move {
        let _gone = gone;
        task.await
    };
    (
        LinkHandle {
            status,
            telemetry,
            params,
            params_tx,
            commands,
            beats,
            events,
            tap: std::sync::Arc::new(tap),
        },
        task,
    )
}

/// Marks the link down when its task ends, whatever ended it: a link whose task is gone is
/// never reported up.
struct Gone {
    status: watch::Sender<LinkStatus>,
    clock: Clock,
}

impl Drop for Gone {
    fn drop(&mut self) {
        let now = self.clock.now().as_secs_f64();
        self.status.send_modify(|s| {
            if s.state != LinkState::Down {
                s.state = LinkState::Down;
                s.state_since_s = now;
            }
            s.last_error = Some(if std::thread::panicking() {
                "the link task failed".into()
            } else {
                "the link task has stopped".into()
            });
            s.robot_mode = None;
        });
    }
}
