//! What the core shows of itself: the snapshot the API, the recordings and the tests read.

use super::*;

/// A snapshot of the core, for the API and tests.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// Link up.
    pub link_up: bool,
    /// Winch mode the operator chose.
    pub winch_mode: WinchMode,
    /// Winch mode actually commanded (TENSION while reversing or on slack, LOCK on link
    /// loss, …); `None` before the first setpoint.
    pub winch_commanded: Option<WinchSetpoint>,
    /// The winch drive's latest reading.
    pub winch: Option<WinchReading>,
    /// How old that reading is, s (station clock).
    pub winch_age_s: Option<f64>,
    /// Latest traction assessment.
    pub traction: Option<TractionState>,
    /// Active alarms: kind, severity, reason.
    pub alarms: Vec<(AlarmKind, Severity, String)>,
    /// The critical alarm that holds the robot (a mission cannot resume until it is cleared).
    pub blocking: Option<AlarmKind>,
    /// What the operator could do about a shrinking margin.
    pub advice: Vec<String>,
    /// Mission state.
    pub mission: Option<MissionProgress>,
    /// Power over the tether, from the latest telemetry.
    pub power: Option<PowerState>,
    /// Motion by hand that lasts only while its client renews it.
    pub hand: Vec<HandMotion>,
    /// The latest motion by hand the core ended because its client went away.
    pub hand_ended: Option<HandEnded>,
}

/// What is moving by hand, and until when without a renewal.
#[derive(Debug, Clone, PartialEq)]
pub struct HandMotion {
    /// `drive` or `winch`.
    pub kind: &'static str,
    /// The client (token name) that must renew it.
    pub client: String,
    /// Seconds left before it is stopped.
    pub expires_in_s: f64,
    /// The hold it is renewed by, s.
    pub hold_s: f64,
}

/// Motion by hand that the core ended, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct HandEnded {
    /// `manual_drive_expired` or `manual_winch_expired`.
    pub kind: &'static str,
    /// Plain words: what was stopped and why.
    pub reason: String,
    /// Station clock, s.
    pub at_s: f64,
}

/// Power over the tether as the core sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowerState {
    /// The robot's input, V (measured).
    pub supply_voltage_v: f64,
    /// Its draw, W (measured).
    pub supply_power_w: f64,
    /// The lowest input it works at, V.
    pub min_input_v: f64,
    /// More it could draw at this payout before its input falls to the minimum, W.
    pub power_headroom_w: f64,
    /// The input predicted [`ControlConfig::power_lookahead_m`] ahead at the present draw
    /// (scaled with the load there), V (`None`: the tether could not carry it).
    pub predicted_voltage_v: Option<f64>,
}

/// Mission progress.
#[derive(Debug, Clone)]
pub struct MissionProgress {
    /// Run state.
    pub state: State,
    /// Step in progress (0-based) and the number of steps.
    pub step: usize,
    /// Number of steps.
    pub steps: usize,
    /// Estimated time to completion, s.
    pub eta_s: f64,
    /// Why paused.
    pub reason: Option<String>,
}
