//! The bridge's tasks: the connection (kept, reconnected, a poisoned session dropped) and
//! the publisher (state at its rate, alarms and events through an outbox while the broker is
//! away, a goodbye at a stop).

use super::*;

pub(super) async fn run(
    cfg: MqttConfig,
    link: LinkHandle,
    control: ControlHandle,
    timeline: Timeline,
    shutdown: CancellationToken,
    stats: Arc<MqttStats>,
) {
    let (client, events) = AsyncClient::new(options(&cfg), QUEUE);
    let birth = json!({ "online": true, "station_id": cfg.station_id, "version": env!("CARGO_PKG_VERSION"),
        "state_hz": cfg.state_hz, "topics": ["state", "alarms", "events"] })
    .to_string();
    // The birth is owed on every connection until the queue takes it.
    let birth_owed = Arc::new(AtomicBool::new(false));
    let connection = Connection {
        events,
        client: client.clone(),
        stats: stats.clone(),
        birth_owed: birth_owed.clone(),
        birth: birth.clone(),
        status: cfg.topic("status"),
        stop: shutdown.clone(),
        addr: cfg.addr.clone(),
    };
    let mut connection = tokio::spawn(connection.run());
    let mut bridge = Bridge {
        outbox: std::collections::VecDeque::new(),
        client,
        stats,
        last_link: None,
        last_mission: None,
        last_run: *control.run.borrow(),
        ended_run: None,
        seq: 0,
    };
    let mut alarms = control.alarms.clone();
    let mut alarms_seen = alarms.borrow_and_update().total;
    let mut snapshot = control.snapshot.clone();
    let mut run_id = control.run.clone();
    run_id.borrow_and_update();
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / cfg.state_hz));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = tick.tick() => {
                if bridge.stats.connected.load(Ordering::Relaxed) {
                    bridge.state(&cfg, &link, &control, &timeline, &birth, &birth_owed);
                } else {
                    bridge.stats.state_skipped.fetch_add(1, Ordering::Relaxed);
                }
            }
            Ok(()) = alarms.changed() => {
                let log = alarms.borrow_and_update();
                let new: Vec<AlarmJson> = log.since(alarms_seen).map(AlarmJson::from).collect();
                alarms_seen = log.total;
                drop(log);
                let at_ms = timeline.now_ms();
                for a in new {
                    let msg = json!({ "station_id": cfg.station_id, "at_ms": at_ms, "alarm": a });
                    bridge.keep(&cfg.topic("alarms"), msg.to_string());
                }
            }
            Ok(()) = snapshot.changed() => {
                let (up, mission) = {
                    let s = snapshot.borrow_and_update();
                    (s.link_up, s.mission.as_ref().map(|m| m.state.name()))
                };
                let run = *run_id.borrow_and_update();
                bridge.events(&cfg, timeline.now_ms(), up, mission, run);
            }
        }
    }
    bridge.goodbye(&cfg);
    if tokio::time::timeout(Duration::from_secs(5), &mut connection).await.is_err() {
        tracing::warn!("MQTT: the broker did not take the goodbye within 5 s");
        connection.abort();
    }
    bridge.stats.connected.store(false, Ordering::Relaxed);
}

/// The client's options: the station's client id, credentials, TLS, a kept session and the
/// last will.
fn options(cfg: &MqttConfig) -> MqttOptions {
    let mut opts =
        MqttOptions::new(format!("ipcr-station-{}", cfg.station_id), &cfg.addr.host, cfg.addr.port);
    opts.set_keep_alive(Duration::from_secs(5));
    if let Some(user) = &cfg.addr.username {
        opts.set_credentials(user.clone(), cfg.password.clone().unwrap_or_default());
    }
    if cfg.addr.tls {
        let tls = match &cfg.ca_pem {
            Some(ca) => rumqttc::TlsConfiguration::Simple { ca: ca.clone(), alpn: None, client_auth: None },
            None => rumqttc::TlsConfiguration::default(),
        };
        opts.set_transport(rumqttc::Transport::tls_with_config(tls));
    }
    // A kept session: what was in flight when the connection broke is sent again after the
    // reconnect (a broker restarted without persistence loses it; the bridge cannot know).
    opts.set_clean_session(false);
    opts.set_last_will(LastWill::new(
        cfg.topic("status"),
        json!({ "online": false, "station_id": cfg.station_id, "reason": "connection_lost" }).to_string(),
        QoS::AtLeastOnce,
        true,
    ));
    opts
}

