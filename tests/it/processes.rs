//! `robot-stub` and `station` as two processes over a pseudo-terminal and over TCP.

use crate::harness::*;
use station::ids::{RecordingState, RunId, RunState};
use std::time::Duration;

#[tokio::test]
async fn station_sees_telemetry_from_robot_stub_over_a_pseudo_terminal() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Proc::spawn("robot-stub", &["--pty"]);
    let pty = robot.line_after("PTY ").await;
    assert!(pty.starts_with("/dev/"), "pty path {pty}");
    let (_station, url) = station(&["--link", &format!("serial:{pty}@115200")], dir.path()).await;

    let (first, _) = until(&url, Duration::from_secs(5), "up with telemetry", |s| {
        link_state(s) == "up" && robot_time(s).is_some()
    })
    .await;
    let t0 = robot_time(&first).unwrap();
    let (second, _) =
        until(&url, Duration::from_secs(2), "newer telemetry", |s| robot_time(s).is_some_and(|t| t > t0))
            .await;
    assert_eq!(second["link"]["transport"], format!("serial:{pty}@115200"));
    assert_eq!(second["telemetry"]["wheels"].as_array().unwrap().len(), 6);
    assert_eq!(second["link"]["total"]["crc_errors"], 0);
    assert!(second["link"]["total"]["frames_rx"].as_u64().unwrap() > 0);
}

#[tokio::test]
async fn killing_the_robot_shows_the_link_down_and_a_restart_brings_it_back_over_tcp() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0"]);
    let addr = robot.line_after("TCP ").await;
    let (_station, url) = station(&["--link", &format!("tcp:{addr}")], dir.path()).await;
    until(&url, Duration::from_secs(5), "up", |s| link_state(s) == "up").await;

    robot.kill().await;
    let (_, took) =
        until(&url, Duration::from_secs(2), "down after the kill", |s| link_state(s) != "up").await;
    assert!(took <= Duration::from_secs(2), "link down after {took:?}");

    // Same port again; the station reconnects by itself.
    let mut robot = Proc::spawn("robot-stub", &["--tcp", &addr]);
    robot.line_after("TCP ").await;
    let (s, _) = until(&url, Duration::from_secs(5), "up again", |s| {
        link_state(s) == "up" && s["link"]["sessions"].as_u64() == Some(2)
    })
    .await;
    let t0 = robot_time(&s).unwrap_or(0.0);
    until(&url, Duration::from_secs(2), "telemetry from the new robot", |s| {
        robot_time(s).is_some_and(|t| t > t0)
    })
    .await;
}

#[tokio::test]
async fn killing_the_robot_on_a_pseudo_terminal_and_restarting_it_at_the_same_link_path() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("robot-tty");
    let link_s = link.to_str().unwrap().to_owned();
    let mut robot = Proc::spawn("robot-stub", &["--pty", "--pty-link", &link_s]);
    robot.line_after("PTY ").await;
    let (_station, url) = station(&["--link", &format!("serial:{link_s}")], dir.path()).await;
    until(&url, Duration::from_secs(5), "up", |s| link_state(s) == "up").await;

    robot.kill().await;
    let (_, took) =
        until(&url, Duration::from_secs(2), "down after the kill", |s| link_state(s) != "up").await;
    assert!(took <= Duration::from_secs(2), "link down after {took:?}");

    let mut robot = Proc::spawn("robot-stub", &["--pty", "--pty-link", &link_s]);
    robot.line_after("PTY ").await;
    until(&url, Duration::from_secs(6), "up again", |s| {
        link_state(s) == "up" && s["link"]["sessions"].as_u64() == Some(2)
    })
    .await;
}

#[tokio::test]
async fn the_readme_run_command_serves_the_simulator() {
    // README: `cargo run -p station -- --sim`; here on an ephemeral port.
    let dir = tempfile::tempdir().unwrap();
    let (_station, url) = station(&["--sim"], dir.path()).await;
    let (s, took) = until(&url, Duration::from_secs(5), "up with telemetry", |s| {
        link_state(s) == "up" && robot_time(s).is_some()
    })
    .await;
    assert!(took < Duration::from_secs(5));
    let t0 = robot_time(&s).unwrap();
    until(&url, Duration::from_secs(2), "robot time advancing", |s| robot_time(s).is_some_and(|t| t > t0))
        .await;
    let health: serde_json::Value =
        reqwest::get(format!("{url}/api/v1/health")).await.unwrap().json().await.unwrap();
    assert_eq!(health["status"], "ok");
    let page = reqwest::get(format!("{url}/")).await.unwrap().text().await.unwrap();
    assert!(page.contains("<script type=\"module\" src=\"/app.js\">"));
}

