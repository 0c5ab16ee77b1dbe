//! A run's cleaning coverage (`GET /runs/{id}/coverage`; MODEL.md, "Cleaning coverage"): the
//! jet head's sweeps over the wall of the run's pipeline, as the control task fed its map from
//! every telemetry sample and stored it by metre once a second (what a restart keeps: a
//! `kill -9` loses at most its last second), against what its mission plans to clean. A run
//! recorded before that map existed is swept again from its one-second history.

use super::answer::{BODY, CONFLICT, Created, Fails, INPUT, NOT_FOUND, OPERATOR, Reply, STORE, VIEWER};
use super::auth::{Caller, Role};
use super::error::ApiPath;
use super::handlers::audited;
use super::{ApiError, AppState, internal, store};
use crate::control::mission::Step;
use crate::ids::{MissionId, PipelineId, RunId};
use crate::sim::coverage_plan::{CoveragePlan, reclean as reclean_steps};
use crate::views::coverage::{CELL_M, CoverageJson, coverage, planned};
use axum::extract::State;
use domain::coverage::{CoverageMap, Sample, wall_of};
use domain::profile::Profile;
use serde::Serialize;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// A run's coverage map, its planned stretches and its pipeline.
struct RunMap {
    map: CoverageMap,
    planned: Vec<(f64, f64)>,
    pipeline: PipelineId,
    profile: Profile,
    /// The run goes on (running or paused).
    underway: bool,
}

async fn run_map(st: &AppState, id: RunId) -> Result<RunMap, ApiError> {
    let db = store(st)?;
    let run = db.run(id).await.map_err(internal)?.ok_or(ApiError::NotFound { what: format!("run {id}") })?;
    let no_pipeline =
        || ApiError::NotFound { what: format!("run {id}'s pipeline (a run without a mission has none)") };
    let mission = match run.mission_id {
        Some(m) => db.mission(m).await.map_err(internal)?.ok_or_else(no_pipeline)?,
        None => return Err(no_pipeline()),
    };
    let pipeline_id = mission.pipeline_id.ok_or_else(no_pipeline)?;
    let pipeline = db.pipeline(pipeline_id).await.map_err(internal)?.ok_or_else(no_pipeline)?;
    let profile = super::pipelines::parse_profile(&pipeline)?;
    let steps = super::missions::stored_steps(&mission)?;
    let mut map = CoverageMap::new(st.planning.jet, wall_of(&profile), CELL_M).map_err(internal)?;
    let rows = db.coverage_rows(id).await.map_err(internal)?;
    if rows.is_empty() {
        // A run recorded before the control task fed its map: from its one-second history.
        for h in db.history(id).await.map_err(internal)? {
            map.feed(Sample {
                t_s: h.at_ms as f64 / 1e3,
                chainage_m: h.chainage_m,
                arm_rpm: h.arm_rpm.unwrap_or(0.0),
                jet_bar: h.jet_pressure_bar.unwrap_or(0.0),
            });
        }
    } else {
        crate::store::CoverageRow::restore(&mut map, &rows);
    }
    let underway = matches!(run.state, crate::ids::RunState::Running | crate::ids::RunState::Paused);
    Ok(RunMap { map, planned: planned(&steps), pipeline: pipeline_id, profile, underway })
}

/// A run's cleaning coverage, by metre: over what its mission plans to clean and what the
/// robot swept, the planned and cleaned lengths, and the gaps (planned stretches whose metres
/// are each under 0.95 cleaned) with what left each, in words.
#[utoipa::path(get, path = "/runs/{id}/coverage", tag = "runs", params(("id" = i64, Path)))]
async fn get_coverage(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<RunId>,
) -> Result<Reply<CoverageJson>, Fails<{ VIEWER | INPUT | NOT_FOUND | STORE }>> {
    who.require(Role::Viewer)?;
    let m = run_map(&st, id).await?;
    Ok(Reply(coverage(&m.map, &m.planned, m.underway)))
}

