//! The station at its operating point, as real processes (release build): `robot-stub` at 1x
//! with 50 Hz telemetry and its winch on Modbus TCP, the station recording. Three figures:
//! - CPU of the station process at the 50 Hz operating rate, with no client and with 20
//!   WebSocket clients (target under 1 % of one core);
//! - command round trip (`POST /robot/stop` to the robot's `Done` and back) over loopback TCP
//!   while ingesting at 50 Hz with 20 WebSocket clients (target p99 under 1 ms);
//! - the same over a 115 200-baud pseudo-terminal (the robot-stub paces its line at the baud
//!   rate, answers ahead of queued telemetry as WIRE.md's O1 asks) with 50 Hz telemetry, and
//!   over 57 600 baud with 25 Hz: the target is the line-free round trip (telemetry at 1 Hz)
//!   plus the mean wait for the telemetry frame already on the line (occupancy × half a
//!   frame), within 1.2x.
//!
//! `cargo build --release --workspace --bins && cargo bench -p e2e --bench operating`

#[allow(dead_code)]
#[path = "../it/harness.rs"]
mod harness;

use harness::*;
use std::time::{Duration, Instant};

const N: usize = 1000;
const CPU_SPAN: Duration = Duration::from_secs(30);

/// utime + stime of a process, seconds.
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // Fields after the command name (which is in parentheses and may hold spaces).
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
    ticks / 100.0 // USER_HZ
}

async fn cpu_percent(pid: u32) -> f64 {
    let (c0, t0) = (cpu_s(pid), Instant::now());
    tokio::time::sleep(CPU_SPAN).await;
    (cpu_s(pid) - c0) / t0.elapsed().as_secs_f64() * 100.0
}

/// `n` sequential stops after 100 warm-up, each after a pause of 0–25 ms drawn at random (an
/// operator's stop comes at any moment: back-to-back requests would lock to the telemetry's
/// period and always meet its frame at the same phase); sorted round trips, ms.
async fn stops(url: &str, n: usize) -> Vec<f64> {
    let c = reqwest::Client::new();
    let token = token_for(url);
    let r = c
        .post(format!("{url}/api/v1/control/lease"))
        .bearer_auth(&token)
        .json(&serde_json::json!({"reason": "bench"}))
        .send()
        .await
        .unwrap();
    assert!(r.status().is_success(), "lease: {}", r.status());
    let mut rtt = Vec::with_capacity(n);
    let mut seed: u64 = 0x9e37_79b9_7f4a_7c15;
    for i in 0..n + 100 {
        // xorshift64: a pause of 0–25 ms.
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        tokio::time::sleep(Duration::from_micros(seed % 25_000)).await;
        let t = Instant::now();
        let r = c.post(format!("{url}/api/v1/robot/stop")).bearer_auth(&token).send().await.unwrap();
        let ok = r.status().is_success();
        let body = r.text().await.unwrap_or_default();
        let dt = t.elapsed();
        assert!(ok, "stop refused: {body}");
        if i >= 100 {
            rtt.push(dt.as_secs_f64() * 1e3);
        }
    }
    rtt.sort_by(f64::total_cmp);
    rtt
}

fn q(v: &[f64], p: f64) -> f64 {
    v[((v.len() as f64 - 1.0) * p).round() as usize]
}

/// A station (operator token from `--sim`-less `--tokens`) on `link` and `winch`.
async fn station_on(link: &str, winch: &str, dir: &std::path::Path) -> (Proc, String) {
    let secret = "bench-operator-secret-0123";
    let tokens = format!("bench:operator:{secret}");
    let (p, url) =
        station(&["--link", link, "--winch", winch, "--tokens", &tokens, "--http-rate", "100000"], dir).await;
    register_token(&url, secret);
    until(&url, Duration::from_secs(20), "link up", |s| link_state(s) == "up").await;
    (p, url)
}

/// The bytes of a telemetry frame on the wire (the WIRE.md vector's).
fn telemetry_frame_bytes() -> f64 {
    use protocol::{Envelope, Seq, Uplink};
    let mut buf = [0u8; 512];
    let env = Envelope { seq: Seq(50_000), msg: Uplink::Telemetry(protocol::vectors::telemetry()) };
    protocol::encode_frame(&env, &mut buf).unwrap() as f64
}

/// The bytes a stop and its `Done` need on the wire at `baud` (8N1), ms.
fn wire_ms(baud: f64) -> f64 {
    use protocol::{Ack, AckStatus, Command, CommandFrame, CommandId, Downlink, Envelope, Seq, Uplink};
    let mut buf = [0u8; 512];
    let id = CommandId(5000);
    let down = protocol::encode_frame(
        &Envelope { seq: Seq(5000), msg: Downlink::Command(CommandFrame { id, command: Command::Stop }) },
        &mut buf,
    )
    .unwrap();
    let up = protocol::encode_frame(
        &Envelope { seq: Seq(50_000), msg: Uplink::Ack(Ack { id, status: AckStatus::Done }) },
        &mut buf,
    )
    .unwrap();
    (down + up) as f64 * 10.0 / baud * 1e3
}

