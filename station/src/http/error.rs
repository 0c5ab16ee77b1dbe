//! The HTTP layer's one error type: each variant is a status code and a JSON body that says
//! what is wrong (the field, its value and its limits for bad input). Internal errors are
//! logged and never shown.

use super::auth::Role;
use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde_json::json;

/// What a request can run into.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// No token, or an unknown one.
    #[error("a valid bearer token is required")]
    Unauthorized,
    /// The token's role is too low.
    #[error("this needs the {} role; the token has {}", need.name(), have.name())]
    Forbidden {
        /// Needed.
        need: Role,
        /// Had.
        have: Role,
    },
    /// Motion needs the control lease, which nobody holds.
    #[error("take the control lease first (POST /api/v1/control/lease)")]
    NoLease,
    /// Someone else holds the lease.
    #[error("the control lease is held by {holder}")]
    LeaseHeld {
        /// Who.
        holder: String,
    },
    /// A value out of its limits.
    #[error("{field} = {value} is outside {min}…{max}")]
    OutOfRange {
        /// The field, as the request names it.
        field: String,
        /// The value sent.
        value: f64,
        /// Lowest allowed.
        min: f64,
        /// Highest allowed.
        max: f64,
    },
    /// A value that is not one of those allowed.
    #[error("{field}: expected {expected}")]
    BadValue {
        /// The field.
        field: String,
        /// What is allowed.
        expected: String,
    },
    /// The request conflicts with what the station is doing (a run in progress, say).
    #[error("{0}")]
    Busy(String),
    /// The link to the robot is down: nothing was sent.
    #[error("the link to the robot is down; nothing was sent")]
    LinkDown,
    /// Too many requests from this client.
    #[error("too many requests; retry after {retry_after_s} s")]
    TooMany {
        /// Seconds.
        retry_after_s: u64,
    },
    /// No such thing.
    #[error("{what} not found")]
    NotFound {
        /// What.
        what: String,
    },
    /// The control core refused the command: nothing was sent.
    #[error("{reason}")]
    Refused {
        /// snake_case code (`mission_running`, `alarm_active`, …).
        code: String,
        /// Plain words.
        reason: String,
    },
    /// The robot refused the command: it executed nothing.
    #[error("the robot refused {command}: {reason}")]
    RobotRefused {
        /// The command, as the protocol names it.
        command: String,
        /// snake_case code of the robot's reason (`failsafe_active`, `out_of_range`, …).
        code: String,
        /// The robot's reason, in plain words.
        reason: String,
        /// The failsafes it names.
        failsafes: Vec<&'static str>,
    },
    /// The robot did not give a final answer in time (it may or may not have acted).
    #[error("the robot did not answer {command}: {reason}")]
    NoAnswer {
        /// The command, as the protocol names it.
        command: String,
        /// What happened, in plain words.
        reason: String,
    },
    /// The robot's answer lacked something expected.
    #[error("the robot did not carry it out: {0}")]
    Robot(String),
    /// The station's database cannot be written now (a full disk): nothing was changed, or
    /// what was is kept in memory and written when space returns, as the message says.
    #[error("{0}")]
    Storage(String),
    /// Something broke inside.
    #[error("internal error")]
    Internal(String),
    /// A request body beyond the limit.
    #[error("the request body is larger than {limit_bytes} bytes")]
    TooLarge {
        /// The limit, bytes.
        limit_bytes: usize,
    },
    /// A request body that did not arrive in time after its head.
    #[error("the request body did not arrive within {limit_s} s")]
    BodyTimeout {
        /// The limit, s.
        limit_s: u64,
    },
    /// The station is at a connection limit this caller's request cannot pass (an operator's
    /// request always passes).
    #[error("{0}")]
    Capacity(String),
    /// The shared database has not answered since the station started: what needs it (the
    /// stored missions, pipelines and records) waits (503, `database_unreachable`).
    #[error("{0}")]
    DatabaseAway(String),
    /// A program the station needs for this is not installed (Chromium for the PDF report).
    #[error("{0}")]
    NotInstalled(String),
}

/// The body of every error response.
#[derive(serde::Serialize, utoipa::ToSchema)]
pub struct ErrorBody {
    /// What is wrong, in words.
    pub error: String,
    /// The request field at fault (422).
    pub field: Option<String>,
    /// The value sent (422, out of range).
    pub value: Option<f64>,
    /// Lowest allowed (422, out of range).
    pub min: Option<f64>,
    /// Highest allowed (422, out of range).
    pub max: Option<f64>,
    /// Who holds the lease (409).
    pub holder: Option<String>,
    /// snake_case code of every error (`unauthorized`, `out_of_range`, `link_down`, …); a
    /// refusal's (409) is the control core's (`mission_running`, `alarm_active`, …) or the
    /// robot's (`failsafe_active`, `cause_persists`, …).
    pub code: String,
    /// Why it was refused, in plain words (409).
    pub reason: Option<String>,
    /// The robot's failsafes that a refusal names (409).
    pub failsafes: Option<Vec<String>>,
}