/// The mission a re-clean made.
#[derive(Serialize, ToSchema)]
pub struct Reclean {
    /// The stored mission: start it as any other.
    mission_id: MissionId,
    /// Its gaps, each cleaned by one of its clean steps (gaps closer than 2 m as one).
    gaps: usize,
}

/// Make the mission that cleans a run's gaps (operator): on the same pipeline, an advance to
/// the first gap, a clean step over each (gaps closer than 2 m merged) at a speed and pressure
/// that clean its deposit, then the return. Stored, not started. A run without gaps, or with
/// a gap no pressure the robot has can clean, is refused, saying which.
#[utoipa::path(post, path = "/runs/{id}/reclean", tag = "runs", params(("id" = i64, Path)))]
async fn reclean(
    State(st): State<AppState>,
    who: super::auth::Operator,
    ApiPath(id): ApiPath<RunId>,
) -> Result<Created<Reclean>, Fails<{ OPERATOR | INPUT | NOT_FOUND | CONFLICT | STORE }>> {
    let m = run_map(&st, id).await?;
    let gaps: Vec<(f64, f64)> =
        coverage(&m.map, &m.planned, false).gaps.iter().map(|g| (g.from_m, g.to_m)).collect();
    let r: Reply<Reclean> =
        audited::<_, ApiError>(&st, &who, "create_mission", format!("re-clean of run {id}"), async {
            if gaps.is_empty() {
                return Err(ApiError::Refused {
                    code: "no_gaps".into(),
                    reason: format!("run {id} left no gaps to re-clean"),
                });
            }
            let steps = reclean_steps(&gaps, &wall_of(&m.profile), &st.planning.jet)
                .map_err(|reason| ApiError::Refused { code: "gap_cannot_be_cleaned".into(), reason })?;
            let api: Vec<super::ApiStep> = steps.iter().map(super::missions::api_step).collect();
            let steps = super::validate_steps(&api, m.profile.length_m())?;
            let db = super::store_for_writes(&st)?;
            let name = format!("re-clean of run {id}");
            let json = crate::store::stored::steps_json(&steps);
            let at = st.timeline.now_ms();
            let mission_id = db.create_mission(&name, m.pipeline, &json, at).await.map_err(internal)?;
            Ok(Reclean { mission_id, gaps: steps.iter().filter(|s| matches!(s, Step::Clean { .. })).count() })
        })
        .await?;
    Ok(Created(r.0))
}

/// Steps to predict the coverage of.
#[derive(Debug, serde::Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Steps {
    /// As `POST /missions` takes them, checked by the same rules.
    steps: Vec<super::ApiStep>,
}

/// What the clean steps of a mission being written would clean on a pipeline (viewer): MODEL.md's
/// closed form per section each crosses, each step's share of the wall, the highest speed that
/// cleans all of it at its arm speed, the pressure its deposits need, in words. The mission
/// form asks it as the operator types; the dry run answers the same.
#[utoipa::path(post, path = "/pipelines/{id}/coverage", tag = "missions", params(("id" = i64, Path)),
    request_body = Steps)]
async fn predict_coverage(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<PipelineId>,
    super::error::ApiJson(b): super::error::ApiJson<Steps>,
) -> Result<Reply<CoveragePlan>, Fails<{ VIEWER | INPUT | BODY | NOT_FOUND | STORE }>> {
    who.require(Role::Viewer)?;
    let p = store(&st)?
        .pipeline(id)
        .await
        .map_err(internal)?
        .ok_or(ApiError::NotFound { what: format!("pipeline {id}") })?;
    let profile = super::pipelines::parse_profile(&p)?;
    let steps = super::validate_steps(&b.steps, profile.length_m())?;
    Ok(Reply(crate::sim::coverage_plan::plan(&steps, &profile, &st.planning.jet)))
}

/// The coverage routes.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(get_coverage))
        .routes(routes!(reclean))
        .routes(routes!(predict_coverage))
}
