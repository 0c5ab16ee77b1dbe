//! Typed ids and stored states, and the one timeline between the station's clock and the
//! records' UNIX milliseconds. An id is its own type (a run id cannot be passed where a
//! mission id is meant); a state is an enum stored and served as its snake_case word.

use clock::Clock;
use protocol::Micros;
use serde::{Deserialize, Serialize};

macro_rules! id {
    ($(#[$doc:meta])* $name:ident) => {
        $(#[$doc])*
        #[derive(
            Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
            sqlx::Type, utoipa::ToSchema,
        )]
        #[serde(transparent)]
        #[sqlx(transparent)]
        #[schema(value_type = i64)]
        pub struct $name(pub i64);

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                self.0.fmt(f)
            }
        }
    };
}

id!(
    /// A run: one execution of a mission.
    RunId
);
id!(
    /// A stored mission.
    MissionId
);
id!(
    /// A stored pipeline (a planned profile).
    PipelineId
);
id!(
    /// A recording file of a run.
    RecordingId
);

/// Where a run stands, as stored in `runs.state`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, sqlx::Type, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
#[sqlx(rename_all = "snake_case")]
pub enum RunState {
    /// Executing.
    Running,
    /// Stopped by an operator or by safety; resumes on an operator's resume.
    Paused,
    /// Aborted by an operator.
    Aborted,
    /// Every step done.
    Completed,
    /// Left running or paused by a station that died; resumed paused at the next start.
    Interrupted,
    /// The station was stopped cleanly during it; resumed paused at the next start.
    Stopped,
}

impl RunState {
    /// snake_case name, as stored and served.
    pub const fn name(self) -> &'static str {
        match self {
            RunState::Running => "running",
            RunState::Paused => "paused",
            RunState::Aborted => "aborted",
            RunState::Completed => "completed",
            RunState::Interrupted => "interrupted",
            RunState::Stopped => "stopped",
        }
    }
}

/// A station id's rule, wherever one is taken (the configuration and its flag, the database it
/// opens, `station sync`, the fleet database): 1 to 63 of `a`–`z`, `0`–`9` and `-`. It names
/// a directory of the archive and MQTT topics, so nothing else: no `/`, no `..`, no `_`.
pub fn check_station_id(s: &str) -> Result<(), String> {
    let ok = (1..=63).contains(&s.len())
        && s.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
    if ok {
        Ok(())
    } else {
        let shown: String = s.chars().take(80).flat_map(char::escape_default).collect();
        Err(format!("station id \"{shown}\": 1 to 63 of a-z, 0-9 and '-'"))
    }
}

/// Where a recording file stands, as stored in `recordings.state`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, sqlx::Type, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
#[sqlx(rename_all = "snake_case")]
pub enum RecordingState {
    /// Being written.
    Open,
    /// Finished with its summary and footer.
    Closed,
    /// Left open by a station that died, rewritten at the next start.
    Repaired,
    /// Found unreadable by `station sync` (its summary or a CRC wrong, messages missing): in
    /// the fleet database only, its copy in the archive named `….damaged`.
    Damaged,
}

/// A text enum through sqlx's `Any` driver (the store runs on SQLite or PostgreSQL): the
/// derive gives SQLite's and PostgreSQL's impls only; encoding is the derive's, generic.
macro_rules! any_text {
    ($t:ty) => {
        impl sqlx::Type<sqlx::Any> for $t {
            fn type_info() -> sqlx::any::AnyTypeInfo {
                <str as sqlx::Type<sqlx::Any>>::type_info()
            }
            fn compatible(ty: &sqlx::any::AnyTypeInfo) -> bool {
                <str as sqlx::Type<sqlx::Any>>::compatible(ty)
            }
        }
        impl<'r> sqlx::Decode<'r, sqlx::Any> for $t {
            fn decode(v: sqlx::any::AnyValueRef<'r>) -> Result<Self, sqlx::error::BoxDynError> {
                let s = <&str as sqlx::Decode<'r, sqlx::Any>>::decode(v)?;
                Ok(serde_json::from_value(serde_json::Value::String(s.to_owned()))?)
            }
        }
    };
}
any_text!(RunState);
any_text!(RecordingState);

/// The station's clock on the records' timeline: UNIX milliseconds (and nanoseconds for
/// MCAP) of the wall clock at start plus the injected clock's time, so a speeded-up run keeps
/// one monotonic timeline.
#[derive(Debug, Clone, Copy)]
pub struct Timeline {
    /// The station's clock.
    pub clock: Clock,
    /// UNIX ms at the clock's zero.
    pub epoch_ms: i64,
}

impl Timeline {
    /// A timeline whose zero is now on the wall clock.
    pub fn starting_now(clock: Clock) -> Timeline {
        let epoch_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis() as i64)
            .unwrap_or(0);
        Timeline { clock, epoch_ms }
    }

    /// UNIX ms of station-clock time `t`.
    pub fn ms_at(&self, t: Micros) -> i64 {
        self.epoch_ms + (t.0 / 1000) as i64
    }

    /// UNIX ns of station-clock time `t`.
    pub fn ns_at(&self, t: Micros) -> u64 {
        self.epoch_ms as u64 * 1_000_000 + t.0 * 1000
    }

    /// UNIX ms now.
    pub fn now_ms(&self) -> i64 {
        self.ms_at(self.clock.now())
    }

    /// UNIX ns now.
    pub fn now_ns(&self) -> u64 {
        self.ns_at(self.clock.now())
    }

    /// UNIX ms of `s` seconds on the station's clock (whole ms, rounded down).
    pub fn ms_at_secs(&self, s: f64) -> i64 {
        self.epoch_ms + (s * 1000.0).floor() as i64
    }
}