/// Rows in a table of a station's database, read-only while the station runs.
async fn count(db: &std::path::Path, table: &str) -> i64 {
    let opts = sqlx::sqlite::SqliteConnectOptions::new().filename(db).read_only(true);
    let pool = sqlx::SqlitePool::connect_with(opts).await.unwrap();
    let sql = match table {
        "events" => "SELECT COUNT(*) FROM events",
        "audit" => "SELECT COUNT(*) FROM audit",
        _ => unreachable!(),
    };
    let n: i64 = sqlx::query_scalar(sql).fetch_one(&pool).await.unwrap();
    pool.close().await;
    n
}

#[tokio::test]
async fn a_station_killed_mid_mission_comes_back_with_its_run_events_audit_and_recording() {
    let dir = tempfile::tempdir().unwrap();
    let mission = dir.path().join("mission.json");
    std::fs::write(&mission, r#"[{"kind": "advance", "to_m": 200.0, "speed_m_min": 5}]"#).unwrap();
    let data = dir.path().join("data");
    let data_s = data.to_str().unwrap().to_owned();
    let args = ["--sim", "--speedup", "5", "--mission", mission.to_str().unwrap()];
    let (mut station_proc, url) = station(&args, &data).await;
    let (before, _) = until(&url, Duration::from_secs(20), "the mission under way", |s| {
        s["control"]["mission"]["state"] == "running"
            && s["telemetry"]["odometry_m"].as_f64().unwrap_or(0.0) > 2.0
    })
    .await;
    let _ = before;
    let db = data.join("station.db");
    // A few flush periods of recording, then read what is committed and kill.
    let t0 = robot_time(&status(&url).await.unwrap()).unwrap();
    // Two and a half wall seconds of flushes at 10x: 25 s of robot time.
    let (last, _) = until(&url, Duration::from_secs(20), "25 s of robot time recorded", |s| {
        robot_time(s).is_some_and(|t| t >= t0 + 25.0)
    })
    .await;
    let events_before = count(&db, "events").await;
    let audit_before = count(&db, "audit").await;
    let robot_time_before = last["telemetry"]["robot_time_s"].as_f64().unwrap();
    station_proc.kill().await;

    // Restart on the same data directory.
    let (_station2, url2) = station(&["--sim", "--speedup", "5"], &data).await;
    let (s, _) = until(&url2, Duration::from_secs(20), "the mission back, paused", |s| {
        s["control"]["mission"]["state"] == "paused"
    })
    .await;
    assert_eq!(s["control"]["mission"]["steps"], 1);
    let (store, _) = station::store::Store::open(&db).await.unwrap();
    let runs = store.runs().await.unwrap();
    assert_eq!(runs[0].id, RunId(1));
    assert_eq!(runs[0].state, RunState::Interrupted, "the run is marked interrupted");
    assert!(count(&db, "events").await >= events_before, "events committed before the kill survive");
    assert!(count(&db, "audit").await >= audit_before, "audit rows committed before the kill survive");
    assert!(audit_before > 0 && events_before > 0, "there was something to keep");
    // The recording was repaired at start and reads back with the mcap crate.
    // The repair is recorded by the store's writer, which commits every 50 ms.
    let recs = eventually(Duration::from_secs(5), "the repair recorded", || async {
        let recs = store.recordings(RunId(1)).await.unwrap();
        if recs[0].state != RecordingState::Open { Ok(recs) } else { Err(recs) }
    })
    .await;
    assert_eq!(recs[0].state, RecordingState::Repaired, "{recs:?}");
    let bytes = std::fs::read(&recs[0].path).unwrap();
    mcap::Summary::read(&bytes).unwrap().expect("a summary after the repair");
    let mut last_robot_time: f64 = 0.0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.expect("every message reads back");
        if m.channel.topic == "/robot/telemetry" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            last_robot_time = last_robot_time.max(v["robot_time_s"].as_f64().unwrap());
        }
    }
    // Flushed about every wall second; at 10x that is 10 s of robot time, plus a margin.
    eprintln!(
        "kill: last robot time seen {robot_time_before:.1} s, last in the MCAP {last_robot_time:.1} s; events {events_before}, audit {audit_before}"
    );
    assert!(
        last_robot_time >= robot_time_before - 15.0,
        "MCAP ends at {last_robot_time:.1} s, the station saw {robot_time_before:.1} s"
    );
    let _ = data_s;
}

