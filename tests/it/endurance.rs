//! Issue 15: time that keeps up. The whole station (`--sim`: link, control, winch over Modbus,
//! recorder, API, WebSocket clients) driven through a long mission as fast as the machine
//! allows, on the paced clock (the `clock` crate): the link must never drop, however loaded the
//! machine. Two runs of one harness:
//! - the 1500 m mission at `--speedup 100` (the highest speedup the README names), which the
//!   test command runs in the background at the lowest priority beside the whole suite, so
//!   that it is starved as a loaded machine would starve it (BENCHMARKS.md has the figures);
//! - the soak: a 25-hour mission (1500 m at 1 m/min) with 5 WebSocket clients, sampling the
//!   station's memory and open file descriptors; flat is the assertion (tolerances below).
//!   `SOAK_HOURS` shortens it (1 m/min for that long), `SOAK_SPEEDUP` (default 1000: as fast
//!   as the paced clock goes); BENCHMARKS.md has the command and the figures.

use crate::harness::*;
use std::time::{Duration, Instant};

/// After the first tenth of the run (caches, the first recording file, the WebSocket
/// buffers), the resident set may grow by at most this much.
const RSS_GROWTH_LIMIT_KIB: u64 = 16 * 1024;
/// Open file descriptors may vary by at most this much (a recording rotating to its next
/// file, an HTTP connection of the poller).
const FD_SPREAD_LIMIT: u64 = 4;

struct Sample {
    wall_s: f64,
    clock_s: f64,
    odometry_m: f64,
    rss_kib: u64,
    fds: u64,
}

fn rss_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

fn fds(pid: u32) -> u64 {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count() as u64)
}

