//! Direct control: the lease, the emergency stop, drive and stop, preload, arm, jet, the winch,
//! and clearing failsafes and alarms. Motion and winch commands need the lease; an emergency
//! stop is accepted from any operator. Every command, accepted or refused, is in the audit log
//! with the token's name; bad input is refused with 422 and nothing reaches the robot.

use super::auth::{Caller, LeaseHolder, Role};
use super::error::{ApiJson, ApiPath};
use super::{ApiError, AppState, ErrorBody, Outcome};
use crate::commands::CommandResult;
use crate::control::{AlarmKind, Hold, Operator, Refusal, WinchMode};
use crate::control_task::OpOutcome;
use crate::store::{AuditRow, Record};
use axum::Json;
use axum::extract::State;
use protocol::{Command, Failsafes, PreloadTarget, WheelFrame};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// Speed limit of the robot, m/min.
pub const MAX_SPEED_M_MIN: f64 = 5.0;
/// Cleaning arm speed range, rpm (0 is off).
pub const ARM_RPM: (f64, f64) = (10.0, 30.0);
/// Jet pressure range, bar.
pub const JET_BAR: (f64, f64) = (0.0, 200.0);
/// Preload spring compression range, mm.
pub const COMPRESSION_MM: (f64, f64) = (0.0, 60.0);
/// Preload mean wall force range, N.
pub const NORMAL_FORCE_N: (f64, f64) = (0.0, 5000.0);
/// Manual winch line speed limit, m/min (paying out is positive).
pub const WINCH_SPEED_M_MIN: f64 = 10.0;

pub(super) fn audit(st: &AppState, who: &str, action: &str, detail: String, result: &str) {
    if let Some(store) = &st.store {
        let at_ms = st.timeline.now_ms();
        store.record(Record::Audit(AuditRow {
            at_ms,
            who: who.into(),
            action: action.into(),
            detail,
            result: result.into(),
        }));
    }
}

/// Run `f` (its checks and its command) and audit the outcome, accepted or refused.
pub(super) async fn audited<T: serde::Serialize>(
    st: &AppState,
    who: &Caller,
    action: &str,
    detail: String,
    f: impl std::future::Future<Output = Result<T, ApiError>>,
) -> Result<Json<T>, ApiError> {
    let r = f.await;
    let outcome = match &r {
        Ok(_) => "accepted".to_string(),
        Err(e) => format!("refused: {e}"),
    };
    audit(st, &who.name, action, detail, &outcome);
    r.map(Json)
}

/// A value within `min..=max`, or 422 naming the field.
pub(super) fn within(field: impl Into<String>, value: f64, min: f64, max: f64) -> Result<f64, ApiError> {
    if value.is_finite() && value >= min && value <= max {
        Ok(value)
    } else {
        Err(ApiError::OutOfRange { field: field.into(), value, min, max })
    }
}

/// Names (pipelines, missions) at most this many characters.
pub const NAME_MAX_CHARS: usize = 100;
/// Reasons (lease, clears, overrides) at most this many characters.
pub const REASON_MAX_CHARS: usize = 500;

/// A name or reason an operator typed: not empty, at most `max` characters, no control
/// characters (NUL, ESC, newlines) and no bidirectional overrides, which would make the audit
/// and the page show other text than was stored. 422 naming the field and the limit.
pub(super) fn text(field: &str, value: &str, what: &str, max: usize) -> Result<(), ApiError> {
    let bidi = |c: char| matches!(c, '\u{200e}' | '\u{200f}' | '\u{061c}' | '\u{202a}'..='\u{202e}' | '\u{2066}'..='\u{2069}');
    let bad = |expected: String| Err(ApiError::BadValue { field: field.into(), expected });
    if value.trim().is_empty() {
        bad(format!("{what}, not empty"))
    } else if value.chars().count() > max {
        bad(format!("{what} of at most {max} characters"))
    } else if value.chars().any(|c| c.is_control() || bidi(c)) {
        bad(format!("{what} without control characters or bidirectional overrides"))
    } else {
        Ok(())
    }
}

/// Send a parameter command straight to the link (the only commands that do not go through
/// the control core: they move nothing) and wait for the robot's final answer.
pub(super) async fn robot(st: &AppState, c: Command) -> Result<Outcome, ApiError> {
    let result = st.link.command(c).await;
    robot_result(st, c, result).map(|()| Outcome::new("done"))
}

