//! The views: the JSON forms of wire and core types that the API serves and the recordings
//! store, with the unit in every field name, converted explicitly (no core or wire type is
//! served as it is, so either can change without breaking a client or a recording).
//!
//! Architecture invariant: this layer sits below both `http/` and the store; it imports the
//! core's and the wire's types and nothing of HTTP.

mod command;
pub mod coverage;
mod job;
mod link;
mod observation;
mod power;
pub mod report;
mod state;
mod ws;

pub use command::{command_args, command_name};
pub use job::JobJson;
pub use link::{LinkJson, LinkStateJson};
pub use observation::{ObservationCode, ObservationJson};
pub use power::{HandEndedJson, HandMotionJson, PowerJson};
pub use state::{CheckpointJson, EventJson, LeaseJson, RecorderJson, RunJson, StationState, StoreHealthJson};
pub use ws::{ControlMessage, WsMessage};

use crate::control::{AlarmKind, Snapshot, WinchMode, WinchSetpoint};
use protocol::{Telemetry, WheelTelemetry};
use serde::Serialize;

/// The winch: its drive's latest reading and what it is told.
#[derive(Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct WinchJson {
    /// Tether paid out at the drum, m.
    pub payout_m: f64,
    /// Line speed, m/min, positive paying out.
    pub line_speed_m_min: f64,
    /// Load cell, N.
    pub tension_n: f64,
    /// Tether paid out beyond the robot's chainage, m (`null` before the robot's position is
    /// known).
    pub slack_m: Option<f64>,
    /// The drive's latched faults, by name (`over_tension`, `slack`, `watchdog`).
    pub faults: Vec<&'static str>,
    /// The mode the operator chose (`auto`, `tension`, `lock`, `manual`).
    pub mode: &'static str,
    /// The drive mode actually commanded (`lock`, `speed`, `tension`): TENSION while
    /// reversing or on slack, LOCK on a link loss, whatever the operator chose.
    pub commanded: Option<&'static str>,
    /// The commanded line speed in `speed`, m/min.
    pub commanded_speed_m_min: Option<f64>,
    /// The commanded tension in `tension`, N.
    pub commanded_tension_n: Option<f64>,
    /// Age of this reading, ms (the drive is read every 50 ms; `winch_link` is raised when it
    /// stays silent).
    pub age_ms: Option<f64>,
}

impl WinchJson {
    /// From the control core's snapshot; `None` before the first reading.
    pub fn from_snapshot(s: &crate::control::Snapshot) -> Option<WinchJson> {
        let w = s.winch?;
        Some(WinchJson {
            payout_m: at(w.payout_m, 1e-3),
            line_speed_m_min: at(w.line_speed_m_s * 60.0, 1e-3),
            tension_n: at(w.tension_n, 0.1),
            slack_m: s.traction.map(|t| at(w.payout_m - t.chainage_m, 1e-3)),
            faults: crate::winch::fault_names(w.faults),
            mode: s.winch_mode.name(),
            commanded: s.winch_commanded.map(|c| c.name()),
            commanded_speed_m_min: match s.winch_commanded {
                Some(WinchSetpoint::Speed(v)) => Some(at(v * 60.0, 1e-3)),
                _ => None,
            },
            commanded_tension_n: match s.winch_commanded {
                Some(WinchSetpoint::Tension(t)) => Some(t),
                _ => None,
            },
            age_ms: s.winch_age_s.map(|a| at(a * 1e3, 0.1)),
        })
    }
}

/// One wheel, in display units.
#[derive(Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct WheelJson {
    /// Rim speed, m/min (to 0.001).
    pub speed_m_min: f64,
    /// Motor torque, N·m (to 0.01).
    pub torque_nm: f64,
    /// Spring compression, mm (to 0.001).
    pub compression_mm: f64,
    /// Wall force, N (to 0.1).
    pub normal_force_n: f64,
}

/// `x` to the nearest 1/`per_unit` (1000: thousandths), printed as that decimal: display
/// values carry the resolution of what they measure, not the noise of a float's last digits
/// (the recording's raw frames keep the robot's exact values). A non-finite value stays so.
fn to(x: f64, per_unit: f64) -> f64 {
    if x.is_finite() { (x * per_unit).round() / per_unit } else { x }
}

