//! The messages behind the test vectors of `WIRE.md`, shared by the crate's tests and the
//! `wire-vectors` example that prints them. Change one and WIRE.md must change with it.

use crate::msg::*;
use crate::units::*;

/// `(name, direction, envelope)` for every vector in WIRE.md.
pub fn all() -> [(&'static str, Vector); 10] {
    [
        ("hello", Vector::Down(Envelope { seq: Seq(0), msg: Downlink::Hello(Hello::ours()) })),
        (
            "hello_ack",
            Vector::Up(Envelope { seq: Seq(0), msg: Uplink::HelloAck(HelloAck::answer(&Hello::ours())) }),
        ),
        (
            "station_heartbeat",
            Vector::Down(Envelope {
                seq: Seq(1),
                msg: Downlink::Heartbeat(StationHeartbeat { station_time: Micros(1_500_000) }),
            }),
        ),
        (
            "drive",
            Vector::Down(Envelope {
                seq: Seq(2),
                msg: Downlink::Command(CommandFrame {
                    id: CommandId(7),
                    command: Command::Drive { velocity_m_s: 0.05 },
                }),
            }),
        ),
        (
            "set_bend",
            Vector::Down(Envelope {
                seq: Seq(3),
                msg: Downlink::Command(CommandFrame {
                    id: CommandId(9),
                    command: Command::SetBend {
                        curvature_per_m: 0.5,
                        centre_rad: core::f32::consts::FRAC_PI_2,
                    },
                }),
            }),
        ),
        (
            "ack_done",
            Vector::Up(Envelope {
                seq: Seq(300),
                msg: Uplink::Ack(Ack { id: CommandId(7), status: AckStatus::Done }),
            }),
        ),
        (
            "ack_rejected",
            Vector::Up(Envelope {
                seq: Seq(301),
                msg: Uplink::Ack(Ack {
                    id: CommandId(8),
                    status: AckStatus::Rejected(Reject::OutOfRange {
                        field: Field::VelocityMS,
                        value: 0.5,
                        min: -0.083_333_336,
                        max: 0.083_333_336,
                    }),
                }),
            }),
        ),
        (
            "ack_superseded",
            Vector::Up(Envelope {
                seq: Seq(302),
                msg: Uplink::Ack(Ack {
                    id: CommandId(10),
                    status: AckStatus::Rejected(Reject::Superseded { by: CommandId(12) }),
                }),
            }),
        ),
        (
            "param",
            Vector::Up(Envelope {
                seq: Seq(303),
                msg: Uplink::Param(ParamValue {
                    id: ParamId(1),
                    value: 25.0,
                    min: 1.0,
                    max: 100.0,
                    writable: true,
                }),
            }),
        ),
        ("telemetry", Vector::Up(Envelope { seq: Seq(1234), msg: Uplink::Telemetry(telemetry()) })),
    ]
}

/// One vector, in its direction.
#[derive(Debug, Clone, PartialEq)]
pub enum Vector {
    /// Station → robot.
    Down(Envelope<Downlink>),
    /// Robot → station.
    Up(Envelope<Uplink>),
}

/// A full telemetry sample: robot at 12.5 m driving at 3 m/min, level pipe of 1.4 m.
pub fn telemetry() -> Telemetry {
    let w = |i: usize| WheelTelemetry {
        speed_m_s: 0.05,
        torque_nm: 40.0 + i as f32,
        compression_m: 0.031_219,
        normal_force_n: 2288.4 - 100.0 * i as f32,
    };
    Telemetry {
        robot_time: Micros(60_000_000),
        odometry_m: 12.5,
        speed_m_s: 0.05,
        wheels: [w(0), w(1), w(2), w(3), w(4), w(5)],
        roll_rad: 0.01,
        pitch_rad: 0.0,
        arm_rpm: 20.0,
        jet_pressure_pa: 1.5e7,
        supply_voltage_v: 380.0,
        supply_power_w: 2500.0,
        cabin_temp_c: [31.5, 38.0],
        leak: false,
        mode: Mode::Driving,
        failsafes: Failsafes::NONE,
        slip: 0.02,
    }
}
