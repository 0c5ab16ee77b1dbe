//! Issue 24, the field's bad days: each finding of the probe as a regression test.

use crate::harness::*;
use std::time::Duration;
use tokio::io::AsyncBufReadExt;

/// Finding 1: with standard error a pipe whose reader went away (`station … 2>&1 | head`, a
/// log shipper that died), tracing's writer panicked on the broken pipe and killed the task
/// that logged next (the link, the winch, the signal handler): `/status` said `up` with the
/// telemetry 12 s old, the e-stop answered 409 and SIGTERM was ignored. Now the lost lines are
/// counted and the station goes on, stops on SIGTERM and exits 0.
#[tokio::test]
async fn a_closed_log_pipe_loses_lines_not_the_station() {
    let dir = tempfile::tempdir().unwrap();
    let mission = dir.path().join("mission.json");
    // A mission logs as it goes (steps, the winch): lines keep coming after the pipe closed.
    std::fs::write(&mission, r#"[{"kind": "advance", "to_m": 300.0, "speed_m_min": 5}]"#).unwrap();
    let data = dir.path().join("data");
    let mut child = tokio::process::Command::new(bin("station"))
        .args(["--sim", "--speedup", "20", "--http", "127.0.0.1:0", "--data-dir", data.to_str().unwrap()])
        .args(["--mission", mission.to_str().unwrap()])
        .env("RUST_LOG", "debug,sqlx=warn,hyper=warn,h2=warn,tower=warn")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut out = tokio::io::BufReader::new(child.stdout.take().unwrap()).lines();
    let url = tokio::time::timeout(Duration::from_secs(20), async {
        while let Some(l) = out.next_line().await.unwrap() {
            if let Some(rest) = l.strip_prefix("station listening on ") {
                return rest.trim().trim_end_matches('/').to_owned();
            }
        }
        panic!("the station ended before it listened");
    })
    .await
    .expect("listening within 20 s");
    // The reader of its standard error reads one line and goes away, as `| head -1` does.
    let mut err = tokio::io::BufReader::new(child.stderr.take().unwrap()).lines();
    let _first = tokio::time::timeout(Duration::from_secs(10), err.next_line()).await.unwrap().unwrap();
    drop(err);
    let token = std::fs::read_to_string(data.join("operator.token")).unwrap().trim().to_owned();
    register_token(&url, &token);
    // (stdout is drained, so that it never fills.)
    tokio::spawn(async move { while let Ok(Some(_)) = out.next_line().await {} });

    // The station lives on: the robot's clock goes on 30 s (the link's log lines lost meanwhile).
    let t0 =
        robot_time(&until(&url, Duration::from_secs(10), "telemetry", |s| robot_time(s).is_some()).await.0)
            .unwrap();
    until(&url, Duration::from_secs(20), "the robot's clock 30 s on with the link up", |s| {
        link_state(s) == "up" && robot_time(s).is_some_and(|t| t > t0 + 30.0)
    })
    .await;
    // Lines are lost (the pipe is closed), and counted.
    let lost = eventually(Duration::from_secs(20), "log lines counted as lost", || async {
        let text = get_as_harness(&url, "/api/v1/metrics")
            .await
            .ok_or("no answer")?
            .text()
            .await
            .map_err(|_| "body")?;
        let n = text
            .lines()
            .find_map(|l| l.strip_prefix("station_log_lines_lost_total "))
            .and_then(|v| v.trim().parse::<f64>().ok())
            .ok_or("no station_log_lines_lost_total")?;
        if n >= 20.0 { Ok(n) } else { Err("fewer than 20 lost") }
    })
    .await;
    assert!(lost >= 20.0);
    // The link up with fresh telemetry, the mission going, for 3 s.
    throughout(&url, Duration::from_secs(3), |s| {
        assert_eq!(link_state(s), "up", "{s}");
        let age = s["telemetry_age_ms"].as_f64().unwrap_or(f64::INFINITY);
        assert!(age < 2000.0, "telemetry {age} ms old: {}", s["link"]);
    })
    .await;
    let (code, body) = call(&url, reqwest::Method::POST, "/api/v1/estop", &token).await;
    assert_eq!(code, 200, "{body}");
    let pid = child.id().expect("running").to_string();
    assert!(std::process::Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    let exit = tokio::time::timeout(Duration::from_secs(20), child.wait())
        .await
        .expect("the station exits within 20 s of a SIGTERM")
        .unwrap();
    assert!(exit.success(), "a clean exit, not {exit}");
}

/// A request with a bearer token; the status and the body.
pub async fn call(base: &str, method: reqwest::Method, path: &str, token: &str) -> (u16, String) {
    let r = reqwest::Client::new()
        .request(method, format!("{base}{path}"))
        .bearer_auth(token)
        .timeout(Duration::from_secs(10))
        .send()
        .await
        .unwrap_or_else(|e| panic!("{path}: {e}"));
    (r.status().as_u16(), r.text().await.unwrap_or_default())
}

mod edge {
    use super::*;
    use station::Station;
    use tokio_util::sync::CancellationToken;

    const OP: &str = "edge-operator-secret-01";

    fn viewer(i: usize) -> String {
        format!("edge-viewer-secret-{i:03}")
    }

    /// A station with an operator token and 16 viewer tokens.
    async fn edge_station() -> (Station, CancellationToken, tempfile::TempDir) {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = test_config(dir.path().into());
        let mut tokens = format!("op:operator:{OP},harness:viewer:{HARNESS_SECRET}");
        for i in 0..16 {
            tokens.push_str(&format!(",v{i}:viewer:{}", viewer(i)));
        }
        cfg.tokens = Some(tokens);
        let stop = CancellationToken::new();
        let st = Station::start(cfg, stop.clone()).await.unwrap();
        let url = format!("http://{}", st.http_addr);
        until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
        (st, stop, dir)
    }

    type Ws = tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>;

    /// A WebSocket from `from` with `token`, or none if the station refused or closed it.
    async fn ws_from(addr: std::net::SocketAddr, from: std::net::Ipv4Addr, token: &str) -> Option<Ws> {
        let sock = tokio::net::TcpSocket::new_v4().ok()?;
        sock.bind((from, 0).into()).ok()?;
        let stream = sock.connect(addr).await.ok()?;
        let url = format!("ws://{addr}/api/v1/ws?token={token}&rate_hz=1");
        match tokio::time::timeout(Duration::from_secs(5), tokio_tungstenite::client_async(url, stream)).await
        {
            Ok(Ok((ws, _))) => Some(ws),
            Ok(Err(e)) => {
                eprintln!("a WebSocket refused: {e}");
                None
            }
            Err(_) => {
                eprintln!("a WebSocket not answered within 5 s");
                None
            }
        }
    }

    /// An operator's `POST /estop` from `from`: its status (0 when the connection failed) and
    /// how long it took.
    async fn estop_from(url: &str, from: &str) -> (u16, Duration) {
        let c = reqwest::Client::builder()
            .local_address(Some(from.parse().unwrap()))
            .timeout(Duration::from_secs(5))
            .build()
            .unwrap();
        let t = std::time::Instant::now();
        let code = match c.post(format!("{url}/api/v1/estop")).bearer_auth(OP).send().await {
            Ok(r) => r.status().as_u16(),
            Err(e) => {
                eprintln!("the e-stop's request failed: {e}");
                0
            }
        };
        (code, t.elapsed())
    }

    /// The e-stop on an open console WebSocket: the answer's text, within 1 s.
    async fn estop_on(ws: &mut Ws) -> serde_json::Value {
        use futures::{SinkExt, StreamExt};
        ws.send(tokio_tungstenite::tungstenite::Message::Text(r#"{"type":"estop"}"#.into())).await.unwrap();
        tokio::time::timeout(Duration::from_secs(1), async {
            while let Some(Ok(m)) = ws.next().await {
                if let tokio_tungstenite::tungstenite::Message::Text(t) = m {
                    let v: serde_json::Value = serde_json::from_str(&t).unwrap();
                    if v["type"] == "estop" {
                        return v;
                    }
                }
            }
            panic!("the console's socket closed before the e-stop's answer");
        })
        .await
        .expect("the e-stop answered on the open socket within 1 s")
    }

    /// Finding 2, the first load: viewers' WebSockets from one address (every client is
    /// 127.0.0.1 behind the same-host TLS proxy) took that address's 64 places, and an
    /// operator's e-stop from it was reset. Here 4 viewer tokens ask 128 from 127.0.0.1.
    #[tokio::test]
    async fn viewer_websockets_from_the_operators_address_leave_the_estop_answered() {
        let (st, stop, _dir) = edge_station().await;
        let (addr, url) = (st.http_addr, format!("http://{}", st.http_addr));
        let local = std::net::Ipv4Addr::LOCALHOST;
        let mut console = ws_from(addr, local, OP).await.expect("the operator's console connects");
        let mut open = Vec::new();
        for i in 0..128 {
            if let Some(ws) = ws_from(addr, local, &viewer(i % 4)).await {
                open.push(ws);
            }
        }
        eprintln!("128 viewer WebSockets asked from 127.0.0.1: {} open", open.len());
        let (code, took) = estop_from(&url, "127.0.0.1").await;
        assert_eq!(code, 200, "the operator's e-stop from the same address");
        assert!(took < Duration::from_secs(1), "answered in {took:?}");
        let t = std::time::Instant::now();
        let on_ws = estop_on(&mut console).await;
        eprintln!(
            "beside them: POST /estop 200 in {took:?}, the console's WebSocket e-stop in {:?}",
            t.elapsed()
        );
        assert_eq!(on_ws["result"], "done", "{on_ws}");
        drop(open);
        stop.cancel();
        st.join().await;
    }

    /// Finding 2, the second load: 1023 viewer WebSockets from 16 addresses filled the
    /// 1024-connection cap and a fresh e-stop connection was reset for everyone.
    #[tokio::test]
    async fn a_thousand_viewer_websockets_from_sixteen_addresses_leave_the_estop_answered() {
        let (st, stop, _dir) = edge_station().await;
        let (addr, url) = (st.http_addr, format!("http://{}", st.http_addr));
        let mut console =
            ws_from(addr, std::net::Ipv4Addr::LOCALHOST, OP).await.expect("the operator's console connects");
        let mut open = Vec::new();
        let mut refused = 0;
        for i in 0..1023 {
            let from = std::net::Ipv4Addr::new(127, 0, 0, 1 + (i % 16) as u8);
            match ws_from(addr, from, &viewer(i % 16)).await {
                Some(ws) => open.push(ws),
                None => refused += 1,
            }
        }
        eprintln!("1023 viewer WebSockets from 16 addresses: {} open, {refused} refused", open.len());
        for from in ["127.0.0.1", "127.0.0.7", "127.0.0.99"] {
            let (code, took) = estop_from(&url, from).await;
            assert_eq!(code, 200, "the operator's e-stop from {from}");
            assert!(took < Duration::from_secs(1), "answered from {from} in {took:?}");
            eprintln!("beside them: POST /estop from {from}: 200 in {took:?}");
        }
        let t = std::time::Instant::now();
        let on_ws = estop_on(&mut console).await;
        eprintln!("beside them: the console's WebSocket e-stop in {:?}", t.elapsed());
        assert_eq!(on_ws["result"], "done", "{on_ws}");
        // A viewer beyond its role's share is told why, in words.
        let sock = tokio::net::TcpStream::connect(addr).await.unwrap();
        let refusal = tokio_tungstenite::client_async(
            format!("ws://{addr}/api/v1/ws?token={}&rate_hz=1", viewer(3)),
            sock,
        )
        .await
        .expect_err("no more viewer WebSockets");
        match refusal {
            tokio_tungstenite::tungstenite::Error::Http(r) => {
                assert_eq!(r.status().as_u16(), 503);
                let body: serde_json::Value =
                    serde_json::from_slice(r.body().as_deref().unwrap_or_default()).unwrap();
                assert_eq!(body["code"], "capacity", "{body}");
            }
            other => panic!("refused without an answer: {other}"),
        }
        drop(open);
        stop.cancel();
        st.join().await;
    }

    /// Finding 2: only request heads had a timeout; a body trickled a byte at a time kept its
    /// connection for over 40 s. Now the body must arrive within 10 s: 408, named, closed.
    #[tokio::test]
    async fn a_trickled_body_is_cut_at_the_body_timeout_naming_it() {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let (st, stop, _dir) = edge_station().await;
        let addr = st.http_addr;
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        let head = format!(
            "POST /api/v1/control/lease HTTP/1.1\r\nhost: x\r\nauthorization: Bearer {}\r\ncontent-type: application/json\r\ncontent-length: 200\r\n\r\n",
            viewer(0)
        );
        s.write_all(head.as_bytes()).await.unwrap();
        let t = std::time::Instant::now();
        let (mut rx, tx) = s.into_split();
        let trickle = tokio::spawn(async move {
            let mut tx = tx;
            for _ in 0..60 {
                if tx.write_all(b" ").await.is_err() {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
        });
        let mut answer = Vec::new();
        tokio::time::timeout(Duration::from_secs(20), rx.read_to_end(&mut answer))
            .await
            .expect("the connection closed within 20 s")
            .ok();
        let took = t.elapsed();
        trickle.abort();
        let text = String::from_utf8_lossy(&answer);
        eprintln!("a trickled body cut after {took:?}: {}", text.lines().next().unwrap_or(""));
        assert!(text.starts_with("HTTP/1.1 408"), "{text}");
        assert!(text.contains("\"code\":\"body_timeout\"") && text.contains("within 10 s"), "{text}");
        let limit = station::http::serve::BODY_READ_TIMEOUT;
        assert!(took >= limit && took < limit + Duration::from_secs(5), "{took:?}");
        stop.cancel();
        st.join().await;
    }

    /// Sockets from `from` that connect, send nothing, and connect again as soon as they are
    /// closed: `per` of them from each address, until the returned flag is set.
    fn holders(
        addr: std::net::SocketAddr,
        from: &[std::net::Ipv4Addr],
        per: usize,
    ) -> std::sync::Arc<std::sync::atomic::AtomicBool> {
        use tokio::io::AsyncReadExt;
        let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        for ip in from {
            for _ in 0..per {
                let (ip, done) = (*ip, done.clone());
                tokio::spawn(async move {
                    while !done.load(std::sync::atomic::Ordering::Relaxed) {
                        let Ok(sock) = tokio::net::TcpSocket::new_v4() else { return };
                        if sock.bind((ip, 0).into()).is_err() {
                            return;
                        }
                        match sock.connect(addr).await {
                            Ok(mut s) => {
                                let mut b = [0u8; 64];
                                let _ = tokio::time::timeout(Duration::from_secs(30), s.read(&mut b)).await;
                            }
                            Err(_) => tokio::time::sleep(Duration::from_millis(20)).await,
                        }
                    }
                });
            }
        }
        done
    }

    /// Found by the attacker's probe of this issue: 110 sockets from 127.0.0.1 that hold a
    /// place and come back when closed (96 held: the address's 64 and the overflow's 32) made
    /// every operator's e-stop from 127.0.0.1 fail; 18 addresses × 66 did it for every address.
    /// Now a newcomer takes the place of the oldest connection not serving an operator.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn sockets_that_hold_places_and_come_back_never_keep_an_operators_estop_out() {
        let (st, stop, _dir) = edge_station().await;
        let (addr, url) = (st.http_addr, format!("http://{}", st.http_addr));
        let one = holders(addr, &[std::net::Ipv4Addr::LOCALHOST], 110);
        let many: Vec<_> = (1..=18).map(|i| std::net::Ipv4Addr::new(127, 0, 1, i)).collect();
        let spread = holders(addr, &many, 66);
        // The places are taken (the station counts the connections it closed to make room).
        eventually(Duration::from_secs(10), "the holders in place", || async {
            let m = reqwest::Client::builder()
                .local_address(Some("127.0.0.200".parse().unwrap()))
                .timeout(Duration::from_secs(2))
                .build()
                .unwrap()
                .get(format!("{url}/api/v1/metrics"))
                .bearer_auth(OP)
                .send()
                .await
                .map_err(|e| e.to_string())?
                .text()
                .await
                .map_err(|e| e.to_string())?;
            let evicted = m
                .lines()
                .find_map(|l| l.strip_prefix("station_http_connections_total{kind=\"evicted\"} "))
                .and_then(|v| v.parse::<f64>().ok())
                .unwrap_or(0.0);
            if evicted >= 100.0 { Ok(()) } else { Err(format!("{evicted} evicted")) }
        })
        .await;
        let mut took = Vec::new();
        for from in [
            "127.0.0.1",
            "127.0.0.1",
            "127.0.1.5",
            "127.0.0.1",
            "127.0.2.1",
            "127.0.0.1",
            "127.0.0.1",
            "127.0.0.1",
        ] {
            let (code, t) = estop_from(&url, from).await;
            assert_eq!(code, 200, "the operator's e-stop from {from} (after {took:?})");
            assert!(t < Duration::from_secs(1), "from {from}: {t:?}");
            took.push(t);
        }
        eprintln!("8 e-stops beside 110 holders on 127.0.0.1 and 18 × 66 elsewhere: {took:?}");
        one.store(true, std::sync::atomic::Ordering::Relaxed);
        spread.store(true, std::sync::atomic::Ordering::Relaxed);
        stop.cancel();
        st.join().await;
    }

    /// Finding 2: operators' e-stops are never refused for capacity. With every address's
    /// places and the total taken by idle connections (16 addresses × 64), an operator's
    /// e-stop is served: the oldest idle connection makes room for it.
    #[tokio::test]
    async fn with_every_place_taken_an_operators_estop_is_still_served() {
        let (st, stop, _dir) = edge_station().await;
        let (addr, url) = (st.http_addr, format!("http://{}", st.http_addr));
        let mut idle = Vec::new();
        for i in 0..(16 * station::http::serve::PER_PEER) {
            let sock = tokio::net::TcpSocket::new_v4().unwrap();
            sock.bind((std::net::Ipv4Addr::new(127, 0, 0, 1 + (i % 16) as u8), 0).into()).unwrap();
            idle.push(sock.connect(addr).await.unwrap());
        }
        // The station has taken them all (its count of accepted connections says so).
        eventually(Duration::from_secs(5), "the idle connections accepted", || async {
            let m = reqwest::Client::builder()
                .local_address(Some("127.0.0.200".parse().unwrap()))
                .build()
                .unwrap()
                .get(format!("{url}/api/v1/metrics"))
                .bearer_auth(OP)
                .send()
                .await
                .map_err(|e| e.to_string())?
                .text()
                .await
                .map_err(|e| e.to_string())?;
            if m.contains("kind=\"overflow\"} 1") || m.contains("kind=\"refused_") { Ok(()) } else { Err(m) }
        })
        .await;
        let (code, took) = estop_from(&url, "127.0.0.1").await;
        assert_eq!(code, 200, "the operator's e-stop with every place taken");
        assert!(took < Duration::from_secs(1), "{took:?}");
        let r = reqwest::Client::builder()
            .local_address(Some("127.0.0.1".parse().unwrap()))
            .build()
            .unwrap()
            .get(format!("{url}/api/v1/status"))
            .bearer_auth(viewer(0))
            .send()
            .await
            .unwrap();
        // A viewer is served too: an idle socket made room for it.
        assert_eq!(r.status(), 200);
        drop(idle);
        stop.cancel();
        st.join().await;
    }
}

/// A JSON request with the operator's token.
async fn json_call(
    url: &str,
    method: reqwest::Method,
    path: &str,
    token: &str,
    body: serde_json::Value,
) -> (u16, serde_json::Value) {
    let r = reqwest::Client::new()
        .request(method, format!("{url}/api/v1{path}"))
        .bearer_auth(token)
        .json(&body)
        .timeout(Duration::from_secs(20))
        .send()
        .await
        .unwrap();
    (r.status().as_u16(), r.json().await.unwrap_or_default())
}

/// Finding 10: a mission that completes at once (an advance to where the robot already is)
/// was answered 409 "the control task is not running", and the audit said refused, while the
/// run was made and completed. The start answers what happened.
#[tokio::test]
async fn a_mission_that_completes_at_once_is_answered_as_started() {
    use station::Station;
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = test_config(dir.path().into());
    const OP: &str = "at-once-operator-secret";
    cfg.tokens = Some(format!("op:operator:{OP},harness:viewer:{HARNESS_SECRET}"));
    let stop = tokio_util::sync::CancellationToken::new();
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let url = format!("http://{}", st.http_addr);
    until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
    let m = serde_json::json!({"name": "here", "pipeline_id": st.planned_pipeline.expect("the planned pipeline stored"),
        "steps": [{"kind": "advance", "to_m": 0.0, "speed_m_min": 5.0}]});
    let (code, made) = json_call(&url, reqwest::Method::POST, "/missions", OP, m).await;
    assert_eq!(code, 201, "{made}");
    json_call(&url, reqwest::Method::POST, "/control/lease", OP, serde_json::json!({"reason": "test"})).await;
    let (code, started) = json_call(
        &url,
        reqwest::Method::POST,
        &format!("/missions/{}/start", made["id"]),
        OP,
        serde_json::json!(null),
    )
    .await;
    assert_eq!(code, 200, "{started}");
    let run = started["run_id"].as_i64().expect("a run id");
    let (code, r) =
        json_call(&url, reqwest::Method::GET, &format!("/runs/{run}"), OP, serde_json::json!(null)).await;
    assert_eq!(code, 200, "{r}");
    let audit = eventually(Duration::from_secs(5), "the start audited", || async {
        let (_, a) = json_call(&url, reqwest::Method::GET, "/audit", OP, serde_json::json!(null)).await;
        let found =
            a.as_array().and_then(|rows| rows.iter().find(|r| r["action"] == "start_mission").cloned());
        found.ok_or(a)
    })
    .await;
    assert_eq!(audit["result"], "accepted", "{audit}");
    stop.cancel();
    st.join().await;
}

/// Finding 9: the operator token was made and printed before a configuration error (a bad
/// `--mission`); `station config check --help` took `--help` for a file name.
#[tokio::test]
async fn a_bad_configuration_makes_nothing_and_config_check_has_help() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mission = dir.path().join("mission.json");
    std::fs::write(&mission, r#"[{"kind": "advance", "to_m": 9000.0, "speed_m_min": 5}]"#).unwrap();
    let out = tokio::process::Command::new(bin("station"))
        .args(["--sim", "--http", "127.0.0.1:0", "--data-dir", data.to_str().unwrap()])
        .args(["--mission", mission.to_str().unwrap()])
        .output()
        .await
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(!out.status.success(), "refused: {stdout} {stderr}");
    assert!(stderr.contains("steps[0].to_m"), "the error names the field: {stderr}");
    assert!(!stdout.contains("operator token"), "no token printed: {stdout}");
    assert!(!data.exists(), "nothing made: {:?}", std::fs::read_dir(&data).map(|d| d.count()));
    let out = tokio::process::Command::new(bin("station"))
        .args(["config", "check", "--help"])
        .output()
        .await
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{out:?}");
    assert!(stdout.contains("Usage: station config check <FILE>"), "{stdout}");
    assert!(stdout.contains("naming the key"), "says what it does: {stdout}");
    // Issue 25: the subcommands are in `station --help` (clap's), not dispatched by hand.
    let out = tokio::process::Command::new(bin("station")).arg("--help").output().await.unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{out:?}");
    for sub in ["config", "sync", "conformance"] {
        assert!(help.lines().any(|l| l.trim_start().starts_with(sub)), "`{sub}` in --help: {help}");
    }
    let out = tokio::process::Command::new(bin("station")).args(["config", "check"]).output().await.unwrap();
    assert_eq!(out.status.code(), Some(2), "a missing FILE is a usage error: {out:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("<FILE>"), "{out:?}");
}

mod sync {
    use super::*;

    /// A fresh PostgreSQL database (the README's test command starts the server and gives its
    /// URL in `STATION_TEST_POSTGRES_URL`).
    pub async fn fleet_db(tag: &str) -> String {
        let admin = std::env::var("STATION_TEST_POSTGRES_URL")
            .expect("STATION_TEST_POSTGRES_URL (scripts/test sets it)");
        let nanos =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
        let name = format!("station_h24_{tag}_{}_{nanos}", std::process::id());
        let mut c = <sqlx::PgConnection as sqlx::Connection>::connect(&admin).await.unwrap();
        sqlx::raw_sql(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}"))).execute(&mut c).await.unwrap();
        format!("{}/{name}", admin.rsplit_once('/').unwrap().0)
    }

    /// One mission run to completion by a real station in --sim, as `crew-9`.
    async fn one_finished_run(data: &std::path::Path) {
        let mission = data.parent().unwrap().join("mission.json");
        std::fs::write(&mission, r#"[{"kind": "advance", "to_m": 1.0, "speed_m_min": 5}]"#).unwrap();
        let args =
            ["--sim", "--speedup", "10", "--station-id", "crew-9", "--mission", mission.to_str().unwrap()];
        let (mut p, url) = station(&args, data).await;
        until(&url, Duration::from_secs(60), "the run completed", |s| {
            s["control"]["mission"]["state"] == "completed"
        })
        .await;
        let _ =
            std::process::Command::new("kill").arg("-TERM").arg(p.child.id().unwrap().to_string()).status();
        let exit =
            tokio::time::timeout(Duration::from_secs(20), p.child.wait()).await.expect("stopped in 20 s");
        assert!(exit.unwrap().success());
    }

    /// A data directory with one finished run (in a temporary directory): the directory, the
    /// data directory, its recording and the recording's file name.
    async fn finished_data() -> (tempfile::TempDir, std::path::PathBuf, std::path::PathBuf, std::ffi::OsString)
    {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("good");
        one_finished_run(&good).await;
        let mcap = files(&good.join("recordings"))
            .into_iter()
            .find(|p| p.extension().is_some_and(|e| e == "mcap"))
            .expect("a recording");
        let name = mcap.file_name().unwrap().to_owned();
        (dir, good, mcap, name)
    }

    /// A copy of the data directory `good` in `dir/tag`, its rows naming its own recordings
    /// folder.
    async fn copy_case(dir: &std::path::Path, good: &std::path::Path, tag: &str) -> std::path::PathBuf {
        let d = dir.join(tag);
        copy_dir(good, &d);
        sql(
            &d,
            &format!("UPDATE recordings SET path = replace(path, '{}', '{}')", good.display(), d.display()),
        )
        .await;
        d
    }

    /// A copy of a data directory (the database and the recordings).
    fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
        std::fs::create_dir_all(to.join("recordings")).unwrap();
        for f in ["station.db", "station.db-wal", "station.db-shm"] {
            if from.join(f).exists() {
                std::fs::copy(from.join(f), to.join(f)).unwrap();
            }
        }
        for e in std::fs::read_dir(from.join("recordings")).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), to.join("recordings").join(e.file_name())).unwrap();
        }
    }

    /// `station sync`: its exit code and what it printed.
    async fn run_sync(to: &str, archive: &std::path::Path, data: &std::path::Path) -> (i32, String) {
        let out = tokio::process::Command::new(bin("station"))
            .args([
                "sync",
                "--to",
                to,
                "--archive",
                archive.to_str().unwrap(),
                "--data-dir",
                data.to_str().unwrap(),
            ])
            .output()
            .await
            .unwrap();
        let text =
            format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        (out.status.code().unwrap_or(-1), text)
    }

    async fn sql(data: &std::path::Path, q: &str) {
        let url = format!("sqlite://{}?mode=rw", data.join("station.db").display());
        let pool = sqlx::SqlitePool::connect(&url).await.unwrap();
        sqlx::raw_sql(sqlx::AssertSqlSafe(q.to_owned())).execute(&pool).await.unwrap();
        pool.close().await;
    }

    /// Every file under `dir`, recursively.
    fn files(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
        let mut out = Vec::new();
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                let p = e.path();
                if p.is_dir() { out.extend(files(&p)) } else { out.push(p) }
            }
        }
        out
    }

    /// Finding 3: sync wrote outside the archive for a station id `../../escape_rel`, and
    /// archived a recording that is a symlink to /etc/passwd and a row naming /etc/shadow. Now
    /// each is refused, named, and the sync exits non-zero.
    #[tokio::test]
    async fn sync_reads_only_the_recordings_folder_and_writes_only_the_archive() {
        let (dir, good, _, name) = finished_data().await;

        // The good one, as a control: archived, exit 0.
        let archive = dir.path().join("archive");
        let (code, said) = run_sync(&fleet_db("good").await, &archive, &good).await;
        assert_eq!(code, 0, "{said}");
        assert!(archive.join("crew-9").join(&name).exists(), "{said}");

        let case = async |tag: &str| copy_case(dir.path(), &good, tag).await;
        // A station id that climbs out of the archive.
        let escape = case("escape").await;
        sql(&escape, "UPDATE runs SET station_id = '../../escape_rel'; UPDATE recordings SET station_id = '../../escape_rel'; \
                      UPDATE events SET station_id = '../../escape_rel'; UPDATE telemetry_1hz SET station_id = '../../escape_rel'; \
                      UPDATE audit SET station_id = '../../escape_rel'; UPDATE missions SET station_id = '../../escape_rel'; \
                      UPDATE pipelines SET station_id = '../../escape_rel'").await;
        let arch = dir.path().join("a-escape").join("archive");
        let (code, said) = run_sync(&fleet_db("escape").await, &arch, &escape).await;
        assert_ne!(code, 0, "{said}");
        assert!(said.contains("1 to 63 of a-z, 0-9 and '-'"), "{said}");
        let outside: Vec<_> = files(&dir.path().join("a-escape")).into_iter().collect();
        assert!(outside.is_empty(), "nothing written: {outside:?}");
        assert!(!dir.path().join("escape_rel").exists());

        // A recording that is a symbolic link to /etc/passwd.
        let link = case("link").await;
        std::fs::remove_file(link.join("recordings").join(&name)).unwrap();
        std::os::unix::fs::symlink("/etc/passwd", link.join("recordings").join(&name)).unwrap();
        let arch = dir.path().join("a-link");
        let (code, said) = run_sync(&fleet_db("link").await, &arch, &link).await;
        assert_eq!(code, 1, "{said}");
        assert!(said.contains("is a symbolic link; not archived"), "{said}");
        assert!(files(&arch).is_empty(), "nothing archived: {:?}", files(&arch));

        // Found by the attacker's probe: a hard link to a file the station did not write, a
        // recordings folder that is a link to another, a `.part` in the archive planted as a
        // link to a file elsewhere, the station's archive folder a link to another.
        let secret = dir.path().join("secret.txt");
        std::fs::write(&secret, "not a recording").unwrap();
        let hard = case("hard").await;
        std::fs::remove_file(hard.join("recordings").join(&name)).unwrap();
        std::fs::hard_link(&secret, hard.join("recordings").join(&name)).unwrap();
        let arch = dir.path().join("a-hard");
        let (code, said) = run_sync(&fleet_db("hard").await, &arch, &hard).await;
        assert_eq!(code, 1, "{said}");
        assert!(said.contains("has other hard links; not archived"), "{said}");
        assert!(files(&arch).is_empty(), "nothing archived: {:?}", files(&arch));

        let linked = case("linked").await;
        let real = dir.path().join("real-recordings");
        std::fs::rename(linked.join("recordings"), &real).unwrap();
        std::os::unix::fs::symlink(&real, linked.join("recordings")).unwrap();
        let arch = dir.path().join("a-linked");
        let (code, said) = run_sync(&fleet_db("linked").await, &arch, &linked).await;
        assert_eq!(code, 1, "{said}");
        assert!(said.contains("is a symbolic link; not archived"), "{said}");
        assert!(files(&arch).is_empty(), "nothing archived: {:?}", files(&arch));

        let planted = case("planted").await;
        let arch = dir.path().join("a-planted");
        std::fs::create_dir_all(arch.join("crew-9")).unwrap();
        let victim = dir.path().join("victim");
        std::fs::write(&victim, "keep me").unwrap();
        let mut part = name.clone();
        part.push(".part");
        std::os::unix::fs::symlink(&victim, arch.join("crew-9").join(&part)).unwrap();
        let (code, said) = run_sync(&fleet_db("planted").await, &arch, &planted).await;
        assert_eq!(code, 0, "{said}");
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep me", "not written through the link");
        assert!(arch.join("crew-9").join(&name).exists());

        let elsewhere = dir.path().join("elsewhere");
        std::fs::create_dir_all(&elsewhere).unwrap();
        let arch = dir.path().join("a-redirected");
        std::fs::create_dir_all(&arch).unwrap();
        std::os::unix::fs::symlink(&elsewhere, arch.join("crew-9")).unwrap();
        let redirected = case("redirected").await;
        let (code, said) = run_sync(&fleet_db("redirected").await, &arch, &redirected).await;
        assert_ne!(code, 0, "{said}");
        assert!(said.contains("is a symbolic link; nothing written"), "{said}");
        assert!(files(&elsewhere).is_empty(), "nothing written elsewhere: {:?}", files(&elsewhere));

        // A row that names /etc/shadow.
        let shadow = case("shadow").await;
        sql(&shadow, "UPDATE recordings SET path = '/etc/shadow'").await;
        let arch = dir.path().join("a-shadow");
        let (code, said) = run_sync(&fleet_db("shadow").await, &arch, &shadow).await;
        assert_eq!(code, 1, "{said}");
        assert!(said.contains("/etc/shadow is outside the recordings folder"), "{said}");
        assert!(files(&arch).is_empty(), "nothing archived: {:?}", files(&arch));
    }

    /// Finding 4: bit-flipped, truncated and 8-byte garbage MCAP files were archived as good
    /// with exit 0, the fleet rows saying `closed`. Now each is checked before it is copied: kept
    /// as `….damaged`, recorded `damaged`, named, exit 1.
    #[tokio::test]
    async fn sync_checks_every_file_before_it_copies_it() {
        let (dir, good, mcap, name) = finished_data().await;

        let case = async |tag: &str| copy_case(dir.path(), &good, tag).await;
        // Damaged files: a flipped bit, a truncated file, 8 bytes of garbage.
        let bytes = std::fs::read(&mcap).unwrap();
        let mut flipped = bytes.clone();
        let at = flipped.len() / 3;
        flipped[at] ^= 0x10;
        // Found by the attacker's probe: the summary's chunk index wrong (its offset, its
        // times), which reading the messages in order does not see. (The last chunk's index:
        // the first chunk may hold no message.)
        let chunk_index = {
            let n = bytes.len();
            let footer = &bytes[n - 8 - 29..n - 8];
            let mut at = u64::from_le_bytes(footer[9..17].try_into().unwrap()) as usize;
            let mut last = None;
            while at < n - 8 - 29 {
                let (op, len) =
                    (bytes[at], u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize);
                if op == 0x08 {
                    last = Some(at + 9);
                }
                at += 9 + len;
            }
            last.expect("a chunk index")
        };
        let mut offset = bytes.clone();
        let o = u64::from_le_bytes(offset[chunk_index + 16..chunk_index + 24].try_into().unwrap()) + 1;
        offset[chunk_index + 16..chunk_index + 24].copy_from_slice(&o.to_le_bytes());
        let mut times = bytes.clone();
        let end = u64::from_le_bytes(times[chunk_index + 8..chunk_index + 16].try_into().unwrap());
        times[chunk_index..chunk_index + 8].copy_from_slice(&(end + 1).to_le_bytes());
        for (tag, damaged) in [
            ("flip", flipped),
            ("cut", bytes[..bytes.len() * 2 / 3].to_vec()),
            ("junk", b"garbage!".to_vec()),
            ("index", offset),
            ("times", times),
        ] {
            let d = case(tag).await;
            std::fs::write(d.join("recordings").join(&name), &damaged).unwrap();
            let arch = dir.path().join(format!("a-{tag}"));
            let url = fleet_db(tag).await;
            let (code, said) = run_sync(&url, &arch, &d).await;
            assert_eq!(code, 1, "{tag}: {said}");
            assert!(said.contains("damaged: run 1:"), "{tag}: {said}");
            let mut kept = name.clone();
            kept.push(".damaged");
            assert!(!arch.join("crew-9").join(&name).exists(), "{tag}: not archived as good");
            assert!(arch.join("crew-9").join(&kept).exists(), "{tag}: kept as damaged");
            let pool = sqlx::PgPool::connect(&url).await.unwrap();
            let state: String =
                sqlx::query_scalar("SELECT state FROM recordings WHERE station_id = 'crew-9'")
                    .fetch_one(&pool)
                    .await
                    .unwrap();
            assert_eq!(state, "damaged", "{tag}");
            pool.close().await;
        }
    }
}

mod fleet {
    use super::*;
    use station::Station;
    use tokio_util::sync::CancellationToken;

    fn config(data: &std::path::Path, db: &str, id: &str) -> station::Config {
        let mut cfg = test_config(data.to_owned());
        cfg.database_url = Some(db.to_owned());
        cfg.station_id = id.to_owned();
        cfg
    }

    /// Finding 5: two live stations with one id merged into one fleet database (the second's
    /// run row dropped, its history rows in the other's run); the packaged default id was
    /// taken with `--database-url`; a newer station's migration stopped every older one.
    #[tokio::test]
    async fn one_live_station_per_id_no_default_id_and_an_older_station_runs_on_a_newer_schema() {
        let db = super::sync::fleet_db("lease").await;
        let dir = tempfile::tempdir().unwrap();
        // The default id on a shared database: refused before anything is made.
        let e = Station::start(config(&dir.path().join("d0"), &db, "station"), CancellationToken::new())
            .await
            .err()
            .expect("the default id refused")
            .to_string();
        assert!(e.contains("own --station-id") && e.contains("`station`"), "{e}");
        assert!(!dir.path().join("d0").exists(), "nothing made");

        // The first crew-7 takes the lease; a second, elsewhere, is refused naming it.
        let stop_a = CancellationToken::new();
        let a = Station::start(config(&dir.path().join("a"), &db, "crew-7"), stop_a.clone()).await.unwrap();
        let e = Station::start(config(&dir.path().join("b"), &db, "crew-7"), CancellationToken::new())
            .await
            .err()
            .expect("a second live crew-7 refused")
            .to_string();
        let a_dir = std::fs::canonicalize(dir.path().join("a")).unwrap();
        assert!(e.contains("station id `crew-7` is in use by another live station"), "{e}");
        assert!(e.contains(&a_dir.display().to_string()), "names the holder: {e}");
        // Another id beside it is fine; once the first stops, its id is free.
        let stop_c = CancellationToken::new();
        let c = Station::start(config(&dir.path().join("c"), &db, "crew-8"), stop_c.clone()).await.unwrap();
        stop_c.cancel();
        c.join().await;
        stop_a.cancel();
        a.join().await;
        let stop_b = CancellationToken::new();
        let b = Station::start(config(&dir.path().join("b"), &db, "crew-7"), stop_b.clone()).await.unwrap();
        stop_b.cancel();
        b.join().await;

        // Found by the attacker's probe: a station stopped (SIGSTOP) past its lease, whose id
        // another then took, went on writing when it ran again. Now it holds its writes (they
        // wait in its spool) and says so, until the lease is its own again.
        let stop_d = CancellationToken::new();
        let d = Station::start(config(&dir.path().join("d"), &db, "crew-10"), stop_d.clone()).await.unwrap();
        let url = format!("http://{}", d.http_addr);
        let pool = sqlx::PgPool::connect(&db).await.unwrap();
        let now_ms =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_millis() as i64;
        sqlx::query("UPDATE station_leases SET holder = 'other-truck:/var/lib/station', renewed_at_ms = $1 WHERE station_id = 'crew-10'")
            .bind(now_ms + 60_000)
            .execute(&pool)
            .await
            .unwrap();
        let (s, _) = until(&url, Duration::from_secs(15), "writes held, the alarm up", |s| {
            s["store"]["held"].as_str().is_some_and(|h| h.contains("other-truck:/var/lib/station"))
                && s["control"]["alarms"]
                    .as_array()
                    .is_some_and(|a| a.iter().any(|x| x["kind"] == "database"))
        })
        .await;
        eprintln!("held: {}", s["store"]["held"]);
        sqlx::query("DELETE FROM station_leases WHERE station_id = 'crew-10'").execute(&pool).await.unwrap();
        until(&url, Duration::from_secs(15), "the lease back, the spool written, the alarm over", |s| {
            s["store"]["held"].is_null()
                && s["store"]["spooled"] == 0
                && !s["control"]["alarms"]
                    .as_array()
                    .is_some_and(|a| a.iter().any(|x| x["kind"] == "database"))
        })
        .await;
        pool.close().await;
        stop_d.cancel();
        d.join().await;

        // A newer station migrated the database further: this one still starts.
        let pool = sqlx::PgPool::connect(&db).await.unwrap();
        sqlx::query(
            "INSERT INTO _sqlx_migrations (version, description, success, checksum, execution_time) \
             VALUES (9999, 'from a newer station', true, '\\x00', 1)",
        )
        .execute(&pool)
        .await
        .unwrap();
        pool.close().await;
        let stop = CancellationToken::new();
        let s = Station::start(config(&dir.path().join("a"), &db, "crew-7"), stop.clone())
            .await
            .expect("an older station on a newer schema starts");
        stop.cancel();
        s.join().await;
    }
}

mod packaging {
    use super::*;

    fn repo() -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_owned()
    }

    /// Finding 8: `systemd-analyze security` rated the packaged unit 8.0 EXPOSED. At most
    /// 2.5 now (the serial devices allowed by DeviceAllow).
    #[test]
    fn the_packaged_unit_is_rated_at_most_2_5_by_systemd_analyze() {
        let out = std::process::Command::new("systemd-analyze")
            .args(["security", "--offline=true", "--no-pager"])
            .arg(repo().join("packaging/station.service"))
            .output()
            .expect("systemd-analyze (Debian's systemd; the README's test command installs it)");
        let text = String::from_utf8_lossy(&out.stdout);
        let level: f64 = text
            .lines()
            .find_map(|l| l.split_once("Overall exposure level for station.service: "))
            .and_then(|(_, rest)| rest.split_whitespace().next()?.parse().ok())
            .unwrap_or_else(|| {
                panic!("no exposure level in: {text} {}", String::from_utf8_lossy(&out.stderr))
            });
        eprintln!("systemd-analyze security --offline=true station.service: {level}");
        assert!(level <= 2.5, "exposure {level}: {text}");
        let unit = std::fs::read_to_string(repo().join("packaging/station.service")).unwrap();
        for line in
            ["DevicePolicy=closed", "DeviceAllow=char-ttyUSB rw", "LoadCredential=tokens:/etc/station/tokens"]
        {
            assert!(unit.lines().any(|l| l == line), "{line}");
        }
    }

    /// Finding 8: the packaged instruction (/etc/station/tokens, 0600 root) could not be read
    /// by the DynamicUser service, and there were no maintainer scripts. The postinst makes the
    /// tokens credential; the unit hands it over; the packaged configuration passes `config
    /// check` with it and holds no secret.
    #[tokio::test]
    async fn the_postinst_makes_the_tokens_credential_and_the_packaged_configuration_checks() {
        use std::os::unix::fs::PermissionsExt;
        let root = tempfile::tempdir().unwrap();
        let postinst = repo().join("packaging/debian/postinst");
        let run = || {
            std::process::Command::new("sh")
                .arg(&postinst)
                .arg("configure")
                .env("DPKG_ROOT", root.path())
                .output()
                .unwrap()
        };
        let first = run();
        assert!(first.status.success(), "{first:?}");
        let tokens = root.path().join("etc/station/tokens");
        let mode = std::fs::metadata(&tokens).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{mode:o}");
        let text = std::fs::read_to_string(&tokens).unwrap();
        // Run again (an upgrade): the tokens are kept.
        assert!(run().status.success());
        assert_eq!(std::fs::read_to_string(&tokens).unwrap(), text);
        for script in ["postinst", "prerm", "postrm"] {
            let p = repo().join("packaging/debian").join(script);
            assert!(std::fs::metadata(&p).unwrap().permissions().mode() & 0o111 != 0, "{script} executable");
            let n = std::process::Command::new("sh").arg("-n").arg(&p).status().unwrap();
            assert!(n.success(), "{script} parses");
        }
        // The packaged configuration, as the service runs it (the credential in the environment).
        let conf = repo().join("packaging/station.toml");
        let out = tokio::process::Command::new(bin("station"))
            .args(["config", "check"])
            .arg(&conf)
            .env("STATION_TOKENS_FILE", &tokens)
            .output()
            .await
            .unwrap();
        let said = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && said.ends_with(": ok\n"),
            "{said} {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let secret = text.lines().find_map(|l| l.strip_prefix("operator:operator:")).unwrap();
        assert_eq!(secret.len(), 48);
        assert!(!said.contains(secret));
        // Found by the attacker's probe: the token was printed (apt logs it), and a dangling
        // link at the tokens' path was followed.
        let printed =
            format!("{}{}", String::from_utf8_lossy(&first.stdout), String::from_utf8_lossy(&first.stderr));
        assert!(!printed.contains(secret), "{printed}");
        let other = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(other.path().join("etc/station")).unwrap();
        let target = other.path().join("elsewhere");
        std::os::unix::fs::symlink(&target, other.path().join("etc/station/tokens")).unwrap();
        let out = std::process::Command::new("sh")
            .arg(&postinst)
            .arg("configure")
            .env("DPKG_ROOT", other.path())
            .output()
            .unwrap();
        assert!(out.status.success(), "{out:?}");
        assert!(!target.exists(), "the link was not followed");
    }
}

