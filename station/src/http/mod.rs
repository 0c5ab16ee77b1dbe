//! Everything web. Each resource module exposes an `OpenApiRouter` whose routes are
//! registered with `utoipa_axum::routes!`, so a route and its OpenAPI entry are one
//! declaration; [`api`] merges them under `/api/v1`, [`app`] adds the dashboard and the
//! layers (request size and rate limits, HTTP metrics, CORS when configured).
//!
//! Invariant: handlers read state through handles and never touch the transport; the request
//! and response bodies are typed here (the JSON views of wire and core types are in
//! [`crate::views`]), with units in the field names.
//! The emergency stop is outside the rate limit: it must never be refused for being busy.

mod answer;
pub mod auth;
mod control;
mod coverage;
mod dashboard;
mod error;
mod handlers;
mod health;
mod job;
mod metrics;
mod missions;
mod observations;
mod params;
mod pipelines;
mod report;
mod report_pdf;
mod robot;
mod runs;
pub mod serve;
pub mod status;
pub mod ws;

pub use error::{ApiError, ErrorBody};
pub use metrics::HttpMetrics;
pub use missions::{ApiStep, validate as validate_steps};

use crate::link::LinkHandle;
use axum::Router;
use clock::Clock;
use serde::Serialize;
use std::sync::Arc;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;

/// What the handlers can reach.
#[derive(Clone)]
pub struct AppState {
    /// The link's published state and telemetry.
    pub link: LinkHandle,
    /// The control task's published state.
    pub control: crate::control_task::ControlHandle,
    /// The configured tokens (hashes only).
    pub tokens: Arc<auth::Tokens>,
    /// The control lease.
    pub lease: auth::Lease,
    /// The store, for the audit log.
    pub store: Option<crate::store::Store>,
    /// The records' timeline (audit times).
    pub timeline: crate::ids::Timeline,
    /// Cancelled at shutdown: WebSocket tasks end with it (graceful shutdown does not wait
    /// for them, and a client that never reads would hold its connection forever).
    pub shutdown: tokio_util::sync::CancellationToken,
    /// The station's clock (for ages of samples).
    pub clock: Clock,
    /// Request counters for `/metrics`.
    pub http: Arc<HttpMetrics>,
    /// Where the recorder's health is read (for `/metrics`).
    pub recorder: Option<crate::recorder::Recorder>,
    /// The robot's parameters and the control core's configuration, for dry runs.
    pub planning: Arc<Planning>,
    /// The SCADA bridge's counters (for `/metrics`), when it runs.
    pub mqtt: Option<Arc<crate::mqtt::MqttStats>>,
    /// Where this station's HTTP listens (its report printer opens the report page there).
    pub http_addr: std::net::SocketAddr,
    /// What the WebSocket's clients share.
    pub ws: Arc<ws::WsShared>,
    /// The Foxglove live server's counters (none without `--foxglove`).
    pub live: Option<Arc<crate::live::LiveStats>>,
}

/// What a dry run plans with: the robot's parameters and the station's control configuration.
#[derive(Debug, Clone, Default)]
pub struct Planning {
    /// The robot.
    pub params: domain::model::Params,
    /// The control core's thresholds, gains and the tether's conductors.
    pub control: crate::control::ControlConfig,
    /// The jet head and what each deposit needs (the cleaning coverage).
    pub jet: domain::coverage::JetHead,
}

/// Limits of the HTTP side.
#[derive(Debug, Clone)]
pub struct HttpLimits {
    /// Largest request body, bytes.
    pub max_body_bytes: usize,
    /// Sustained requests per second per client (token, or peer address without one).
    pub requests_per_s: u32,
    /// Burst allowed above the sustained rate.
    pub burst: u32,
    /// Origins allowed to call the API from a browser; empty: CORS off (same origin only).
    pub cors_origins: Vec<String>,
}

impl Default for HttpLimits {
    fn default() -> Self {
        HttpLimits { max_body_bytes: 64 * 1024, requests_per_s: 50, burst: 100, cors_origins: Vec::new() }
    }
}

