//! `GET /api/v1/status`: the station's state ([`crate::views::StationState`], the one
//! document the WebSocket and MQTT are cut from), with the alarm log, the lease and the
//! health of the database and the recorder.

use super::AppState;
use super::answer::{Fails, Reply, VIEWER};
use crate::views::{AlarmJson, LeaseJson, RecorderJson, StationState, StoreHealthJson};
use axum::extract::State;
use serde::Serialize;
use utoipa_axum::{router::OpenApiRouter, routes};

/// The whole status document.
#[derive(Serialize, utoipa::ToSchema)]
pub struct StatusJson {
    /// The station's state.
    #[serde(flatten)]
    pub state: StationState,
    /// Recent alarm events, newest last.
    pub alarm_log: Vec<AlarmJson>,
    /// Who holds the control lease.
    pub lease: Option<LeaseJson>,
    /// The database's writer: why writes fail (if they do), what waits, what was lost
    /// (`null` without a database).
    pub store: Option<StoreHealthJson>,
    /// The MCAP recorder: messages written and lost since the station started, and why it
    /// cannot write (if it cannot); `null` without one.
    pub recorder: Option<RecorderJson>,
}

/// Link, robot telemetry, winch, traction, alarms and failsafes, mission progress (viewer).
#[utoipa::path(get, path = "/status", tag = "status")]
async fn status(
    State(st): State<AppState>,
    who: super::auth::Caller,
) -> Result<Reply<StatusJson>, Fails<VIEWER>> {
    who.require(super::auth::Role::Viewer)?;
    Ok(Reply(StatusJson {
        state: StationState::gather(st.clock.now(), &st.link, &st.control),
        alarm_log: st.control.alarms.borrow().recent.iter().map(AlarmJson::from).collect(),
        lease: st.lease.get().as_ref().map(LeaseJson::from),
        store: st.store.as_ref().map(|s| s.health().into()),
        recorder: st.recorder.as_ref().map(|r| r.health().into()),
    }))
}

/// `GET /status`.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(status))
}
