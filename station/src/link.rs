//! The link: owns the transport, connects with backoff, runs the handshake, sends heartbeats
//! and pings, watches for silence, and publishes the link's state, statistics and the latest
//! telemetry. One task; the rest of the station reads it through [`LinkHandle`].
//!
//! Invariant: nothing from the robot is acted on before an accepted handshake, and a
//! mismatched robot is refused with both sides' versions named.

use crate::commands::{CommandResult, CommandTable, TableConfig, TableStats};
use crate::ids::Timeline;
use crate::store::mcap_rec::{Recorder, Topic};
use clock::Clock;
use futures::future::BoxFuture;
use futures::{SinkExt, StreamExt};
use protocol::codec::{LinkCounters, StationCodec};
use protocol::transport::{self, BoxedStream, LinkAddr};
use protocol::*;
use serde::Serialize;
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct PeerInfo {
    /// Its protocol version.
    pub protocol_version: u16,
    /// Its schema fingerprint, hex.
    #[serde(serialize_with = "hex_fingerprint")]
    pub schema: Fingerprint,
}

fn mode_name<S: serde::Serializer>(m: &Option<Mode>, s: S) -> Result<S::Ok, S::Error> {
    m.map(Mode::name).serialize(s)
}

fn failsafe_names<S: serde::Serializer>(f: &Option<Failsafes>, s: S) -> Result<S::Ok, S::Error> {
    f.map(|f| f.names().collect::<Vec<_>>()).serialize(s)
}

fn hex_fingerprint<S: serde::Serializer>(f: &Fingerprint, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(f)
}

/// Everything the link publishes about itself.
#[derive(Debug, Clone, Serialize, Default)]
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
    #[serde(skip)]
    closed: LinkCounters,
    /// Latest round-trip time, ms.
    pub rtt_ms: Option<f64>,
    /// Robot clock minus station clock, ms, from the latest pong.
    pub clock_offset_ms: Option<f64>,
    /// Station clock (s) of the last good frame.
    pub last_rx_s: Option<f64>,
    /// Robot mode from its latest heartbeat.
    #[serde(serialize_with = "mode_name")]
    pub robot_mode: Option<Mode>,
    /// The command table's counters.
    pub commands: TableStats,
    /// Robot failsafes from its latest heartbeat, by name.
    #[serde(serialize_with = "failsafe_names")]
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
    /// The recorder.
    pub recorder: Recorder,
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

struct Link {
    connector: Box<dyn Connector>,
    cfg: LinkConfig,
    clock: Clock,
    status: watch::Sender<LinkStatus>,
    telemetry: watch::Sender<Option<TelemetrySample>>,
    params: std::sync::Arc<watch::Sender<std::collections::BTreeMap<u16, ParamValue>>>,
    shutdown: CancellationToken,
    /// Commands in flight, across sessions (ids keep increasing).
    table: CommandTable<oneshot::Sender<CommandResult>>,
    commands_rx: mpsc::Receiver<CommandRequest>,
    beats_rx: mpsc::Receiver<()>,
    events: broadcast::Sender<Event>,
    tap: watch::Receiver<Option<Tap>>,
}

