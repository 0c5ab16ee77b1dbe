//! The whole station in-process on the embedded simulator: the control task, the link's
//! command table and the Modbus winch driver against the plant, on one speeded-up clock.

use crate::harness::*;
use protocol::Command;
use station::Station;
use station::commands::CommandResult;
use station::control::Operator;
use station::control::mission::{State, Step};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

async fn sim_station(speedup: f64) -> (Station, String, CancellationToken, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = test_config(dir.path().into());
    cfg.speedup = speedup;
    let stop = CancellationToken::new();
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let url = format!("http://{}", st.http_addr);
    until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
    (st, url, stop, dir)
}

#[tokio::test]
async fn under_5_percent_frame_loss_every_command_ends_and_none_runs_twice() {
    let (st, url, stop, _dir) = sim_station(5.0).await;
    // Let the control loop's own start-up commands settle first.
    until(&url, Duration::from_secs(10), "start-up commands done", |s| {
        s["link"]["commands"]["submitted"].as_u64().unwrap_or(0) >= 5
            && s["link"]["commands"]["done"] == s["link"]["commands"]["submitted"]
    })
    .await;
    let faults = st.sim_faults.clone().unwrap();
    faults.apply("drop 0.05", 0.0).unwrap();
    let view = st.sim.clone().unwrap();
    let before = view.borrow().counters;
    let mut results = Vec::new();
    for i in 0..100 {
        // Alternate the arm between off and 20 rpm: harmless, and every command counts.
        let rpm = if i % 2 == 0 { 20.0 } else { 0.0 };
        let r = tokio::time::timeout(Duration::from_secs(30), st.link.command(Command::SetArm { rpm })).await;
        results.push(r.expect("every command ends with a result"));
    }
    let done = results.iter().filter(|r| **r == CommandResult::Done).count() as u64;
    // The robot's view trails by one tick; wait for it to catch up with the last command.
    let mut v = view.clone();
    let after = tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            let c = v.borrow_and_update().counters;
            if c.executed - before.executed >= done {
                return c;
            }
            v.changed().await.unwrap();
        }
    })
    .await
    .expect("executions counted");
    let s = status(&url).await.unwrap();
    eprintln!(
        "100 commands at 5 % loss: {done} done, others {:?}; robot executed {}, recognised {} duplicates; link resends {}",
        results.iter().filter(|r| **r != CommandResult::Done).collect::<Vec<_>>(),
        after.executed - before.executed,
        after.duplicates - before.duplicates,
        s["link"]["commands"]["resends"]
    );
    assert!(done >= 99, "{done} of 100 done");
    assert_eq!(after.executed - before.executed, done, "each done command executed exactly once");
    assert!(after.duplicates > before.duplicates, "resends reached the robot and were recognised");
    assert!(s["link"]["commands"]["resends"].as_u64().unwrap() > 0);
    stop.cancel();
    st.join().await;
}

#[tokio::test]
async fn a_mission_runs_on_the_embedded_plant_at_speedup_with_the_winch_following() {
    // 8x: fast enough for a test, slow enough that the 100 ms control period and the 1 s link
    // timeout stay above the scheduling jitter of a loaded 2-core machine (at 50x they are 2 ms
    // and 20 ms of wall time, and a busy CI machine misses them).
    let (st, url, stop, _dir) = sim_station(8.0).await;
    st.control
        .operator(Operator::StartMission(vec![Step::Advance { to_m: 4.0, speed_m_s: 5.0 / 60.0 }]))
        .await;
    let mut snap = st.control.snapshot.clone();
    tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            if snap.borrow_and_update().mission.as_ref().is_some_and(|m| m.state == State::Completed) {
                return;
            }
            snap.changed().await.unwrap();
        }
    })
    .await
    .unwrap_or_else(|_| panic!("mission not completed: {:?}", st.control.snapshot.borrow()));
    let v = *st.sim.as_ref().unwrap().borrow();
    assert!((v.position_m - 4.0).abs() < 0.3, "robot at {}", v.position_m);
    assert!(
        (v.payout_m - v.position_m).abs() < 0.5,
        "payout {} follows the robot {}",
        v.payout_m,
        v.position_m
    );
    assert!(v.tension_n < 600.0, "back-tension {}", v.tension_n);
    assert!(v.failsafes.is_empty());
    let s = status(&url).await.unwrap();
    assert_eq!(s["control"]["winch_mode"], "auto");
    assert_eq!(s["control"]["mission"]["state"], "completed");
    // The mission's checkpoint is on disk for a restart.
    stop.cancel();
    st.join().await;
}

