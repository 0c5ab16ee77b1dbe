//! The station's state at one instant, assembled in one place ([`StationState::of`]) for
//! `/status` and MQTT (the WebSocket sends the same parts: its sample and control messages
//! are made once for every client in `http/ws.rs`); and the other documents `/status` adds
//! to it.

use super::{ControlJson, LinkJson, TelemetryJson, WinchJson, at};
use crate::control::Snapshot;
use crate::ids::RunId;
use crate::link::{LinkStatus, TelemetrySample};
use serde::Serialize;
use std::collections::BTreeMap;

/// The station's state: the link, the latest telemetry and its age, the winch, the control
/// core.
#[derive(Serialize, utoipa::ToSchema)]
pub struct StationState {
    /// Station clock, s since start.
    pub station_time_s: f64,
    /// The link.
    pub link: LinkJson,
    /// Latest telemetry, `null` before the first sample.
    pub telemetry: Option<TelemetryJson>,
    /// Age of that sample on the station's clock, ms (to 0.1 ms).
    pub telemetry_age_ms: Option<f64>,
    /// The winch as measured and as commanded, `null` before its first reading.
    pub winch: Option<WinchJson>,
    /// The control core: winch mode, traction, active alarms, mission progress.
    pub control: ControlJson,
}

impl StationState {
    /// The state at `now` (station clock) from the link's status, its latest sample and the
    /// core's snapshot.
    pub fn of(
        now: protocol::Micros,
        link: &LinkStatus,
        sample: Option<&TelemetrySample>,
        snap: &Snapshot,
    ) -> Self {
        StationState {
            station_time_s: at(now.as_secs_f64(), 1e-3),
            link: link.into(),
            telemetry: sample.map(|s| TelemetryJson::from(&s.telemetry)),
            telemetry_age_ms: sample.map(|s| at(now.saturating_sub(s.received).as_secs_f64() * 1e3, 0.1)),
            winch: WinchJson::from_snapshot(snap),
            control: ControlJson::from(snap),
        }
    }

    /// The state now, read from the link's and the core's channels (each borrow cloned and
    /// released at once: two read guards of one watch alive together deadlock with a
    /// `send_replace` waiting between them).
    pub fn gather(
        now: protocol::Micros,
        link: &crate::link::LinkHandle,
        control: &crate::control_task::ControlHandle,
    ) -> Self {
        let status = link.status.borrow().clone();
        let sample = *link.telemetry.borrow();
        let snap = control.snapshot.borrow().clone();
        StationState::of(now, &status, sample.as_ref(), &snap)
    }
}

/// The database's writer as the operator sees it.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct StoreHealthJson {
    /// Why the last write failed, while writes fail (`null` once a batch commits again).
    pub error: Option<String>,
    /// Records waiting to be written, by table.
    pub waiting: BTreeMap<String, u64>,
    /// Records that could not be written and were dropped, by table, since the start.
    pub lost: BTreeMap<String, u64>,
    /// Failed write attempts since the start.
    pub write_failures: u64,
    /// Records waiting in the spool file for the database (a shared database only).
    pub spooled: u64,
    /// Why writes to the shared database are held (another live station took this station's
    /// id): what would be written waits in the spool.
    pub held: Option<String>,
}

/// The recorder's health (the same counts as `/metrics`).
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
    pub lost_messages_by_topic: BTreeMap<String, u64>,
}

impl From<crate::recorder::RecorderHealth> for RecorderJson {
    fn from(h: crate::recorder::RecorderHealth) -> Self {
        RecorderJson {
            error: h.error,
            written_messages: h.written,
            lost_messages: h.lost,
            lost_messages_by_topic: h.lost_by_topic.into_iter().map(|(t, n)| (t.to_owned(), n)).collect(),
        }
    }
}

/// Who holds the control lease.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct LeaseJson {
    /// Token name.
    pub holder: String,
    /// Why they took it.
    pub reason: String,
    /// Station clock when taken, s.
    pub since_s: f64,
}

/// A run as the API serves it.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct RunJson {
    /// Id.
    pub id: RunId,
    /// The mission it runs.
    pub mission_id: Option<crate::ids::MissionId>,
    /// State.
    pub state: crate::ids::RunState,
    /// Started, UNIX ms.
    pub started_at_ms: i64,
    /// Ended, UNIX ms.
    pub ended_at_ms: Option<i64>,
    /// Where its mission stood at its last checkpoint (`null`: none, or none readable).
    pub checkpoint: Option<CheckpointJson>,
}

/// Where a run's mission stood when it was last stored.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct CheckpointJson {
    /// The step then in progress, 0-based.
    pub step: usize,
    /// The mission's steps.
    pub steps: usize,
    /// `running`, `paused`, `aborted` or `completed`.
    pub state: &'static str,
    /// Within a clean step: the approach to its start was done.
    pub cleaning: bool,
    /// Why it was paused or ended.
    pub reason: Option<String>,
}

impl From<&crate::control::mission::Checkpoint> for CheckpointJson {
    fn from(c: &crate::control::mission::Checkpoint) -> Self {
        CheckpointJson {
            step: c.step,
            steps: c.steps.len(),
            state: c.state.name(),
            cleaning: c.cleaning,
            reason: c.reason.clone(),
        }
    }
}

/// One event of the log: an alarm's phase, a robot's event, a notice.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct EventJson {
    /// Its run, if one was in progress.
    pub run_id: Option<RunId>,
    /// When, UNIX ms.
    pub at_ms: i64,
    /// `station`, `robot` or `winch`.
    pub source: String,
    /// snake_case kind.
    pub kind: String,
    /// `raised`, `repeated`, `cleared` or `info`.
    pub phase: String,
    /// `info`, `warning`, `error` or `critical`.
    pub severity: String,
    /// Why, with the numbers.
    pub reason: String,
}
