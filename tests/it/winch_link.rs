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

/// A counter of the station's `/metrics`.
async fn metric(url: &str, line_start: &str) -> f64 {
    let text = reqwest::Client::new()
        .get(format!("{url}/api/v1/metrics"))
        .bearer_auth(token_for(url))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(line_start)?.trim().parse().ok())
        .unwrap_or_else(|| panic!("no {line_start} in\n{text}"))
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
    assert_eq!(post(&url, "/robot/drive", serde_json::json!({"velocity_m_min": 3.0})).await, 200);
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
