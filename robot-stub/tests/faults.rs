//! Every fault flag shows its effect. Link faults through the real server and impairment
//! pumps (in-process, speeded-up clock); plant faults in lockstep.

mod common;

use common::Rig;
use protocol::*;
use robot_stub::faults::{FaultHandle, Faults};
use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::model::Params;
use robot_stub::plant::{Plant, TetherParams};
use robot_stub::profile::Profile;
use robot_stub::server::Robot;
use std::time::Duration;

fn robot_with(cmds: &[&str]) -> Robot {
    let faults = FaultHandle::default();
    for c in cmds {
        faults.apply(c, 0.0).unwrap();
    }
    Robot { faults, ..Robot::new(Firmware::new(FirmwareConfig::default())) }
}

fn telemetry_count(s: &common::Seen) -> usize {
    s.messages.iter().filter(|(_, m)| matches!(m, Uplink::Telemetry(_))).count()
}

#[tokio::test]
async fn corruption_is_caught_by_the_crc_and_never_decoded() {
    let rig = Rig::start(robot_with(&["corrupt 0.002"]), 10.0).await;
    rig.until_seen(Duration::from_secs(20), "1000 telemetry frames", |s| telemetry_count(s) >= 1000).await;
    let s = rig.seen.lock().unwrap();
    let bad = s.errors.len();
    // ~156 bytes a frame at 0.2 % a byte: about a quarter of the frames are hit.
    assert!(bad > 50, "only {bad} corrupt frames seen");
    assert!(
        s.errors.iter().all(|e| matches!(
            e,
            WireError::Crc { .. } | WireError::Cobs | WireError::TooShort { .. } | WireError::Oversize { .. }
        )),
        "{:?}",
        &s.errors[..5]
    );
    // Every decoded telemetry frame is intact: the values the robot sends are physical, and
    // the standing robot's input voltage (idle draw at the entrance) is the same bit for bit.
    let power = robot_stub::power::PowerParams::default();
    let idle_v = power.robot_v(power.idle_w, power.loop_ohm(0.0)).expect("carried") as f32;
    for (_, m) in &s.messages {
        if let Uplink::Telemetry(t) = m {
            assert!(t.wheels.iter().all(|w| w.normal_force_n.is_finite() && w.normal_force_n < 10_000.0));
            assert!(
                t.supply_voltage_v == idle_v && t.supply_power_w == 300.0,
                "a corrupted frame got through: {t:?}"
            );
        }
    }
    rig.stop.cancel();
}

#[tokio::test]
async fn frame_drops_show_as_sequence_gaps_at_the_rate_set() {
    let rig = Rig::start(robot_with(&["drop 0.05"]), 10.0).await;
    rig.until_seen(Duration::from_secs(30), "2000 frames", |s| s.messages.len() >= 2000).await;
    let s = rig.seen.lock().unwrap();
    let rate = s.lost as f64 / (s.lost as f64 + s.messages.len() as f64);
    assert!((0.03..0.07).contains(&rate), "lost {rate:.3} of the frames, 0.05 set");
    assert!(s.errors.is_empty(), "dropped frames vanish whole: {:?}", s.errors.first());
    rig.stop.cancel();
}

#[tokio::test]
async fn latency_shows_in_the_round_trip() {
    let rig = Rig::start(robot_with(&["latency-ms 200"]), 5.0).await;
    rig.until_seen(Duration::from_secs(10), "the handshake", |s| {
        s.messages.iter().any(|(_, m)| matches!(m, Uplink::HelloAck(_)))
    })
    .await;
    let sent = rig.clock.now();
    rig.tx.send(Downlink::Ping(Ping { id: PingId(1), station_time: sent })).await.unwrap();
    rig.until_seen(Duration::from_secs(10), "the pong", |s| {
        s.messages.iter().any(|(_, m)| matches!(m, Uplink::Pong(_)))
    })
    .await;
    let s = rig.seen.lock().unwrap();
    let (at, _) = s.messages.iter().find(|(_, m)| matches!(m, Uplink::Pong(_))).unwrap();
    let rtt = at - sent.as_secs_f64();
    assert!((0.4..0.6).contains(&rtt), "round trip {rtt:.3} s with 200 ms each way");
    rig.stop.cancel();
}

