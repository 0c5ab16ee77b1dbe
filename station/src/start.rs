//! [`Station::start`]: the configuration checked before anything is made, then every task
//! started in order (the records, the simulator or the link, the winch task, the link, the
//! control task, a mission given at boot, MQTT, HTTP).

use super::*;

/// The configuration, checked and read (files included) before anything is made: a bad one
/// changes nothing on disk and prints no token.
struct Checked {
    /// The planned profile.
    planned: Profile,
    /// The embedded simulator's world (the planned profile unless `--sim-profile`).
    sim_truth: Profile,
    /// A mission to start at boot (`--mission`).
    mission: Option<Vec<control::mission::Step>>,
    tokens: http::auth::Tokens,
    mqtt: Option<mqtt::MqttConfig>,
}

fn check(config: &Config) -> anyhow::Result<Checked> {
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
    let mission = match &config.mission {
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
    config.jet.head().map_err(|e| anyhow::anyhow!("--{}", e.to_string().replace('_', "-")))?;
    let (password, ca_pem) = config.mqtt_secrets()?;
    let mqtt = config.mqtt_addr()?.map(|addr| mqtt::MqttConfig {
        addr,
        station_id: config.station_id.clone(),
        prefix: config.mqtt_prefix.clone(),
        state_hz: config.mqtt_state_hz,
        password,
        ca_pem,
    });
    if mqtt.as_ref().is_some_and(|m| m.addr.tls) {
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
    Ok(Checked { planned, sim_truth, mission, tokens, mqtt })
}

/// What every task is started with.
struct Tasks {
    clock: Clock,
    tracker: TaskTracker,
    vital: Vital,
    /// The station stops.
    shutdown: CancellationToken,
    /// The control task has stopped (robot stopped, winch held, run `stopped`, recording
    /// finished): the link, the winch and the simulator stop on it, so a clean shutdown is
    /// never seen as a link loss.
    after: CancellationToken,
}

impl Tasks {
    /// The station's clock (paced in `--sim`), tracker and tokens. The embedded simulator runs
    /// on a virtual clock that waits for whoever is late (the robot's tick, the link, the
    /// control loop, the winch, bytes in the pipe), so that any speedup slows down on a loaded
    /// machine instead of losing the link (the clock crate).
    fn new(config: &Config, shutdown: &CancellationToken) -> Tasks {
        let clock = if config.sim { Clock::paced(config.speedup) } else { Clock::new(config.speedup) };
        let t = Tasks {
            clock,
            tracker: TaskTracker::new(),
            vital: Vital::default(),
            shutdown: shutdown.clone(),
            after: CancellationToken::new(),
        };
        // On the paced clock, the evidence that the station runs (a stretch without it is time
        // the station was not scheduled, which its clock's waits do not count against it).
        t.tracker.spawn({
            let (after, shutdown) = (t.after.clone(), shutdown.clone());
            async move {
                tokio::select! {
                    _ = after.cancelled() => {}
                    _ = shutdown.cancelled() => {}
                    _ = clock.pulse() => {}
                }
            }
        });
        t
    }
}

/// The robot's side: the embedded simulator (with its winch drive) or the link's address.
struct Robot {
    connector: Box<dyn link::Connector>,
    sim: Option<tokio::sync::watch::Receiver<sim::RobotView>>,
    sim_faults: Option<sim::FaultHandle>,
    winch_addr: Option<winch::WinchAddr>,
}

async fn robot(config: &Config, truth: Profile, t: &Tasks) -> anyhow::Result<Robot> {
    Ok(match (&config.link, config.sim) {
        (Some(addr), false) => Robot {
            connector: Box::new(addr.clone()),
            sim: None,
            sim_faults: None,
            winch_addr: config.winch.clone(),
        },
        (None, true) => {
            let fw = sim::FirmwareConfig { telemetry_rate_hz: config.sim_telemetry_hz, ..Default::default() };
            let s = sim::start(fw, truth, t.clock, &t.tracker, t.after.clone()).await?;
            Robot {
                connector: Box::new(s.connector),
                sim: Some(s.view),
                sim_faults: Some(s.faults),
                winch_addr: Some(winch::WinchAddr::Tcp(s.modbus)),
            }
        }
        _ => anyhow::bail!("give exactly one of --sim or --link"),
    })
}

/// The winch task, if its drive answers (else the station runs without winch control).
async fn winch_task(addr: Option<&winch::WinchAddr>, t: &Tasks) -> Option<winch::WinchHandle> {
    let addr = addr?;
    let driver: Box<dyn winch::WinchDriver> = match winch::ModbusWinch::connect(addr).await {
        Ok(w) => Box::new(w.on_clock(t.clock)),
        Err(e) => {
            tracing::error!("winch drive at {addr} not reachable: {e}; running without winch control");
            return None;
        }
    };
    let (handle, task) = winch::start(driver, t.clock, control_task::PERIOD, t.after.clone());
    t.vital.spawn(&t.tracker, "winch", &t.after, &t.shutdown, task);
    Some(handle)
}

/// The tokens: the configured ones, or with `--sim` and none configured an operator token
/// made (or kept) for the console.
fn tokens_for(
    config: &Config,
    tokens: http::auth::Tokens,
) -> anyhow::Result<(http::auth::Tokens, Option<String>)> {
    if tokens.is_empty() && config.sim {
        let mut t = tokens;
        let secret = make_operator_token(&config.data_dir)?;
        t.add("sim-operator", http::auth::Role::Operator, &secret);
        return Ok((t, Some(secret)));
    }
    if tokens.is_empty() {
        tracing::warn!("no API tokens configured: every protected route answers 401");
    }
    Ok((tokens, None))
}

/// A `--mission` to start at boot, unless a run was interrupted and waits to be resumed.
fn boot_steps(
    steps: Option<Vec<control::mission::Step>>,
    recording: &control_task::Recording,
) -> Option<Vec<control::mission::Step>> {
    match (steps, &recording.resumed) {
        (Some(_), Some((id, _))) => {
            tracing::warn!("not starting --mission: run {id} was interrupted and waits to be resumed");
            None
        }
        (steps, _) => steps,
    }
}

/// The Foxglove live server of `--foxglove`, bound now (a busy port fails the start, before
/// the robot is touched), its hub and its connections vital tasks.
async fn live_server(config: &Config, t: &Tasks) -> anyhow::Result<Option<live::Live>> {
    let Some(addr) = config.live.foxglove else { return Ok(None) };
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("--foxglove: binding {addr} for the Foxglove live server"))?;
    let bound = listener.local_addr()?;
    let (live, hub) = live::start(t.shutdown.clone());
    t.vital.spawn(&t.tracker, "foxglove hub", &t.shutdown, &t.shutdown, hub);
    let session =
        format!("{}", std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH)?.as_millis());
    let router = live::router(live.clone(), &config.station_id, session, t.shutdown.clone());
    let serve = http::serve::serve(
        listener,
        router,
        Default::default(),
        t.shutdown.clone(),
        t.tracker.clone(),
        limit_send_buffer,
    );
    t.vital.spawn(&t.tracker, "foxglove", &t.shutdown, &t.shutdown, serve);
    // (Read by the tests and by a user: where to point the Foxglove app.)
    println!("Foxglove live at ws://{bound} (Foxglove app: Open connection, Foxglove WebSocket)");
    if !bound.ip().is_loopback() {
        tracing::warn!(
            "--foxglove {bound}: the live server takes no token, and every channel (the tether's frames, the \
             operators' observations) can be read by anyone who reaches this address; on an untrusted network \
             bind loopback and forward the port (ssh -L)"
        );
    }
    Ok(Some(live))
}

