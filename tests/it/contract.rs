//! Issue 23's regressions, each failing on the code before protocol v3: the station against an
//! in-test robot over TCP (robot-stub's firmware and plant behind a switch that can make the
//! robot deaf to commands, or slow to answer its handshake), and against robot-stub processes.
//!
//! - finding 1: a drive the station had resent was executed after an acknowledged stop;
//! - finding 2: after a late `HelloAck`, one id went out in 12–13 frames;
//! - finding 3: `PUT /robot/params/{name}` answered the station's request, not the robot's value;
//! - item 7: a hand drive ran on after its client went away.

use crate::harness::*;
use futures::{SinkExt, StreamExt};
use protocol::codec::RobotCodec;
use protocol::*;
use robot_stub::firmware::{Firmware, FirmwareConfig};
use serde_json::{Value, json};
use station::Station;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio_util::codec::Framed;
use tokio_util::sync::CancellationToken;

const OP: &str = "contract-operator-secret-01";

/// What the in-test robot saw and did.
#[derive(Default)]
struct Seen {
    /// Every command frame that reached it (muted or not), with the time since it started.
    frames: Vec<(f64, CommandFrame)>,
    /// Commands it executed (not muted, not duplicates, not refused): (time, command).
    executed: Vec<(f64, Command)>,
    /// (time, body speed m/s), every tick.
    speed: Vec<(f64, f64)>,
}

/// How the in-test robot differs from robot-stub.
struct Quirks {
    /// While it holds, every command frame is dropped unread (the robot "not answering": its
    /// heartbeats and telemetry go on, so the link stays up).
    deaf: watch::Receiver<bool>,
    /// The `HelloAck` waits this long.
    hello_delay: Duration,
    /// `SetParam telemetry_rate_hz` is applied at most at this rate (the robot's own clamp),
    /// and answered `Done` with no `Param` (as a v2 robot could).
    telemetry_cap_hz: Option<f32>,
}

/// An in-test robot: robot-stub's firmware over TCP, with `quirks`.
async fn robot(q: Quirks) -> (std::net::SocketAddr, Arc<Mutex<Seen>>) {
    let Quirks { deaf, hello_delay, telemetry_cap_hz } = q;
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let seen = Arc::new(Mutex::new(Seen::default()));
    let record = seen.clone();
    tokio::spawn(async move {
        let t0 = Instant::now();
        let now = move || Micros::from_secs_f64(t0.elapsed().as_secs_f64());
        let mut fw = Firmware::new(FirmwareConfig::default());
        // One connection at a time; the robot's state outlives them.
        while let Ok((s, _)) = listener.accept().await {
            fw.on_link_change();
            let mut f = Framed::new(s, RobotCodec::new());
            let mut tick = tokio::time::interval(Duration::from_millis(10));
            let mut out = Vec::new();
            loop {
                tokio::select! {
                    _ = tick.tick() => {
                        fw.on_tick(now(), &mut out);
                        record.lock().unwrap().speed.push((now().as_secs_f64(), fw.plant.velocity_m_s));
                    }
                    frame = f.next() => match frame {
                        None | Some(Err(_)) => break,
                        Some(Ok(Err(_))) => continue,
                        Some(Ok(Ok(env))) => {
                            if let Downlink::Hello(_) = env.msg {
                                tokio::time::sleep(hello_delay).await;
                            }
                            if let Downlink::Command(c) = env.msg {
                                let t = now().as_secs_f64();
                                record.lock().unwrap().frames.push((t, c));
                                if *deaf.borrow() {
                                    continue;
                                }
                                let mut env = env;
                                let mut quiet = false;
                                if let (Some(cap), Command::SetParam { id, value }) = (telemetry_cap_hz, c.command)
                                    && id == params::TELEMETRY_RATE_HZ
                                {
                                    env.msg = Downlink::Command(CommandFrame {
                                        id: c.id,
                                        command: Command::SetParam { id, value: value.min(cap) },
                                    });
                                    quiet = true;
                                }
                                let before = fw.counters.executed;
                                let from = out.len();
                                fw.on_frame(now(), env, &mut out);
                                if quiet {
                                    let mut i = from;
                                    while i < out.len() {
                                        if matches!(out[i], Uplink::Param(_)) { out.remove(i); } else { i += 1; }
                                    }
                                }
                                if fw.counters.executed > before {
                                    record.lock().unwrap().executed.push((t, c.command));
                                }
                            } else {
                                fw.on_frame(now(), env, &mut out);
                            }
                        }
                    },
                }
                let mut gone = false;
                for m in out.drain(..) {
                    gone |= f.send(m).await.is_err();
                }
                if gone {
                    break;
                }
            }
        }
    });
    (addr, seen)
}