#[tokio::test]
async fn the_run_mission_example_completes_on_the_simulator() {
    // README: `station --sim --speedup 100`, then `examples/run-mission` with its address and
    // operator token; the script uses nothing but the REST API. Here at 4×: on a loaded 2-core
    // machine a debug build at 100×, 25× and even 10× let the embedded winch fall behind the
    // robot near the entrance, where the short tether is stiffest (1 cm of lag is 1 kN): an
    // over-tension alarm paused the run (seen), which says nothing about the script. Issue 15
    // takes up time that keeps up at any speedup.
    let dir = tempfile::tempdir().unwrap();
    let (_station, url) = station(&["--sim", "--speedup", "4"], dir.path()).await;
    let token = std::fs::read_to_string(dir.path().join("operator.token")).unwrap();
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/run-mission");
    let out = tokio::time::timeout(
        Duration::from_secs(120),
        tokio::process::Command::new("python3")
            .arg(&script)
            .env("STATION_URL", &url)
            .env("STATION_TOKEN", token.trim())
            .env("STATION_TIMEOUT_S", "100")
            .kill_on_drop(true)
            .output(),
    )
    .await
    .expect("the example finishes")
    .expect("python3 runs the example");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stdout}{stderr}");
    assert!(out.status.success(), "exit {:?}: {stderr}", out.status.code());
    assert!(stdout.contains("run 1: completed"), "{stdout}");
    assert!(stdout.contains("farthest         6."), "the mission reached 6 m: {stdout}");
}

