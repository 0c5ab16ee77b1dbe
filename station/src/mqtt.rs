//! The SCADA bridge: the station's state published over MQTT for a control room's historian,
//! and never a way in (the bridge subscribes to nothing; commands come only through the API,
//! its tokens and the control core).
//!
//! Topics, under `{prefix}/{station_id}/` (prefix `ipcr` by default), JSON payloads with the
//! unit in every field name (the API's views):
//! - `status`, retained, QoS 1: `{"online": true, …}` when the station connects (the birth);
//!   the broker publishes the retained last will `{"online": false, "reason":
//!   "connection_lost"}` when the station goes away without a word (killed, cable pulled);
//!   a clean stop publishes `{"online": false, "reason": "stopped"}` itself.
//! - `state`, QoS 0, at `--mqtt-state-hz`: link, robot telemetry, winch, traction and its
//!   margin, the run's progress, the active alarms.
//! - `alarms`, QoS 1: each alarm as it is raised, repeated or cleared.
//! - `events`, QoS 1: the link going up or down, a run starting, pausing or ending.
//!
//! Nothing waits on the broker: the control loop publishes to `watch` channels as it always
//! does, this task reads them. Messages that cannot be queued (the broker away for long) are
//! counted in `/metrics` (`station_mqtt_dropped_total`), never only logged. The `state` topic
//! is not queued while the broker is away (a stale state is worth nothing); alarms and events
//! are, up to [`QUEUE`] messages.

use crate::control_task::ControlHandle;
use crate::ids::Timeline;
use crate::link::{LinkHandle, LinkState};
use crate::views::{ActiveAlarmJson, AlarmJson, ControlJson, TelemetryJson, WinchJson};
use rumqttc::{AsyncClient, Event, LastWill, MqttOptions, Packet, QoS};
use serde_json::json;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// Messages queued for the broker at most (alarms and events while it is away).
pub const QUEUE: usize = 256;

/// A broker: `mqtt://[USER[:PASSWORD]@]HOST[:PORT]` (port 1883), `mqtts://…` (TLS, port
/// 8883), `HOST:PORT` or `HOST`. The password is never shown: not by `Display`, not by
/// `Debug`, not in a log line (give it in a file, `--mqtt-password-file`, rather than here).
#[derive(Clone, PartialEq, Eq)]
pub struct MqttAddr {
    /// Host name or address.
    pub host: String,
    /// TCP port.
    pub port: u16,
    /// TLS (`mqtts://`).
    pub tls: bool,
    /// The user name to connect as.
    pub username: Option<String>,
    /// The password from the URL.
    password: Option<String>,
}

impl MqttAddr {
    /// The password the URL gave.
    pub fn password(&self) -> Option<&str> {
        self.password.as_deref()
    }
}

impl std::fmt::Debug for MqttAddr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{self}{}", if self.password.is_some() { " (with a password)" } else { "" })
    }
}

impl std::str::FromStr for MqttAddr {
    type Err = String;
    fn from_str(s: &str) -> Result<MqttAddr, String> {
        // (An error names the host part only: the rest may hold a password.)
        let (tls, rest) = match s.split_once("://") {
            None => (false, s),
            Some(("mqtt", rest)) => (false, rest),
            Some(("mqtts", rest)) => (true, rest),
            Some((scheme, _)) => return Err(format!("mqtt: scheme {scheme}:// (give mqtt:// or mqtts://)")),
        };
        let (userinfo, hostport) = match rest.rsplit_once('@') {
            Some((u, h)) => (Some(u), h),
            None => (None, rest),
        };
        let (username, password) = match userinfo {
            None => (None, None),
            Some(u) => match u.split_once(':') {
                Some((user, pass)) => (Some(user.to_owned()), Some(pass.to_owned())),
                None => (Some(u.to_owned()), None),
            },
        };
        if username.as_deref() == Some("") {
            return Err(format!("mqtt broker {hostport}: an empty user name"));
        }
        let default_port = if tls { 8883 } else { 1883 };
        let (host, port) = match hostport.rsplit_once(':') {
            Some((h, p)) => (
                h,
                p.parse::<u16>()
                    .map_err(|_| format!("mqtt broker {hostport}: port {p:?} is not 1..=65535"))?,
            ),
            None => (hostport, default_port),
        };
        if host.is_empty() || port == 0 || host.contains('/') {
            return Err(format!("mqtt broker {hostport:?}: give mqtt://HOST:PORT or mqtts://HOST:PORT"));
        }
        Ok(MqttAddr { host: host.to_owned(), port, tls, username, password })
    }
}