/// The MQTT bridge, as a vital task; its counters.
fn mqtt_task(
    cfg: mqtt::MqttConfig,
    link: &link::LinkHandle,
    control: &control_task::ControlHandle,
    timeline: ids::Timeline,
    t: &Tasks,
) -> std::sync::Arc<mqtt::MqttStats> {
    let (stats, task) = mqtt::start(cfg, link.clone(), control.clone(), timeline, t.shutdown.clone());
    t.vital.spawn(&t.tracker, "mqtt", &t.shutdown, &t.shutdown, task);
    stats
}

/// A mission given at boot, started once the link is up (a start needs it, as a resume does)
/// and audited as the boot's.
fn boot_mission(
    steps: Vec<control::mission::Step>,
    control: &control_task::ControlHandle,
    store: &store::Store,
    timeline: ids::Timeline,
    t: &Tasks,
) {
    let (control, store, stop) = (control.clone(), store.clone(), t.shutdown.clone());
    t.tracker.spawn(async move {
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
        let detail = store::stored::steps_json(&steps);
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

/// The link task (heartbeats on the control loop's request), as a vital task stopped after
/// the control task; its handle.
fn link_task(
    config: &Config,
    connector: Box<dyn link::Connector>,
    heartbeat: Duration,
    t: &Tasks,
) -> link::LinkHandle {
    let cfg = link::LinkConfig {
        heartbeat,
        timeout: Duration::from_millis(config.link_timeout_ms),
        external_heartbeat: true,
        ..Default::default()
    };
    let (link, task) = link::start(connector, cfg, t.clock, t.after.clone());
    t.vital.spawn(&t.tracker, "link", &t.after, &t.shutdown, task);
    link
}

/// The control core, and what the dry runs plan with (the same configuration). The drive's
/// timeouts and reconnects are wall time: its silence is judged in wall time.
fn core_of(
    config: &Config,
    winch_expected: bool,
    planned: Profile,
) -> (std::sync::Arc<http::Planning>, control::Core) {
    let control_cfg = control::ControlConfig {
        winch_stale_s: control::ControlConfig::default().winch_stale_s * config.speedup.max(1.0),
        winch_expected,
        ..Default::default()
    };
    let jet = config.jet.head().unwrap_or_default(); // checked at the start
    let planning =
        std::sync::Arc::new(http::Planning { params: Params::default(), control: control_cfg.clone(), jet });
    (planning, control::Core::new(control_cfg, Params::default(), planned))
}

/// The HTTP server (the API and the console) on `listener`, as a vital task; its router.
fn serve_http(
    config: &Config,
    listener: tokio::net::TcpListener,
    state: http::AppState,
    conn_stats: std::sync::Arc<http::serve::ConnStats>,
    t: &Tasks,
) -> axum::Router {
    let limits = http::HttpLimits {
        requests_per_s: config.http_rate,
        burst: config.http_rate.saturating_mul(2),
        cors_origins: config.cors_origins.clone(),
        ..Default::default()
    };
    let router = http::app(state, &limits);
    let serve = http::serve::serve(
        listener,
        router.clone(),
        conn_stats,
        t.shutdown.clone(),
        t.tracker.clone(),
        limit_send_buffer,
    );
    t.vital.spawn(&t.tracker, "http", &t.shutdown, &t.shutdown, serve);
    router
}

impl Station {
    /// Bind the HTTP listener and start every task. They stop when `shutdown` is cancelled.
    pub async fn start(config: Config, shutdown: CancellationToken) -> anyhow::Result<Station> {
        let checked = check(&config)?;
        let data = &config.data_dir;
        std::fs::create_dir_all(data)
            .with_context(|| format!("creating data directory {}", data.display()))?;
        let t = Tasks::new(&config, &shutdown);
        let clock = t.clock;
        // What can be wrong on the command line is found before the robot is touched: the
        // HTTP port (a busy one fails here, not after the link's handshake).
        let listener = tokio::net::TcpListener::bind(config.http)
            .await
            .with_context(|| format!("binding HTTP on {}", config.http))?;
        let http_addr = listener.local_addr()?;
        let live = live_server(&config, &t).await?;
        let (tokens, sim_token) = tokens_for(&config, checked.tokens)?;
        // The records first: the link's handshake arms the robot's watchdog, and from then on
        // the control loop must be there to send heartbeats.
        let (mut recording, planned_pipeline) =
            opening::open_records(&config, &checked.planned, clock, &t.tracker, &shutdown).await?;
        recording.live = live.clone();
        let (store, timeline, recorder) =
            (recording.store.clone(), recording.timeline, recording.recorder.clone());
        let boot = boot_steps(checked.mission, &recording);
        let robot = robot(&config, checked.sim_truth, &t).await?;
        let winch = winch_task(robot.winch_addr.as_ref(), &t).await;
        let heartbeat = Duration::from_millis(config.heartbeat_ms);
        let link = link_task(&config, robot.connector, heartbeat, &t);
        let (planning, core) = core_of(&config, robot.winch_addr.is_some(), checked.planned);
        let timing = control_task::ControlTiming { heartbeat };
        let (control, control_task) = control_task::start(
            core,
            link.clone(),
            winch,
            recording,
            clock,
            timing,
            shutdown.clone(),
            t.after.clone(),
        );
        t.vital.spawn(&t.tracker, "control", &shutdown, &shutdown, control_task);
        if let Some(steps) = boot {
            boot_mission(steps, &control, &store, timeline, &t);
        }
        // The SCADA bridge: publishes, never listens.
        let mqtt = checked.mqtt.map(|cfg| mqtt_task(cfg, &link, &control, timeline, &t));
        let http_metrics: std::sync::Arc<http::HttpMetrics> = Default::default();
        let conn_stats = http_metrics.connections.clone();
        let state = http::AppState {
            link: link.clone(),
            control: control.clone(),
            tokens: std::sync::Arc::new(tokens),
            lease: Default::default(),
            store: Some(store),
            timeline,
            shutdown: shutdown.clone(),
            clock,
            http: http_metrics,
            recorder: Some(recorder),
            planning,
            mqtt,
            http_addr,
            live: live.map(|l| l.stats),
            ws: Default::default(),
        };
        let router = serve_http(&config, listener, state, conn_stats, &t);
        t.tracker.close();
        let (tracker, vital) = (t.tracker, t.vital);
        Ok(Station {
            http_addr,
            link,
            sim: robot.sim,
            sim_faults: robot.sim_faults,
            control,
            tracker,
            router,
            planned_pipeline,
            sim_token,
            vital,
        })
    }
}
