//! The SCADA bridge against a real broker: Debian's Mosquitto, started here on a free port
//! (the README's test command installs it), the station as a real process, a subscriber
//! with rumqttc. State at the configured rate, an alarm within a second of being raised, the
//! retained last will when the station is killed, and a clean stop said as such. The
//! broker's log shows the station never subscribes: nothing can command it over MQTT.

use crate::harness::{station, token_for};
use rumqttc::{AsyncClient, Event, MqttOptions, Packet, QoS};
use serde_json::Value;
use std::time::{Duration, Instant};

/// A Mosquitto of its own, on a free port, logging every subscription to a file.
struct Broker {
    child: tokio::process::Child,
    port: u16,
    log: std::path::PathBuf,
    exe: &'static str,
    conf: std::path::PathBuf,
    _dir: tempfile::TempDir,
}

impl Broker {
    async fn start() -> Broker {
        Broker::start_with(|port, _| format!("listener {port} 127.0.0.1\nallow_anonymous true\n")).await
    }

    /// A broker whose listeners `listeners(port, dir)` gives (persistence and the log added).
    async fn start_with(listeners: impl FnOnce(u16, &std::path::Path) -> String) -> Broker {
        let exe = ["/usr/sbin/mosquitto", "/usr/bin/mosquitto"]
            .into_iter()
            .find(|p| std::path::Path::new(p).exists())
            .expect("Mosquitto is not installed: the README's test command installs Debian's mosquitto");
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("mosquitto.log");
        let conf = dir.path().join("mosquitto.conf");
        std::fs::write(
            &conf,
            format!(
                "{}persistence true\npersistence_location {}/\n\
                 log_dest file {}\nlog_type all\nconnection_messages true\n\
                 # (run as root, it stays root: its own user could not write the log here)\nuser root\n",
                listeners(port, dir.path()),
                dir.path().display(),
                log.display()
            ),
        )
        .unwrap();
        let child = Broker::spawn(exe, &conf, port).await;
        Broker { child, port, log, exe, conf, _dir: dir }
    }

    async fn spawn(exe: &str, conf: &std::path::Path, port: u16) -> tokio::process::Child {
        let child = tokio::process::Command::new(exe)
            .arg("-c")
            .arg(conf)
            .kill_on_drop(true)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::inherit())
            .spawn()
            .expect("starting mosquitto");
        let deadline = Instant::now() + Duration::from_secs(10);
        while tokio::net::TcpStream::connect(("127.0.0.1", port)).await.is_err() {
            assert!(Instant::now() < deadline, "mosquitto did not listen on {port} within 10 s");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        child
    }

    /// Stopped (SIGTERM: it saves its sessions), until `start_again`.
    async fn stop(&mut self) {
        let pid = self.child.id().expect("mosquitto running");
        let _ = std::process::Command::new("kill").arg("-TERM").arg(pid.to_string()).status();
        tokio::time::timeout(Duration::from_secs(10), self.child.wait())
            .await
            .expect("mosquitto stops")
            .unwrap();
    }

    /// The last `n` lines of the broker's log (for a failure's message).
    fn log_tail(&self, n: usize) -> String {
        let log = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = log.lines().collect();
        lines[lines.len().saturating_sub(n)..].join("\n")
    }

    async fn start_again(&mut self) {
        self.child = Broker::spawn(self.exe, &self.conf, self.port).await;
    }
}

/// A subscriber to everything under `ipcr/{id}/`, its messages with their arrival times.
async fn subscribe(
    port: u16,
    id: &str,
    client_id: &str,
) -> tokio::sync::mpsc::UnboundedReceiver<(Instant, String, Value)> {
    subscribe_with(port, id, client_id, false).await
}

