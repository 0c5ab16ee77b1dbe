//! Pipelines: the planned profiles (MODEL.md's sections and bends, as the TOML spells them),
//! validated before they are stored (diameters 1.2–1.4 m, slopes, bends, the tether's
//! reach), with their diameter steps and bends placed.

use super::answer::{BODY, Created, Fails, INPUT, NOT_FOUND, OPERATOR, Reply, STORE, VIEWER};
use super::auth::{Caller, Role};
use super::error::{ApiJson, ApiPath};
use super::handlers::audited;
use super::{ApiError, AppState, internal, store, store_for_writes};
use crate::ids::PipelineId;
use axum::extract::State;
use domain::profile::{Profile, ProfileError, Section};
use serde::{Deserialize, Serialize};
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
    /// What is on its wall to clean off: `sediment` (the default) or `tubercles` (MODEL.md,
    /// "Cleaning coverage": what pressure at the wall and how many sweeps clean it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(pattern = "^(sediment|tubercles)$")]
    pub deposit: Option<String>,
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
                deposit: s.deposit.map(|d| d.name().to_owned()),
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
    super::handlers::text("name", &b.name, "a name", super::handlers::NAME_MAX_CHARS)?;
    let mut sections = Vec::with_capacity(b.sections.len());
    for (i, s) in b.sections.iter().enumerate() {
        // Every section's slope is within the limits, a bend's too (its own follows from the
        // section before it, but what is stored and echoed back must not say otherwise).
        let max_slope = domain::profile::MAX_SLOPE_DEG;
        super::handlers::within(format!("sections[{i}].slope_deg"), s.slope_deg, -max_slope, max_slope)?;
        super::handlers::within(format!("sections[{i}].length_m"), s.length_m, 0.0, MAX_PIPELINE_M)?;
        let bend_plane = match &s.bend_plane {
            None => None,
            Some(name) => {
                Some(domain::profile::BendPlane::parse(name).ok_or_else(|| ApiError::BadValue {
                    field: format!("sections[{i}].bend_plane"),
                    expected: "left, right, crest or sag".into(),
                })?)
            }
        };
        let deposit = match &s.deposit {
            None => None,
            Some(name) => Some(domain::coverage::Deposit::parse(name).ok_or_else(|| ApiError::BadValue {
                field: format!("sections[{i}].deposit"),
                expected: "sediment or tubercles".into(),
            })?),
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
            deposit,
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

pub(super) fn now_ms(st: &AppState) -> i64 {
    st.timeline.now_ms()
}

pub(super) fn parse_profile(row: &crate::store::PipelineRow) -> Result<Profile, ApiError> {
    Profile::parse(&row.profile_toml, &format!("pipeline {}", row.id)).map_err(internal)
}

/// Store a pipeline (operator).
#[utoipa::path(post, path = "/pipelines", tag = "missions", request_body = NewPipeline)]
async fn create_pipeline(
    State(st): State<AppState>,
    who: super::auth::Operator,
    ApiJson(b): ApiJson<NewPipeline>,
) -> Result<Created<Pipeline>, Fails<{ OPERATOR | BODY | STORE }>> {
    let r: Reply<Pipeline> = audited::<_, ApiError>(&st, &who, "create_pipeline", b.name.clone(), async {
        let profile = validate_pipeline(&b)?;
        let text = toml::to_string(&profile).map_err(internal)?;
        let at = now_ms(&st);
        let id = store_for_writes(&st)?.create_pipeline(&b.name, &text, at).await.map_err(internal)?;
        Ok(pipeline_json(id, at, &profile))
    })
    .await?;
    Ok(Created(r.0))
}

/// Every stored pipeline.
#[utoipa::path(get, path = "/pipelines", tag = "missions")]
async fn list_pipelines(
    State(st): State<AppState>,
    who: Caller,
) -> Result<Reply<Vec<Pipeline>>, Fails<{ VIEWER | STORE }>> {
    who.require(Role::Viewer)?;
    let rows = store(&st)?.pipelines().await.map_err(internal)?;
    rows.iter()
        .map(|r| Ok(pipeline_json(r.id, r.created_at_ms, &parse_profile(r)?)))
        .collect::<Result<_, _>>()
        .map(Reply)
}

/// One pipeline.
#[utoipa::path(get, path = "/pipelines/{id}", tag = "missions", params(("id" = i64, Path)))]
async fn get_pipeline(
    State(st): State<AppState>,
    who: Caller,
    ApiPath(id): ApiPath<PipelineId>,
) -> Result<Reply<Pipeline>, Fails<{ VIEWER | INPUT | NOT_FOUND | STORE }>> {
    who.require(Role::Viewer)?;
    let r = store(&st)?
        .pipeline(id)
        .await
        .map_err(internal)?
        .ok_or(ApiError::NotFound { what: format!("pipeline {id}") })?;
    Ok(Reply(pipeline_json(r.id, r.created_at_ms, &parse_profile(&r)?)))
}

pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(create_pipeline, list_pipelines)).routes(routes!(get_pipeline))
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
