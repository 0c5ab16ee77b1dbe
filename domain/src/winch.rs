//! The winch drive's register map (robot-stub/WINCH.md), and the codec between its registers
//! and a [`Reading`] or a [`Setpoint`]: one definition for the station's Modbus driver and the
//! simulated drive.

/// Holding registers (read/write): setpoints.
pub mod holding {
    /// 0 LOCK (brake), 1 SPEED, 2 TENSION.
    pub const MODE: u16 = 0;
    /// Line speed setpoint, i16, 0.1 mm/s, positive pays out.
    pub const LINE_SPEED_SET: u16 = 1;
    /// Tension setpoint, u16, N.
    pub const TENSION_SET: u16 = 2;
    /// Write 1 to clear latched faults.
    pub const COMMAND: u16 = 3;
    /// Master's watchdog counter: once written, it must change at least every
    /// [`super::WATCHDOG_S`] seconds or the drive locks.
    pub const WATCHDOG: u16 = 4;
    /// Number of holding registers.
    pub const COUNT: u16 = 5;
}

/// Input registers (read only): readings.
pub mod input {
    /// Payout at the level wind, i32 mm, high word first (registers 0 and 1).
    pub const PAYOUT_HI: u16 = 0;
    /// Low word of the payout.
    pub const PAYOUT_LO: u16 = 1;
    /// Line speed, i16, 0.1 mm/s, positive paying out.
    pub const LINE_SPEED: u16 = 2;
    /// Load cell at the level wind, u16, N.
    pub const TENSION: u16 = 3;
    /// Fault bits, see [`super::fault`].
    pub const FAULTS: u16 = 4;
    /// Mode in force (as [`super::holding::MODE`]).
    pub const MODE: u16 = 5;
    /// 1 while the brake holds.
    pub const BRAKE: u16 = 6;
    /// Increments with every update of the readings (the drive is alive).
    pub const HEARTBEAT: u16 = 7;
    /// Number of input registers.
    pub const COUNT: u16 = 8;
}

/// Bits of [`input::FAULTS`]. Latched until reset through [`holding::COMMAND`].
pub mod fault {
    /// Tension above the hose rating (4 kN).
    pub const OVER_TENSION: u16 = 1 << 0;
    /// Slack beyond the limit at the entrance: the hose may kink.
    pub const SLACK: u16 = 1 << 1;
    /// The master's watchdog stopped changing; the drive locked itself.
    pub const WATCHDOG: u16 = 1 << 2;
}

/// Watchdog timeout, s (on the simulation clock).
pub const WATCHDOG_S: f64 = 2.0;
/// Highest line-speed setpoint, 0.1 mm/s (10 m/min).
pub const MAX_SPEED_SET: i16 = 1667;
/// Highest tension setpoint, N.
pub const MAX_TENSION_SET: u16 = 4000;

/// A reading of the winch drive (from its Modbus registers).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reading {
    /// Payout, m.
    pub payout_m: f64,
    /// Line speed, m/s (positive paying out).
    pub line_speed_m_s: f64,
    /// Load cell, N.
    pub tension_n: f64,
    /// Fault bits (WINCH.md).
    pub faults: u16,
}

/// What the winch drive is told.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setpoint {
    /// Brake.
    Lock,
    /// Line speed, m/s.
    Speed(f64),
    /// Hold tension, N.
    Tension(f64),
}

impl Setpoint {
    /// snake_case name of the drive mode it commands.
    pub const fn name(self) -> &'static str {
        match self {
            Setpoint::Lock => "lock",
            Setpoint::Speed(_) => "speed",
            Setpoint::Tension(_) => "tension",
        }
    }
}

/// The drive's fault bits (WINCH.md), by name.
pub fn fault_names(bits: u16) -> Vec<&'static str> {
    [(fault::OVER_TENSION, "over_tension"), (fault::SLACK, "slack"), (fault::WATCHDOG, "watchdog")]
        .into_iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| n)
        .collect()
}

/// The drive's input registers from [`input::PAYOUT_HI`] (WINCH.md) as a reading; `None` if
/// fewer than five.
pub fn decode_inputs(r: &[u16]) -> Option<Reading> {
    (r.len() >= 5).then(|| Reading {
        payout_m: f64::from(((u32::from(r[0]) << 16) | u32::from(r[1])) as i32) * 1e-3,
        line_speed_m_s: f64::from(r[2] as i16) * 1e-4,
        tension_n: f64::from(r[3]),
        faults: r[4],
    })
}

/// The holding registers from `MODE` on that set `sp` (WINCH.md).
pub fn encode_setpoint(sp: Setpoint) -> Vec<u16> {
    match sp {
        Setpoint::Lock => vec![0],
        Setpoint::Speed(v) => {
            let max = f64::from(MAX_SPEED_SET);
            vec![1, ((v * 1e4).round().clamp(-max, max) as i16) as u16]
        }
        Setpoint::Tension(t) => vec![2, 0, t.round().clamp(0.0, f64::from(MAX_TENSION_SET)) as u16],
    }
}
