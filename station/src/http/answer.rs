//! What a route answers, as types, so the OpenAPI document says what the handler returns.
//!
//! A handler returns `Result<Reply<T>, Fails<S>>` (or `Created<T>`, or one of the raw
//! answers below). utoipa's `auto_into_responses` reads that return type: `Reply<T>` is the
//! 200 with `T`'s schema, and `Fails<S>` is one response per status in the set `S`, built from
//! the bits below (`Fails<{ LEASE | BODY | ROBOT }>`). An error whose status is not in the
//! set is a bug: it fails the debug build's tests (an assertion in the conversion) and is
//! logged in a release build. What every route can answer before its handler runs (429 from
//! the rate limit, 503 when the connections are all taken) is part of each set through
//! [`API`] or [`SERVED`].

use super::{ApiError, ErrorBody};
use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use std::collections::BTreeMap;
use std::sync::Mutex;
use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, OneOfBuilder, Schema, Type};
use utoipa::openapi::{ContentBuilder, Ref, RefOr, ResponseBuilder};
use utoipa::{IntoResponses, ToSchema};

/// 401: no token, or one the station does not know.
pub const UNAUTHORIZED: u32 = 1 << 0;
/// 403: the token's role may not do this.
pub const FORBIDDEN: u32 = 1 << 1;
/// 404: no such thing.
pub const NOT_FOUND: u32 = 1 << 2;
/// 408: the body did not arrive in time.
pub const BODY_TIMEOUT: u32 = 1 << 3;
/// 409: refused in the present state.
pub const CONFLICT: u32 = 1 << 4;
/// 413: the body is larger than the limit.
pub const TOO_LARGE: u32 = 1 << 5;
/// 422: a field out of its limits or of the wrong kind.
pub const UNPROCESSABLE: u32 = 1 << 6;
/// 429: too many requests from this client.
pub const TOO_MANY: u32 = 1 << 7;
/// 500: a bug, logged.
pub const INTERNAL: u32 = 1 << 8;
/// 502: the robot's answer lacked something.
pub const BAD_GATEWAY: u32 = 1 << 9;
/// 503: the link, the database or a connection place is not there.
pub const UNAVAILABLE: u32 = 1 << 10;
/// 504: the robot did not answer.
pub const GATEWAY_TIMEOUT: u32 = 1 << 11;
/// 507: the records cannot be written.
pub const STORAGE: u32 = 1 << 12;

/// What any route outside the rate limit may answer before its handler: 503 when every
/// connection place is taken (an operator's request always passes).
pub const SERVED: u32 = UNAVAILABLE;
/// What any rate-limited route may answer before its handler: [`SERVED`] and 429.
pub const API: u32 = SERVED | TOO_MANY;
/// A route for any known token.
pub const VIEWER: u32 = API | UNAUTHORIZED;
/// A route for operators.
pub const OPERATOR: u32 = VIEWER | FORBIDDEN;
/// A route for the lease holder (409 when the lease is someone else's or not taken).
pub const LEASE: u32 = OPERATOR | CONFLICT;
/// A JSON body (checked fields, its size, its arrival).
pub const BODY: u32 = UNPROCESSABLE | TOO_LARGE | BODY_TIMEOUT;
/// A path parameter or a query that may not parse.
pub const INPUT: u32 = UNPROCESSABLE;
/// A command to the robot, through the control core or straight to the link: refused (409),
/// no link (503), no final answer (504).
pub const ROBOT: u32 = CONFLICT | UNAVAILABLE | GATEWAY_TIMEOUT;
/// The database: not reached yet (503), a full disk (507), a bug (500).
pub const STORE: u32 = UNAVAILABLE | STORAGE | INTERNAL;