/// A robot command's result as the API answers it: a refusal is 409 naming the reason and the
/// failsafes, no final answer 504, a link that is down 503.
fn robot_result(st: &AppState, command: Command, result: CommandResult) -> Result<(), ApiError> {
    let name = crate::control_task::command_name(&command).to_string();
    match result {
        CommandResult::Done => Ok(()),
        CommandResult::Rejected { reason } => Err(ApiError::RobotRefused {
            command: name,
            code: reason.name().into(),
            reason: reason.to_string(),
            failsafes: reason.failsafes().names().collect(),
        }),
        // A later stop overtook it: nothing of it ran after the stop (409, as a refusal).
        CommandResult::Superseded { .. } => Err(ApiError::RobotRefused {
            command: name,
            code: "superseded".into(),
            reason: result.to_string(),
            failsafes: Vec::new(),
        }),
        CommandResult::LinkLost if st.link.status.borrow().state != crate::link::LinkState::Up => {
            Err(ApiError::LinkDown)
        }
        other => Err(ApiError::NoAnswer { command: name, reason: other.to_string() }),
    }
}

/// Give the control core an operator's command (the one path to the robot) and answer with
/// its outcome: refused by the core (409, nothing sent), or carried out with the robot's
/// results.
pub(super) async fn through_core(st: &AppState, op: Operator) -> Result<Outcome, ApiError> {
    match st.control.command(op).await {
        OpOutcome::Done => Ok(Outcome::new("done")),
        OpOutcome::Refused(r) => Err(refusal(r)),
        OpOutcome::Robot { command, result } => {
            robot_result(st, command, result).map(|()| Outcome::new("done"))
        }
        OpOutcome::Unavailable => Err(ApiError::Busy("the station is shutting down".into())),
    }
}

/// The core's refusal as the API answers it.
pub(super) fn refusal(r: Refusal) -> ApiError {
    ApiError::Refused { code: r.code.into(), reason: r.reason }
}

/// A request body as the audit log keeps it (JSON, the request's own field names).
fn json_detail<T: serde::Serialize>(b: &T) -> String {
    serde_json::to_string(b).unwrap_or_default()
}

/// Take the control lease.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TakeLease {
    /// Why (in the audit log and shown to others; 1–500 characters).
    #[schema(
        min_length = 1,
        max_length = 500,
        pattern = "^[^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*[^\\s\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069][^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*$"
    )]
    reason: String,
    /// An admin breaks another's lease.
    #[serde(default, rename = "break")]
    break_it: bool,
}

/// Who is calling: the token's name and role.
#[derive(Serialize, utoipa::ToSchema)]
pub struct Me {
    /// Token name (as the audit log and the lease show it).
    pub name: String,
    /// `viewer`, `operator` or `admin`.
    pub role: &'static str,
}

/// The caller's name and role, so a client can enable what the role allows (viewer).
#[utoipa::path(get, path = "/me", tag = "control",
    responses((status = 200, body = Me), (status = 401, body = ErrorBody)))]
async fn me(who: Caller) -> Result<Json<Me>, ApiError> {
    who.require(Role::Viewer)?;
    Ok(Json(Me { name: who.name.clone(), role: who.role.name() }))
}

/// Who holds the control lease (`null`: nobody).
#[utoipa::path(get, path = "/control/lease", tag = "control",
    responses((status = 200, body = Option<LeaseHolder>), (status = 401, body = ErrorBody)))]
async fn get_lease(State(st): State<AppState>, who: Caller) -> Result<Json<Option<LeaseHolder>>, ApiError> {
    who.require(Role::Viewer)?;
    Ok(Json(st.lease.get()))
}

/// Take the control lease (an admin may break another's).
#[utoipa::path(post, path = "/control/lease", tag = "control", request_body = TakeLease,
    responses((status = 200, body = LeaseHolder), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody), (status = 409, description = "held by another", body = ErrorBody),
        (status = 422, body = ErrorBody)))]
async fn take_lease(
    State(st): State<AppState>,
    who: Caller,
    ApiJson(b): ApiJson<TakeLease>,
) -> Result<Json<LeaseHolder>, ApiError> {
    let now = st.clock.now().as_secs_f64();
    audited(&st, &who, "take_lease", b.reason.clone(), async {
        who.require(Role::Operator)?;
        text("reason", &b.reason, "a reason", REASON_MAX_CHARS)?;
        let h = st.lease.take(&who, b.reason.clone(), now, b.break_it)?;
        Ok(h)
    })
    .await
}