/// A station in-process against `link`, with an operator token.
async fn station_on(link: String, dir: &std::path::Path) -> (Station, String, CancellationToken) {
    station_with(Some(link), dir).await
}

/// A station in-process on the embedded simulator, with an operator token.
async fn sim_station(dir: &std::path::Path) -> (Station, String, CancellationToken) {
    station_with(None, dir).await
}

/// A station in-process against `link`, or on the embedded simulator (`None`).
async fn station_with(link: Option<String>, dir: &std::path::Path) -> (Station, String, CancellationToken) {
    let mut cfg = test_config(dir.to_path_buf());
    if let Some(link) = link {
        cfg.sim = false;
        cfg.link = Some(link.parse().unwrap());
    }
    cfg.tokens = Some(format!("op:operator:{OP},harness:viewer:{HARNESS_SECRET}"));
    let stop = CancellationToken::new();
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let url = format!("http://{}", st.http_addr);
    (st, url, stop)
}

async fn call(method: reqwest::Method, url: &str, body: Option<Value>) -> (u16, Value) {
    let mut r = reqwest::Client::new().request(method, url).bearer_auth(OP);
    if let Some(b) = body {
        r = r.json(&b);
    }
    let resp = r.send().await.unwrap();
    let code = resp.status().as_u16();
    (code, resp.json().await.unwrap_or(Value::Null))
}

async fn post(url: &str, path: &str, body: Value) -> (u16, Value) {
    call(reqwest::Method::POST, &format!("{url}/api/v1{path}"), Some(body)).await
}

async fn lease(url: &str) {
    let (code, body) = post(url, "/control/lease", json!({ "reason": "contract test" })).await;
    assert_eq!(code, 200, "{body}");
}

/// Finding 1: the robot does not answer a hand drive (the station gives up, 504), then answers
/// again; the operator's stop is done. Nothing drives after it: no drive frame reaches the robot
/// after the stop was sent, none is executed, and the robot stands for 3 s.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_that_went_deaf_and_came_back_never_drives_after_an_acknowledged_stop() {
    let dir = tempfile::tempdir().unwrap();
    let (deaf_tx, deaf) = watch::channel(false);
    let (addr, seen) = robot(Quirks { deaf, hello_delay: Duration::ZERO, telemetry_cap_hz: None }).await;
    let (st, url, stop) = station_on(format!("tcp:{addr}"), dir.path()).await;
    until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
    lease(&url).await;
    deaf_tx.send_replace(true);
    let (code, body) = post(&url, "/robot/drive", json!({ "velocity_m_min": 1.0, "hold_s": 10.0 })).await;
    assert_eq!(code, 504, "the deaf robot's drive: {body}");
    // The core's own reaction to the failure goes out while the robot is still deaf.
    let _ = until(&url, Duration::from_secs(3), "a command after the failed drive", |s| {
        s["link"]["commands"]["no_answer"].as_u64().unwrap_or(0) >= 1
    })
    .await;
    deaf_tx.send_replace(false);
    let (code, body) = post(&url, "/robot/stop", json!({})).await;
    assert_eq!((code, &body["result"]), (200, &json!("done")), "{body}");
    let stop_sent = seen
        .lock()
        .unwrap()
        .frames
        .iter()
        .rev()
        .find(|(_, c)| c.command == Command::Stop)
        .map(|(t, _)| *t)
        .expect("the stop reached the robot");
    // Three seconds of the link running on (heartbeats, resends, status queries).
    throughout(&url, Duration::from_secs(3), |s| {
        assert_eq!(link_state(s), "up", "{}", brief(s));
    })
    .await;
    let seen = std::mem::take(&mut *seen.lock().unwrap());
    let late: Vec<_> = seen
        .frames
        .iter()
        .filter(|(t, c)| {
            *t > stop_sent && matches!(c.command, Command::Drive { velocity_m_s } if velocity_m_s != 0.0)
        })
        .collect();
    assert!(late.is_empty(), "drive frames sent after the stop: {late:?}");
    let driven: Vec<_> = seen
        .executed
        .iter()
        .filter(|(t, c)| {
            *t >= stop_sent && matches!(c, Command::Drive { velocity_m_s } if *velocity_m_s != 0.0)
        })
        .collect();
    assert!(driven.is_empty(), "the robot drove after the stop: {driven:?}");
    let moving = seen.speed.iter().filter(|(t, v)| *t > stop_sent + 0.5 && v.abs() > 1e-6).count();
    assert_eq!(moving, 0, "ticks moving after the stop");
    stop.cancel();
    st.join().await;
}

