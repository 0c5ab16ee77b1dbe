//! `robot-stub` and `station` as two processes over a pseudo-terminal and over TCP.

use crate::harness::*;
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
