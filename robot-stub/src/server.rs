//! The firmware's I/O: one task owns the [`Firmware`] and serves whichever byte stream is
//! attached. New streams arrive on a channel (a TCP accept loop, an opened serial port, the
//! station's in-memory pipe in `--sim`); the robot's state outlives every link.

use crate::clock::Clock;
use crate::faults::{self, FaultHandle};
use crate::firmware::{Firmware, FirmwareCounters};
use crate::winch::WinchDrive;
use futures::{SinkExt, StreamExt};
use protocol::codec::RobotCodec;
use protocol::transport::BoxedStream;
use protocol::{Failsafes, Mode, Uplink};
use std::time::Duration;
use tokio::sync::{mpsc, watch};
use tokio_util::codec::Framed;
use tokio_util::sync::CancellationToken;

/// Physics and firmware tick, in simulated time.
pub const TICK: Duration = Duration::from_millis(10);

/// What the outside can see of the running robot (tests, the `--sim` station's logs).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RobotView {
    /// Ground-truth chainage, m.
    pub position_m: f64,
    /// Body speed, m/s.
    pub velocity_m_s: f64,
    /// Mode.
    pub mode: Mode,
    /// Latched failsafes.
    pub failsafes: Failsafes,
    /// Firmware counters.
    pub counters: FirmwareCounters,
    /// A link is attached and handshaken.
    pub handshaken: bool,
    /// Tether paid out, m.
    pub payout_m: f64,
    /// Tension at the winch, N.
    pub tension_n: f64,
    /// Slack at the entrance, m.
    pub slack_m: f64,
    /// The winch drive is commanded to LOCK (brake).
    pub winch_lock: bool,
    /// Simulated time, s.
    pub time_s: f64,
}

impl RobotView {
    /// The view of a firmware and its plant.
    pub fn of(fw: &Firmware) -> RobotView {
        let p = &fw.plant;
        RobotView {
            position_m: p.position_m,
            velocity_m_s: p.velocity_m_s,
            mode: fw.mode(),
            failsafes: fw.failsafes(),
            counters: fw.counters,
            handshaken: fw.handshaken(),
            payout_m: p.winch.payout_m,
            tension_n: p.winch.tension_n,
            slack_m: p.slack_m(),
            winch_lock: matches!(p.winch.mode, crate::plant::WinchMode::Lock),
            time_s: p.time_s,
        }
    }
}

/// Everything the simulated robot is: its firmware (with the plant), the winch drive's
/// registers and the injected faults.
pub struct Robot {
    /// Firmware and plant.
    pub firmware: Firmware,
    /// The winch drive's Modbus register image.
    pub winch: WinchDrive,
    /// Injected faults (link and plant).
    pub faults: FaultHandle,
}

impl Robot {
    /// A robot with the given firmware, a fresh winch drive and no faults.
    pub fn new(firmware: Firmware) -> Robot {
        Robot { firmware, winch: WinchDrive::new(), faults: FaultHandle::default() }
    }
}

