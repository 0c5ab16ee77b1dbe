//! Every message of the tether protocol. The order of enum variants and struct fields *is*
//! the wire format (postcard has no field tags): append new variants at the end, never reorder,
//! and let the schema fingerprint of the handshake catch what a review misses. `Hello` and
//! `HelloAck` are variant 0 of their direction and are frozen forever, so two sides of
//! different versions can always read each other's handshake and refuse cleanly.

use crate::units::{CommandId, Fingerprint, Micros, ParamId, PingId, Seq};
use postcard_schema::Schema;
use serde::{Deserialize, Serialize};

/// What travels in one frame: the sender's sequence number and one message.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub struct Envelope<M> {
    /// Per-direction sequence number, +1 per frame sent; gaps count lost frames.
    pub seq: Seq,
    /// The message.
    pub msg: M,
}

/// Station → robot.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub enum Downlink {
    /// [0] Opens a link; the robot accepts nothing else before it. Frozen.
    Hello(Hello),
    /// [1] The station's control loop is alive; its absence trips the robot's link-loss failsafe.
    Heartbeat(StationHeartbeat),
    /// [2] Round-trip time and clock offset probe.
    Ping(Ping),
    /// [3] A command the robot must acknowledge.
    Command(CommandFrame),
}

/// Robot → station.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, PartialEq)]
pub enum Uplink {
    /// [0] The answer to `Hello`. Frozen.
    HelloAck(HelloAck),
    /// [1] The robot's firmware loop is alive.
    Heartbeat(RobotHeartbeat),
    /// [2] The answer to `Ping`.
    Pong(Pong),
    /// [3] The answer to a command (one or more per command id).
    Ack(Ack),
    /// [4] Periodic, unacknowledged state.
    Telemetry(Telemetry),
    /// [5] Something happened on the robot.
    Event(Event),
    /// [6] A parameter's value, the answer to `GetParam` and `SetParam`.
    Param(ParamValue),
}

/// The station's handshake. Frozen layout: `version`, then `schema`.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hello {
    /// The sender's [`crate::PROTOCOL_VERSION`].
    pub version: u16,
    /// The sender's [`crate::SCHEMA_FINGERPRINT`].
    pub schema: Fingerprint,
}

/// The robot's handshake reply. Frozen layout: `version`, `schema`, `accepted`.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq)]
pub struct HelloAck {
    /// The robot's protocol version.
    pub version: u16,
    /// The robot's schema fingerprint.
    pub schema: Fingerprint,
    /// False when the robot refuses the station's version or schema; it then ignores every
    /// frame until the next acceptable `Hello`.
    pub accepted: bool,
}

/// The station's heartbeat.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq)]
pub struct StationHeartbeat {
    /// Station clock when sent.
    pub station_time: Micros,
}

/// The robot's heartbeat.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq)]
pub struct RobotHeartbeat {
    /// Robot clock when sent.
    pub robot_time: Micros,
    /// Current operating mode.
    pub mode: Mode,
    /// Failsafes currently latched.
    pub failsafes: Failsafes,
}

/// Ping, echoed by the robot as `Pong`.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ping {
    /// Matches the pong.
    pub id: PingId,
    /// Station clock when sent.
    pub station_time: Micros,
}

/// The robot's answer to a `Ping`. RTT = now − `station_time`; clock offset (robot − station)
/// ≈ `robot_time` − (`station_time` + RTT/2).
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pong {
    /// The ping's id.
    pub id: PingId,
    /// The ping's `station_time`, echoed.
    pub station_time: Micros,
    /// Robot clock when the ping was handled.
    pub robot_time: Micros,
}

/// A command and its id.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq)]
pub struct CommandFrame {
    /// Chosen by the station, unique within a link session; a resend reuses it.
    pub id: CommandId,
    /// What to do.
    pub command: Command,
}

/// One of the robot's two wheel frames (three wheels each, one sliding preload frame each).
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum WheelFrame {
    /// Wheels 1–3.
    Front,
    /// Wheels 4–6.
    Rear,
}

/// What the preload controller of one frame holds.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq)]
pub enum PreloadTarget {
    /// Spring compression Δx, metres.
    CompressionM(f32),
    /// Mean wall force per wheel F̄ (Eq. 9), newtons.
    NormalForceN(f32),
}

