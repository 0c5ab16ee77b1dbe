//! Observations by chainage, as the API, the MCAP's `/observations` and the report give them.

use crate::ids::RunId;
use serde::{Deserialize, Serialize};

/// What an operator saw in a water main: the short list of codes a crawler control unit
/// offers, as snake_case words.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum ObservationCode {
    /// A pipe joint.
    Joint,
    /// A valve.
    Valve,
    /// A service connection (a branch to a property).
    ServiceConnection,
    /// Light tuberculation.
    TuberculationLight,
    /// Heavy tuberculation.
    TuberculationHeavy,
    /// A deposit (sediment, debris).
    Deposit,
    /// Damage to the wall or lining.
    Damage,
    /// Anything else (the note says what).
    Other,
}

impl ObservationCode {
    /// Every code, in the order the console lists them.
    pub const ALL: [ObservationCode; 8] = [
        ObservationCode::Joint,
        ObservationCode::Valve,
        ObservationCode::ServiceConnection,
        ObservationCode::TuberculationLight,
        ObservationCode::TuberculationHeavy,
        ObservationCode::Deposit,
        ObservationCode::Damage,
        ObservationCode::Other,
    ];

    /// The snake_case name (as stored, served and recorded).
    pub fn name(self) -> &'static str {
        match self {
            ObservationCode::Joint => "joint",
            ObservationCode::Valve => "valve",
            ObservationCode::ServiceConnection => "service_connection",
            ObservationCode::TuberculationLight => "tuberculation_light",
            ObservationCode::TuberculationHeavy => "tuberculation_heavy",
            ObservationCode::Deposit => "deposit",
            ObservationCode::Damage => "damage",
            ObservationCode::Other => "other",
        }
    }

    /// The code of a stored name.
    pub fn from_name(name: &str) -> Option<ObservationCode> {
        ObservationCode::ALL.into_iter().find(|c| c.name() == name)
    }

    /// In words, for an operator and a report.
    pub fn words(self) -> &'static str {
        match self {
            ObservationCode::Joint => "joint",
            ObservationCode::Valve => "valve",
            ObservationCode::ServiceConnection => "service connection",
            ObservationCode::TuberculationLight => "tuberculation, light",
            ObservationCode::TuberculationHeavy => "tuberculation, heavy",
            ObservationCode::Deposit => "deposit",
            ObservationCode::Damage => "damage",
            ObservationCode::Other => "other",
        }
    }
}

/// One observation.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema, schemars::JsonSchema)]
pub struct ObservationJson {
    /// Its run.
    #[schemars(with = "i64")]
    pub run_id: RunId,
    /// When it was made, UNIX ms.
    pub at_ms: i64,
    /// Where, m from the entrance.
    pub chainage_m: f64,
    /// What was seen.
    pub code: ObservationCode,
    /// The operator's words (may be empty).
    pub note: String,
    /// Who made it (the token's name).
    pub who: String,
}
