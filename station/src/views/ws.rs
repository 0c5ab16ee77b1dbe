//! The WebSocket's messages: one tagged enum, described in the OpenAPI document (a schema per
//! message kind), the page's `switch` following it.

use super::{AlarmJson, ControlJson, EventJson, LeaseJson, LinkJson, TelemetryJson, WinchJson};
use serde::Serialize;

/// A message the station sends on `/ws`; `type` names its kind.
#[derive(Serialize, utoipa::ToSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum WsMessage {
    /// A new telemetry sample, at the client's rate; `skipped` samples came between it and the
    /// last one sent.
    Telemetry {
        /// Samples not sent since the last one.
        skipped: u64,
        /// When the station received it, UNIX ms on the station's clock (the time of events'
        /// `at_ms`; it runs fast with `--speedup`): the plots' time axis.
        received_at_ms: i64,
        /// The sample.
        telemetry: TelemetryJson,
    },
    /// The control core's state and the winch, at most once per tick when it changed.
    Control(ControlMessage),
    /// The link's state and the telemetry's age, twice a second.
    Link {
        /// Station clock, s since start.
        station_time_s: f64,
        /// The same instant, UNIX ms on the station's clock.
        at_ms: i64,
        /// Age of the latest sample, ms.
        telemetry_age_ms: Option<f64>,
        /// The link.
        link: LinkJson,
    },
    /// Alarm events as they are raised, repeated and cleared.
    Alarms {
        /// The new events, oldest first.
        alarms: Vec<AlarmJson>,
    },
    /// Events of the log as they happen (at connection: the latest of them), oldest first.
    Events {
        /// The new events.
        events: Vec<EventJson>,
    },
    /// The coverage of the run in progress, once a second while it changes: the metres whose
    /// share changed (`GET /runs/{id}/coverage` has all of them, and the gaps).
    Coverage(super::coverage::CoverageNews),
    /// Who holds the control lease: at connection and on every change.
    Lease {
        /// The holder (`null`: nobody).
        lease: Option<LeaseJson>,
    },
    /// The client fell behind: ticks it was not sent.
    Missed {
        /// How many.
        ticks: u64,
    },
    /// The answer to an e-stop sent on the socket.
    Estop {
        /// The command's result (`done`), when it went through.
        #[serde(skip_serializing_if = "Option::is_none")]
        result: Option<String>,
        /// Why it did not, in words.
        #[serde(skip_serializing_if = "Option::is_none")]
        error: Option<String>,
    },
    /// A message from the client that was refused, and why.
    Error {
        /// Why, in words.
        error: String,
    },
}

/// The control core's state with the winch.
#[derive(Serialize, utoipa::ToSchema)]
pub struct ControlMessage {
    /// The core.
    #[serde(flatten)]
    pub control: ControlJson,
    /// The winch, `null` before its first reading.
    pub winch: Option<WinchJson>,
}
