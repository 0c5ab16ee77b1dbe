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