#[tokio::test]
async fn a_cut_silences_the_link_and_the_robot_stops_within_its_timeout() {
    let faults = FaultHandle::default();
    let robot = Robot { faults: faults.clone(), ..Robot::new(Firmware::new(FirmwareConfig::default())) };
    let mut rig = Rig::start(robot, 10.0).await;
    rig.until_seen(Duration::from_secs(10), "telemetry", |s| telemetry_count(s) > 10).await;
    rig.command(1, Command::Drive { velocity_m_s: 0.08 }).await;
    rig.until_view(Duration::from_secs(10), "driving", |v| v.velocity_m_s > 0.07).await;
    let cut_at = rig.clock.now().as_secs_f64();
    faults.apply("cut 4", cut_at).unwrap();
    let v = rig
        .until_view(Duration::from_secs(10), "stopped by the failsafe", |v| {
            v.failsafes.contains(Failsafes::LINK_LOSS)
        })
        .await;
    assert!(
        v.time_s - cut_at <= 1.5 + 0.25,
        "failsafe {:.2} s after the cut (timeout 1.5 s)",
        v.time_s - cut_at
    );
    rig.until_view(Duration::from_secs(5), "at rest", |v| v.velocity_m_s == 0.0).await;
    let during = {
        let s = rig.seen.lock().unwrap();
        s.messages.iter().filter(|(t, _)| *t > cut_at + 0.1 && *t < cut_at + 3.9).count()
    };
    assert_eq!(during, 0, "frames arrived through a cut line");
    // After the cut, frames flow again; the robot stays stopped until told otherwise.
    rig.until_seen(Duration::from_secs(10), "frames after the cut", |s| {
        s.messages.iter().any(|(t, _)| *t > cut_at + 4.2)
    })
    .await;
    assert_eq!(rig.view.borrow().velocity_m_s, 0.0);
    rig.stop.cancel();
}

#[tokio::test]
async fn a_baud_limit_caps_the_byte_rate() {
    let rig = Rig::start(robot_with(&["baud 19200"]), 4.0).await;
    rig.until_seen(Duration::from_secs(10), "telemetry", |s| telemetry_count(s) > 5).await;
    let (t0, n0) = {
        let s = rig.seen.lock().unwrap();
        (rig.clock.now().as_secs_f64(), telemetry_count(&s))
    };
    rig.until_seen(Duration::from_secs(20), "30 more frames", |s| telemetry_count(s) >= n0 + 30).await;
    let t1 = rig.clock.now().as_secs_f64();
    let rate = 30.0 / (t1 - t0);
    // 19200 bit/s carries 1920 bytes/s: about 12 telemetry frames of 156 bytes a second, far
    // below the 50 Hz the robot produces.
    assert!(rate <= 13.0, "{rate:.1} telemetry frames/s through 19200 baud");
    assert!(rate >= 5.0, "the link still carries what fits: {rate:.1}/s");
    rig.stop.cancel();
}

/// Lockstep world for the plant faults, with the faults as the flags would set them.
fn world(cmds: &[&str], profile: Profile, at: f64) -> (Firmware, Micros) {
    let h = FaultHandle::default();
    for c in cmds {
        h.apply(c, 0.0).unwrap();
    }
    let mut plant = Plant::new(Params::default(), TetherParams::default(), profile);
    plant.place_at(at);
    plant.faults = h.get().plant;
    let mut fw = Firmware::with_plant(FirmwareConfig::default(), plant);
    let mut out = Vec::new();
    fw.on_frame(Micros(0), Envelope { seq: Seq(0), msg: Downlink::Hello(Hello::ours()) }, &mut out);
    (fw, Micros(0))
}

fn run(fw: &mut Firmware, now: &mut Micros, secs: f64) {
    let mut out = Vec::new();
    for _ in 0..(secs * 100.0) as u64 {
        *now = Micros(now.0 + 10_000);
        if now.0.is_multiple_of(200_000) {
            fw.on_frame(
                *now,
                Envelope { seq: Seq(0), msg: Downlink::Heartbeat(StationHeartbeat { station_time: *now }) },
                &mut out,
            );
        }
        fw.on_tick(*now, &mut out);
        out.clear();
    }
}

fn drive(fw: &mut Firmware, now: Micros, v: f32) {
    let mut out = Vec::new();
    fw.on_frame(
        now,
        Envelope {
            seq: Seq(1),
            msg: Downlink::Command(CommandFrame {
                id: CommandId(1),
                command: Command::Drive { velocity_m_s: v },
            }),
        },
        &mut out,
    );
    assert!(out.iter().any(|m| matches!(m, Uplink::Ack(Ack { status: AckStatus::Done, .. }))), "{out:?}");
}

