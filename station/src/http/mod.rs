//! Everything web. Each resource module exposes `router()`; [`app`] merges them under
//! `/api/v1` and serves the dashboard at `/`.
//!
//! Invariant: handlers read state through handles and never touch the transport; JSON types
//! live here and are converted from wire types explicitly, with units in the field names.

pub mod auth;
mod control;
mod dashboard;
mod error;
mod health;
mod runs;
pub mod status;
mod ws;

pub use error::ApiError;

use crate::link::LinkHandle;
use axum::Router;
use robot_stub::clock::Clock;

/// What the handlers can reach.
#[derive(Clone)]
pub struct AppState {
    /// The link's published state and telemetry.
    pub link: LinkHandle,
    /// The control task's published state.
    pub control: crate::controller::ControlHandle,
    /// The configured tokens (hashes only).
    pub tokens: std::sync::Arc<auth::Tokens>,
    /// The control lease.
    pub lease: auth::Lease,
    /// The store, for the audit log.
    pub store: Option<crate::store::Store>,
    /// UNIX ms at the clock's zero (audit times).
    pub epoch_ms: i64,
    /// Length of the planned profile, m (chainage limits of missions).
    pub planned_length_m: f64,
    /// Cancelled at shutdown: WebSocket tasks end with it (graceful shutdown does not wait
    /// for them, and a client that never reads would hold its connection forever).
    pub shutdown: tokio_util::sync::CancellationToken,
    /// The station's clock (for ages of samples).
    pub clock: Clock,
}

/// The whole HTTP application.
pub fn app(state: AppState) -> Router {
    let api = Router::new()
        .merge(health::router())
        .merge(status::router())
        .merge(control::router())
        .merge(runs::router())
        .merge(ws::router());
    Router::new().nest("/api/v1", api).merge(dashboard::router()).with_state(state)
}