/// Each status, its bit and what it means from this API (the body's `error` says it in
/// words; `field`, `min`, `max`, `code` and `reason` where they apply).
const STATUSES: [(u32, u16, &str); 13] = [
    (UNAUTHORIZED, 401, "no token, or one the station does not know (`code: unauthorized`)"),
    (FORBIDDEN, 403, "the token's role may not do this (`code: forbidden`)"),
    (NOT_FOUND, 404, "no such thing (`code: not_found`)"),
    (BODY_TIMEOUT, 408, "the body did not arrive within the limit (`code: body_timeout`, `max` in s)"),
    (
        CONFLICT,
        409,
        "refused in the present state: the lease is someone else's or not taken (`code: lease_held`, `no_lease`), the control core or the robot refused (`code` and `reason`), or busy",
    ),
    (TOO_LARGE, 413, "the body is larger than the limit (`code: too_large`, `field: body`, `max` in bytes)"),
    (
        UNPROCESSABLE,
        422,
        "a field out of its limits or of the wrong kind, named with its limits (`code: out_of_range` or `bad_value`, `field`, `min`, `max`)",
    ),
    (
        TOO_MANY,
        429,
        "too many requests from this client; `Retry-After` says when (`code: too_many_requests`)",
    ),
    (INTERNAL, 500, "a fault inside the station, logged (`code: internal`)"),
    (BAD_GATEWAY, 502, "the robot did not carry it out (`code: robot_error`)"),
    (
        UNAVAILABLE,
        503,
        "not there now, nothing was done: the link to the robot (`code: link_down`), the shared database (`database_unreachable`), a connection place (`capacity`) or a program this needs (`not_installed`)",
    ),
    (
        GATEWAY_TIMEOUT,
        504,
        "the robot did not give a final answer in time; it may or may not have acted (`code: no_answer`)",
    ),
    (STORAGE, 507, "the records cannot be written (a full disk): nothing was started (`code: storage`)"),
];

/// What a status means from this API.
pub fn meaning(status: u16) -> &'static str {
    STATUSES.iter().find(|(_, s, _)| *s == status).map_or("see the body", |(_, _, m)| m)
}

fn bit_of(status: StatusCode) -> u32 {
    STATUSES.iter().find(|(_, s, _)| *s == status.as_u16()).map_or(0, |(b, _, _)| *b)
}

/// The schemas the answers refer to, gathered as the document is built (a route's
/// `IntoResponses` has nowhere else to put them) and added to its components.
static SCHEMAS: Mutex<BTreeMap<String, RefOr<Schema>>> = Mutex::new(BTreeMap::new());

/// The schemas referred to so far, for the document's components.
pub fn referred_schemas() -> Vec<(String, RefOr<Schema>)> {
    let m = SCHEMAS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    m.iter().map(|(k, v)| (k.clone(), v.clone())).collect()
}

/// A body type an answer can carry: its schema, with what it refers to registered.
pub trait Body {
    /// The schema (a reference for a named component).
    fn schema() -> RefOr<Schema>;
}

/// A named body: a component of the document, referred to by name.
pub trait Component: ToSchema {}

/// Every named body a route answers with (a missing one does not compile).
macro_rules! components {
    ($($t:ty),* $(,)?) => {$(impl Component for $t {})*};
}

components!(
    ErrorBody,
    super::Outcome,
    super::control::Me,
    super::health::Health,
    super::missions::Mission,
    super::missions::Started,
    super::params::Param,
    super::pipelines::Pipeline,
    super::runs::RunDetail,
    super::status::StatusJson,
    crate::views::LeaseJson,
    crate::views::RunJson,
    crate::views::EventJson,
    crate::views::ObservationJson,
    crate::views::JobJson,
    crate::views::report::PassJson,
    crate::views::coverage::CoverageJson,
    super::coverage::Reclean,
    crate::sim::coverage_plan::CoveragePlan,
    crate::sim::dryrun::DryRun,
    crate::store::AuditRow,
    crate::store::SummaryRow,
    crate::store::RecordingRow,
);

