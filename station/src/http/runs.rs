//! Missions and runs: start a mission (validated against the robot's limits and the planned
//! profile), pause, resume, abort; list runs, their 1 Hz history and recordings; the event
//! and audit logs; the traction calculator of `robot-stub analyze`.

use super::auth::{Caller, Role};
use super::{ApiError, AppState};
use crate::control::Operator;
use crate::control::mission::Step;
use axum::extract::{Path, Query, State};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{Value, json};

/// A mission step as the API spells it (units in the names).
#[derive(Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ApiStep {
    /// Drive to a chainage.
    Advance {
        /// m.
        to_m: f64,
        /// m/min.
        speed_m_min: f64,
    },
    /// Clean a section.
    Clean {
        /// m.
        from_m: f64,
        /// m.
        to_m: f64,
        /// m/min.
        speed_m_min: f64,
        /// rpm, 10–30.
        arm_rpm: f64,
        /// bar, 0–200.
        jet_pressure_bar: f64,
    },
    /// Wait.
    Hold {
        /// s.
        secs: f64,
    },
    /// Reverse to the entrance.
    Return {
        /// m/min.
        speed_m_min: f64,
    },
}

fn within(field: String, value: f64, min: f64, max: f64) -> Result<f64, ApiError> {
    if value.is_finite() && value >= min && value <= max {
        Ok(value)
    } else {
        Err(ApiError::OutOfRange { field, value, min, max })
    }
}

/// Check the steps against the robot's limits and the planned profile's length; convert.
pub fn validate(steps: &[ApiStep], length_m: f64) -> Result<Vec<Step>, ApiError> {
    if steps.is_empty() {
        return Err(ApiError::OutOfRange { field: "steps".into(), value: 0.0, min: 1.0, max: 1000.0 });
    }
    let max_v = super::control::MAX_SPEED_M_MIN;
    steps
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let f = |name: &str| format!("steps[{i}].{name}");
            Ok(match *s {
                ApiStep::Advance { to_m, speed_m_min } => Step::Advance {
                    to_m: within(f("to_m"), to_m, 0.0, length_m)?,
                    speed_m_s: within(f("speed_m_min"), speed_m_min, 0.1, max_v)? / 60.0,
                },
                ApiStep::Clean { from_m, to_m, speed_m_min, arm_rpm, jet_pressure_bar } => Step::Clean {
                    from_m: within(f("from_m"), from_m, 0.0, length_m)?,
                    to_m: within(f("to_m"), to_m, from_m, length_m)?,
                    speed_m_s: within(f("speed_m_min"), speed_m_min, 0.1, max_v)? / 60.0,
                    arm_rpm: within(f("arm_rpm"), arm_rpm, 10.0, 30.0)?,
                    jet_pa: within(f("jet_pressure_bar"), jet_pressure_bar, 0.0, 200.0)? * 1e5,
                },
                ApiStep::Hold { secs } => Step::Hold { secs: within(f("secs"), secs, 0.0, 86_400.0)? },
                ApiStep::Return { speed_m_min } => {
                    Step::Return { speed_m_s: within(f("speed_m_min"), speed_m_min, 0.1, max_v)? / 60.0 }
                }
            })
        })
        .collect()
}

#[derive(Deserialize)]
struct StartMission {
    steps: Vec<ApiStep>,
}

async fn start_mission(
    State(st): State<AppState>,
    who: Caller,
    Json(b): Json<StartMission>,
) -> Result<Json<Value>, ApiError> {
    let detail = format!("{:?}", b.steps);
    let r = async {
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
        let steps = validate(&b.steps, st.planned_length_m)?;
        st.control.operator(Operator::StartMission(steps)).await;
        Ok(json!({ "result": "started" }))
    }
    .await;
    super::control::audit_result(&st, &who, "start_mission", detail, &r);
    r.map(Json)
}

async fn run_op(
    st: AppState,
    who: Caller,
    action: &'static str,
    op: Operator,
) -> Result<Json<Value>, ApiError> {
    let r = async {
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
        st.control.operator(op).await;
        Ok(json!({ "result": action }))
    }
    .await;
    super::control::audit_result(&st, &who, action, String::new(), &r);
    r.map(Json)
}

async fn pause(
    State(st): State<AppState>,
    who: Caller,
    Path(_id): Path<i64>,
) -> Result<Json<Value>, ApiError> {
    run_op(st, who, "pause", Operator::Pause).await
}
async fn resume(
    State(st): State<AppState>,
    who: Caller,
    Path(_id): Path<i64>,
) -> Result<Json<Value>, ApiError> {
    run_op(st, who, "resume", Operator::Resume).await
}
async fn abort(
    State(st): State<AppState>,
    who: Caller,
    Path(_id): Path<i64>,
) -> Result<Json<Value>, ApiError> {
    run_op(st, who, "abort", Operator::Abort).await
}

fn store(st: &AppState) -> Result<&crate::store::Store, ApiError> {
    st.store.as_ref().ok_or_else(|| ApiError::Internal("no store".into()))
}

