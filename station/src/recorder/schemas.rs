//! The recording's schemas: JSON Schemas generated from the types (subschemas inlined, so
//! Foxglove plots every numeric field), Foxglove's own `foxglove.Log`, and the records of
//! commands and robot events.

use super::*;

/// One line of the `/log` channel: Foxglove's `foxglove.Log` message, in JSON.
#[derive(Debug, Clone, Serialize)]
pub struct FoxgloveLog {
    /// When, as Foxglove's time: seconds and nanoseconds of the UNIX epoch.
    pub timestamp: FoxgloveTime,
    /// Foxglove's log level: 2 info, 3 warning, 4 error, 5 fatal (a critical event: the
    /// robot stopped until an operator clears it).
    pub level: u8,
    /// `kind phase: reason`, in the event log's words.
    pub message: String,
    /// Who told it: `robot`, `station` or `winch`.
    pub name: String,
    /// Foxglove's source file and line: none here.
    pub file: String,
    /// (See `file`.)
    pub line: u32,
}

/// Foxglove's time: seconds and nanoseconds.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct FoxgloveTime {
    /// Seconds.
    pub sec: u64,
    /// Nanoseconds, 0–999 999 999.
    pub nsec: u32,
}

impl FoxgloveLog {
    /// An event log row as a log line at `log_time_ns` (UNIX ns). A cleared alarm is news,
    /// not trouble: info.
    pub fn event(
        log_time_ns: u64,
        source: &str,
        kind: &str,
        phase: &str,
        severity: &str,
        reason: &str,
    ) -> Self {
        let level = match (phase, severity) {
            ("cleared", _) | (_, "info") => 2,
            (_, "warning") => 3,
            (_, "error") => 4,
            (_, "critical") => 5,
            _ => 0,
        };
        let message =
            if phase == "info" { format!("{kind}: {reason}") } else { format!("{kind} {phase}: {reason}") };
        FoxgloveLog {
            timestamp: FoxgloveTime {
                sec: log_time_ns / 1_000_000_000,
                nsec: (log_time_ns % 1_000_000_000) as u32,
            },
            level,
            message,
            name: source.to_owned(),
            file: String::new(),
            line: 0,
        }
    }
}

/// The JSON Schema Foxglove publishes for `foxglove.Log` (its schemas repository), as Foxglove
/// reads it natively.
pub fn foxglove_log_schema() -> serde_json::Value {
    serde_json::json!({
        "title": "foxglove.Log",
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "title": "time",
                "properties": {
                    "sec": { "type": "integer", "minimum": 0 },
                    "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
                },
                "description": "Timestamp of log message"
            },
            "level": {
                "title": "foxglove.LogLevel",
                "description": "Log level",
                "oneOf": [
                    { "title": "UNKNOWN", "const": 0 },
                    { "title": "DEBUG", "const": 1 },
                    { "title": "INFO", "const": 2 },
                    { "title": "WARNING", "const": 3 },
                    { "title": "ERROR", "const": 4 },
                    { "title": "FATAL", "const": 5 }
                ]
            },
            "message": { "type": "string", "description": "Log message" },
            "name": { "type": "string", "description": "Process or node name" },
            "file": { "type": "string", "description": "Filename" },
            "line": { "type": "integer", "minimum": 0, "description": "Line number in the file" }
        },
        "required": ["timestamp", "level", "message", "name", "file", "line"]
    })
}

/// A JSON Schema for `T` with every subschema inlined (Foxglove needs no `$ref`s).
pub fn json_schema<T: JsonSchema>() -> serde_json::Value {
    let settings = schemars::generate::SchemaSettings::draft07().with(|s| s.inline_subschemas = true);
    serde_json::to_value(settings.into_generator().into_root_schema_for::<T>()).expect("schema serialises")
}

/// The schemas of the standard channels.
pub fn standard_schemas() -> Vec<(Topic, serde_json::Value)> {
    vec![
        (Topic::Telemetry, json_schema::<crate::views::TelemetryJson>()),
        (Topic::Winch, json_schema::<WinchRecord>()),
        (Topic::Control, json_schema::<crate::views::ControlJson>()),
        (Topic::Alarm, json_schema::<crate::views::AlarmJson>()),
        (Topic::Command, json_schema::<CommandRecord>()),
        (Topic::RobotEvent, json_schema::<RobotEventRecord>()),
        (Topic::Log, foxglove_log_schema()),
        (Topic::Observation, json_schema::<crate::views::ObservationJson>()),
        (Topic::Coverage, json_schema::<crate::views::coverage::CoverageNews>()),
    ]
}

/// A reading of the winch drive as recorded (the API's units: m/min).
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct WinchRecord {
    /// Tether paid out at the drum, m.
    pub payout_m: f64,
    /// Line speed, m/min, positive paying out.
    pub line_speed_m_min: f64,
    /// Load cell, N.
    pub tension_n: f64,
    /// The drive's latched faults, by name (`over_tension`, `slack`, `watchdog`).
    pub faults: Vec<&'static str>,
}

impl From<&crate::control::WinchReading> for WinchRecord {
    fn from(r: &crate::control::WinchReading) -> Self {
        use crate::views::at;
        WinchRecord {
            payout_m: at(r.payout_m, 1e-4),
            line_speed_m_min: at(r.line_speed_m_s * 60.0, 1e-4),
            tension_n: at(r.tension_n, 0.01),
            faults: crate::winch::fault_names(r.faults),
        }
    }
}

/// A command as recorded.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct CommandRecord {
    /// The command, as the protocol names it (snake_case: `drive`, `set_preload`, …).
    pub command: String,
    /// Its fields, in SI units as sent.
    pub args: serde_json::Value,
    /// How it ended: `done`, `rejected`, `no_answer`, `unfinished`, `link_lost`.
    pub result: String,
    /// The result in plain words (the robot's reason for a refusal).
    pub reason: String,
    /// Station clock when it ended, s.
    pub at_s: f64,
}

/// A robot event as recorded.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct RobotEventRecord {
    /// Robot clock, s.
    pub robot_time_s: f64,
    /// Severity.
    pub severity: String,
    /// What happened (snake_case kind).
    pub kind: String,
    /// What happened, in plain words.
    pub text: String,
}
