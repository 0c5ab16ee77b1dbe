//! The operators' API against a real server on port 0 (embedded simulator): tokens and roles,
//! the control lease, bad input refused with the field named, every command audited.

use crate::harness::*;
use reqwest::StatusCode;
use serde_json::{Value, json};
use station::{Config, Station};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

const VIEWER: &str = "viewer-secret-0123456789";
const OP1: &str = "op1-secret-0123456789";
const OP2: &str = "op2-secret-0123456789";
const ADMIN: &str = "admin-secret-0123456789";

async fn api_station() -> (Station, String, CancellationToken, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = test_config(dir.path().into());
    cfg.speedup = 4.0;
    cfg.tokens = Some(format!(
        "eve:viewer:{VIEWER},op1:operator:{OP1},op2:operator:{OP2},root:admin:{ADMIN},harness:viewer:{HARNESS_SECRET}"
    ));
    let stop = CancellationToken::new();
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let url = format!("http://{}", st.http_addr);
    until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
    (st, url, stop, dir)
}

async fn call(
    method: reqwest::Method,
    url: &str,
    token: Option<&str>,
    body: Option<Value>,
) -> (StatusCode, Value) {
    let c = reqwest::Client::new();
    let mut r = c.request(method, url);
    if let Some(t) = token {
        r = r.bearer_auth(t);
    }
    if let Some(b) = body {
        r = r.json(&b);
    }
    let resp = r.send().await.unwrap();
    let status = resp.status();
    (status, resp.json().await.unwrap_or(Value::Null))
}

#[tokio::test]
async fn roles_lease_validation_and_estop() {
    use reqwest::Method as M;
    let (st, url, stop, _dir) = api_station().await;
    let api = |p: &str| format!("{url}/api/v1{p}");

    // No token, a wrong token: 401.
    assert_eq!(call(M::GET, &api("/control/lease"), None, None).await.0, StatusCode::UNAUTHORIZED);
    assert_eq!(
        call(
            M::POST,
            &api("/robot/drive"),
            Some("nope-nope-nope-nope"),
            Some(json!({"velocity_m_min": 1.0}))
        )
        .await
        .0,
        StatusCode::UNAUTHORIZED
    );
    // A viewer reads, and commands nothing.
    assert_eq!(call(M::GET, &api("/control/lease"), Some(VIEWER), None).await.0, StatusCode::OK);
    assert_eq!(
        call(M::POST, &api("/robot/drive"), Some(VIEWER), Some(json!({"velocity_m_min": 1.0}))).await.0,
        StatusCode::FORBIDDEN
    );
    assert_eq!(call(M::POST, &api("/estop"), Some(VIEWER), None).await.0, StatusCode::FORBIDDEN);
    assert_eq!(
        call(M::POST, &api("/control/lease"), Some(VIEWER), Some(json!({"reason": "x"}))).await.0,
        StatusCode::FORBIDDEN
    );
    // Motion without the lease: 409.
    assert_eq!(
        call(M::POST, &api("/robot/drive"), Some(OP1), Some(json!({"velocity_m_min": 1.0}))).await.0,
        StatusCode::CONFLICT
    );
    // op1 takes the lease; op2 cannot.
    let (s, b) = call(M::POST, &api("/control/lease"), Some(OP1), Some(json!({"reason": "shift A"}))).await;
    assert_eq!((s, b["holder"].as_str()), (StatusCode::OK, Some("op1")));
    let (s, b) = call(M::POST, &api("/control/lease"), Some(OP2), Some(json!({"reason": "me too"}))).await;
    assert_eq!((s, b["holder"].as_str()), (StatusCode::CONFLICT, Some("op1")));
    // Bad input: 422 naming the field and its limits; nothing reaches the robot.
    let executed = st.sim.as_ref().unwrap().borrow().counters.executed;
    let (s, b) = call(M::POST, &api("/robot/drive"), Some(OP1), Some(json!({"velocity_m_min": 9.0}))).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(
        (b["field"].as_str(), b["value"].as_f64(), b["max"].as_f64()),
        (Some("velocity_m_min"), Some(9.0), Some(5.0))
    );
    assert_eq!(st.sim.as_ref().unwrap().borrow().counters.executed, executed, "nothing reached the robot");
    // The lease holder drives.
    let (s, b) =
        call(M::POST, &api("/robot/drive"), Some(OP1), Some(json!({"velocity_m_min": 3.0, "hold_s": 10.0})))
            .await;
    assert_eq!(s, StatusCode::OK, "{b}");
    let mut view = st.sim.clone().unwrap();
    tokio::time::timeout(Duration::from_secs(10), async {
        while view.borrow_and_update().velocity_m_s < 0.04 {
            view.changed().await.unwrap();
        }
    })
    .await
    .expect("the robot drives");
    // Any operator's e-stop stops it while another holds the lease.
    let (s, b) = call(M::POST, &api("/estop"), Some(OP2), None).await;
    assert_eq!(s, StatusCode::OK, "{b}");
    tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            let v = *view.borrow_and_update();
            if v.velocity_m_s == 0.0 && v.failsafes.contains(protocol::Failsafes::EMERGENCY_STOP) {
                return;
            }
            view.changed().await.unwrap();
        }
    })
    .await
    .expect("stopped by the e-stop");
    // An admin may break the lease.
    let (s, b) = call(
        M::POST,
        &api("/control/lease"),
        Some(ADMIN),
        Some(json!({"reason": "handover", "break": true})),
    )
    .await;
    assert_eq!((s, b["holder"].as_str()), (StatusCode::OK, Some("root")));
    // Every command, accepted or refused, is audited with the token's name.
    stop.cancel();
    st.join().await;
    let (db, _) = station::store::Store::open(&_dir.path().join("station.db")).await.unwrap();
    let audit = db.audit(0, i64::MAX).await.unwrap();
    let has = |who: &str, action: &str, result: &str| {
        audit.iter().any(|a| a.who == who && a.action == action && a.result.starts_with(result))
    };
    assert!(has("op2", "emergency_stop", "accepted"), "{audit:#?}");
    assert!(has("eve", "drive", "refused"));
    assert!(has("op1", "drive", "refused: velocity_m_min = 9"));
    assert!(has("op1", "drive", "accepted"));
    assert!(has("op2", "take_lease", "refused"));
}

