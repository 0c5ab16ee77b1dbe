//! Issue 15: a flood of telemetry frames through a recorded run, with 20 WebSocket clients.
//! Real processes over TCP: `robot-stub` floods (its `fault flood …` command) while the
//! station records a mission. The MCAP must hold every frame, or the losses it counts (in
//! `/metrics`, in the run's recording row, in the file's own `recorder` metadata) must equal
//! exactly what is missing from the file, found independently from the frames' own sequence
//! numbers (the robot numbers every frame; TCP loses none).

use crate::harness::*;
use std::collections::BTreeMap;
use std::time::Duration;
use tokio::io::AsyncWriteExt;

/// What an MCAP holds: frames by direction with the gaps in their sequence numbers, telemetry
/// messages, and the `recorder` metadata.
#[derive(Debug, Default)]
struct Contents {
    frames: [u64; 2],
    gaps: [u64; 2],
    telemetry_frames: u64,
    telemetry_messages: u64,
    /// The numeric `recorder` metadata, summed over the files.
    metadata: BTreeMap<String, u64>,
}

/// The files of one run in order (a recording rotates to its next file beyond a size), read
/// as one stream: a gap across a file boundary counts like any other.
fn read_mcaps(files: &[Vec<u8>]) -> Contents {
    let mut c = Contents::default();
    let mut last: [Option<u32>; 2] = [None, None];
    for bytes in files {
        read_mcap(bytes, &mut c, &mut last);
    }
    c
}

fn read_mcap(bytes: &[u8], c: &mut Contents, last: &mut [Option<u32>; 2]) {
    for m in mcap::MessageStream::new(bytes).unwrap() {
        let m = m.unwrap();
        match m.channel.topic.as_str() {
            "/robot/telemetry" => c.telemetry_messages += 1,
            "/link/frames" => {
                let (dir, frame) = m.data.split_first().unwrap();
                let mut body = frame[..frame.len() - 1].to_vec();
                let (seq, telemetry) = if *dir == 1 {
                    let env = protocol::decode_frame::<protocol::Uplink>(&mut body).expect("an uplink frame");
                    (env.seq.0, matches!(env.msg, protocol::Uplink::Telemetry(_)))
                } else {
                    (
                        protocol::decode_frame::<protocol::Downlink>(&mut body)
                            .expect("a downlink frame")
                            .seq
                            .0,
                        false,
                    )
                };
                let d = usize::from(*dir);
                c.frames[d] += 1;
                c.telemetry_frames += u64::from(telemetry);
                if let Some(prev) = last[d] {
                    // Frames are recorded in the order they crossed the link.
                    c.gaps[d] += u64::from(seq.wrapping_sub(prev).wrapping_sub(1));
                }
                last[d] = Some(seq);
            }
            _ => {}
        }
    }
    let summary = mcap::Summary::read(bytes).unwrap().expect("a finished file");
    for idx in &summary.metadata_indexes {
        let meta = mcap::read::metadata(bytes, idx).unwrap();
        if meta.name == "recorder" {
            for (k, v) in meta.metadata {
                if let Ok(n) = v.parse::<u64>() {
                    *c.metadata.entry(k).or_default() += n;
                }
            }
        }
    }
}