/// Telemetry, in display units.
#[derive(Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct TelemetryJson {
    /// Robot clock, s.
    pub robot_time_s: f64,
    /// Odometry along the pipe, m (to 1 mm).
    pub odometry_m: f64,
    /// Body speed, m/min (to 0.001).
    pub speed_m_min: f64,
    /// Wheels 1–3 front, 4–6 rear.
    pub wheels: Vec<WheelJson>,
    /// Roll, degrees (to 0.001).
    pub roll_deg: f64,
    /// Pitch (slope), degrees (to 0.001).
    pub pitch_deg: f64,
    /// Arm, rpm (to 0.01).
    pub arm_rpm: f64,
    /// Jet pressure, bar (to 0.001).
    pub jet_pressure_bar: f64,
    /// Supply, V (to 0.01).
    pub supply_voltage_v: f64,
    /// Power, W (to 0.1).
    pub supply_power_w: f64,
    /// Cabin temperatures, °C (to 0.01).
    pub cabin_temp_c: [f64; 2],
    /// Leak sensor wet.
    pub leak: bool,
    /// Robot mode.
    pub mode: &'static str,
    /// Latched failsafes, by name.
    pub failsafes: Vec<&'static str>,
    /// Slip estimate, 0–1 (to 0.0001).
    pub slip_ratio: f64,
}

/// An `f32` wire value as the `f64` of its shortest decimal form (0.031219, not
/// 0.031218999996781349), so JSON shows what the robot sent.
fn wide(x: f32) -> f64 {
    if x.is_finite() { x.to_string().parse().unwrap_or(f64::NAN) } else { f64::NAN }
}

impl From<&WheelTelemetry> for WheelJson {
    fn from(w: &WheelTelemetry) -> Self {
        WheelJson {
            speed_m_min: to(wide(w.speed_m_s) * 60.0, 1e3),
            torque_nm: to(wide(w.torque_nm), 1e2),
            compression_mm: to(wide(w.compression_m) * 1e3, 1e3),
            normal_force_n: to(wide(w.normal_force_n), 10.0),
        }
    }
}

impl From<&Telemetry> for TelemetryJson {
    fn from(t: &Telemetry) -> Self {
        TelemetryJson {
            robot_time_s: t.robot_time.as_secs_f64(),
            odometry_m: to(wide(t.odometry_m), 1e3),
            speed_m_min: to(wide(t.speed_m_s) * 60.0, 1e3),
            wheels: t.wheels.iter().map(WheelJson::from).collect(),
            roll_deg: to(wide(t.roll_rad).to_degrees(), 1e3),
            pitch_deg: to(wide(t.pitch_rad).to_degrees(), 1e3),
            arm_rpm: to(wide(t.arm_rpm), 1e2),
            jet_pressure_bar: to(wide(t.jet_pressure_pa) / 1e5, 1e3),
            supply_voltage_v: to(wide(t.supply_voltage_v), 1e2),
            supply_power_w: to(wide(t.supply_power_w), 10.0),
            cabin_temp_c: t.cabin_temp_c.map(|c| to(wide(c), 1e2)),
            leak: t.leak,
            mode: t.mode.name(),
            failsafes: t.failsafes.names().collect(),
            slip_ratio: to(wide(t.slip), 1e4),
        }
    }
}

/// The control core's state, as `/status`, the WebSocket and the recordings show it.
#[derive(Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct ControlJson {
    /// The robot link is up.
    pub link_up: bool,
    /// The winch mode the operator chose: `auto`, `tension`, `lock`, or `{"manual": m/s}`.
    #[schema(value_type = serde_json::Value)]
    pub winch_mode: WinchModeJson,
    /// Latest traction assessment.
    pub traction: Option<TractionJson>,
    /// Active alarms.
    pub alarms: Vec<ActiveAlarmJson>,
    /// The critical alarm that holds the robot (a mission cannot resume until it is cleared).
    pub blocking: Option<&'static str>,
    /// What the operator could do about a shrinking margin.
    pub advice: Vec<String>,
    /// The mission in progress, if any.
    pub mission: Option<MissionJson>,
    /// Power over the tether (`null` before telemetry carries it).
    pub power: Option<PowerJson>,
    /// Motion by hand that stops unless its client renews it.
    pub hand_motion: Vec<HandMotionJson>,
    /// The latest motion by hand the station stopped because its client went away.
    pub hand_ended: Option<HandEndedJson>,
}

/// An active alarm.
#[derive(Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct ActiveAlarmJson {
    /// snake_case kind (`snag`, `link_loss`, …).
    pub kind: &'static str,
    /// `warning` or `critical` (a critical alarm stops the robot and holds the mission).
    pub severity: &'static str,
    /// Why, with the numbers.
    pub reason: String,
}

/// The operator's winch mode.
#[derive(Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum WinchModeJson {
    /// Payout follows the robot.
    Auto,
    /// Hold the target tension.
    Tension,
    /// Brake on.
    Lock,
    /// A fixed line speed, m/s.
    Manual(f64),
}

