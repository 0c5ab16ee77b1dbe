//! The winch link under a late reply: the station and robot-stub as real processes, the winch
//! drive reached through a fault injector that holds back one of the drive's Modbus replies.

use crate::harness::*;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::SeqCst};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

const OPERATOR: &str = "winch-operator-secret-0123";

/// What the fault injector saw.
#[derive(Default)]
struct ProxyStats {
    /// Connections from the station.
    connections: AtomicU64,
    /// Replies from the drive (over all connections).
    replies: AtomicU64,
    /// The late reply has been held back (and sent, or dropped with its connection).
    late_done: AtomicBool,
    /// Setpoint writes (function 0x10) the station sent after the late reply.
    writes_after: AtomicU64,
}

/// Read one Modbus TCP frame (MBAP header and PDU).
async fn frame(s: &mut (impl AsyncReadExt + Unpin)) -> Option<Vec<u8>> {
    let mut head = [0u8; 6];
    s.read_exact(&mut head).await.ok()?;
    let len = usize::from(u16::from_be_bytes([head[4], head[5]]));
    let mut rest = vec![0u8; len];
    s.read_exact(&mut rest).await.ok()?;
    Some([head.to_vec(), rest].concat())
}

/// A fault injector between the station and a real Modbus drive: forwards every frame, but
/// holds the drive's reply number `late` (counted over all connections) back for `delay`.
async fn late_proxy(drive: SocketAddr, late: u64, delay: Duration) -> (SocketAddr, Arc<ProxyStats>) {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let stats = Arc::new(ProxyStats::default());
    let st = stats.clone();
    tokio::spawn(async move {
        while let Ok((client, _)) = listener.accept().await {
            st.connections.fetch_add(1, SeqCst);
            let Ok(upstream) = TcpStream::connect(drive).await else { return };
            let (mut cr, mut cw) = client.into_split();
            let (mut ur, mut uw) = upstream.into_split();
            let s1 = st.clone();
            tokio::spawn(async move {
                while let Some(f) = frame(&mut cr).await {
                    if f.get(7) == Some(&0x10) && s1.late_done.load(SeqCst) {
                        s1.writes_after.fetch_add(1, SeqCst);
                    }
                    if uw.write_all(&f).await.is_err() {
                        return;
                    }
                }
            });
            let s2 = st.clone();
            tokio::spawn(async move {
                while let Some(f) = frame(&mut ur).await {
                    if s2.replies.fetch_add(1, SeqCst) == late {
                        tokio::time::sleep(delay).await;
                        s2.late_done.store(true, SeqCst);
                    }
                    if cw.write_all(&f).await.is_err() {
                        return;
                    }
                }
            });
        }
    });
    (addr, stats)
}

async fn post(url: &str, path: &str, body: serde_json::Value) -> reqwest::StatusCode {
    reqwest::Client::new()
        .post(format!("{url}/api/v1{path}"))
        .bearer_auth(OPERATOR)
        .json(&body)
        .send()
        .await
        .unwrap()
        .status()
}