impl std::fmt::Display for MqttAddr {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let scheme = if self.tls { "mqtts" } else { "mqtt" };
        match &self.username {
            Some(u) => write!(f, "{scheme}://{u}@{}:{}", self.host, self.port),
            None => write!(f, "{scheme}://{}:{}", self.host, self.port),
        }
    }
}

/// The bridge's settings.
#[derive(Debug, Clone)]
pub struct MqttConfig {
    /// The broker.
    pub addr: MqttAddr,
    /// This station's id (a topic level).
    pub station_id: String,
    /// The first topic level.
    pub prefix: String,
    /// `state` messages per second.
    pub state_hz: f64,
    /// The password (the URL's, or `--mqtt-password-file`'s).
    pub password: Option<String>,
    /// The CA certificates (PEM) a TLS broker's certificate must chain to; none: the
    /// system's roots.
    pub ca_pem: Option<Vec<u8>>,
}

impl MqttConfig {
    /// `{prefix}/{station_id}/{leaf}`.
    pub fn topic(&self, leaf: &str) -> String {
        format!("{}/{}/{leaf}", self.prefix, self.station_id)
    }
}

/// What the bridge did, for `/metrics`.
#[derive(Debug, Default)]
pub struct MqttStats {
    /// Connected to the broker now.
    pub connected: AtomicBool,
    /// Connections accepted by the broker (a reconnect counts again).
    pub connections: AtomicU64,
    /// Messages handed to the client.
    pub published: AtomicU64,
    /// Messages lost: the queue full while the broker was away.
    pub dropped: AtomicU64,
    /// `state` messages not sent because the broker was away.
    pub state_skipped: AtomicU64,
    /// Messages the broker sent beyond the size the bridge reads (the bridge subscribes to
    /// nothing: a session another client poisoned under its client id), dropped with the
    /// session, which starts clean.
    pub oversized_dropped: AtomicU64,
}

/// Start the bridge; it stops (saying so on `status`) when `shutdown` is cancelled.
pub fn start(
    cfg: MqttConfig,
    link: LinkHandle,
    control: ControlHandle,
    timeline: Timeline,
    shutdown: CancellationToken,
) -> (Arc<MqttStats>, impl std::future::Future<Output = ()> + Send + 'static) {
    let stats = Arc::new(MqttStats::default());
    let task = run(cfg, link, control, timeline, shutdown, stats.clone());
    (stats, task)
}