/// [`subscribe`]; a `persistent` subscriber keeps its session in the broker and reconnects.
async fn subscribe_with(
    port: u16,
    id: &str,
    client_id: &str,
    persistent: bool,
) -> tokio::sync::mpsc::UnboundedReceiver<(Instant, String, Value)> {
    let mut opts = MqttOptions::new(client_id, "127.0.0.1", port);
    opts.set_keep_alive(Duration::from_secs(5));
    opts.set_clean_session(!persistent);
    let (client, mut events) = AsyncClient::new(opts, 64);
    client.subscribe(format!("ipcr/{id}/#"), QoS::AtLeastOnce).await.unwrap();
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    let (subscribed_tx, subscribed) = tokio::sync::oneshot::channel();
    let mut subscribed_tx = Some(subscribed_tx);
    tokio::spawn(async move {
        let _client = client;
        loop {
            match events.poll().await {
                Ok(Event::Incoming(Packet::SubAck(_))) => {
                    if let Some(t) = subscribed_tx.take() {
                        let _ = t.send(());
                    }
                }
                Ok(Event::Incoming(Packet::Publish(p))) => {
                    let v: Value = serde_json::from_slice(&p.payload).expect("a JSON payload");
                    if tx.send((Instant::now(), p.topic.clone(), v)).is_err() {
                        return;
                    }
                }
                Ok(_) => {}
                // (The late subscriber is dropped while its task polls on.)
                Err(e) if tx.is_closed() => return drop(e),
                Err(_) if persistent => tokio::time::sleep(Duration::from_millis(100)).await,
                Err(e) => panic!("the test's subscriber lost the broker: {e}"),
            }
        }
    });
    tokio::time::timeout(Duration::from_secs(10), subscribed).await.expect("SUBACK within 10 s").unwrap();
    rx
}

/// The next message on `topic` (others are passed to `seen`), within `limit`.
async fn next_on(
    rx: &mut tokio::sync::mpsc::UnboundedReceiver<(Instant, String, Value)>,
    topic: &str,
    limit: Duration,
    mut seen: impl FnMut(&str, &Value),
) -> (Instant, Value) {
    let wait = async {
        loop {
            let (at, t, v) = rx.recv().await.expect("the subscriber ended");
            if t == topic {
                return (at, v);
            }
            seen(&t, &v);
        }
    };
    tokio::time::timeout(limit, wait).await.unwrap_or_else(|_| panic!("nothing on {topic} within {limit:?}"))
}

