//! The firmware state machine in lockstep: time is passed in, nothing sleeps.

use protocol::*;
use robot_stub::firmware::{Firmware, FirmwareConfig};

/// A firmware plus a simulated time, fed 10 ms ticks.
struct Bench {
    fw: Firmware,
    now: Micros,
    seq: u32,
    out: Vec<Uplink>,
}

impl Bench {
    fn new() -> Bench {
        Bench { fw: Firmware::new(FirmwareConfig::default()), now: Micros(0), seq: 0, out: Vec::new() }
    }
    fn connected() -> Bench {
        let mut b = Bench::new();
        b.send(Downlink::Hello(Hello::ours()));
        assert!(b.fw.handshaken());
        b.out.clear();
        b
    }
    fn send(&mut self, msg: Downlink) -> Vec<Uplink> {
        let start = self.out.len();
        self.fw.on_frame(self.now, Envelope { seq: Seq(self.seq), msg }, &mut self.out);
        self.seq += 1;
        self.out[start..].to_vec()
    }
    fn command(&mut self, id: u32, command: Command) -> Vec<AckStatus> {
        self.send(Downlink::Command(CommandFrame { id: CommandId(id), command }))
            .into_iter()
            .filter_map(|m| match m {
                Uplink::Ack(a) if a.id == CommandId(id) => Some(a.status),
                _ => None,
            })
            .collect()
    }
    /// Advance `secs` in 10 ms ticks, sending a station heartbeat every 200 ms if `alive`.
    fn run(&mut self, secs: f64, alive: bool) {
        let end = self.now.0 + (secs * 1e6).round() as u64;
        while self.now.0 < end {
            self.now = Micros(self.now.0 + 10_000);
            if alive && self.now.0.is_multiple_of(200_000) {
                self.send(Downlink::Heartbeat(StationHeartbeat { station_time: self.now }));
            }
            self.fw.on_tick(self.now, &mut self.out);
        }
    }
    fn count(&self, f: impl Fn(&Uplink) -> bool) -> usize {
        self.out.iter().filter(|m| f(m)).count()
    }
}

#[test]
fn nothing_is_accepted_before_the_handshake() {
    let mut b = Bench::new();
    let acks = b.command(1, Command::Drive { velocity_m_s: 0.05 });
    assert!(acks.is_empty());
    assert_eq!(b.fw.counters.before_handshake, 1);
    b.run(1.0, false);
    assert_eq!(b.fw.plant.position_m, 0.0);
    assert_eq!(b.count(|m| matches!(m, Uplink::Telemetry(_))), 0, "no telemetry before the handshake");
}

#[test]
fn a_mismatched_hello_is_refused_and_the_link_stays_closed() {
    let mut b = Bench::new();
    let reply = b.send(Downlink::Hello(Hello { version: PROTOCOL_VERSION + 1, schema: SCHEMA_FINGERPRINT }));
    assert!(matches!(
        reply[..],
        [Uplink::HelloAck(HelloAck { accepted: false, version: PROTOCOL_VERSION, .. })]
    ));
    assert!(!b.fw.handshaken());
    assert!(b.command(1, Command::Stop).is_empty());
}

#[test]
fn out_of_range_commands_are_rejected_with_field_and_limits() {
    let mut b = Bench::connected();
    let cases = [
        (Command::Drive { velocity_m_s: 0.1 }, Field::VelocityMS, 0.1),
        (Command::Drive { velocity_m_s: f32::NAN }, Field::VelocityMS, f32::NAN),
        (Command::SetArm { rpm: 31.0 }, Field::ArmRpm, 31.0),
        (Command::SetArm { rpm: 5.0 }, Field::ArmRpm, 5.0),
        (Command::SetJet { on: true, pressure_pa: 3.0e7 }, Field::JetPressurePa, 3.0e7),
        (
            Command::SetPreload { frame: WheelFrame::Rear, target: PreloadTarget::CompressionM(0.07) },
            Field::PreloadCompressionM,
            0.07,
        ),
    ];
    for (i, (cmd, field, value)) in cases.into_iter().enumerate() {
        let acks = b.command(i as u32 + 1, cmd);
        match acks[..] {
            [AckStatus::Rejected(Reject::OutOfRange { field: f, value: v, min, max })] => {
                assert_eq!(f, field, "{cmd:?}");
                assert!(v.to_bits() == value.to_bits(), "{cmd:?} reports the value");
                assert!(min < max, "{cmd:?} reports its limits");
            }
            _ => panic!("{cmd:?} gave {acks:?}"),
        }
    }
    assert_eq!(b.fw.counters.executed, 0);
    b.run(1.0, true);
    assert_eq!(b.fw.plant.position_m, 0.0, "nothing moved");
}

#[test]
fn drive_moves_the_robot_and_stop_reports_done_at_standstill() {
    let mut b = Bench::connected();
    assert_eq!(b.command(1, Command::Drive { velocity_m_s: 0.08 }), [AckStatus::Done]);
    b.run(10.0, true);
    let x = b.fw.plant.position_m;
    assert!(x > 0.6 && x < 0.8, "position after 10 s at 0.08 m/s with a ramp: {x}");
    assert_eq!(b.fw.mode(), Mode::Driving);
    assert_eq!(b.command(2, Command::Stop), [AckStatus::Accepted]);
    b.out.clear();
    b.run(3.0, true);
    assert_eq!(b.count(|m| matches!(m, Uplink::Ack(Ack { id: CommandId(2), status: AckStatus::Done }))), 1);
    assert_eq!(b.fw.plant.velocity_m_s, 0.0);
    assert_eq!(b.fw.mode(), Mode::Idle);
}

