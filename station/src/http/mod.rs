//! Everything web. Each resource module exposes `router()`; [`app`] merges them under
//! `/api/v1` and serves the dashboard at `/`.
//!
//! Invariant: handlers read state through handles and never touch the transport; JSON types
//! live here and are converted from wire types explicitly, with units in the field names.

mod dashboard;
mod health;
pub mod status;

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
    /// The station's clock (for ages of samples).
    pub clock: Clock,
}

/// The whole HTTP application.
pub fn app(state: AppState) -> Router {
    let api = Router::new().merge(health::router()).merge(status::router());
    Router::new().nest("/api/v1", api).merge(dashboard::router()).with_state(state)
}
