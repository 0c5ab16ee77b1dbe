//! The store's rows: what is written ([`Record`]) and what is read (one struct per table).

use super::*;

/// The tables every station's rows are in, parents first.
pub const TABLES: [&str; 11] = [
    "pipelines",
    "missions",
    "runs",
    "jobs",
    "events",
    "audit",
    "telemetry_1hz",
    "recordings",
    "observations",
    "run_coverage",
    "station_leases",
];

/// One thing to write.
#[derive(Debug, Serialize, serde::Deserialize)]
#[serde(tag = "record", rename_all = "snake_case")]
pub enum Record {
    /// A run starts, with the id the control task gave it (see [`Store::next_run_id`]).
    RunStarted {
        /// The run's id.
        id: RunId,
        /// The stored mission it runs; `None` for an ad-hoc one (a mission row is made).
        mission_id: Option<MissionId>,
        /// The mission's steps, as JSON.
        steps_json: String,
        /// When.
        at_ms: i64,
    },
    /// A run's state and checkpoint.
    RunState {
        /// Which run.
        run_id: RunId,
        /// Its state.
        state: RunState,
        /// The executor's checkpoint.
        checkpoint_json: String,
        /// When.
        at_ms: i64,
        /// Whether the run has ended.
        ended: bool,
    },
    /// Runs before `below` left running or paused (by a station that died) are interrupted:
    /// [`Store::recover`]'s marking, written in order with the records before it when the
    /// station started without its database.
    RunsInterrupted {
        /// The first run of the station that writes this.
        below: RunId,
        /// When.
        at_ms: i64,
    },
    /// An alarm or a robot event.
    Event(EventRow),
    /// A command and its outcome.
    Audit(AuditRow),
    /// An operator's observation in the main.
    Observation(ObservationRow),
    /// The station's current job, as set by an operator (JSON of [`crate::views::JobJson`]).
    JobSet {
        /// When.
        at_ms: i64,
        /// The job.
        job_json: String,
    },
    /// A run carries the job it was started under.
    RunJob {
        /// The run.
        run_id: RunId,
        /// The job.
        job_json: String,
    },
    /// One second of telemetry, summarised.
    Summary(SummaryRow),
    /// A metre of a run's coverage map, as it stands (written again while it changes).
    Coverage(CoverageRow),
    /// A recording file was opened.
    RecordingOpened {
        /// Its run.
        run_id: RunId,
        /// Its path.
        path: String,
        /// When.
        at_ms: i64,
    },
    /// A recording file was closed or repaired.
    RecordingClosed {
        /// Its path.
        path: String,
        /// When.
        at_ms: i64,
        /// Its size.
        bytes: i64,
        /// `closed` or `repaired`.
        state: RecordingState,
        /// Messages the file holds.
        messages: Option<i64>,
        /// Messages lost in its time (unknown for a repaired file).
        lost_messages: Option<i64>,
    },
    /// Answer once everything before this is committed (or at once with why it cannot be).
    #[serde(skip)]
    Flush(oneshot::Sender<Result<(), String>>),
}

impl Record {
    /// The record as the spool keeps it (JSON); none for a flush.
    pub(crate) fn to_spool(&self) -> Option<String> {
        if matches!(self, Record::Flush(_)) {
            return None;
        }
        serde_json::to_string(self).ok()
    }

    /// A record from the spool.
    pub(crate) fn from_spool(text: &str) -> Option<Record> {
        serde_json::from_str(text).ok()
    }
}

/// An event row (served as [`crate::views::EventJson`]).
#[derive(Debug, Clone, Serialize, serde::Deserialize, FromRow, PartialEq)]
pub struct EventRow {
    /// Its run, if one was in progress.
    pub run_id: Option<RunId>,
    /// When.
    pub at_ms: i64,
    /// `station`, `robot` or `winch`.
    pub source: String,
    /// Kind of event.
    pub kind: String,
    /// `raised`, `repeated`, `cleared` or `info`.
    pub phase: String,
    /// `info`, `warning`, `error` or `critical`.
    pub severity: String,
    /// Why, with the numbers.
    pub reason: String,
}

/// An observation by chainage (served as [`crate::views::ObservationJson`]).
#[derive(Debug, Clone, Serialize, serde::Deserialize, FromRow, PartialEq)]
pub struct ObservationRow {
    /// Its run.
    pub run_id: RunId,
    /// When it was made.
    pub at_ms: i64,
    /// Where in the main, m from the entrance.
    pub chainage_m: f64,
    /// What was seen: a [`crate::views::ObservationCode`]'s snake_case name.
    pub code: String,
    /// The operator's words (may be empty).
    pub note: String,
    /// Who made it (the token's name).
    pub who: String,
}

