//! The robot's limits, as its specification gives them: one place for the station's API
//! checks, the control core's and the simulated firmware's (a real robot reports its own in
//! its parameter table, and refuses beyond them).

/// Top speed either way, m/s (5 m/min).
pub const MAX_SPEED_M_S: f64 = MAX_SPEED_M_MIN / 60.0;
/// Top speed either way, m/min.
pub const MAX_SPEED_M_MIN: f64 = 5.0;
/// The cleaning arm's speed while it turns, rpm (0 stops it).
pub const ARM_RPM: (f64, f64) = (10.0, 30.0);
/// The jet's pressure, bar.
pub const JET_BAR: (f64, f64) = (0.0, 200.0);
/// The jet's top pressure, Pa.
pub const MAX_JET_PA: f64 = JET_BAR.1 * 1e5;
/// A wheel frame's preload compression, mm.
pub const COMPRESSION_MM: (f64, f64) = (0.0, 60.0);
/// A wheel frame's preload as a normal force, N.
pub const NORMAL_FORCE_N: (f64, f64) = (0.0, 5000.0);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_limits_agree_in_their_units() {
        assert!((MAX_SPEED_M_S * 60.0 - MAX_SPEED_M_MIN).abs() < 1e-12);
        assert_eq!(MAX_JET_PA, 2.0e7);
        assert!(ARM_RPM.0 < ARM_RPM.1 && COMPRESSION_MM.1 > 0.0 && NORMAL_FORCE_N.1 > 0.0);
    }
}
