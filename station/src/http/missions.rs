//! Missions (steps on a stored pipeline, [`super::pipelines`]) and starting one. Everything
//! is validated against the robot's limits before it is stored: speeds ≤ 5 m/min, arm
//! 10–30 rpm, jet pressure, chainages inside the pipeline. A refused request stores nothing
//! and sends nothing.

use super::answer::{BODY, Created, Fails, INPUT, LEASE, NOT_FOUND, OPERATOR, ROBOT, Reply, STORE, VIEWER};
use super::auth::{Caller, Role};
use super::control::MAX_SPEED_M_MIN;
use super::error::{ApiJson, ApiPath};
use super::handlers::{audited, within};
use super::pipelines::{now_ms, parse_profile};
use super::{ApiError, AppState, internal, store, store_for_writes};
use crate::control::mission::Step;
use crate::ids::{MissionId, PipelineId, RunId};
use crate::sim::dryrun::DryRun;
use axum::extract::State;
use domain::profile::Profile;
use serde::{Deserialize, Serialize};
use std::time::Duration;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// A mission step as the API spells it (units in the names).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ApiStep {
    /// Drive to a chainage.
    Advance {
        /// m, inside the pipeline.
        #[schema(minimum = 0.0, maximum = 1500.0)]
        to_m: f64,
        /// m/min, 0.1–5.
        #[schema(minimum = 0.1, maximum = 5.0)]
        speed_m_min: f64,
    },
    /// Clean a section: drive from `from_m` to `to_m` with the arm and the jet on.
    Clean {
        /// m, inside the pipeline.
        #[schema(minimum = 0.0, maximum = 1500.0)]
        from_m: f64,
        /// m, from `from_m` to the pipeline's end.
        #[schema(minimum = 0.0, maximum = 1500.0)]
        to_m: f64,
        /// m/min, 0.1–5.
        #[schema(minimum = 0.1, maximum = 5.0)]
        speed_m_min: f64,
        /// rpm, 10–30.
        #[schema(minimum = 10.0, maximum = 30.0)]
        arm_rpm: f64,
        /// bar, 0–200.
        #[schema(minimum = 0.0, maximum = 200.0)]
        jet_pressure_bar: f64,
    },
    /// Wait.
    Hold {
        /// s, 0–86400.
        #[schema(minimum = 0.0, maximum = 86400.0)]
        secs: f64,
    },
    /// Reverse to the entrance.
    Return {
        /// m/min, 0.1–5.
        #[schema(minimum = 0.1, maximum = 5.0)]
        speed_m_min: f64,
    },
}

/// Check the steps against the robot's limits and the pipeline's length; convert.
pub fn validate(steps: &[ApiStep], length_m: f64) -> Result<Vec<Step>, ApiError> {
    if steps.is_empty() || steps.len() > 1000 {
        return Err(ApiError::OutOfRange {
            field: "steps".into(),
            value: steps.len() as f64,
            min: 1.0,
            max: 1000.0,
        });
    }
    let (arm_min, arm_max) = super::control::ARM_RPM;
    let (jet_min, jet_max) = super::control::JET_BAR;
    let v_max = MAX_SPEED_M_MIN;
    steps
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let f = |name: &str| format!("steps[{i}].{name}");
            Ok(match *s {
                ApiStep::Advance { to_m, speed_m_min } => Step::Advance {
                    to_m: within(f("to_m"), to_m, 0.0, length_m)?,
                    speed_m_s: within(f("speed_m_min"), speed_m_min, 0.1, v_max)? / 60.0,
                },
                ApiStep::Clean { from_m, to_m, speed_m_min, arm_rpm, jet_pressure_bar } => Step::Clean {
                    from_m: within(f("from_m"), from_m, 0.0, length_m)?,
                    to_m: within(f("to_m"), to_m, from_m, length_m)?,
                    speed_m_s: within(f("speed_m_min"), speed_m_min, 0.1, v_max)? / 60.0,
                    arm_rpm: within(f("arm_rpm"), arm_rpm, arm_min, arm_max)?,
                    jet_pa: within(f("jet_pressure_bar"), jet_pressure_bar, jet_min, jet_max)? * 1e5,
                },
                ApiStep::Hold { secs } => Step::Hold { secs: within(f("secs"), secs, 0.0, 86_400.0)? },
                ApiStep::Return { speed_m_min } => {
                    Step::Return { speed_m_s: within(f("speed_m_min"), speed_m_min, 0.1, v_max)? / 60.0 }
                }
            })
        })
        .collect()
}

