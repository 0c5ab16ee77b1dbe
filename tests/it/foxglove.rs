//! Live in Foxglove (issue 28): `--foxglove` serves the recording's channels over the Foxglove
//! WebSocket protocol. A client that is not the station's code (Python's `websockets`,
//! `tests/foxglove/client.py`) decodes them with the advertised schemas at the recording's
//! rates; a client that stops reading is dropped and counted while the control loop keeps
//! its time.

use crate::harness::{Proc, eventually, metric, station, token_for};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::Duration;

/// The Python of the virtual environment `scripts/test` makes (websockets, jsonschema).
fn python() -> PathBuf {
    let p = std::env::var_os("STATION_TEST_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../target/py-live/bin/python").into());
    assert!(
        p.exists(),
        "{} is missing: scripts/test makes it (python3 -m venv target/py-live; target/py-live/bin/pip install websockets jsonschema)",
        p.display()
    );
    p
}

/// The live server's address, as the station printed it.
fn live_url(p: &Proc) -> String {
    p.seen
        .iter()
        .find_map(|l| l.strip_prefix("Foxglove live at "))
        .and_then(|r| r.split_whitespace().next())
        .expect("the station says where the Foxglove live server is")
        .to_owned()
}

/// Run the Python client on `url` for `seconds`, subscribed to `topics`; what it saw.
async fn client(url: String, seconds: f64, topics: &'static [&'static str]) -> Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/foxglove/client.py");
    let run = tokio::process::Command::new(python())
        .arg(script)
        .arg(&url)
        .arg(seconds.to_string())
        .args(topics)
        .output();
    let out = tokio::time::timeout(Duration::from_secs_f64(seconds + 30.0), run)
        .await
        .expect("the client ends in time")
        .expect("the client runs");
    assert!(out.status.success(), "the client failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)))
}

async fn post(url: &str, token: &str, path: &str, body: Value) {
    let r = reqwest::Client::new()
        .post(format!("{url}/api/v1{path}"))
        .bearer_auth(token)
        .json(&body)
        .send()
        .await
        .unwrap();
    assert!(r.status().is_success(), "{path}: {} {}", r.status(), r.text().await.unwrap());
}

#[tokio::test]
async fn a_foxglove_client_decodes_the_live_channels_with_their_schemas_at_the_recordings_rates() {
    let dir = tempfile::tempdir().unwrap();
    let (st, url) = station(&["--sim", "--foxglove", "0"], dir.path()).await;
    let live = live_url(&st);
    assert!(live.starts_with("ws://127.0.0.1:"), "bound to loopback: {live}");
    let topics: &'static [&'static str] =
        &["/robot/telemetry", "/log", "/station/control", "/station/alarm", "/link/frames"];
    let listening = tokio::spawn(client(live, 8.0, topics));
    eventually(Duration::from_secs(15), "the client subscribed", || async {
        let n = metric(&url, "station_foxglove_messages_total ").await;
        if n > 0.0 { Ok(()) } else { Err(n) }
    })
    .await;
    // Events for `/log` while it listens: an emergency stop, raised and cleared.
    let token = token_for(&url);
    post(&url, &token, "/control/lease", json!({"reason": "foxglove"})).await;
    post(&url, &token, "/estop", json!({})).await;
    post(&url, &token, "/alarms/emergency_stop/clear", json!({"reason": "a test of the live view"})).await;
    let out = listening.await.unwrap();
    eprintln!("the client saw {} in {:.1} s", out["counts"], out["seconds"].as_f64().unwrap_or(0.0));
    assert_eq!(out["invalid"], json!([]), "every message decodes with its schema");
    assert!(out["server"]["name"].as_str().is_some_and(|n| n.contains("station")), "{}", out["server"]);
    for t in ["/coverage", "/winch", "/station/command", "/robot/event", "/observations"] {
        assert!(out["channels"][t].is_object(), "{t} advertised: {}", out["channels"]);
    }
    assert_eq!(out["channels"]["/log"]["schemaName"], "foxglove.Log");
    // Telemetry at the robot's rate: every sample of the robot's time between the first and
    // the last one seen (the simulator's 50 Hz), whatever the machine's load.
    let robot_s = |w: &str| out[w]["/robot/telemetry"]["value"]["robot_time_s"].as_f64().unwrap();
    let span = robot_s("last") - robot_s("first");
    let n = out["counts"]["/robot/telemetry"].as_f64().unwrap();
    assert!(span > 3.0, "{span} s of telemetry");
    eprintln!("{n} samples in {span:.3} s of robot time");
    assert!((n - (span * 50.0 + 1.0)).abs() <= 2.0, "{n} samples in {span:.3} s of robot time (50 Hz)");
    // The control state once a second, as recorded; every frame on the link.
    let control = out["counts"]["/station/control"].as_f64().unwrap();
    let seconds = out["seconds"].as_f64().unwrap();
    assert!(
        control >= seconds - 3.0 && control <= seconds + 1.0,
        "{control} control states in {seconds:.1} s"
    );
    assert!(out["counts"]["/link/frames"].as_f64().unwrap() >= n, "{}", out["counts"]);
    let log = out["counts"]["/log"].as_f64().unwrap();
    assert!(log >= 2.0, "the alarm raised and cleared on /log: {}", out["counts"]);
    let lines = out["log"].as_array().unwrap();
    let said = |p: &str| lines.iter().any(|l| l.as_str().is_some_and(|l| l.starts_with(p)));
    assert!(said("emergency_stop raised") && said("emergency_stop cleared"), "{lines:?}");
    assert!(out["counts"]["/station/alarm"].as_f64() >= Some(1.0), "{}", out["counts"]);
}