/// Commands, station → robot. Each is answered by at least one [`Ack`].
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// [0] Drive along the pipe; positive is forward (into the pipe), negative reverses.
    Drive {
        /// Target speed, m/s, |v| ≤ the robot's limit (5 m/min).
        velocity_m_s: f32,
    },
    /// [1] Controlled stop: decelerate to zero and hold the brake.
    Stop,
    /// [2] Emergency stop: drive off and brake at once, jet and arm off; latches
    /// the `EMERGENCY_STOP` failsafe.
    EmergencyStop,
    /// [3] Clear the named failsafes. A failsafe whose cause persists is not cleared.
    ClearFailsafe {
        /// The failsafes to clear.
        failsafes: Failsafes,
    },
    /// [4] Set a frame's preload target.
    SetPreload {
        /// Which frame.
        frame: WheelFrame,
        /// Compression or normal force to hold.
        target: PreloadTarget,
    },
    /// [5] Cleaning arm speed: 0 (off) or within the robot's range (10–30 rpm).
    SetArm {
        /// Revolutions per minute.
        rpm: f32,
    },
    /// [6] Water jet.
    SetJet {
        /// Valve open.
        on: bool,
        /// Target pressure, pascals.
        pressure_pa: f32,
    },
    /// [7] Read a parameter; answered with `Param` and `Ack::Done`.
    GetParam {
        /// Which parameter.
        id: ParamId,
    },
    /// [8] Write a parameter; answered with `Param` (the new value) and `Ack::Done`.
    SetParam {
        /// Which parameter.
        id: ParamId,
        /// New value, in the parameter's unit.
        value: f32,
    },
    /// The pipe's curvature where the robot is (the station's profile at its chainage; zero
    /// on a straight): the firmware drives each wheel at v·R_i/R so none scrubs (v2).
    SetBend {
        /// Curvature κ = 1/R, 1/m (0, or 1/1000 … 1/2.0: the robot's minimum radius).
        curvature_per_m: f32,
        /// Where the bend's centre lies around the pipe axis, rad (clockwise from the top,
        /// looking in the direction of travel: sag 0, right π/2, crest π, left 3π/2).
        centre_rad: f32,
    },
}

/// An acknowledgement of one command.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq)]
pub struct Ack {
    /// The command's id.
    pub id: CommandId,
    /// Where the command stands.
    pub status: AckStatus,
}

/// Where a command stands. `Done` and `Rejected` are final.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq)]
pub enum AckStatus {
    /// Received and valid; execution starts.
    Accepted,
    /// Still executing (e.g. a stop that is decelerating).
    InProgress,
    /// Completed.
    Done,
    /// Refused; nothing was executed.
    Rejected(Reject),
}

impl AckStatus {
    /// True for `Done` and `Rejected`.
    pub fn is_final(&self) -> bool {
        matches!(self, AckStatus::Done | AckStatus::Rejected(_))
    }
}

/// A command field that can be out of range.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Field {
    /// `Drive.velocity_m_s`.
    VelocityMS,
    /// `SetArm.rpm`.
    ArmRpm,
    /// `SetJet.pressure_pa`.
    JetPressurePa,
    /// `SetPreload` with `CompressionM`.
    PreloadCompressionM,
    /// `SetPreload` with `NormalForceN`.
    PreloadNormalForceN,
    /// `SetParam.value`.
    ParamValue,
    /// `SetBend.curvature_per_m`.
    BendCurvature,
    /// `SetBend.centre_rad` (v3).
    BendCentreRad,
}

impl Field {
    /// The field's name as the command spells it.
    pub const fn name(self) -> &'static str {
        match self {
            Field::VelocityMS => "velocity_m_s",
            Field::ArmRpm => "rpm",
            Field::JetPressurePa => "pressure_pa",
            Field::PreloadCompressionM => "compression_m",
            Field::PreloadNormalForceN => "normal_force_n",
            Field::ParamValue => "value",
            Field::BendCurvature => "curvature_per_m",
            Field::BendCentreRad => "centre_rad",
        }
    }
}

