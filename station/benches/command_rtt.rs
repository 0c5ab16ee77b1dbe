//! Command round trip through the whole station: an HTTP request over loopback TCP, the
//! handler's checks (token, role, lease), the link's command table, the real codec to the
//! embedded robot (in-memory duplex, 1× clock), the robot's `Done`, the HTTP response.
//! `cargo bench -p station --bench command_rtt`. Target: p99 under 5 ms.

use station::{Config, Station};
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

const TOKEN: &str = "bench-operator-secret-0123";
const N: usize = 2000;

#[tokio::main]
async fn main() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config::sim_for_tests(dir.path().into());
    cfg.tokens = Some(format!("bench:operator:{TOKEN}"));
    cfg.http_rate = 100_000;
    let stop = CancellationToken::new();
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let base = format!("http://{}/api/v1", st.http_addr);
    let c = reqwest::Client::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while st.link.status.borrow().state != station::link::LinkState::Up {
        assert!(Instant::now() < deadline, "link up");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let r = c
        .post(format!("{base}/control/lease"))
        .bearer_auth(TOKEN)
        .json(&serde_json::json!({"reason": "bench"}))
        .send()
        .await
        .unwrap();
    assert!(r.status().is_success());
    let mut rtt = Vec::with_capacity(N);
    for i in 0..N + 100 {
        let t = Instant::now();
        let r = c.post(format!("{base}/robot/stop")).bearer_auth(TOKEN).send().await.unwrap();
        let ok = r.status().is_success();
        let _ = r.bytes().await;
        let dt = t.elapsed();
        assert!(ok, "stop refused");
        if i >= 100 {
            rtt.push(dt.as_secs_f64() * 1e3);
        }
    }
    rtt.sort_by(f64::total_cmp);
    let q = |p: f64| rtt[((rtt.len() as f64 - 1.0) * p).round() as usize];
    println!(
        "POST /robot/stop → robot Done → 200, {N} sequential requests (after 100 warm-up): p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        q(0.5),
        q(0.9),
        q(0.99),
        rtt[rtt.len() - 1]
    );
    stop.cancel();
    st.join().await;
}