mod outage {
    use super::*;
    use crate::fleet::{PgDb, Relay};
    use station::Station;
    use tokio_util::sync::CancellationToken;

    const OP: &str = "outage-operator-secret";

    async fn start(data: &std::path::Path, db: &str) -> (Station, CancellationToken, String) {
        start_on(data, db, None).await
    }

    /// [`start`], with a mission started at boot (`--mission`).
    async fn start_on(
        data: &std::path::Path,
        db: &str,
        mission: Option<&std::path::Path>,
    ) -> (Station, CancellationToken, String) {
        let mut cfg = test_config(data.to_owned());
        cfg.mission = mission.map(std::path::Path::to_owned);
        cfg.database_url = Some(db.to_owned());
        cfg.station_id = "crew-spool".into();
        cfg.speedup = 20.0;
        cfg.tokens = Some(format!("op:operator:{OP},harness:viewer:{HARNESS_SECRET}"));
        let stop = CancellationToken::new();
        let st = Station::start(cfg, stop.clone()).await.unwrap();
        let url = format!("http://{}", st.http_addr);
        until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
        (st, stop, url)
    }

    async fn count(pool: &sqlx::PgPool, sql: &str) -> i64 {
        sqlx::query_scalar(sqlx::AssertSqlSafe(sql.to_owned())).fetch_one(pool).await.unwrap()
    }