/// Give the control lease back (the holder, or an admin).
#[utoipa::path(delete, path = "/control/lease", tag = "control",
    responses((status = 200, body = Outcome), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody), (status = 409, body = ErrorBody)))]
async fn release_lease(State(st): State<AppState>, who: Caller) -> Result<Json<Outcome>, ApiError> {
    audited(&st, &who, "release_lease", String::new(), async {
        who.require(Role::Operator)?;
        st.lease.release(&who)?;
        Ok(Outcome::new("released"))
    })
    .await
}

/// Emergency stop: any operator, lease or not. Latches until cleared.
#[utoipa::path(post, path = "/estop", tag = "control",
    responses((status = 200, body = Outcome), (status = 401, body = ErrorBody),
        (status = 403, body = ErrorBody), (status = 502, body = ErrorBody), (status = 503, body = ErrorBody)))]
async fn estop(State(st): State<AppState>, who: Caller) -> Result<Json<Outcome>, ApiError> {
    audited(&st, &who, "emergency_stop", String::new(), async {
        who.require(Role::Operator)?;
        // One EmergencyStop, through the core, which holds everything until it is cleared.
        through_core(&st, Operator::EmergencyStop).await
    })
    .await
}

/// Drive along the pipe.
#[derive(Deserialize, ToSchema, Debug, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Drive {
    /// m/min, positive into the pipe, |v| ≤ 5.
    #[schema(minimum = -5.0, maximum = 5.0)]
    velocity_m_min: f64,
    /// How long the drive lasts unless renewed, s (default 1, 0.1–10): another
    /// `POST /robot/drive`, or the WebSocket message `{"type": "hold"}`, renews it; without
    /// one the robot is stopped (`manual_drive_expired` on `/status` and in the events).
    #[schema(minimum = 0.1, maximum = 10.0)]
    hold_s: Option<f64>,
}

/// The longest hold of a motion by hand, s.
pub const HOLD_MAX_S: f64 = 10.0;
/// The shortest, s.
pub const HOLD_MIN_S: f64 = 0.1;
/// The hold when none is given, s.
pub const HOLD_DEFAULT_S: f64 = 1.0;

/// The caller's hold: `hold_s` checked, or the default.
pub(super) fn hold_of(who: &Caller, hold_s: Option<f64>) -> Result<Hold, ApiError> {
    let hold_s = within("hold_s", hold_s.unwrap_or(HOLD_DEFAULT_S), HOLD_MIN_S, HOLD_MAX_S)?;
    Ok(Hold { client: who.name.clone(), hold_s })
}

/// Drive at a signed speed (needs the lease; not while a mission runs).
#[utoipa::path(post, path = "/robot/drive", tag = "robot", request_body = Drive,
    responses((status = 200, body = Outcome), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 409, body = ErrorBody), (status = 422, body = ErrorBody), (status = 502, body = ErrorBody)))]
async fn drive(
    State(st): State<AppState>,
    who: Caller,
    ApiJson(b): ApiJson<Drive>,
) -> Result<Json<Outcome>, ApiError> {
    audited(&st, &who, "drive", json_detail(&b), async {
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
        let v = within("velocity_m_min", b.velocity_m_min, -MAX_SPEED_M_MIN, MAX_SPEED_M_MIN)?;
        let hold = hold_of(&who, b.hold_s)?;
        through_core(&st, Operator::Drive { velocity_m_s: v / 60.0, hold: Some(hold) }).await
    })
    .await
}

/// Controlled stop (needs the lease).
#[utoipa::path(post, path = "/robot/stop", tag = "robot",
    responses((status = 200, body = Outcome), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 409, body = ErrorBody), (status = 502, body = ErrorBody)))]
async fn stop(State(st): State<AppState>, who: Caller) -> Result<Json<Outcome>, ApiError> {
    audited(&st, &who, "stop", String::new(), async {
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
        through_core(&st, Operator::Stop).await
    })
    .await
}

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
#[utoipa::path(post, path = "/robot/preload", tag = "robot", request_body = Preload,
    responses((status = 200, body = Outcome), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 409, body = ErrorBody), (status = 422, body = ErrorBody), (status = 502, body = ErrorBody)))]
