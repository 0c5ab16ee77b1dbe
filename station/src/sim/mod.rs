//! The one door of the simulator (`robot-stub`) into the station: the embedded robot of
//! `--sim` and the lockstep harness ([`lockstep`]). No other station module names
//! `robot_stub` (`scripts/check-layers` enforces it).
//!
//! `--sim` runs the robot-stub plant in this process. The station still reaches it through
//! encoded frames over an in-memory byte pipe — the same codec and link code as a real
//! tether — and both sides run on one shared [`Clock`].

pub mod dryrun;
pub mod lockstep;

use crate::link::Connector;
use domain::clock::{Clock, Keeper};
use futures::future::BoxFuture;
use protocol::Micros;
use protocol::transport::{self, BoxedStream};
use robot_stub::firmware::Firmware;
use robot_stub::server;
use std::collections::VecDeque;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};

pub use robot_stub::faults::FaultHandle;
pub use robot_stub::firmware::FirmwareConfig;
pub use robot_stub::server::RobotView;
use std::io;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// Bytes buffered in each direction of the in-memory pipe (a few frames, like a UART FIFO
/// plus driver buffer; a stalled reader back-pressures the writer).
const PIPE_BUFFER: usize = 16 * 1024;

/// Connects to the embedded robot: each `connect` plugs a fresh pipe into it.
pub struct SimConnector {
    /// Hands the robot's end of each new pipe to the robot task.
    links: mpsc::Sender<BoxedStream>,
    clock: Clock,
}

/// One direction of the embedded pipe on a paced clock: bytes written and not yet read, with
/// the clock time each write ended, so that time waits for a reader that is late.
struct InFlight {
    keeper: Keeper,
    written: u64,
    read: u64,
    /// (bytes written up to here, when), oldest first.
    marks: VecDeque<(u64, Micros)>,
    /// The reader is gone: nothing written will be read.
    closed: bool,
}

impl InFlight {
    fn new(clock: &Clock) -> Arc<Mutex<InFlight>> {
        Arc::new(Mutex::new(InFlight {
            keeper: clock.keeper(),
            written: 0,
            read: 0,
            marks: VecDeque::new(),
            closed: false,
        }))
    }
    fn wrote(&mut self, n: usize, now: Micros) {
        if self.closed || n == 0 {
            return;
        }
        self.written += n as u64;
        self.marks.push_back((self.written, now));
        if self.marks.len() == 1 {
            self.keeper.owe(Some(now));
        }
    }
    fn took(&mut self, n: usize) {
        self.read += n as u64;
        let before = self.marks.front().copied();
        while self.marks.front().is_some_and(|&(end, _)| end <= self.read) {
            self.marks.pop_front();
        }
        if self.marks.front().copied() != before {
            self.keeper.owe(self.marks.front().map(|&(_, at)| at));
        }
    }
    fn close(&mut self) {
        self.closed = true;
        self.marks.clear();
        self.keeper.owe(None);
    }
}

/// One end of the embedded pipe, keeping its paced clock informed (a no-op on an unpaced one).
struct PacedEnd {
    inner: tokio::io::DuplexStream,
    clock: Clock,
    /// What this end writes and the other reads.
    out: Arc<Mutex<InFlight>>,
    /// What the other end writes and this one reads.
    inbound: Arc<Mutex<InFlight>>,
}

fn paced_pair(clock: Clock, buffer: usize) -> (PacedEnd, PacedEnd) {
    let (a, b) = transport::memory_pair(buffer);
    let (ab, ba) = (InFlight::new(&clock), InFlight::new(&clock));
    (
        PacedEnd { inner: a, clock, out: ab.clone(), inbound: ba.clone() },
        PacedEnd { inner: b, clock, out: ba, inbound: ab },
    )
}

fn lock(m: &Mutex<InFlight>) -> std::sync::MutexGuard<'_, InFlight> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl tokio::io::AsyncRead for PacedEnd {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let r = Pin::new(&mut self.inner).poll_read(cx, buf);
        let n = buf.filled().len() - before;
        if n > 0 {
            lock(&self.inbound).took(n);
        }
        r
    }
}

impl tokio::io::AsyncWrite for PacedEnd {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        let r = Pin::new(&mut self.inner).poll_write(cx, buf);
        if let Poll::Ready(Ok(n)) = r {
            let now = self.clock.now();
            lock(&self.out).wrote(n, now);
        }
        r
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

impl Drop for PacedEnd {
    fn drop(&mut self) {
        // What was sent to this end will never be read.
        lock(&self.inbound).close();
    }
}

impl Connector for SimConnector {
    fn connect(&self) -> BoxFuture<'_, io::Result<BoxedStream>> {
        Box::pin(async move {
            let (station_end, robot_end) = paced_pair(self.clock, PIPE_BUFFER);
            self.links
                .send(Box::new(robot_end))
                .await
                .map_err(|_| io::Error::new(io::ErrorKind::NotConnected, "embedded robot stopped"))?;
            Ok(Box::new(station_end) as BoxedStream)
        })
    }
    fn describe(&self) -> String {
        "sim:embedded".into()
    }
}

/// The embedded robot, as the station sees it.
pub struct Sim {
    /// Connects the station's link to the robot.
    pub connector: SimConnector,
    /// Ground truth, for tests and logs.
    pub view: watch::Receiver<RobotView>,
    /// Faults to inject while running.
    pub faults: FaultHandle,
    /// Where the simulated winch drive serves Modbus TCP (loopback, ephemeral port).
    pub modbus: std::net::SocketAddr,
}

/// Start the embedded robot (on `profile`) and its winch drive's Modbus server on `tracker`.
pub async fn start(
    cfg: FirmwareConfig,
    profile: domain::profile::Profile,
    clock: Clock,
    tracker: &TaskTracker,
    shutdown: CancellationToken,
) -> std::io::Result<Sim> {
    let (links_tx, links_rx) = mpsc::channel(2);
    let (view_tx, view) = watch::channel(RobotView::default());
    let plant = robot_stub::plant::Plant::new(
        robot_stub::model::Params::default(),
        robot_stub::plant::TetherParams::default(),
        profile,
    );
    let robot = server::Robot::new(Firmware::with_plant(cfg, plant));
    let faults = robot.faults.clone();
    // The station reaches the simulated winch through Modbus on loopback, like a real drive.
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let modbus = listener.local_addr()?;
    tracker.spawn(robot.winch.clone().serve(listener, shutdown.clone().cancelled_owned()));
    tracker.spawn(server::run(robot, clock, links_rx, view_tx, shutdown));
    Ok(Sim { connector: SimConnector { links: links_tx, clock }, view, faults, modbus })
}