async fn run(
    cfg: MqttConfig,
    link: LinkHandle,
    control: ControlHandle,
    timeline: Timeline,
    shutdown: CancellationToken,
    stats: Arc<MqttStats>,
) {
    let status = cfg.topic("status");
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
        &status,
        json!({ "online": false, "station_id": cfg.station_id, "reason": "connection_lost" }).to_string(),
        QoS::AtLeastOnce,
        true,
    ));
    let (client, mut events) = AsyncClient::new(opts, QUEUE);
    let birth = json!({ "online": true, "station_id": cfg.station_id, "version": env!("CARGO_PKG_VERSION"),
        "state_hz": cfg.state_hz, "topics": ["state", "alarms", "events"] })
    .to_string();

    let birth_again = birth.clone();
    // The birth is owed on every connection until the queue takes it.
    let birth_owed = Arc::new(AtomicBool::new(false));
    // The connection: rumqttc reconnects when polled again after an error.
    let conn_stats = stats.clone();
    let owed = birth_owed.clone();
    let (conn_client, conn_stop, addr) = (client.clone(), shutdown.clone(), cfg.addr.clone());
    let connection = async move {
        let mut warned = false;
        loop {
            // Connected, `poll` is never cancelled (rumqttc does not say it is cancel-safe: a
            // packet half written at a stop is a malformed one, and the broker then publishes
            // the last will, "connection_lost", for a clean stop; seen on a loaded machine). At
            // a stop the goodbye and the DISCONNECT are queued, and the loop ends once the
            // DISCONNECT is out; `run` gives it 5 s. Not connected, there is nothing to lose.
            let ev = if conn_stats.connected.load(Ordering::Relaxed) {
                events.poll().await
            } else {
                tokio::select! {
                    ev = events.poll() => ev,
                    _ = conn_stop.cancelled() => return,
                }
            };
            match ev {
                Ok(Event::Outgoing(rumqttc::Outgoing::Disconnect)) => {
                    // Written; the broker closes the connection on it.
                    let _ = tokio::time::timeout(Duration::from_secs(1), events.poll()).await;
                    conn_stats.connected.store(false, Ordering::Relaxed);
                    return;
                }
                Ok(Event::Incoming(Packet::ConnAck(_))) => {
                    // (A session started clean after a poisoned one is kept again from now.)
                    events.mqtt_options.set_clean_session(false);
                    conn_stats.connected.store(true, Ordering::Relaxed);
                    conn_stats.connections.fetch_add(1, Ordering::Relaxed);
                    tracing::info!("MQTT: connected to {addr}");
                    warned = false;
                    if conn_client.try_publish(status.clone(), QoS::AtLeastOnce, true, birth.clone()).is_err()
                    {
                        // Tried again at the next state tick.
                        owed.store(true, Ordering::Relaxed);
                    }
                }
                Ok(_) => {}
                Err(_) if conn_stop.is_cancelled() => {
                    conn_stats.connected.store(false, Ordering::Relaxed);
                    return;
                }
                Err(rumqttc::ConnectionError::MqttState(rumqttc::StateError::Deserialization(
                    rumqttc::mqttbytes::Error::PayloadSizeLimitExceeded(n),
                ))) => {
                    // The bridge subscribes to nothing: a message queued for it is another
                    // client's doing under this station's client id. Reconnecting into the same
                    // session would read it again, for ever: it is dropped with the session.
                    conn_stats.connected.store(false, Ordering::Relaxed);
                    conn_stats.oversized_dropped.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(
                        "MQTT: broker {addr} sent a queued message of {n} bytes to this station's session, which \
                         subscribes to nothing (another client used its client id); dropping the session"
                    );
                    events.mqtt_options.set_clean_session(true);
                }
                Err(e) => {
                    conn_stats.connected.store(false, Ordering::Relaxed);
                    // Said once per outage, not at every retry.
                    if !warned {
                        tracing::warn!("MQTT: broker {addr} not reachable: {e}; retrying every second");
                        warned = true;
                    }
                    tokio::select! {
                        _ = tokio::time::sleep(Duration::from_secs(1)) => {}
                        _ = conn_stop.cancelled() => return,
                    }
                }
            }
        }
    };
    let mut connection = tokio::spawn(connection);

    // Alarms and events wait here while the broker is away, and go out once it has taken the
    // connection: handed to the client before that, a new session's first ConnAck would
    // discard them (seen: a `link_up` lost at start).
    let mut outbox: std::collections::VecDeque<(String, String)> = std::collections::VecDeque::new();
    let send = |topic: &str, qos: QoS, payload: String| {
        match client.try_publish(topic, qos, false, payload) {
            Ok(()) => stats.published.fetch_add(1, Ordering::Relaxed),
            Err(_) => stats.dropped.fetch_add(1, Ordering::Relaxed),
        };
    };
    let keep = |outbox: &mut std::collections::VecDeque<(String, String)>, topic: &str, payload: String| {
        if stats.connected.load(Ordering::Relaxed) && outbox.is_empty() {
            send(topic, QoS::AtLeastOnce, payload);
            return;
        }
        if outbox.len() >= QUEUE {
            outbox.pop_front();
            stats.dropped.fetch_add(1, Ordering::Relaxed);
        }
        outbox.push_back((topic.to_owned(), payload));
    };
    let (state_topic, alarms_topic, events_topic) =
        (cfg.topic("state"), cfg.topic("alarms"), cfg.topic("events"));
    let mut alarms = control.alarms.clone();
    let mut alarms_seen = alarms.borrow_and_update().total;
    let mut snapshot = control.snapshot.clone();
    let mut run_id = control.run.clone();
    let mut last_link: Option<bool> = None;
    let mut last_mission: Option<&'static str> = None;
    let mut last_run = *run_id.borrow_and_update();
    let mut ended_run = None;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / cfg.state_hz));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut seq: u64 = 0;
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = tick.tick() => {
                if !stats.connected.load(Ordering::Relaxed) {
                    stats.state_skipped.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                while let Some((topic, payload)) = outbox.pop_front() {
                    send(&topic, QoS::AtLeastOnce, payload);
                }
                if birth_owed.load(Ordering::Relaxed)
                    && client.try_publish(cfg.topic("status"), QoS::AtLeastOnce, true, birth_again.clone()).is_ok()
                {
                    birth_owed.store(false, Ordering::Relaxed);
                }
                seq += 1;
                let msg = state_message(&cfg, &link, &control, &timeline, seq);
                send(&state_topic, QoS::AtMostOnce, msg.to_string());
            }
            Ok(()) = alarms.changed() => {
                let log = alarms.borrow_and_update();
                let new: Vec<AlarmJson> = log.since(alarms_seen).iter().map(AlarmJson::from).collect();
                alarms_seen = log.total;
                drop(log);
                let at_ms = timeline.now_ms();
                for a in new {
                    let msg = json!({ "station_id": cfg.station_id, "at_ms": at_ms, "alarm": a });
                    keep(&mut outbox, &alarms_topic, msg.to_string());
                }
            }
            Ok(()) = snapshot.changed() => {
                let (up, mission) = {
                    let s = snapshot.borrow_and_update();
                    (s.link_up, s.mission.as_ref().map(|m| m.state.name()))
                };
                let at_ms = timeline.now_ms();
                let run = *run_id.borrow_and_update();
                let mut events = Vec::new();
                if last_link != Some(up) {
                    if last_link.is_some() || up {
                        events.push(json!({ "kind": if up { "link_up" } else { "link_down" } }));
                    }
                    last_link = Some(up);
                }
                if run != last_run {
                    if let Some(id) = run {
                        events.push(json!({ "kind": "run_started", "run_id": id }));
                    }
                    ended_run = last_run.or(ended_run);
                    last_run = run;
                }
                if mission != last_mission {
                    if let Some(state) = mission {
                        // (An ended run is no longer the current one: it was the last.)
                        events.push(json!({ "kind": format!("run_{state}"), "run_id": run.or(ended_run) }));
                    }
                    last_mission = mission;
                }
                for mut e in events {
                    e["station_id"] = json!(cfg.station_id);
                    e["at_ms"] = json!(at_ms);
                    keep(&mut outbox, &events_topic, e.to_string());
                }
            }
        }
    }
    // A clean stop says so (retained), then leaves; a broker away costs at most 5 s here (a
    // loaded machine's shutdown takes its time: a second was seen to be too short, and the
    // broker then told the control room "connection_lost" for a clean stop).
    // What waits in the outbox goes first; with the broker away it is lost, and counted.
    if stats.connected.load(Ordering::Relaxed) {
        while let Some((topic, payload)) = outbox.pop_front() {
            send(&topic, QoS::AtLeastOnce, payload);
        }
    } else {
        stats.dropped.fetch_add(outbox.len() as u64, Ordering::Relaxed);
    }
    let bye = json!({ "online": false, "station_id": cfg.station_id, "reason": "stopped" }).to_string();
    let _ = client.try_publish(cfg.topic("status"), QoS::AtLeastOnce, true, bye);
    let _ = client.try_disconnect();
    if tokio::time::timeout(Duration::from_secs(5), &mut connection).await.is_err() {
        tracing::warn!("MQTT: the broker did not take the goodbye within 5 s");
        connection.abort();
    }
    stats.connected.store(false, Ordering::Relaxed);
}