/// The connection: rumqttc reconnects when polled again after an error.
struct Connection {
    events: rumqttc::EventLoop,
    client: AsyncClient,
    stats: Arc<MqttStats>,
    birth_owed: Arc<AtomicBool>,
    birth: String,
    status: String,
    stop: CancellationToken,
    addr: MqttAddr,
}

impl Connection {
    async fn run(mut self) {
        let mut warned = false;
        loop {
            // Connected, `poll` is never cancelled (rumqttc does not say it is cancel-safe: a
            // packet half written at a stop is a malformed one, and the broker then publishes
            // the last will, "connection_lost", for a clean stop; seen on a loaded machine). At
            // a stop the goodbye and the DISCONNECT are queued, and the loop ends once the
            // DISCONNECT is out; `run` gives it 5 s. Not connected, there is nothing to lose.
            let ev = if self.stats.connected.load(Ordering::Relaxed) {
                self.events.poll().await
            } else {
                tokio::select! {
                    ev = self.events.poll() => ev,
                    _ = self.stop.cancelled() => return,
                }
            };
            match ev {
                Ok(Event::Outgoing(rumqttc::Outgoing::Disconnect)) => {
                    // Written; the broker closes the connection on it.
                    let _ = tokio::time::timeout(Duration::from_secs(1), self.events.poll()).await;
                    self.stats.connected.store(false, Ordering::Relaxed);
                    return;
                }
                Ok(Event::Incoming(Packet::ConnAck(_))) => {
                    self.connected();
                    warned = false;
                }
                Ok(_) => {}
                Err(_) if self.stop.is_cancelled() => {
                    self.stats.connected.store(false, Ordering::Relaxed);
                    return;
                }
                Err(rumqttc::ConnectionError::MqttState(rumqttc::StateError::Deserialization(
                    rumqttc::mqttbytes::Error::PayloadSizeLimitExceeded(n),
                ))) => self.poisoned(n),
                Err(e) => {
                    self.stats.connected.store(false, Ordering::Relaxed);
                    // Said once per outage, not at every retry.
                    if !warned {
                        tracing::warn!(
                            "MQTT: broker {} not reachable: {e}; retrying every second",
                            self.addr
                        );
                        warned = true;
                    }
                    tokio::select! {
                        _ = tokio::time::sleep(Duration::from_secs(1)) => {}
                        _ = self.stop.cancelled() => return,
                    }
                }
            }
        }
    }

    fn connected(&mut self) {
        // (A session started clean after a poisoned one is kept again from now.)
        self.events.mqtt_options.set_clean_session(false);
        self.stats.connected.store(true, Ordering::Relaxed);
        self.stats.connections.fetch_add(1, Ordering::Relaxed);
        tracing::info!("MQTT: connected to {}", self.addr);
        if self.client.try_publish(self.status.clone(), QoS::AtLeastOnce, true, self.birth.clone()).is_err() {
            // Tried again at the next state tick.
            self.birth_owed.store(true, Ordering::Relaxed);
        }
    }

    /// The bridge subscribes to nothing: a message queued for it is another client's doing
    /// under this station's client id. Reconnecting into the same session would read it again,
    /// for ever: it is dropped with the session.
    fn poisoned(&mut self, n: usize) {
        self.stats.connected.store(false, Ordering::Relaxed);
        self.stats.oversized_dropped.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(
            "MQTT: broker {} sent a queued message of {n} bytes to this station's session, which subscribes \
             to nothing (another client used its client id); dropping the session",
            self.addr
        );
        self.events.mqtt_options.set_clean_session(true);
    }
}

/// What the bridge publishes, and what it has seen.
struct Bridge {
    /// Alarms and events wait here while the broker is away, and go out once it has taken the
    /// connection: handed to the client before that, a new session's first ConnAck would
    /// discard them (seen: a `link_up` lost at start).
    outbox: std::collections::VecDeque<(String, String)>,
    client: AsyncClient,
    stats: Arc<MqttStats>,
    last_link: Option<bool>,
    last_mission: Option<&'static str>,
    last_run: Option<crate::ids::RunId>,
    ended_run: Option<crate::ids::RunId>,
    seq: u64,
}