#[tokio::test]
async fn sim_without_tokens_makes_an_operator_token_readable_only_by_its_owner() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let stop = CancellationToken::new();
    let st = Station::start(Config::sim_for_tests(dir.path().into()), stop.clone()).await.unwrap();
    let path = dir.path().join("operator.token");
    let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    let token = std::fs::read_to_string(&path).unwrap().trim().to_owned();
    let url = format!("http://{}/api/v1/control/lease", st.http_addr);
    assert_eq!(
        call(reqwest::Method::POST, &url, Some(&token), Some(json!({"reason": "sim"}))).await.0,
        StatusCode::OK
    );
    stop.cancel();
    st.join().await;
}

#[tokio::test]
async fn missions_runs_logs_and_the_calculator() {
    use reqwest::Method as M;
    let (st, url, stop, _dir) = api_station().await;
    let api = |p: &str| format!("{url}/api/v1{p}");
    let pipeline = st.planned_pipeline.expect("the planned pipeline stored");
    let mission = |steps: Value| json!({"name": "t", "pipeline_id": pipeline, "steps": steps});
    // The planned profile is a stored pipeline; a bad pipeline is refused naming the section.
    let (s, b) = call(M::GET, &api(&format!("/pipelines/{pipeline}")), Some(VIEWER), None).await;
    assert_eq!((s, b["length_m"].as_f64()), (StatusCode::OK, Some(1500.0)));
    let (s, b) = call(
        M::POST,
        &api("/pipelines"),
        Some(OP1),
        Some(json!({"name": "wide", "sections": [{"length_m": 100.0, "diameter_mm": 1400.0}, {"length_m": 100.0, "diameter_mm": 1500.0}]})),
    )
    .await;
    assert_eq!(
        (s, b["field"].as_str(), b["max"].as_f64()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("sections[1].diameter_mm"), Some(1400.0))
    );
    // Out of the robot's limits, out of the profile: 422 naming the step's field; nothing stored.
    let (s, b) = call(
        M::POST,
        &api("/missions"),
        Some(OP1),
        Some(mission(json!([{"kind": "advance", "to_m": 30.0, "speed_m_min": 7.0}]))),
    )
    .await;
    assert_eq!(
        (s, b["field"].as_str(), b["max"].as_f64()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("steps[0].speed_m_min"), Some(5.0))
    );
    let (s, b) = call(M::POST, &api("/missions"), Some(OP1), Some(mission(json!([{"kind": "clean", "from_m": 0.0, "to_m": 2000.0, "speed_m_min": 3.0, "arm_rpm": 20.0, "jet_pressure_bar": 150.0}])))).await;
    assert_eq!(
        (s, b["field"].as_str(), b["max"].as_f64()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("steps[0].to_m"), Some(1500.0))
    );
    let (s, b) = call(M::POST, &api("/missions"), Some(OP1), Some(mission(json!([{"kind": "clean", "from_m": 0.0, "to_m": 20.0, "speed_m_min": 3.0, "arm_rpm": 40.0, "jet_pressure_bar": 150.0}])))).await;
    assert_eq!((s, b["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("steps[0].arm_rpm")));
    let (_, listed) = call(M::GET, &api("/missions"), Some(VIEWER), None).await;
    assert_eq!(listed, json!([]), "nothing stored");
    let (s, m) = call(
        M::POST,
        &api("/missions"),
        Some(OP1),
        Some(mission(json!([{"kind": "advance", "to_m": 30.0, "speed_m_min": 5.0}]))),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{m}");
    let start = api(&format!("/missions/{}/start", m["id"]));
    // The lease first.
    assert_eq!(call(M::POST, &start, Some(OP1), None).await.0, StatusCode::CONFLICT);
    assert!(st.control.snapshot.borrow().mission.is_none(), "nothing started");
    call(M::POST, &api("/control/lease"), Some(OP1), Some(json!({"reason": "mission"}))).await;
    // A good mission runs.
    let (s, b) = call(M::POST, &start, Some(OP1), None).await;
    assert_eq!((s, b["run_id"].as_i64()), (StatusCode::OK, Some(1)), "{b}");
    assert_eq!(call(M::POST, &start, Some(OP1), None).await.0, StatusCode::CONFLICT, "one run at a time");
    let runs = eventually(Duration::from_secs(10), "the run listed", || async {
        let (_, r) = call(M::GET, &api("/runs"), Some(VIEWER), None).await;
        if r.as_array().is_some_and(|a| !a.is_empty()) { Ok(r) } else { Err(r) }
    })
    .await;
    assert_eq!(runs[0]["state"], "running");
    let (s, b) = call(M::GET, &api("/runs/1"), Some(VIEWER), None).await;
    assert_eq!((s, b["progress"]["state"].as_str()), (StatusCode::OK, Some("running")));
    assert_eq!(call(M::GET, &api("/runs/9"), Some(VIEWER), None).await.0, StatusCode::NOT_FOUND);
    assert_eq!(
        call(M::POST, &api("/runs/1/pause"), Some(OP2), None).await.0,
        StatusCode::CONFLICT,
        "not the lease holder"
    );
    assert_eq!(call(M::POST, &api("/runs/1/pause"), Some(OP1), None).await.0, StatusCode::OK);
    until(&url, Duration::from_secs(5), "paused", |s| s["control"]["mission"]["state"] == "paused").await;
    assert_eq!(call(M::POST, &api("/runs/1/resume"), Some(OP1), None).await.0, StatusCode::OK);
    until(&url, Duration::from_secs(5), "running again", |s| s["control"]["mission"]["state"] == "running")
        .await;
    assert_eq!(call(M::POST, &api("/runs/1/abort"), Some(OP1), None).await.0, StatusCode::OK);
    until(&url, Duration::from_secs(5), "aborted", |s| s["control"]["mission"]["state"] == "aborted").await;
    // The run's checkpoint is a typed object (was `checkpoint_json`, a string of the core's
    // JSON in m/s), and the stored mission reads back in the API's units as it was posted.
    let aborted = eventually(Duration::from_secs(5), "the abort in the run's checkpoint", || async {
        let (_, r) = call(M::GET, &api("/runs"), Some(VIEWER), None).await;
        if r[0]["checkpoint"]["state"] == "aborted" { Ok(r[0].clone()) } else { Err(r) }
    })
    .await;
    assert!(aborted.get("checkpoint_json").is_none(), "{aborted}");
    let cp = &aborted["checkpoint"];
    assert_eq!((cp["step"].as_u64(), cp["steps"].as_u64()), (Some(0), Some(1)), "{aborted}");
    assert!(cp["reason"].as_str().is_some_and(|r| !r.is_empty()), "{aborted}");
    let (_, listed) = call(M::GET, &api("/missions"), Some(VIEWER), None).await;
    assert_eq!(
        listed[0]["steps"],
        json!([{"kind": "advance", "to_m": 30.0, "speed_m_min": 5.0}]),
        "{listed}"
    );
    // Logs.
    let (s, b) = call(M::GET, &api("/events?severity=bogus"), Some(VIEWER), None).await;
    assert_eq!((s, b["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("severity")));
    assert_eq!(call(M::GET, &api("/events?severity=info"), Some(VIEWER), None).await.0, StatusCode::OK);
    let (_, a) = eventually(Duration::from_secs(5), "the abort audited", || async {
        let r = call(M::GET, &api("/audit"), Some(VIEWER), None).await;
        if r.1.as_array().is_some_and(|a| a.iter().any(|x| x["action"] == "abort")) {
            Ok(r)
        } else {
            Err(r.1)
        }
    })
    .await;
    assert!(a.as_array().unwrap().iter().any(|x| x["action"] == "start_mission"
        && x["who"] == "op1"
        && x["result"].as_str().unwrap().starts_with("refused")));
    assert_eq!(call(M::GET, &api("/runs/1/history"), None, None).await.0, StatusCode::UNAUTHORIZED);
    assert_eq!(call(M::GET, &api("/runs/1/history"), Some(VIEWER), None).await.0, StatusCode::OK);
    assert_eq!(call(M::GET, &api("/runs/1/recordings"), Some(VIEWER), None).await.0, StatusCode::OK);
    // The calculator: same numbers as robot-stub analyze; bad geometry named.
    let (s, b) = call(
        M::GET,
        &api("/analysis?diameter_mm=1400&compression_mm=31.219&tether_m=1500"),
        Some(VIEWER),
        None,
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    assert!((b["traction_n"].as_f64().unwrap() - 6865.19).abs() < 1.0);
    assert!((b["tether_load_n"].as_f64().unwrap() - 3648.7).abs() < 0.1);
    let (s, b) = call(M::GET, &api("/analysis?diameter_mm=1500"), Some(VIEWER), None).await;
    assert_eq!(
        (s, b["field"].as_str(), b["max"].as_f64()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("diameter_mm"), Some(1400.0))
    );
    stop.cancel();
    st.join().await;
}

async fn ws_connect(
    addr: std::net::SocketAddr,
    query: &str,
    recv_buffer: Option<u32>,
) -> tokio_tungstenite::WebSocketStream<tokio::net::TcpStream> {
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    if let Some(b) = recv_buffer {
        sock.set_recv_buffer_size(b).unwrap();
    }
    let stream = sock.connect(addr).await.unwrap();
    let (ws, _) =
        tokio_tungstenite::client_async(format!("ws://{addr}/api/v1/ws?{query}"), stream).await.unwrap();
    ws
}

#[tokio::test]
async fn twenty_websocket_clients_one_stuck_the_others_and_the_control_loop_unaffected() {
    use futures::StreamExt;
    let (st, url, stop, _dir) = api_station().await;
    let addr = st.http_addr;
    // A token is required: none, a bad one.
    assert!(tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/ws")).await.is_err());
    assert!(
        tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/ws?token=bad-bad-bad-bad-bad"))
            .await
            .is_err()
    );
    // The subprotocol form, as a browser sends it.
    let mut req = tokio_tungstenite::tungstenite::client::IntoClientRequest::into_client_request(format!(
        "ws://{addr}/api/v1/ws"
    ))
    .unwrap();
    req.headers_mut().insert("sec-websocket-protocol", format!("bearer.{VIEWER}").parse().unwrap());
    let (mut proto_client, resp) = tokio_tungstenite::connect_async(req).await.unwrap();
    assert_eq!(resp.headers()["sec-websocket-protocol"], format!("bearer.{VIEWER}"));
    assert!(tokio::time::timeout(Duration::from_secs(5), proto_client.next()).await.unwrap().is_some());

    // One client that never reads, with a tiny receive buffer, at 50 Hz.
    let stuck = ws_connect(addr, &format!("token={VIEWER}&rate_hz=50"), Some(4096)).await;
    let mut readers = Vec::new();
    for _ in 0..19 {
        readers.push(ws_connect(addr, &format!("token={VIEWER}&rate_hz=10"), None).await);
    }
    let window = Duration::from_secs(3);
    let counts = futures::future::join_all(readers.into_iter().map(|mut ws| async move {
        // What queued while the other clients connected is read first, and not counted: the
        // window measures the rate, not how long connecting took on a loaded machine.
        while let Ok(Some(Ok(_))) = tokio::time::timeout(Duration::from_millis(2), ws.next()).await {}
        let mut n = 0;
        let end = tokio::time::Instant::now() + window;
        while let Ok(Some(Ok(m))) = tokio::time::timeout_at(end, ws.next()).await {
            let v: Value = serde_json::from_str(m.to_text().unwrap()).unwrap();
            if v["type"] == "telemetry" {
                n += 1;
            }
        }
        n
    }))
    .await;
    eprintln!("telemetry messages in 3 s per reading client at 10 Hz: {counts:?}");
    assert!(counts.iter().all(|&n| (24..=32).contains(&n)), "{counts:?}");
    // The control loop kept its timing: the link stayed up, the robot saw every heartbeat.
    let s = status(&url).await.unwrap();
    assert_eq!(link_state(&s), "up");
    assert!(st.sim.as_ref().unwrap().borrow().failsafes.is_empty(), "no link-loss failsafe on the robot");
    // The stuck client, once it reads, is told it missed ticks.
    let mut stuck = stuck;
    let told = tokio::time::timeout(Duration::from_secs(10), async {
        while let Some(Ok(m)) = stuck.next().await {
            if m.to_text().is_ok_and(|t| t.contains("\"missed\"")) {
                return true;
            }
        }
        false
    })
    .await
    .unwrap_or(false);
    assert!(told, "the slow client was told it missed messages");
    stop.cancel();
    tokio::time::timeout(Duration::from_secs(10), st.join())
        .await
        .expect("the station stops with WebSocket clients connected");
}

#[tokio::test]
async fn status_and_the_websocket_carry_the_winch_measured_and_commanded() {
    use futures::StreamExt;
    let (st, url, stop, _dir) = api_station().await;
    // Reversing by hand: the core hauls in at the robot's speed whatever the operator's mode
    // (auto), and says so.
    let lease = json!({"reason": "winch view"});
    assert_eq!(
        call(reqwest::Method::POST, &format!("{url}/api/v1/control/lease"), Some(OP1), Some(lease)).await.0,
        200
    );
    // Into the pipe first: the robot does not reverse out of the entrance.
    // (Held as a console holds its Drive button: a hand drive stops unless renewed.)
    let _held = hold_by_hand(&url, OP1).await;
    let fwd = json!({"velocity_m_min": 5.0, "hold_s": 2.0});
    let (s, b) =
        call(reqwest::Method::POST, &format!("{url}/api/v1/robot/drive"), Some(OP1), Some(fwd)).await;
    assert_eq!(s, 200, "{b}");
    until(&url, Duration::from_secs(20), "a metre and a half in", |s| {
        s["telemetry"]["odometry_m"].as_f64() > Some(1.5)
    })
    .await;
    let drive = json!({"velocity_m_min": -2.0, "hold_s": 2.0});
    let (s, b) =
        call(reqwest::Method::POST, &format!("{url}/api/v1/robot/drive"), Some(OP1), Some(drive)).await;
    assert_eq!(s, 200, "{b}");
    let (s, _) = until(&url, Duration::from_secs(10), "the winch hauling in, reported", |s| {
        s["winch"]["commanded"] == "speed" && s["winch"]["commanded_speed_m_min"].as_f64() < Some(-1.0)
    })
    .await;
    let w = &s["winch"];
    for f in ["payout_m", "line_speed_m_min", "tension_n", "slack_m", "commanded_speed_m_min"] {
        assert!(w[f].is_number(), "/status winch.{f}: {w}");
    }
    assert_eq!(w["mode"], "auto", "the operator's choice is kept apart from what is commanded");
    assert!(w["faults"].is_array());

    let mut ws = ws_connect(st.http_addr, &format!("token={VIEWER}&rate_hz=10"), None).await;
    let winch = tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            let m = ws.next().await.expect("open").expect("a message");
            let v: Value = serde_json::from_str(m.to_text().unwrap()).unwrap();
            if v["type"] == "control" && v["winch"].is_object() {
                return v["winch"].clone();
            }
        }
    })
    .await
    .expect("a control message with the winch");
    for f in ["payout_m", "line_speed_m_min", "tension_n", "slack_m"] {
        assert!(winch[f].is_number(), "WebSocket winch.{f}: {winch}");
    }
    assert_eq!(winch["commanded"], "speed");
    let (s, _) = call(reqwest::Method::POST, &format!("{url}/api/v1/robot/stop"), Some(OP1), None).await;
    assert_eq!(s, 200);
    drop(ws);
    stop.cancel();
    st.join().await;
}

#[tokio::test]
async fn opening_the_jet_needs_a_pressure() {
    let (st, url, stop, _dir) = api_station().await;
    let api = |p: &str| format!("{url}/api/v1{p}");
    let lease = json!({"reason": "jet"});
    assert_eq!(call(reqwest::Method::POST, &api("/control/lease"), Some(OP1), Some(lease)).await.0, 200);
    for body in [json!({"on": true}), json!({"on": true, "pressure_bar": 0.0})] {
        let (s, b) = call(reqwest::Method::POST, &api("/robot/jet"), Some(OP1), Some(body.clone())).await;
        assert_eq!(
            (s, b["field"].as_str()),
            (StatusCode::UNPROCESSABLE_ENTITY, Some("pressure_bar")),
            "{body}: {b}"
        );
    }
    let (s, b) = call(reqwest::Method::POST, &api("/robot/jet"), Some(OP1), Some(json!({"on": false}))).await;
    assert_eq!(s, StatusCode::OK, "closing needs none: {b}");
    stop.cancel();
    st.join().await;
}

#[tokio::test]
async fn the_websocket_sends_at_the_rate_asked_and_its_first_sample_skips_nothing() {
    use futures::StreamExt;
    let (st, url, stop, _dir) = api_station().await;
    let api = |p: &str| format!("{url}/api/v1{p}");
    assert_eq!(
        call(reqwest::Method::POST, &api("/control/lease"), Some(OP1), Some(json!({"reason": "ws"}))).await.0,
        200
    );
    // Driving makes the core's state change every control period (held as a console holds it).
    let _held = hold_by_hand(&url, OP1).await;
    let (s, b) = call(
        reqwest::Method::POST,
        &api("/robot/drive"),
        Some(OP1),
        Some(json!({"velocity_m_min": 2.0, "hold_s": 2.0})),
    )
    .await;
    assert_eq!(s, 200, "{b}");
    until(&url, Duration::from_secs(5), "moving", |s| s["telemetry"]["speed_m_min"].as_f64() > Some(0.5))
        .await;
    let mut ws = ws_connect(st.http_addr, &format!("token={VIEWER}&rate_hz=2"), None).await;
    let mut seen: Vec<Value> = Vec::new();
    let window = Duration::from_secs(3);
    let _ = tokio::time::timeout(window, async {
        while let Some(Ok(m)) = ws.next().await {
            seen.push(serde_json::from_str(m.to_text().unwrap()).unwrap());
        }
    })
    .await;
    let count = |t: &str| seen.iter().filter(|v| v["type"] == t).count();
    let (telemetry, control, link) = (count("telemetry"), count("control"), count("link"));
    eprintln!(
        "in 3 s at rate_hz=2: {telemetry} telemetry, {control} control, {link} link, {} in all",
        seen.len()
    );
    assert_eq!(seen[0]["type"], "lease", "the lease is told first: {}", seen[0]);
    let first = seen.iter().find(|v| v["type"] == "telemetry").expect("telemetry");
    // Skipped counts the samples since the last message to this client: at first, since it
    // connected (was: every sample since the station started); then the robot's rate / 2 Hz.
    assert!(
        first["skipped"].as_u64() <= Some(2),
        "the first sample skips only what came since connecting: {first}"
    );
    let later: Vec<_> = seen
        .iter()
        .filter(|v| v["type"] == "telemetry")
        .skip(1)
        .map(|v| v["skipped"].as_u64().unwrap())
        .collect();
    assert!(later.iter().all(|s| *s >= 10), "skipped per message at 2 Hz: {later:?}");
    assert!((5..=8).contains(&telemetry), "telemetry at 2 Hz: {telemetry}");
    assert!((5..=8).contains(&control), "the core's state at most once a tick: {control}");
    assert!((5..=8).contains(&link), "the link's state twice a second: {link}");
    let l = seen.iter().find(|v| v["type"] == "link").unwrap();
    assert_eq!(l["link"]["state"], "up");
    assert!(l["telemetry_age_ms"].as_f64().is_some_and(|a| a < 1000.0), "{l}");
    let c = seen.iter().find(|v| v["type"] == "control").unwrap();
    assert!(c["alarms"].is_array() && c["link_up"] == true, "{c}");
    let _ = call(reqwest::Method::POST, &api("/robot/stop"), Some(OP1), None).await;
    drop(ws);
    stop.cancel();
    st.join().await;
}

/// Found in review: an upgraded WebSocket left the server's connection counts, so one token
/// could open sockets without bound (and take every descriptor, the e-stop's included). Since
/// issue 24 they count against their token's share (an address's would lock an operator
/// behind the same proxy out).
#[tokio::test]
async fn websockets_count_against_their_tokens_share() {
    let (st, url, stop, _dir) = api_station().await;
    let addr = st.http_addr;
    let mut open = Vec::new();
    let mut refused = 0;
    for _ in 0..80 {
        let Ok(stream) = tokio::net::TcpStream::connect(addr).await else {
            refused += 1;
            continue;
        };
        match tokio_tungstenite::client_async(
            format!("ws://{addr}/api/v1/ws?token={VIEWER}&rate_hz=1"),
            stream,
        )
        .await
        {
            Ok((ws, _)) => open.push(ws),
            Err(_) => refused += 1,
        }
    }
    eprintln!("80 WebSockets from one address: {} open, {refused} refused", open.len());
    assert_eq!(open.len(), station::http::serve::WS_PER_TOKEN, "{} open", open.len());
    assert_eq!(refused, 80 - station::http::serve::WS_PER_TOKEN, "{refused} refused");
    // Closing them gives the places back.
    drop(open);
    eventually(Duration::from_secs(10), "a WebSocket accepted again", || async {
        let stream = tokio::net::TcpStream::connect(addr).await.map_err(|e| e.to_string())?;
        tokio_tungstenite::client_async(format!("ws://{addr}/api/v1/ws?token={VIEWER}&rate_hz=1"), stream)
            .await
            .map(|_| ())
            .map_err(|e| e.to_string())
    })
    .await;
    let _ = url;
    stop.cancel();
    st.join().await;
}

/// Issue 14: the dry run through the API, and a start that it refuses (409 naming the chainage)
/// unless an operator overrides with a reason, which the audit keeps; bends through the
/// pipelines API, refused naming the section when tighter than the robot can pass.
#[tokio::test]
async fn a_dry_run_predicts_the_mission_and_a_stalling_one_is_refused_at_start_unless_overridden() {
    use reqwest::Method as M;
    let (st, url, stop, _dir) = api_station().await;
    let api = |p: &str| format!("{url}/api/v1{p}");
    // A bend tighter than the robot's 2.0 m is refused naming the section.
    let tight = json!({"name": "tight", "sections": [
        {"length_m": 100.0, "diameter_mm": 1400.0},
        {"bend_deg": 90.0, "bend_radius_m": 1.5, "bend_plane": "right", "diameter_mm": 1400.0}]});
    let (s, b) = call(M::POST, &api("/pipelines"), Some(OP1), Some(tight)).await;
    assert_eq!(
        (s, b["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("sections[1].bend_radius_m")),
        "{b}"
    );
    // A straight after a vertical bend must carry the slope the bend ends on.
    let sag = json!({"name": "sag", "sections": [
        {"length_m": 100.0, "diameter_mm": 1400.0},
        {"bend_deg": 10.0, "bend_radius_m": 20.0, "bend_plane": "sag", "diameter_mm": 1400.0},
        {"length_m": 100.0, "diameter_mm": 1400.0, "slope_deg": 0.0}]});
    let (s, b) = call(M::POST, &api("/pipelines"), Some(OP1), Some(sag)).await;
    assert_eq!(
        (s, b["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("sections[2].slope_deg")),
        "{b}"
    );
    assert!(b["error"].as_str().unwrap().contains("sag bend before it, which ends on 10.00°"), "{b}");
    // Two right-angle bends and a tuberculated stretch: stored and returned with the bends placed.
    let bends = json!({"name": "bends", "sections": [
        {"length_m": 200.0, "diameter_mm": 1400.0},
        {"bend_deg": 90.0, "bend_radius_m": 2.1, "bend_plane": "right", "diameter_mm": 1400.0},
        {"length_m": 100.0, "diameter_mm": 1400.0, "tether_mu": 0.3},
        {"bend_deg": 90.0, "bend_radius_m": 2.1, "bend_plane": "left", "diameter_mm": 1400.0},
        {"length_m": 100.0, "diameter_mm": 1400.0}]});
    let (s, b) = call(M::POST, &api("/pipelines"), Some(OP1), Some(bends)).await;
    assert_eq!(s, StatusCode::CREATED, "{b}");
    assert_eq!(b["bends"].as_array().map(Vec::len), Some(2), "{b}");
    assert!((b["bends"][0]["from_m"].as_f64().unwrap() - 200.0).abs() < 1e-9, "{b}");
    assert_eq!(b["sections"][2]["tether_mu"], 0.3);

    // The planned (level) pipeline: a short mission completes in the dry run.
    let pipeline = st.planned_pipeline.expect("the planned pipeline stored");
    let (s, m) = call(
        M::POST,
        &api("/missions"),
        Some(OP1),
        Some(json!({"name": "short", "pipeline_id": pipeline,
        "steps": [{"kind": "advance", "to_m": 20.0, "speed_m_min": 4.0}]})),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{m}");
    let (s, d) = call(M::POST, &api(&format!("/missions/{}/dry-run", m["id"])), Some(VIEWER), None).await;
    assert_eq!(s, StatusCode::OK, "{d}");
    assert_eq!(d["outcome"], "completes", "{d}");
    let dur = d["duration_s"].as_f64().unwrap();
    assert!((dur - 300.0).abs() < 10.0, "20 m at 4 m/min: {dur} s");
    assert_eq!(d["steps"].as_array().map(Vec::len), Some(1));
    for f in ["least_margin_n", "max_tether_tension_n", "min_voltage_v", "energy_kwh"] {
        assert!(d[f].as_f64().is_some_and(|v| v > 0.0), "{f}: {d}");
    }

    // A climb the robot cannot make: the dry run stalls, the start is refused naming where.
    let climb = json!({"name": "climb", "sections": [
        {"length_m": 100.0, "diameter_mm": 1400.0},
        {"length_m": 500.0, "diameter_mm": 1400.0, "slope_deg": 20.0}]});
    let (s, p) = call(M::POST, &api("/pipelines"), Some(OP1), Some(climb)).await;
    assert_eq!(s, StatusCode::CREATED, "{p}");
    let (s, m) = call(
        M::POST,
        &api("/missions"),
        Some(OP1),
        Some(json!({"name": "up", "pipeline_id": p["id"],
        "steps": [{"kind": "advance", "to_m": 600.0, "speed_m_min": 5.0}]})),
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{m}");
    let id = m["id"].as_i64().unwrap();
    let (s, d) = call(M::POST, &api(&format!("/missions/{id}/dry-run")), Some(VIEWER), None).await;
    assert_eq!((s, d["outcome"].as_str()), (StatusCode::OK, Some("stalls")), "{d}");
    let stall = d["stall_chainage_m"].as_f64().expect("a stall chainage");
    assert!(stall > 100.0 && stall < 600.0, "{stall}");
    let (s, b) = call(M::POST, &api("/control/lease"), Some(OP1), Some(json!({"reason": "dry run"}))).await;
    assert_eq!(s, StatusCode::OK, "{b}");
    let (s, b) = call(M::POST, &api(&format!("/missions/{id}/start")), Some(OP1), None).await;
    assert_eq!((s, b["code"].as_str()), (StatusCode::CONFLICT, Some("dry_run_stalls")), "{b}");
    let reason = b["reason"].as_str().unwrap();
    assert!(reason.contains(&format!("{stall:.1} m")), "names the chainage: {reason}");
    assert!(status(&url).await.unwrap()["control"]["mission"].is_null(), "nothing started");
    let (s, b) = call(
        M::POST,
        &api(&format!("/missions/{id}/start")),
        Some(OP1),
        Some(json!({"override_reason": "\u{1b}"})),
    )
    .await;
    assert_eq!((s, b["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("override_reason")), "{b}");
    let why = "survey: drive to the slope and stop short, traction checked by hand";
    let (s, b) = call(
        M::POST,
        &api(&format!("/missions/{id}/start")),
        Some(OP1),
        Some(json!({"override_reason": why})),
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{b}");
    // (The audit row is written by the store's writer, which commits every 50 ms.)
    let starts = eventually(Duration::from_secs(5), "the override audited", || async {
        let (_, audit) = call(M::GET, &api("/audit"), Some(VIEWER), None).await;
        let starts: Vec<Value> =
            audit.as_array().unwrap().iter().filter(|a| a["action"] == "start_mission").cloned().collect();
        let overridden =
            starts.iter().any(|a| a["result"] == "accepted" && a["detail"].as_str().unwrap().contains(why));
        if overridden { Ok(starts) } else { Err(starts) }
    })
    .await;
    assert!(starts.iter().any(|a| a["result"].as_str().unwrap().contains("dry run stalls")), "{starts:?}");
    let (s, _) = call(M::POST, &api("/estop"), Some(OP1), None).await;
    assert_eq!(s, StatusCode::OK);
    stop.cancel();
    st.join().await;
}

/// Issue 25: events come on the WebSocket as they are logged (the page polled `/events` every
/// 2 s), the latest of them at connection; the messages are the OpenAPI document's
/// `WsMessage`, a schema per kind, and telemetry carries the station's clock for the plots.
#[tokio::test]
async fn events_arrive_on_the_websocket_as_they_are_logged_and_every_message_is_in_the_document() {
    let (st, url, stop, _dir) = api_station().await;
    let api = |p: &str| format!("{url}/api/v1{p}");
    let mut ws = ws_connect(st.http_addr, &format!("token={VIEWER}&rate_hz=5"), None).await;
    let mut seen: Vec<Value> = Vec::new();
    async fn next(ws: &mut tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>) -> Value {
        use futures::StreamExt;
        serde_json::from_str(ws.next().await.unwrap().unwrap().to_text().unwrap()).unwrap()
    }
    // At connection: the lease, then the events logged so far (the link's coming up).
    let backlog = tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            let m = next(&mut ws).await;
            seen.push(m.clone());
            if m["type"] == "events" {
                return m;
            }
        }
    })
    .await
    .expect("the latest events at connection");
    assert_eq!(seen[0]["type"], "lease", "{}", seen[0]);
    assert!(backlog["events"].as_array().is_some_and(|e| !e.is_empty()), "{backlog}");
    // An e-stop is logged; its event comes on the socket, no request needed.
    let (s, b) = call(reqwest::Method::POST, &api("/estop"), Some(OP1), None).await;
    assert_eq!(s, 200, "{b}");
    let pushed = tokio::time::timeout(Duration::from_secs(3), async {
        loop {
            let m = next(&mut ws).await;
            seen.push(m.clone());
            if m["type"] == "events"
                && m["events"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|e| e["kind"] == "emergency_stop" && e["phase"] == "raised")
            {
                return m;
            }
        }
    })
    .await
    .expect("the e-stop's event on the socket within 3 s");
    eprintln!("pushed: {pushed}");
    // The same event reaches the log (written in batches, so after the socket), as the socket
    // gave it.
    let e =
        pushed["events"].as_array().unwrap().iter().find(|e| e["kind"] == "emergency_stop").unwrap().clone();
    tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            let (_, logged) =
                call(reqwest::Method::GET, &api("/events?severity=critical"), Some(VIEWER), None).await;
            if logged.as_array().is_some_and(|l| l.contains(&e)) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
    .unwrap_or_else(|_| panic!("{e} not in the log within 5 s"));
    // Telemetry on the station's clock, the link's message too.
    let t = seen.iter().find(|m| m["type"] == "telemetry").expect("telemetry");
    let l = seen.iter().find(|m| m["type"] == "link").expect("link");
    let (rx, at) = (t["received_at_ms"].as_i64().unwrap(), l["at_ms"].as_i64().unwrap());
    assert!((rx - at).abs() < 5_000, "telemetry at {rx}, the link's now {at}");
    // Every kind seen has its schema in the document, with `type` naming it.
    let (_, doc) = call(reqwest::Method::GET, &format!("{url}/api/v1/openapi.json"), None, None).await;
    let kinds: Vec<String> = doc["components"]["schemas"]["WsMessage"]["oneOf"]
        .as_array()
        .expect("WsMessage is a oneOf")
        .iter()
        .flat_map(|v| {
            let parts = v.get("allOf").and_then(|a| a.as_array()).cloned().unwrap_or_else(|| vec![v.clone()]);
            parts.into_iter().filter_map(|p| p["properties"]["type"]["enum"][0].as_str().map(str::to_owned))
        })
        .collect();
    for kind in ["telemetry", "control", "link", "alarms", "events", "lease", "missed", "estop", "error"] {
        assert!(kinds.iter().any(|k| k == kind), "no schema for `{kind}` in {kinds:?}");
    }
    for m in &seen {
        assert!(kinds.iter().any(|k| m["type"] == k.as_str()), "a message of no kind in the document: {m}");
    }
    drop(ws);
    stop.cancel();
    st.join().await;
}

/// Issue 25: `/metrics` is OpenMetrics written by `prometheus-client`, read here by another
/// implementation (the Python `prometheus_client`'s OpenMetrics parser, Debian's package),
/// which refuses a malformed exposition; the metric names are those of before.
#[tokio::test]
async fn the_metrics_are_openmetrics_another_parser_reads() {
    let (st, url, stop, _dir) = api_station().await;
    // (The round trip is there once the first ping came back.)
    let (ct, text) = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            let r = reqwest::Client::new()
                .get(format!("{url}/api/v1/metrics"))
                .bearer_auth(VIEWER)
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), 200);
            let ct = r.headers()[reqwest::header::CONTENT_TYPE].to_str().unwrap().to_owned();
            let text = r.text().await.unwrap();
            if text.contains("station_link_rtt_seconds ") {
                return (ct, text);
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    })
    .await
    .expect("a round trip in the metrics within 10 s");
    assert!(ct.starts_with("application/openmetrics-text; version=1.0.0"), "{ct}");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("metrics.txt");
    std::fs::write(&file, &text).unwrap();
    let script = "import json, sys\n\
        from prometheus_client.openmetrics.parser import text_string_to_metric_families as parse\n\
        fams = list(parse(open(sys.argv[1]).read()))\n\
        print(json.dumps({f.name: [f.type, f.unit, [s.name for s in f.samples]] for f in fams}))";
    let out = std::process::Command::new("/usr/bin/python3")
        .args(["-c", script, file.to_str().unwrap()])
        .output()
        .expect("Debian's python3 (scripts/test installs python3-prometheus-client)");
    assert!(
        out.status.success(),
        "the parser refused the exposition: {}\n{text}",
        String::from_utf8_lossy(&out.stderr)
    );
    let fams: Value = serde_json::from_slice(&out.stdout).unwrap();
    for (name, kind, sample) in [
        ("station_link_up", "gauge", "station_link_up"),
        ("station_link_frames", "counter", "station_link_frames_total"),
        ("station_link_rtt_seconds", "gauge", "station_link_rtt_seconds"),
        ("station_http_connections", "counter", "station_http_connections_total"),
        ("station_http_request_seconds", "counter", "station_http_request_seconds_total"),
        ("station_log_lines_lost", "counter", "station_log_lines_lost_total"),
        ("station_store_waiting_records", "gauge", "station_store_waiting_records"),
    ] {
        let f = &fams[name];
        assert_eq!(f[0], kind, "{name}: {f}");
        assert!(f[2].as_array().unwrap().iter().any(|s| s == sample), "{name}: {f}");
    }
    assert_eq!(fams["station_link_rtt_seconds"][1], "seconds");
    stop.cancel();
    st.join().await;
}