/// Why a command was refused.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq)]
pub enum Reject {
    /// [0] A value outside its limits (or not finite).
    OutOfRange {
        /// Which field.
        field: Field,
        /// The value sent.
        value: f32,
        /// Lowest allowed.
        min: f32,
        /// Highest allowed.
        max: f32,
    },
    /// [1] Motion is blocked until these failsafes are cleared.
    FailsafeActive {
        /// The blocking failsafes.
        failsafes: Failsafes,
    },
    /// [2] A failsafe could not be cleared because its cause persists.
    CausePersists {
        /// The failsafes still active.
        failsafes: Failsafes,
    },
    /// [3] No such parameter.
    UnknownParam {
        /// The id asked for.
        id: ParamId,
    },
    /// [4] The parameter cannot be written.
    ReadOnlyParam {
        /// The id asked for.
        id: ParamId,
    },
    /// [5] The hardware cannot do it now (e.g. a failed motor).
    Unavailable,
    /// [6] (v3) A motion command whose id is lower than the session's latest `Stop` or
    /// `EmergencyStop`: a stale command that the stop overtook, never executed.
    Superseded {
        /// The id of the stop that overtook it.
        by: CommandId,
    },
}

/// The robot's operating mode.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Mode {
    /// Standing, brake on, ready for commands.
    #[default]
    Idle,
    /// Driving at a commanded velocity.
    Driving,
    /// Decelerating to a standstill after `Stop`.
    Stopping,
    /// A failsafe is latched: drive off, brake on, jet off; only explicit commands resume.
    Failsafe,
}

impl Mode {
    /// Lower-case name for logs and JSON.
    pub const fn name(self) -> &'static str {
        match self {
            Mode::Idle => "idle",
            Mode::Driving => "driving",
            Mode::Stopping => "stopping",
            Mode::Failsafe => "failsafe",
        }
    }
}

/// A set of failsafes, one bit each (`u16` on the wire).
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Failsafes(pub u16);

impl Failsafes {
    /// None.
    pub const NONE: Failsafes = Failsafes(0);
    /// No station heartbeat for longer than the link timeout.
    pub const LINK_LOSS: Failsafes = Failsafes(1 << 0);
    /// An emergency stop was commanded.
    pub const EMERGENCY_STOP: Failsafes = Failsafes(1 << 1);
    /// Water in the cabin.
    pub const LEAK: Failsafes = Failsafes(1 << 2);
    /// Cabin over temperature.
    pub const OVER_TEMPERATURE: Failsafes = Failsafes(1 << 3);
    /// A drive motor failed.
    pub const MOTOR_FAULT: Failsafes = Failsafes(1 << 4);
    /// Supply voltage too low.
    pub const UNDERVOLTAGE: Failsafes = Failsafes(1 << 5);
    /// Wheels turning but the robot not moving.
    pub const STALL: Failsafes = Failsafes(1 << 6);
    /// Every defined failsafe.
    pub const ALL: Failsafes = Failsafes(0x7f);

    /// Names, in bit order, for logs and JSON.
    pub const NAMES: [(Failsafes, &'static str); 7] = [
        (Self::LINK_LOSS, "link_loss"),
        (Self::EMERGENCY_STOP, "emergency_stop"),
        (Self::LEAK, "leak"),
        (Self::OVER_TEMPERATURE, "over_temperature"),
        (Self::MOTOR_FAULT, "motor_fault"),
        (Self::UNDERVOLTAGE, "undervoltage"),
        (Self::STALL, "stall"),
    ];

    /// True if no bit is set.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
    /// True if every bit of `other` is set in `self`.
    pub const fn contains(self, other: Failsafes) -> bool {
        self.0 & other.0 == other.0
    }
    /// True if any bit of `other` is set in `self`.
    pub const fn intersects(self, other: Failsafes) -> bool {
        self.0 & other.0 != 0
    }
    /// Union.
    pub const fn union(self, other: Failsafes) -> Failsafes {
        Failsafes(self.0 | other.0)
    }
    /// Bits in both.
    pub const fn intersection(self, other: Failsafes) -> Failsafes {
        Failsafes(self.0 & other.0)
    }
    /// `self` without `other`.
    pub const fn difference(self, other: Failsafes) -> Failsafes {
        Failsafes(self.0 & !other.0)
    }
    /// The names of the set bits.
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        Self::NAMES.into_iter().filter(move |(f, _)| self.contains(*f)).map(|(_, n)| n)
    }
}

/// One wheel's sensors.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelTelemetry {
    /// Rim speed from the motor encoder, m/s (positive forward).
    pub speed_m_s: f32,
    /// Motor torque at the wheel, N·m.
    pub torque_nm: f32,
    /// Spring compression Δx from the displacement sensor, metres.
    pub compression_m: f32,
    /// Wall (normal) force from the compression via Eq. 9, newtons.
    pub normal_force_n: f32,
}