#[tokio::test]
async fn a_foxglove_client_that_stops_reading_is_dropped_and_counted_and_the_control_loop_keeps_its_time() {
    use futures::{SinkExt, StreamExt};
    let dir = tempfile::tempdir().unwrap();
    let (st, url) = station(&["--sim", "--foxglove", "0"], dir.path()).await;
    let live = live_url(&st);
    let overruns = metric(&url, "station_control_overruns_total ").await;
    let ticks = metric(&url, "station_control_ticks_total ").await;
    // A client with a small receive buffer, subscribed to every channel, that stops reading.
    let addr: std::net::SocketAddr = live.trim_start_matches("ws://").parse().unwrap();
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.set_recv_buffer_size(4096).unwrap();
    let tcp = socket.connect(addr).await.unwrap();
    let mut request = tungstenite_request(&live);
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.websocket.v1".parse().unwrap());
    let (mut ws, _) = tokio_tungstenite::client_async(request, tcp).await.unwrap();
    let mut ids = Vec::new();
    while ids.is_empty() {
        let m = ws.next().await.unwrap().unwrap();
        let v: Value = serde_json::from_str(m.to_text().unwrap()).unwrap();
        if v["op"] == "advertise" {
            ids = v["channels"].as_array().unwrap().iter().map(|c| c["id"].clone()).collect();
        }
    }
    // A read-only server: what it does not do is refused in words, and one subscription id
    // names one channel.
    use tokio_tungstenite::tungstenite::Message;
    let mut refused = Vec::new();
    for m in [
        json!({"op": "getParameters", "parameterNames": []}),
        json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": ids[0]}, {"id": 7, "channelId": ids[1]}]}),
        json!({"op": "unsubscribe", "subscriptionIds": [7]}),
    ] {
        ws.send(Message::Text(m.to_string().into())).await.unwrap();
    }
    while refused.len() < 2 {
        let m = tokio::time::timeout(Duration::from_secs(10), ws.next())
            .await
            .expect("a status")
            .unwrap()
            .unwrap();
        if let Message::Text(t) = m {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "status" {
                refused.push(v["message"].as_str().unwrap().to_owned());
            }
        }
    }
    assert!(
        refused[0].contains("\"getParameters\" is not supported: this server is read-only"),
        "{refused:?}"
    );
    assert!(refused[1].contains("subscription id 7 is in use for another channel"), "{refused:?}");
    // A client that does not ask for the protocol is refused at the upgrade.
    let plain = tokio_tungstenite::connect_async(live.as_str()).await;
    assert!(plain.is_err(), "a WebSocket without the subprotocol is refused");
    let subs: Vec<Value> = ids.iter().enumerate().map(|(i, id)| json!({"id": i, "channelId": id})).collect();
    ws.send(tokio_tungstenite::tungstenite::Message::Text(
        json!({"op": "subscribe", "subscriptions": subs}).to_string().into(),
    ))
    .await
    .unwrap();
    // (From here on nothing reads it.)
    eventually(Duration::from_secs(90), "the client that does not read dropped", || async {
        let n = metric(&url, "station_foxglove_dropped_clients_total ").await;
        if n >= 1.0 { Ok(()) } else { Err(n) }
    })
    .await;
    assert_eq!(metric(&url, "station_foxglove_clients ").await, 0.0, "no client left connected");
    let late = metric(&url, "station_control_overruns_total ").await - overruns;
    let ran = metric(&url, "station_control_ticks_total ").await - ticks;
    eprintln!("control periods late while the client backed up: {late} of {ran}");
    // (A period is late when it begins half a period after it was due: on a loaded machine a
    // few are, client or none; a loop held up by the client would be late throughout.)
    assert!(ran > 50.0 && late <= ran * 0.02, "the control loop kept its time: {late} of {ran} periods late");
    drop(ws);
}

/// A WebSocket request for `url`.
fn tungstenite_request(url: &str) -> tokio_tungstenite::tungstenite::handshake::client::Request {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    url.into_client_request().unwrap()
}
