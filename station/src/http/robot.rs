//! The robot's other commands and the clears: preload, arm, jet, the winch's mode, clearing
//! the robot's failsafes and the station's alarms. Each needs the lease (clears say why), is
//! audited, and is refused with 422 naming the field before anything reaches the robot.

use super::answer::{BODY, Fails, INPUT, LEASE, NOT_FOUND, ROBOT, Reply, VIEWER};
use super::control::{ARM_RPM, COMPRESSION_MM, JET_BAR, NORMAL_FORCE_N, WINCH_SPEED_M_MIN, hold_of};
use super::error::{ApiJson, ApiPath};
use super::handlers::{REASON_MAX_CHARS, audited, json_detail, text, through_core, within};
use super::{ApiError, AppState, Outcome};
use crate::control::{AlarmKind, Operator, WinchMode};
use axum::extract::State;
use protocol::{Failsafes, PreloadTarget, WheelFrame};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// Which wheel frame.
#[derive(Deserialize, ToSchema, Debug, Clone, Copy, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Frame {
    /// Wheels 1–3.
    Front,
    /// Wheels 4–6.
    Rear,
}

/// A preload target: exactly one of compression or mean wall force.
#[derive(Deserialize, ToSchema, Debug, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Preload {
    /// Which frame.
    frame: Frame,
    /// Spring compression to hold, mm (0–60).
    #[schema(minimum = 0.0, maximum = 60.0)]
    compression_mm: Option<f64>,
    /// Mean wall force per wheel to hold, N (0–5000).
    #[schema(minimum = 0.0, maximum = 5000.0)]
    normal_force_n: Option<f64>,
}

/// Set a frame's preload target (needs the lease; not while a mission runs).
#[utoipa::path(post, path = "/robot/preload", tag = "robot", request_body = Preload)]
async fn preload(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
    ApiJson(b): ApiJson<Preload>,
) -> Result<Reply<Outcome>, Fails<{ LEASE | BODY | ROBOT }>> {
    audited(&st, &who, "set_preload", json_detail(&b), async {
        let target = match (b.compression_mm, b.normal_force_n) {
            (Some(c), None) => PreloadTarget::CompressionM(
                (within("compression_mm", c, COMPRESSION_MM.0, COMPRESSION_MM.1)? * 1e-3) as f32,
            ),
            (None, Some(f)) => {
                PreloadTarget::NormalForceN(
                    within("normal_force_n", f, NORMAL_FORCE_N.0, NORMAL_FORCE_N.1)? as f32
                )
            }
            _ => {
                return Err(ApiError::BadValue {
                    field: "compression_mm".into(),
                    expected: "exactly one of compression_mm and normal_force_n".into(),
                });
            }
        };
        let frame = match b.frame {
            Frame::Front => WheelFrame::Front,
            Frame::Rear => WheelFrame::Rear,
        };
        through_core(&st, Operator::Preload { frame, target }).await
    })
    .await
}

/// Cleaning arm speed.
#[derive(Deserialize, ToSchema, Debug, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Arm {
    /// rpm: 0 (off) or 10–30.
    #[schema(minimum = 0.0, maximum = 30.0)]
    rpm: f64,
}

/// Run or stop the cleaning arm (needs the lease; not while a mission runs).
#[utoipa::path(post, path = "/robot/arm", tag = "robot", request_body = Arm)]
async fn arm(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
    ApiJson(b): ApiJson<Arm>,
) -> Result<Reply<Outcome>, Fails<{ LEASE | BODY | ROBOT }>> {
    audited(&st, &who, "set_arm", json_detail(&b), async {
        let rpm = if b.rpm == 0.0 { 0.0 } else { within("rpm", b.rpm, ARM_RPM.0, ARM_RPM.1)? };
        through_core(&st, Operator::Arm { rpm }).await
    })
    .await
}

/// The water jet.
#[derive(Deserialize, ToSchema, Debug, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Jet {
    /// Valve open.
    on: bool,
    /// Target pressure, bar (0–200; above 0 when `on`).
    #[serde(default)]
    #[schema(minimum = 0.0, maximum = 200.0)]
    pressure_bar: f64,
}