#[tokio::test]
async fn a_scada_sees_state_at_its_rate_alarms_within_a_second_and_the_last_will_when_the_station_dies() {
    let broker = Broker::start().await;
    let id = "crew-test";
    let mut rx = subscribe(broker.port, id, "scada-crew-test").await;
    let data = tempfile::tempdir().unwrap();
    let mqtt = format!("mqtt://127.0.0.1:{}", broker.port);
    let args = ["--sim", "--mqtt", &mqtt, "--station-id", id, "--mqtt-state-hz", "5"];
    let (mut st, url) = station(&args, data.path()).await;

    // The birth, retained.
    let (_, birth) = next_on(&mut rx, "ipcr/crew-test/status", Duration::from_secs(10), |_, _| {}).await;
    assert_eq!(birth["online"], true, "{birth}");
    assert_eq!(birth["station_id"], id);

    // State at 5 Hz: 16 consecutive messages, their spacing and their content.
    let mut times = Vec::new();
    let mut last = Value::Null;
    let mut events: Vec<String> = Vec::new();
    while times.len() < 16 {
        let (at, v) = next_on(&mut rx, "ipcr/crew-test/state", Duration::from_secs(5), |t, v| {
            if t.ends_with("/events") {
                events.push(v["kind"].as_str().unwrap_or_default().to_owned());
            }
        })
        .await;
        times.push(at);
        last = v;
    }
    let span = times.last().unwrap().duration_since(times[0]).as_secs_f64();
    let period = span / (times.len() - 1) as f64;
    println!("mqtt state: 16 messages, mean period {:.1} ms (configured 200 ms)", period * 1e3);
    assert!((0.16..=0.24).contains(&period), "mean period {period} s at 5 Hz");
    assert_eq!(last["station_id"], id);
    // The link came up as the station started, before its broker connection may have: told.
    assert!(events.contains(&"link_up".to_owned()), "events seen: {events:?}");
    for key in ["link", "robot", "winch", "traction", "run", "alarms"] {
        assert!(last.get(key).is_some(), "state lacks `{key}`: {last}");
    }
    assert_eq!(last["link"]["up"], true, "{last}");
    assert!(last["traction"]["margin_n"].is_number(), "the traction margin: {last}");
    assert!(last["robot"]["odometry_m"].is_number(), "{last}");

    // An alarm: the emergency stop, raised through the API, seen on MQTT within a second.
    let c = reqwest::Client::new();
    let asked = Instant::now();
    let r = c.post(format!("{url}/api/v1/estop")).bearer_auth(token_for(&url)).send().await.unwrap();
    assert!(r.status().is_success(), "estop: {}", r.status());
    let (at, alarm) = loop {
        let (at, v) = next_on(&mut rx, "ipcr/crew-test/alarms", Duration::from_secs(5), |_, _| {}).await;
        if v["alarm"]["kind"] == "emergency_stop" {
            break (at, v);
        }
    };
    let after = at.duration_since(asked);
    println!(
        "mqtt alarm: {} {} after {:.0} ms",
        alarm["alarm"]["kind"],
        alarm["alarm"]["phase"],
        after.as_secs_f64() * 1e3
    );
    assert_eq!(alarm["alarm"]["phase"], "raised");
    assert_eq!(alarm["alarm"]["severity"], "critical");
    assert!(after < Duration::from_secs(1), "the alarm came {after:?} after it was raised");

    // Killed: the broker publishes the retained last will.
    let killed = Instant::now();
    st.kill().await;
    let (at, will) = next_on(&mut rx, "ipcr/crew-test/status", Duration::from_secs(10), |_, _| {}).await;
    println!("mqtt last will {:.0} ms after the kill: {will}", at.duration_since(killed).as_secs_f64() * 1e3);
    assert_eq!(will["online"], false);
    assert_eq!(will["reason"], "connection_lost");

    // A late subscriber finds the station offline (retained), and a restarted one online.
    let mut late = subscribe(broker.port, id, "scada-late").await;
    let (_, kept) = next_on(&mut late, "ipcr/crew-test/status", Duration::from_secs(5), |_, _| {}).await;
    assert_eq!(kept["online"], false, "the retained status after the kill: {kept}");
    drop(late);
    let (mut st2, _url2) = station(&args, data.path()).await;
    let (_, birth) = next_on(&mut rx, "ipcr/crew-test/status", Duration::from_secs(10), |_, _| {}).await;
    assert_eq!(birth["online"], true);
    // Stopped cleanly: said by the station itself.
    let pid = st2.child.id().expect("pid");
    let _ = std::process::Command::new("kill").arg("-TERM").arg(pid.to_string()).status();
    let (_, bye) = next_on(&mut rx, "ipcr/crew-test/status", Duration::from_secs(15), |_, _| {}).await;
    assert_eq!(bye["online"], false);
    assert_eq!(bye["reason"], "stopped", "{bye}; the broker's log ends:\n{}", broker.log_tail(40));
    let _ = tokio::time::timeout(Duration::from_secs(15), st2.child.wait()).await;

    // Nothing to command it with: the station subscribed to no topic at all.
    let log = std::fs::read_to_string(&broker.log).unwrap();
    let station_client = "ipcr-station-crew-test";
    assert!(log.contains(station_client), "the broker saw the station connect:\n{log}");
    let subscribed: Vec<&str> =
        log.lines().filter(|l| l.contains(&format!("Received SUBSCRIBE from {station_client}"))).collect();
    assert!(subscribed.is_empty(), "the station subscribed: {subscribed:?}");
    assert!(log.contains("Received SUBSCRIBE from scada-crew-test"), "the broker logs subscriptions:\n{log}");
    drop(broker.child);
}

