//! Pipelines (planned profiles) and missions (steps on a pipeline), stored in SQLite, and
//! starting a mission. Everything is validated against the robot's limits before it is
//! stored: profile diameters 1.2–1.4 m, slopes, speeds ≤ 5 m/min, arm 10–30 rpm, jet pressure,
//! chainages inside the pipeline. A refused request stores nothing and sends nothing.

use super::auth::{Caller, Role};
use super::control::{MAX_SPEED_M_MIN, audited, within};
use super::error::{ApiJson, ApiPath};
use super::{ApiError, AppState, ErrorBody, internal, store, store_for_writes};
use crate::control::mission::Step;
use crate::ids::{MissionId, PipelineId, RunId};
use crate::sim::dryrun::DryRun;
use axum::Json;
use axum::extract::State;
use domain::profile::{Profile, ProfileError, Section};
use serde::{Deserialize, Serialize};
use std::time::Duration;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// Longest pipeline the tether can serve, m (1600 m of tether, margin at the entrance).
pub const MAX_PIPELINE_M: f64 = 1500.0;

/// One section of a pipeline: straight, or a bend when `bend_deg` is given (MODEL.md's
/// profile, as the TOML spells it).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ApiSection {
    /// Length along the pipe, m (0.1–1500); a bend's is R·φ (leave it out).
    #[serde(default)]
    #[schema(minimum = 0.0, maximum = 1500.0)]
    pub length_m: f64,
    /// Inner diameter, mm (1200–1400).
    #[schema(minimum = 1200.0, maximum = 1400.0)]
    pub diameter_mm: f64,
    /// Slope, degrees, positive climbs away from the entrance (−45…45); a bend's follows from
    /// the section before it, and a straight after a vertical bend carries the slope it ends on.
    #[serde(default)]
    #[schema(minimum = -45.0, maximum = 45.0)]
    pub slope_deg: f64,
    /// A bend's angle, degrees (1–180).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1.0, maximum = 180.0)]
    pub bend_deg: Option<f64>,
    /// A bend's centreline radius, m (the robot's minimum 2.0 … 1000).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 2.0, maximum = 1000.0)]
    pub bend_radius_m: Option<f64>,
    /// A bend's plane: `left`, `right` (horizontal), `crest` or `sag` (vertical).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(pattern = "^(left|right|crest|sag)$")]
    pub bend_plane: Option<String>,
    /// The tether's friction on this section (0–1; default the robot's 0.06; tuberculated
    /// cast iron is nearer 0.3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, maximum = 1.0)]
    pub tether_mu: Option<f64>,
}

/// A bend of a stored pipeline, placed.
#[derive(Debug, Serialize, ToSchema)]
pub struct BendJson {
    /// Where it starts, m.
    pub from_m: f64,
    /// Where it ends, m.
    pub to_m: f64,
    /// Angle, degrees.
    pub bend_deg: f64,
    /// Radius, m.
    pub bend_radius_m: f64,
    /// `left`, `right`, `crest` or `sag`.
    pub bend_plane: &'static str,
}

/// A pipeline to store.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewPipeline {
    /// Name (1–100 characters).
    #[schema(
        min_length = 1,
        max_length = 100,
        pattern = "^[^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*[^\\s\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069][^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*$"
    )]
    pub name: String,
    /// Sections from the entrance outwards (1–1000; at most 1500 m in all).
    #[schema(min_items = 1, max_items = 1000)]
    pub sections: Vec<ApiSection>,
}

/// A diameter step.
#[derive(Debug, Serialize, ToSchema)]
pub struct DiameterStep {
    /// Chainage, m.
    pub chainage_m: f64,
    /// Height, mm: positive where the bore narrows (the wheels climb).
    pub height_mm: f64,
}

/// A stored pipeline.
#[derive(Debug, Serialize, ToSchema)]
pub struct Pipeline {
    /// Id.
    pub id: PipelineId,
    /// Name.
    pub name: String,
    /// Sections from the entrance outwards.
    pub sections: Vec<ApiSection>,
    /// Total length, m.
    pub length_m: f64,
    /// Where the diameter changes.
    pub diameter_steps: Vec<DiameterStep>,
    /// Its bends, placed along it.
    pub bends: Vec<BendJson>,
    /// Created, UNIX ms.
    pub created_at_ms: i64,
}

