//! `GET /api/v1/health`: unauthenticated liveness for load balancers and scripts.

use super::AppState;
use axum::{Json, Router, routing::get};
use serde::Serialize;

#[derive(Serialize)]
struct Health {
    status: &'static str,
    version: &'static str,
    protocol_version: u16,
}

async fn health() -> Json<Health> {
    Json(Health {
        status: "ok",
        version: env!("CARGO_PKG_VERSION"),
        protocol_version: protocol::PROTOCOL_VERSION,
    })
}

pub fn router() -> Router<AppState> {
    Router::new().route("/health", get(health))
}
