//! Recordings of real runs on the embedded simulator: MCAP files read back with the `mcap`
//! crate and validated against their own JSON Schemas; a full disk raises an alarm and the
//! robot is still controlled.

use crate::harness::*;
use station::Station;
use station::control::Operator;
use station::control::mission::{State, Step};
use station::ids::{RecordingState, RunId, RunState};
use station::store::Store;
use std::collections::HashMap;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

async fn run_short_mission(dir: &std::path::Path) -> String {
    let mut cfg = test_config(dir.into());
    // 4×: near the entrance the stiff short tether makes any lag of the embedded winch an
    // over-tension at higher speedups on a loaded machine (issue 15's "time that keeps up").
    cfg.speedup = 4.0;
    let stop = CancellationToken::new();
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let url = format!("http://{}", st.http_addr);
    until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
    st.control
        .operator(Operator::StartMission(vec![Step::Advance { to_m: 2.0, speed_m_s: 5.0 / 60.0 }]))
        .await;
    let mut snap = st.control.snapshot.clone();
    tokio::time::timeout(Duration::from_secs(30), async {
        while !snap.borrow_and_update().mission.as_ref().is_some_and(|m| m.state == State::Completed) {
            snap.changed().await.unwrap();
        }
    })
    .await
    .expect("mission completed");
    let last = status(&url).await.unwrap();
    stop.cancel();
    st.join().await;
    serde_json::to_string(&last["alarm_log"]).unwrap()
}

#[tokio::test]
async fn a_finished_runs_mcap_validates_every_message_against_its_channels_schema() {
    let dir = tempfile::tempdir().unwrap();
    run_short_mission(dir.path()).await;
    let (store, _) = Store::open(&dir.path().join("station.db")).await.unwrap();
    let recs = store.recordings(RunId(1)).await.unwrap();
    assert_eq!(recs.len(), 1, "{recs:?}");
    assert_eq!(recs[0].state, RecordingState::Closed);
    let bytes = std::fs::read(&recs[0].path).unwrap();
    assert_eq!(recs[0].bytes, Some(bytes.len() as i64));
    // A finished file: the summary is there and ordinary readers open it.
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary section");
    assert!(summary.channels.len() >= 6);
    let mut validators: HashMap<u16, jsonschema::Validator> = HashMap::new();
    let mut counts: HashMap<String, usize> = HashMap::new();
    // The `/log` lines: (UNIX ms, level, message, name).
    let mut log: Vec<(i64, u64, String, String)> = Vec::new();
    let (mut first_ns, mut last_ns) = (u64::MAX, 0);
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
        (first_ns, last_ns) = (first_ns.min(m.log_time), last_ns.max(m.log_time));
        if m.channel.topic == "/log" {
            // Foxglove's own log message: its Log panel finds the channel by the schema's name.
            assert_eq!(m.channel.schema.as_ref().unwrap().name, "foxglove.Log");
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            let (sec, nsec) =
                (v["timestamp"]["sec"].as_i64().unwrap(), v["timestamp"]["nsec"].as_i64().unwrap());
            assert_eq!((sec * 1_000_000_000 + nsec) as u64, m.log_time, "{v}");
            let text = |k: &str| v[k].as_str().unwrap().to_owned();
            log.push((
                sec * 1000 + nsec / 1_000_000,
                v["level"].as_u64().unwrap(),
                text("message"),
                text("name"),
            ));
        }
        if m.channel.message_encoding == "ipcr-tether" {
            // Direction byte, then a whole frame that decodes by WIRE.md.
            let (dir, frame) = m.data.split_first().unwrap();
            let (last, body) = frame.split_last().unwrap();
            assert_eq!(*last, 0);
            let mut body = body.to_vec();
            if *dir == 1 {
                protocol::decode_frame::<protocol::Uplink>(&mut body).expect("an uplink frame");
            } else {
                protocol::decode_frame::<protocol::Downlink>(&mut body).expect("a downlink frame");
            }
            continue;
        }
        let schema = m.channel.schema.as_ref().expect("every JSON channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        let v = validators.entry(m.channel.id).or_insert_with(|| {
            let s: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
            jsonschema::validator_for(&s).unwrap_or_else(|e| panic!("schema of {}: {e}", m.channel.topic))
        });
        let doc: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        if let Err(e) = v.validate(&doc) {
            panic!("{} message does not match its schema: {e}\n{doc}", m.channel.topic);
        }
    }
    eprintln!("recorded messages by topic: {counts:?}");
    for topic in [
        "/robot/telemetry",
        "/winch",
        "/station/control",
        "/station/command",
        "/link/frames",
        "/robot/event",
        "/log",
    ] {
        assert!(counts.get(topic).copied().unwrap_or(0) > 0, "no {topic} messages: {counts:?}");
    }
    // The file's log is the database's: every event of the run (a run's events are those
    // while its file is open) is a line, with its time, level, text and source, and no line
    // is anything else.
    let events: Vec<_> = store
        .events(0, i64::MAX, "info")
        .await
        .unwrap()
        .into_iter()
        .filter(|e| e.run_id == Some(RunId(1)))
        .collect();
    for e in &events {
        let in_file = (first_ns / 1_000_000..=last_ns / 1_000_000).contains(&(e.at_ms as u64));
        assert!(in_file, "an event of the run outside its file's time: {e:?}");
    }
    let level = |severity: &str, phase: &str| match (phase, severity) {
        ("cleared", _) | (_, "info") => 2,
        (_, "warning") => 3,
        (_, "error") => 4,
        _ => 5,
    };
    let text = |e: &station::store::EventRow| match e.phase.as_str() {
        "info" => format!("{}: {}", e.kind, e.reason),
        phase => format!("{} {phase}: {}", e.kind, e.reason),
    };
    let mut expected: Vec<_> =
        events.iter().map(|e| (e.at_ms, level(&e.severity, &e.phase), text(e), e.source.clone())).collect();
    let mut seen = log.clone();
    expected.sort();
    seen.sort();
    assert_eq!(seen, expected, "the file's log lines against the run's events: {log:?}");
    // The 1 Hz history and the audit log of the same run.
    let history = store.history(RunId(1)).await.unwrap();
    assert!(history.len() >= 5, "{} history rows", history.len());
    assert!(history.windows(2).all(|w| w[1].at_ms - w[0].at_ms >= 1000));
    // Every row after the first winch reading carries the winch's tension and payout.
    assert!(
        history.iter().skip(1).all(|h| h.tension_n.is_some_and(|t| t > 0.0) && h.payout_m.is_some()),
        "{history:?}"
    );
    assert!(
        store.audit(0, i64::MAX).await.unwrap().iter().any(|a| a.action == "drive" && a.result == "done")
    );
}

