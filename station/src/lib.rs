//! The surface control station. `main` parses [`Config`] and calls [`run`]; everything else is
//! a library so tests run the whole station in-process.
//!
//! - [`link`]: the one task that owns the transport to the robot.
//! - [`sim`]: the embedded simulator for `--sim` (the real codec over an in-memory pipe).
//! - [`http`]: the REST API and the dashboard.
#![warn(missing_docs)]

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
pub mod logging;
pub mod mqtt;
mod opening;
pub mod sim;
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

/// The tasks the station cannot run without (the link, the winch, the control loop, the
/// simulator, the HTTP server, the recorder's writer, MQTT): the first that ends while the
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
    /// Bind the HTTP listener and start every task. They stop when `shutdown` is cancelled.
    pub async fn start(config: Config, shutdown: CancellationToken) -> anyhow::Result<Station> {
        // The whole configuration is checked before anything is made (the data directory, the
        // database, the operator token): a bad one changes nothing on disk and prints no token.
        if config.sim == config.link.is_some() {
            anyhow::bail!("give exactly one of --sim or --link");
        }
        if config.sim_profile.is_some() && !config.sim {
            anyhow::bail!("--sim-profile is the embedded simulator's: give it with --sim");
        }
        let load = |p: &Option<std::path::PathBuf>| -> anyhow::Result<Profile> {
            Ok(match p {
                Some(path) => Profile::load(path)?,
                None => Profile::level(),
            })
        };
        let planned = load(&config.profile)?;
        let sim_truth = match &config.sim_profile {
            Some(_) => load(&config.sim_profile)?,
            None => planned.clone(),
        };
        let mission_steps = match &config.mission {
            Some(path) => {
                let text =
                    std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
                // The API's vocabulary and the API's limits: nothing out of range reaches the robot.
                let steps: Vec<http::ApiStep> =
                    serde_json::from_str(&text).with_context(|| format!("--mission {}", path.display()))?;
                let steps = http::validate_steps(&steps, planned.length_m())
                    .map_err(|e| anyhow::anyhow!("--mission {}: {e}", path.display()))?;
                Some(steps)
            }
            None => None,
        };
        let tokens = match &config.tokens_spec()? {
            Some(spec) => http::auth::Tokens::parse(spec).map_err(|e| anyhow::anyhow!("--tokens: {e}"))?,
            None => http::auth::Tokens::default(),
        };
        config.check_database_url()?;
        let mqtt_addr = config.mqtt_addr()?;
        let (mqtt_password, mqtt_ca) = config.mqtt_secrets()?;
        if mqtt_addr.as_ref().is_some_and(|a| a.tls) {
            // rustls's process provider, once: ring (aws-lc-rs, which rustls prefers for its
            // post-quantum key exchange, is a C and cmake build this project does without).
            #[allow(deprecated)]
            let _ = rustls::crypto::ring::default_provider().install_default();
        }
        if config.database_url.is_some() && config.station_id == store::DEFAULT_STATION {
            anyhow::bail!(
                "--database-url: a shared database needs this station's own --station-id (station_id in its \
                 configuration); the default `{}` is every packaged station's, and their runs would merge",
                store::DEFAULT_STATION
            );
        }
        std::fs::create_dir_all(&config.data_dir)
            .with_context(|| format!("creating data directory {}", config.data_dir.display()))?;
        // The embedded simulator runs on a virtual clock that waits for whoever is late (the
        // robot's tick, the link, the control loop, the winch, bytes in the pipe), so that any
        // speedup slows down on a loaded machine instead of losing the link (the clock crate).
        let clock = if config.sim { Clock::paced(config.speedup) } else { Clock::new(config.speedup) };
        let tracker = TaskTracker::new();
        let vital = Vital::default();
        // The control task stops first (robot stopped, winch held, run `stopped`, recording
        // finished) and then cancels `after`, on which the link, the winch and the simulator
        // stop: a clean shutdown is never seen as a link loss.
        let after = CancellationToken::new();
        // On the paced clock, the evidence that the station runs (a stretch without it is time
        // the station was not scheduled, which its clock's waits do not count against it).
        tracker.spawn({
            let (after, shutdown) = (after.clone(), shutdown.clone());
            async move {
                tokio::select! {
                    _ = after.cancelled() => {}
                    _ = shutdown.cancelled() => {}
                    _ = clock.pulse() => {}
                }
            }
        });

        // What can be wrong on the command line is found before the robot is touched: the
        // tokens, the HTTP port (a busy one fails here, not after the link's handshake).
        let listener = tokio::net::TcpListener::bind(config.http)
            .await
            .with_context(|| format!("binding HTTP on {}", config.http))?;
        let http_addr = listener.local_addr()?;
        let mut sim_token = None;
        let tokens = std::sync::Arc::new(if tokens.is_empty() && config.sim {
            let mut t = tokens;
            let secret = make_operator_token(&config.data_dir)?;
            sim_token = Some(secret.clone());
            t.add("sim-operator", http::auth::Role::Operator, &secret);
            t
        } else {
            if tokens.is_empty() {
                tracing::warn!("no API tokens configured: every protected route answers 401");
            }
            tokens
        });
        // The records first: the link's handshake arms the robot's watchdog, and from then on
        // the control loop must be there to send heartbeats.
        let (recording, planned_pipeline) =
            opening::open_records(&config, &planned, clock, &tracker, &shutdown).await?;
        let (store, timeline) = (recording.store.clone(), recording.timeline);
        let recorder = recording.recorder.clone();
        let boot_mission = match (mission_steps, &recording.resumed) {
            (Some(steps), None) => Some(steps),
            (Some(_), Some((id, _))) => {
                tracing::warn!("not starting --mission: run {id} was interrupted and waits to be resumed");
                None
            }
            (None, _) => None,
        };
        let (connector, sim, sim_faults, winch_addr): (Box<dyn link::Connector>, _, _, _) =
            match (&config.link, config.sim) {
                (Some(addr), false) => (Box::new(addr.clone()), None, None, config.winch.clone()),
                (None, true) => {
                    let truth = sim_truth;
                    let fw = sim::FirmwareConfig {
                        telemetry_rate_hz: config.sim_telemetry_hz,
                        ..Default::default()
                    };
                    let s = sim::start(fw, truth, clock, &tracker, after.clone()).await?;
                    (
                        Box::new(s.connector),
                        Some(s.view),
                        Some(s.faults),
                        Some(winch::WinchAddr::Tcp(s.modbus)),
                    )
                }
                _ => anyhow::bail!("give exactly one of --sim or --link"),
            };
        let winch: Option<Box<dyn winch::WinchDriver>> = match &winch_addr {
            None => None,
            Some(a) => match winch::ModbusWinch::connect(a).await {
                Ok(w) => Some(Box::new(w.on_clock(clock))),
                Err(e) => {
                    tracing::error!("winch drive at {a} not reachable: {e}; running without winch control");
                    None
                }
            },
        };
        let winch = winch.map(|driver| {
            let (handle, task) = winch::start(driver, clock, control_task::PERIOD, after.clone());
            vital.spawn(&tracker, "winch", &after, &shutdown, task);
            handle
        });
        let heartbeat = Duration::from_millis(config.heartbeat_ms);
        let link_cfg = link::LinkConfig {
            heartbeat,
            timeout: Duration::from_millis(config.link_timeout_ms),
            external_heartbeat: true,
            ..Default::default()
        };
        let (link, link_task) = link::start(connector, link_cfg, clock, after.clone());
        vital.spawn(&tracker, "link", &after, &shutdown, link_task);

        // The drive's timeouts and reconnects are wall time: its silence is judged in wall time.
        let control_cfg = control::ControlConfig {
            winch_stale_s: control::ControlConfig::default().winch_stale_s * config.speedup.max(1.0),
            winch_expected: winch_addr.is_some(),
            ..Default::default()
        };
        let planning =
            std::sync::Arc::new(http::Planning { params: Params::default(), control: control_cfg.clone() });
        let core = control::Core::new(control_cfg, Params::default(), planned);
        let (control, control_task) = control_task::start(
            core,
            link.clone(),
            winch,
            recording,
            clock,
            control_task::ControlTiming { heartbeat },
            shutdown.clone(),
            after.clone(),
        );
        vital.spawn(&tracker, "control", &shutdown, &shutdown, control_task);
        if let Some(steps) = boot_mission {
            // Started once the link is up (a start needs it, as a resume does).
            let (control, store, stop) = (control.clone(), store.clone(), shutdown.clone());
            tracker.spawn(async move {
                let mut snap = control.snapshot.clone();
                let up = async {
                    while !snap.borrow_and_update().link_up {
                        if snap.changed().await.is_err() {
                            return false;
                        }
                    }
                    true
                };
                let up = tokio::select! { up = up => up, _ = stop.cancelled() => false };
                if !up {
                    return;
                }
                let detail = serde_json::to_string(&steps).unwrap_or_default();
                let outcome = control.command(control::Operator::StartMission(steps)).await;
                store.record(store::Record::Audit(store::AuditRow {
                    at_ms: timeline.now_ms(),
                    who: "boot (--mission)".into(),
                    action: "start_mission".into(),
                    detail,
                    result: match &outcome {
                        control_task::OpOutcome::Done => "accepted".into(),
                        other => format!("refused: {other}"),
                    },
                }));
            });
        }

        // The SCADA bridge: publishes, never listens.
        let mqtt = mqtt_addr.map(|addr| {
            let cfg = mqtt::MqttConfig {
                addr,
                station_id: config.station_id.clone(),
                prefix: config.mqtt_prefix.clone(),
                state_hz: config.mqtt_state_hz,
                password: mqtt_password.clone(),
                ca_pem: mqtt_ca.clone(),
            };
            let (stats, task) = mqtt::start(cfg, link.clone(), control.clone(), timeline, shutdown.clone());
            vital.spawn(&tracker, "mqtt", &shutdown, &shutdown, task);
            stats
        });
        let http_metrics: std::sync::Arc<http::HttpMetrics> = Default::default();
        let conn_stats = http_metrics.connections.clone();
        let state = http::AppState {
            link: link.clone(),
            control: control.clone(),
            tokens,
            lease: Default::default(),
            store: Some(store.clone()),
            timeline,
            shutdown: shutdown.clone(),
            clock,
            http: http_metrics.clone(),
            recorder: Some(recorder),
            planning,
            mqtt,
        };
        let limits = http::HttpLimits {
            requests_per_s: config.http_rate,
            burst: config.http_rate.saturating_mul(2),
            cors_origins: config.cors_origins.clone(),
            ..Default::default()
        };
        let app = http::app(state, &limits);
        let router = app.clone();
        let stop = shutdown.clone();
        let conns = tracker.clone();
        let serve = http::serve::serve(listener, app, conn_stats, stop, conns, limit_send_buffer);
        vital.spawn(&tracker, "http", &shutdown, &shutdown, serve);
        tracker.close();
        Ok(Station {
            http_addr,
            link,
            sim,
            sim_faults,
            control,
            tracker,
            router,
            planned_pipeline,
            sim_token,
            vital,
        })
    }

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