/// Why a session ended.
#[derive(Debug, thiserror::Error)]
enum SessionEnd {
    #[error("shutting down")]
    Shutdown,
    #[error("{0}")]
    Refused(#[from] Incompatible),
    #[error("{0}")]
    Lost(String),
}

type Stream = Framed<BoxedStream, StationCodec>;

impl Link {
    async fn run(mut self) {
        let mut backoff = self.cfg.backoff_min;
        loop {
            self.set_state(LinkState::Connecting, None);
            self.status.send_modify(|s| s.attempts += 1);
            let opened = loop {
                tokio::select! {
                    _ = self.shutdown.cancelled() => return,
                    r = self.connector.connect() => break r,
                    Some((_, reply)) = self.commands_rx.recv() => { let _ = reply.send(CommandResult::LinkLost); }
                }
            };
            let end = match opened {
                Err(e) => SessionEnd::Lost(format!("cannot open {}: {e}", self.connector.describe())),
                Ok(stream) => {
                    let mut framed = Framed::new(stream, StationCodec::new());
                    let Err(end) = self.session(&mut framed, &mut backoff).await;
                    for (reply, result) in self.table.fail_all() {
                        let _ = reply.send(result);
                    }
                    let stats = self.table.stats();
                    self.status.send_modify(|s| s.commands = stats);
                    let c = framed.codec().counters();
                    self.status.send_modify(|s| {
                        s.publish_session(c);
                        add(&mut s.closed, &c);
                    });
                    end
                }
            };
            let delay = match end {
                SessionEnd::Shutdown => return,
                SessionEnd::Refused(e) => {
                    tracing::error!("link refused: {e}");
                    self.set_state(LinkState::Refused, Some(e.to_string()));
                    self.cfg.backoff_max
                }
                SessionEnd::Lost(why) => {
                    tracing::warn!("link down: {why}");
                    self.set_state(LinkState::Down, Some(why));
                    let d = backoff;
                    backoff = (backoff * 2).min(self.cfg.backoff_max);
                    d
                }
            };
            let pause = self.clock.sleep(delay);
            tokio::pin!(pause);
            loop {
                tokio::select! {
                    _ = self.shutdown.cancelled() => return,
                    _ = &mut pause => break,
                    Some((_, reply)) = self.commands_rx.recv() => { let _ = reply.send(CommandResult::LinkLost); }
                }
            }
        }
    }

    fn set_state(&self, state: LinkState, error: Option<String>) {
        let now = self.clock.now().as_secs_f64();
        self.status.send_modify(|s| {
            if s.state != state {
                s.state = state;
                s.state_since_s = now;
            }
            if error.is_some() {
                s.last_error = error;
            }
        });
    }

    /// Hand a frame to the recorder, re-encoded: for a good frame these are exactly the bytes
    /// on the wire (same envelope, same sequence number). One byte of direction (1 up, 0
    /// down), then the frame with its delimiter.
    fn tap<M: serde::Serialize>(&self, uplink: bool, env: &Envelope<M>) {
        let tap = self.tap.borrow();
        let Some(tap) = tap.as_ref() else { return };
        let mut buf = [0u8; MAX_FRAME_LEN + 1];
        buf[0] = u8::from(uplink);
        if let Ok(n) = encode_frame(env, &mut buf[1..]) {
            tap.recorder.raw(Topic::RawFrames, tap.timeline.ns_at(self.clock.now()), buf[..=n].to_vec());
        }
    }

    async fn send(&self, framed: &mut Stream, msg: Downlink) -> Result<(), SessionEnd> {
        self.tap(false, &Envelope { seq: framed.codec().next_tx_seq(), msg: msg.clone() });
        // A transport that accepts no bytes for this long (clock time: on a paced clock the
        // bytes in flight hold it) is as good as cut.
        tokio::select! {
            r = framed.send(msg) => r.map_err(|e| SessionEnd::Lost(format!("write failed: {e}"))),
            _ = self.clock.sleep(self.cfg.timeout) => Err(SessionEnd::Lost("write stalled".into())),
        }
    }

    /// The link's last word to a robot it leaves: a stop, not waited for. The control task has
    /// stopped the robot already when the station stops as asked; when it did not (it died),
    /// the robot stops now rather than when its watchdog runs out.
    async fn last_word(&mut self, framed: &mut Stream) {
        let (reply, _) = oneshot::channel();
        let (frame, superseded) = self.table.submit(self.clock.now().as_secs_f64(), Command::Stop, reply);
        for (reply, result) in superseded {
            let _ = reply.send(result);
        }
        let _ = tokio::time::timeout(Duration::from_millis(200), framed.send(Downlink::Command(frame))).await;
    }