#[test]
fn a_failed_motor_carries_nothing_and_the_others_share_the_load() {
    let (mut fw, mut now) = world(&["motor 2"], Profile::level(), 10.0);
    drive(&mut fw, now, 0.08);
    run(&mut fw, &mut now, 10.0);
    let t = fw.telemetry(now);
    assert_eq!(t.wheels[1].torque_nm, 0.0, "wheel 2 has no drive");
    let others: Vec<f32> = [0, 2, 3, 4, 5].iter().map(|&i| t.wheels[i].torque_nm).collect();
    assert!(others.iter().all(|&x| x > 0.0 && (x - others[0]).abs() < 1e-3), "balanced: {others:?}");
    assert!(
        fw.plant.traction_n < 6865.0 * 5.0 / 6.0 + 600.0,
        "traction {} without wheel 2",
        fw.plant.traction_n
    );
    assert!(fw.plant.velocity_m_s > 0.07, "five motors still drive the robot");
}

#[test]
fn a_slippery_section_makes_the_wheels_slip_and_the_robot_stall_there() {
    let (mut fw, mut now) = world(&["slippery 20 40 0.05"], Profile::level(), 10.0);
    drive(&mut fw, now, 0.08);
    run(&mut fw, &mut now, 600.0);
    let x = fw.plant.position_m;
    assert!(fw.failsafes().contains(Failsafes::STALL), "stalled (at {x:.1} m)");
    assert!((20.0..40.0).contains(&x), "stalled inside the slippery section: {x:.1} m");
    assert!(fw.plant.odometry_m > x, "odometry ran ahead under slip");
}

#[test]
fn a_snagged_tether_adds_load_the_winch_does_not_see() {
    let (mut fw, mut now) = world(&["snag 30 6000"], Profile::level(), 25.0);
    drive(&mut fw, now, 0.08);
    run(&mut fw, &mut now, 300.0);
    let x = fw.plant.position_m;
    assert!(fw.failsafes().contains(Failsafes::STALL), "stalled at {x:.1} m");
    assert!((30.0..31.0).contains(&x), "just past the snag: {x:.2} m");
    assert!(
        fw.plant.winch.tension_n < 500.0,
        "the load cell sees a normal tension: {}",
        fw.plant.winch.tension_n
    );
}

#[test]
fn a_leak_latches_the_failsafe_until_the_cabin_is_dry() {
    let h = FaultHandle::default();
    h.apply("leak on", 0.0).unwrap();
    let (mut fw, mut now) = world(&[], Profile::level(), 10.0);
    fw.plant.faults = h.get().plant;
    run(&mut fw, &mut now, 0.5);
    assert!(fw.failsafes().contains(Failsafes::LEAK));
    assert!(fw.telemetry(now).leak);
    let mut out = Vec::new();
    let clear = |fw: &mut Firmware, id, out: &mut Vec<Uplink>| {
        out.clear();
        fw.on_frame(
            now,
            Envelope {
                seq: Seq(2),
                msg: Downlink::Command(CommandFrame {
                    id: CommandId(id),
                    command: Command::ClearFailsafe { failsafes: Failsafes::ALL },
                }),
            },
            out,
        );
        out.iter()
            .find_map(|m| match m {
                Uplink::Ack(a) => Some(a.status),
                _ => None,
            })
            .unwrap()
    };
    assert!(
        matches!(clear(&mut fw, 10, &mut out), AckStatus::Rejected(Reject::CausePersists { failsafes }) if failsafes == Failsafes::LEAK)
    );
    h.apply("leak off", 0.0).unwrap();
    fw.plant.faults = h.get().plant;
    assert_eq!(clear(&mut fw, 11, &mut out), AckStatus::Done);
    assert!(fw.failsafes().is_empty());
}

#[test]
fn fault_commands_name_what_is_wrong() {
    let h = FaultHandle::default();
    assert!(h.apply("drop 2", 0.0).unwrap_err().contains("0–1"));
    assert!(h.apply("motor 7", 0.0).unwrap_err().contains("1–6"));
    assert!(h.apply("baud 10", 0.0).unwrap_err().contains("300"));
    assert!(h.apply("warp 9", 0.0).unwrap_err().contains("unknown fault"));
    assert_eq!(h.get(), Faults::default(), "refused commands change nothing");
    h.apply("cut 2.5", 100.0).unwrap();
    assert_eq!(h.get().link.cut, Some((100.0, 2.5)));
    h.apply("clear", 0.0).unwrap();
    assert_eq!(h.get(), Faults::default());
}