#[test]
fn a_resent_command_is_a_duplicate_not_a_second_command() {
    let mut b = Bench::connected();
    assert_eq!(b.command(5, Command::Drive { velocity_m_s: 0.05 }), [AckStatus::Done]);
    assert_eq!(b.command(5, Command::Drive { velocity_m_s: 0.05 }), [AckStatus::Done]);
    assert_eq!(b.fw.counters.executed, 1);
    assert_eq!(b.fw.counters.duplicates, 1);
    // A new session (new handshake) starts a new id space.
    b.send(Downlink::Hello(Hello::ours()));
    assert_eq!(b.command(5, Command::Stop).len(), 1);
    assert_eq!(b.fw.counters.executed, 2);
}

#[test]
fn link_loss_stops_the_robot_within_the_timeout_and_motion_needs_an_explicit_clear() {
    let mut b = Bench::connected();
    b.command(1, Command::Drive { velocity_m_s: 0.08 });
    b.command(2, Command::SetJet { on: true, pressure_pa: 1.5e7 });
    b.run(5.0, true);
    assert!(b.fw.plant.velocity_m_s > 0.07);
    let silent_from = b.now;
    b.out.clear();
    // The station goes silent; the robot must be stopped within link_timeout (+ one tick).
    while b.fw.plant.velocity_m_s != 0.0 {
        b.run(0.01, false);
        let silent = b.now.saturating_sub(silent_from).as_secs_f64();
        assert!(silent <= 1.5 + 0.011, "still moving after {silent} s of silence");
    }
    let stopped_after = b.now.saturating_sub(silent_from).as_secs_f64();
    assert!(stopped_after > 1.5 - 0.2, "not before the timeout: {stopped_after}");
    assert!(b.fw.failsafes().contains(Failsafes::LINK_LOSS));
    assert_eq!(b.fw.plant.jet_pressure_pa, 0.0, "jet off");
    assert_eq!(
        b.count(|m| matches!(m, Uplink::Event(Event { kind: EventKind::FailsafeRaised { .. }, .. }))),
        1
    );

    // Heartbeats return: still stopped, motion refused until cleared.
    let parked = b.fw.plant.position_m;
    b.run(1.0, true);
    assert_eq!(b.fw.plant.position_m, parked);
    assert!(matches!(
        b.command(3, Command::Drive { velocity_m_s: 0.05 })[..],
        [AckStatus::Rejected(Reject::FailsafeActive { .. })]
    ));
    b.run(1.0, true);
    assert_eq!(b.fw.plant.velocity_m_s, 0.0);
    assert_eq!(b.command(4, Command::ClearFailsafe { failsafes: Failsafes::ALL }), [AckStatus::Done]);
    assert_eq!(b.fw.mode(), Mode::Idle);
    b.run(1.0, true);
    assert_eq!(b.fw.plant.velocity_m_s, 0.0, "clearing alone does not move the robot");
    assert_eq!(b.command(5, Command::Drive { velocity_m_s: 0.05 }), [AckStatus::Done]);
    b.run(1.0, true);
    assert!(b.fw.plant.velocity_m_s > 0.0);
}

#[test]
fn telemetry_and_heartbeats_at_their_rates() {
    let mut b = Bench::connected();
    b.run(2.0, true);
    let t = b.count(|m| matches!(m, Uplink::Telemetry(_)));
    let h = b.count(|m| matches!(m, Uplink::Heartbeat(_)));
    assert!((99..=101).contains(&t), "50 Hz for 2 s: {t}");
    assert!((10..=11).contains(&h), "5 Hz for 2 s: {h}");
    let times: Vec<u64> = b
        .out
        .iter()
        .filter_map(|m| match m {
            Uplink::Telemetry(t) => Some(t.robot_time.0),
            _ => None,
        })
        .collect();
    assert!(times.windows(2).all(|w| w[1] > w[0]), "robot time increases");
}

#[test]
fn parameters_read_write_and_refuse() {
    let mut b = Bench::connected();
    let r = b.send(Downlink::Command(CommandFrame {
        id: CommandId(1),
        command: Command::SetParam { id: params::LINK_TIMEOUT_S, value: 3.0 },
    }));
    assert!(r.iter().any(|m| matches!(m, Uplink::Param(ParamValue { value, .. }) if *value == 3.0)));
    assert_eq!(b.fw.cfg.link_timeout_s, 3.0);
    assert!(matches!(
        b.command(2, Command::SetParam { id: params::MAX_SPEED_M_S, value: 1.0 })[..],
        [AckStatus::Rejected(Reject::ReadOnlyParam { .. })]
    ));
    assert!(matches!(
        b.command(3, Command::GetParam { id: ParamId(999) })[..],
        [AckStatus::Rejected(Reject::UnknownParam { id: ParamId(999) })]
    ));
    assert!(matches!(
        b.command(4, Command::SetParam { id: params::LINK_TIMEOUT_S, value: 100.0 })[..],
        [AckStatus::Rejected(Reject::OutOfRange { field: Field::ParamValue, .. })]
    ));
}

#[test]
fn ping_is_answered_with_both_clocks() {
    let mut b = Bench::connected();
    b.run(0.5, true);
    let r = b.send(Downlink::Ping(Ping { id: PingId(9), station_time: Micros(123) }));
    assert_eq!(r, [Uplink::Pong(Pong { id: PingId(9), station_time: Micros(123), robot_time: b.now })]);
}
