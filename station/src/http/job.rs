//! The station's current job (`GET`/`PUT /job`): entered once per job by an operator, carried
//! by every run started under it (`GET /runs/{id}` gives a run's), and in its report.

use super::answer::{BODY, Fails, OPERATOR, Reply, STORE, VIEWER};
use super::auth::{Caller, Role};
use super::error::ApiJson;
use super::handlers::{REASON_MAX_CHARS, audited, text};
use super::{ApiError, AppState, internal, store, store_for_writes};
use crate::store::Record;
use crate::views::JobJson;
use axum::extract::State;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// A stored job's JSON as the API serves it (none for one this station cannot read).
pub(super) fn job_of(json: Option<String>) -> Option<JobJson> {
    json.and_then(|j| serde_json::from_str(&j).ok())
}

/// The station's current job (`null`: none set).
#[utoipa::path(get, path = "/job", tag = "runs")]
async fn get_job(
    State(st): State<AppState>,
    who: Caller,
) -> Result<Reply<Option<JobJson>>, Fails<{ VIEWER | STORE }>> {
    who.require(Role::Viewer)?;
    Ok(Reply(job_of(store(&st)?.current_job().await.map_err(internal)?)))
}

/// Set the station's current job (operator): every run started from now on carries it.
#[utoipa::path(put, path = "/job", tag = "runs", request_body = JobJson)]
async fn put_job(
    State(st): State<AppState>,
    who: super::auth::Operator,
    ApiJson(b): ApiJson<JobJson>,
) -> Result<Reply<JobJson>, Fails<{ OPERATOR | BODY | STORE }>> {
    let detail = serde_json::to_string(&b).unwrap_or_default();
    audited(&st, &who, "set_job", detail.clone(), async {
        for (field, v) in b.fields() {
            if let Some(v) = v {
                text(field, v, "a name or number", REASON_MAX_CHARS)?;
            }
        }
        let db = store_for_writes(&st)?;
        db.record(Record::JobSet { at_ms: st.timeline.now_ms(), job_json: detail.clone() });
        db.flush().await.map_err(|e| ApiError::Storage(format!("the job could not be written ({e})")))?;
        Ok(b.clone())
    })
    .await
}

/// `GET` and `PUT /job`.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(get_job, put_job))
}