/// A metre of wall in a run's coverage map (MODEL.md, "Cleaning coverage"): its cells' effective
/// sweeps and what its sweeps were like, as one map fed them (`segment`).
#[derive(Debug, Clone, Serialize, serde::Deserialize, FromRow, PartialEq)]
pub struct CoverageRow {
    /// Its run.
    pub run_id: RunId,
    /// The map that fed it: the station clock's ms when it began (a restart into the run
    /// begins another; a run's segments add up).
    pub segment: i64,
    /// Which metre (bin of 1 m from the entrance).
    pub bin: i64,
    /// Effective sweeps per cell, one byte each.
    pub cells: Vec<u8>,
    /// Sweeps centred in the bin.
    pub sweeps: i64,
    /// Of those, with the jet on.
    pub jet_sweeps: i64,
    /// Of those, strong enough for the deposit.
    pub strong_sweeps: i64,
    /// Sum of the pressure at the wall over the jet's sweeps, bar.
    pub wall_sum_bar: f64,
    /// The robot's travel between its jet sweeps there, m, and the time it took, s.
    pub travel_m: f64,
    /// (See `travel_m`.)
    pub travel_s: f64,
    /// Sum of the arm's speed over the jet's sweeps, rpm.
    pub rpm_sum: f64,
    /// The farthest the robot had gone in this map, m.
    pub farthest_m: f64,
    /// When it was written.
    pub at_ms: i64,
}

impl CoverageRow {
    /// A map's bin as a row.
    pub fn of(run_id: RunId, segment: i64, p: &domain::coverage::Piece, farthest_m: f64, at_ms: i64) -> Self {
        CoverageRow {
            run_id,
            segment,
            bin: p.bin as i64,
            cells: p.cells.clone(),
            sweeps: i64::from(p.stat.sweeps),
            jet_sweeps: i64::from(p.stat.jet_sweeps),
            strong_sweeps: i64::from(p.stat.strong_sweeps),
            wall_sum_bar: f64::from(p.stat.wall_sum_bar),
            travel_m: f64::from(p.stat.travel_m),
            travel_s: f64::from(p.stat.travel_s),
            rpm_sum: f64::from(p.stat.rpm_sum),
            farthest_m,
            at_ms,
        }
    }

    /// Put a run's stored rows back into `map`: each metre as its latest map left it (a map
    /// fed after a restart began from what the earlier ones stored), the robot's reach with it.
    pub fn restore(map: &mut domain::coverage::CoverageMap, rows: &[CoverageRow]) {
        let mut latest: std::collections::BTreeMap<i64, &CoverageRow> = Default::default();
        for r in rows {
            let e = latest.entry(r.bin).or_insert(r);
            if r.segment > e.segment {
                *e = r;
            }
        }
        for r in latest.values() {
            map.add_piece(&r.piece());
        }
        if let Some(f) = rows.iter().map(|r| r.farthest_m).reduce(f64::max) {
            map.reach(f);
        }
    }

    /// The row as a map's bin.
    pub fn piece(&self) -> domain::coverage::Piece {
        let n = |v: i64| u32::try_from(v.max(0)).unwrap_or(u32::MAX);
        domain::coverage::Piece {
            bin: self.bin.max(0) as usize,
            cells: self.cells.clone(),
            stat: domain::coverage::BinStat {
                sweeps: n(self.sweeps),
                jet_sweeps: n(self.jet_sweeps),
                strong_sweeps: n(self.strong_sweeps),
                wall_sum_bar: self.wall_sum_bar as f32,
                travel_m: self.travel_m as f32,
                travel_s: self.travel_s as f32,
                rpm_sum: self.rpm_sum as f32,
            },
        }
    }
}

/// An audit row: who did what, and what came of it.
#[derive(Debug, Clone, Serialize, serde::Deserialize, FromRow, PartialEq, utoipa::ToSchema)]
pub struct AuditRow {
    /// When.
    pub at_ms: i64,
    /// Who (token name; `control` for the control loop itself).
    pub who: String,
    /// What.
    pub action: String,
    /// Its parameters.
    pub detail: String,
    /// How it ended.
    pub result: String,
}

/// One row of the 1 Hz summary.
#[derive(Debug, Clone, Serialize, serde::Deserialize, FromRow, PartialEq, utoipa::ToSchema)]
pub struct SummaryRow {
    /// The run.
    pub run_id: RunId,
    /// When.
    pub at_ms: i64,
    /// Chainage, m.
    pub chainage_m: f64,
    /// Speed, m/min.
    pub speed_m_min: f64,
    /// Winch tension, N.
    pub tension_n: Option<f64>,
    /// Payout, m.
    pub payout_m: Option<f64>,
    /// Traction available, N.
    pub traction_n: Option<f64>,
    /// Modelled load, N.
    pub load_n: Option<f64>,
    /// Margin, N.
    pub margin_n: Option<f64>,
    /// Slip, 0–1.
    pub slip_ratio: f64,
    /// Pitch, degrees.
    pub pitch_deg: f64,
    /// Roll, degrees.
    pub roll_deg: f64,
    /// The robot's supply voltage, V (`null` in rows older than migration 0005).
    pub supply_voltage_v: Option<f64>,
    /// The robot's power draw, W.
    pub supply_power_w: Option<f64>,
    /// Cleaning arm, rpm.
    pub arm_rpm: Option<f64>,
    /// Jet pressure, bar.
    pub jet_pressure_bar: Option<f64>,
}