#[tokio::test]
async fn a_late_modbus_reply_is_never_used_the_winch_stays_controlled_and_the_link_does_not_flap() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0", "--modbus", "127.0.0.1:0"]);
    let robot_addr = robot.line_after("TCP ").await;
    let drive: SocketAddr = robot.line_after("MODBUS ").await.parse().unwrap();
    // Well after start-up: the 40th reply comes 0.8 s late (the driver gives up after 0.25 s).
    let (proxy, seen) = late_proxy(drive, 40, Duration::from_millis(800)).await;
    let tokens = format!("harness:viewer:{HARNESS_SECRET},op:operator:{OPERATOR}");
    let (_station, url) = station(
        &["--link", &format!("tcp:{robot_addr}"), "--winch", &format!("tcp:{proxy}"), "--tokens", &tokens],
        dir.path(),
    )
    .await;
    until(&url, Duration::from_secs(5), "up with winch readings", |s| {
        link_state(s) == "up" && s["winch"]["payout_m"].is_number()
    })
    .await;
    eventually(Duration::from_secs(15), "the drive answering after the late reply", || async {
        let n = seen.replies.load(SeqCst);
        if n >= 40 + 30 { Ok(()) } else { Err(n) }
    })
    .await;
    assert!(seen.late_done.load(SeqCst));

    // Still controlled: driving by hand changes the AUTO payout speed, which is written.
    assert_eq!(post(&url, "/control/lease", serde_json::json!({"reason": "winch test"})).await, 200);
    assert_eq!(
        post(&url, "/robot/drive", serde_json::json!({"velocity_m_min": 3.0, "hold_s": 10.0})).await,
        200
    );
    eventually(Duration::from_secs(5), "setpoints written after the late reply", || async {
        if seen.writes_after.load(SeqCst) > 0 { Ok(()) } else { Err(()) }
    })
    .await;
    let (s, _) = until(&url, Duration::from_secs(5), "paying out", |s| {
        s["winch"]["line_speed_m_min"].as_f64().is_some_and(|v| v > 1.0)
    })
    .await;
    assert_eq!(post(&url, "/robot/stop", serde_json::json!(null)).await, 200);

    let errors = metric(&url, "station_winch_exchanges_total{kind=\"error\"}").await;
    assert_eq!(errors, 1.0, "only the late exchange failed: no stale reply answered a later request");
    assert_eq!(seen.connections.load(SeqCst), 2, "the driver reconnected once, dropping the late reply");
    assert_eq!(s["link"]["sessions"], 1, "the robot link never flapped");
    assert_eq!(link_state(&s), "up");
    assert_eq!(s["winch"]["commanded"], "speed");
}

/// A fault injector that forwards Modbus TCP both ways until `cut` is set; then it closes
/// every connection and refuses new ones until `cut` is cleared.
async fn cuttable_proxy(drive: SocketAddr) -> (SocketAddr, Arc<AtomicBool>) {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let cut = Arc::new(AtomicBool::new(false));
    let c = cut.clone();
    tokio::spawn(async move {
        while let Ok((client, _)) = listener.accept().await {
            if c.load(SeqCst) {
                drop(client);
                continue;
            }
            let Ok(upstream) = TcpStream::connect(drive).await else { return };
            let (mut cr, mut cw) = client.into_split();
            let (mut ur, mut uw) = upstream.into_split();
            let (c1, c2) = (c.clone(), c.clone());
            tokio::spawn(async move {
                while let Some(f) = frame(&mut cr).await {
                    if c1.load(SeqCst) || uw.write_all(&f).await.is_err() {
                        return;
                    }
                }
            });
            tokio::spawn(async move {
                while let Some(f) = frame(&mut ur).await {
                    if c2.load(SeqCst) || cw.write_all(&f).await.is_err() {
                        return;
                    }
                }
            });
        }
    });
    (addr, cut)
}

fn alarm_kinds(s: &serde_json::Value) -> Vec<String> {
    s["control"]["alarms"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["kind"].as_str().unwrap().to_owned())
        .collect()
}