/// A mission to store.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewMission {
    /// Name (1–100 characters).
    #[schema(
        min_length = 1,
        max_length = 100,
        pattern = "^[^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*[^\\s\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069][^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*$"
    )]
    pub name: String,
    /// The pipeline it runs in.
    pub pipeline_id: PipelineId,
    /// What to do, in order.
    pub steps: Vec<ApiStep>,
}

/// A stored mission.
#[derive(Debug, Serialize, ToSchema)]
pub struct Mission {
    /// Id.
    pub id: MissionId,
    /// Name.
    pub name: String,
    /// Its pipeline.
    pub pipeline_id: PipelineId,
    /// Its steps.
    pub steps: Vec<ApiStep>,
    /// Created, UNIX ms.
    pub created_at_ms: i64,
}

/// A stored mission's steps (in any shape ever stored).
pub(super) fn stored_steps(r: &crate::store::MissionRow) -> Result<Vec<Step>, ApiError> {
    crate::store::stored::steps_from_json(&r.steps_json)
        .map_err(|e| ApiError::Internal(format!("mission {}: {e}", r.id)))
}

/// A core step in the API's units (m/min, bar), at their resolution.
pub(super) fn api_step(s: &Step) -> ApiStep {
    use crate::views::at;
    let per_min = |v: f64| at(v * 60.0, 1e-6);
    match *s {
        Step::Advance { to_m, speed_m_s } => ApiStep::Advance { to_m, speed_m_min: per_min(speed_m_s) },
        Step::Clean { from_m, to_m, speed_m_s, arm_rpm, jet_pa } => ApiStep::Clean {
            from_m,
            to_m,
            speed_m_min: per_min(speed_m_s),
            arm_rpm,
            jet_pressure_bar: at(jet_pa / 1e5, 1e-6),
        },
        Step::Hold { secs } => ApiStep::Hold { secs },
        Step::Return { speed_m_s } => ApiStep::Return { speed_m_min: per_min(speed_m_s) },
    }
}

fn mission_json(r: &crate::store::MissionRow) -> Result<Mission, ApiError> {
    Ok(Mission {
        id: r.id,
        name: r.name.clone(),
        pipeline_id: r.pipeline_id.unwrap_or(PipelineId(0)),
        steps: stored_steps(r)?.iter().map(api_step).collect(),
        created_at_ms: r.created_at_ms,
    })
}

/// Store a mission (operator), validated against the robot's limits and its pipeline.
#[utoipa::path(post, path = "/missions", tag = "missions", request_body = NewMission)]
async fn create_mission(
    State(st): State<AppState>,
    who: super::auth::Operator,
    ApiJson(b): ApiJson<NewMission>,
) -> Result<Created<Mission>, Fails<{ OPERATOR | BODY | STORE }>> {
    let r: Reply<Mission> = audited::<_, ApiError>(
        &st,
        &who,
        "create_mission",
        format!("{} on pipeline {}", b.name, b.pipeline_id),
        async {
            super::handlers::text("name", &b.name, "a name", super::handlers::NAME_MAX_CHARS)?;
            let db = store_for_writes(&st)?;
            let Some(p) = db.pipeline(b.pipeline_id).await.map_err(internal)? else {
                return Err(ApiError::BadValue {
                    field: "pipeline_id".into(),
                    expected: "the id of a stored pipeline".into(),
                });
            };
            let steps = validate(&b.steps, parse_profile(&p)?.length_m())?;
            let at = now_ms(&st);
            let json = crate::store::stored::steps_json(&steps);
            let id = db.create_mission(&b.name, b.pipeline_id, &json, at).await.map_err(internal)?;
            Ok(Mission {
                id,
                name: b.name.clone(),
                pipeline_id: b.pipeline_id,
                steps: b.steps.clone(),
                created_at_ms: at,
            })
        },
    )
    .await?;
    Ok(Created(r.0))
}

