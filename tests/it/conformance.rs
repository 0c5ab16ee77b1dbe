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
    "H1", "H2", "H5", "Q1", "W1", "W2", "W3", "W4", "W5", "P1", "P2", "P3", "C2", "C3", "C5", "C6", "C7", "S1",
    "F1", "F3", "F4",
];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robot_stub_passes_over_tcp_and_over_a_pty_at_115200_baud() {
    let mut tcp = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0"]);
    let addr = tcp.line_after("TCP").await;
    let mut pty = Proc::spawn("robot-stub", &["--pty", "--baud", "115200"]);
    let path = pty.line_after("PTY").await;
    let (over_tcp, over_pty) = tokio::join!(
        conformance(format!("tcp:{addr}")),
        conformance(format!("serial:{path}@115200"))
    );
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
    let cases = [
        ("duplicate-exec", "C5"),
        ("no-final-ack", "C3"),
        ("late-watchdog", "W4"),
        ("lie-fingerprint", "H1"),
        ("drive-in-failsafe", "F1"),
        ("no-supersede", "S1"),
        ("no-param-echo", "P2"),
    ];
    let mut robots = Vec::new();
    for (flag, _) in cases {
        let mut p = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0", "--misbehave", flag]);
        let addr = p.line_after("TCP").await;
        robots.push((p, addr));
    }
    let reports =
        futures::future::join_all(robots.iter().map(|(_, addr)| conformance(format!("tcp:{addr}")))).await;
    for ((flag, rule), (code, report)) in cases.iter().zip(reports) {
        let failed = rules(&report, "fail");
        assert_eq!(code, 1, "--misbehave {flag}: exit code (failed: {failed:?})");
        assert_eq!(
            failed,
            BTreeSet::from([rule.to_string()]),
            "--misbehave {flag} must fail {rule} and only it:\n{}",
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