/// Issue 11, finding 3: with the drive gone ("winch read failed: Broken pipe" 4413 times)
/// there was no alarm and the mission finished without winch data.
#[tokio::test]
async fn a_silent_winch_drive_raises_winch_link_holds_the_mission_and_the_driver_reconnects() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0", "--modbus", "127.0.0.1:0"]);
    let robot_addr = robot.line_after("TCP ").await;
    let drive: SocketAddr = robot.line_after("MODBUS ").await.parse().unwrap();
    let (proxy, cut) = cuttable_proxy(drive).await;
    let tokens = format!("harness:viewer:{HARNESS_SECRET},op:operator:{OPERATOR}");
    let (_station, url) = station(
        &["--link", &format!("tcp:{robot_addr}"), "--winch", &format!("tcp:{proxy}"), "--tokens", &tokens],
        dir.path(),
    )
    .await;
    until(&url, Duration::from_secs(5), "up with winch readings", |s| {
        link_state(s) == "up" && s["winch"]["payout_m"].is_number()
    })
    .await;
    assert_eq!(post(&url, "/control/lease", serde_json::json!({"reason": "winch test"})).await, 200);
    let mission = serde_json::json!({"name": "winch cut", "pipeline_id": 1,
        "steps": [{"kind": "advance", "to_m": 30, "speed_m_min": 3}]});
    assert_eq!(post(&url, "/missions", mission).await, 201);
    assert_eq!(post(&url, "/missions/1/start", serde_json::json!(null)).await, 200);
    until(&url, Duration::from_secs(10), "the mission moving", |s| {
        s["control"]["mission"]["state"] == "running" && s["telemetry"]["speed_m_min"].as_f64() > Some(1.0)
    })
    .await;

    cut.store(true, SeqCst);
    let (s, took) = until(&url, Duration::from_secs(8), "winch_link raised and the mission held", |s| {
        alarm_kinds(s).contains(&"winch_link".to_owned()) && s["control"]["mission"]["state"] == "paused"
    })
    .await;
    eprintln!("winch_link after {took:?}: {}", s["control"]["mission"]["reason"]);
    assert!(s["winch"]["age_ms"].as_f64() > Some(1000.0), "the reading shown is marked old: {}", s["winch"]);
    until(&url, Duration::from_secs(5), "the robot stopped", |s| {
        s["telemetry"]["speed_m_min"].as_f64().is_some_and(|v| v.abs() < 0.05)
    })
    .await;
    assert_eq!(post(&url, "/runs/1/resume", serde_json::json!(null)).await, 409, "no resume while it holds");
    let clear = serde_json::json!({"reason": "drive checked"});
    assert_eq!(
        post(&url, "/alarms/winch_link/clear", clear.clone()).await,
        409,
        "not cleared while the drive is silent"
    );

    cut.store(false, SeqCst);
    until(&url, Duration::from_secs(8), "the driver reconnected", |s| {
        s["winch"]["age_ms"].as_f64().is_some_and(|a| a < 300.0)
    })
    .await;
    // The drive's own watchdog locked the drum meanwhile, and the robot pulled against it
    // (snag, over-tension, the drive's latched faults). In order: the drive's faults are reset
    // through its register, its link alarm cleared, the tether let out to its back-tension
    // (the winch holds TENSION while over-tension is active), then the rest, then the resume.
    let s = status(&url).await.unwrap();
    eprintln!("alarms to clear: {:?}", alarm_kinds(&s));
    for k in ["winch_fault", "winch_link"] {
        if alarm_kinds(&s).iter().any(|a| a == k) {
            assert_eq!(post(&url, &format!("/alarms/{k}/clear"), clear.clone()).await, 200, "clearing {k}");
        }
    }
    until(&url, Duration::from_secs(10), "the tether let out to its back-tension", |s| {
        s["winch"]["tension_n"].as_f64().is_some_and(|t| t < 1000.0)
    })
    .await;
    // The drive's over-tension latch came back while the tension was still high: a second
    // reset, now that it is low, clears it for good.
    for k in alarm_kinds(&status(&url).await.unwrap()) {
        assert_eq!(post(&url, &format!("/alarms/{k}/clear"), clear.clone()).await, 200, "clearing {k}");
    }
    until(&url, Duration::from_secs(5), "no alarm left and the drive's faults reset", |s| {
        alarm_kinds(s).is_empty() && s["winch"]["faults"] == serde_json::json!([])
    })
    .await;
    assert_eq!(post(&url, "/runs/1/resume", serde_json::json!(null)).await, 200);
    until(&url, Duration::from_secs(20), "moving again with the winch following", |s| {
        s["control"]["mission"]["state"] == "running"
            && s["telemetry"]["speed_m_min"].as_f64() > Some(1.0)
            && s["winch"]["line_speed_m_min"].as_f64() > Some(1.0)
    })
    .await;
}