#[tokio::test]
async fn sigterm_mid_run_stops_the_station_cleanly_and_the_restart_resumes_the_mission_paused() {
    let dir = tempfile::tempdir().unwrap();
    let mission = dir.path().join("mission.json");
    std::fs::write(&mission, r#"[{"kind": "advance", "to_m": 200.0, "speed_m_min": 5}]"#).unwrap();
    let data = dir.path().join("data");
    let args = ["--sim", "--speedup", "10", "--mission", mission.to_str().unwrap()];
    let (mut station_proc, url) = station(&args, &data).await;
    until(&url, Duration::from_secs(20), "the mission under way", |s| {
        s["control"]["mission"]["state"] == "running"
            && s["telemetry"]["odometry_m"].as_f64().unwrap_or(0.0) > 1.0
    })
    .await;
    let pid = station_proc.child.id().expect("running").to_string();
    let sent = std::process::Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(sent.success());
    let exit = tokio::time::timeout(Duration::from_secs(15), station_proc.child.wait())
        .await
        .expect("the station exits after SIGTERM")
        .unwrap();
    assert!(exit.success(), "clean exit: {exit:?}");

    let db = data.join("station.db");
    stopped_cleanly(&db).await;

    let (_station2, url2) = station(&["--sim", "--speedup", "10"], &data).await;
    let (s, _) = until(&url2, Duration::from_secs(20), "the mission back, paused", |s| {
        s["control"]["mission"]["state"] == "paused"
    })
    .await;
    assert_eq!(s["control"]["mission"]["reason"], "the station was stopped");
}

/// A SIGTERM while the station is still starting (a service stopped at once; a SCADA test
/// that stops it on the MQTT birth) is a clean stop once the start is done: the signal was
/// taken only after the start, so it killed the process (records open, the broker told
/// `connection_lost`). Sent here on the first thing the station logs, the embedded link's.
#[tokio::test]
async fn a_sigterm_while_the_station_starts_is_a_clean_stop() {
    use tokio::io::AsyncBufReadExt;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mut child = tokio::process::Command::new(bin("station"))
        .args(["--sim", "--http", "127.0.0.1:0", "--data-dir", data.to_str().unwrap()])
        .env("RUST_LOG", "info")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = tokio::io::BufReader::new(child.stderr.take().unwrap()).lines();
    let first = tokio::time::timeout(Duration::from_secs(20), async {
        while let Some(l) = lines.next_line().await.unwrap() {
            if l.contains("link attached") || l.contains("link up") {
                return l;
            }
        }
        panic!("the station ended before its link came up");
    })
    .await
    .expect("the embedded link up within 20 s");
    let pid = child.id().expect("running").to_string();
    assert!(std::process::Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    // (The rest of its log drained, so that it never waits on a full pipe.)
    let rest = tokio::spawn(async move {
        let mut all = Vec::new();
        while let Ok(Some(l)) = lines.next_line().await {
            all.push(l);
        }
        all
    });
    let exit = tokio::time::timeout(Duration::from_secs(20), child.wait())
        .await
        .expect("the station exits within 20 s of the SIGTERM")
        .unwrap();
    let log = rest.await.unwrap();
    assert!(exit.success(), "a clean exit after a SIGTERM at `{first}`, not {exit}; its log: {log:?}");
    assert!(log.iter().any(|l| l.contains("shutting down")), "{log:?}");
}

/// The first stop signal while the station starts waits for the start (a half-started
/// station is not stopped halfway); a second one exits at once, for an operator who will not
/// wait. Here the start hangs on a database server that takes the connection and never
/// answers (the store gives up after 10 s: exit 1, not 130).
#[tokio::test]
async fn a_second_stop_signal_exits_at_once_even_while_the_station_starts() {
    use tokio::io::AsyncBufReadExt;
    let hole = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let db = format!("postgres://nobody:nothing@{}/none", hole.local_addr().unwrap());
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mut child = tokio::process::Command::new(bin("station"))
        .args(["--sim", "--http", "127.0.0.1:0", "--data-dir", data.to_str().unwrap(), "--database-url", &db])
        // (A shared database needs the station's own id: the default is refused before it is tried.)
        .args(["--station-id", "crew-hole"])
        .env("RUST_LOG", "info")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut lines = tokio::io::BufReader::new(child.stderr.take().unwrap()).lines();
    let (_held, _) = tokio::time::timeout(Duration::from_secs(20), hole.accept())
        .await
        .expect("the starting station connects to its database within 20 s")
        .unwrap();
    let pid = child.id().expect("running").to_string();
    let term =
        || assert!(std::process::Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    term();
    tokio::time::timeout(Duration::from_secs(5), async {
        while let Some(l) = lines.next_line().await.unwrap() {
            if l.contains("shutting down") {
                return;
            }
        }
        panic!("the station ended before it took the first signal");
    })
    .await
    .expect("the first signal taken within 5 s");
    assert!(child.try_wait().unwrap().is_none(), "the first signal waits for the start");
    term();
    let exit = tokio::time::timeout(Duration::from_secs(5), child.wait())
        .await
        .expect("the second signal ends the station within 5 s (the start would take 10)")
        .unwrap();
    assert_eq!(exit.code(), Some(130), "exit {exit}");
}

#[tokio::test]
async fn the_sim_keeps_its_operator_token_across_restarts_so_a_bookmarked_console_still_logs_in() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().to_str().unwrap();
    let me = |url: String, token: String| async move {
        let r =
            reqwest::Client::new().get(format!("{url}/api/v1/me")).bearer_auth(token).send().await.unwrap();
        (r.status().as_u16(), r.text().await.unwrap())
    };
    let mut first = Proc::spawn("station", &["--sim", "--http", "127.0.0.1:0", "--data-dir", data]);
    let token = first.line_after("operator token (also in ").await;
    let token = token.rsplit(' ').next().unwrap().to_owned();
    let url = first.line_after("station listening on ").await.trim_end_matches('/').to_owned();
    let console = first.line_after("console: ").await;
    assert_eq!(console, format!("{url}/#token={token}"), "the console's address, token included");
    assert_eq!(me(url, token.clone()).await.0, 200);
    first.kill().await;

    let mut second = Proc::spawn("station", &["--sim", "--http", "127.0.0.1:0", "--data-dir", data]);
    let kept = second.line_after("operator token (kept in ").await;
    assert!(kept.ends_with(&token), "the same token: {kept}");
    let url = second.line_after("station listening on ").await.trim_end_matches('/').to_owned();
    let (status, body) = me(url, token).await;
    assert_eq!(status, 200, "the first run's token logs in after the restart: {body}");
    assert!(body.contains("\"role\":\"operator\""), "{body}");
}

/// Issue 11, finding 11: robot-stub ignored SIGTERM while its standard input was open (the
/// runtime waited at exit for the blocking thread reading it).
#[tokio::test]
async fn robot_stub_exits_on_sigterm_while_its_standard_input_is_open() {
    let mut robot = Proc::spawn_fed("robot-stub", &["--tcp", "127.0.0.1:0"]);
    robot.line_after("TCP ").await;
    let _stdin = robot.child.stdin.take().expect("stdin piped and kept open");
    let pid = robot.child.id().unwrap().to_string();
    let sent = std::process::Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(sent.success());
    let status = tokio::time::timeout(Duration::from_secs(5), robot.child.wait())
        .await
        .expect("robot-stub exits within 5 s of SIGTERM with its stdin open")
        .unwrap();
    assert!(status.success(), "a clean exit: {status}");
}

/// Issue 11, finding 9: `--mission` is checked by the API's rules (was: `speed_m_s: 1e9` sent
/// Drive 1e9 m/s to the robot).
#[tokio::test]
async fn a_mission_given_on_the_command_line_is_checked_by_the_apis_rules() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0"]);
    let addr = robot.line_after("TCP ").await;
    let mission = dir.path().join("mission.json");
    std::fs::write(&mission, r#"[{"kind": "advance", "to_m": 100, "speed_m_min": 1e9}]"#).unwrap();
    let out = tokio::time::timeout(
        Duration::from_secs(20),
        tokio::process::Command::new(bin("station"))
            .args(["--link", &format!("tcp:{addr}"), "--http", "127.0.0.1:0", "--mission"])
            .arg(&mission)
            .arg("--data-dir")
            .arg(dir.path().join("data"))
            .args(["--tokens", "op:operator:operator-secret-0001"])
            .output(),
    )
    .await
    .expect("the station refuses at once")
    .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "refused: {err}");
    assert!(
        err.contains("steps[0].speed_m_min") && err.contains("0.1") && err.contains('5'),
        "names the field and its limits: {err}"
    );
    robot.kill().await;
}

/// Issue 11, finding 8: at 700 ms of link latency each way the link stayed up but every
/// command ended "no answer after 5 tries" and `/estop` answered 502 although the robot had
/// latched it (the ack timeout was a fixed 0.25 s).
#[tokio::test]
async fn a_slow_but_working_tether_carries_every_command() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0", "--latency-ms", "700"]);
    let addr = robot.line_after("TCP ").await;
    let tokens = "op:operator:slow-link-operator-01";
    let (_station, url) = station(&["--link", &format!("tcp:{addr}"), "--tokens", tokens], dir.path()).await;
    register_token(&url, "slow-link-operator-01");
    let (s, _) = until(&url, Duration::from_secs(15), "up with the round trip measured", |s| {
        link_state(s) == "up" && s["link"]["rtt_ms"].as_f64() > Some(1000.0)
    })
    .await;
    eprintln!("round trip {} ms", s["link"]["rtt_ms"]);
    let c = reqwest::Client::new();
    let post = |path: &str, body: serde_json::Value| {
        c.post(format!("{url}/api/v1{path}")).bearer_auth("slow-link-operator-01").json(&body).send()
    };
    let mut answers = Vec::new();
    for (path, body) in [
        ("/control/lease", serde_json::json!({"reason": "slow tether"})),
        // (A hold longer than the round trip: the drive's hold counts from its request.)
        ("/robot/drive", serde_json::json!({"velocity_m_min": 1.0, "hold_s": 10.0})),
        ("/robot/stop", serde_json::json!(null)),
        ("/robot/arm", serde_json::json!({"rpm": 20.0})),
        ("/robot/arm", serde_json::json!({"rpm": 0.0})),
        ("/estop", serde_json::json!(null)),
        ("/robot/failsafes/clear", serde_json::json!({"failsafes": ["emergency_stop"], "reason": "test"})),
    ] {
        let r = post(path, body).await.unwrap();
        let status = r.status().as_u16();
        let text = r.text().await.unwrap();
        answers.push(format!("{path}: {status} {text}"));
        assert_eq!(status, 200, "{path} over a 1.4 s round trip: {text}");
    }
    eprintln!("{answers:#?}");
    let s = status(&url).await.unwrap();
    let cmds = &s["link"]["commands"];
    eprintln!("commands: {cmds}");
    assert_eq!(cmds["no_answer"], 0, "{cmds}");
    assert_eq!(cmds["unfinished"], 0, "{cmds}");
    // (Stops are resent at the short timeout whatever the round trip; the rest wait for it,
    // which the command table's unit test shows.)
    assert!(cmds["resends"].as_u64() <= Some(30), "no resend storm: {cmds}");
    assert_eq!(link_state(&s), "up");
}

