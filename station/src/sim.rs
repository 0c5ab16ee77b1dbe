//! `--sim`: the robot-stub plant in this process. The station still reaches it through
//! encoded frames over an in-memory byte pipe — the same codec and link code as a real
//! tether — and both sides run on one shared [`Clock`].

use crate::link::Connector;
use futures::future::BoxFuture;
use protocol::transport::{self, BoxedStream};
use robot_stub::clock::Clock;
use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::server::{self, RobotView};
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
}

impl Connector for SimConnector {
    fn connect(&self) -> BoxFuture<'_, io::Result<BoxedStream>> {
        Box::pin(async move {
            let (station_end, robot_end) = transport::memory_pair(PIPE_BUFFER);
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

/// Start the embedded robot on `tracker`; returns the connector and the robot's view.
pub fn start(
    cfg: FirmwareConfig,
    clock: Clock,
    tracker: &TaskTracker,
    shutdown: CancellationToken,
) -> (SimConnector, watch::Receiver<RobotView>) {
    let (links_tx, links_rx) = mpsc::channel(2);
    let (view_tx, view) = watch::channel(RobotView::default());
    tracker.spawn(server::run(server::Robot::new(Firmware::new(cfg)), clock, links_rx, view_tx, shutdown));
    (SimConnector { links: links_tx }, view)
}
