//! Observations by chainage: an operator adds what they saw in the main to a run (at the
//! robot's chainage, or another within the main); the run's list, the console's strip, the
//! event log, the recording's `/observations`, the report and its CSV carry them.

use super::answer::{BODY, Created, Fails, INPUT, NOT_FOUND, OPERATOR, Reply, STORE, VIEWER};
use super::auth::{Caller, Role};
use super::error::{ApiJson, ApiPath};
use super::handlers::{REASON_MAX_CHARS, audited, text, within};
use super::{ApiError, AppState, internal, store, store_for_writes};
use crate::ids::RunId;
use crate::store::ObservationRow;
use crate::views::{ObservationCode, ObservationJson};
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// A new observation.
#[derive(Deserialize, Serialize, ToSchema, Debug)]
#[serde(deny_unknown_fields)]
pub struct NewObservation {
    /// Where, m from the entrance, within the run's main (default: the robot's chainage now).
    #[schema(minimum = 0.0, maximum = 1600.0)]
    chainage_m: Option<f64>,
    /// What was seen.
    code: ObservationCode,
    /// The operator's words (1–500 characters; none: no note).
    #[schema(
        min_length = 1,
        max_length = 500,
        pattern = "^[^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*[^\\s\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069][^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*$"
    )]
    note: Option<String>,
}

/// The length of a run's main, m (its mission's pipeline), or none for an ad-hoc run.
async fn main_length_m(st: &AppState, run: RunId) -> Result<Option<f64>, ApiError> {
    let db = store(st)?;
    let r = db.run(run).await.map_err(internal)?.ok_or(ApiError::NotFound { what: format!("run {run}") })?;
    let Some(m) = r.mission_id else { return Ok(None) };
    let Some(pipeline) = db.mission(m).await.map_err(internal)?.and_then(|m| m.pipeline_id) else {
        return Ok(None);
    };
    match db.pipeline(pipeline).await.map_err(internal)? {
        Some(p) => Ok(Some(super::pipelines::parse_profile(&p)?.length_m())),
        None => Ok(None),
    }
}

/// Add an observation to a run (operator; no lease: it moves nothing). In the run in
/// progress it is also in the recording's `/observations`; every one is in the event log.
#[utoipa::path(post, path = "/runs/{id}/observations", tag = "runs", params(("id" = i64, Path)),
    request_body = NewObservation)]
async fn add_observation(
    State(st): State<AppState>,
    who: super::auth::Operator,
    ApiPath(id): ApiPath<RunId>,
    ApiJson(b): ApiJson<NewObservation>,
) -> Result<Created<ObservationJson>, Fails<{ OPERATOR | INPUT | BODY | NOT_FOUND | STORE }>> {
    let detail = serde_json::json!({ "run_id": id, "observation": b }).to_string();
    let r: Reply<ObservationJson> = audited::<_, ApiError>(&st, &who, "add_observation", detail, async {
        store_for_writes(&st)?;
        let length_m = main_length_m(&st, id).await?.unwrap_or(1600.0);
        let chainage_m = match b.chainage_m {
            Some(x) => within("chainage_m", x, 0.0, length_m)?,
            None => st.control.snapshot.borrow().traction.map_or(0.0, |t| t.chainage_m).clamp(0.0, length_m),
        };
        let note = match &b.note {
            Some(n) => {
                text("note", n, "a note", REASON_MAX_CHARS)?;
                n.clone()
            }
            None => String::new(),
        };
        let row = ObservationRow {
            run_id: id,
            at_ms: st.timeline.now_ms(),
            // (Kept to the centimetre, as the strip and the report show it.)
            chainage_m: (chainage_m * 100.0).round() / 100.0,
            code: b.code.name().into(),
            note,
            who: who.name.clone(),
        };
        if !st.control.observe(row.clone()).await {
            return Err(ApiError::Busy("the station is shutting down".into()));
        }
        // Written before the answer, so the run's list has it.
        if let Err(e) = store(&st)?.flush().await {
            return Err(ApiError::Storage(format!(
                "the observation could not be written now ({e}): it is kept and written when the database can be"
            )));
        }
        ObservationJson::of(&row).ok_or_else(|| ApiError::Internal("a code without its name".into()))
    })
    .await?;
    Ok(Created(r.0))
}

/// A run's observations, by chainage.
#[utoipa::path(get, path = "/runs/{id}/observations", tag = "runs", params(("id" = i64, Path)))]
async fn list_observations(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<RunId>,
) -> Result<Reply<Vec<ObservationJson>>, Fails<{ VIEWER | INPUT | NOT_FOUND | STORE }>> {
    who.require(Role::Viewer)?;
    Ok(Reply(observations(&st, id).await?))
}

/// A run's observations (404 for no such run).
pub(super) async fn observations(st: &AppState, id: RunId) -> Result<Vec<ObservationJson>, ApiError> {
    let db = store(st)?;
    db.run(id).await.map_err(internal)?.ok_or(ApiError::NotFound { what: format!("run {id}") })?;
    Ok(db.observations(id).await.map_err(internal)?.iter().filter_map(ObservationJson::of).collect())
}

/// `POST` and `GET /runs/{id}/observations`.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(add_observation, list_observations))
}