impl ApiError {
    /// The HTTP status of each error.
    pub(super) fn status(&self) -> StatusCode {
        match self {
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden { .. } => StatusCode::FORBIDDEN,
            ApiError::NoLease
            | ApiError::LeaseHeld { .. }
            | ApiError::Busy(_)
            | ApiError::Refused { .. }
            | ApiError::RobotRefused { .. } => StatusCode::CONFLICT,
            ApiError::NoAnswer { .. } => StatusCode::GATEWAY_TIMEOUT,
            ApiError::LinkDown => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::TooMany { .. } => StatusCode::TOO_MANY_REQUESTS,
            ApiError::OutOfRange { .. } | ApiError::BadValue { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::NotFound { .. } => StatusCode::NOT_FOUND,
            ApiError::Robot(_) => StatusCode::BAD_GATEWAY,
            ApiError::TooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::BodyTimeout { .. } => StatusCode::REQUEST_TIMEOUT,
            ApiError::Capacity(_) | ApiError::DatabaseAway(_) | ApiError::NotInstalled(_) => {
                StatusCode::SERVICE_UNAVAILABLE
            }
            ApiError::Storage(e) => {
                tracing::error!("storage: {e}");
                StatusCode::INSUFFICIENT_STORAGE
            }
            ApiError::Internal(e) => {
                tracing::error!("internal error: {e}");
                StatusCode::INTERNAL_SERVER_ERROR
            }
        }
    }

    /// The error's JSON body: `error` (the sentence), and what names its cause (`field`,
    /// limits, `code` and `reason`).
    pub(super) fn body(&self) -> serde_json::Value {
        let mut body = json!({ "error": self.to_string(), "code": self.code() });
        match self {
            ApiError::OutOfRange { field, value, min, max } => {
                body["field"] = json!(field);
                body["value"] = json!(value);
                body["min"] = json!(min);
                body["max"] = json!(max);
            }
            ApiError::LeaseHeld { holder } => {
                body["holder"] = json!(holder);
                body["reason"] = json!(self.to_string());
            }
            ApiError::NoLease => body["reason"] = json!(self.to_string()),
            ApiError::BadValue { field, .. } => body["field"] = json!(field),
            ApiError::TooLarge { limit_bytes } => {
                body["field"] = json!("body");
                body["max"] = json!(limit_bytes);
            }
            ApiError::BodyTimeout { limit_s } => {
                body["field"] = json!("body");
                body["max"] = json!(limit_s);
            }
            ApiError::Busy(why)
            | ApiError::Capacity(why)
            | ApiError::DatabaseAway(why)
            | ApiError::Storage(why)
            | ApiError::Refused { reason: why, .. } => body["reason"] = json!(why),
            ApiError::RobotRefused { reason, failsafes, .. } => {
                body["reason"] = json!(reason);
                body["failsafes"] = json!(failsafes);
            }
            _ => {}
        }
        body
    }
}

impl ApiError {
    /// Every error's snake_case code (a refusal's is the core's or the robot's own).
    fn code(&self) -> &str {
        match self {
            ApiError::Unauthorized => "unauthorized",
            ApiError::Forbidden { .. } => "forbidden",
            ApiError::NoLease => "no_lease",
            ApiError::LeaseHeld { .. } => "lease_held",
            ApiError::OutOfRange { .. } => "out_of_range",
            ApiError::BadValue { .. } => "bad_value",
            ApiError::Busy(_) => "busy",
            ApiError::LinkDown => "link_down",
            ApiError::TooMany { .. } => "too_many_requests",
            ApiError::NotFound { .. } => "not_found",
            ApiError::Refused { code, .. } | ApiError::RobotRefused { code, .. } => code,
            ApiError::NoAnswer { .. } => "no_answer",
            ApiError::Robot(_) => "robot_error",
            ApiError::Storage(_) => "storage",
            ApiError::Internal(_) => "internal",
            ApiError::TooLarge { .. } => "too_large",
            ApiError::BodyTimeout { .. } => "body_timeout",
            ApiError::Capacity(_) => "capacity",
            ApiError::DatabaseAway(_) => "database_unreachable",
            ApiError::NotInstalled(_) => "not_installed",
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        let body = self.body();
        let mut r = (status, Json(body)).into_response();
        if let ApiError::TooMany { retry_after_s } = &self {
            r.headers_mut().insert(axum::http::header::RETRY_AFTER, (*retry_after_s).into());
        }
        if matches!(self, ApiError::BodyTimeout { .. } | ApiError::Capacity(_)) {
            // The connection is not kept: its place goes to someone else.
            r.headers_mut()
                .insert(axum::http::header::CONNECTION, axum::http::HeaderValue::from_static("close"));
        }
        if status == StatusCode::UNAUTHORIZED {
            r.headers_mut()
                .insert(axum::http::header::WWW_AUTHENTICATE, axum::http::HeaderValue::from_static("Bearer"));
        }
        r
    }
}

/// `Json<T>` whose rejection is an [`ApiError`]: a 422 naming the field serde stopped at.
pub struct ApiJson<T>(pub T);

/// `Query<T>` whose rejection is an [`ApiError`].
pub struct ApiQuery<T>(pub T);

/// `Path<T>` whose rejection is an [`ApiError`].
pub struct ApiPath<T>(pub T);

/// serde's message, as axum words it, split into the field it names and the whole text:
/// `steps[0].speed_m_min: invalid type …` or `missing field `speed_m_min``.
fn field_of(text: &str) -> (String, String) {
    let text = text.split_once("target type: ").map_or(text, |(_, rest)| rest).to_string();
    let named = |t: &str| t.split('`').nth(1).map(str::to_owned);
    let field = match text.split_once(": ") {
        Some((path, rest)) if !path.contains(' ') => match named(rest) {
            // An unknown field is already the path's last segment (`x: unknown field `x``).
            Some(f)
                if rest.starts_with("unknown field") && (path == f || path.ends_with(&format!(".{f}"))) =>
            {
                path.to_owned()
            }
            Some(f) if rest.starts_with("missing field") || rest.starts_with("unknown field") => {
                format!("{path}.{f}")
            }
            _ => path.to_owned(),
        },
        _ if text.starts_with("missing field") || text.starts_with("unknown field") => {
            named(&text).unwrap_or_default()
        }
        _ => String::new(),
    };
    // What follows the field's path, in plain words.
    let said = match text.split_once(": ") {
        Some((path, rest)) if !path.contains(' ') => rest,
        _ => text.as_str(),
    };
    (if field.is_empty() { "body".into() } else { field }, plain(said))
}

/// serde's words for what is wrong, as the rest of a sentence "FIELD: expected …": what is
/// allowed and what came, without Rust's type names, the field again or where in the text.
fn plain(said: &str) -> String {
    let said = said.split(" at line ").next().unwrap_or(said).trim();
    let quoted = |t: &str| -> Vec<String> { t.split('`').skip(1).step_by(2).map(str::to_owned).collect() };
    if let Some(r) = said.strip_prefix("unknown field ") {
        let names = quoted(r);
        return match names.get(1..).filter(|a| !a.is_empty()) {
            Some(allowed) => format!("no such field (the fields here: {})", allowed.join(", ")),
            None => "no such field here".into(),
        };
    }
    if said.starts_with("missing field ") {
        return "a value (it is required)".into();
    }
    if let Some(r) = said.strip_prefix("unknown variant ") {
        let names = quoted(r);
        let got = names.first().cloned().unwrap_or_default();
        return format!("one of {} (not {got})", names.get(1..).unwrap_or_default().join(", "));
    }
    let typed = said.strip_prefix("invalid type: ").or_else(|| said.strip_prefix("invalid value: "));
    if let Some((got, want)) = typed.and_then(|r| r.split_once(", expected ")) {
        return format!("{}, not {}", kind_words(want), got_words(got));
    }
    said.to_owned()
}

/// A type as serde names it (Rust's), in words.
fn kind_words(rust: &str) -> String {
    let t = rust.trim();
    match t {
        "f64" | "f32" | "a number" => "a number".into(),
        "u8" | "u16" | "u32" | "u64" | "usize" => "a whole number ≥ 0".into(),
        "i8" | "i16" | "i32" | "i64" | "isize" => "a whole number".into(),
        "a boolean" | "bool" => "true or false".into(),
        "a string" | "a borrowed string" => "text".into(),
        "a sequence" => "a list".into(),
        _ if t.starts_with("struct ") || t == "a map" => "an object".into(),
        _ if t.contains("enum ") => "an object of one of the kinds the API lists".into(),
        _ => t.replace('`', ""),
    }
}

/// What came, as serde names it (`string "x"`, `integer `5``, `null`), in words.
fn got_words(got: &str) -> String {
    let got = got.trim().replace('`', "");
    for (serde, words) in
        [("string ", "the text "), ("integer ", ""), ("floating point ", ""), ("boolean ", "")]
    {
        if let Some(v) = got.strip_prefix(serde) {
            return format!("{words}{v}");
        }
    }
    match got.as_str() {
        "sequence" => "a list".into(),
        "map" => "an object".into(),
        other => other.into(),
    }
}

impl<S: Send + Sync, T: serde::de::DeserializeOwned> axum::extract::FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;
    async fn from_request(req: axum::extract::Request, state: &S) -> Result<Self, ApiError> {
        use axum::extract::rejection::JsonRejection;
        let json = req
            .headers()
            .get(axum::http::header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .map(|v| v.split(';').next().unwrap_or("").trim().to_ascii_lowercase())
            .is_some_and(|m| {
                m == "application/json" || (m.starts_with("application/") && m.ends_with("+json"))
            });
        if !json {
            return Err(ApiError::BadValue {
                field: "content-type".into(),
                expected: "application/json".into(),
            });
        }
        let bytes = match axum::body::Bytes::from_request(req, state).await {
            Ok(b) => b,
            // (The limit is named by the layer that knows it: `http::json_413`.)
            Err(e) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                return Err(ApiError::TooLarge { limit_bytes: 0 });
            }
            Err(e) => return Err(ApiError::BadValue { field: "body".into(), expected: e.body_text() }),
        };
        // Every body of this API is an object: serde would take a struct from an array too.
        if bytes.iter().find(|b| !b.is_ascii_whitespace()) != Some(&b'{') {
            return Err(ApiError::BadValue {
                field: "body".into(), expected: "a JSON object ({…})".into()
            });
        }
        match Json::<T>::from_bytes(&bytes) {
            Ok(Json(v)) => Ok(ApiJson(v)),
            Err(JsonRejection::JsonDataError(e)) => {
                let (field, text) = field_of(&e.body_text());
                Err(ApiError::BadValue { field, expected: text })
            }
            Err(JsonRejection::JsonSyntaxError(e)) => Err(ApiError::BadValue {
                field: "body".into(),
                expected: format!("valid JSON ({})", e.body_text()),
            }),
            Err(JsonRejection::MissingJsonContentType(_)) => {
                Err(ApiError::BadValue { field: "content-type".into(), expected: "application/json".into() })
            }
            Err(JsonRejection::BytesRejection(e)) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                // (The limit is named by the layer that knows it: `http::json_413`.)
                Err(ApiError::TooLarge { limit_bytes: 0 })
            }
            Err(JsonRejection::BytesRejection(e)) => {
                Err(ApiError::BadValue { field: "body".into(), expected: e.body_text() })
            }
            Err(e) => Err(ApiError::BadValue { field: "body".into(), expected: e.body_text() }),
        }
    }
}

