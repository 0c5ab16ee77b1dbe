//! Direct control: the lease, the emergency stop, drive and stop. Motion needs the lease;
//! an emergency stop is accepted from any operator. Every command, accepted or refused, is in
//! the audit log with the token's name; bad input is refused with 422 and nothing reaches the
//! robot.

use super::auth::{Caller, LeaseHolder, Role};
use super::{ApiError, AppState};
use crate::commands::CommandResult;
use crate::store::{AuditRow, Record};
use axum::extract::State;
use axum::routing::{get, post};
use axum::{Json, Router};
use protocol::Command;
use serde::Deserialize;
use serde_json::{Value, json};

/// Speed limit of the robot, m/min.
pub const MAX_SPEED_M_MIN: f64 = 5.0;

fn audit(st: &AppState, who: &str, action: &str, detail: String, result: &str) {
    if let Some(store) = &st.store {
        let at_ms = st.epoch_ms + (st.clock.now().0 / 1000) as i64;
        store.record(Record::Audit(AuditRow {
            at_ms,
            who: who.into(),
            action: action.into(),
            detail,
            result: result.into(),
        }));
    }
}

/// Audit a finished request's outcome.
pub(super) fn audit_result(
    st: &AppState,
    who: &Caller,
    action: &str,
    detail: String,
    r: &Result<Value, ApiError>,
) {
    let outcome = match r {
        Ok(_) => "accepted".to_string(),
        Err(e) => format!("refused: {e}"),
    };
    audit(st, &who.name, action, detail, &outcome);
}

/// Run `f`'s checks and command, auditing the outcome either way.
async fn audited(
    st: &AppState,
    who: &Caller,
    action: &str,
    detail: String,
    f: impl std::future::Future<Output = Result<Value, ApiError>>,
) -> Result<Json<Value>, ApiError> {
    let r = f.await;
    audit_result(st, who, action, detail, &r);
    r.map(Json)
}

async fn robot(st: &AppState, c: Command) -> Result<Value, ApiError> {
    match st.link.command(c).await {
        CommandResult::Done => Ok(json!({ "result": "done" })),
        other => Err(ApiError::Robot(format!("{other:?}"))),
    }
}

#[derive(Deserialize)]
struct TakeLease {
    reason: String,
    #[serde(default, rename = "break")]
    break_it: bool,
}

async fn get_lease(State(st): State<AppState>, who: Caller) -> Result<Json<Option<LeaseHolder>>, ApiError> {
    who.require(Role::Viewer)?;
    Ok(Json(st.lease.get()))
}

async fn take_lease(
    State(st): State<AppState>,
    who: Caller,
    Json(b): Json<TakeLease>,
) -> Result<Json<Value>, ApiError> {
    let now = st.clock.now().as_secs_f64();
    audited(&st, &who, "take_lease", b.reason.clone(), async {
        who.require(Role::Operator)?;
        let h = st.lease.take(&who, b.reason.clone(), now, b.break_it)?;
        Ok(serde_json::to_value(h).expect("JSON"))
    })
    .await
}

async fn release_lease(State(st): State<AppState>, who: Caller) -> Result<Json<Value>, ApiError> {
    audited(&st, &who, "release_lease", String::new(), async {
        who.require(Role::Operator)?;
        st.lease.release(&who)?;
        Ok(json!({ "holder": null }))
    })
    .await
}

async fn estop(State(st): State<AppState>, who: Caller) -> Result<Json<Value>, ApiError> {
    audited(&st, &who, "emergency_stop", String::new(), async {
        who.require(Role::Operator)?;
        // Straight to the robot, and to the core so it holds everything until cleared.
        st.control.operator(crate::control::Operator::EmergencyStop).await;
        robot(&st, Command::EmergencyStop).await
    })
    .await
}

#[derive(Deserialize, Debug)]
struct Drive {
    velocity_m_min: f64,
}

async fn drive(
    State(st): State<AppState>,
    who: Caller,
    Json(b): Json<Drive>,
) -> Result<Json<Value>, ApiError> {
    audited(&st, &who, "drive", format!("{b:?}"), async {
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
        let v = b.velocity_m_min;
        if !v.is_finite() || v.abs() > MAX_SPEED_M_MIN {
            return Err(ApiError::OutOfRange {
                field: "velocity_m_min".into(),
                value: v,
                min: -MAX_SPEED_M_MIN,
                max: MAX_SPEED_M_MIN,
            });
        }
        robot(&st, Command::Drive { velocity_m_s: (v / 60.0) as f32 }).await
    })
    .await
}

async fn stop(State(st): State<AppState>, who: Caller) -> Result<Json<Value>, ApiError> {
    audited(&st, &who, "stop", String::new(), async {
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
        robot(&st, Command::Stop).await
    })
    .await
}

/// The control routes.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/control/lease", get(get_lease).post(take_lease).delete(release_lease))
        .route("/estop", post(estop))
        .route("/robot/drive", post(drive))
        .route("/robot/stop", post(stop))
}
