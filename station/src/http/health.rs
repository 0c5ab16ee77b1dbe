//! `GET /api/v1/health`: unauthenticated liveness for load balancers and scripts.

use super::AppState;
use serde::Serialize;
use utoipa_axum::{router::OpenApiRouter, routes};

/// Liveness.
#[derive(Serialize, utoipa::ToSchema)]
pub struct Health {
    /// `ok`.
    status: &'static str,
    /// The station's version.
    version: &'static str,
    /// The tether protocol's version.
    protocol_version: u16,
}

/// Liveness (no token).
#[utoipa::path(get, path = "/health", tag = "meta", security(()))]
async fn health() -> super::answer::Reply<Health> {
    super::answer::Reply(Health {
        status: "ok",
        version: env!("CARGO_PKG_VERSION"),
        protocol_version: protocol::PROTOCOL_VERSION,
    })
}

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(health))
}
