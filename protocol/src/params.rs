//! The robot's parameters: ids, names and units shared by firmware and station, so that the
//! wire carries a `u16` and both sides agree what it means. Limits live in the firmware and
//! travel in every `ParamValue`.

use crate::units::ParamId;

/// One parameter's identity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParamInfo {
    /// Wire id.
    pub id: ParamId,
    /// Name used by the API (`PUT /robot/params/{name}`).
    pub name: &'static str,
    /// Unit of the value.
    pub unit: &'static str,
    /// What it does.
    pub doc: &'static str,
}

/// Station heartbeat silence after which the robot latches `LINK_LOSS`.
pub const LINK_TIMEOUT_S: ParamId = ParamId(0);
/// Telemetry rate.
pub const TELEMETRY_RATE_HZ: ParamId = ParamId(1);
/// Speed limit.
pub const MAX_SPEED_M_S: ParamId = ParamId(2);
/// Drive acceleration limit.
pub const MAX_ACCEL_M_S2: ParamId = ParamId(3);
/// Maximum jet pressure.
pub const MAX_JET_PRESSURE_PA: ParamId = ParamId(4);
/// Wheel–wall adhesion coefficient the firmware assumes.
pub const WHEEL_MU: ParamId = ParamId(5);

/// Every parameter, by id.
pub const PARAMS: &[ParamInfo] = &[
    ParamInfo {
        id: LINK_TIMEOUT_S,
        name: "link_timeout_s",
        unit: "s",
        doc: "station heartbeat silence that latches the link-loss failsafe",
    },
    ParamInfo {
        id: TELEMETRY_RATE_HZ,
        name: "telemetry_rate_hz",
        unit: "Hz",
        doc: "telemetry frames per second",
    },
    ParamInfo { id: MAX_SPEED_M_S, name: "max_speed_m_s", unit: "m/s", doc: "drive speed limit (read only)" },
    ParamInfo { id: MAX_ACCEL_M_S2, name: "max_accel_m_s2", unit: "m/s²", doc: "drive acceleration limit" },
    ParamInfo {
        id: MAX_JET_PRESSURE_PA,
        name: "max_jet_pressure_pa",
        unit: "Pa",
        doc: "jet pressure limit (read only)",
    },
    ParamInfo { id: WHEEL_MU, name: "wheel_mu", unit: "1", doc: "wheel–wall adhesion coefficient μ" },
];

/// Look a parameter up by id.
pub fn by_id(id: ParamId) -> Option<&'static ParamInfo> {
    PARAMS.iter().find(|p| p.id == id)
}

/// Look a parameter up by name.
pub fn by_name(name: &str) -> Option<&'static ParamInfo> {
    PARAMS.iter().find(|p| p.name == name)
}
