//! `station conformance` against robot-stub: it passes over TCP and over a pseudo-terminal at
//! 115 200 baud, and each deliberate breach of WIRE.md (`robot-stub --misbehave …`) is caught by
//! the rule that names it and by no other.

use crate::harness::{Proc, bin};
use serde_json::Value;
use std::collections::BTreeSet;

/// Run the tester against `link`; its exit code and its JSON report.
async fn conformance(link: String) -> (i32, Value) {
    let out = tokio::process::Command::new(bin("station"))
        .args(["conformance", "--link", &link, "--json"])
        .output()
        .await
        .expect("running station conformance");
    let text = String::from_utf8_lossy(&out.stdout);
    let report: Value = serde_json::from_str(&text).unwrap_or_else(|e| {
        panic!("not a JSON report ({e}): {text}\nstderr: {}", String::from_utf8_lossy(&out.stderr))
    });
    (out.status.code().unwrap_or(-1), report)
}

fn rules(report: &Value, result: &str) -> BTreeSet<String> {
    report["checks"]
        .as_array()
        .expect("checks")
        .iter()
        .filter(|c| c["result"] == result)
        .map(|c| c["rule"].as_str().unwrap().to_owned())
        .collect()
}

fn failures(report: &Value) -> String {
    report["checks"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["result"] == "fail")
        .map(|c| format!("{} {}: {}", c["rule"], c["name"], c["evidence"]))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Every rule the tester must judge on a freshly started robot-stub.
const EXPECTED: [&str; 21] = [
    "H1", "H2", "H5", "Q1", "W1", "W2", "W3", "W4", "W5", "P1", "P2", "P3", "C2", "C3", "C5", "C6", "C7",
    "S1", "F1", "F3", "F4",
];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_stub_passes_over_tcp_and_over_a_pty_at_115200_baud() {
    let mut tcp = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0"]);
    let addr = tcp.line_after("TCP").await;
    let mut pty = Proc::spawn("robot-stub", &["--pty", "--baud", "115200"]);
    let path = pty.line_after("PTY").await;
    let (over_tcp, over_pty) =
        tokio::join!(conformance(format!("tcp:{addr}")), conformance(format!("serial:{path}@115200")));
    for (name, (code, report)) in [("tcp", over_tcp), ("pty", over_pty)] {
        assert_eq!(report["failed"], 0, "{name}: {}", failures(&report));
        assert_eq!(code, 0, "{name}: exit code");
        let passed = rules(&report, "pass");
        for r in EXPECTED {
            assert!(passed.contains(r), "{name}: rule {r} was not judged: passed {passed:?}");
        }
        assert!(passed.contains("§1") && passed.contains("SetBend"), "{name}: {passed:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_misbehaviour_is_caught_by_the_rule_that_names_it() {
    // (`no-supersede` drops both supersession rules: a stop's, S1, and a slot's, S3.)
    let cases: [(&str, &[&str]); 7] = [
        ("duplicate-exec", &["C5"]),
        ("no-final-ack", &["C3"]),
        ("late-watchdog", &["W4"]),
        ("lie-fingerprint", &["H1"]),
        ("drive-in-failsafe", &["F1"]),
        ("no-supersede", &["S1", "S3"]),
        ("no-param-echo", &["P2"]),
    ];
    let mut robots = Vec::new();
    for (flag, _) in cases {
        let mut p = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0", "--misbehave", flag]);
        let addr = p.line_after("TCP").await;
        robots.push((p, addr));
    }
    let reports =
        futures::future::join_all(robots.iter().map(|(_, addr)| conformance(format!("tcp:{addr}")))).await;
    for ((flag, named), (code, report)) in cases.iter().zip(reports) {
        let failed = rules(&report, "fail");
        assert_eq!(code, 1, "--misbehave {flag}: exit code (failed: {failed:?})");
        let expected: BTreeSet<String> = named.iter().map(|r| r.to_string()).collect();
        assert_eq!(
            failed,
            expected,
            "--misbehave {flag} must fail {named:?} and only those:\n{}",
            failures(&report)
        );
    }
}

#[tokio::test]
async fn a_link_that_cannot_be_opened_is_exit_2_naming_it() {
    let out = tokio::process::Command::new(bin("station"))
        .args(["conformance", "--link", "serial:/nonexistent/robot-tty@115200"])
        .output()
        .await
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/robot-tty"), "{err}");
}

/// The robot written from WIRE.md alone (`tests/wire-robot/robot.py`, Python, by engineers who
/// did not read the Rust): the tester passes it, and the station runs a mission with it and
/// reads back a parameter it clamps. A second robot from the spec, so that the station does not
/// agree with robot-stub by construction only.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_robot_written_from_wire_md_alone_passes_and_runs_a_mission_with_the_station() {
    use tokio::io::AsyncBufReadExt;
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("wire-robot/robot.py");
    let mut robot = tokio::process::Command::new("python3")
        .arg(&script)
        .args(["--tcp", "127.0.0.1:0", "--telemetry-cap-hz", "20"])
        .stdout(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .expect("python3 runs the robot");
    let mut lines = tokio::io::BufReader::new(robot.stdout.take().unwrap()).lines();
    let addr = tokio::time::timeout(std::time::Duration::from_secs(10), async {
        while let Some(l) = lines.next_line().await.unwrap() {
            if let Some(a) = l.strip_prefix("TCP ") {
                return a.trim().to_owned();
            }
        }
        panic!("robot.py exited before saying its address");
    })
    .await
    .expect("robot.py says its address");
    tokio::spawn(async move { while let Ok(Some(_)) = lines.next_line().await {} });
    let (code, report) = conformance(format!("tcp:{addr}")).await;
    assert_eq!(report["failed"], 0, "{}", failures(&report));
    assert_eq!(code, 0);

    let dir = tempfile::tempdir().unwrap();
    let op = "wire-robot-operator-secret";
    let tokens = format!("op:operator:{op},harness:viewer:{}", crate::harness::HARNESS_SECRET);
    let (_station, url) =
        crate::harness::station(&["--link", &format!("tcp:{addr}"), "--tokens", &tokens], dir.path()).await;
    crate::harness::until(&url, std::time::Duration::from_secs(15), "link up", |s| {
        crate::harness::link_state(s) == "up"
    })
    .await;
    let c = reqwest::Client::new();
    let call = |method: reqwest::Method, path: &str, body: Option<Value>| {
        let mut r = c.request(method, format!("{url}/api/v1{path}")).bearer_auth(op);
        if let Some(b) = body {
            r = r.json(&b);
        }
        async move {
            let resp = r.send().await.unwrap();
            (resp.status().as_u16(), resp.json::<Value>().await.unwrap_or(Value::Null))
        }
    };
    use reqwest::Method as M;
    assert_eq!(
        call(M::POST, "/control/lease", Some(serde_json::json!({"reason": "wire robot"}))).await.0,
        200
    );
    let (s, put) =
        call(M::PUT, "/robot/params/telemetry_rate_hz", Some(serde_json::json!({"value": 40.0}))).await;
    assert_eq!((s, &put["value"]), (200, &serde_json::json!(20.0)), "the robot's clamped value: {put}");
    let (s, m) = call(
        M::POST,
        "/missions",
        Some(serde_json::json!({"name": "wire robot", "pipeline_id": 1,
            "steps": [{"kind": "advance", "to_m": 3.0, "speed_m_min": 5.0}]})),
    )
    .await;
    assert_eq!(s, 201, "{m}");
    let (s, r) = call(M::POST, &format!("/missions/{}/start", m["id"]), None).await;
    assert!(s == 200 || s == 201, "{s} {r}");
    let (done, took) =
        crate::harness::until(&url, std::time::Duration::from_secs(90), "the mission completed", |s| {
            s["control"]["mission"]["state"] == "completed"
        })
        .await;
    assert!(done["telemetry"]["odometry_m"].as_f64().unwrap() >= 2.9, "{}", crate::harness::brief(&done));
    eprintln!("the mission with robot.py completed in {took:?}");
}
