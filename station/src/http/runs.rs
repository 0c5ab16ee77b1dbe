//! Runs: pause, resume, abort; list runs, their 1 Hz history and recordings, and download a
//! recording; the event and audit logs; the traction calculator of `robot-stub analyze`.

use super::answer::{Download, Fails, INPUT, INTERNAL, LEASE, NOT_FOUND, ROBOT, Reply, STORE, VIEWER};
use super::auth::{Caller, Role};
use super::error::{ApiPath, ApiQuery};
use super::handlers::within;
use super::{ApiError, AppState, Outcome, internal, store};
use crate::control::Operator;
use crate::ids::{RecordingId, RunId};
use crate::store::{AuditRow, RecordingRow, SummaryRow};
use crate::views::{EventJson, MissionJson, RunJson};
use axum::extract::State;
use axum::response::IntoResponse;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The run must be the one in progress.
fn current(st: &AppState, id: RunId) -> Result<(), ApiError> {
    match *st.control.run.borrow() {
        Some(r) if r == id => Ok(()),
        Some(r) => Err(ApiError::Busy(format!("run {id} is not in progress (run {r} is)"))),
        None => Err(ApiError::Busy(format!("run {id} is not in progress (none is)"))),
    }
}

/// What an operator does to the run in progress.
#[derive(Debug, Clone, Copy)]
enum RunAction {
    Pause,
    Resume,
    Abort,
}

impl RunAction {
    /// As the audit log and the answer name it.
    fn name(self) -> &'static str {
        match self {
            RunAction::Pause => "pause",
            RunAction::Resume => "resume",
            RunAction::Abort => "abort",
        }
    }

    fn operator(self) -> Operator {
        match self {
            RunAction::Pause => Operator::Pause,
            RunAction::Resume => Operator::Resume,
            RunAction::Abort => Operator::Abort,
        }
    }
}

async fn run_op(
    st: AppState,
    who: super::auth::LeaseHolder,
    id: RunId,
    action: RunAction,
) -> Result<Reply<Outcome>, Fails<{ LEASE | INPUT | ROBOT }>> {
    let detail = serde_json::json!({ "run_id": id }).to_string();
    super::handlers::audited(&st, &who, action.name(), detail, async {
        current(&st, id)?;
        // The control core decides (not running, not paused, an alarm that holds the robot).
        super::handlers::through_core(&st, action.operator()).await?;
        Ok(Outcome { result: action.name().into() })
    })
    .await
}

/// Pause the run in progress (the robot stops; needs the lease).
#[utoipa::path(post, path = "/runs/{id}/pause", tag = "runs", params(("id" = i64, Path)))]
async fn pause(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
    ApiPath(id): ApiPath<RunId>,
) -> Result<Reply<Outcome>, Fails<{ LEASE | INPUT | ROBOT }>> {
    run_op(st, who, id, RunAction::Pause).await
}

/// Resume a paused run (needs the lease; refused by the control core while an alarm blocks it).
#[utoipa::path(post, path = "/runs/{id}/resume", tag = "runs", params(("id" = i64, Path)))]
async fn resume(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
    ApiPath(id): ApiPath<RunId>,
) -> Result<Reply<Outcome>, Fails<{ LEASE | INPUT | ROBOT }>> {
    run_op(st, who, id, RunAction::Resume).await
}

/// Abort the run in progress: stop and hold (needs the lease).
#[utoipa::path(post, path = "/runs/{id}/abort", tag = "runs", params(("id" = i64, Path)))]
async fn abort(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
    ApiPath(id): ApiPath<RunId>,
) -> Result<Reply<Outcome>, Fails<{ LEASE | INPUT | ROBOT }>> {
    run_op(st, who, id, RunAction::Abort).await
}

/// Every run, newest first.
#[utoipa::path(get, path = "/runs", tag = "runs")]
async fn runs(
    State(st): State<AppState>,
    who: Caller,
) -> Result<Reply<Vec<RunJson>>, Fails<{ VIEWER | STORE }>> {
    who.require(Role::Viewer)?;
    Ok(Reply(store(&st)?.runs().await.map_err(internal)?.iter().map(RunJson::from).collect()))
}

/// A run, with its live progress while it is the one in progress.
#[derive(Serialize, ToSchema)]
pub struct RunDetail {
    /// The stored run.
    run: RunJson,
    /// Step, state, ETA (only for the run in progress).
    progress: Option<MissionJson>,
    /// The job it was started under (`null`: none).
    job: Option<crate::views::JobJson>,
}