#[tokio::test]
async fn a_clean_shutdown_mid_run_stops_the_robot_holds_the_winch_and_the_restart_resumes_it_paused() {
    let dir = tempfile::tempdir().unwrap();
    let start = |speedup: f64| {
        let mut cfg = test_config(dir.path().into());
        cfg.speedup = speedup;
        let stop = CancellationToken::new();
        async move { (Station::start(cfg, stop.clone()).await.unwrap(), stop) }
    };
    // 10×: at 20× the drive's 2 s watchdog is 0.1 s of wall time, which a loaded 2-core machine
    // can miss (seen beside the browser tests).
    let (st, stop) = start(10.0).await;
    let url = format!("http://{}", st.http_addr);
    until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
    st.control
        .operator(Operator::StartMission(vec![
            Step::Advance { to_m: 100.0, speed_m_s: 5.0 / 60.0 },
            Step::Hold { secs: 5.0 },
        ]))
        .await;
    until(&url, Duration::from_secs(10), "driving", |s| {
        s["control"]["mission"]["state"] == "running" && s["telemetry"]["speed_m_min"].as_f64() > Some(4.0)
    })
    .await;
    let truth = st.sim.clone().expect("the embedded robot");
    let snapshot = st.control.snapshot.clone();
    stop.cancel();
    st.join().await;
    // The robot was stopped and the winch held before the link went away.
    let robot = *truth.borrow();
    assert_eq!(robot.velocity_m_s, 0.0, "robot stopped at shutdown: {robot:?}");
    assert!(robot.winch_lock, "winch locked at shutdown");
    assert!(
        !robot.failsafes.contains(protocol::Failsafes::LINK_LOSS),
        "the robot saw an orderly stop, not a lost link: {:?}",
        robot.failsafes
    );
    let last = snapshot.borrow().clone();
    assert_eq!(last.winch_commanded, Some(station::control::WinchSetpoint::Lock));
    let m = last.mission.expect("the mission");
    assert_eq!(m.reason.as_deref(), Some("the station was stopped"));

    let db = dir.path().join("station.db");
    stopped_cleanly(&db).await;

    let (st, stop) = start(10.0).await;
    let url = format!("http://{}", st.http_addr);
    let (s, _) = until(&url, Duration::from_secs(10), "the mission back, paused", |s| {
        s["control"]["mission"]["state"] == "paused"
    })
    .await;
    assert_eq!(s["control"]["mission"]["reason"], "the station was stopped");
    assert_eq!(s["control"]["mission"]["steps"], 2);
    stop.cancel();
    st.join().await;
}

/// Frames the station sent per second of its clock, measured over `window_s` of it.
async fn frames_per_s(url: &str, window_s: f64) -> f64 {
    let first = status(url).await.unwrap();
    let t0 = first["station_time_s"].as_f64().unwrap();
    let n0 = first["link"]["session"]["frames_tx"].as_f64().unwrap();
    let (last, _) = until(url, Duration::from_secs(30), "the window over", |s| {
        s["station_time_s"].as_f64().unwrap() > t0 + window_s
    })
    .await;
    let dt = last["station_time_s"].as_f64().unwrap() - t0;
    (last["link"]["session"]["frames_tx"].as_f64().unwrap() - n0) / dt
}

#[tokio::test]
async fn the_heartbeat_flag_sets_the_rate_of_station_heartbeats() {
    for (heartbeat_ms, expected) in [(500u64, 2.4), (100, 12.0)] {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = test_config(dir.path().into());
        cfg.speedup = 5.0;
        cfg.heartbeat_ms = heartbeat_ms;
        let stop = CancellationToken::new();
        let st = Station::start(cfg, stop.clone()).await.unwrap();
        let url = format!("http://{}", st.http_addr);
        until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
        // Idle: heartbeats and a ping every fifth one (1.2 frames per heartbeat).
        let rate = frames_per_s(&url, 10.0).await;
        eprintln!("--heartbeat-ms {heartbeat_ms}: {rate:.2} frames/s (expected {expected})");
        assert!((rate - expected).abs() < expected * 0.2, "{heartbeat_ms} ms: {rate:.2} frames/s");
        stop.cancel();
        st.join().await;
    }
}

/// Issue 15: an alarm still active was said again every 10 s of the station's clock, so at
/// 100× an idle station wrote an event and an ERROR line every 0.1 s. Now a repeat comes at
/// most every 10 s of wall time, at any speedup.
#[tokio::test]
async fn an_active_alarm_is_repeated_by_wall_time_not_by_the_speeded_up_clock() {
    let (st, url, stop, _dir) = sim_station(20.0).await;
    st.control.operator(Operator::EmergencyStop).await;
    let t0 = status(&url).await.unwrap()["station_time_s"].as_f64().unwrap();
    // 60 s of station time: six of the core's 10 s repeat periods, three wall seconds at 20×.
    let (s, _) = until(&url, Duration::from_secs(20), "60 s of station time", |s| {
        s["station_time_s"].as_f64().is_some_and(|t| t >= t0 + 60.0)
    })
    .await;
    let log = st.control.alarms.borrow().clone();
    let said = |phase: &str| {
        log.recent.iter().filter(|a| a.kind.name() == "emergency_stop" && a.phase.name() == phase).count()
    };
    eprintln!(
        "emergency_stop: raised {}, repeated {}; alarm log {:?}",
        said("raised"),
        said("repeated"),
        s["alarm_log"]
    );
    assert_eq!(said("raised"), 1);
    assert_eq!(said("repeated"), 0, "six core repeats in three wall seconds, none said");
    stop.cancel();
    st.join().await;
}