/// Run the robot until `shutdown`. `links` delivers byte streams; each new one replaces the
/// current one, behind the link fault injector. The winch drive's registers and the plant
/// faults are synchronised with the plant every tick. Publishes a [`RobotView`] after every
/// tick.
pub async fn run(
    robot: Robot,
    clock: Clock,
    mut links: mpsc::Receiver<BoxedStream>,
    view: watch::Sender<RobotView>,
    shutdown: CancellationToken,
) {
    let Robot { firmware: mut fw, winch, faults } = robot;
    let mut link: Option<Framed<BoxedStream, RobotCodec>> = None;
    let mut link_stop = shutdown.child_token();
    let mut tick = clock.interval(TICK);
    // On a paced clock (the station's `--sim`), time waits for the robot's next tick.
    let keeper = clock.keeper();
    keeper.owe_next(TICK);
    let mut out: Vec<Uplink> = Vec::with_capacity(16);
    // A flood in progress: frames earned and not yet sent, frames sent, when last earned.
    let mut flood = FloodState::default();
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            stream = links.recv() => match stream {
                Some(s) => {
                    tracing::info!("link attached");
                    link_stop.cancel();
                    link_stop = shutdown.child_token();
                    let s = faults::impair(s, faults.clone(), clock, link_stop.clone());
                    link = Some(Framed::new(s, RobotCodec::new()));
                    fw.on_link_change();
                }
                None if link.is_none() => break,
                None => {}
            },
            _ = tick.tick() => {
                let now = clock.now();
                fw.plant.faults = faults.get().plant;
                winch.sync(&mut fw.plant, now.as_secs_f64());
                fw.on_tick(now, &mut out);
                flood.tick(faults.get().link.flood, now.as_secs_f64(), || fw.telemetry(now), link.is_some(), &mut out);
                view.send_replace(RobotView::of(&fw));
                keeper.owe_next(TICK);
            }
            frame = next_frame(&mut link) => match frame {
                Some(Ok(Ok(env))) => fw.on_frame(clock.now(), env, &mut out),
                Some(Ok(Err(e))) => tracing::debug!("dropped frame: {e}"),
                Some(Err(e)) => {
                    tracing::info!("link lost: {e}");
                    link = None;
                    fw.on_link_change();
                }
                None => {
                    tracing::info!("link closed by the station");
                    link = None;
                    fw.on_link_change();
                }
            },
        }
        if out.is_empty() {
            continue;
        }
        match link.as_mut() {
            Some(l) => match tokio::time::timeout(WRITE_STALL, write_all(l, &mut out)).await {
                Ok(Ok(())) => {}
                Ok(Err(e)) => {
                    tracing::info!("link write failed: {e}");
                    link = None;
                    fw.on_link_change();
                }
                Err(_) => {
                    // Nobody is draining the line (a serial port with no station on it):
                    // like a UART, drop what does not fit and keep the firmware running.
                    tracing::debug!("link not draining; dropped {} messages", out.len());
                    out.clear();
                }
            },
            None => out.clear(),
        }
    }
    // What the firmware did with the commands it was given, for whoever ran it (the fault
    // matrix reads it: a resend executed twice would show as more executions than commands).
    let c = fw.counters;
    println!("COMMANDS executed {} rejected {} duplicates {}", c.executed, c.rejected, c.duplicates);
}

/// A flood's progress.
#[derive(Default)]
struct FloodState {
    /// Frames earned and not yet sent.
    credit: f64,
    /// Frames sent by this flood.
    sent: u64,
    /// When frames were last earned (simulated s); none outside a flood.
    last_s: Option<f64>,
}

impl FloodState {
    fn tick(
        &mut self,
        flood: Option<crate::faults::Flood>,
        now_s: f64,
        sample: impl Fn() -> protocol::Telemetry,
        linked: bool,
        out: &mut Vec<Uplink>,
    ) {
        match flood {
            Some(f) if now_s < f.until_s && linked => {
                let last = self.last_s.replace(now_s).unwrap_or(now_s);
                self.credit += f.frames_per_s * (now_s - last);
                let t = sample();
                while self.credit >= f64::from(f.burst) {
                    self.credit -= f64::from(f.burst);
                    self.sent += u64::from(f.burst);
                    out.extend(std::iter::repeat_n(Uplink::Telemetry(t), f.burst as usize));
                }
            }
            _ => {
                if self.last_s.take().is_some() {
                    // Read by the tests and by whoever runs the flood by hand.
                    println!("FLOODED {}", self.sent);
                    tracing::info!("flood ended: {} extra telemetry frames offered", self.sent);
                }
                *self = FloodState::default();
            }
        }
    }
}

/// How long the firmware loop may wait on a full transmit buffer before dropping output.
const WRITE_STALL: Duration = Duration::from_millis(20);

async fn write_all(l: &mut Framed<BoxedStream, RobotCodec>, out: &mut Vec<Uplink>) -> std::io::Result<()> {
    for m in out.drain(..) {
        l.feed(m).await?;
    }
    l.flush().await
}

async fn next_frame(
    link: &mut Option<Framed<BoxedStream, RobotCodec>>,
) -> Option<std::io::Result<Result<protocol::Envelope<protocol::Downlink>, protocol::WireError>>> {
    match link {
        Some(l) => l.next().await,
        None => std::future::pending().await,
    }
}

/// Accept TCP connections and hand each to the robot (the newest wins).
pub async fn accept_tcp(
    listener: tokio::net::TcpListener,
    links: mpsc::Sender<BoxedStream>,
    shutdown: CancellationToken,
) {
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => return,
            r = listener.accept() => match r {
                Ok((s, peer)) => {
                    tracing::info!("station connected from {peer}");
                    let _ = s.set_nodelay(true);
                    if links.send(Box::new(s)).await.is_err() {
                        return;
                    }
                }
                Err(e) => {
                    tracing::warn!("accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
        }
    }
}