/// A command's outcome.
#[derive(Serialize, utoipa::ToSchema, Debug)]
pub struct Outcome {
    /// `done` (the robot carried it out), `set`, `cleared`, `released`, `paused`, …
    pub result: String,
}

impl Outcome {
    fn new(r: &str) -> Outcome {
        Outcome { result: r.into() }
    }
}

/// The store, for handlers that read or write it.
fn store(st: &AppState) -> Result<&crate::store::Store, ApiError> {
    let db = st.store.as_ref().ok_or_else(|| ApiError::Internal("no store".into()))?;
    if !db.reached() {
        // (Answered at once, not after the pool's 10 s for each request.)
        return Err(ApiError::DatabaseAway(
            "the shared database has not answered since the station started: stored missions, pipelines and \
             records wait for it (the robot is driven by hand meanwhile, and every record waits in the spool)"
                .into(),
        ));
    }
    Ok(db)
}

/// The store, for a handler that writes to it directly (not through the writer): refused
/// while its writes are held (another live station has this station's id), so nothing lands
/// under a contested id.
fn store_for_writes(st: &AppState) -> Result<&crate::store::Store, ApiError> {
    let db = store(st)?;
    if let Some(why) = db.health().held {
        return Err(ApiError::DatabaseAway(why));
    }
    Ok(db)
}

/// An error the caller cannot act on: logged, answered with 500.
/// Every 413 in the API's JSON naming the limit: the body limit's own (a declared length
/// beyond it, answered before any handler) and a handler's (a chunked body that grew beyond it).
async fn json_413(
    axum::extract::State(limit_bytes): axum::extract::State<usize>,
    r: axum::response::Response,
) -> axum::response::Response {
    use axum::response::IntoResponse;
    if r.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::TooLarge { limit_bytes }.into_response()
    } else {
        r
    }
}

fn internal(e: impl std::fmt::Display) -> ApiError {
    let said = e.to_string();
    // A full disk (SQLITE_FULL, 13) or a failing one (SQLITE_IOERR, 10) is the station's
    // storage, not a bug: 507 with sqlite's words, so an operator knows what to free.
    if said.contains("database or disk is full")
        || said.contains("disk I/O error")
        || said.contains("cannot be written now")
    {
        ApiError::Storage(said)
    } else {
        ApiError::Internal(said)
    }
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "Water-main cleaning robot: surface station",
        description = "Operators' API. Bearer tokens with roles viewer < operator < admin; motion and \
            winch commands need the control lease (POST /api/v1/control/lease); POST /api/v1/estop \
            needs only the operator role. Errors are JSON naming the field, the value and the limit.",
    ),
    modifiers(&Bearer),
    security(("bearer" = [])),
    // The WebSocket's messages (`GET /ws`), a schema per kind.
    components(schemas(crate::views::WsMessage)),
)]
struct Doc;

struct Bearer;

impl utoipa::Modify for Bearer {
    fn modify(&self, doc: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        doc.components.get_or_insert_with(Default::default).add_security_scheme(
            "bearer",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
        );
    }
}

/// The API routes under `/api/v1`, in two parts: rate-limited, and never limited (the
/// emergency stop, health).
fn api_parts() -> (OpenApiRouter<AppState>, OpenApiRouter<AppState>) {
    let limited = OpenApiRouter::new()
        .merge(status::router())
        .merge(control::router())
        .merge(robot::router())
        .merge(missions::router())
        .merge(pipelines::router())
        .merge(runs::router())
        .merge(observations::router())
        .merge(report::router())
        .merge(coverage::router())
        .merge(report_pdf::router())
        .merge(job::router())
        .merge(params::router())
        .merge(metrics::router())
        .merge(ws::router())
        .routes(utoipa_axum::routes!(openapi_json));
    let unlimited = OpenApiRouter::new().merge(health::router()).merge(control::estop_router());
    (limited, unlimited)
}

