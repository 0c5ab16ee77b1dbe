//! The safety supervisor: the kinds of alarm, their life (raised once with the reason,
//! repeated while active, cleared only by an operator), what raises them from telemetry and
//! winch readings, and which robot failsafe each stands for.

use super::io::Output;
use super::traction::{self, TractionState};
use super::{CLEAR_GRACE_S, Core, PowerState, WinchReading, names, winch_fault_names};
use protocol::{Command, Failsafes, Telemetry};
use std::collections::BTreeMap;

/// The safety supervisor's state: the active alarms, what is timed, the robot's failsafes.
#[derive(Debug)]
pub(crate) struct Supervision {
    /// The active alarms.
    pub(crate) active: BTreeMap<AlarmKind, Active>,
    /// When slipping started (station clock, s).
    pub(crate) slipping_since: Option<f64>,
    /// When excess effort started (station clock, s).
    pub(crate) snag_since: Option<f64>,
    /// The robot's failsafes in the last telemetry.
    pub(crate) robot_failsafes: Failsafes,
    /// The robot's failsafes the `RobotFailsafe` alarm stands for (those no other alarm names).
    pub(crate) robot_alarm_bits: Failsafes,
    /// Failsafes being cleared, and until when telemetry showing them is not news.
    pub(crate) clearing: (Failsafes, f64),
    /// An emergency stop not yet confirmed done by the robot (sent again on reconnect).
    pub(crate) estop_pending: bool,
}

impl Default for Supervision {
    fn default() -> Self {
        Supervision {
            active: BTreeMap::new(),
            slipping_since: None,
            snag_since: None,
            robot_failsafes: Failsafes::NONE,
            robot_alarm_bits: Failsafes::NONE,
            clearing: (Failsafes::NONE, f64::NEG_INFINITY),
            estop_pending: false,
        }
    }
}

/// Kinds of alarm the supervisor raises.
/// (Read from the API's path as its snake_case name.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlarmKind {
    /// No link to the robot.
    LinkLoss,
    /// Winch tension near the hose rating.
    OverTension,
    /// Too much tether paid out at the entrance.
    Slack,
    /// Wheels slipping.
    Slip,
    /// Traction margin below the threshold.
    LowMargin,
    /// The tether is caught somewhere in the pipe.
    Snag,
    /// Water in the robot.
    Leak,
    /// The robot latched a failsafe of its own.
    RobotFailsafe,
    /// The winch drive reports a fault.
    WinchFault,
    /// An operator's emergency stop.
    EmergencyStop,
    /// Recording to disk failed; control goes on.
    Recorder,
    /// The winch drive stopped answering: the payout no longer follows the robot.
    WinchLink,
    /// The robot restarted (its clock went back, or its odometry jumped): the chainage is
    /// carried over and must be confirmed by an operator before motion.
    RobotRestart,
    /// The database cannot be written (a full disk, say): records wait in memory, or were
    /// dropped; control goes on.
    Database,
    /// The robot's input voltage is, or soon will be, near its minimum (a warning).
    LowVoltage,
    /// Motion stopped before the robot's input falls below its minimum (a brown-out).
    VoltageLimit,
}

/// Alarm severity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    /// Needs attention; motion continues (slowed).
    Warning,
    /// Motion stopped until an operator clears it.
    Critical,
}

/// An alarm event.
#[derive(Debug, Clone, PartialEq)]
pub struct Alarm {
    /// Which.
    pub kind: AlarmKind,
    /// How bad.
    pub severity: Severity,
    /// Why, with the numbers.
    pub reason: String,
    /// Raised, repeated (still active) or cleared.
    pub phase: AlarmPhase,
}

/// The life of an alarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlarmPhase {
    /// First raised.
    Raised,
    /// Still active (every [`ControlConfig::repeat_s`]).
    Repeated,
    /// Cleared by an operator.
    Cleared,
}

impl AlarmKind {
    /// snake_case name, as the API, the records and the page spell it.
    pub const fn name(self) -> &'static str {
        match self {
            AlarmKind::LinkLoss => "link_loss",
            AlarmKind::OverTension => "over_tension",
            AlarmKind::Slack => "slack",
            AlarmKind::Slip => "slip",
            AlarmKind::LowMargin => "low_margin",
            AlarmKind::Snag => "snag",
            AlarmKind::Leak => "leak",
            AlarmKind::RobotFailsafe => "robot_failsafe",
            AlarmKind::WinchFault => "winch_fault",
            AlarmKind::EmergencyStop => "emergency_stop",
            AlarmKind::Recorder => "recorder",
            AlarmKind::WinchLink => "winch_link",
            AlarmKind::RobotRestart => "robot_restart",
            AlarmKind::Database => "database",
            AlarmKind::LowVoltage => "low_voltage",
            AlarmKind::VoltageLimit => "voltage_limit",
        }
    }
}