/// Open or close the water jet (needs the lease; not while a mission runs).
#[utoipa::path(post, path = "/robot/jet", tag = "robot", request_body = Jet)]
async fn jet(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
    ApiJson(b): ApiJson<Jet>,
) -> Result<Reply<Outcome>, Fails<{ LEASE | BODY | ROBOT }>> {
    audited(&st, &who, "set_jet", json_detail(&b), async {
        let bar = within("pressure_bar", b.pressure_bar, JET_BAR.0, JET_BAR.1)?;
        if b.on && bar <= 0.0 {
            return Err(ApiError::BadValue {
                field: "pressure_bar".into(),
                expected: format!("a pressure above 0 and up to {} bar to open the jet", JET_BAR.1),
            });
        }
        through_core(&st, Operator::Jet { on: b.on, pressure_pa: bar * 1e5 }).await
    })
    .await
}

/// The winch's mode.
#[derive(Deserialize, ToSchema, Debug, Clone, Copy, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WinchModeName {
    /// Payout follows the robot at the target back-tension.
    Auto,
    /// Hold the target tension (reversing, retrieval).
    Tension,
    /// Brake on.
    Lock,
    /// A fixed line speed (`speed_m_min`).
    Manual,
}

/// Set the winch's mode.
#[derive(Deserialize, ToSchema, Debug, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Winch {
    /// Mode.
    mode: WinchModeName,
    /// Line speed for `manual`, m/min, positive pays out (|v| ≤ 10).
    #[schema(minimum = -10.0, maximum = 10.0)]
    speed_m_min: Option<f64>,
    /// For `manual`: how long the line speed lasts unless renewed, s (default 1, 0.1–10), as
    /// `POST /robot/drive`'s; without a renewal the winch locks (`manual_winch_expired`).
    #[schema(minimum = 0.1, maximum = 10.0)]
    hold_s: Option<f64>,
}

/// Set the winch's mode and, in manual, its line speed (needs the lease).
#[utoipa::path(post, path = "/winch", tag = "winch", request_body = Winch)]
async fn winch(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
    ApiJson(b): ApiJson<Winch>,
) -> Result<Reply<Outcome>, Fails<{ LEASE | BODY | ROBOT }>> {
    audited(&st, &who, "winch_mode", json_detail(&b), async {
        let mode = match (b.mode, b.speed_m_min) {
            (WinchModeName::Manual, Some(v)) => {
                WinchMode::Manual(within("speed_m_min", v, -WINCH_SPEED_M_MIN, WINCH_SPEED_M_MIN)? / 60.0)
            }
            (WinchModeName::Manual, None) => {
                return Err(ApiError::BadValue {
                    field: "speed_m_min".into(),
                    expected: "a line speed for manual mode".into(),
                });
            }
            (_, Some(_)) => {
                return Err(ApiError::BadValue {
                    field: "speed_m_min".into(),
                    expected: "no speed except in manual mode".into(),
                });
            }
            (WinchModeName::Auto, None) => WinchMode::Auto,
            (WinchModeName::Tension, None) => WinchMode::Tension,
            (WinchModeName::Lock, None) => WinchMode::Lock,
        };
        if b.hold_s.is_some() && !matches!(b.mode, WinchModeName::Manual) {
            return Err(ApiError::BadValue {
                field: "hold_s".into(),
                expected: "no hold except in manual mode".into(),
            });
        }
        let hold = hold_of(&who, b.hold_s)?;
        through_core(&st, Operator::Winch { mode, hold: Some(hold) }).await
    })
    .await
}

/// The schema of [`ClearFailsafes::failsafes`]: the robot's failsafe names, as the handler
/// takes them ([`Failsafes::NAMES`]), at least one.
fn failsafe_names_schema() -> utoipa::openapi::schema::Array {
    use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, Type};
    ArrayBuilder::new()
        .items(
            ObjectBuilder::new()
                .schema_type(Type::String)
                .enum_values(Some(Failsafes::NAMES.iter().map(|(_, n)| *n))),
        )
        .min_items(Some(1))
        .description(Some("Failsafe names, as `/status` lists them (e.g. `emergency_stop`); at least one."))
        .build()
}

/// Clear some of the robot's latched failsafes.
#[derive(Deserialize, ToSchema, Debug, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ClearFailsafes {
    /// Failsafe names, as `/status` lists them (e.g. `emergency_stop`); at least one.
    #[schema(schema_with = failsafe_names_schema)]
    failsafes: Vec<String>,
    /// Why it is safe to go on (audited; 1–500 characters).
    #[schema(
        min_length = 1,
        max_length = 500,
        pattern = "^[^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*[^\\s\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069][^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*$"
    )]
    reason: String,
}