#[tokio::test]
#[ignore = "scripts/test runs it on its own, after the suite: it keeps both cores busy for ~40 s"]
async fn a_flood_of_frames_is_recorded_whole_or_every_loss_is_counted_where_an_operator_sees_it() {
    let dir = tempfile::tempdir().unwrap();
    // Steady 50 Hz telemetry and a mission that outlasts the flood: 6 s of advance, then the
    // robot stands for 30 s while the flood comes (a flood saturates the tether: commands wait
    // behind it, so it comes while nothing needs to move).
    let mission = dir.path().join("mission.json");
    std::fs::write(
        &mission,
        r#"[{"kind": "advance", "to_m": 0.5, "speed_m_min": 5}, {"kind": "hold", "secs": 30}]"#,
    )
    .unwrap();
    let mut robot = Proc::spawn_fed("robot-stub", &["--tcp", "127.0.0.1:0", "--modbus", "127.0.0.1:0"]);
    let addr = robot.line_after("TCP ").await;
    let drive = robot.line_after("MODBUS ").await;
    let (link, winch) = (format!("tcp:{addr}"), format!("tcp:{drive}"));
    let (_station, url) = station(
        &["--link", &link, "--winch", &winch, "--mission", mission.to_str().unwrap()],
        &dir.path().join("data"),
    )
    .await;
    until(&url, Duration::from_secs(30), "the run recording, holding", |s| {
        s["control"]["mission"]["state"] == "running" && s["control"]["mission"]["step"] == 1
    })
    .await;

    // Twenty WebSocket clients reading everything the station sends, as fast as it comes.
    let readers = ws_readers(&url, 20).await;

    // 100 000 frames/s in bursts of 2000 for 10 s: a million frames.
    let stdin = robot.child.stdin.as_mut().expect("robot-stub's stdin");
    stdin.write_all(b"fault flood 100000 2000 10\n").await.unwrap();
    stdin.flush().await.unwrap();
    let flooded: u64 = robot.line_after_within("FLOODED ", Duration::from_secs(60)).await.parse().unwrap();

    let (s, _) = until(&url, Duration::from_secs(90), "the run completed", |s| {
        s["control"]["mission"]["state"] == "completed"
    })
    .await;
    assert_eq!(link_state(&s), "up", "the link held through the flood: {}", s["link"]);
    let db = dir.path().join("data/station.db");
    let (store, _) = station::store::Store::open(&db).await.unwrap();
    // Every file of the run closed (a flood fills one beyond its rotation size).
    let recs = eventually(Duration::from_secs(30), "the run's recordings closed", || async {
        let recs = store.recordings(station::ids::RunId(1)).await.unwrap();
        if !recs.is_empty() && recs.iter().all(|r| r.state == station::ids::RecordingState::Closed) {
            Ok(recs)
        } else {
            Err(format!("{recs:?}"))
        }
    })
    .await;
    let files: Vec<Vec<u8>> = recs.iter().map(|r| std::fs::read(&r.path).unwrap()).collect();
    let bytes: usize = files.iter().map(Vec::len).sum();
    let c = read_mcaps(&files);
    let meta =
        |k: &str| -> u64 { *c.metadata.get(k).unwrap_or_else(|| panic!("no {k} in {:?}", c.metadata)) };
    let row_messages: i64 = recs.iter().map(|r| r.messages.unwrap_or(0)).sum();
    let row_lost: i64 = recs.iter().map(|r| r.lost_messages.unwrap_or(0)).sum();
    let lost_frames = meta("lost_messages.raw_frames");
    let lost_telemetry = meta("lost_messages.telemetry");
    let missing_frames = c.gaps[0] + c.gaps[1];
    let metrics_frames =
        metric(&url, "station_recorder_lost_messages_total{topic=\"raw_frames\"}").await as u64;
    let metrics_telemetry =
        metric(&url, "station_recorder_lost_messages_total{topic=\"telemetry\"}").await as u64;
    let link_counters = &s["link"]["total"];
    eprintln!(
        "flood: {flooded} extra frames offered; station received {} frames ({} sequence gaps on the wire); \
         recorded {} up + {} down frames, {missing_frames} missing by sequence number; \
         lost counted: frames {lost_frames} (metrics {metrics_frames}), telemetry {lost_telemetry} (metrics {metrics_telemetry}); \
         telemetry: {} messages, {} telemetry frames in the files; {} files, {bytes} bytes, {row_messages} messages, {row_lost} lost",
        link_counters["frames_rx"],
        link_counters["seq_gaps"],
        c.frames[1],
        c.frames[0],
        c.telemetry_messages,
        c.telemetry_frames,
        recs.len(),
    );
    assert!(flooded >= 900_000, "the flood offered {flooded} frames");
    assert_eq!(link_counters["seq_gaps"], 0, "TCP loses nothing: every gap in the file is the recorder's");
    // (What the robot could not write in time it drops before the wire, as a UART would: the
    // station is offered what its link reads; a debug build reads less than a release one.)
    assert!(c.frames[1] + c.gaps[1] >= 100_000, "a flood reached the recorder: {c:?}");
    // Every missing frame is counted, in the file, in /metrics and in the run's row.
    assert_eq!(lost_frames, missing_frames, "frames lost by the recorder's count vs missing from the file");
    assert_eq!(metrics_frames, lost_frames, "/metrics counts what the file's metadata counts");
    assert_eq!(metrics_telemetry, lost_telemetry);
    let now = status(&url).await.unwrap();
    assert_eq!(
        now["recorder"]["lost_messages_by_topic"]["raw_frames"], lost_frames,
        "/status counts them too"
    );
    assert_eq!(now["recorder"]["lost_messages_by_topic"]["telemetry"], lost_telemetry);
    assert_eq!(row_lost, meta("lost_messages") as i64, "the run's rows count the files' losses");
    assert_eq!(row_messages, meta("messages") as i64);
    // Each telemetry frame is also a telemetry message: recorded or counted. (A missing frame
    // may have been a heartbeat; hence a range when frames were lost.)
    let telemetry = c.telemetry_messages + lost_telemetry;
    assert!(
        telemetry >= c.telemetry_frames && telemetry <= c.telemetry_frames + c.gaps[1],
        "telemetry messages {} + lost {lost_telemetry} against {} telemetry frames (+{} missing)",
        c.telemetry_messages,
        c.telemetry_frames,
        c.gaps[1]
    );
    // A loss is the operator's to see: the recorder alarm names it.
    if lost_frames + lost_telemetry > 0 {
        let events = store.events(0, i64::MAX, "warning").await.unwrap();
        assert!(
            events.iter().any(|e| e.kind == "recorder" && e.reason.contains("records lost")),
            "the recorder alarm names the losses: {events:?}"
        );
    }
    for r in readers {
        r.abort();
    }
}