fn pipeline_json(id: PipelineId, created_at_ms: i64, p: &Profile) -> Pipeline {
    Pipeline {
        id,
        name: p.name.clone(),
        sections: p
            .sections
            .iter()
            .map(|s| ApiSection {
                length_m: s.len_m(),
                diameter_mm: s.diameter_mm,
                slope_deg: s.slope_deg,
                bend_deg: s.bend_deg,
                bend_radius_m: s.bend_radius_m,
                bend_plane: s.bend_plane.map(|b| b.name().to_owned()),
                tether_mu: s.tether_mu,
            })
            .collect(),
        length_m: p.length_m(),
        bends: p
            .bends()
            .into_iter()
            .filter_map(|(from_m, to_m, s)| {
                let (phi, r, plane) = s.bend_of()?;
                Some(BendJson {
                    from_m,
                    to_m,
                    bend_deg: phi.to_degrees(),
                    bend_radius_m: r,
                    bend_plane: plane.name(),
                })
            })
            .collect(),
        diameter_steps: p
            .steps()
            .iter()
            .map(|s| DiameterStep { chainage_m: s.chainage_m, height_mm: s.height_m * 1e3 })
            .collect(),
        created_at_ms,
    }
}

fn profile_error(e: ProfileError) -> ApiError {
    let p = domain::model::Params::default();
    match e {
        ProfileError::Range { index, field, value, .. } => {
            let (min, max) = match field {
                "length_m" => (0.1, MAX_PIPELINE_M),
                "diameter_mm" => (p.d_min_m * 1e3, p.d_max_m * 1e3),
                "bend_deg" => (1.0, domain::profile::BEND_DEG_MAX),
                "bend_radius_m" => (domain::profile::BEND_RADIUS_MIN_M, 1000.0),
                "tether_mu" => domain::profile::TETHER_MU_RANGE,
                _ => (-domain::profile::MAX_SLOPE_DEG, domain::profile::MAX_SLOPE_DEG),
            };
            ApiError::OutOfRange { field: format!("sections[{}].{field}", index - 1), value, min, max }
        }
        ProfileError::Empty => {
            ApiError::OutOfRange { field: "sections".into(), value: 0.0, min: 1.0, max: 1000.0 }
        }
        ProfileError::Section { index, message } => {
            // A slope that does not match the vertical bend before it names the slope.
            let field = match message.split_once(" = ") {
                Some((f, _)) if !f.contains(' ') => format!("sections[{}].{f}", index - 1),
                _ => format!("sections[{}]", index - 1),
            };
            ApiError::BadValue {
                field,
                expected: format!("a section that fits the ones before it ({message})"),
            }
        }
        other => ApiError::BadValue { field: "sections".into(), expected: other.to_string() },
    }
}

/// Check a pipeline; the profile it describes.
pub fn validate_pipeline(b: &NewPipeline) -> Result<Profile, ApiError> {
    super::control::text("name", &b.name, "a name", super::control::NAME_MAX_CHARS)?;
    let mut sections = Vec::with_capacity(b.sections.len());
    for (i, s) in b.sections.iter().enumerate() {
        // Every section's slope is within the limits, a bend's too (its own follows from the
        // section before it, but what is stored and echoed back must not say otherwise).
        let max_slope = domain::profile::MAX_SLOPE_DEG;
        super::control::within(format!("sections[{i}].slope_deg"), s.slope_deg, -max_slope, max_slope)?;
        super::control::within(format!("sections[{i}].length_m"), s.length_m, 0.0, MAX_PIPELINE_M)?;
        let bend_plane = match &s.bend_plane {
            None => None,
            Some(name) => {
                Some(domain::profile::BendPlane::parse(name).ok_or_else(|| ApiError::BadValue {
                    field: format!("sections[{i}].bend_plane"),
                    expected: "left, right, crest or sag".into(),
                })?)
            }
        };
        sections.push(Section {
            // A bend's length is R·φ: the one the request echoes back is not checked twice.
            length_m: if s.bend_deg.is_some() { 0.0 } else { s.length_m },
            diameter_mm: s.diameter_mm,
            slope_deg: s.slope_deg,
            bend_deg: s.bend_deg,
            bend_radius_m: s.bend_radius_m,
            bend_plane,
            tether_mu: s.tether_mu,
        });
    }
    let profile = Profile { name: b.name.clone(), sections };
    profile.validate(&domain::model::Params::default()).map_err(profile_error)?;
    let length = profile.length_m();
    if length > MAX_PIPELINE_M {
        return Err(ApiError::OutOfRange {
            field: "sections".into(),
            value: length,
            min: 0.1,
            max: MAX_PIPELINE_M,
        });
    }
    Ok(profile)
}

fn now_ms(st: &AppState) -> i64 {
    st.timeline.now_ms()
}

fn parse_profile(row: &crate::store::PipelineRow) -> Result<Profile, ApiError> {
    Profile::parse(&row.profile_toml, &format!("pipeline {}", row.id)).map_err(internal)
}

/// Store a pipeline (operator).
#[utoipa::path(post, path = "/pipelines", tag = "missions", request_body = NewPipeline,
    responses((status = 201, body = Pipeline), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 422, body = ErrorBody)))]
