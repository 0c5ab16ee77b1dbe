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
    #[error("this needs the {need:?} role; the token has {have:?}")]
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
    /// No such thing.
    #[error("{what} not found")]
    NotFound {
        /// What.
        what: String,
    },
    /// The robot refused or did not answer.
    #[error("the robot did not carry it out: {0}")]
    Robot(String),
    /// Something broke inside.
    #[error("internal error")]
    Internal(String),
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = match &self {
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden { .. } => StatusCode::FORBIDDEN,
            ApiError::NoLease | ApiError::LeaseHeld { .. } => StatusCode::CONFLICT,
            ApiError::OutOfRange { .. } | ApiError::BadValue { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::NotFound { .. } => StatusCode::NOT_FOUND,
            ApiError::Robot(_) => StatusCode::BAD_GATEWAY,
            ApiError::Internal(e) => {
                tracing::error!("internal error: {e}");
                StatusCode::INTERNAL_SERVER_ERROR
            }
        };
        let mut body = json!({ "error": self.to_string() });
        match &self {
            ApiError::OutOfRange { field, value, min, max } => {
                body["field"] = json!(field);
                body["value"] = json!(value);
                body["min"] = json!(min);
                body["max"] = json!(max);
            }
            ApiError::LeaseHeld { holder } => body["holder"] = json!(holder),
            ApiError::BadValue { field, .. } => body["field"] = json!(field),
            _ => {}
        }
        let mut r = (status, Json(body)).into_response();
        if status == StatusCode::UNAUTHORIZED {
            r.headers_mut()
                .insert(axum::http::header::WWW_AUTHENTICATE, axum::http::HeaderValue::from_static("Bearer"));
        }
        r
    }
}
