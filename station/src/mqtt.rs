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

mod bridge;

use crate::control_task::ControlHandle;
use crate::ids::Timeline;
use crate::link::LinkHandle;
use crate::views::{AlarmJson, LinkStateJson, StationState};
use bridge::run;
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

/// One `state` message.
fn state_message(
    cfg: &MqttConfig,
    link: &LinkHandle,
    control: &ControlHandle,
    timeline: &Timeline,
    seq: u64,
) -> serde_json::Value {
    // The station's one state document, cut down to what a SCADA reads.
    let s = StationState::gather(timeline.clock.now(), link, control);
    let run_id = *control.run.borrow();
    json!({
        "station_id": cfg.station_id,
        "seq": seq,
        "at_ms": timeline.now_ms(),
        "link": {
            "state": s.link.state,
            "up": s.link.state == LinkStateJson::Up,
            "rtt_ms": s.link.rtt_ms,
            "sessions": s.link.sessions,
        },
        "robot": s.telemetry,
        "telemetry_age_ms": s.telemetry_age_ms,
        "winch": s.winch,
        "traction": s.control.traction,
        "run": { "run_id": run_id, "mission": s.control.mission },
        "alarms": s.control.alarms,
        "power": s.control.power,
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