/// One run: its stored state and, while in progress, its progress and ETA.
#[utoipa::path(get, path = "/runs/{id}", tag = "runs", params(("id" = i64, Path)))]
async fn run(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<RunId>,
) -> Result<Reply<RunDetail>, Fails<{ VIEWER | INPUT | NOT_FOUND | STORE }>> {
    who.require(Role::Viewer)?;
    let r = store(&st)?
        .run(id)
        .await
        .map_err(internal)?
        .ok_or(ApiError::NotFound { what: format!("run {id}") })?;
    let live = *st.control.run.borrow() == Some(id);
    let progress =
        if live { st.control.snapshot.borrow().mission.as_ref().map(MissionJson::from) } else { None };
    let job = super::job::job_of(store(&st)?.run_job(id).await.map_err(internal)?);
    Ok(Reply(RunDetail { run: RunJson::from(&r), progress, job }))
}

/// A run's 1 Hz summary (chainage, speed, traction, load, margin, slip, attitude).
#[utoipa::path(get, path = "/runs/{id}/history", tag = "runs", params(("id" = i64, Path)))]
async fn history(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<RunId>,
) -> Result<Reply<Vec<SummaryRow>>, Fails<{ VIEWER | INPUT | NOT_FOUND | STORE }>> {
    who.require(Role::Viewer)?;
    let db = store(&st)?;
    db.run(id).await.map_err(internal)?.ok_or(ApiError::NotFound { what: format!("run {id}") })?;
    Ok(Reply(db.history(id).await.map_err(internal)?))
}

/// A run's MCAP recordings.
#[utoipa::path(get, path = "/runs/{id}/recordings", tag = "runs", params(("id" = i64, Path)))]
async fn recordings(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<RunId>,
) -> Result<Reply<Vec<RecordingRow>>, Fails<{ VIEWER | INPUT | NOT_FOUND | STORE }>> {
    who.require(Role::Viewer)?;
    let db = store(&st)?;
    db.run(id).await.map_err(internal)?.ok_or(ApiError::NotFound { what: format!("run {id}") })?;
    Ok(Reply(db.recordings(id).await.map_err(internal)?))
}

/// Download one MCAP recording (streamed). A file still open reads up to its last flush.
#[utoipa::path(get, path = "/recordings/{id}", tag = "runs", params(("id" = i64, Path)))]
async fn download(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<RecordingId>,
) -> Result<Download, Fails<{ VIEWER | INPUT | NOT_FOUND | STORE }>> {
    who.require(Role::Viewer)?;
    let r = store(&st)?
        .recording(id)
        .await
        .map_err(internal)?
        .ok_or(ApiError::NotFound { what: format!("recording {id}") })?;
    // Only paths the station itself recorded are ever opened.
    let file = tokio::fs::File::open(&r.path)
        .await
        .map_err(|_| ApiError::NotFound { what: format!("recording {id}'s file") })?;
    let len = file.metadata().await.map_err(internal)?.len();
    let name = std::path::Path::new(&r.path)
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("recording.mcap")
        .to_owned();
    let body = axum::body::Body::from_stream(tokio_util::io::ReaderStream::new(file));
    Ok(Download(
        (
            [
                (axum::http::header::CONTENT_TYPE, "application/octet-stream".to_owned()),
                (axum::http::header::CONTENT_LENGTH, len.to_string()),
                (axum::http::header::CONTENT_DISPOSITION, format!("attachment; filename=\"{name}\"")),
            ],
            body,
        )
            .into_response(),
    ))
}

/// A time range (UNIX ms) and a lowest severity.
#[derive(Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct EventQuery {
    /// From, UNIX ms (default: the beginning).
    from_ms: Option<i64>,
    /// To, UNIX ms (default: now).
    to_ms: Option<i64>,
    /// Lowest severity: info (default), warning, error or critical.
    #[param(pattern = "^(info|warning|error|critical)$")]
    severity: Option<String>,
    /// Only this run's events (those logged while it was in progress).
    run_id: Option<i64>,
}

fn range(from: Option<i64>, to: Option<i64>) -> Result<(i64, i64), ApiError> {
    let (from, to) = (from.unwrap_or(0), to.unwrap_or(i64::MAX));
    if from > to {
        return Err(ApiError::OutOfRange {
            field: "from_ms".into(),
            value: from as f64,
            min: 0.0,
            max: to as f64,
        });
    }
    Ok((from, to))
}

/// Alarms and robot events, oldest first.
#[utoipa::path(get, path = "/events", tag = "logs", params(EventQuery))]
async fn events(
    State(st): State<AppState>,
    who: Caller,
    ApiQuery(q): ApiQuery<EventQuery>,
) -> Result<Reply<Vec<EventJson>>, Fails<{ VIEWER | INPUT | STORE }>> {
    who.require(Role::Viewer)?;
    let sev = q.severity.unwrap_or_else(|| "info".into());
    if !["info", "warning", "error", "critical"].contains(&sev.as_str()) {
        return Err(ApiError::BadValue {
            field: "severity".into(),
            expected: "info, warning, error or critical".into(),
        }
        .into());
    }
    let (from, to) = range(q.from_ms, q.to_ms)?;
    let levels = ["info", "warning", "error", "critical"];
    let least = levels.iter().position(|l| *l == sev).unwrap_or(0);
    let rows = match q.run_id {
        Some(run) => store(&st)?
            .run_events(RunId(run))
            .await
            .map_err(internal)?
            .into_iter()
            .filter(|e| e.at_ms >= from && e.at_ms < to)
            .filter(|e| levels.iter().position(|l| *l == e.severity).unwrap_or(0) >= least)
            .collect(),
        None => store(&st)?.events(from, to, &sev).await.map_err(internal)?,
    };
    Ok(Reply(rows.iter().map(EventJson::from).collect()))
}

