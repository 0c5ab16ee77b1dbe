//! `GET /api/v1/status`: link state and statistics, the latest telemetry, the winch and the
//! control core, in the views of [`crate::views`].

use super::AppState;
use crate::link::LinkStatus;
use crate::views::{ControlJson, TelemetryJson, WinchJson};
use axum::{Json, extract::State};
use serde::Serialize;
use utoipa_axum::{router::OpenApiRouter, routes};

/// The whole status document.
#[derive(Serialize, utoipa::ToSchema)]
pub struct StatusJson {
    /// Station clock, s since start.
    pub station_time_s: f64,
    /// The link.
    #[schema(value_type = Object)]
    pub link: LinkStatus,
    /// Latest telemetry, `null` before the first sample.
    pub telemetry: Option<TelemetryJson>,
    /// Age of that sample on the station's clock, ms.
    pub telemetry_age_ms: Option<f64>,
    /// The winch as measured and as commanded, `null` before its first reading.
    pub winch: Option<WinchJson>,
    /// The control core: winch mode, traction, active alarms, mission progress.
    pub control: ControlJson,
    /// Recent alarm events, newest last.
    pub alarm_log: Vec<crate::views::AlarmJson>,
    /// Who holds the control lease.
    pub lease: Option<super::auth::LeaseHolder>,
    /// The database's writer: why writes fail (if they do), what waits, what was lost
    /// (`null` without a database).
    pub store: Option<crate::store::StoreHealth>,
    /// The MCAP recorder: messages written and lost since the station started, and why it
    /// cannot write (if it cannot); `null` without one.
    pub recorder: Option<RecorderJson>,
}

/// The recorder's health, as `/status` shows it (the same counts as `/metrics`).
#[derive(Serialize, utoipa::ToSchema)]
pub struct RecorderJson {
    /// The first write error since the last file was opened.
    pub error: Option<String>,
    /// Messages written since the station started.
    pub written_messages: u64,
    /// Messages lost since the station started: the writer behind, or a write that failed.
    pub lost_messages: u64,
    /// The losses by topic (`telemetry`, `raw_frames`, `winch`, `control`, `alarm`,
    /// `command`, `robot_event`, `log`).
    pub lost_messages_by_topic: std::collections::BTreeMap<String, u64>,
}

/// Link, robot telemetry, winch, traction, alarms and failsafes, mission progress (viewer).
#[utoipa::path(get, path = "/status", tag = "status",
    responses((status = 200, body = StatusJson), (status = 401, body = super::ErrorBody)))]
async fn status(
    State(st): State<AppState>,
    who: super::auth::Caller,
) -> Result<Json<StatusJson>, super::ApiError> {
    who.require(super::auth::Role::Viewer)?;
    let now = st.clock.now();
    let link = st.link.status.borrow().clone();
    let sample = *st.link.telemetry.borrow();
    // One borrow, cloned and released at once: two read guards of one watch alive together
    // deadlock with the control task's `send_replace` waiting between them.
    let snap = st.control.snapshot.borrow().clone();
    Ok(Json(StatusJson {
        station_time_s: now.as_secs_f64(),
        link,
        telemetry: sample.as_ref().map(|s| TelemetryJson::from(&s.telemetry)),
        telemetry_age_ms: crate::views::telemetry_age_ms(now, sample.as_ref()),
        winch: WinchJson::from_snapshot(&snap),
        control: ControlJson::from(&snap),
        alarm_log: st.control.alarms.borrow().recent.iter().map(crate::views::AlarmJson::from).collect(),
        lease: st.lease.get(),
        store: st.store.as_ref().map(crate::store::Store::health),
        recorder: st.recorder.as_ref().map(|r| {
            let h = r.health();
            RecorderJson {
                error: h.error,
                written_messages: h.written,
                lost_messages: h.lost,
                lost_messages_by_topic: h.lost_by_topic.into_iter().map(|(t, n)| (t.to_owned(), n)).collect(),
            }
        }),
    }))
}

/// `GET /status`.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(status))
}
