//! A run's report as data: its cleaning passes (`GET /runs/{id}/passes`), and the CSV of its
//! passes and observations (`GET /runs/{id}/report.csv`). The report page builds on these.

use super::answer::{CsvFile, Fails, INPUT, NOT_FOUND, Reply, STORE, VIEWER};
use super::auth::{Caller, Role};
use super::error::ApiPath;
use super::{ApiError, AppState, internal, store};
use crate::ids::RunId;
use crate::views::report::{PassJson, Second, csv, passes};
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

async fn run_passes(st: &AppState, id: RunId) -> Result<Vec<PassJson>, ApiError> {
    let db = store(st)?;
    db.run(id).await.map_err(internal)?.ok_or(ApiError::NotFound { what: format!("run {id}") })?;
    let history = db.history(id).await.map_err(internal)?;
    let seconds: Vec<Second> = history
        .iter()
        .map(|h| Second {
            at_ms: h.at_ms,
            chainage_m: h.chainage_m,
            speed_m_min: h.speed_m_min,
            arm_rpm: h.arm_rpm,
            jet_pressure_bar: h.jet_pressure_bar,
        })
        .collect();
    Ok(passes(&seconds))
}

/// A run's cleaning passes: where the arm turned and the jet was open, one per direction,
/// with the mean speed, arm speed and pressure.
#[utoipa::path(get, path = "/runs/{id}/passes", tag = "runs", params(("id" = i64, Path)))]
async fn get_passes(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<RunId>,
) -> Result<Reply<Vec<PassJson>>, Fails<{ VIEWER | INPUT | NOT_FOUND | STORE }>> {
    who.require(Role::Viewer)?;
    Ok(Reply(run_passes(&st, id).await?))
}

/// A run's passes and observations as one CSV (`section` is `pass` or `observation`).
#[utoipa::path(get, path = "/runs/{id}/report.csv", tag = "runs", params(("id" = i64, Path)))]
async fn report_csv(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<RunId>,
) -> Result<CsvFile, Fails<{ VIEWER | INPUT | NOT_FOUND | STORE }>> {
    who.require(Role::Viewer)?;
    let p = run_passes(&st, id).await?;
    let o = super::observations::observations(&st, id).await?;
    let job = super::job::job_of(store(&st)?.run_job(id).await.map_err(internal)?);
    let text = csv(id.0, job.as_ref(), &p, &o).map_err(internal)?;
    Ok(CsvFile(
        (
            [
                (header::CONTENT_TYPE, "text/csv; charset=utf-8".to_owned()),
                (header::CONTENT_DISPOSITION, format!("attachment; filename=\"run-{id}-report.csv\"")),
            ],
            text,
        )
            .into_response(),
    ))
}

/// The report's data routes.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(get_passes)).routes(routes!(report_csv))
}