    async fn session(
        &mut self,
        framed: &mut Stream,
        backoff: &mut Duration,
    ) -> Result<Infallible, SessionEnd> {
        let clock = self.clock;
        let hello_at = clock.now();
        self.send(framed, Downlink::Hello(Hello::ours())).await?;
        let deadline = clock.sleep(self.cfg.handshake_timeout);
        tokio::pin!(deadline);
        let ack = loop {
            tokio::select! {
                _ = self.shutdown.cancelled() => return Err(SessionEnd::Shutdown),
                _ = &mut deadline => return Err(SessionEnd::Lost(format!(
                    "no handshake reply within {:.1} s", self.cfg.handshake_timeout.as_secs_f64()))),
                frame = framed.next() => match frame {
                    None => return Err(SessionEnd::Lost("closed during handshake".into())),
                    Some(Err(e)) => return Err(SessionEnd::Lost(format!("read failed: {e}"))),
                    Some(Ok(Ok(Envelope { msg: Uplink::HelloAck(ack), .. }))) => {
                        // The connection's first round trip, one of the estimator's three
                        // sources (WIRE.md, "Resends"): the commands sent at once after the
                        // handshake (the restored preload, …) already wait as long as the link
                        // needs.
                        self.table.observe_rtt(clock.now().saturating_sub(hello_at).as_secs_f64());
                        break ack;
                    }
                    // Anything else before the handshake is ignored (counted by the codec).
                    Some(Ok(_)) => {}
                },
            }
        };
        self.status
            .send_modify(|s| s.peer = Some(PeerInfo { protocol_version: ack.version, schema: ack.schema }));
        check_hello_ack(&ack)?;

        *backoff = self.cfg.backoff_min;
        let mut last_rx = self.clock.now();
        self.status.send_modify(|s| {
            s.sessions += 1;
            s.last_error = None;
            s.last_rx_s = Some(last_rx.as_secs_f64());
        });
        // A new session may be a restarted robot with other values: read them afresh.
        self.params.send_modify(std::collections::BTreeMap::clear);
        self.set_state(LinkState::Up, None);
        tracing::info!(
            "link up: {} (robot v{}, schema {})",
            self.connector.describe(),
            ack.version,
            ack.schema
        );

        let mut heartbeat = self.clock.interval(self.cfg.heartbeat);
        const WATCHDOG: Duration = Duration::from_millis(50);
        let mut watchdog = self.clock.interval(WATCHDOG);
        // On a paced clock (`--sim`), time waits for this loop's next watchdog round.
        let keeper = self.clock.keeper();
        keeper.owe_next(WATCHDOG);
        let mut beats: u32 = 0;
        let mut next_ping = PingId(0);
        let mut last_round_s = self.clock.now().as_secs_f64();
        loop {
            tokio::select! {
                _ = self.shutdown.cancelled() => {
                    self.last_word(framed).await;
                    return Err(SessionEnd::Shutdown);
                }
                _ = heartbeat.tick(), if !self.cfg.external_heartbeat => {
                    self.beat(framed, &mut beats, &mut next_ping).await?;
                }
                Some(()) = self.beats_rx.recv(), if self.cfg.external_heartbeat => {
                    self.beat(framed, &mut beats, &mut next_ping).await?;
                }
                Some((command, reply)) = self.commands_rx.recv() => {
                    let (frame, superseded) = self.table.submit(self.clock.now().as_secs_f64(), command, reply);
                    for (reply, result) in superseded {
                        tracing::info!("{result}");
                        let _ = reply.send(result);
                    }
                    self.send(framed, Downlink::Command(frame)).await?;
                }
                _ = watchdog.tick() => {
                    keeper.owe_next(WATCHDOG);
                    let now_s = self.clock.now().as_secs_f64();
                    // A round long after the last one: the station itself was away (not
                    // scheduled: a loaded machine), and frames it has not read yet are not the
                    // robot's silence (the select may pick this round before a read that is
                    // ready too). The silence is judged from the next round, 50 ms on.
                    let away = now_s - last_round_s > self.cfg.timeout.as_secs_f64() / 2.0;
                    last_round_s = now_s;
                    if away {
                        tracing::debug!("the link's watchdog ran late: silence judged next round");
                        continue;
                    }
                    let (resend, failed) = self.table.poll(now_s);
                    for (reply, result) in failed {
                        tracing::warn!("command without a final answer: {result}");
                        let _ = reply.send(result);
                    }
                    for frame in resend {
                        self.send(framed, Downlink::Command(frame)).await?;
                    }
                    let silent = self.clock.now().saturating_sub(last_rx);
                    if silent.as_secs_f64() > self.cfg.timeout.as_secs_f64() {
                        return Err(SessionEnd::Lost(format!(
                            "no frames from the robot for {:.2} s", silent.as_secs_f64())));
                    }
                }
                frame = framed.next() => match frame {
                    None => return Err(SessionEnd::Lost("closed by the robot".into())),
                    Some(Err(e)) => return Err(SessionEnd::Lost(format!("read failed: {e}"))),
                    Some(Ok(Err(e))) => tracing::debug!("dropped frame: {e}"),
                    Some(Ok(Ok(env))) => {
                        last_rx = self.clock.now();
                        self.tap(true, &env);
                        self.on_message(last_rx, env.msg);
                    }
                },
            }
        }
    }