/// The OpenAPI document of every route the app serves.
pub fn openapi() -> utoipa::openapi::OpenApi {
    let (limited, unlimited) = api_parts();
    let mut doc = OpenApiRouter::with_openapi(Doc::openapi())
        .nest("/api/v1", limited.merge(unlimited))
        .merge(dashboard::router())
        .into_openapi();
    // The schemas the routes' answers refer to (gathered as their responses were built).
    let components = doc.components.get_or_insert_with(Default::default);
    for (name, schema) in answer::referred_schemas() {
        components.schemas.entry(name).or_insert(schema);
    }
    describe_responses(&mut doc);
    doc
}

/// Every response gets its description (OpenAPI requires one): a status means the same on
/// every route, so it is said once ([`answer::meaning`]), unless the route said more.
fn describe_responses(doc: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::RefOr;
    for item in doc.paths.paths.values_mut() {
        let ops = [
            &mut item.get,
            &mut item.put,
            &mut item.post,
            &mut item.delete,
            &mut item.options,
            &mut item.head,
            &mut item.patch,
            &mut item.trace,
        ];
        for op in ops.into_iter().flatten() {
            for (status, r) in op.responses.responses.iter_mut() {
                if let RefOr::T(r) = r
                    && r.description.is_empty()
                {
                    r.description = status.parse().map_or("see the body", answer::meaning).into();
                }
            }
        }
    }
}

/// This document (OpenAPI 3.1).
#[utoipa::path(get, path = "/openapi.json", tag = "meta", security(()))]
async fn openapi_json() -> answer::Document {
    use axum::response::IntoResponse;
    static DOC: std::sync::OnceLock<utoipa::openapi::OpenApi> = std::sync::OnceLock::new();
    answer::Document(axum::Json(DOC.get_or_init(openapi).clone()).into_response())
}

/// The whole HTTP application.
pub fn app(state: AppState, limits: &HttpLimits) -> Router {
    use tower_governor::GovernorLayer;
    use tower_governor::governor::GovernorConfigBuilder;
    let (limited, unlimited) = api_parts();
    let (limited, _) = limited.split_for_parts();
    let (unlimited, _) = unlimited.split_for_parts();
    let period = std::time::Duration::from_secs_f64(1.0 / f64::from(limits.requests_per_s.max(1)));
    let governor = GovernorConfigBuilder::default()
        .period(period)
        .burst_size(limits.burst.max(1))
        .key_extractor(metrics::ClientKey(state.tokens.clone()))
        .finish()
        .expect("rate and burst are positive");
    // Peers' buckets are forgotten once full again, so the state stays bounded by the peers
    // seen in the last minute.
    let limiter = governor.limiter().clone();
    let stop = state.shutdown.clone();
    if let Ok(rt) = tokio::runtime::Handle::try_current() {
        rt.spawn(async move {
            loop {
                tokio::select! {
                    _ = tokio::time::sleep(std::time::Duration::from_secs(60)) => limiter.retain_recent(),
                    _ = stop.cancelled() => return,
                }
            }
        });
    }
    let governor = GovernorLayer::new(governor).error_handler(|e| {
        use axum::response::IntoResponse;
        let retry_after_s = match e {
            tower_governor::GovernorError::TooManyRequests { wait_time, .. } => wait_time.max(1),
            _ => 1,
        };
        ApiError::TooMany { retry_after_s }.into_response()
    });
    let api = limited.layer(governor).merge(unlimited);
    let (site, _) = dashboard::router().split_for_parts();
    let mut app = Router::new()
        .nest("/api/v1", api)
        .merge(site)
        .layer(axum::middleware::from_fn_with_state(state.http.clone(), metrics::count))
        .layer(axum::middleware::from_fn_with_state(state.tokens.clone(), serve::gate))
        .layer(tower_http::limit::RequestBodyLimitLayer::new(limits.max_body_bytes))
        .layer(axum::middleware::map_response_with_state(limits.max_body_bytes, json_413));
    if !limits.cors_origins.is_empty() {
        let origins: Vec<_> = limits.cors_origins.iter().filter_map(|o| o.parse().ok()).collect();
        app = app.layer(
            tower_http::cors::CorsLayer::new()
                .allow_origin(origins)
                .allow_methods(tower_http::cors::Any)
                .allow_headers([axum::http::header::AUTHORIZATION, axum::http::header::CONTENT_TYPE]),
        );
    }
    app.with_state(state)
}