/// A time range (UNIX ms).
#[derive(Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct AuditQuery {
    /// From, UNIX ms (default: the beginning).
    from_ms: Option<i64>,
    /// To, UNIX ms (default: now).
    to_ms: Option<i64>,
}

/// Every command, accepted or refused, with the token's name.
#[utoipa::path(get, path = "/audit", tag = "logs", params(AuditQuery))]
async fn audit(
    State(st): State<AppState>,
    who: Caller,
    ApiQuery(q): ApiQuery<AuditQuery>,
) -> Result<Reply<Vec<AuditRow>>, Fails<{ VIEWER | INPUT | STORE }>> {
    who.require(Role::Viewer)?;
    let (from, to) = range(q.from_ms, q.to_ms)?;
    Ok(Reply(store(&st)?.audit(from, to).await.map_err(internal)?))
}

/// The inputs of `robot-stub analyze`, in its units.
#[derive(Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct AnalysisQuery {
    /// Pipe inner diameter, mm (1200–1400; default 1400).
    #[param(minimum = 1200.0, maximum = 1400.0)]
    diameter_mm: Option<f64>,
    /// Spring compression, mm (0–60; default 31.219).
    #[param(minimum = 0.0, maximum = 60.0)]
    compression_mm: Option<f64>,
    /// Roll, degrees (−180…180; default 0).
    #[param(minimum = -180.0, maximum = 180.0)]
    roll_deg: Option<f64>,
    /// Slope, degrees (−45…45; default 0).
    #[param(minimum = -45.0, maximum = 45.0)]
    slope_deg: Option<f64>,
    /// Tether paid out, m (0–1600; default 0).
    #[param(minimum = 0.0, maximum = 1600.0)]
    tether_m: Option<f64>,
    /// Wheel–wall adhesion μ (0.05–1.5; default the model's).
    #[param(minimum = 0.05, maximum = 1.5)]
    mu: Option<f64>,
    /// A diameter step ahead, mm (0–100).
    #[param(minimum = 0.0, maximum = 100.0)]
    step_mm: Option<f64>,
}

/// The traction and tether calculator: same inputs and keys as `robot-stub analyze --json`.
#[utoipa::path(get, path = "/analysis", tag = "logs", params(AnalysisQuery))]
async fn analysis(
    who: Caller,
    ApiQuery(q): ApiQuery<AnalysisQuery>,
) -> Result<Reply<serde_json::Value>, Fails<{ VIEWER | INPUT | INTERNAL }>> {
    who.require(Role::Viewer)?;
    let mut p = domain::model::Params::default();
    if let Some(mu) = q.mu {
        p.mu = within("mu", mu, 0.05, 1.5)?;
    }
    let d = q.diameter_mm.unwrap_or(1400.0);
    let dx = q.compression_mm.unwrap_or(31.219);
    let inputs = domain::model::Inputs {
        diameter_m: within("diameter_mm", d, p.d_min_m * 1e3, p.d_max_m * 1e3)? * 1e-3,
        compression_m: within("compression_mm", dx, 0.0, p.dx_max_m * 1e3)? * 1e-3,
        roll_rad: within("roll_deg", q.roll_deg.unwrap_or(0.0), -180.0, 180.0)?.to_radians(),
        slope_rad: within("slope_deg", q.slope_deg.unwrap_or(0.0), -45.0, 45.0)?.to_radians(),
        tether_m: within("tether_m", q.tether_m.unwrap_or(0.0), 0.0, 1600.0)?,
        step_m: q.step_mm.map(|h| within("step_mm", h, 0.0, 100.0)).transpose()?.map(|h| h * 1e-3),
    };
    let a = p
        .analyze(&inputs)
        .map_err(|e| ApiError::BadValue { field: "geometry".into(), expected: e.to_string() })?;
    Ok(Reply(serde_json::to_value(a).map_err(internal)?))
}

/// The run, log and analysis routes.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(runs))
        .routes(routes!(run))
        .routes(routes!(pause))
        .routes(routes!(resume))
        .routes(routes!(abort))
        .routes(routes!(history))
        .routes(routes!(recordings))
        .routes(routes!(download))
        .routes(routes!(events))
        .routes(routes!(audit))
        .routes(routes!(analysis))
}