impl<S: Send + Sync, T: serde::de::DeserializeOwned> axum::extract::FromRequestParts<S> for ApiQuery<T> {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut axum::http::request::Parts, state: &S) -> Result<Self, ApiError> {
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Query(v)) => Ok(ApiQuery(v)),
            Err(e) => {
                let text = e.body_text();
                let text = text.split_once("query string: ").map_or(text.as_str(), |(_, r)| r).to_owned();
                let (field, said) = match text.split_once(": ") {
                    Some((f, rest)) if !f.contains(' ') => (f.to_owned(), rest.to_owned()),
                    _ => ("query".to_owned(), text.clone()),
                };
                Err(ApiError::BadValue { field, expected: plain(&said) })
            }
        }
    }
}

impl<S: Send + Sync, T: serde::de::DeserializeOwned + Send> axum::extract::FromRequestParts<S>
    for ApiPath<T>
{
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut axum::http::request::Parts, state: &S) -> Result<Self, ApiError> {
        match axum::extract::Path::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Path(v)) => Ok(ApiPath(v)),
            Err(e) => {
                // axum's "Invalid URL: Cannot parse `abc` to a `i64`", in words.
                let text = e.body_text();
                let expected = match text.split_once("Cannot parse `") {
                    Some((_, r)) => {
                        let mut parts = r.split('`');
                        let got = parts.next().unwrap_or_default();
                        let kind = parts.nth(1).unwrap_or_default();
                        let got = if got.is_empty() { "nothing".to_owned() } else { format!("\"{got}\"") };
                        format!("{} in the path, not {got}", kind_words(kind))
                    }
                    None => plain(&text),
                };
                Err(ApiError::BadValue { field: "path".into(), expected })
            }
        }
    }
}

#[cfg(test)]
mod tests;
