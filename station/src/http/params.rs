//! The robot's parameters, through the protocol's `GetParam`/`SetParam`: the robot answers
//! with `Param` (value and limits) before its `Done`, and the link keeps the latest of each.
//! A write is checked against the limits the robot last reported before it is sent.

use super::answer::{BAD_GATEWAY, BODY, Fails, INPUT, LEASE, NOT_FOUND, ROBOT, Reply, VIEWER};
use super::auth::{Caller, Role};
use super::error::{ApiJson, ApiPath};
use super::handlers::{audited, robot};
use super::{ApiError, AppState};
use axum::extract::State;
use protocol::{Command, ParamValue, params};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// One parameter, as the robot reports it.
#[derive(Serialize, ToSchema, Debug, Clone)]
pub struct Param {
    /// API name.
    name: &'static str,
    /// Unit of value, min and max.
    unit: &'static str,
    /// What it does.
    doc: &'static str,
    /// Current value.
    value: f64,
    /// Lowest allowed.
    min: f64,
    /// Highest allowed.
    max: f64,
    /// Writable.
    writable: bool,
}

fn to_json(info: &params::ParamInfo, v: &ParamValue) -> Param {
    let wide = |x: f32| x.to_string().parse::<f64>().unwrap_or(f64::NAN);
    Param {
        name: info.name,
        unit: info.unit,
        doc: info.doc,
        value: wide(v.value),
        min: wide(v.min),
        max: wide(v.max),
        writable: v.writable,
    }
}

/// Ask the robot for one parameter and read its answer (the `Param` it sends before `Done`).
async fn fetch(st: &AppState, info: &params::ParamInfo) -> Result<ParamValue, ApiError> {
    st.link.forget_param(info.id);
    robot(st, Command::GetParam { id: info.id }).await?;
    st.link
        .params
        .borrow()
        .get(&info.id.0)
        .copied()
        .ok_or_else(|| ApiError::Robot(format!("no value for {} after Done", info.name)))
}

/// Every parameter: each read from the robot once per link session, then served from what
/// the robot last said (its answers to `GetParam` and `SetParam`), so a viewer's reload sends
/// the robot nothing.
#[utoipa::path(get, path = "/robot/params", tag = "robot")]
async fn list(
    State(st): State<AppState>,
    who: Caller,
) -> Result<Reply<Vec<Param>>, Fails<{ VIEWER | ROBOT | BAD_GATEWAY }>> {
    who.require(Role::Viewer)?;
    let mut out = Vec::with_capacity(params::PARAMS.len());
    for info in params::PARAMS {
        let cached = st.link.params.borrow().get(&info.id.0).copied();
        let v = match cached {
            Some(v) => v,
            None => fetch(&st, info).await?,
        };
        out.push(to_json(info, &v));
    }
    Ok(Reply(out))
}

/// A parameter's new value.
#[derive(Deserialize, ToSchema, Debug)]
#[serde(deny_unknown_fields)]
pub struct SetParam {
    /// In the parameter's unit, within its limits.
    value: f64,
}

/// Write a parameter (needs the lease): checked against the robot's limits, then sent.
#[utoipa::path(put, path = "/robot/params/{name}", tag = "robot", request_body = SetParam,
    params(("name" = String, Path, description = "parameter name, as GET /robot/params lists it")))]
async fn set(
    State(st): State<AppState>,
    who: super::auth::LeaseHolder,
    ApiPath(name): ApiPath<String>,
    ApiJson(b): ApiJson<SetParam>,
) -> Result<Reply<Param>, Fails<{ LEASE | BODY | INPUT | NOT_FOUND | ROBOT | BAD_GATEWAY }>> {
    audited(&st, &who, "set_param", format!("{name} = {}", b.value), async {
        let info =
            params::by_name(&name).ok_or(ApiError::NotFound { what: format!("parameter {name:?}") })?;
        let cached = st.link.params.borrow().get(&info.id.0).copied();
        let current = match cached {
            Some(v) => v,
            None => fetch(&st, info).await?,
        };
        if !current.writable {
            return Err(ApiError::BadValue {
                field: "name".into(),
                expected: format!("{name} is read only"),
            });
        }
        let v = super::handlers::within("value", b.value, f64::from(current.min), f64::from(current.max))?;
        // The answer is the robot's value, never this request's: a robot may apply less than
        // asked (its own clamping, WIRE.md v3 "Parameters"), and its `Param` may be lost. So
        // the link's cached value is dropped, and read back from the robot after its `Done`.
        st.link.forget_param(info.id);
        robot(&st, Command::SetParam { id: info.id, value: v as f32 }).await?;
        let applied = fetch(&st, info).await?;
        Ok(to_json(info, &applied))
    })
    .await
}

pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(list)).routes(routes!(set))
}