/// Finding 2: a `HelloAck` 0.8 s late, then a robot that answers no command: every id goes out
/// in at most `station.max_tries` frames (the link-up commands, the stops the core sends again).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn after_a_late_handshake_no_id_goes_out_in_more_than_max_tries_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (_deaf_tx, deaf) = watch::channel(true);
    let (addr, seen) =
        robot(Quirks { deaf, hello_delay: Duration::from_millis(800), telemetry_cap_hz: None }).await;
    let (st, url, stop) = station_on(format!("tcp:{addr}"), dir.path()).await;
    until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
    // Long enough for the link-up commands to run out of tries and be sent again as new ones.
    until(&url, Duration::from_secs(30), "commands ended without an answer", |s| {
        s["link"]["commands"]["no_answer"].as_u64().unwrap_or(0) >= 6
    })
    .await;
    let per_id: BTreeMap<u32, usize> =
        seen.lock().unwrap().frames.iter().fold(BTreeMap::new(), |mut m, (_, c)| {
            *m.entry(c.id.0).or_default() += 1;
            m
        });
    let max_tries = station::commands::MAX_TRIES as usize;
    assert!(per_id.len() >= 6, "{per_id:?}");
    assert!(per_id.values().all(|n| *n <= max_tries), "frames per id (at most {max_tries}): {per_id:?}");
    stop.cancel();
    st.join().await;
}

/// Finding 3: a robot that applies less than asked (capped at 20 Hz) and answers `SetParam`
/// with `Done` alone (v2 did not ask for a `Param`): the PUT answers the robot's value, 20, not
/// the 40 asked for nor the 50 it held; and the same against robot-stub's own cap
/// (`--telemetry-cap-hz`, which says so in its `Param`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_parameter_write_answers_the_value_the_robot_applied() {
    let (_deaf_tx, deaf) = watch::channel(false);
    let (quiet, _) = robot(Quirks { deaf, hello_delay: Duration::ZERO, telemetry_cap_hz: Some(20.0) }).await;
    let mut stub = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0", "--telemetry-cap-hz", "20"]);
    let stub_addr = stub.line_after("TCP").await;
    for (name, addr) in
        [("a robot that clamps quietly", quiet.to_string()), ("robot-stub --telemetry-cap-hz 20", stub_addr)]
    {
        let dir = tempfile::tempdir().unwrap();
        let (st, url, stop) = station_on(format!("tcp:{addr}"), dir.path()).await;
        until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
        lease(&url).await;
        let rate = |v: &Value| {
            v.as_array().unwrap().iter().find(|p| p["name"] == "telemetry_rate_hz").unwrap()["value"]
                .as_f64()
                .unwrap()
        };
        let (code, before) = call(reqwest::Method::GET, &format!("{url}/api/v1/robot/params"), None).await;
        assert_eq!(code, 200);
        assert_eq!(rate(&before), 50.0);
        let (code, put) = call(
            reqwest::Method::PUT,
            &format!("{url}/api/v1/robot/params/telemetry_rate_hz"),
            Some(json!({ "value": 40.0 })),
        )
        .await;
        assert_eq!(code, 200, "{name}: {put}");
        assert_eq!(put["value"], 20.0, "{name}: the PUT answers the robot's value: {put}");
        let (_, after) = call(reqwest::Method::GET, &format!("{url}/api/v1/robot/params"), None).await;
        assert_eq!(rate(&after), 20.0, "{name}: a later GET says the same");
        stop.cancel();
        st.join().await;
    }
}

/// The robot's mode in the status document's telemetry.
fn mode(s: &Value) -> &str {
    s["telemetry"]["mode"].as_str().unwrap_or("")
}