/// One `state` message.
fn state_message(
    cfg: &MqttConfig,
    link: &LinkHandle,
    control: &ControlHandle,
    timeline: &Timeline,
    seq: u64,
) -> serde_json::Value {
    let link_status = link.status.borrow().clone();
    let sample = *link.telemetry.borrow();
    let snap = control.snapshot.borrow().clone();
    let run_id = *control.run.borrow();
    let now = timeline.clock.now();
    let c = ControlJson::from(&snap);
    json!({
        "station_id": cfg.station_id,
        "seq": seq,
        "at_ms": timeline.now_ms(),
        "link": {
            "state": link_status.state,
            "up": link_status.state == LinkState::Up,
            "rtt_ms": link_status.rtt_ms,
            "sessions": link_status.sessions,
        },
        "robot": sample.as_ref().map(|s| TelemetryJson::from(&s.telemetry)),
        "telemetry_age_ms": sample.map(|s| now.saturating_sub(s.received).as_secs_f64() * 1e3),
        "winch": WinchJson::from_snapshot(&snap),
        "traction": c.traction,
        "run": { "run_id": run_id, "mission": c.mission },
        "alarms": c.alarms.iter().collect::<Vec<&ActiveAlarmJson>>(),
        "power": c.power,
    })
}

#[cfg(test)]
mod tests {
    use super::MqttAddr;