/// Run `to_m` metres at `speed_m_min` through a `--sim` station at `speedup` with `clients`
/// WebSocket readers; sample every `every`; wait at most `limit` (wall) for the run to
/// complete. Asserts one link session throughout and the run completed; returns the samples.
async fn long_mission(
    to_m: f64,
    speed_m_min: f64,
    speedup: &str,
    clients: usize,
    every: Duration,
    limit: Duration,
) -> (Vec<Sample>, serde_json::Value) {
    let dir = tempfile::tempdir().unwrap();
    let mission = dir.path().join("mission.json");
    std::fs::write(
        &mission,
        format!(r#"[{{"kind": "advance", "to_m": {to_m}, "speed_m_min": {speed_m_min}}}]"#),
    )
    .unwrap();
    // (Starting, the station and the simulator get what a loaded machine leaves them: the
    // bounds of the start are wide, and each wait ends on its event.)
    let (station, url) = station_within(
        &["--sim", "--speedup", speedup, "--mission", mission.to_str().unwrap()],
        &dir.path().join("data"),
        Duration::from_secs(300),
    )
    .await;
    let pid = station.child.id().expect("the station's pid");
    let readers = ws_readers(&url, clients).await;
    // The link's first handshake and the run's start, before the first sample is judged.
    until(&url, Duration::from_secs(300), "the link up and the run under way", |s| {
        link_state(s) == "up" && s["control"]["mission"]["state"] == "running"
    })
    .await;
    let start = Instant::now();
    let mut samples = Vec::new();
    let last = loop {
        let s = status(&url).await;
        if let Some(s) = &s {
            // The link never dropped: one session, one connection attempt.
            assert_eq!(s["link"]["sessions"], 1, "the link dropped: {}", s["link"]);
            assert_eq!(s["link"]["attempts"], 1, "the link dropped: {}", s["link"]);
            samples.push(Sample {
                wall_s: start.elapsed().as_secs_f64(),
                clock_s: s["station_time_s"].as_f64().unwrap_or(0.0),
                odometry_m: s["telemetry"]["odometry_m"].as_f64().unwrap_or(0.0),
                rss_kib: rss_kib(pid),
                fds: fds(pid),
            });
            match s["control"]["mission"]["state"].as_str() {
                Some("running") => {}
                Some("completed") => break s.clone(),
                other => panic!("the run is {other:?}, not running: {}", s["control"]),
            }
        }
        assert!(start.elapsed() < limit, "the run did not complete within {limit:?}");
        tokio::time::sleep(every).await;
    };
    let recorder = &last["recorder"];
    assert_eq!(recorder["lost_messages"], 0, "{recorder}");
    assert!(recorder["error"].is_null(), "{recorder}");
    for r in &readers {
        assert!(!r.is_finished(), "a WebSocket client was dropped");
    }
    let held = metric(&url, "station_clock_held_seconds_total").await;
    let expired = metric(&url, "station_clock_holds_expired_total").await;
    let stalled = metric(&url, "station_clock_stalled_seconds_total").await;
    let winch_errors = metric(&url, "station_winch_exchanges_total{kind=\"error\"}").await;
    let wall = start.elapsed().as_secs_f64();
    let clock = last["station_time_s"].as_f64().unwrap();
    println!(
        "completed {to_m} m at {speed_m_min} m/min: {clock:.0} s of clock in {wall:.0} s wall ({:.0}x; \
         the clock waited {held:.0} s for late tasks, {expired} waits given up; the station was not \
         scheduled for {stalled:.1} s of wall time; {winch_errors} failed Modbus exchanges)",
        clock / wall
    );
    (samples, last)
}

#[tokio::test]
#[ignore = "the test command runs it in the background beside the whole suite (scripts/test)"]
async fn a_1500_m_mission_at_the_highest_speedup_completes_without_a_link_drop() {
    // 18 000 s of mission; at 100x three minutes when the machine is idle, longer when it is
    // not: the clock waits, the link holds.
    let (_, last) =
        long_mission(1500.0, 5.0, "100", 2, Duration::from_secs(2), Duration::from_secs(40 * 60)).await;
    assert!(last["telemetry"]["odometry_m"].as_f64().unwrap() >= 1499.5, "{}", last["telemetry"]);
}

#[tokio::test]
#[ignore = "the soak: 25 hours of mission (BENCHMARKS.md has the command)"]
async fn soak_memory_and_file_descriptors_stay_flat_over_a_25_hour_mission() {
    let hours: f64 = std::env::var("SOAK_HOURS").ok().and_then(|h| h.parse().ok()).unwrap_or(25.0);
    let speedup = std::env::var("SOAK_SPEEDUP").unwrap_or_else(|_| "1000".into());
    // 1 m/min, the slowest cleaning speed: 25 hours is the whole 1500 m main.
    let to_m = (hours * 60.0).min(1500.0);
    let (samples, _) =
        long_mission(to_m, 1.0, &speedup, 5, Duration::from_secs(5), Duration::from_secs(4 * 3600)).await;
    let warm = samples.len() / 10;
    let after = &samples[warm..];
    let base = after[0].rss_kib;
    let peak = after.iter().map(|s| s.rss_kib).max().unwrap();
    let (fd_lo, fd_hi) =
        (after.iter().map(|s| s.fds).min().unwrap(), after.iter().map(|s| s.fds).max().unwrap());
    println!("| wall s | clock h | odometry m | RSS MiB | open fds |");
    println!("|---|---|---|---|---|");
    let step = (samples.len() / 10).max(1);
    for s in samples.iter().step_by(step).chain(samples.last()) {
        println!(
            "| {:.0} | {:.2} | {:.1} | {:.1} | {} |",
            s.wall_s,
            s.clock_s / 3600.0,
            s.odometry_m,
            s.rss_kib as f64 / 1024.0,
            s.fds
        );
    }
    println!(
        "after the first tenth: RSS {:.1} MiB at its start, {:.1} MiB at most (+{:.1} MiB, limit +{} MiB); \
         fds {fd_lo}..{fd_hi} (limit spread {FD_SPREAD_LIMIT})",
        base as f64 / 1024.0,
        peak as f64 / 1024.0,
        (peak - base.min(peak)) as f64 / 1024.0,
        RSS_GROWTH_LIMIT_KIB / 1024
    );
    assert!(peak.saturating_sub(base) <= RSS_GROWTH_LIMIT_KIB, "memory grew");
    assert!(fd_hi - fd_lo <= FD_SPREAD_LIMIT, "file descriptors leaked");
}