/// Issue 11, finding 4: the station killed and restarted 3 s later found the drive's watchdog
/// fault latched; it came back within 0.1 s of each of 1324 clears and the run could never
/// resume (no reset was written; then, with the reset, a reading from before it re-raised it).
#[tokio::test]
async fn a_watchdog_fault_left_by_a_dead_station_is_cleared_and_the_run_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0", "--modbus", "127.0.0.1:0"]);
    let robot_addr = robot.line_after("TCP ").await;
    let drive = robot.line_after("MODBUS ").await;
    let tokens = format!("harness:viewer:{HARNESS_SECRET},op:operator:{OPERATOR}");
    let args =
        ["--link", &format!("tcp:{robot_addr}"), "--winch", &format!("tcp:{drive}"), "--tokens", &tokens];
    let data = dir.path().join("data");
    let (mut first, url) = station(&args, &data).await;
    until(&url, Duration::from_secs(5), "up with winch readings", |s| {
        link_state(s) == "up" && s["winch"]["faults"] == serde_json::json!([])
    })
    .await;
    assert_eq!(post(&url, "/control/lease", serde_json::json!({"reason": "watchdog test"})).await, 200);
    let mission = serde_json::json!({"name": "watchdog", "pipeline_id": 1,
        "steps": [{"kind": "advance", "to_m": 30, "speed_m_min": 3}]});
    assert_eq!(post(&url, "/missions", mission).await, 201);
    assert_eq!(post(&url, "/missions/1/start", serde_json::json!(null)).await, 200);
    until(&url, Duration::from_secs(10), "moving", |s| s["telemetry"]["odometry_m"].as_f64() > Some(0.2))
        .await;
    first.kill().await;
    // Longer than the drive's 2 s watchdog: it locks and latches the fault.
    tokio::time::sleep(Duration::from_secs(3)).await;

    let (_second, url) = station(&args, &data).await;
    let (s, _) = until(&url, Duration::from_secs(10), "the watchdog fault seen", |s| {
        s["winch"]["faults"].as_array().is_some_and(|f| f.iter().any(|x| x == "watchdog"))
            && s["control"]["mission"]["state"] == "paused"
    })
    .await;
    eprintln!("after the restart: {:?}", alarm_kinds(&s));
    assert_eq!(post(&url, "/control/lease", serde_json::json!({"reason": "watchdog test"})).await, 200);
    let clear = serde_json::json!({"reason": "station restarted"});
    assert_eq!(post(&url, "/alarms/winch_fault/clear", clear.clone()).await, 200);
    until(&url, Duration::from_secs(5), "the drive's faults reset, the alarm staying cleared", |s| {
        s["winch"]["faults"] == serde_json::json!([]) && !alarm_kinds(s).contains(&"winch_fault".to_owned())
    })
    .await;
    // It stays cleared (was: back within 0.1 s).
    let later = eventually(Duration::from_secs(5), "a second of readings after the clear", || async {
        let s = status(&url).await.unwrap();
        let n = s["winch"]["age_ms"].as_f64().unwrap_or(1e9);
        if n < 200.0 { Ok(s) } else { Err(n) }
    })
    .await;
    assert!(!alarm_kinds(&later).contains(&"winch_fault".to_owned()));
    // The robot's own latch from the dead station, then the resume.
    for k in alarm_kinds(&status(&url).await.unwrap()) {
        if k == "link_loss" || k == "robot_failsafe" {
            assert_eq!(post(&url, &format!("/alarms/{k}/clear"), clear.clone()).await, 200, "clearing {k}");
        }
    }
    until(&url, Duration::from_secs(5), "nothing holds the robot", |s| alarm_kinds(s).is_empty()).await;
    assert_eq!(post(&url, "/runs/1/resume", serde_json::json!(null)).await, 200);
    until(&url, Duration::from_secs(10), "the run moving again", |s| {
        s["control"]["mission"]["state"] == "running" && s["telemetry"]["speed_m_min"].as_f64() > Some(1.0)
    })
    .await;
}