#[cfg(test)]
mod tests {
    /// What `control::text` accepts, as the OpenAPI schemas say it (a literal in each field's
    /// attribute): at least one character that is not white space, and no control character
    /// or bidirectional override anywhere.
    const TEXT_PATTERN: &str = "^[^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*[^\\s\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069][^\\u0000-\\u001f\\u007f-\\u009f\\u200e\\u200f\\u061c\\u202a-\\u202e\\u2066-\\u2069]*$";

    fn schemas(doc: &serde_json::Value, out: &mut Vec<(String, serde_json::Value)>, at: &str) {
        match doc {
            serde_json::Value::Object(m) => {
                if m.contains_key("maxLength") {
                    out.push((at.to_owned(), doc.clone()));
                }
                for (k, v) in m {
                    schemas(v, out, &format!("{at}/{k}"));
                }
            }
            serde_json::Value::Array(a) => a.iter().for_each(|v| schemas(v, out, at)),
            _ => {}
        }
    }

    #[test]
    fn every_typed_text_field_declares_the_limits_and_the_pattern_the_handlers_check() {
        let doc = serde_json::to_value(super::openapi()).unwrap();
        let mut found = Vec::new();
        schemas(&doc, &mut found, "");
        let names: Vec<&str> = found.iter().map(|(at, _)| at.rsplit('/').next().unwrap()).collect();
        for field in ["reason", "name", "override_reason"] {
            assert!(names.contains(&field), "{field} has no maxLength in {names:?}");
        }
        for (at, s) in &found {
            assert_eq!(s["minLength"], 1, "{at}");
            let max = s["maxLength"].as_u64().unwrap() as usize;
            let expected = if at.ends_with("/name") {
                super::handlers::NAME_MAX_CHARS
            } else {
                super::handlers::REASON_MAX_CHARS
            };
            assert_eq!(max, expected, "{at}");
            assert_eq!(s["pattern"], TEXT_PATTERN, "{at}");
        }
    }

    #[test]
    fn a_failsafe_clear_declares_the_names_the_handler_takes() {
        let doc = serde_json::to_value(super::openapi()).unwrap();
        let list = &doc["components"]["schemas"]["ClearFailsafes"]["properties"]["failsafes"];
        let names: Vec<&str> = protocol::Failsafes::NAMES.iter().map(|(_, n)| *n).collect();
        assert_eq!(list["items"]["enum"], serde_json::json!(names), "{list}");
        assert_eq!(list["minItems"], 1, "{list}");
        assert!(
            doc["components"]["schemas"]["ClearFailsafes"]["required"]
                .as_array()
                .is_some_and(|r| r.contains(&serde_json::json!("failsafes"))),
            "{}",
            doc["components"]["schemas"]["ClearFailsafes"]
        );
    }

    #[test]
    fn every_response_has_a_description_and_every_path_parameter_may_be_refused() {
        let doc = serde_json::to_value(super::openapi()).unwrap();
        for (path, item) in doc["paths"].as_object().unwrap() {
            for (method, op) in item.as_object().unwrap() {
                for (status, r) in op["responses"].as_object().unwrap() {
                    assert!(
                        r["description"].as_str().is_some_and(|d| !d.is_empty()),
                        "{method} {path} {status}"
                    );
                }
                if path.contains('{') {
                    assert!(op["responses"].get("422").is_some(), "{method} {path} documents no 422");
                }
                for p in op["parameters"].as_array().into_iter().flatten() {
                    if p["in"] == "path" {
                        let name = p["name"].as_str().unwrap();
                        assert!(
                            path.contains(&format!("{{{name}}}")),
                            "{method} {path}: {name} is not in the path"
                        );
                    }
                }
            }
        }
    }
}