    fn database_alarm(s: &serde_json::Value) -> bool {
        s["control"]["alarms"].as_array().is_some_and(|a| a.iter().any(|x| x["kind"] == "database"))
    }

    /// Finding 6: stopping during a PostgreSQL outage lost `1 audit, 2 events, 1 recordings,
    /// 1 runs, 496 telemetry_1hz` and left the run `running` there; the `database` alarm came
    /// 10 s into the outage and stayed latched after recovery. Now what cannot be written is
    /// spooled in DATA_DIR/spool.db and replayed in order; the alarm comes within seconds and
    /// ends when everything is written.
    #[tokio::test]
    async fn records_wait_in_the_spool_through_an_outage_and_a_stop_and_the_alarm_ends() {
        let pg = PgDb::new("outage").await;
        let (relay, relayed) = Relay::relaying(&pg.url).await;
        let direct = sqlx::PgPool::connect(&pg.url).await.unwrap();
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");
        let (st, stop, url) = start(&data, &relayed).await;
        let pipeline = st.planned_pipeline.expect("the planned pipeline stored");
        let m = serde_json::json!({"name": "long", "pipeline_id": pipeline,
            "steps": [{"kind": "advance", "to_m": 400.0, "speed_m_min": 5.0}]});
        let (code, made) = super::json_call(&url, reqwest::Method::POST, "/missions", OP, m).await;
        assert_eq!(code, 201, "{made}");
        super::json_call(
            &url,
            reqwest::Method::POST,
            "/control/lease",
            OP,
            serde_json::json!({"reason": "outage"}),
        )
        .await;
        let (code, r) = super::json_call(
            &url,
            reqwest::Method::POST,
            &format!("/missions/{}/start", made["id"]),
            OP,
            serde_json::json!(null),
        )
        .await;
        assert_eq!(code, 200, "{r}");
        eventually(Duration::from_secs(20), "history rows in PostgreSQL", || async {
            let n = count(&direct, "SELECT COUNT(*) FROM telemetry_1hz").await;
            if n >= 5 { Ok(n) } else { Err(n) }
        })
        .await;

        // An outage while running: the alarm within seconds, its end when it is over.
        relay.cut();
        let cut_at = std::time::Instant::now();
        until(&url, Duration::from_secs(8), "the database alarm", database_alarm).await;
        let raised_after = cut_at.elapsed();
        eprintln!("the database alarm came {raised_after:?} into the outage");
        assert!(raised_after < Duration::from_secs(5), "{raised_after:?}");
        until(&url, Duration::from_secs(10), "records in the spool", |s| {
            s["store"]["spooled"].as_u64() > Some(0)
        })
        .await;
        relay.heal();
        let (s, _) = until(&url, Duration::from_secs(15), "the alarm over, the spool written", |s| {
            !database_alarm(s) && s["store"]["spooled"] == 0 && s["store"]["error"].is_null()
        })
        .await;
        assert!(
            s["alarm_log"]
                .as_array()
                .unwrap()
                .iter()
                .any(|a| a["kind"] == "database" && a["phase"] == "cleared"),
            "{}",
            s["alarm_log"]
        );

        // An outage and a stop in it: nothing lost, the run's state written at the next start.
        relay.cut();
        until(&url, Duration::from_secs(10), "records spooled again", |s| {
            s["store"]["spooled"].as_u64() > Some(0)
        })
        .await;
        let (code, r) =
            super::json_call(&url, reqwest::Method::POST, "/robot/stop", OP, serde_json::json!(null)).await;
        assert_eq!(code, 200, "{r}");
        stop.cancel();
        st.join().await;
        let spool =
            sqlx::SqlitePool::connect(&format!("sqlite://{}?mode=ro", data.join("spool.db").display()))
                .await
                .unwrap();
        let spooled: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM spool").fetch_one(&spool).await.unwrap();
        let stop_rows: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM spool WHERE record LIKE '%\"record\":\"audit\"%' AND record LIKE '%\"action\":\"stop\"%'",
        )
        .fetch_one(&spool)
        .await
        .unwrap();
        spool.close().await;
        eprintln!("{spooled} records in the spool at the stop");
        assert!(spooled > 0 && stop_rows >= 1, "{spooled} spooled, {stop_rows} stop audit rows");
        let stops_before = count(&direct, "SELECT COUNT(*) FROM audit WHERE action = 'stop'").await;
        assert_eq!(
            count(&direct, "SELECT COUNT(*) FROM runs WHERE state = 'running'").await,
            1,
            "still running there"
        );
        let history_before = count(&direct, "SELECT COUNT(*) FROM telemetry_1hz").await;