/// Issue 11, finding 2: 200 idle sockets (or one header line every 2 s) were held for 45 s;
/// with 256 file descriptors, 300 idle sockets made `/health` and `/status` time out ("accept
/// error: Too many open files"), and the e-stop is HTTP too.
#[tokio::test]
async fn idle_and_trickling_sockets_are_closed_and_never_crowd_out_the_emergency_stop() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().to_str().unwrap().to_owned();
    // The station with 256 descriptors, as the finding had it (its hard limit too).
    let mut child = tokio::process::Command::new("bash")
        .arg("-c")
        .arg(r#"ulimit -n 256 && exec "$0" "$@""#)
        .arg(bin("station"))
        .args(["--sim", "--http", "127.0.0.1:0", "--data-dir", &data])
        .args(["--tokens", "op:operator:idle-test-operator-1"])
        .stdout(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let mut out = tokio::io::BufReader::new(child.stdout.take().unwrap());
    let url = tokio::time::timeout(Duration::from_secs(10), async {
        let mut line = String::new();
        loop {
            line.clear();
            tokio::io::AsyncBufReadExt::read_line(&mut out, &mut line).await.unwrap();
            if let Some(u) = line.trim().strip_prefix("station listening on ") {
                return u.trim_end_matches('/').to_owned();
            }
        }
    })
    .await
    .expect("the station starts");
    let addr: std::net::SocketAddr = url.trim_start_matches("http://").parse().unwrap();

    // One socket that trickles a header line every 2 s (accepted first), and 300 that never
    // send a byte.
    let mut slow = tokio::net::TcpStream::connect(addr).await.unwrap();
    slow.write_all(b"GET /api/v1/health HTTP/1.1\r\n").await.unwrap();
    let mut idle = Vec::new();
    for _ in 0..300 {
        if let Ok(s) = tokio::net::TcpStream::connect(addr).await {
            idle.push(s);
        }
    }
    let trickle = tokio::spawn(async move {
        let started = std::time::Instant::now();
        for i in 0..30 {
            tokio::time::sleep(Duration::from_secs(2)).await;
            if slow.write_all(format!("x-slow-{i}: 1\r\n").as_bytes()).await.is_err() {
                return started.elapsed();
            }
            let mut b = [0u8; 64];
            if let Ok(Ok(0)) = tokio::time::timeout(Duration::from_millis(10), slow.read(&mut b)).await {
                return started.elapsed();
            }
        }
        started.elapsed()
    });

    // Another address (the operator's tablet) is served at once: health and the e-stop.
    let other = reqwest::Client::builder()
        .local_address(Some("127.0.0.2".parse().unwrap()))
        .timeout(Duration::from_secs(2))
        .build()
        .unwrap();
    let h = other
        .get(format!("{url}/api/v1/health"))
        .send()
        .await
        .expect("health answered beside 300 idle sockets");
    assert_eq!(h.status(), 200);
    let e =
        other.post(format!("{url}/api/v1/estop")).bearer_auth("idle-test-operator-1").send().await.unwrap();
    assert_eq!(e.status(), 200, "the e-stop is served: {}", e.text().await.unwrap());

    // The idle sockets are closed by the station within its header-read timeout.
    let started = std::time::Instant::now();
    let mut closed = 0;
    for mut s in idle {
        let mut b = [0u8; 16];
        match tokio::time::timeout(Duration::from_secs(15), s.read(&mut b)).await {
            Ok(Ok(0)) | Ok(Err(_)) => closed += 1,
            other => panic!("an idle socket was not closed: {other:?}"),
        }
    }
    eprintln!("300 idle sockets closed within {:?}", started.elapsed());
    assert_eq!(closed, 300);
    let trickled = trickle.await.unwrap();
    eprintln!("the trickling socket was closed after {trickled:?}");
    // Cut at the header-read timeout at the latest; here sooner, as the oldest connection
    // not serving an operator it made room for the idle ones (issue 24).
    assert!(
        trickled < Duration::from_secs(15),
        "a trickled header is cut by the header-read timeout: {trickled:?}"
    );
    // (A fresh connection: the station closes a keep-alive idle for 10 s, and a pooled one
    // reused at that moment fails in the client.)
    let fresh = reqwest::Client::builder()
        .local_address(Some("127.0.0.2".parse().unwrap()))
        .pool_max_idle_per_host(0)
        .timeout(Duration::from_secs(2))
        .build()
        .unwrap();
    let m =
        fresh.get(format!("{url}/api/v1/metrics")).bearer_auth("idle-test-operator-1").send().await.unwrap();
    let text = m.text().await.unwrap();
    // Beyond the address's 64 places, each newcomer took the place of the oldest idle one
    // (issue 24; before, it was refused at once, and an operator from that address with it).
    let evicted =
        text.lines().find(|l| l.starts_with("station_http_connections_total{kind=\"evicted\"}")).unwrap();
    eprintln!("{evicted}");
    let n: f64 = evicted.rsplit(' ').next().unwrap().parse().unwrap();
    assert!(n >= 200.0, "most of the 300 made room by closing older idle ones: {evicted}");
}

/// Issue 11, finding 12 (in part): duplicate token names or secrets were accepted, and the
/// database files were 0644 beside a 0600 token.
#[tokio::test]
async fn duplicate_tokens_are_refused_and_the_records_are_the_operators_only() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let run = |tokens: &'static str| {
        let data = data.clone();
        async move {
            let out = tokio::time::timeout(
                Duration::from_secs(20),
                tokio::process::Command::new(bin("station"))
                    .args(["--sim", "--http", "127.0.0.1:0", "--tokens", tokens, "--data-dir"])
                    .arg(&data)
                    .output(),
            )
            .await
            .expect("refused at once")
            .unwrap();
            (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
        }
    };
    let (ok, err) = run("a:operator:secret-aaaaaaaaaaaaaaaa,a:viewer:secret-bbbbbbbbbbbbbbbb").await;
    assert!(!ok && err.contains("\"a\"") && err.contains("given twice"), "{err}");
    let (ok, err) = run("a:operator:secret-aaaaaaaaaaaaaaaa,b:viewer:secret-aaaaaaaaaaaaaaaa").await;
    assert!(!ok && err.contains("another token's"), "{err}");

    let (_station, _url) = station(&["--sim"], &data).await;
    for f in ["station.db", "operator.token"] {
        let mode = std::fs::metadata(data.join(f)).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode & 0o077, 0, "{f} is {mode:o}");
    }
    let mode = std::fs::metadata(data.join("recordings")).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode & 0o077, 0, "recordings/ is {mode:o}");
}