impl Bridge {
    fn send(&self, topic: &str, qos: QoS, payload: String) {
        match self.client.try_publish(topic, qos, false, payload) {
            Ok(()) => self.stats.published.fetch_add(1, Ordering::Relaxed),
            Err(_) => self.stats.dropped.fetch_add(1, Ordering::Relaxed),
        };
    }

    /// An alarm or an event: out now if connected and nothing waits, else into the outbox (the
    /// oldest dropped, counted, beyond its bound).
    fn keep(&mut self, topic: &str, payload: String) {
        if self.stats.connected.load(Ordering::Relaxed) && self.outbox.is_empty() {
            self.send(topic, QoS::AtLeastOnce, payload);
            return;
        }
        if self.outbox.len() >= QUEUE {
            self.outbox.pop_front();
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
        self.outbox.push_back((topic.to_owned(), payload));
    }

    /// A state tick, connected: what waits first, an owed birth, then the state.
    fn state(
        &mut self,
        cfg: &MqttConfig,
        link: &LinkHandle,
        control: &ControlHandle,
        timeline: &Timeline,
        birth: &str,
        birth_owed: &AtomicBool,
    ) {
        while let Some((topic, payload)) = self.outbox.pop_front() {
            self.send(&topic, QoS::AtLeastOnce, payload);
        }
        if birth_owed.load(Ordering::Relaxed)
            && self.client.try_publish(cfg.topic("status"), QoS::AtLeastOnce, true, birth.to_owned()).is_ok()
        {
            birth_owed.store(false, Ordering::Relaxed);
        }
        self.seq += 1;
        let msg = state_message(cfg, link, control, timeline, self.seq);
        self.send(&cfg.topic("state"), QoS::AtMostOnce, msg.to_string());
    }

    /// The link's and the run's changes, as events.
    fn events(
        &mut self,
        cfg: &MqttConfig,
        at_ms: i64,
        up: bool,
        mission: Option<&'static str>,
        run: Option<crate::ids::RunId>,
    ) {
        let mut events = Vec::new();
        if self.last_link != Some(up) {
            if self.last_link.is_some() || up {
                events.push(json!({ "kind": if up { "link_up" } else { "link_down" } }));
            }
            self.last_link = Some(up);
        }
        if run != self.last_run {
            if let Some(id) = run {
                events.push(json!({ "kind": "run_started", "run_id": id }));
            }
            self.ended_run = self.last_run.or(self.ended_run);
            self.last_run = run;
        }
        if mission != self.last_mission {
            if let Some(state) = mission {
                // (An ended run is no longer the current one: it was the last.)
                events.push(json!({ "kind": format!("run_{state}"), "run_id": run.or(self.ended_run) }));
            }
            self.last_mission = mission;
        }
        for mut e in events {
            e["station_id"] = json!(cfg.station_id);
            e["at_ms"] = json!(at_ms);
            self.keep(&cfg.topic("events"), e.to_string());
        }
    }

    /// A clean stop says so (retained), then leaves; a broker away costs at most 5 s in `run`
    /// (a loaded machine's shutdown takes its time: a second was seen to be too short, and the
    /// broker then told the control room "connection_lost" for a clean stop). What waits in
    /// the outbox goes first; with the broker away it is lost, and counted.
    fn goodbye(&mut self, cfg: &MqttConfig) {
        if self.stats.connected.load(Ordering::Relaxed) {
            while let Some((topic, payload)) = self.outbox.pop_front() {
                self.send(&topic, QoS::AtLeastOnce, payload);
            }
        } else {
            self.stats.dropped.fetch_add(self.outbox.len() as u64, Ordering::Relaxed);
        }
        let bye = json!({ "online": false, "station_id": cfg.station_id, "reason": "stopped" }).to_string();
        let _ = self.client.try_publish(cfg.topic("status"), QoS::AtLeastOnce, true, bye);
        let _ = self.client.try_disconnect();
    }
}