#[tokio::test]
async fn an_alarm_raised_while_the_broker_is_away_arrives_when_it_is_back() {
    let mut broker = Broker::start().await;
    let id = "crew-outage";
    let mut rx = subscribe_with(broker.port, id, "scada-outage", true).await;
    let data = tempfile::tempdir().unwrap();
    let mqtt = format!("mqtt://127.0.0.1:{}", broker.port);
    let (_st, url) = station(&["--sim", "--mqtt", &mqtt, "--station-id", id], data.path()).await;
    let (_, birth) = next_on(&mut rx, "ipcr/crew-outage/status", Duration::from_secs(10), |_, _| {}).await;
    assert_eq!(birth["online"], true);

    broker.stop().await;
    crate::harness::eventually(Duration::from_secs(15), "the station sees the broker gone", || async {
        let up = crate::harness::metric(&url, "station_mqtt_connected ").await;
        if up == 0.0 { Ok(()) } else { Err(up) }
    })
    .await;
    let c = reqwest::Client::new();
    let r = c.post(format!("{url}/api/v1/estop")).bearer_auth(token_for(&url)).send().await.unwrap();
    assert!(r.status().is_success());
    broker.start_again().await;
    let (_, alarm) = loop {
        let (at, v) = next_on(&mut rx, "ipcr/crew-outage/alarms", Duration::from_secs(20), |_, _| {}).await;
        if v["alarm"]["kind"] == "emergency_stop" {
            break (at, v);
        }
    };
    assert_eq!(alarm["alarm"]["phase"], "raised");
    println!("mqtt: the alarm raised during the outage arrived after it: {alarm}");
    assert_eq!(crate::harness::metric(&url, "station_mqtt_dropped_total ").await, 0.0, "nothing lost");
    assert!(crate::harness::metric(&url, "station_mqtt_connections_total ").await >= 2.0, "connected again");
}

/// Poll `events` until a packet `is` comes in, within 10 s (`what` names it if not).
async fn until_packet(events: &mut rumqttc::EventLoop, what: &str, is: impl Fn(&Packet) -> bool) {
    tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            if let Ok(Event::Incoming(p)) = events.poll().await
                && is(&p)
            {
                return;
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("no {what} within 10 s"));
}

/// Issue 24, finding 7: another client that connected first with the station's client id
/// (`ipcr-station-ID`, a kept session) and subscribed left a 2 MiB message queued for it:
/// the station reconnected 14 times in 12 s and published nothing, for ever. Now the message
/// is dropped with the session, counted, and the station goes on.
#[tokio::test]
async fn a_session_poisoned_with_an_oversized_message_is_dropped_and_the_station_publishes() {
    let broker = Broker::start().await;
    let id = "crew-poison";
    // The poisoner: the station's client id, a kept session, a subscription.
    let mut opts = MqttOptions::new(format!("ipcr-station-{id}"), "127.0.0.1", broker.port);
    opts.set_clean_session(false);
    let (client, mut events) = AsyncClient::new(opts, 8);
    client.subscribe("poison/#", QoS::AtLeastOnce).await.unwrap();
    until_packet(&mut events, "SUBACK", |p| matches!(p, Packet::SubAck(_))).await;
    client.disconnect().await.unwrap();
    let _ =
        tokio::time::timeout(Duration::from_secs(2), async { while events.poll().await.is_ok() {} }).await;
    // 2 MiB queued for that session.
    let mut opts = MqttOptions::new("poisoner-publisher", "127.0.0.1", broker.port);
    opts.set_max_packet_size(4 << 20, 4 << 20);
    let (publisher, mut pe) = AsyncClient::new(opts, 8);
    publisher.publish("poison/big", QoS::AtLeastOnce, false, vec![b'x'; 2 << 20]).await.unwrap();
    until_packet(&mut pe, "the 2 MiB message taken by the broker", |p| matches!(p, Packet::PubAck(_))).await;

    let mut rx = subscribe(broker.port, id, "scada-crew-poison").await;
    let data = tempfile::tempdir().unwrap();
    let mqtt = format!("mqtt://127.0.0.1:{}", broker.port);
    let (_st, url) =
        station(&["--sim", "--mqtt", &mqtt, "--station-id", id, "--mqtt-state-hz", "5"], data.path()).await;
    // (The first connection, dropped on the message, leaves its last will; then the birth.)
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let (_, status) = next_on(&mut rx, &format!("ipcr/{id}/status"), left, |_, _| {}).await;
        if status["online"] == true {
            break;
        }
    }
    next_on(&mut rx, &format!("ipcr/{id}/state"), Duration::from_secs(5), |_, _| {}).await;
    let metrics = reqwest::Client::new()
        .get(format!("{url}/api/v1/metrics"))
        .bearer_auth(token_for(&url))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    let dropped = metrics
        .lines()
        .find_map(|l| l.strip_prefix("station_mqtt_oversized_dropped_total "))
        .and_then(|v| v.trim().parse::<f64>().ok());
    assert_eq!(dropped, Some(1.0), "{}", broker.log_tail(20));
}