/// Every stored mission.
#[utoipa::path(get, path = "/missions", tag = "missions")]
async fn list_missions(
    State(st): State<AppState>,
    who: Caller,
) -> Result<Reply<Vec<Mission>>, Fails<{ VIEWER | STORE }>> {
    who.require(Role::Viewer)?;
    store(&st)?
        .missions()
        .await
        .map_err(internal)?
        .iter()
        .map(mission_json)
        .collect::<Result<_, _>>()
        .map(Reply)
        .map_err(Fails::from)
}

/// One mission.
#[utoipa::path(get, path = "/missions/{id}", tag = "missions", params(("id" = i64, Path)))]
async fn get_mission(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<MissionId>,
) -> Result<Reply<Mission>, Fails<{ VIEWER | INPUT | NOT_FOUND | STORE }>> {
    who.require(Role::Viewer)?;
    let r = store(&st)?.mission(id).await.map_err(internal)?;
    match r {
        Some(r) if r.pipeline_id.is_some() => Ok(Reply(mission_json(&r)?)),
        _ => Err(ApiError::NotFound { what: format!("mission {id}") }.into()),
    }
}

/// A started run.
#[derive(Debug, Serialize, ToSchema)]
pub struct Started {
    /// The new run.
    pub run_id: RunId,
    /// Its mission.
    pub mission_id: MissionId,
}

/// How a start may go on against its dry run.
#[derive(Debug, Default, Deserialize, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct StartMission {
    /// Start although the dry run stalls or browns out: why (audited; 1–500 characters).
    #[serde(default)]
    #[schema(
        min_length = 1,
        max_length = 500,
        pattern = "^[^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*[^\\s\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069][^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*$"
    )]
    pub override_reason: Option<String>,
}

/// A stored mission, its pipeline's profile and its checked steps.
async fn mission_plan(st: &AppState, id: MissionId) -> Result<(Profile, Vec<Step>), ApiError> {
    let db = store(st)?;
    let m = match db.mission(id).await.map_err(internal)? {
        Some(m) if m.pipeline_id.is_some() => m,
        _ => return Err(ApiError::NotFound { what: format!("mission {id}") }),
    };
    let pipeline = db
        .pipeline(m.pipeline_id.unwrap_or(PipelineId(0)))
        .await
        .map_err(internal)?
        .ok_or_else(|| ApiError::Internal(format!("mission {id} has no pipeline")))?;
    let profile = parse_profile(&pipeline)?;
    // Checked again against the pipeline: limits may have narrowed since it was stored.
    let api: Vec<ApiStep> = stored_steps(&m)?.iter().map(api_step).collect();
    let steps = validate(&api, profile.length_m())?;
    Ok((profile, steps))
}

/// Dry-run a mission on a blocking thread (a second or so for 1500 m).
/// From where the robot is now (its chainage), or the entrance before any telemetry.
async fn dry_run_of(st: &AppState, profile: Profile, steps: Vec<Step>) -> Result<DryRun, ApiError> {
    let planning = st.planning.clone();
    let from_m = st.control.snapshot.borrow().traction.map_or(0.0, |t| t.chainage_m.max(0.0));
    tokio::task::spawn_blocking(move || {
        let mut run = crate::sim::dryrun::dry_run_as_configured(
            &steps,
            &profile,
            &planning.params,
            &planning.control,
            from_m,
        );
        run.coverage = crate::sim::coverage_plan::plan(&steps, &profile, &planning.jet);
        run
    })
    .await
    .map_err(internal)
}

/// Dry-run a stored mission: the station's control core against the simulator on the
/// mission's pipeline profile, before anything moves (viewer). Predicted duration and step
/// ends, least traction margin and where, the stall the model predicts, highest tether
/// tension, lowest robot voltage, energy, the alarms it would raise, series over chainage.
#[utoipa::path(post, path = "/missions/{id}/dry-run", tag = "missions", params(("id" = i64, Path)))]
async fn dry_run(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<MissionId>,
) -> Result<Reply<DryRun>, Fails<{ VIEWER | INPUT | NOT_FOUND | STORE }>> {
    who.require(Role::Viewer)?;
    let (profile, steps) = mission_plan(&st, id).await?;
    Ok(Reply(dry_run_of(&st, profile, steps).await?))
}