/// Item 7: a hand drive whose client goes away stops within `hold_s` + 0.2 s, over TCP (a
/// robot-stub process) and on the embedded simulator; the stop says why on `/status`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hand_drive_whose_client_goes_away_stops_within_its_hold() {
    let mut robot = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0"]);
    let addr = robot.line_after("TCP").await;
    for link in [Some(format!("tcp:{addr}")), None] {
        let dir = tempfile::tempdir().unwrap();
        let (st, url, stop) = station_with(link.clone(), dir.path()).await;
        let name = link.as_deref().unwrap_or("--sim");
        until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
        lease(&url).await;
        let hold_s = 1.0;
        let (code, body) =
            post(&url, "/robot/drive", json!({ "velocity_m_min": 1.0, "hold_s": hold_s })).await;
        // The client's last act: it has its answer, and goes away.
        let gone = Instant::now();
        assert_eq!(code, 200, "{name}: {body}");
        let (s, _) = until(&url, Duration::from_secs(3), "driving", |s| mode(s) == "driving").await;
        assert_eq!(s["control"]["hand_motion"][0]["kind"], "drive", "{name}: {}", s["control"]);
        // Nobody renews it.
        let (s, _) = until(&url, Duration::from_secs(5), "stopped", |s| mode(s) != "driving").await;
        let took = gone.elapsed().as_secs_f64();
        eprintln!("{name}: the robot stopped {took:.3} s after its client went away (hold {hold_s} s)");
        assert!(
            took <= hold_s + 0.2,
            "{name}: stopped {took:.3} s after its client went away (hold {hold_s} s)"
        );
        assert!(took >= hold_s - 0.1, "{name}: stopped early, after {took:.3} s");
        let ended = &s["control"]["hand_ended"];
        assert_eq!(ended["kind"], "manual_drive_expired", "{name}: {}", s["control"]);
        assert!(ended["reason"].as_str().unwrap().contains("did not renew it within 1.0 s"), "{ended}");
        stop.cancel();
        st.join().await;
    }
}

/// Item 7: the console's WebSocket renews the hand drive while its button is held (the drive
/// outlives its hold many times), and when that socket closes the drive ends at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_renewed_hand_drive_runs_on_and_ends_when_its_console_closes() {
    let dir = tempfile::tempdir().unwrap();
    let (st, url, stop) = sim_station(dir.path()).await;
    until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
    lease(&url).await;
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/api/v1/ws?token={OP}", st.http_addr))
        .await
        .expect("the console's WebSocket");
    let (code, body) = post(&url, "/robot/drive", json!({ "velocity_m_min": 1.0, "hold_s": 0.5 })).await;
    assert_eq!(code, 200, "{body}");
    // Held for 3 s: a renewal every 200 ms (the console's rate), still driving at the end.
    let held = Instant::now();
    while held.elapsed() < Duration::from_secs(3) {
        ws.send(tokio_tungstenite::tungstenite::Message::Text(r#"{"type":"hold","hold_s":0.5}"#.into()))
            .await
            .unwrap();
        // Read what the station sends meanwhile (a client that reads nothing is not the case).
        let _ = tokio::time::timeout(Duration::from_millis(200), async {
            while let Some(Ok(_)) = ws.next().await {}
        })
        .await;
    }
    let s = status(&url).await.expect("status");
    assert_eq!(mode(&s), "driving", "renewed for 3 s with a hold of 0.5 s: {}", brief(&s));
    // The console closes (a tab closed, a browser killed): its drive ends now, not in 0.5 s.
    drop(ws);
    let closed = Instant::now();
    let (s, _) = until(&url, Duration::from_secs(3), "stopped", |s| mode(s) != "driving").await;
    let took = closed.elapsed().as_secs_f64();
    assert!(took < 0.4, "stopped {took:.3} s after the console closed");
    let ended = &s["control"]["hand_ended"];
    assert_eq!(ended["kind"], "manual_drive_expired", "{}", s["control"]);
    assert!(ended["reason"].as_str().unwrap().contains("closed its connection"), "{ended}");
    stop.cancel();
    st.join().await;
}

/// Item 7, the winch: a hand-set line speed nobody renews ends in LOCK, saying why.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hand_set_winch_line_speed_nobody_renews_locks_the_winch() {
    let dir = tempfile::tempdir().unwrap();
    let (st, url, stop) = sim_station(dir.path()).await;
    until(&url, Duration::from_secs(10), "winch read", |s| link_state(s) == "up" && !s["winch"].is_null())
        .await;
    lease(&url).await;
    let sent = Instant::now();
    let (code, body) =
        post(&url, "/winch", json!({ "mode": "manual", "speed_m_min": 2.0, "hold_s": 1.0 })).await;
    assert_eq!(code, 200, "{body}");
    let (s, _) = until(&url, Duration::from_secs(5), "locked", |s| s["winch"]["mode"] == "lock").await;
    let took = sent.elapsed().as_secs_f64();
    assert!((0.95..=1.25).contains(&took), "locked {took:.3} s after a hold of 1 s");
    assert_eq!(s["control"]["hand_ended"]["kind"], "manual_winch_expired", "{}", s["control"]);
    // A hold outside its limits is refused naming the field; nothing changes.
    let (code, body) = post(&url, "/robot/drive", json!({ "velocity_m_min": 1.0, "hold_s": 11.0 })).await;
    assert_eq!(code, 422, "{body}");
    assert!(body.to_string().contains("hold_s"), "{body}");
    stop.cancel();
    st.join().await;
}
