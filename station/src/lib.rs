//! The surface control station. `main` parses [`Config`] and runs a subcommand or
//! [`Station::start`] and [`Station::wait`]; everything else is a library so tests run the
//! whole station in-process.
//!
//! - [`link`]: the one task that owns the transport to the robot.
//! - [`sim`]: the embedded simulator for `--sim` (the real codec over an in-memory pipe).
//! - [`http`]: the REST API and the dashboard.
#![warn(missing_docs)]

pub mod cli;
pub mod config;
pub mod conformance;
/// The control core and the command table: the `control` crate (sans-IO), under the paths
/// the station has always used.
pub use ::control;
pub use ::control::commands;
pub mod control_task;
pub mod http;
pub mod ids;
pub mod link;
pub mod live;
pub mod logging;
pub mod mqtt;
mod opening;
pub mod recorder;
pub mod sim;
mod start;
pub mod store;
pub mod views;
pub mod winch;

pub use config::Config;

use anyhow::Context;
use clock::Clock;
use domain::model::Params;
use domain::profile::Profile;
use std::net::SocketAddr;
use std::time::Duration;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// A started station.
pub struct Station {
    /// Where the HTTP API listens (the real port when 0 was asked for).
    pub http_addr: SocketAddr,
    /// The link's published state.
    pub link: link::LinkHandle,
    /// The embedded robot's ground truth, in `--sim`.
    pub sim: Option<tokio::sync::watch::Receiver<sim::RobotView>>,
    /// The embedded robot's fault injector, in `--sim`.
    pub sim_faults: Option<sim::FaultHandle>,
    /// The control task.
    pub control: control_task::ControlHandle,
    /// Every task of the station.
    tracker: TaskTracker,
    /// The HTTP application (the same state as the listener's), for in-process requests.
    pub router: axum::Router,
    /// The stored pipeline of the planned profile (none when the shared database was
    /// unreachable at the start: it is stored once the database answers).
    pub planned_pipeline: Option<ids::PipelineId>,
    /// The operator token `--sim` made or kept (none when tokens are configured).
    pub sim_token: Option<String>,
    /// Why the station stopped on its own, if it did.
    vital: Vital,
}

/// The tasks the station cannot run without (the link, the winch, the control loop, the HTTP
/// server, MQTT): the first that ends while the
/// station was not asked to stop (a panic, or a return) is named here and stops the station
/// cleanly, as a SIGTERM would; [`Station::wait`] then answers the error, and `main` exits
/// non-zero so that a supervisor (systemd) restarts it. Never a half-alive station.
#[derive(Clone, Default)]
pub struct Vital(std::sync::Arc<std::sync::Mutex<Option<String>>>);

impl Vital {
    /// Run `task` as a task of `tracker` that stops the station by `shutdown` if it ends before
    /// `ends` (the token it is meant to end on) is cancelled.
    pub fn spawn<F>(
        &self,
        tracker: &TaskTracker,
        name: &'static str,
        ends: &CancellationToken,
        shutdown: &CancellationToken,
        task: F,
    ) where
        F: std::future::Future<Output = ()> + Send + 'static,
    {
        let inner = tokio::spawn(task);
        let (me, ends, stop) = (self.clone(), ends.clone(), shutdown.clone());
        tracker.spawn(async move {
            let why = match inner.await {
                Ok(()) if ends.is_cancelled() => return,
                Ok(()) => format!("the {name} task ended while the station ran"),
                Err(e) => match e.try_into_panic() {
                    Ok(p) => {
                        let said = p
                            .downcast_ref::<&str>()
                            .map(|s| (*s).to_owned())
                            .or_else(|| p.downcast_ref::<String>().cloned())
                            .unwrap_or_else(|| "no message".into());
                        format!("the {name} task failed: {said}")
                    }
                    Err(_) => format!("the {name} task was cancelled"),
                },
            };
            tracing::error!("{why}: stopping the station (robot stopped, winch locked, records closed)");
            me.0.lock().unwrap_or_else(std::sync::PoisonError::into_inner).get_or_insert(why);
            stop.cancel();
        });
    }

    /// The first vital task's end, if one ended on its own.
    pub fn failure(&self) -> Option<String> {
        self.0.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone()
    }
}

impl Station {
    /// Wait until every task has stopped (after `shutdown` was cancelled).
    pub async fn join(self) {
        // Drop every handle first: the router holds the store, whose writer ends only when
        // the last sender is gone.
        let tracker = self.tracker.clone();
        drop(self);
        tracker.wait().await;
    }