fn internal(e: impl std::fmt::Display) -> ApiError {
    ApiError::Internal(e.to_string())
}

async fn runs(State(st): State<AppState>, who: Caller) -> Result<Json<Value>, ApiError> {
    who.require(Role::Viewer)?;
    Ok(Json(json!(store(&st)?.runs().await.map_err(internal)?)))
}

async fn run(State(st): State<AppState>, who: Caller, Path(id): Path<i64>) -> Result<Json<Value>, ApiError> {
    who.require(Role::Viewer)?;
    let r = store(&st)?
        .run(id)
        .await
        .map_err(internal)?
        .ok_or(ApiError::NotFound { what: format!("run {id}") })?;
    let snap = st.control.snapshot.borrow().clone();
    Ok(Json(json!({ "run": r, "progress": snap.mission })))
}

async fn history(
    State(st): State<AppState>,
    who: Caller,
    Path(id): Path<i64>,
) -> Result<Json<Value>, ApiError> {
    who.require(Role::Viewer)?;
    Ok(Json(json!(store(&st)?.history(id).await.map_err(internal)?)))
}

async fn recordings(
    State(st): State<AppState>,
    who: Caller,
    Path(id): Path<i64>,
) -> Result<Json<Value>, ApiError> {
    who.require(Role::Viewer)?;
    Ok(Json(json!(store(&st)?.recordings(id).await.map_err(internal)?)))
}

#[derive(Deserialize)]
struct Range {
    from_ms: Option<i64>,
    to_ms: Option<i64>,
    severity: Option<String>,
}

async fn events(
    State(st): State<AppState>,
    who: Caller,
    Query(q): Query<Range>,
) -> Result<Json<Value>, ApiError> {
    who.require(Role::Viewer)?;
    let sev = q.severity.unwrap_or_else(|| "info".into());
    if !["info", "warning", "error", "critical"].contains(&sev.as_str()) {
        return Err(ApiError::BadValue {
            field: "severity".into(),
            expected: "info, warning, error or critical".into(),
        });
    }
    let rows = store(&st)?
        .events(q.from_ms.unwrap_or(0), q.to_ms.unwrap_or(i64::MAX), &sev)
        .await
        .map_err(internal)?;
    Ok(Json(json!(rows)))
}

async fn audit(
    State(st): State<AppState>,
    who: Caller,
    Query(q): Query<Range>,
) -> Result<Json<Value>, ApiError> {
    who.require(Role::Viewer)?;
    let rows =
        store(&st)?.audit(q.from_ms.unwrap_or(0), q.to_ms.unwrap_or(i64::MAX)).await.map_err(internal)?;
    Ok(Json(json!(rows)))
}

#[derive(Deserialize)]
struct AnalysisQuery {
    diameter_mm: Option<f64>,
    compression_mm: Option<f64>,
    roll_deg: Option<f64>,
    slope_deg: Option<f64>,
    tether_m: Option<f64>,
    mu: Option<f64>,
    step_mm: Option<f64>,
}

async fn analysis(who: Caller, Query(q): Query<AnalysisQuery>) -> Result<Json<Value>, ApiError> {
    who.require(Role::Viewer)?;
    let mut p = robot_stub::model::Params::default();
    if let Some(mu) = q.mu {
        p.mu = within("mu".into(), mu, 0.05, 1.5)?;
    }
    let d = q.diameter_mm.unwrap_or(1400.0);
    let dx = q.compression_mm.unwrap_or(31.219);
    let inputs = robot_stub::model::Inputs {
        diameter_m: within("diameter_mm".into(), d, p.d_min_m * 1e3, p.d_max_m * 1e3)? * 1e-3,
        compression_m: within("compression_mm".into(), dx, 0.0, p.dx_max_m * 1e3)? * 1e-3,
        roll_rad: within("roll_deg".into(), q.roll_deg.unwrap_or(0.0), -180.0, 180.0)?.to_radians(),
        slope_rad: within("slope_deg".into(), q.slope_deg.unwrap_or(0.0), -45.0, 45.0)?.to_radians(),
        tether_m: within("tether_m".into(), q.tether_m.unwrap_or(0.0), 0.0, 1600.0)?,
        step_m: q.step_mm.map(|h| within("step_mm".into(), h, 0.0, 100.0)).transpose()?.map(|h| h * 1e-3),
    };
    let a = p
        .analyze(&inputs)
        .map_err(|e| ApiError::BadValue { field: "geometry".into(), expected: e.to_string() })?;
    Ok(Json(json!(a)))
}

/// The mission, run, log and analysis routes.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/missions/start", post(start_mission))
        .route("/runs", get(runs))
        .route("/runs/{id}", get(run))
        .route("/runs/{id}/pause", post(pause))
        .route("/runs/{id}/resume", post(resume))
        .route("/runs/{id}/abort", post(abort))
        .route("/runs/{id}/history", get(history))
        .route("/runs/{id}/recordings", get(recordings))
        .route("/events", get(events))
        .route("/audit", get(audit))
        .route("/analysis", get(analysis))
}
