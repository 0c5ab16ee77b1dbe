//! WIRE.md's table of timers and limits, and its parameter table, against the constants the
//! station, the robot-stub firmware and the protocol crate use: a page a firmware team builds
//! from must say what the code does.

use protocol::{IN_PROGRESS_EVERY_MS, MAX_ENVELOPE_LEN, MAX_FRAME_LEN, ParamId, params};
use robot_stub::firmware::{Firmware, FirmwareConfig, REMEMBERED_COMMANDS};
use station::commands::{self, finish_deadline_s};
use station::link;

const WIRE_MD: &str = include_str!("../../protocol/WIRE.md");

/// The rows of the table between `<!-- {name}:begin -->` and `<!-- {name}:end -->`, cells
/// trimmed of spaces and backticks, the header and its rule left out.
fn table(name: &str) -> Vec<Vec<String>> {
    let begin = format!("<!-- {name}:begin -->");
    let end = format!("<!-- {name}:end -->");
    let a = WIRE_MD.find(&begin).unwrap_or_else(|| panic!("WIRE.md has no {begin}")) + begin.len();
    let b = WIRE_MD[a..].find(&end).unwrap_or_else(|| panic!("WIRE.md has no {end}")) + a;
    WIRE_MD[a..b]
        .lines()
        .filter(|l| l.starts_with('|'))
        .skip(2)
        .map(|l| l.trim_matches('|').split('|').map(|c| c.trim().trim_matches('`').to_owned()).collect())
        .collect()
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

#[test]
fn wire_timers_match_the_constants_in_the_code() {
    let fw = FirmwareConfig::default();
    let cmd = |c| finish_deadline_s(&c) * 1e3;
    let code: Vec<(&str, f64)> = vec![
        ("station.heartbeat_period", ms(link::HEARTBEAT)),
        ("station.link_timeout", ms(link::LINK_TIMEOUT)),
        ("station.handshake_timeout", ms(link::HANDSHAKE_TIMEOUT)),
        ("station.backoff_min", ms(link::BACKOFF_MIN)),
        ("station.backoff_max", ms(link::BACKOFF_MAX)),
        ("station.ping_every", f64::from(link::PING_EVERY)),
        ("station.ack_timeout", commands::ACK_TIMEOUT_S * 1e3),
        ("station.ack_timeout_max", commands::ACK_TIMEOUT_MAX_S * 1e3),
        ("station.max_tries", f64::from(commands::MAX_TRIES)),
        ("station.status_query", commands::STATUS_QUERY_S * 1e3),
        (
            "station.finish_deadline.set_preload",
            cmd(protocol::Command::SetPreload {
                frame: protocol::WheelFrame::Front,
                target: protocol::PreloadTarget::CompressionM(0.03),
            }),
        ),
        ("station.finish_deadline.stop", cmd(protocol::Command::Stop)),
        ("station.finish_deadline.other", cmd(protocol::Command::SetArm { rpm: 20.0 })),
        ("robot.heartbeat_period", fw.heartbeat_period_s * 1e3),
        ("robot.link_timeout", fw.link_timeout_s * 1e3),
        ("robot.in_progress_every", f64::from(IN_PROGRESS_EVERY_MS)),
        ("robot.remembered_ids", REMEMBERED_COMMANDS as f64),
        ("frame.max_len", MAX_FRAME_LEN as f64),
        ("frame.max_envelope", MAX_ENVELOPE_LEN as f64),
    ];
    let rows = table("timers");
    let documented: Vec<&str> = rows.iter().map(|r| r[0].as_str()).collect();
    let known: Vec<&str> = code.iter().map(|(k, _)| *k).collect();
    assert_eq!(documented, known, "WIRE.md's timer table lists exactly these, in this order");
    for (row, (key, value)) in rows.iter().zip(&code) {
        let doc: f64 = row[1].parse().unwrap_or_else(|_| panic!("{key}: {:?} is not a number", row[1]));
        assert!((doc - value).abs() < 1e-6, "WIRE.md says {key} = {doc} {}, the code uses {value}", row[2]);
    }
    // The rules that tie them together.
    let other = cmd(protocol::Command::SetArm { rpm: 20.0 });
    assert!(other >= 2.0 * f64::from(IN_PROGRESS_EVERY_MS), "a deadline outlives two InProgress periods");
    assert!(commands::ACK_TIMEOUT_S * f64::from(commands::MAX_TRIES) * 1e3 < fw.link_timeout_s * 1e3 * 2.0);
    assert!(ms(link::LINK_TIMEOUT) < fw.link_timeout_s * 1e3, "the station notices before the robot stops");
    assert!(ms(link::HEARTBEAT) * 3.0 <= fw.link_timeout_s * 1e3, "three heartbeats fit the robot's timeout");
}

#[test]
fn wire_parameters_match_the_firmware() {
    let fw = Firmware::new(FirmwareConfig::default());
    let rows = table("params");
    assert_eq!(rows.len(), params::PARAMS.len(), "every parameter documented");
    for row in rows {
        let id = ParamId(row[0].parse().unwrap());
        let info = params::by_id(id).unwrap_or_else(|| panic!("no parameter {}", row[0]));
        assert_eq!(row[1], info.name, "parameter {}'s name", row[0]);
        assert_eq!(row[2], info.unit, "{}'s unit", info.name);
        let p = fw.param(id).unwrap();
        for (col, got) in [(3, p.value), (4, p.min), (5, p.max)] {
            let doc: f64 = row[col].parse().unwrap();
            let rel = (doc - f64::from(got)).abs() / f64::from(got).abs().max(1e-9);
            assert!(rel < 1e-5, "{}: WIRE.md says {doc}, the firmware {got} (column {col})", info.name);
        }
        assert_eq!(row[6] == "yes", p.writable, "{} writable", info.name);
    }
}