    #[test]
    fn a_broker_address_is_read_with_or_without_scheme_and_port() {
        let a: MqttAddr = "mqtt://scada.local:1884".parse().unwrap();
        assert_eq!((a.host.as_str(), a.port, a.tls), ("scada.local", 1884, false));
        let a: MqttAddr = "10.0.0.9".parse().unwrap();
        assert_eq!((a.host.as_str(), a.port), ("10.0.0.9", 1883));
        assert_eq!(a.to_string(), "mqtt://10.0.0.9:1883");
        let a: MqttAddr = "mqtts://x".parse().unwrap();
        assert_eq!((a.port, a.tls), (8883, true));
        assert!("ws://x:8883".parse::<MqttAddr>().unwrap_err().contains("mqtts://"));
        assert!("x:99999".parse::<MqttAddr>().unwrap_err().contains("port"));
        assert!(":1883".parse::<MqttAddr>().is_err());
    }

    /// Issue 24, finding 7: a user and password in the URL were taken into the host name, and
    /// the password was logged.
    #[test]
    fn credentials_in_the_url_are_taken_apart_and_the_password_never_shown() {
        let a: MqttAddr = "mqtt://scada:hunter2secret@broker.local:1884".parse().unwrap();
        assert_eq!((a.host.as_str(), a.port), ("broker.local", 1884));
        assert_eq!((a.username.as_deref(), a.password()), (Some("scada"), Some("hunter2secret")));
        assert_eq!(a.to_string(), "mqtt://scada@broker.local:1884");
        assert!(!format!("{a:?}").contains("hunter2secret"), "{a:?}");
        let e = "mqtt://scada:hunter2secret@broker.local:99999".parse::<MqttAddr>().unwrap_err();
        assert!(!e.contains("hunter2secret"), "{e}");
        let a: MqttAddr = "mqtts://station@broker".parse().unwrap();
        assert_eq!((a.username.as_deref(), a.password(), a.tls), (Some("station"), None, true));
    }
}