    /// Send a heartbeat (and every few, a ping), and publish the counters.
    async fn beat(
        &mut self,
        framed: &mut Stream,
        beats: &mut u32,
        next_ping: &mut PingId,
    ) -> Result<(), SessionEnd> {
        let now = self.clock.now();
        self.send(framed, Downlink::Heartbeat(StationHeartbeat { station_time: now })).await?;
        *beats = beats.wrapping_add(1);
        if beats.is_multiple_of(self.cfg.ping_every) {
            *next_ping = PingId(next_ping.0.wrapping_add(1));
            self.send(framed, Downlink::Ping(Ping { id: *next_ping, station_time: now })).await?;
        }
        let c = framed.codec().counters();
        let stats = self.table.stats();
        self.status.send_modify(|s| {
            s.publish_session(c);
            s.commands = stats;
        });
        Ok(())
    }

    fn on_message(&mut self, now: Micros, msg: Uplink) {
        match msg {
            Uplink::Telemetry(t) => {
                if let Some(tap) = self.tap.borrow().as_ref() {
                    tap.recorder.telemetry(tap.timeline.ns_at(now), &t);
                }
                let count = self.telemetry.borrow().map_or(0, |s| s.count) + 1;
                self.telemetry.send_replace(Some(TelemetrySample { telemetry: t, received: now, count }));
            }
            Uplink::Heartbeat(h) => self.status.send_modify(|s| {
                s.robot_mode = Some(h.mode);
                s.robot_failsafes = Some(h.failsafes);
                s.last_rx_s = Some(now.as_secs_f64());
            }),
            Uplink::Pong(p) => {
                let rtt = now.saturating_sub(p.station_time).as_secs_f64();
                self.table.observe_rtt(rtt);
                let offset = p.robot_time.as_secs_f64() - (p.station_time.as_secs_f64() + rtt / 2.0);
                self.status.send_modify(|s| {
                    s.rtt_ms = Some(rtt * 1e3);
                    s.clock_offset_ms = Some(offset * 1e3);
                });
            }
            Uplink::Event(e) => {
                tracing::info!("robot event ({}): {}", e.severity.name(), e.kind);
                let _ = self.events.send(e);
            }
            Uplink::HelloAck(_) => tracing::warn!("unexpected HelloAck on an open link"),
            Uplink::Ack(a) => {
                if let Some((reply, result)) = self.table.on_ack(now.as_secs_f64(), &a) {
                    let _ = reply.send(result);
                }
            }
            // The robot sends `Param` before the command's `Done`, so a caller that waited for
            // the command finds the value here.
            Uplink::Param(p) => {
                self.params.send_modify(|m| {
                    m.insert(p.id.0, p);
                });
            }
        }
        if !matches!(msg, Uplink::Heartbeat(_)) {
            // Read by whoever looks; nobody is woken for it (a flood would wake them all for
            // every frame).
            self.status.send_if_modified(|s| {
                s.last_rx_s = Some(now.as_secs_f64());
                false
            });
        }
    }
}

fn add(total: &mut LinkCounters, c: &LinkCounters) {
    total.frames_rx += c.frames_rx;
    total.frames_tx += c.frames_tx;
    total.bytes_rx += c.bytes_rx;
    total.bytes_tx += c.bytes_tx;
    total.crc_errors += c.crc_errors;
    total.framing_errors += c.framing_errors;
    total.decode_errors += c.decode_errors;
    total.oversize += c.oversize;
    total.seq_gaps += c.seq_gaps;
    total.frames_lost += c.frames_lost;
}