impl<T: Component> Body for T {
    fn schema() -> RefOr<Schema> {
        let mut found = vec![(T::name().into_owned(), <T as utoipa::PartialSchema>::schema())];
        T::schemas(&mut found);
        let mut m = SCHEMAS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        for (name, s) in found {
            m.entry(name).or_insert(s);
        }
        Ref::from_schema_name(T::name()).into()
    }
}

impl<T: Body> Body for Vec<T> {
    fn schema() -> RefOr<Schema> {
        ArrayBuilder::new().items(T::schema()).build().into()
    }
}

impl<T: Body> Body for Option<T> {
    fn schema() -> RefOr<Schema> {
        Schema::OneOf(
            OneOfBuilder::new().item(ObjectBuilder::new().schema_type(Type::Null)).item(T::schema()).build(),
        )
        .into()
    }
}

impl Body for serde_json::Value {
    fn schema() -> RefOr<Schema> {
        ObjectBuilder::new().schema_type(Type::Object).build().into()
    }
}

fn json(description: &str, schema: RefOr<Schema>) -> RefOr<utoipa::openapi::Response> {
    ResponseBuilder::new()
        .description(description)
        .content("application/json", ContentBuilder::new().schema(Some(schema)).build())
        .build()
        .into()
}

/// 200 with `T` as JSON.
pub struct Reply<T>(pub T);

impl<T: serde::Serialize> IntoResponse for Reply<T> {
    fn into_response(self) -> Response {
        Json(self.0).into_response()
    }
}

impl<T: Body> IntoResponses for Reply<T> {
    fn responses() -> BTreeMap<String, RefOr<utoipa::openapi::Response>> {
        BTreeMap::from([("200".into(), json("done: the body is the answer", T::schema()))])
    }
}

/// 201 with the made thing as JSON.
pub struct Created<T>(pub T);

impl<T: serde::Serialize> IntoResponse for Created<T> {
    fn into_response(self) -> Response {
        (StatusCode::CREATED, Json(self.0)).into_response()
    }
}

impl<T: Body> IntoResponses for Created<T> {
    fn responses() -> BTreeMap<String, RefOr<utoipa::openapi::Response>> {
        BTreeMap::from([("201".into(), json("created: the body is what was made", T::schema()))])
    }
}

/// The errors a route may answer with: the statuses in `S` (bits of this module).
pub struct Fails<const S: u32>(pub ApiError);

impl<const S: u32> From<ApiError> for Fails<S> {
    fn from(e: ApiError) -> Self {
        let status = e.status();
        if S & bit_of(status) == 0 {
            // The document would be wrong: the route does not say it answers this.
            tracing::error!("a route answered {status}, which its document does not declare: {e}");
            debug_assert!(false, "undeclared {status}: {e}");
        }
        Fails(e)
    }
}

impl<const S: u32> IntoResponse for Fails<S> {
    fn into_response(self) -> Response {
        self.0.into_response()
    }
}

impl<const S: u32> IntoResponses for Fails<S> {
    fn responses() -> BTreeMap<String, RefOr<utoipa::openapi::Response>> {
        STATUSES
            .iter()
            .filter(|(bit, _, _)| S & bit != 0)
            .map(|(_, status, said)| (status.to_string(), json(said, ErrorBody::schema_ref())))
            .collect()
    }
}

impl ErrorBody {
    fn schema_ref() -> RefOr<Schema> {
        <ErrorBody as Body>::schema()
    }
}

/// Answers that are not JSON: a response built by the handler, documented by its kind.
macro_rules! raw {
    ($(#[$doc:meta] $name:ident => $status:literal, $said:literal, $mime:expr;)*) => {$(
        #[$doc]
        pub struct $name(pub Response);

        impl IntoResponse for $name {
            fn into_response(self) -> Response {
                self.0
            }
        }

        impl IntoResponses for $name {
            fn responses() -> BTreeMap<String, RefOr<utoipa::openapi::Response>> {
                let mut r = ResponseBuilder::new().description($said);
                let mime: Option<&str> = $mime;
                if let Some(m) = mime {
                    r = r.content(m, ContentBuilder::new().build());
                }
                BTreeMap::from([($status.into(), r.build().into())])
            }
        }
    )*};
}