/// The traction monitor's assessment.
#[derive(Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct TractionJson {
    /// Robot chainage used (odometry), m.
    pub chainage_m: f64,
    /// Traction available, N.
    pub available_n: f64,
    /// Modelled load at the robot, N.
    pub load_n: f64,
    /// The tether's part of it, N.
    pub tether_load_n: f64,
    /// available − load, N.
    pub margin_n: f64,
    /// Where ahead the margin reaches zero at the current preload, m (`null`: nowhere).
    pub reach_m: Option<f64>,
    /// Measured drive effort, N.
    pub effort_n: f64,
    /// Effort above the model, N.
    pub effort_excess_n: f64,
    /// Mean measured spring compression, m.
    pub compression_m: f64,
}

/// A mission's progress.
#[derive(Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct MissionJson {
    /// `running`, `paused`, `aborted` or `completed`.
    pub state: &'static str,
    /// Step in progress, 0-based.
    pub step: usize,
    /// Number of steps.
    pub steps: usize,
    /// Estimated time to completion, s.
    pub eta_s: f64,
    /// Why it is paused or ended.
    pub reason: Option<String>,
}

impl From<&Snapshot> for ControlJson {
    fn from(s: &Snapshot) -> ControlJson {
        ControlJson {
            link_up: s.link_up,
            winch_mode: match s.winch_mode {
                WinchMode::Auto => WinchModeJson::Auto,
                WinchMode::Tension => WinchModeJson::Tension,
                WinchMode::Lock => WinchModeJson::Lock,
                WinchMode::Manual(v) => WinchModeJson::Manual(v),
            },
            power: s.power.as_ref().map(PowerJson::from),
            hand_motion: s.hand.iter().map(HandMotionJson::from).collect(),
            hand_ended: s.hand_ended.as_ref().map(HandEndedJson::from),
            // (At their resolution: millimetres, tenths of a newton.)
            traction: s.traction.map(|t| TractionJson {
                chainage_m: at(t.chainage_m, 1e-3),
                available_n: at(t.available_n, 0.1),
                load_n: at(t.load_n, 0.1),
                tether_load_n: at(t.tether_load_n, 0.1),
                margin_n: at(t.margin_n, 0.1),
                reach_m: t.reach_m.map(|r| at(r, 1e-3)),
                effort_n: at(t.effort_n, 0.1),
                effort_excess_n: at(t.effort_excess_n, 0.1),
                compression_m: at(t.compression_m, 1e-6),
            }),
            alarms: s
                .alarms
                .iter()
                .map(|(k, sev, r)| ActiveAlarmJson {
                    kind: k.name(),
                    severity: sev.name(),
                    reason: r.clone(),
                })
                .collect(),
            blocking: s.blocking.map(AlarmKind::name),
            advice: s.advice.clone(),
            mission: s.mission.as_ref().map(MissionJson::from),
        }
    }
}

impl From<&crate::control::MissionProgress> for MissionJson {
    fn from(m: &crate::control::MissionProgress) -> Self {
        MissionJson {
            state: m.state.name(),
            step: m.step,
            steps: m.steps,
            eta_s: at(m.eta_s, 0.1),
            reason: m.reason.clone(),
        }
    }
}

/// An alarm event (raised, repeated, cleared).
#[derive(Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct AlarmJson {
    /// snake_case kind (`link_loss`, `emergency_stop`, …).
    pub kind: &'static str,
    /// `warning` or `critical`.
    pub severity: &'static str,
    /// Why, with the numbers.
    pub reason: String,
    /// `raised`, `repeated` or `cleared`.
    pub phase: &'static str,
}

impl From<&crate::control::Alarm> for AlarmJson {
    fn from(a: &crate::control::Alarm) -> AlarmJson {
        AlarmJson {
            kind: a.kind.name(),
            severity: a.severity.name(),
            reason: a.reason.clone(),
            phase: a.phase.name(),
        }
    }
}

/// `x` at the resolution `step` (0.1, 1e-3): JSON carries `42.3`, not `42.303999999999675`.
pub fn at(x: f64, step: f64) -> f64 {
    if !x.is_finite() {
        return x;
    }
    // (Divided by a whole number at the end: `423.0 / 10.0` is the double nearest 42.3, while
    // `423.0 * 0.1` is 42.300000000000004.)
    let per_unit = (1.0 / step).round();
    (x * per_unit).round() / per_unit
}

#[cfg(test)]
mod tests {
    /// Issue 25: numbers in JSON at their resolution.
    #[test]
    fn numbers_are_served_at_their_resolution() {
        let json = |x: f64| serde_json::to_string(&x).unwrap();
        assert_eq!(json(super::at(42.303999999999675, 0.1)), "42.3");
        assert_eq!(json(super::at(0.060000000000000005, 1e-3)), "0.06");
        assert_eq!(json(super::at(10127.412170410156, 0.1)), "10127.4");
        assert_eq!(json(super::at(-1.23456, 1e-3)), "-1.235");
        assert!(super::at(f64::NAN, 0.1).is_nan());
    }
}