/// Issue 24, finding 7: no user, no password, no TLS. Now `mqtts://USER@HOST:PORT` with the
/// password in a 0600 file and the broker's CA: the station publishes through Mosquitto's TLS
/// listener, which takes only that user; the password is shown nowhere.
#[tokio::test]
async fn the_station_publishes_over_tls_as_its_user_and_never_shows_the_password() {
    use std::os::unix::fs::PermissionsExt;
    let certs = tempfile::tempdir().unwrap();
    let c = certs.path();
    let sh = |cmd: &str| {
        let out = std::process::Command::new("sh").arg("-c").arg(cmd).current_dir(c).output().unwrap();
        assert!(out.status.success(), "{cmd}: {}", String::from_utf8_lossy(&out.stderr));
    };
    sh(
        "openssl req -x509 -newkey rsa:2048 -nodes -keyout ca.key -out ca.pem -days 2 -subj /CN=test-ca 2>/dev/null",
    );
    sh(
        "openssl req -newkey rsa:2048 -nodes -keyout server.key -out server.csr -subj /CN=127.0.0.1 2>/dev/null",
    );
    sh("printf 'subjectAltName=IP:127.0.0.1,DNS:localhost\\nbasicConstraints=CA:FALSE\\n' > ext && \
        openssl x509 -req -in server.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out server.pem -days 2 -extfile ext 2>/dev/null");
    const PASSWORD: &str = "hunter2-tls-secret";
    sh(&format!("mosquitto_passwd -b -c passwd crew-tls {PASSWORD}"));
    std::fs::write(c.join("password"), format!("{PASSWORD}\n")).unwrap();
    std::fs::set_permissions(c.join("password"), std::fs::Permissions::from_mode(0o600)).unwrap();
    let tls_port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let dir = c.to_owned();
    let broker = Broker::start_with(move |port, _| {
        format!(
            "per_listener_settings true\nlistener {port} 127.0.0.1\nallow_anonymous true\n\
             listener {tls_port} 127.0.0.1\nallow_anonymous false\npassword_file {d}/passwd\n\
             cafile {d}/ca.pem\ncertfile {d}/server.pem\nkeyfile {d}/server.key\n",
            d = dir.display()
        )
    })
    .await;
    let id = "crew-tls";
    let mut rx = subscribe(broker.port, id, "scada-crew-tls").await;
    let data = tempfile::tempdir().unwrap();
    let mqtt = format!("mqtts://crew-tls@127.0.0.1:{tls_port}");
    let (pw, ca) = (c.join("password"), c.join("ca.pem"));
    let args = [
        "--sim",
        "--mqtt",
        &mqtt,
        "--mqtt-password-file",
        pw.to_str().unwrap(),
        "--mqtt-ca-file",
        ca.to_str().unwrap(),
        "--station-id",
        id,
        "--mqtt-state-hz",
        "5",
    ];
    let (_st, url) = station(&args, data.path()).await;
    let (_, birth) = next_on(&mut rx, &format!("ipcr/{id}/status"), Duration::from_secs(15), |_, _| {}).await;
    assert_eq!(birth["online"], true, "{birth}: {}", broker.log_tail(20));
    next_on(&mut rx, &format!("ipcr/{id}/state"), Duration::from_secs(5), |_, _| {}).await;
    let log = std::fs::read_to_string(&broker.log).unwrap();
    assert!(
        log.contains(&format!("as ipcr-station-{id}")) && log.contains("u'crew-tls'"),
        "{}",
        broker.log_tail(20)
    );
    // The password is in no answer and no help text.
    let status = reqwest::Client::new()
        .get(format!("{url}/api/v1/status"))
        .bearer_auth(token_for(&url))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(!status.contains(PASSWORD));
    let help = std::process::Command::new(crate::harness::bin("station"))
        .arg("--help")
        .env("STATION_MQTT", format!("mqtt://crew-tls:{PASSWORD}@127.0.0.1:1883"))
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    assert!(help.contains("--mqtt <MQTT>") && !help.contains(PASSWORD), "{help}");
}
