//! Direct control: the lease, the emergency stop, drive and stop by hand (the robot's other
//! commands, the winch and the clears are in [`super::robot`]). Motion needs the lease; an
//! emergency stop is accepted from any operator. Every command, accepted or refused, is in
//! the audit log with the token's name; bad input is refused with 422 and nothing reaches the
//! robot.

/// The robot's limits, as the API checks them (one definition: `domain::limits`).
pub use domain::limits::{ARM_RPM, COMPRESSION_MM, JET_BAR, MAX_SPEED_M_MIN, NORMAL_FORCE_N};

use super::answer::{
    BODY, CONFLICT, FORBIDDEN, Fails, LEASE, OPERATOR, ROBOT, Reply, SERVED, UNAUTHORIZED, VIEWER,
};
use super::auth::{Caller, Role};
use super::error::ApiJson;
use super::handlers::{REASON_MAX_CHARS, audited, json_detail, text, through_core, within};
use super::{ApiError, AppState, Outcome};
use crate::control::{Hold, Operator};
use crate::views::LeaseJson;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// Manual winch line speed limit, m/min (paying out is positive).
pub const WINCH_SPEED_M_MIN: f64 = 10.0;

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
#[utoipa::path(get, path = "/me", tag = "control")]
async fn me(who: Caller) -> Result<Reply<Me>, Fails<VIEWER>> {
    who.require(Role::Viewer)?;
    Ok(Reply(Me { name: who.name.clone(), role: who.role.name() }))
}

/// Who holds the control lease (`null`: nobody).
#[utoipa::path(get, path = "/control/lease", tag = "control")]
async fn get_lease(
    State(st): State<AppState>,
    who: Caller,
) -> Result<Reply<Option<LeaseJson>>, Fails<VIEWER>> {
    who.require(Role::Viewer)?;
    Ok(Reply(st.lease.get().as_ref().map(LeaseJson::from)))
}

/// Take the control lease (an admin may break another's).
#[utoipa::path(post, path = "/control/lease", tag = "control", request_body = TakeLease)]
async fn take_lease(
    State(st): State<AppState>,
    who: super::auth::Operator,
    ApiJson(b): ApiJson<TakeLease>,
) -> Result<Reply<LeaseJson>, Fails<{ OPERATOR | CONFLICT | BODY }>> {
    let now = st.clock.now().as_secs_f64();
    audited(&st, &who, "take_lease", b.reason.clone(), async {
        text("reason", &b.reason, "a reason", REASON_MAX_CHARS)?;
        let h = st.lease.take(&who, b.reason.clone(), now, b.break_it)?;
        Ok(LeaseJson::from(&h))
    })
    .await
}

/// Give the control lease back (the holder, or an admin).
#[utoipa::path(delete, path = "/control/lease", tag = "control")]
async fn release_lease(
    State(st): State<AppState>,
    who: super::auth::Operator,
) -> Result<Reply<Outcome>, Fails<{ OPERATOR | CONFLICT }>> {
    audited(&st, &who, "release_lease", String::new(), async {
        st.lease.release(&who)?;
        Ok(Outcome::new("released"))
    })
    .await
}

/// Emergency stop: any operator, lease or not. Latches until cleared.
#[utoipa::path(post, path = "/estop", tag = "control")]
async fn estop(
    State(st): State<AppState>,
    who: super::auth::Operator,
) -> Result<Reply<Outcome>, Fails<{ SERVED | UNAUTHORIZED | FORBIDDEN | ROBOT }>> {
    audited(&st, &who, "emergency_stop", String::new(), async {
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
#[utoipa::path(post, path = "/robot/drive", tag = "robot", request_body = Drive)]
async fn drive(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
    ApiJson(b): ApiJson<Drive>,
) -> Result<Reply<Outcome>, Fails<{ LEASE | BODY | ROBOT }>> {
    audited(&st, &who, "drive", json_detail(&b), async {
        let v = within("velocity_m_min", b.velocity_m_min, -MAX_SPEED_M_MIN, MAX_SPEED_M_MIN)?;
        let hold = hold_of(&who, b.hold_s)?;
        through_core(&st, Operator::Drive { velocity_m_s: v / 60.0, hold: Some(hold) }).await
    })
    .await
}

/// Controlled stop (needs the lease).
#[utoipa::path(post, path = "/robot/stop", tag = "robot")]
async fn stop(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
) -> Result<Reply<Outcome>, Fails<{ LEASE | ROBOT }>> {
    audited(&st, &who, "stop", String::new(), async { through_core(&st, Operator::Stop).await }).await
}

/// The control routes.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(me))
        .routes(routes!(get_lease, take_lease, release_lease))
        .routes(routes!(drive))
        .routes(routes!(stop))
}

/// The emergency stop, apart: it is never rate-limited.
pub fn estop_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(estop))
}