raw! {
    /// 101: the WebSocket's upgrade.
    Upgrade => "101", "switching to the WebSocket protocol", None;
    /// 200: a file's bytes, as an attachment.
    Download => "200", "the file's bytes (MCAP), as an attachment", Some("application/octet-stream");
    /// 200: OpenMetrics text.
    OpenMetrics => "200", "OpenMetrics text", Some("application/openmetrics-text");
    /// 200: CSV text, as an attachment.
    CsvFile => "200", "CSV (a header row, then one row each)", Some("text/csv");
    /// 200: a PDF, as an attachment.
    PdfFile => "200", "the report as PDF (A4)", Some("application/pdf");
    /// 200: the OpenAPI document.
    Document => "200", "the OpenAPI document (3.1)", Some("application/json");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refs(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Object(m) => {
                if let Some(serde_json::Value::String(r)) = m.get("$ref") {
                    out.push(r.clone());
                }
                m.values().for_each(|v| refs(v, out));
            }
            serde_json::Value::Array(a) => a.iter().for_each(|v| refs(v, out)),
            _ => {}
        }
    }

    fn statuses(doc: &serde_json::Value, method: &str, path: &str) -> Vec<String> {
        let r = &doc["paths"][path][method]["responses"];
        r.as_object().unwrap_or_else(|| panic!("{method} {path}: {r}")).keys().cloned().collect()
    }

    #[test]
    fn a_routes_responses_are_those_its_return_type_names() {
        let doc = serde_json::to_value(super::super::openapi()).unwrap();
        // The drive: through the core to the robot (409, 503, 504), never 502.
        assert_eq!(
            statuses(&doc, "post", "/api/v1/robot/drive"),
            ["200", "401", "403", "408", "409", "413", "422", "429", "503", "504"]
        );
        // The e-stop is never rate-limited: no 429.
        assert_eq!(statuses(&doc, "post", "/api/v1/estop"), ["200", "401", "403", "409", "503", "504"]);
        assert_eq!(statuses(&doc, "get", "/api/v1/ws"), ["101", "401", "422", "429", "503"]);
        assert_eq!(statuses(&doc, "post", "/api/v1/missions")[0], "201");
        // Every reference is to a component the document holds.
        let mut found = Vec::new();
        refs(&doc, &mut found);
        assert!(found.len() > 50, "{} references", found.len());
        for r in found {
            let name = r.strip_prefix("#/components/schemas/").unwrap_or_else(|| panic!("{r}"));
            assert!(doc["components"]["schemas"].get(name).is_some(), "{r} is not in the components");
        }
    }

    #[test]
    #[should_panic(expected = "undeclared 504")]
    fn an_error_a_route_does_not_declare_is_a_bug_the_tests_find() {
        let _ = Fails::<VIEWER>::from(ApiError::NoAnswer { command: "drive".into(), reason: "lost".into() });
    }

    #[test]
    fn every_error_body_names_its_code() {
        let doc = serde_json::to_value(super::super::openapi()).unwrap();
        let required = &doc["components"]["schemas"]["ErrorBody"]["required"];
        assert!(required.as_array().is_some_and(|r| r.contains(&"code".into())), "{required}");
        for (e, code) in [
            (ApiError::OutOfRange { field: "rpm".into(), value: 40.0, min: 10.0, max: 30.0 }, "out_of_range"),
            (ApiError::BadValue { field: "mode".into(), expected: "auto".into() }, "bad_value"),
            (ApiError::LinkDown, "link_down"),
            (ApiError::Refused { code: "alarm_active".into(), reason: "held".into() }, "alarm_active"),
        ] {
            assert_eq!(e.body()["code"], code, "{e}");
        }
    }
}