/// Issue 11, finding 12: a bad `--tokens` or a busy HTTP port was reported only after the
/// link's handshake (the log said "link up" first: the robot had been touched, its watchdog
/// armed). Both are found before the link is opened.
#[tokio::test]
async fn a_busy_port_or_bad_tokens_are_reported_before_the_robot_is_touched() {
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let busy_addr = busy.local_addr().unwrap().to_string();
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().to_str().unwrap();
    let cases: [(&[&str], &str); 2] = [
        (&["--http", &busy_addr], "binding HTTP"),
        (&["--http", "127.0.0.1:0", "--tokens", "a:viewer:short"], "--tokens"),
    ];
    for (args, says) in cases {
        let run = tokio::process::Command::new(bin("station"))
            .args(["--sim", "--data-dir", data])
            .args(args)
            .env("RUST_LOG", "info")
            .kill_on_drop(true)
            .output();
        let out = tokio::time::timeout(Duration::from_secs(10), run)
            .await
            .unwrap_or_else(|_| panic!("{args:?}: the station did not stop within 10 s"))
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}: exit {:?}", out.status);
        assert!(stderr.contains(says), "{args:?}: {stderr}");
        assert!(!stderr.contains("link up"), "{args:?}: the robot was touched first: {stderr}");
    }
}

