//! `GET /api/v1/status`: link state and statistics and the latest telemetry, with units in
//! every field name (converted here from the SI wire values).

use super::AppState;
use crate::link::LinkStatus;
use axum::{Json, extract::State};
use protocol::{Telemetry, WheelTelemetry};
use serde::Serialize;
use utoipa_axum::{router::OpenApiRouter, routes};

/// The whole status document.
#[derive(Serialize, utoipa::ToSchema)]
pub struct StatusJson {
    /// Station clock, s since start.
    pub station_time_s: f64,
    /// The link.
    #[schema(value_type = Object)]
    pub link: LinkStatus,
    /// Latest telemetry, `null` before the first sample.
    pub telemetry: Option<TelemetryJson>,
    /// Age of that sample on the station's clock, ms.
    pub telemetry_age_ms: Option<f64>,
    /// The winch as measured and as commanded, `null` before its first reading.
    pub winch: Option<WinchJson>,
    /// The control core: winch mode, traction, active alarms, mission progress.
    #[schema(value_type = Object)]
    pub control: crate::control::Snapshot,
    /// Recent alarm events, newest last.
    #[schema(value_type = Vec<Object>)]
    pub alarm_log: Vec<crate::control::Alarm>,
    /// Who holds the control lease.
    pub lease: Option<super::auth::LeaseHolder>,
}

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
}

impl WinchJson {
    /// From the control core's snapshot; `None` before the first reading.
    pub fn from_snapshot(s: &crate::control::Snapshot) -> Option<WinchJson> {
        use crate::control::WinchSetpoint;
        let w = s.winch?;
        Some(WinchJson {
            payout_m: w.payout_m,
            line_speed_m_min: w.line_speed_m_s * 60.0,
            tension_n: w.tension_n,
            slack_m: s.traction.map(|t| w.payout_m - t.chainage_m),
            faults: crate::winch::fault_names(w.faults),
            mode: s.winch_mode.name(),
            commanded: s.winch_commanded.map(|c| c.name()),
            commanded_speed_m_min: match s.winch_commanded {
                Some(WinchSetpoint::Speed(v)) => Some(v * 60.0),
                _ => None,
            },
            commanded_tension_n: match s.winch_commanded {
                Some(WinchSetpoint::Tension(t)) => Some(t),
                _ => None,
            },
        })
    }
}

/// One wheel, in display units.
#[derive(Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct WheelJson {
    /// Rim speed, m/min.
    pub speed_m_min: f64,
    /// Motor torque, N·m.
    pub torque_nm: f64,
    /// Spring compression, mm.
    pub compression_mm: f64,
    /// Wall force, N.
    pub normal_force_n: f64,
}

/// Telemetry, in display units.
#[derive(Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct TelemetryJson {
    /// Robot clock, s.
    pub robot_time_s: f64,
    /// Odometry along the pipe, m.
    pub odometry_m: f64,
    /// Body speed, m/min.
    pub speed_m_min: f64,
    /// Wheels 1–3 front, 4–6 rear.
    pub wheels: Vec<WheelJson>,
    /// Roll, degrees.
    pub roll_deg: f64,
    /// Pitch (slope), degrees.
    pub pitch_deg: f64,
    /// Arm, rpm.
    pub arm_rpm: f64,
    /// Jet pressure, bar.
    pub jet_pressure_bar: f64,
    /// Supply, V.
    pub supply_voltage_v: f64,
    /// Power, W.
    pub supply_power_w: f64,
    /// Cabin temperatures, °C.
    pub cabin_temp_c: [f64; 2],
    /// Leak sensor wet.
    pub leak: bool,
    /// Robot mode.
    pub mode: &'static str,
    /// Latched failsafes, by name.
    pub failsafes: Vec<&'static str>,
    /// Slip estimate, 0–1.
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
            speed_m_min: wide(w.speed_m_s) * 60.0,
            torque_nm: wide(w.torque_nm),
            compression_mm: wide(w.compression_m) * 1e3,
            normal_force_n: wide(w.normal_force_n),
        }
    }
}

impl From<&Telemetry> for TelemetryJson {
    fn from(t: &Telemetry) -> Self {
        TelemetryJson {
            robot_time_s: t.robot_time.as_secs_f64(),
            odometry_m: wide(t.odometry_m),
            speed_m_min: wide(t.speed_m_s) * 60.0,
            wheels: t.wheels.iter().map(WheelJson::from).collect(),
            roll_deg: wide(t.roll_rad).to_degrees(),
            pitch_deg: wide(t.pitch_rad).to_degrees(),
            arm_rpm: wide(t.arm_rpm),
            jet_pressure_bar: wide(t.jet_pressure_pa) / 1e5,
            supply_voltage_v: wide(t.supply_voltage_v),
            supply_power_w: wide(t.supply_power_w),
            cabin_temp_c: t.cabin_temp_c.map(wide),
            leak: t.leak,
            mode: t.mode.name(),
            failsafes: t.failsafes.names().collect(),
            slip_ratio: wide(t.slip),
        }
    }
}

/// Link, robot telemetry, winch, traction, alarms and failsafes, mission progress (viewer).
#[utoipa::path(get, path = "/status", tag = "status",
    responses((status = 200, body = StatusJson), (status = 401, body = super::ErrorBody)))]
async fn status(
    State(st): State<AppState>,
    who: super::auth::Caller,
) -> Result<Json<StatusJson>, super::ApiError> {
    who.require(super::auth::Role::Viewer)?;
    let now = st.clock.now();
    let link = st.link.status.borrow().clone();
    let sample = *st.link.telemetry.borrow();
    Ok(Json(StatusJson {
        station_time_s: now.as_secs_f64(),
        link,
        telemetry: sample.as_ref().map(|s| TelemetryJson::from(&s.telemetry)),
        telemetry_age_ms: sample.map(|s| now.saturating_sub(s.received).as_secs_f64() * 1e3),
        winch: WinchJson::from_snapshot(&st.control.snapshot.borrow()),
        control: st.control.snapshot.borrow().clone(),
        alarm_log: st.control.alarms.borrow().recent.clone(),
        lease: st.lease.get(),
    }))
}

/// `GET /status`.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(status))
}
