//! Power over the tether and motion by hand, as the control core reports them.

use super::at;
use serde::Serialize;

/// Power over the tether: the robot's input and draw, the headroom, the input predicted ahead.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct PowerJson {
    /// The robot's input, V (measured).
    pub supply_voltage_v: f64,
    /// Its draw, W (measured).
    pub supply_power_w: f64,
    /// The lowest input it works at, V.
    pub min_input_v: f64,
    /// More it could draw at this payout before its input falls to the minimum, W.
    pub power_headroom_w: f64,
    /// The input predicted ahead at the present draw, V (`null`: the tether could not carry it).
    pub predicted_voltage_v: Option<f64>,
}

impl From<&crate::control::PowerState> for PowerJson {
    fn from(p: &crate::control::PowerState) -> Self {
        PowerJson {
            supply_voltage_v: at(p.supply_voltage_v, 0.01),
            supply_power_w: at(p.supply_power_w, 0.1),
            min_input_v: at(p.min_input_v, 0.01),
            power_headroom_w: at(p.power_headroom_w, 0.1),
            predicted_voltage_v: p.predicted_voltage_v.map(|v| at(v, 0.01)),
        }
    }
}

/// Motion by hand that stops unless its client renews it.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct HandMotionJson {
    /// `drive` or `winch`.
    pub kind: &'static str,
    /// The client (token name) that must renew it.
    pub client: String,
    /// Seconds left before it is stopped.
    pub expires_in_s: f64,
    /// The hold it is renewed by, s.
    pub hold_s: f64,
}

impl From<&crate::control::HandMotion> for HandMotionJson {
    fn from(h: &crate::control::HandMotion) -> Self {
        HandMotionJson {
            kind: h.kind,
            client: h.client.clone(),
            expires_in_s: at(h.expires_in_s, 1e-3),
            hold_s: at(h.hold_s, 1e-3),
        }
    }
}

/// The latest motion by hand the station stopped because its client went away.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema, utoipa::ToSchema)]
pub struct HandEndedJson {
    /// `manual_drive_expired` or `manual_winch_expired`.
    pub kind: &'static str,
    /// What was stopped and why.
    pub reason: String,
    /// Station clock, s.
    pub at_s: f64,
}

impl From<&crate::control::HandEnded> for HandEndedJson {
    fn from(h: &crate::control::HandEnded) -> Self {
        HandEndedJson { kind: h.kind, reason: h.reason.clone(), at_s: at(h.at_s, 1e-3) }
    }
}