#[tokio::test]
async fn a_full_disk_raises_an_alarm_and_the_robot_is_still_controlled() {
    let dir = tempfile::tempdir().unwrap();
    // The run's recording file is /dev/full: every write fails with ENOSPC.
    std::fs::create_dir_all(dir.path().join("recordings")).unwrap();
    std::os::unix::fs::symlink("/dev/full", dir.path().join("recordings/run-1.mcap")).unwrap();
    let alarms = run_short_mission(dir.path()).await;
    assert!(alarms.contains("\"Recorder\"") || alarms.contains("recorder"), "{alarms}");
    assert!(alarms.contains("No space left on device"), "{alarms}");
    // The database still holds the run.
    let (store, _) = Store::open(&dir.path().join("station.db")).await.unwrap();
    let runs = store.runs().await.unwrap();
    assert_eq!(runs[0].state, RunState::Completed);
}

/// Issue 11, finding 7: a recording rotated by size left its later files unregistered (only
/// `run-1.mcap` was listed, still "open"; the others could not be downloaded or repaired).
#[tokio::test]
async fn every_file_of_a_rotated_recording_is_registered_closed_and_downloadable() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = test_config(dir.path().into());
    cfg.speedup = 8.0;
    cfg.recording_rotate_bytes = 65_536;
    let stop = CancellationToken::new();
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let url = format!("http://{}", st.http_addr);
    until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
    st.control
        .operator(Operator::StartMission(vec![Step::Advance { to_m: 50.0, speed_m_s: 5.0 / 60.0 }]))
        .await;
    let (store, _) = Store::open(&dir.path().join("station.db")).await.unwrap();
    eventually(Duration::from_secs(30), "three files of run 1", || async {
        let n = store.recordings(RunId(1)).await.map(|r| r.len()).unwrap_or(0);
        if n >= 3 { Ok(()) } else { Err(n) }
    })
    .await;
    st.control.operator(Operator::Abort).await;
    let mut snap = st.control.snapshot.clone();
    tokio::time::timeout(Duration::from_secs(10), async {
        while !snap.borrow_and_update().mission.as_ref().is_some_and(|m| m.state == State::Aborted) {
            snap.changed().await.unwrap();
        }
    })
    .await
    .expect("aborted");
    let recs = eventually(Duration::from_secs(10), "every file closed", || async {
        let recs = store.recordings(RunId(1)).await.unwrap();
        if recs.iter().all(|r| r.state == RecordingState::Closed) { Ok(recs) } else { Err(recs) }
    })
    .await;
    let on_disk = std::fs::read_dir(dir.path().join("recordings")).unwrap().count();
    assert_eq!(recs.len(), on_disk, "every file on disk is registered: {recs:?}");
    let token = token_for(&url);
    let mut messages = 0;
    for r in &recs {
        let file = std::fs::read(&r.path).unwrap();
        assert_eq!(r.bytes, Some(file.len() as i64), "{} registered with its size", r.path);
        let got = reqwest::Client::new()
            .get(format!("{url}/api/v1/recordings/{}", r.id))
            .bearer_auth(&token)
            .send()
            .await
            .unwrap();
        assert_eq!(got.status(), 200, "{} downloadable", r.path);
        assert_eq!(got.bytes().await.unwrap().len(), file.len());
        let summary = mcap::Summary::read(&file).unwrap().expect("each file finished with its summary");
        let n: u64 = summary.stats.as_ref().map_or(0, |s| s.message_count);
        assert!(n > 0, "{} holds messages", r.path);
        messages += n;
    }
    eprintln!(
        "{} files, {messages} messages: {:?}",
        recs.len(),
        recs.iter().map(|r| (&r.path, r.bytes)).collect::<Vec<_>>()
    );
    stop.cancel();
    st.join().await;
}
