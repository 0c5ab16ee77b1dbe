//! The winch coordinator: AUTO (payout follows the robot, trimmed to hold a small
//! back-tension), TENSION (reversing, slack, over-tension), LOCK (link loss, shutdown) and
//! MANUAL; what the drive is told follows from the mode, the alarms and the motion wanted.

use super::alarms::AlarmKind;
use super::io::Output;
use super::{Core, WinchReading, WinchSetpoint};

/// The winch as the coordinator sees it: the operator's mode, the drive's readings and resets, the forward speed the payout follows.
#[derive(Debug)]
pub(crate) struct WinchSide {
    /// The mode the operator chose.
    pub(crate) mode: WinchMode,
    /// The drive's latest reading.
    pub(crate) last: Option<WinchReading>,
    /// When it came (station clock, s).
    pub(crate) last_at_s: Option<f64>,
    /// Seconds since it in which the station did not step (see [`crate::AWAY_S`]): not counted as the drive's silence.
    pub(crate) away_s: f64,
    /// When the drive was last told to reset its latched faults (station clock, s).
    pub(crate) reset_at_s: Option<f64>,
    /// A forward speed the robot was told, and when: while it comes up to it the winch pays out at that speed (see `auto_speed`).
    pub(crate) told_forward: Option<(f64, f64)>,
    /// Shutting down and the robot's stop confirmed: the winch brakes.
    pub(crate) locked_for_shutdown: bool,
}

impl Default for WinchSide {
    fn default() -> Self {
        WinchSide {
            mode: WinchMode::Auto,
            last: None,
            last_at_s: None,
            away_s: 0.0,
            reset_at_s: None,
            told_forward: None,
            locked_for_shutdown: false,
        }
    }
}

/// How the coordinator runs the winch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WinchMode {
    /// Payout follows the robot, trimmed to hold the target back-tension.
    Auto,
    /// The drive holds the target tension (reversing, retrieval).
    Tension,
    /// Brake on.
    Lock,
    /// A fixed line speed set by an operator, m/s.
    Manual(f64),
}

impl WinchMode {
    /// snake_case name (`manual` without its speed).
    pub const fn name(self) -> &'static str {
        match self {
            WinchMode::Auto => "auto",
            WinchMode::Tension => "tension",
            WinchMode::Lock => "lock",
            WinchMode::Manual(_) => "manual",
        }
    }
}

/// For this long after the robot is told a faster forward speed, the winch pays out at the
/// speed told rather than the speed telemetry shows, s. Telemetry shows the robot's speed a
/// link's latency late, and the station may be late too; on a short, stiff tether (95 kN/m
/// at 1 m) 0.4 s of a robot at 5 m/min against a line that does not yet pay out is 3 kN more
/// tension: `over_tension` at every start or resume on a loaded machine. Paying out early
/// instead leaves a few centimetres of slack, which the slack trim takes back.
pub const FEEDFORWARD_S: f64 = 2.0;

/// Payout beyond the robot's chainage that the follow law leaves alone (odometry and payout
/// do not agree to the centimetre), m.
pub const SLACK_DEADBAND_M: f64 = 0.2;

impl Core {
    /// The winch: on link loss taut while the robot stops, then braked; tension while
    /// reversing or on slack or over-tension;
    /// else the operator's mode.
    pub(super) fn act_winch(&mut self, reversing: bool, out: &mut Vec<Output>) {
        let over = self.alarms.active.contains_key(&AlarmKind::OverTension);
        // `follow`: reversing or slack, the winch hauls in at the robot's speed plus the trims
        // (the drive's own tension loop waited for the tension to fall, which a slack tether
        // never shows: the slack grew at the robot's speed until the alarm).
        let (mode, follow) = if self.stopping {
            // Hold the tether taut while the robot stops; brake once it is confirmed standing.
            (if self.winch.locked_for_shutdown { WinchMode::Lock } else { WinchMode::Tension }, false)
        } else if over {
            // The drive itself holds the tension: it pays out above it.
            (WinchMode::Tension, false)
        } else if !self.link_up {
            // Taut while the robot stops on its own failsafe, then braked (as at shutdown); at
            // once if the line runs out faster or further than the robot can drive: that is a
            // robot sliding away, which only the brake holds.
            let v_max = self.cfg.robot_speed_max_m_s;
            let stopping = self.link_down_at_s.is_some_and(|at| {
                let since = self.now_s - at;
                let runaway = self.winch.last.is_some_and(|w| {
                    w.line_speed_m_s > 1.2 * v_max
                        || self.link_down_payout_m.is_some_and(|p0| w.payout_m - p0 > v_max * since + 0.1)
                });
                since < self.cfg.link_loss_tension_s && !runaway
            });
            (if stopping { WinchMode::Tension } else { WinchMode::Lock }, false)
        } else if reversing || self.alarms.active.contains_key(&AlarmKind::Slack) {
            (WinchMode::Tension, true)
        } else {
            (self.winch.mode, false)
        };
        let sp = match mode {
            WinchMode::Lock => WinchSetpoint::Lock,
            // (Reversing or slack: no feed-forward, which only pays out more.)
            WinchMode::Tension if follow => self.auto_speed(false),
            WinchMode::Tension => WinchSetpoint::Tension(self.cfg.back_tension_n),
            WinchMode::Manual(v) => {
                WinchSetpoint::Speed(v.clamp(-self.cfg.line_speed_max_m_s, self.cfg.line_speed_max_m_s))
            }
            WinchMode::Auto => self.auto_speed(true),
        };
        if super::act::changed(&mut self.sent.winch, sp) {
            out.push(Output::Winch(sp));
        }
    }

    /// Follow the robot (AUTO, and TENSION while reversing or on slack): pay out or haul in
    /// at the robot's speed (the speed it was told, while it comes up to it going forward),
    /// trimmed by the tension error with a gain from the tether's
    /// stiffness (so the loop has the same time constant at 10 m and at 1500 m); and, while
    /// the tension is below the target, by the slack the payout shows beyond the robot's
    /// chainage (a slack tether's tension says nothing of how much is slack).
    pub(super) fn auto_speed(&self, feed_forward: bool) -> WinchSetpoint {
        let (Some(t), Some(w)) = (self.last_telemetry, self.winch.last) else {
            return WinchSetpoint::Tension(self.cfg.back_tension_n);
        };
        let k = self.cfg.tether_ea_n / (w.payout_m.max(0.0) + self.cfg.surface_run_m);
        let mut trim = (w.tension_n - self.cfg.back_tension_n) / (k * self.cfg.auto_tau_s);
        if let Some(st) = self.last_traction
            && w.tension_n < self.cfg.back_tension_n
        {
            let slack = w.payout_m - st.chainage_m - SLACK_DEADBAND_M;
            if slack > 0.0 {
                trim -= slack / self.cfg.auto_tau_s;
            }
        }
        // While the robot comes up to a forward speed it was told, that speed (never while it
        // slows or reverses: there a late winch means slack, an early one tension).
        let measured = f64::from(t.speed_m_s);
        let robot = match self.winch.told_forward {
            Some((told, at)) if feed_forward && self.now_s - at < FEEDFORWARD_S && told > measured => told,
            _ => measured,
        };
        // Quantise to the drive's 0.1 mm/s so unchanged setpoints are not resent, then limit.
        let v = ((robot + trim) * 1e4).round() / 1e4;
        WinchSetpoint::Speed(v.clamp(-self.cfg.line_speed_max_m_s, self.cfg.line_speed_max_m_s))
    }
}
