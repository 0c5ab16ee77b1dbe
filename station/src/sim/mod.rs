//! The one door of the simulator (`robot-stub`) into the station: the embedded robot of
//! `--sim` and the lockstep harness ([`lockstep`]). No other station module names
//! `robot_stub` (`scripts/check-layers` enforces it).
//!
//! `--sim` runs the robot-stub plant in this process. The station still reaches it through
//! encoded frames over an in-memory byte pipe — the same codec and link code as a real
//! tether — and both sides run on one shared [`Clock`].

pub mod coverage_plan;
pub mod dryrun;
pub mod lockstep;

use crate::link::Connector;
use clock::Clock;
use futures::future::BoxFuture;
use protocol::transport::BoxedStream;
use robot_stub::firmware::Firmware;
use robot_stub::server;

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

impl Connector for SimConnector {
    fn connect(&self) -> BoxFuture<'_, io::Result<BoxedStream>> {
        Box::pin(async move {
            let (station_end, robot_end) = clock::paced_pipe::pair(self.clock, PIPE_BUFFER);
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