/// A `--sim` station that the kernel does not schedule for 5 s (stopped with SIGSTOP, as a
/// machine busy at a higher priority leaves it) keeps its link and its run: its paced clock
/// waits for it (5 s is 500 s of clock at 100x, far beyond the link's 1 s timeout), and the
/// stall is counted in `/metrics`.
#[tokio::test]
async fn a_sim_station_not_scheduled_for_five_seconds_keeps_its_link_and_counts_the_stall() {
    let dir = tempfile::tempdir().unwrap();
    let mission = dir.path().join("mission.json");
    std::fs::write(&mission, r#"[{"kind": "advance", "to_m": 500.0, "speed_m_min": 5}]"#).unwrap();
    let (station, url) = station(
        &["--sim", "--speedup", "100", "--mission", mission.to_str().unwrap()],
        &dir.path().join("data"),
    )
    .await;
    until(&url, Duration::from_secs(30), "the link up and the run under way", |s| {
        link_state(s) == "up" && s["control"]["mission"]["state"] == "running"
    })
    .await;
    let expired_before = metric(&url, "station_clock_holds_expired_total").await;
    let stalled_before = metric(&url, "station_clock_stalled_seconds_total").await;
    station.stop_for(Duration::from_secs(5)).await;
    // Two wall seconds after it are 200 s of clock at 100x: a link that timed out, or a run
    // paused for it, shows within them.
    throughout(&url, Duration::from_secs(2), |s| {
        assert_eq!(s["link"]["sessions"], 1, "the link dropped: {}", s["link"]);
        assert_eq!(s["link"]["attempts"], 1, "the link dropped: {}", s["link"]);
        assert_eq!(s["control"]["mission"]["state"], "running", "{}", s["control"]);
    })
    .await;
    // No wait of the clock given up across the stop: the time stopped was not held against
    // its keepers.
    let expired = metric(&url, "station_clock_holds_expired_total").await - expired_before;
    assert_eq!(expired, 0.0, "waits given up across the stop");
    let stalled = metric(&url, "station_clock_stalled_seconds_total").await - stalled_before;
    assert!(stalled >= 4.5, "the stop counted as {stalled} s not scheduled");
}

/// A station (`--link tcp`, the winch on Modbus) that the kernel stops for longer than its
/// link's 1 s timeout (1.2 s with SIGSTOP, under the robot's own 1.5 s watchdog) finds the
/// robot's frames and the drive's answers waiting when it runs again: the time it was away is
/// not the robot's or the drive's silence, so the link stays up and no `winch_link` is raised.
/// (Three stops: after one, the station may take the watchdog's round or the waiting frames
/// first.)
#[tokio::test]
async fn a_station_stopped_past_its_link_timeout_keeps_its_link_and_its_winch() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0", "--modbus", "127.0.0.1:0"]);
    let robot_addr = robot.line_after("TCP ").await;
    let drive = robot.line_after("MODBUS ").await;
    let (station, url) =
        station(&["--link", &format!("tcp:{robot_addr}"), "--winch", &format!("tcp:{drive}")], dir.path())
            .await;
    until(&url, Duration::from_secs(10), "up with winch readings", |s| {
        link_state(s) == "up" && s["winch"]["payout_m"].is_number()
    })
    .await;
    for _ in 0..3 {
        station.stop_for(Duration::from_millis(1200)).await;
        // A second after it: the station's judgement of both silences has run many times.
        throughout(&url, Duration::from_secs(1), |s| {
            assert_eq!(s["link"]["sessions"], 1, "the link dropped: {}", s["link"]);
            let alarms: Vec<&str> = s["control"]["alarms"]
                .as_array()
                .unwrap()
                .iter()
                .filter_map(|a| a["kind"].as_str())
                .collect();
            assert!(!alarms.contains(&"winch_link"), "winch_link raised: {}", s["control"]["alarms"]);
        })
        .await;
    }
}