        relay.heal();
        let (st, stop, url) = start(&data, &relayed).await;
        until(&url, Duration::from_secs(20), "the spool written", |s| {
            s["store"]["spooled"] == 0 && s["store"]["error"].is_null()
        })
        .await;
        assert_eq!(count(&direct, "SELECT COUNT(*) FROM runs WHERE state = 'stopped'").await, 1);
        assert_eq!(
            count(&direct, "SELECT COUNT(*) FROM audit WHERE action = 'stop'").await,
            stops_before + stop_rows
        );
        let history_after = count(&direct, "SELECT COUNT(*) FROM telemetry_1hz").await;
        assert!(history_after > history_before, "{history_before} → {history_after}");
        stop.cancel();
        st.join().await;
        direct.close().await;
        pg.drop_now().await;
    }

    /// Finding 6, a database host that takes connections and never answers (a dead server
    /// behind a live address): the start waits 5 s for it, not forever, and the station runs on
    /// its spool; its stop does not wait for that server either (no lease was taken to give
    /// back).
    #[tokio::test]
    async fn a_database_that_never_answers_neither_holds_the_start_nor_the_stop() {
        let silent = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let port = silent.local_addr().unwrap().port();
        let held = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let keep = held.clone();
        let accept = tokio::spawn(async move {
            while let Ok((c, _)) = silent.accept().await {
                keep.lock().unwrap().push(c);
            }
        });
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");
        std::fs::create_dir_all(&data).unwrap();
        // A station that has run with its database before (its data directory says so).
        std::fs::write(data.join("last_run_id"), "4\n").unwrap();
        let t0 = std::time::Instant::now();
        let url = format!("postgres://u:p@127.0.0.1:{port}/fleet");
        let (st, stop, base) = start(&data, &url).await;
        let started = t0.elapsed();
        eprintln!("started, the link up, {started:?} after the start");
        assert!(started < Duration::from_secs(15), "{started:?}");
        let s = status(&base).await.unwrap();
        assert!(database_alarm(&s), "{}", s["control"]["alarms"]);
        assert!(!held.lock().unwrap().is_empty(), "the station did try the silent server");
        let t1 = std::time::Instant::now();
        stop.cancel();
        tokio::time::timeout(Duration::from_secs(20), st.join()).await.expect("stopped within 20 s");
        eprintln!("stopped {:?} after the stop", t1.elapsed());
        let spool =
            sqlx::SqlitePool::connect(&format!("sqlite://{}?mode=ro", data.join("spool.db").display()))
                .await
                .unwrap();
        let marks: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM spool WHERE json_extract(record, '$.record') = 'runs_interrupted' \
             AND json_extract(record, '$.below') = 5",
        )
        .fetch_one(&spool)
        .await
        .unwrap();
        assert_eq!(marks, 1, "recovery's marking waits in the spool, below run 5");
        spool.close().await;
        accept.abort();
    }

    /// Finding 6, a data directory older than its database: a station started without the
    /// database numbers its runs from what its directory knows; if the database, once it
    /// answers, already holds those runs, the spool is not merged into them: the writes stay
    /// held, saying why, at this start and the next.
    #[tokio::test]
    async fn a_spool_whose_runs_the_database_already_holds_is_never_merged() {
        let pg = PgDb::new("older").await;
        let (relay, relayed) = Relay::relaying(&pg.url).await;
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");
        std::fs::create_dir_all(&data).unwrap();
        std::fs::write(data.join("last_run_id"), "0\n").unwrap();
        relay.cut();
        let (st, stop, url) = start(&data, &relayed).await;
        let (code, r) = super::json_call(
            &url,
            reqwest::Method::POST,
            "/control/lease",
            OP,
            serde_json::json!({"reason": "spooled"}),
        )
        .await;
        assert_eq!(code, 200, "{r}");
        stop.cancel();
        st.join().await;
        assert_eq!(std::fs::read_to_string(data.join("first_run_alone")).unwrap().trim(), "1");
        // Meanwhile the database got this station's run 1 (from a newer copy of the truck).
        let (other, _) = station::store::Store::connect(&pg.url, "crew-spool").await.unwrap();
        sqlx::query(
            "INSERT INTO runs (station_id, id, state, started_at_ms, updated_at_ms) \
             VALUES ('crew-spool', 1, 'completed', 0, 0)",
        )
        .execute(&other.pool)
        .await
        .unwrap();
        relay.heal();
        for attempt in ["at once", "at the next start"] {
            let (st, stop, url) = start(&data, &relayed).await;
            let (s, _) = until(&url, Duration::from_secs(20), "writes held, naming why", |s| {
                s["store"]["held"].as_str().is_some_and(|h| h.contains("already holds"))
            })
            .await;
            eprintln!("{attempt}: {}", s["store"]["held"]);
            assert!(database_alarm(&s));
            assert!(s["store"]["spooled"].as_u64() > Some(0), "{}", s["store"]);
            stop.cancel();
            st.join().await;
        }
        let audit: i64 =
            sqlx::query_scalar("SELECT COUNT(*) FROM audit").fetch_one(&other.pool).await.unwrap();
        assert_eq!(audit, 0, "nothing of the spool merged");
        other.pool.close().await;
        pg.drop_now().await;
    }

    /// Finding 6, the rest: with PostgreSQL down at the start the station exited after 10 s
    /// (under systemd it looped, and could not bring the robot home). Now it starts on its
    /// spool, the `database` alarm up at once, drives by hand, numbers its next run from its
    /// data directory; once the database answers it takes the lease, writes the spool in order
    /// (the run a dead station left is marked interrupted), stores the planned pipeline, and
    /// the alarm ends.
    #[tokio::test]
    async fn the_station_starts_and_drives_without_its_database_and_writes_once_it_answers() {
        let pg = PgDb::new("offline").await;
        let (relay, relayed) = Relay::relaying(&pg.url).await;
        let direct = sqlx::PgPool::connect(&pg.url).await.unwrap();
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");

        // A first start with the database: run 1 is started, and stopped with the station.
        let (st, stop, url) = start(&data, &relayed).await;
        let pipeline = st.planned_pipeline.expect("the planned pipeline stored");
        let m = serde_json::json!({"name": "long", "pipeline_id": pipeline,
            "steps": [{"kind": "advance", "to_m": 400.0, "speed_m_min": 5.0}]});
        let (code, made) = super::json_call(&url, reqwest::Method::POST, "/missions", OP, m.clone()).await;
        assert_eq!(code, 201, "{made}");
        let lease = serde_json::json!({"reason": "offline"});
        super::json_call(&url, reqwest::Method::POST, "/control/lease", OP, lease.clone()).await;
        let path = format!("/missions/{}/start", made["id"]);
        let (code, r) =
            super::json_call(&url, reqwest::Method::POST, &path, OP, serde_json::json!(null)).await;
        assert_eq!((code, r["run_id"].as_i64()), (200, Some(1)), "{r}");
        eventually(Duration::from_secs(20), "run 1 in PostgreSQL", || async {
            let n = count(&direct, "SELECT COUNT(*) FROM runs").await;
            if n == 1 { Ok(n) } else { Err(n) }
        })
        .await;
        stop.cancel();
        st.join().await;
        // As a station that died in run 1 would have left it.
        sqlx::query("UPDATE runs SET state = 'running'").execute(&direct).await.unwrap();

        // The database away at the start; a mission given at boot (`--mission`).
        relay.cut();
        let mission = dir.path().join("mission.json");
        std::fs::write(&mission, r#"[{"kind": "advance", "to_m": 400, "speed_m_min": 5}]"#).unwrap();
        let t0 = std::time::Instant::now();
        let (st, stop, url) = start_on(&data, &relayed, Some(&mission)).await;
        eprintln!("started and the link up {:?} after the start, the database away", t0.elapsed());
        assert_eq!(st.planned_pipeline, None);
        let s = status(&url).await.unwrap();
        assert!(database_alarm(&s), "the alarm at once: {}", s["control"]["alarms"]);
        assert!(s["store"]["held"].as_str().is_some_and(|h| h.contains("unreachable")), "{}", s["store"]);
        // The run is numbered from the data directory: run 2.
        let mut run = st.control.run.clone();
        tokio::time::timeout(Duration::from_secs(20), run.wait_for(|r| r.is_some())).await.unwrap().unwrap();
        assert_eq!(*run.borrow(), Some(station::ids::RunId(2)));
        // What needs the database says so at once.
        let t = std::time::Instant::now();
        let (code, r) =
            super::json_call(&url, reqwest::Method::GET, "/runs", OP, serde_json::json!(null)).await;
        assert_eq!((code, r["code"].as_str()), (503, Some("database_unreachable")), "{r}");
        assert!(t.elapsed() < Duration::from_secs(2), "{:?}", t.elapsed());
        // The operator aborts the mission, drives by hand, and stops the robot.
        let (code, r) = super::json_call(&url, reqwest::Method::POST, "/control/lease", OP, lease).await;
        assert_eq!(code, 200, "{r}");
        let (code, r) =
            super::json_call(&url, reqwest::Method::POST, "/runs/2/abort", OP, serde_json::json!(null)).await;
        assert_eq!(code, 200, "{r}");
        tokio::time::timeout(Duration::from_secs(20), run.wait_for(|r| r.is_none())).await.unwrap().unwrap();
        let drive = serde_json::json!({"velocity_m_min": 3.0, "hold_s": 10.0});
        let (code, r) = super::json_call(&url, reqwest::Method::POST, "/robot/drive", OP, drive).await;
        assert_eq!(code, 200, "{r}");
        let mut view = st.sim.clone().unwrap();
        tokio::time::timeout(Duration::from_secs(10), async {
            while view.borrow_and_update().velocity_m_s < 0.04 {
                view.changed().await.unwrap();
            }
        })
        .await
        .expect("the robot driven by hand without the database");
        let (code, r) =
            super::json_call(&url, reqwest::Method::POST, "/robot/stop", OP, serde_json::json!(null)).await;
        assert_eq!(code, 200, "{r}");
        until(&url, Duration::from_secs(10), "records in the spool", |s| {
            s["store"]["spooled"].as_u64() > Some(0)
        })
        .await;
        assert_eq!(
            count(&direct, "SELECT COUNT(*) FROM audit WHERE action = 'drive' AND who = 'op'").await,
            0
        );

        // The database back.
        relay.heal();
        let (s, waited) = until(&url, Duration::from_secs(30), "the alarm over, the spool written", |s| {
            !database_alarm(s) && s["store"]["spooled"] == 0 && s["store"]["held"].is_null()
        })
        .await;
        eprintln!("the spool written {waited:?} after the database came back");
        assert!(
            s["alarm_log"]
                .as_array()
                .unwrap()
                .iter()
                .any(|a| a["kind"] == "database" && a["phase"] == "cleared"),
            "{}",
            s["alarm_log"]
        );
        assert_eq!(
            count(&direct, "SELECT COUNT(*) FROM runs WHERE id = 1 AND state = 'interrupted'").await,
            1
        );
        assert_eq!(
            count(&direct, "SELECT COUNT(*) FROM runs WHERE id = 2 AND state = 'aborted'").await,
            1,
            "the run made without the database, in order, not marked interrupted"
        );
        assert_eq!(
            count(&direct, "SELECT COUNT(*) FROM audit WHERE action = 'drive' AND who = 'op'").await,
            1
        );
        let holder: String =
            sqlx::query_scalar("SELECT holder FROM station_leases WHERE station_id = 'crew-spool'")
                .fetch_one(&direct)
                .await
                .unwrap();
        assert!(holder.ends_with("/data"), "{holder}");
        // The planned pipeline stored, and the next run is run 3.
        let pipelines = eventually(Duration::from_secs(10), "the planned pipeline stored", || async {
            let n = count(&direct, "SELECT COUNT(*) FROM pipelines").await;
            if n >= 1 { Ok(n) } else { Err(n) }
        })
        .await;
        assert_eq!(pipelines, 1, "found by name and content, not stored twice");
        let (code, made) = super::json_call(&url, reqwest::Method::POST, "/missions", OP, m).await;
        assert_eq!(code, 201, "{made}");
        let path = format!("/missions/{}/start", made["id"]);
        let (code, r) =
            super::json_call(&url, reqwest::Method::POST, &path, OP, serde_json::json!(null)).await;
        assert_eq!((code, r["run_id"].as_i64()), (200, Some(3)), "{r}");
        stop.cancel();
        st.join().await;
        direct.close().await;
        pg.drop_now().await;
    }
}
