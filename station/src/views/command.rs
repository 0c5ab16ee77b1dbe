//! A robot command as the audit log and the MCAP's `/station/command` show it: its protocol
//! name (snake_case) and its fields in SI units as sent.

use protocol::Command;

/// A command's fields as JSON, in SI units as sent (for the audit log and the MCAP).
pub fn command_args(c: &Command) -> serde_json::Value {
    use serde_json::json;
    let preload = |t: &protocol::PreloadTarget| match t {
        protocol::PreloadTarget::CompressionM(c) => json!({ "compression_m": f64::from(*c) }),
        protocol::PreloadTarget::NormalForceN(f) => json!({ "normal_force_n": f64::from(*f) }),
    };
    match c {
        Command::Drive { velocity_m_s } => json!({ "velocity_m_s": f64::from(*velocity_m_s) }),
        Command::Stop | Command::EmergencyStop => json!({}),
        Command::ClearFailsafe { failsafes } => json!({ "failsafes": failsafes.names().collect::<Vec<_>>() }),
        Command::SetPreload { frame, target } => {
            let mut v = preload(target);
            v["frame"] = json!(match frame {
                protocol::WheelFrame::Front => "front",
                protocol::WheelFrame::Rear => "rear",
            });
            v
        }
        Command::SetArm { rpm } => json!({ "rpm": f64::from(*rpm) }),
        Command::SetJet { on, pressure_pa } => json!({ "on": on, "pressure_pa": f64::from(*pressure_pa) }),
        Command::GetParam { id } => json!({ "id": id.0 }),
        Command::SetParam { id, value } => json!({ "id": id.0, "value": f64::from(*value) }),
        Command::SetBend { curvature_per_m, centre_rad } => {
            json!({ "curvature_per_m": f64::from(*curvature_per_m), "centre_deg": f64::from(*centre_rad).to_degrees() })
        }
    }
}

/// The protocol's name of a command, for the audit log.
pub fn command_name(c: &protocol::Command) -> &'static str {
    use protocol::Command::*;
    match c {
        Drive { .. } => "drive",
        Stop => "stop",
        EmergencyStop => "emergency_stop",
        ClearFailsafe { .. } => "clear_failsafe",
        SetPreload { .. } => "set_preload",
        SetArm { .. } => "set_arm",
        SetJet { .. } => "set_jet",
        GetParam { .. } => "get_param",
        SetParam { .. } => "set_param",
        SetBend { .. } => "set_bend",
    }
}