/// Start a stored mission (needs the lease; refused while another run is in progress, and
/// when its dry run stalls or browns out unless `override_reason` says why to go on).
#[utoipa::path(post, path = "/missions/{id}/start", tag = "missions", params(("id" = i64, Path)),
    request_body(content = Option<StartMission>, description = "optional: an override of the dry run's refusal"))]
async fn start(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
    ApiPath(id): ApiPath<MissionId>,
    body: axum::body::Bytes,
) -> Result<Reply<Started>, Fails<{ LEASE | INPUT | BODY | NOT_FOUND | STORE | ROBOT }>> {
    // An empty body (or `null`) is no override; a body is the API's JSON, checked like any other.
    let b: StartMission = if body.iter().all(u8::is_ascii_whitespace) {
        StartMission::default()
    } else {
        serde_json::from_slice::<Option<StartMission>>(&body)
            .map_err(|e| ApiError::BadValue {
                field: "body".into(),
                expected: format!("{{\"override_reason\": \"…\"}}, null or nothing ({e})"),
            })?
            .unwrap_or_default()
    };
    let detail = serde_json::json!({ "mission_id": id, "override_reason": b.override_reason }).to_string();
    audited(&st, &who, "start_mission", detail, async {
        if let Some(r) = &b.override_reason {
            super::handlers::text("override_reason", r, "a reason", super::handlers::REASON_MAX_CHARS)?;
        }
        let db = store(&st)?;
        let (profile, steps) = mission_plan(&st, id).await?;
        if let Some(run) = *st.control.run.borrow() {
            return Err(ApiError::Busy(format!("run {run} is in progress; abort it or let it finish")));
        }
        // (With a spool, a record that cannot be written now is kept there: the run may start.)
        if let Some(e) = db.health().error.filter(|_| !db.spooling()) {
            return Err(ApiError::Storage(format!(
                "the database cannot be written ({e}); no run was started: free space on the station's disk"
            )));
        }
        if st.link.status.borrow().state != crate::link::LinkState::Up {
            return Err(ApiError::LinkDown);
        }
        // Then the dry run: a mission that would stall or brown out is not started unless
        // an operator says why to go on.
        let dry = dry_run_of(&st, profile.clone(), steps.clone()).await?;
        if matches!(dry.outcome, "stalls" | "browns_out") && b.override_reason.is_none() {
            let at = dry.stopped_at_m.map_or(String::new(), |x| format!(" at {x:.1} m"));
            let stall = dry.stall_chainage_m.map_or(String::new(), |x| format!("; the model's stall is at {x:.1} m"));
            return Err(ApiError::Refused {
                code: format!("dry_run_{}", dry.outcome),
                reason: format!(
                    "the dry run {}{at}{stall}: {}; start with an override_reason to run it anyway",
                    if dry.outcome == "stalls" { "stalls" } else { "browns out" },
                    dry.cause.as_deref().unwrap_or("stopped")
                ),
            });
        }
        let run_id = st.control.start_mission(id, steps, profile, Duration::from_secs(5)).await.map_err(
            |o| match o {
                crate::control_task::OpOutcome::Refused(r) => super::handlers::refusal(r),
                other => ApiError::Busy(format!("the control task did not start the run: {other}")),
            },
        )?;
        // The run is in the database before its id is handed out; a run whose row cannot be
        // written does not drive (its records wait in memory and are written when space
        // returns, its abort with them).
        // The run carries the station's current job (written with the run's row).
        if let Some(job) = db.current_job().await.map_err(internal)? {
            db.record(crate::store::Record::RunJob { run_id, job_json: job });
        }
        if let Err(e) = db.flush().await {
            st.control.operator(crate::control::Operator::Abort).await;
            return Err(ApiError::Storage(format!(
                "run {run_id} could not be written to the database ({e}): it was aborted and the robot stopped; \
                 its records are kept and written when space returns"
            )));
        }
        Ok(Started { run_id, mission_id: id })
    })
    .await
}

pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_mission, list_missions))
        .routes(routes!(get_mission))
        .routes(routes!(start))
        .routes(routes!(dry_run))
}