async fn preload(
    State(st): State<AppState>,
    who: Caller,
    ApiJson(b): ApiJson<Preload>,
) -> Result<Json<Outcome>, ApiError> {
    audited(&st, &who, "set_preload", json_detail(&b), async {
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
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
#[utoipa::path(post, path = "/robot/arm", tag = "robot", request_body = Arm,
    responses((status = 200, body = Outcome), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 409, body = ErrorBody), (status = 422, body = ErrorBody), (status = 502, body = ErrorBody)))]
async fn arm(
    State(st): State<AppState>,
    who: Caller,
    ApiJson(b): ApiJson<Arm>,
) -> Result<Json<Outcome>, ApiError> {
    audited(&st, &who, "set_arm", json_detail(&b), async {
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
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
#[utoipa::path(post, path = "/robot/jet", tag = "robot", request_body = Jet,
    responses((status = 200, body = Outcome), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 409, body = ErrorBody), (status = 422, body = ErrorBody), (status = 502, body = ErrorBody)))]
async fn jet(
    State(st): State<AppState>,
    who: Caller,
    ApiJson(b): ApiJson<Jet>,
) -> Result<Json<Outcome>, ApiError> {
    audited(&st, &who, "set_jet", json_detail(&b), async {
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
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
#[utoipa::path(post, path = "/winch", tag = "winch", request_body = Winch,
    responses((status = 200, body = Outcome), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 409, body = ErrorBody), (status = 422, body = ErrorBody)))]
async fn winch(
    State(st): State<AppState>,
    who: Caller,
    ApiJson(b): ApiJson<Winch>,
) -> Result<Json<Outcome>, ApiError> {
    audited(&st, &who, "winch_mode", json_detail(&b), async {
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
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
#[utoipa::path(post, path = "/robot/failsafes/clear", tag = "robot", request_body = ClearFailsafes,
    responses((status = 200, body = Outcome), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 409, body = ErrorBody), (status = 422, body = ErrorBody), (status = 502, body = ErrorBody)))]
async fn clear_failsafes(
    State(st): State<AppState>,
    who: Caller,
    ApiJson(b): ApiJson<ClearFailsafes>,
) -> Result<Json<Outcome>, ApiError> {
    audited(&st, &who, "clear_failsafe", json_detail(&b), async {
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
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

/// Clear one of the station's alarms by kind (needs the lease): the operator's decision.
#[utoipa::path(post, path = "/alarms/{kind}/clear", tag = "control", request_body = ClearAlarm,
    params(("kind" = String, Path, description = "alarm kind, as /status lists it (e.g. emergency_stop)")),
    responses((status = 200, body = Outcome), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 404, body = ErrorBody), (status = 409, body = ErrorBody), (status = 422, body = ErrorBody)))]
async fn clear_alarm(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(kind): ApiPath<String>,
    ApiJson(b): ApiJson<ClearAlarm>,
) -> Result<Json<Outcome>, ApiError> {
    let detail = serde_json::json!({ "kind": kind, "reason": b.reason }).to_string();
    audited(&st, &who, "clear_alarm", detail, async {
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
        let k: AlarmKind = serde_json::from_value(serde_json::Value::String(kind.clone()))
            .map_err(|_| ApiError::NotFound { what: format!("alarm kind '{kind}'") })?;
        text("reason", &b.reason, "a reason", REASON_MAX_CHARS)?;
        let active = st.control.snapshot.borrow().alarms.iter().any(|(a, _, _)| *a == k);
        if !active {
            return Err(ApiError::NotFound { what: format!("active alarm {kind}") });
        }
        through_core(&st, Operator::ClearAlarm(k, b.reason.clone())).await
    })
    .await
}

/// The control routes.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(me))
        .routes(routes!(get_lease, take_lease, release_lease))
        .routes(routes!(drive))
        .routes(routes!(stop))
        .routes(routes!(preload))
        .routes(routes!(arm))
        .routes(routes!(jet))
        .routes(routes!(winch))
        .routes(routes!(clear_failsafes))
        .routes(routes!(clear_alarm))
}

/// The emergency stop, apart: it is never rate-limited.
pub fn estop_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(estop))
}