impl Severity {
    /// snake_case name.
    pub const fn name(self) -> &'static str {
        match self {
            Severity::Warning => "warning",
            Severity::Critical => "critical",
        }
    }
}

impl AlarmPhase {
    /// snake_case name.
    pub const fn name(self) -> &'static str {
        match self {
            AlarmPhase::Raised => "raised",
            AlarmPhase::Repeated => "repeated",
            AlarmPhase::Cleared => "cleared",
        }
    }
}

/// An active alarm.
#[derive(Debug, Clone)]
pub(super) struct Active {
    pub(super) severity: Severity,
    pub(super) reason: String,
    pub(super) last_said_s: f64,
}

impl Core {
    /// Send `ClearFailsafe` for `bits`; telemetry still showing them is not news for a moment.
    pub(super) fn clear_on_robot(&mut self, now_s: f64, bits: Failsafes, out: &mut Vec<Output>) {
        out.push(Output::Robot(Command::ClearFailsafe { failsafes: bits }));
        self.alarms.clearing = (self.alarms.clearing.0.union(bits), now_s + CLEAR_GRACE_S);
        self.alarms.robot_failsafes = self.alarms.robot_failsafes.difference(bits);
    }

    /// The robot failsafes an alarm stands for.
    pub(super) fn failsafes_of(&self, kind: AlarmKind) -> Failsafes {
        match kind {
            AlarmKind::LinkLoss => Failsafes::LINK_LOSS,
            AlarmKind::EmergencyStop => Failsafes::EMERGENCY_STOP,
            AlarmKind::Leak => Failsafes::LEAK,
            AlarmKind::RobotFailsafe => self.alarms.robot_alarm_bits,
            _ => Failsafes::NONE,
        }
    }

    /// The robot reports latched failsafes (telemetry, or a refusal naming them): those that
    /// are new and that no active alarm already stands for raise `RobotFailsafe`.
    pub(super) fn robot_failsafes_seen(&mut self, now_s: f64, latched: Failsafes, out: &mut Vec<Output>) {
        if now_s > self.alarms.clearing.1 {
            self.alarms.clearing.0 = Failsafes::NONE;
        }
        let latched_news = latched.difference(self.alarms.clearing.0);
        self.alarms.robot_failsafes = latched_news;
        let mut covered = Failsafes::NONE;
        for k in self.alarms.active.keys() {
            covered = covered.union(self.failsafes_of(*k));
        }
        // Every latched failsafe that no alarm stands for, new or not: one whose alarm was
        // cleared while the robot could not be told is still held, and is an alarm again.
        let uncovered = latched_news.difference(covered);
        if uncovered.is_empty() {
            return;
        }
        self.alarms.robot_alarm_bits = self.alarms.robot_alarm_bits.union(uncovered);
        self.raise(
            now_s,
            AlarmKind::RobotFailsafe,
            Severity::Critical,
            format!("robot failsafe: {}", names(self.alarms.robot_alarm_bits)),
            out,
        );
    }

    /// A critical alarm that blocks motion, if any.
    pub(super) fn blocking(&self) -> Option<AlarmKind> {
        self.alarms.active.iter().find(|(_, a)| a.severity == Severity::Critical).map(|(k, _)| *k)
    }

    pub(super) fn raise(
        &mut self,
        now_s: f64,
        kind: AlarmKind,
        severity: Severity,
        reason: String,
        out: &mut Vec<Output>,
    ) {
        if self.alarms.active.contains_key(&kind) {
            return;
        }
        out.push(Output::Alarm(Alarm { kind, severity, reason: reason.clone(), phase: AlarmPhase::Raised }));
        self.alarms.active.insert(kind, Active { severity, reason: reason.clone(), last_said_s: now_s });
        if severity == Severity::Critical {
            self.pause(format!("{} alarm: {reason}", kind.name().replace('_', " ")), out);
            // Driving by hand ends as a mission does; arm and jet survive only a link loss
            // (restored once it is cleared).
            self.hand.set.velocity_m_s = 0.0;
            if kind != AlarmKind::LinkLoss {
                self.hand.set.arm_rpm = 0.0;
                self.hand.set.jet_pa = 0.0;
            }
        }
    }