/// Periodic robot state. Wheels are 1–3 front, 4–6 rear (MODEL.md conventions).
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Default)]
pub struct Telemetry {
    /// Robot clock at the sample.
    pub robot_time: Micros,
    /// Distance travelled along the pipe by wheel odometry, metres (drifts under slip).
    pub odometry_m: f32,
    /// Body speed along the pipe, m/s (positive forward).
    pub speed_m_s: f32,
    /// Per-wheel sensors, front 1–3 then rear 4–6.
    pub wheels: [WheelTelemetry; 6],
    /// Roll φ ("attitude angle"), radians.
    pub roll_rad: f32,
    /// Pitch, i.e. the pipe slope θ under the robot, radians (positive climbing).
    pub pitch_rad: f32,
    /// Cleaning arm speed, rpm.
    pub arm_rpm: f32,
    /// Jet pressure, pascals.
    pub jet_pressure_pa: f32,
    /// Supply voltage at the robot, volts.
    pub supply_voltage_v: f32,
    /// Electrical power drawn, watts.
    pub supply_power_w: f32,
    /// Cabin temperatures (electronics, motor bay), °C.
    pub cabin_temp_c: [f32; 2],
    /// Leak sensor wet.
    pub leak: bool,
    /// Operating mode.
    pub mode: Mode,
    /// Failsafes latched.
    pub failsafes: Failsafes,
    /// Slip estimate, 0 (none) to 1 (wheels spinning, body still).
    pub slip: f32,
}

/// Event severity.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Severity {
    /// For the record.
    Info,
    /// Needs attention.
    Warning,
    /// Something failed.
    Error,
    /// Safety relevant.
    Critical,
}

/// What an event reports.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq)]
pub enum EventKind {
    /// [0] The firmware started.
    Boot,
    /// [1] Failsafes latched.
    FailsafeRaised {
        /// Which.
        failsafes: Failsafes,
    },
    /// [2] Failsafes cleared by command.
    FailsafeCleared {
        /// Which.
        failsafes: Failsafes,
    },
    /// [3] Mode changed.
    ModeChanged {
        /// Before.
        from: Mode,
        /// After.
        to: Mode,
    },
    /// [4] A resent command was recognised and not executed again.
    DuplicateCommand {
        /// Its id.
        id: CommandId,
    },
    /// [5] A frame arrived before the handshake and was ignored.
    NotHandshaken,
}

/// Something the robot reports once.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq)]
pub struct Event {
    /// Robot clock.
    pub robot_time: Micros,
    /// How bad.
    pub severity: Severity,
    /// What.
    pub kind: EventKind,
}

/// A parameter's current value and limits.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq)]
pub struct ParamValue {
    /// Which parameter.
    pub id: ParamId,
    /// Value in the parameter's unit.
    pub value: f32,
    /// Lowest allowed.
    pub min: f32,
    /// Highest allowed.
    pub max: f32,
    /// Writable by `SetParam`.
    pub writable: bool,
}

/// Downlink envelope.
pub type DownlinkEnvelope = Envelope<Downlink>;
/// Uplink envelope.
pub type UplinkEnvelope = Envelope<Uplink>;

impl Severity {
    /// Lower-case name for logs, records and JSON.
    pub const fn name(self) -> &'static str {
        match self {
            Severity::Info => "info",
            Severity::Warning => "warning",
            Severity::Error => "error",
            Severity::Critical => "critical",
        }
    }
}

impl EventKind {
    /// snake_case name of the kind, for records and JSON.
    pub const fn name(&self) -> &'static str {
        match self {
            EventKind::Boot => "boot",
            EventKind::FailsafeRaised { .. } => "failsafe_raised",
            EventKind::FailsafeCleared { .. } => "failsafe_cleared",
            EventKind::ModeChanged { .. } => "mode_changed",
            EventKind::DuplicateCommand { .. } => "duplicate_command",
            EventKind::NotHandshaken => "not_handshaken",
        }
    }
}

/// Writes failsafe names separated by ", " (`none` when empty).
struct FailsafeList(Failsafes);

impl core::fmt::Display for FailsafeList {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.0.is_empty() {
            return f.write_str("none");
        }
        for (i, n) in self.0.names().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            f.write_str(n)?;
        }
        Ok(())
    }
}