/// A run as listed (served as [`crate::views::RunJson`]; its serde is for comparing stores).
#[derive(Debug, Clone, Serialize, FromRow, PartialEq)]
pub struct RunRow {
    /// Id.
    pub id: RunId,
    /// The mission it runs.
    pub mission_id: Option<MissionId>,
    /// State.
    pub state: RunState,
    /// Started.
    pub started_at_ms: i64,
    /// Ended.
    pub ended_at_ms: Option<i64>,
    /// The executor's checkpoint.
    pub checkpoint_json: Option<String>,
}

/// A stored pipeline.
#[derive(Debug, Clone, FromRow, PartialEq)]
pub struct PipelineRow {
    /// Id.
    pub id: PipelineId,
    /// Name.
    pub name: String,
    /// Its profile, in the TOML of `robot-stub --profile`.
    pub profile_toml: String,
    /// Created.
    pub created_at_ms: i64,
}

/// A stored mission.
#[derive(Debug, Clone, FromRow, PartialEq)]
pub struct MissionRow {
    /// Id.
    pub id: MissionId,
    /// Name.
    pub name: String,
    /// Its pipeline (none for an ad-hoc mission).
    pub pipeline_id: Option<PipelineId>,
    /// Its steps, as the API spells them.
    pub steps_json: String,
    /// Created.
    pub created_at_ms: i64,
}

/// A recording as listed.
#[derive(Debug, Clone, Serialize, FromRow, PartialEq, utoipa::ToSchema)]
pub struct RecordingRow {
    /// Id.
    pub id: RecordingId,
    /// Its run.
    pub run_id: RunId,
    /// File.
    pub path: String,
    /// Opened.
    pub started_at_ms: i64,
    /// Closed.
    pub ended_at_ms: Option<i64>,
    /// Size.
    pub bytes: Option<i64>,
    /// Its state.
    pub state: RecordingState,
    /// Messages the file holds (set when it is closed or repaired).
    pub messages: Option<i64>,
    /// Messages lost in its time: the recorder's queue full or a write that failed (set when
    /// it is closed; unknown for a file repaired after a crash).
    pub lost_messages: Option<i64>,
}

impl Record {
    /// The table the record goes to.
    pub fn table(&self) -> &'static str {
        match self {
            Record::RunStarted { .. } | Record::RunState { .. } | Record::RunsInterrupted { .. } => "runs",
            Record::Event(_) => "events",
            Record::Audit(_) => "audit",
            Record::Observation(_) => "observations",
            Record::JobSet { .. } => "jobs",
            Record::RunJob { .. } => "runs",
            Record::Summary(_) => "telemetry_1hz",
            Record::Coverage(_) => "run_coverage",
            Record::RecordingOpened { .. } | Record::RecordingClosed { .. } => "recordings",
            Record::Flush(_) => "",
        }
    }

    /// Dropped first when memory runs out while the disk is full.
    pub(super) fn expendable(&self) -> bool {
        matches!(self, Record::Summary(_) | Record::Event(_))
    }
}

impl crate::views::ObservationJson {
    /// A stored row, or none for a code this station does not know (a newer station's).
    pub fn of(r: &ObservationRow) -> Option<crate::views::ObservationJson> {
        Some(crate::views::ObservationJson {
            run_id: r.run_id,
            at_ms: r.at_ms,
            chainage_m: r.chainage_m,
            code: crate::views::ObservationCode::from_name(&r.code)?,
            note: r.note.clone(),
            who: r.who.clone(),
        })
    }
}

impl From<&EventRow> for crate::views::EventJson {
    fn from(e: &EventRow) -> Self {
        crate::views::EventJson {
            run_id: e.run_id,
            at_ms: e.at_ms,
            source: e.source.clone(),
            kind: e.kind.clone(),
            phase: e.phase.clone(),
            severity: e.severity.clone(),
            reason: e.reason.clone(),
        }
    }
}

impl From<&RunRow> for crate::views::RunJson {
    fn from(r: &RunRow) -> Self {
        let checkpoint =
            r.checkpoint_json.as_deref().and_then(|j| super::stored::checkpoint_from_json(j).ok());
        crate::views::RunJson {
            id: r.id,
            mission_id: r.mission_id,
            state: r.state,
            started_at_ms: r.started_at_ms,
            ended_at_ms: r.ended_at_ms,
            checkpoint: checkpoint.as_ref().map(crate::views::CheckpointJson::from),
        }
    }
}