    pub(super) fn repeat_alarms(&mut self, now_s: f64, out: &mut Vec<Output>) {
        for (kind, a) in self.alarms.active.iter_mut() {
            if now_s - a.last_said_s >= self.cfg.repeat_s {
                a.last_said_s = now_s;
                out.push(Output::Alarm(Alarm {
                    kind: *kind,
                    severity: a.severity,
                    reason: a.reason.clone(),
                    phase: AlarmPhase::Repeated,
                }));
            }
        }
    }

    pub(super) fn supervise(&mut self, now_s: f64, t: &Telemetry, st: &TractionState, out: &mut Vec<Output>) {
        let c = self.cfg.clone();
        if t.leak {
            self.raise(now_s, AlarmKind::Leak, Severity::Critical, "leak sensor wet".into(), out);
        }
        self.robot_failsafes_seen(now_s, t.failsafes, out);
        let moving = t.speed_m_s.abs() > 0.005 || t.wheels.iter().any(|w| w.speed_m_s.abs() > 0.005);
        if f64::from(t.slip) > c.slip_ratio && moving {
            let since = *self.alarms.slipping_since.get_or_insert(now_s);
            if now_s - since >= c.slip_s {
                self.raise(
                    now_s,
                    AlarmKind::Slip,
                    Severity::Critical,
                    format!("wheels slipping: slip {:.2} for {:.1} s", t.slip, now_s - since),
                    out,
                );
            }
        } else {
            self.alarms.slipping_since = None;
        }
        // Margin: warn and slow, then stop, before the robot stalls.
        if moving && st.margin_n < c.stop_margin_n {
            self.raise(
                now_s,
                AlarmKind::LowMargin,
                Severity::Critical,
                format!(
                    "tether load {:.0} N (total load {:.0} N) leaves {:.0} N of the {:.0} N traction at {:.1} m",
                    st.tether_load_n, st.load_n, st.margin_n, st.available_n, st.chainage_m
                ),
                out,
            );
        }
        self.supervise_power(now_s, t, st, moving, out);
        // Snag: effort far above the model while the winch tension is normal.
        let tension_normal = self.winch.last.is_none_or(|w| w.tension_n < c.over_tension_n);
        if moving && st.effort_excess_n > traction::SNAG_EXCESS_N && tension_normal {
            let since = *self.alarms.snag_since.get_or_insert(now_s);
            if now_s - since >= c.snag_s {
                self.raise(
                    now_s,
                    AlarmKind::Snag,
                    Severity::Critical,
                    format!(
                        "drive effort {:.0} N is {:.0} N above the model at {:.1} m: tether snagged?",
                        st.effort_n, st.effort_excess_n, st.chainage_m
                    ),
                    out,
                );
            }
        } else {
            self.alarms.snag_since = None;
        }
    }