/// Plain words, for operators and records: "failsafe raised: link_loss".
impl core::fmt::Display for EventKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            EventKind::Boot => f.write_str("the robot's firmware started"),
            EventKind::FailsafeRaised { failsafes } => {
                write!(f, "failsafe raised: {}", FailsafeList(*failsafes))
            }
            EventKind::FailsafeCleared { failsafes } => {
                write!(f, "failsafe cleared: {}", FailsafeList(*failsafes))
            }
            EventKind::ModeChanged { from, to } => write!(f, "mode {} → {}", from.name(), to.name()),
            EventKind::DuplicateCommand { id } => {
                write!(
                    f,
                    "command {} came again (a resend or a status query): answered with its latest ack, not executed again",
                    id.0
                )
            }
            EventKind::NotHandshaken => f.write_str("a frame arrived before the handshake and was ignored"),
        }
    }
}

impl Reject {
    /// snake_case name of the reason, for records and JSON.
    pub const fn name(&self) -> &'static str {
        match self {
            Reject::OutOfRange { .. } => "out_of_range",
            Reject::FailsafeActive { .. } => "failsafe_active",
            Reject::CausePersists { .. } => "cause_persists",
            Reject::UnknownParam { .. } => "unknown_param",
            Reject::ReadOnlyParam { .. } => "read_only_param",
            Reject::Unavailable => "unavailable",
            Reject::Superseded { .. } => "superseded",
        }
    }

    /// The failsafes the refusal names (none for the other reasons).
    pub const fn failsafes(&self) -> Failsafes {
        match self {
            Reject::FailsafeActive { failsafes } | Reject::CausePersists { failsafes } => *failsafes,
            _ => Failsafes::NONE,
        }
    }
}

/// Plain words, for operators and records: "failsafes active: emergency_stop".
impl core::fmt::Display for Reject {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Reject::OutOfRange { field, value, min, max } => {
                write!(f, "{} = {value} is outside {min}..={max}", field.name())
            }
            Reject::FailsafeActive { failsafes } => {
                write!(f, "the robot holds latched failsafes: {}", FailsafeList(*failsafes))
            }
            Reject::CausePersists { failsafes } => {
                write!(f, "the cause persists, so it stays latched: {}", FailsafeList(*failsafes))
            }
            Reject::UnknownParam { id } => write!(f, "the robot has no parameter {}", id.0),
            Reject::ReadOnlyParam { id } => write!(f, "parameter {} is read only", id.0),
            Reject::Unavailable => f.write_str("the robot cannot do it now (hardware unavailable)"),
            Reject::Superseded { by } => {
                write!(f, "a stale motion command: the stop with id {} came after it", by.0)
            }
        }
    }
}

/// What a command sets on the robot, for supersession (WIRE.md S3): a newer command of the
/// same slot replaces an older one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Slot {
    /// `Drive` and `Stop`.
    Drive,
    /// `SetArm`.
    Arm,
    /// `SetJet`.
    Jet,
    /// `SetPreload` of one frame.
    Preload(WheelFrame),
    /// `SetBend`.
    Bend,
    /// `SetParam` of one parameter.
    Param(ParamId),
}

impl Command {
    /// The command's slot; `None` for those that replace nothing (`EmergencyStop`,
    /// `ClearFailsafe`, `GetParam`).
    pub const fn slot(&self) -> Option<Slot> {
        Some(match self {
            Command::Drive { .. } | Command::Stop => Slot::Drive,
            Command::SetArm { .. } => Slot::Arm,
            Command::SetJet { .. } => Slot::Jet,
            Command::SetPreload { frame, .. } => Slot::Preload(*frame),
            Command::SetBend { .. } => Slot::Bend,
            Command::SetParam { id, .. } => Slot::Param(*id),
            Command::EmergencyStop | Command::ClearFailsafe { .. } | Command::GetParam { .. } => return None,
        })
    }

    /// A motion command (WIRE.md S1): `Drive` at any speed, `SetArm` with rpm ≠ 0, `SetJet` on.
    pub fn starts_motion(&self) -> bool {
        match self {
            Command::Drive { .. } => true,
            Command::SetArm { rpm } => *rpm != 0.0,
            Command::SetJet { on, .. } => *on,
            _ => false,
        }
    }
}