async fn create_pipeline(
    State(st): State<AppState>,
    who: Caller,
    ApiJson(b): ApiJson<NewPipeline>,
) -> Result<(axum::http::StatusCode, Json<Pipeline>), ApiError> {
    let r = audited(&st, &who, "create_pipeline", b.name.clone(), async {
        who.require(Role::Operator)?;
        let profile = validate_pipeline(&b)?;
        let text = toml::to_string(&profile).map_err(internal)?;
        let at = now_ms(&st);
        let id = store_for_writes(&st)?.create_pipeline(&b.name, &text, at).await.map_err(internal)?;
        Ok(pipeline_json(id, at, &profile))
    })
    .await?;
    Ok((axum::http::StatusCode::CREATED, r))
}

/// Every stored pipeline.
#[utoipa::path(get, path = "/pipelines", tag = "missions",
    responses((status = 200, body = Vec<Pipeline>), (status = 401, body = ErrorBody)))]
async fn list_pipelines(State(st): State<AppState>, who: Caller) -> Result<Json<Vec<Pipeline>>, ApiError> {
    who.require(Role::Viewer)?;
    let rows = store(&st)?.pipelines().await.map_err(internal)?;
    rows.iter()
        .map(|r| Ok(pipeline_json(r.id, r.created_at_ms, &parse_profile(r)?)))
        .collect::<Result<_, _>>()
        .map(Json)
}

/// One pipeline.
#[utoipa::path(get, path = "/pipelines/{id}", tag = "missions", params(("id" = i64, Path)),
    responses((status = 200, body = Pipeline), (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
async fn get_pipeline(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<PipelineId>,
) -> Result<Json<Pipeline>, ApiError> {
    who.require(Role::Viewer)?;
    let r = store(&st)?
        .pipeline(id)
        .await
        .map_err(internal)?
        .ok_or(ApiError::NotFound { what: format!("pipeline {id}") })?;
    Ok(Json(pipeline_json(r.id, r.created_at_ms, &parse_profile(&r)?)))
}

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

fn mission_json(r: &crate::store::MissionRow) -> Result<Mission, ApiError> {
    Ok(Mission {
        id: r.id,
        name: r.name.clone(),
        pipeline_id: r.pipeline_id.unwrap_or(PipelineId(0)),
        steps: serde_json::from_str(&r.steps_json).map_err(internal)?,
        created_at_ms: r.created_at_ms,
    })
}

/// Store a mission (operator), validated against the robot's limits and its pipeline.
#[utoipa::path(post, path = "/missions", tag = "missions", request_body = NewMission,
    responses((status = 201, body = Mission), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 422, body = ErrorBody)))]
async fn create_mission(
    State(st): State<AppState>,
    who: Caller,
    ApiJson(b): ApiJson<NewMission>,
) -> Result<(axum::http::StatusCode, Json<Mission>), ApiError> {
    let r =
        audited(&st, &who, "create_mission", format!("{} on pipeline {}", b.name, b.pipeline_id), async {
            who.require(Role::Operator)?;
            super::control::text("name", &b.name, "a name", super::control::NAME_MAX_CHARS)?;
            let db = store_for_writes(&st)?;
            let Some(p) = db.pipeline(b.pipeline_id).await.map_err(internal)? else {
                return Err(ApiError::BadValue {
                    field: "pipeline_id".into(),
                    expected: "the id of a stored pipeline".into(),
                });
            };
            validate(&b.steps, parse_profile(&p)?.length_m())?;
            let at = now_ms(&st);
            let json = serde_json::to_string(&b.steps).map_err(internal)?;
            let id = db.create_mission(&b.name, b.pipeline_id, &json, at).await.map_err(internal)?;
            Ok(Mission {
                id,
                name: b.name.clone(),
                pipeline_id: b.pipeline_id,
                steps: b.steps.clone(),
                created_at_ms: at,
            })
        })
        .await?;
    Ok((axum::http::StatusCode::CREATED, r))
}

/// Every stored mission.
#[utoipa::path(get, path = "/missions", tag = "missions",
    responses((status = 200, body = Vec<Mission>), (status = 401, body = ErrorBody)))]
async fn list_missions(State(st): State<AppState>, who: Caller) -> Result<Json<Vec<Mission>>, ApiError> {
    who.require(Role::Viewer)?;
    store(&st)?
        .missions()
        .await
        .map_err(internal)?
        .iter()
        .map(mission_json)
        .collect::<Result<_, _>>()
        .map(Json)
}

/// One mission.
#[utoipa::path(get, path = "/missions/{id}", tag = "missions", params(("id" = i64, Path)),
    responses((status = 200, body = Mission), (status = 401, body = ErrorBody), (status = 404, body = ErrorBody)))]