    /// Power over the tether: the input measured, and predicted ahead at the present draw
    /// scaled with the load there (MODEL.md's V_r over the longer payout). Warn, then stop
    /// motion before the robot browns out.
    fn supervise_power(
        &mut self,
        now_s: f64,
        t: &Telemetry,
        st: &TractionState,
        moving: bool,
        out: &mut Vec<Output>,
    ) {
        let c = self.cfg.clone();
        let pw = c.power;
        let (v, p_now) = (f64::from(t.supply_voltage_v), f64::from(t.supply_power_w));
        if v <= 0.0 || p_now <= 0.0 {
            self.last_power = None;
            return;
        }
        let payout = self.winch.last.map_or(st.chainage_m, |w| w.payout_m);
        let speed = f64::from(t.speed_m_s);
        let t_w = self.winch.last.map_or(c.back_tension_n, |w| w.tension_n);
        let profile = self.traction.profile();
        let params = &self.traction.params;
        let x = st.chainage_m;
        let predict = |ahead_m: f64| -> Option<f64> {
            let more = profile.load_at(params, x + ahead_m, t_w) - profile.load_at(params, x, t_w);
            let p = p_now + more.max(0.0) * speed.abs() / pw.drive_efficiency;
            pw.robot_v(p, pw.loop_ohm(payout + ahead_m))
        };
        let traction_n = self.last_traction.map_or(0.0, |t| t.available_n.max(0.0));
        let robot_most_w = pw.draw_w(traction_n, crate::MAX_SPEED_M_S, domain::limits::ARM_RPM.1);
        let advancing = speed > 0.005;
        let warn_at = if advancing { predict(c.power_lookahead_m) } else { Some(v) };
        let stop_ahead_m = speed.max(0.0) * c.power_stop_lookahead_s;
        let stop_at = if advancing { predict(stop_ahead_m) } else { Some(v) };
        self.last_power = Some(PowerState {
            supply_voltage_v: v,
            supply_power_w: p_now,
            min_input_v: pw.min_input_v,
            // What the tether could carry, but no more than this robot can draw here: its
            // drive at full speed against all the traction it has, and its arm at full speed.
            power_headroom_w: pw.headroom_w(payout).min(robot_most_w) - p_now,
            predicted_voltage_v: warn_at,
        });
        let said = |u: Option<f64>| {
            u.map_or("below any voltage (the tether cannot carry the draw)".into(), |u| format!("{u:.0} V"))
        };
        let stop_floor = pw.min_input_v + c.voltage_stop_margin_v;
        if moving && (v < stop_floor || stop_at.is_none_or(|u| u < stop_floor)) {
            self.raise(
                now_s,
                AlarmKind::VoltageLimit,
                Severity::Critical,
                format!(
                    "robot input {v:.0} V at {p_now:.0} W, {payout:.0} m out; {stop_ahead_m:.1} m further it would be {} \
                     (minimum {:.0} V): stopped before a brown-out; lower the arm or drive speed, or return",
                    said(stop_at),
                    pw.min_input_v
                ),
                out,
            );
        }
        let warn_floor = pw.min_input_v + c.voltage_warn_margin_v;
        if v < warn_floor || warn_at.is_none_or(|u| u < warn_floor) {
            self.raise(
                now_s,
                AlarmKind::LowVoltage,
                Severity::Warning,
                format!(
                    "robot input {v:.0} V at {p_now:.0} W, {payout:.0} m out; {:.0} m further at this draw: {} (minimum {:.0} V)",
                    c.power_lookahead_m,
                    said(warn_at),
                    pw.min_input_v
                ),
                out,
            );
        }
    }

    /// A drive that answered before and has been silent for `winch_stale_s`: the robot is
    /// stopped (the payout no longer follows it) until an operator clears it with the drive
    /// answering again.
    pub(super) fn supervise_winch_link(&mut self, now_s: f64, out: &mut Vec<Output>) {
        // Silence since the first step counts when a drive is configured but never answered.
        let since = self.winch.last_at_s.or(self.cfg.winch_expected.then_some(self.started_s).flatten());
        if let Some(at) = since
            && now_s - at - self.winch.away_s > self.cfg.winch_stale_s
            && !self.stopping
        {
            self.raise(
                now_s,
                AlarmKind::WinchLink,
                Severity::Critical,
                format!("no reading from the winch drive for {:.1} s", now_s - at),
                out,
            );
        }
    }

    pub(super) fn supervise_winch(&mut self, now_s: f64, w: &WinchReading, out: &mut Vec<Output>) {
        let c = self.cfg.clone();
        if w.tension_n > c.over_tension_n {
            self.raise(
                now_s,
                AlarmKind::OverTension,
                Severity::Critical,
                format!("winch tension {:.0} N above {:.0} N", w.tension_n, c.over_tension_n),
                out,
            );
        }
        if let Some(st) = self.last_traction {
            let slack = w.payout_m - st.chainage_m;
            if slack > c.slack_alarm_m {
                self.raise(
                    now_s,
                    AlarmKind::Slack,
                    Severity::Critical,
                    format!("slack {slack:.1} m at the entrance (limit {:.1} m)", c.slack_alarm_m),
                    out,
                );
            }
        }
        let grace_s = super::WINCH_RESET_GRACE * self.cfg.winch_stale_s;
        let resetting = self.winch.reset_at_s.is_some_and(|at| now_s - at < grace_s);
        if w.faults != 0 && !resetting {
            self.raise(
                now_s,
                AlarmKind::WinchFault,
                Severity::Critical,
                format!("winch drive faults: {}", winch_fault_names(w.faults).join(", ")),
                out,
            );
        }
    }
}