    /// Wait until every task has stopped; an error names the vital task whose end stopped the
    /// station on its own.
    pub async fn wait(self) -> anyhow::Result<()> {
        let vital = self.vital.clone();
        self.join().await;
        match vital.failure() {
            None => Ok(()),
            Some(why) => Err(anyhow::anyhow!("{why}")),
        }
    }

    /// The vital task whose end is stopping the station, if one ended on its own.
    pub fn failure(&self) -> Option<String> {
        self.vital.failure()
    }
}

/// A modest kernel send buffer per HTTP connection (64 KiB): a WebSocket client that stops
/// reading then backs up into its own task within a second, where it is noticed and told,
/// instead of megabytes silently queueing in the kernel.
fn limit_send_buffer(tcp: &mut tokio::net::TcpStream) {
    if let Err(e) = socket2::SockRef::from(&*tcp).set_send_buffer_size(64 * 1024) {
        tracing::debug!("cannot set the send buffer: {e}");
    }
    let _ = tcp.set_nodelay(true);
}

/// The operator token of `--sim`: the one in DATA_DIR/operator.token if a previous run left a
/// well-formed one there (so a bookmarked `#token=` survives a restart), else a fresh one
/// written there (0600). Printed either way.
fn make_operator_token(dir: &std::path::Path) -> anyhow::Result<String> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let path = dir.join("operator.token");
    if let Ok(kept) = std::fs::read_to_string(&path) {
        let kept = kept.trim();
        if kept.len() == 48 && kept.bytes().all(|b| b.is_ascii_hexdigit()) {
            logging::say(&format!("operator token (kept in {}): {kept}", path.display()));
            return Ok(kept.to_owned());
        }
        tracing::warn!("{} is not a token of this station; making a new one", path.display());
    }
    let mut bytes = [0u8; 24];
    getrandom::fill(&mut bytes).map_err(|e| anyhow::anyhow!("no randomness for a token: {e}"))?;
    let secret: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    let _ = std::fs::remove_file(&path);
    let mut f = std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(&path)?;
    writeln!(f, "{secret}")?;
    logging::say(&format!("operator token (also in {}): {secret}", path.display()));
    Ok(secret)
}

/// Run the station until `shutdown` is cancelled.
pub async fn run(config: Config, shutdown: CancellationToken) -> anyhow::Result<()> {
    let station = Station::start(config, shutdown).await?;
    station.wait().await
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A connector whose first connect panics, as a bug in the link task would.
    struct Panics;
    impl link::Connector for Panics {
        fn connect(
            &self,
        ) -> futures::future::BoxFuture<'_, std::io::Result<protocol::transport::BoxedStream>> {
            Box::pin(async { panic!("a bug in the link") })
        }
        fn describe(&self) -> String {
            "panics".into()
        }
    }

    #[tokio::test]
    async fn a_vital_task_that_dies_stops_the_station_and_is_named() {
        let (tracker, vital, shutdown) = (TaskTracker::new(), Vital::default(), CancellationToken::new());
        let after = CancellationToken::new();
        let (link, task) = link::start(Box::new(Panics), Default::default(), Clock::new(1.0), after.clone());
        vital.spawn(&tracker, "link", &after, &shutdown, task);
        // A task meant to end on `shutdown` that does so is no failure.
        let s2 = shutdown.clone();
        vital.spawn(&tracker, "quiet", &shutdown, &shutdown, async move { s2.cancelled().await });
        tokio::time::timeout(Duration::from_secs(5), shutdown.cancelled())
            .await
            .expect("the link's death stops the station");
        tracker.close();
        tokio::time::timeout(Duration::from_secs(5), tracker.wait()).await.unwrap();
        let why = vital.failure().expect("named");
        assert!(why.contains("the link task failed: a bug in the link"), "{why}");
        // The link whose task is gone is not shown up (nor connecting).
        let st = link.status.borrow().clone();
        assert_eq!(st.state, link::LinkState::Down);
        assert_eq!(st.last_error.as_deref(), Some("the link task failed"));
    }

    #[tokio::test]
    async fn a_vital_task_that_ends_as_meant_is_no_failure() {
        let (tracker, vital, shutdown) = (TaskTracker::new(), Vital::default(), CancellationToken::new());
        let s2 = shutdown.clone();
        vital.spawn(&tracker, "quiet", &shutdown, &shutdown, async move { s2.cancelled().await });
        shutdown.cancel();
        tracker.close();
        tokio::time::timeout(Duration::from_secs(5), tracker.wait()).await.unwrap();
        assert_eq!(vital.failure(), None);
    }
}