#[tokio::main]
async fn main() {
    let dir = tempfile::tempdir().unwrap();

    // Loopback TCP.
    let mut robot = Proc::spawn("robot-stub", &["--tcp", "127.0.0.1:0", "--modbus", "127.0.0.1:0"]);
    let addr = robot.line_after("TCP ").await;
    let drive = robot.line_after("MODBUS ").await;
    let (st, url) =
        station_on(&format!("tcp:{addr}"), &format!("tcp:{drive}"), &dir.path().join("tcp")).await;
    let pid = st.child.id().unwrap();
    tokio::time::sleep(Duration::from_secs(5)).await; // past the start's one-off work
    let idle = cpu_percent(pid).await;
    let readers = ws_readers(&url, 20).await;
    let with_clients = cpu_percent(pid).await;
    println!(
        "CPU of the station at 50 Hz telemetry, recording, {}s each: {idle:.2} % of one core with no client, \
         {with_clients:.2} % with 20 WebSocket clients",
        CPU_SPAN.as_secs()
    );
    let rtt = stops(&url, N).await;
    println!(
        "POST /robot/stop over loopback TCP, 50 Hz ingest, 20 WebSocket clients, {N} sequential: \
         p50 {:.2} ms, p90 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        q(&rtt, 0.5),
        q(&rtt, 0.9),
        q(&rtt, 0.99),
        rtt[rtt.len() - 1]
    );
    for r in &readers {
        assert!(!r.is_finished(), "a WebSocket client was dropped");
    }
    drop(readers);
    drop(st);
    drop(robot);

    // A pseudo-terminal paced at the baud rate: the line to itself (telemetry at 1 Hz) first,
    // for the line-free round trip; then with the telemetry sharing it (115 200 baud at 50 Hz,
    // 68 % of the line; 57 600 at 25 Hz, 68 % too). The robot sends answers ahead of queued
    // telemetry (WIRE.md O1), so a stop's answer waits at most for the frame already on the
    // line: on average occupancy × half a frame.
    let frame_bytes = telemetry_frame_bytes();
    for baud in [115_200.0f64, 57_600.0] {
        let busy_hz = if baud > 100_000.0 { 50.0 } else { 25.0 };
        let wire = wire_ms(baud);
        let mut free_p50 = None;
        for hz in [1.0f64, busy_hz] {
            let (b, h) = (format!("{baud}"), format!("{hz}"));
            let mut robot = Proc::spawn(
                "robot-stub",
                &["--pty", "--baud", &b, "--telemetry-hz", &h, "--modbus", "127.0.0.1:0"],
            );
            let pty = robot.line_after("PTY ").await;
            let drive = robot.line_after("MODBUS ").await;
            let (st, url) = station_on(
                &format!("serial:{pty}@{baud}"),
                &format!("tcp:{drive}"),
                &dir.path().join(format!("pty-{baud}-{hz}")),
            )
            .await;
            let readers = ws_readers(&url, 20).await;
            let rtt = stops(&url, N).await;
            let p50 = q(&rtt, 0.5);
            let frame_ms = frame_bytes * 10.0 / baud * 1e3;
            let occupancy = hz * frame_ms / 1e3;
            let target = free_p50.map(|free: f64| 1.2 * (free + occupancy * frame_ms / 2.0));
            println!(
                "POST /robot/stop over a {baud} baud pty, {hz} Hz telemetry on the same line ({:.0} % of it, \
                 {frame_ms:.2} ms a frame), 20 WebSocket clients, {N} sequential: p50 {p50:.2} ms, p90 {:.2} ms, \
                 p99 {:.2} ms, max {:.2} ms; the bytes need {wire:.2} ms on the wire{}",
                occupancy * 100.0,
                q(&rtt, 0.9),
                q(&rtt, 0.99),
                rtt[rtt.len() - 1],
                match target {
                    None => " (the line-free round trip)".to_string(),
                    Some(t) => format!(
                        "; target 1.2 × ({:.2} line-free + {:.2} wait for the frame on the line) = {t:.2} ms: {}",
                        free_p50.unwrap(),
                        occupancy * frame_ms / 2.0,
                        if p50 <= t { "met" } else { "NOT met" }
                    ),
                }
            );
            free_p50.get_or_insert(p50);
            drop(readers);
            drop(st);
            drop(robot);
        }
    }
}