/// Clear latched failsafes on the robot (needs the lease). One whose cause persists stays.
#[utoipa::path(post, path = "/robot/failsafes/clear", tag = "robot", request_body = ClearFailsafes)]
async fn clear_failsafes(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
    ApiJson(b): ApiJson<ClearFailsafes>,
) -> Result<Reply<Outcome>, Fails<{ LEASE | BODY | ROBOT }>> {
    audited(&st, &who, "clear_failsafe", json_detail(&b), async {
        text("reason", &b.reason, "a reason", REASON_MAX_CHARS)?;
        let mut set = Failsafes::NONE;
        for (i, name) in b.failsafes.iter().enumerate() {
            let Some((f, _)) = Failsafes::NAMES.iter().find(|(_, n)| n == name) else {
                let names: Vec<_> = Failsafes::NAMES.iter().map(|(_, n)| *n).collect();
                return Err(ApiError::BadValue {
                    field: format!("failsafes[{i}]"),
                    expected: format!("one of {}", names.join(", ")),
                });
            };
            set = set.union(*f);
        }
        if set == Failsafes::NONE {
            return Err(ApiError::BadValue {
                field: "failsafes".into(),
                expected: "at least one name".into(),
            });
        }
        through_core(&st, Operator::ClearFailsafes(set)).await
    })
    .await
}

/// Clear a station alarm.
#[derive(Deserialize, ToSchema, Debug)]
#[serde(deny_unknown_fields)]
pub struct ClearAlarm {
    /// Why it is safe to go on (audited, and in the alarm's cleared event; 1–500 characters).
    #[schema(
        min_length = 1,
        max_length = 500,
        pattern = "^[^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*[^\\s\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069][^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*$"
    )]
    reason: String,
}

/// The active alarm of a kind named in a path (404 for a kind unknown or not active).
fn active_alarm(st: &AppState, kind: &str) -> Result<AlarmKind, ApiError> {
    let k: AlarmKind = serde_json::from_value(serde_json::Value::String(kind.into()))
        .map_err(|_| ApiError::NotFound { what: format!("alarm kind '{kind}'") })?;
    if !st.control.snapshot.borrow().alarms.iter().any(|(a, _, _)| *a == k) {
        return Err(ApiError::NotFound { what: format!("active alarm {kind}") });
    }
    Ok(k)
}

/// Clear one of the station's alarms by kind (needs the lease): the operator's decision.
#[utoipa::path(post, path = "/alarms/{kind}/clear", tag = "control", request_body = ClearAlarm,
    params(("kind" = String, Path, description = "alarm kind, as /status lists it (e.g. emergency_stop)")))]
async fn clear_alarm(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
    ApiPath(kind): ApiPath<String>,
    ApiJson(b): ApiJson<ClearAlarm>,
) -> Result<Reply<Outcome>, Fails<{ LEASE | BODY | INPUT | NOT_FOUND | ROBOT }>> {
    let detail = serde_json::json!({ "kind": kind, "reason": b.reason }).to_string();
    audited(&st, &who, "clear_alarm", detail, async {
        text("reason", &b.reason, "a reason", REASON_MAX_CHARS)?;
        let k = active_alarm(&st, &kind)?;
        through_core(&st, Operator::ClearAlarm(k, b.reason.clone())).await
    })
    .await
}

/// Acknowledge a station alarm heard on a console (any token): its sound stops there; the
/// alarm stands until it is cleared. Audited with who heard it.
#[utoipa::path(post, path = "/alarms/{kind}/acknowledge", tag = "control",
    params(("kind" = String, Path, description = "alarm kind, as /status lists it (e.g. slip)")))]
async fn acknowledge_alarm(
    State(st): State<AppState>,
    who: super::auth::Caller,
    ApiPath(kind): ApiPath<String>,
) -> Result<Reply<Outcome>, Fails<{ VIEWER | INPUT | NOT_FOUND }>> {
    let detail = serde_json::json!({ "kind": kind }).to_string();
    audited(&st, &who, "acknowledge_alarm", detail, async {
        active_alarm(&st, &kind)?;
        Ok(Outcome::new("acknowledged"))
    })
    .await
}

/// The robot's and the winch's routes besides drive and stop.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(preload))
        .routes(routes!(arm))
        .routes(routes!(jet))
        .routes(routes!(winch))
        .routes(routes!(clear_failsafes))
        .routes(routes!(clear_alarm))
        .routes(routes!(acknowledge_alarm))
}
