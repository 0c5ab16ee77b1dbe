//! The core's thresholds and gains.

/// Thresholds and gains.
#[derive(Debug, Clone)]
pub struct ControlConfig {
    /// Back-tension AUTO holds at the winch, N.
    pub back_tension_n: f64,
    /// Tension at which AUTO stops the robot, N (hose rating 4000).
    pub over_tension_n: f64,
    /// Slack estimate (payout − chainage) that raises an alarm, m.
    pub slack_alarm_m: f64,
    /// Slip ratio that counts as slipping.
    pub slip_ratio: f64,
    /// Slipping this long raises the alarm, s.
    pub slip_s: f64,
    /// Margin below which the robot is slowed, N.
    pub slow_margin_n: f64,
    /// Margin below which the robot is stopped, N.
    pub stop_margin_n: f64,
    /// Speed factor while the margin is low.
    pub slow_factor: f64,
    /// Effort above the model for this long means a snag, s.
    pub snag_s: f64,
    /// Active alarms are repeated this often, s.
    pub repeat_s: f64,
    /// After a link loss the winch holds the back-tension this long, then brakes, s: the
    /// robot stops by its own failsafe (1.5 s of silence, then its deceleration) and a brake
    /// under a robot still moving near the entrance, where the tether is short and stiff, is
    /// an over-tension.
    pub link_loss_tension_s: f64,
    /// The robot's own top speed, m/s: during that hold, a line paying out faster, or further
    /// than this speed allows since the loss, is a robot sliding away (a brown-out on a
    /// downhill), not one coasting to its stop, and the winch brakes at once.
    pub robot_speed_max_m_s: f64,
    /// Time constant of the AUTO tension trim, s.
    pub auto_tau_s: f64,
    /// Tether axial stiffness EA, N (for the AUTO trim gain).
    pub tether_ea_n: f64,
    /// Tether from drum to entrance, m.
    pub surface_run_m: f64,
    /// Winch line speed limit, m/s.
    pub line_speed_max_m_s: f64,
    /// Preload the core sets ahead of a narrowing step, m.
    pub step_preload_m: f64,
    /// Preload elsewhere, m.
    pub cruise_preload_m: f64,
    /// Start raising the preload this far before a narrowing step (and keep it this far
    /// past), m.
    pub step_lead_m: f64,
    /// A winch drive silent this long raises `winch_link`, s of the station's clock (the
    /// station scales it with `--speedup`: the drive's timeouts are wall time). Half of it is
    /// the grace after a fault reset (readings from before the reset are not new faults).
    pub winch_stale_s: f64,
    /// A winch drive is configured: silence from the start counts too (a drive that never
    /// answers raises `winch_link`, so nothing moves with the payout unmanaged).
    pub winch_expected: bool,
    /// The surface supply and the tether's conductors, as the station knows them.
    pub power: domain::power::PowerParams,
    /// `low_voltage` (a warning) when the robot's input is, or is predicted to be within
    /// [`ControlConfig::power_lookahead_m`], this close to its minimum, V.
    pub voltage_warn_margin_v: f64,
    /// `voltage_limit` (motion stopped) when it is, or would be within
    /// [`ControlConfig::power_stop_lookahead_s`] of driving at the present speed, this close, V.
    pub voltage_stop_margin_v: f64,
    /// How far ahead the warning looks, m.
    pub power_lookahead_m: f64,
    /// How far ahead (in time at the present speed) the stop looks, s.
    pub power_stop_lookahead_s: f64,
    /// Tell the robot the pipe's curvature where it is (`SetBend`, from the planned profile).
    /// Off only to show what a robot that is not told does in a bend: it scrubs.
    pub tell_bends: bool,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            back_tension_n: 150.0,
            over_tension_n: 3500.0,
            slack_alarm_m: 4.0,
            slip_ratio: 0.3,
            slip_s: 1.5,
            slow_margin_n: 800.0,
            stop_margin_n: 250.0,
            slow_factor: 0.5,
            snag_s: 1.0,
            repeat_s: 10.0,
            link_loss_tension_s: 3.0,
            robot_speed_max_m_s: domain::limits::MAX_SPEED_M_S,
            auto_tau_s: 2.0,
            tether_ea_n: 2.0e6,
            surface_run_m: 20.0,
            line_speed_max_m_s: 10.0 / 60.0,
            step_preload_m: 0.056,
            cruise_preload_m: 0.031_219,
            step_lead_m: 25.0,
            winch_stale_s: 1.0,
            winch_expected: false,
            power: domain::power::PowerParams::default(),
            voltage_warn_margin_v: 15.0,
            voltage_stop_margin_v: 5.0,
            power_lookahead_m: 50.0,
            power_stop_lookahead_s: 20.0,
            tell_bends: true,
        }
    }
}