async fn get_mission(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<MissionId>,
) -> Result<Json<Mission>, ApiError> {
    who.require(Role::Viewer)?;
    let r = store(&st)?.mission(id).await.map_err(internal)?;
    match r {
        Some(r) if r.pipeline_id.is_some() => Ok(Json(mission_json(&r)?)),
        _ => Err(ApiError::NotFound { what: format!("mission {id}") }),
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
    let steps: Vec<ApiStep> = serde_json::from_str(&m.steps_json).map_err(internal)?;
    let steps = validate(&steps, profile.length_m())?;
    Ok((profile, steps))
}

/// Dry-run a mission on a blocking thread (a second or so for 1500 m).
/// From where the robot is now (its chainage), or the entrance before any telemetry.
async fn dry_run_of(st: &AppState, profile: Profile, steps: Vec<Step>) -> Result<DryRun, ApiError> {
    let planning = st.planning.clone();
    let from_m = st.control.snapshot.borrow().traction.map_or(0.0, |t| t.chainage_m.max(0.0));
    tokio::task::spawn_blocking(move || {
        crate::sim::dryrun::dry_run_as_configured(
            &steps,
            &profile,
            &planning.params,
            &planning.control,
            from_m,
        )
    })
    .await
    .map_err(internal)
}

/// Dry-run a stored mission: the station's control core against the simulator on the
/// mission's pipeline profile, before anything moves (viewer). Predicted duration and step
/// ends, least traction margin and where, the stall the model predicts, highest tether
/// tension, lowest robot voltage, energy, the alarms it would raise, series over chainage.
#[utoipa::path(post, path = "/missions/{id}/dry-run", tag = "missions", params(("id" = i64, Path)),
    responses((status = 200, body = DryRun), (status = 401, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 422, body = ErrorBody)))]
async fn dry_run(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<MissionId>,
) -> Result<Json<DryRun>, ApiError> {
    who.require(Role::Viewer)?;
    let (profile, steps) = mission_plan(&st, id).await?;
    Ok(Json(dry_run_of(&st, profile, steps).await?))
}

/// Start a stored mission (needs the lease; refused while another run is in progress, and
/// when its dry run stalls or browns out unless `override_reason` says why to go on).
#[utoipa::path(post, path = "/missions/{id}/start", tag = "missions", params(("id" = i64, Path)),
    request_body(content = Option<StartMission>, description = "optional: an override of the dry run's refusal"),
    responses((status = 200, body = Started), (status = 401, body = ErrorBody), (status = 403, body = ErrorBody),
        (status = 404, body = ErrorBody), (status = 409, body = ErrorBody), (status = 422, body = ErrorBody),
        (status = 503, body = ErrorBody), (status = 507, body = ErrorBody)))]
async fn start(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<MissionId>,
    body: axum::body::Bytes,
) -> Result<Json<Started>, ApiError> {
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
        who.require(Role::Operator)?;
        st.lease.require(&who)?;
        if let Some(r) = &b.override_reason {
            super::control::text("override_reason", r, "a reason", super::control::REASON_MAX_CHARS)?;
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
                crate::control_task::OpOutcome::Refused(r) => super::control::refusal(r),
                other => ApiError::Busy(format!("the control task did not start the run: {other}")),
            },
        )?;
        // The run is in the database before its id is handed out; a run whose row cannot be
        // written does not drive (its records wait in memory and are written when space
        // returns, its abort with them).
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
        .routes(routes!(create_pipeline, list_pipelines))
        .routes(routes!(get_pipeline))
        .routes(routes!(create_mission, list_missions))
        .routes(routes!(get_mission))
        .routes(routes!(start))
        .routes(routes!(dry_run))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pipeline(section: serde_json::Value) -> Result<Profile, ApiError> {
        let b: NewPipeline =
            serde_json::from_value(serde_json::json!({"name": "p", "sections": [section]})).unwrap();
        validate_pipeline(&b)
    }

    /// Found by schemathesis: a bend's slope and length are not its own (they follow from the
    /// section before it and from R·φ), so out-of-range ones were stored and echoed back.
    #[test]
    fn a_bends_slope_and_length_are_held_to_the_limits_too() {
        let bend = |slope: f64, length: f64| {
            serde_json::json!({"diameter_mm": 1200.0, "slope_deg": slope, "length_m": length,
                "bend_deg": 1.0, "bend_radius_m": 2.0, "bend_plane": "left"})
        };
        assert!(pipeline(bend(0.0, 0.0)).is_ok());
        match pipeline(bend(-46.0, 0.0)) {
            Err(ApiError::OutOfRange { field, min, max, .. }) => {
                assert_eq!((field.as_str(), min, max), ("sections[0].slope_deg", -45.0, 45.0))
            }
            other => panic!("{other:?}"),
        }
        match pipeline(bend(0.0, -1.0)) {
            Err(ApiError::OutOfRange { field, .. }) => assert_eq!(field, "sections[0].length_m"),
            other => panic!("{other:?}"),
        }
    }
}
