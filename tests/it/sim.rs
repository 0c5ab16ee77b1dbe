//! `station --sim` in-process: the embedded robot over the real codec and link.

use crate::harness::*;
use station::Station;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

#[tokio::test]
async fn embedded_simulator_streams_telemetry_and_answers_pings() {
    let dir = tempfile::tempdir().unwrap();
    let stop = CancellationToken::new();
    let st = Station::start(test_config(dir.path().into()), stop.clone()).await.unwrap();
    let url = format!("http://{}", st.http_addr);
    let (s, _) = until(&url, Duration::from_secs(5), "up with an rtt", |s| {
        link_state(s) == "up" && s["link"]["rtt_ms"].is_number() && robot_time(s).is_some()
    })
    .await;
    assert_eq!(s["link"]["transport"], "sim:embedded");
    assert_eq!(s["link"]["robot_mode"], "idle");
    assert_eq!(s["telemetry"]["mode"], "idle");
    assert_eq!(s["telemetry"]["wheels"][0]["compression_mm"], 31.219);
    assert!(s["link"]["rtt_ms"].as_f64().unwrap() < 100.0);
    let view = *st.sim.as_ref().unwrap().borrow();
    assert!(view.handshaken, "the embedded robot saw the handshake");
    stop.cancel();
    tokio::time::timeout(Duration::from_secs(5), st.join()).await.expect("every task stops on shutdown");
}

#[tokio::test]
async fn speedup_runs_the_shared_clock_faster() {
    let dir = tempfile::tempdir().unwrap();
    let stop = CancellationToken::new();
    let mut cfg = test_config(dir.path().into());
    cfg.speedup = 20.0;
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let url = format!("http://{}", st.http_addr);
    let (a, _) = until(&url, Duration::from_secs(5), "telemetry", |s| robot_time(s).is_some()).await;
    let wall = std::time::Instant::now();
    let t0 = robot_time(&a).unwrap();
    let (b, _) = until(&url, Duration::from_secs(5), "10 s of robot time", |s| {
        robot_time(s).is_some_and(|t| t > t0 + 10.0)
    })
    .await;
    // Faster than wall time, not how much faster: the paced clock slows by design when the
    // machine cannot keep up (a loaded CI machine), and speed is the benchmarks' business.
    let ratio = (robot_time(&b).unwrap() - t0) / wall.elapsed().as_secs_f64();
    assert!(ratio > 2.0, "robot time ran only {ratio:.1}x wall time at speedup 20");
    // The link stayed up throughout: the heartbeats and the robot's failsafe share the clock.
    assert_eq!(link_state(&b), "up");
    assert_eq!(b["link"]["robot_failsafes"], serde_json::json!([]));
    stop.cancel();
    st.join().await;
}
