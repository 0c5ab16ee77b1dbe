//! Operator commands: each checked against the core's state (refused with a reason in plain
//! words, or taken), and the results of the robot commands they led to, fed back.

use super::WinchMode;
use super::alarms::{Alarm, AlarmKind, AlarmPhase, Severity};
use super::io::{Operator, Output, Refusal};
use super::mission::{Checkpoint, State};
use super::traction::TractionMonitor;
use super::{
    Core, ENTRANCE_M, HandEnded, HandLease, MAX_SPEED_M_S, Manual, describe_preload, frame_index, names,
};
use protocol::{Command, Failsafes};

/// What the operator set by hand, and the leases of motion by hand.
#[derive(Debug, Default)]
pub(crate) struct Hand {
    /// What the operator set by hand.
    pub(crate) set: Manual,
    /// The hand drive's lease (none: no hand drive, or one without expiry).
    pub(crate) drive: Option<HandLease>,
    /// The hand-set winch line speed's lease.
    pub(crate) winch: Option<HandLease>,
    /// The latest hand motion ended for want of a renewal.
    pub(crate) ended: Option<HandEnded>,
}

impl Core {
    pub(super) fn operator(
        &mut self,
        now_s: f64,
        op: Operator,
        out: &mut Vec<Output>,
    ) -> Result<(), Refusal> {
        match op {
            Operator::Plan(profile) => self.plan(profile),
            Operator::StartMission(steps) => self.start_mission(steps, out),
            Operator::Pause => self.pause_by_operator(out),
            Operator::Resume => self.resume(out),
            Operator::Abort => self.abort(out),
            Operator::ClearAlarm(kind, why) => self.clear_alarm(now_s, kind, &why, out),
            Operator::ClearFailsafes(f) => {
                if !self.link_up {
                    return Err(Refusal::new("link_down", "no link to the robot"));
                }
                self.clear_on_robot(now_s, f, out);
                Ok(())
            }
            Operator::Winch { mode, hold } => self.set_winch(now_s, mode, hold),
            Operator::Renew(h) => self.renew(now_s, h),
            Operator::EndHand { client } => {
                self.expire_hand(now_s, Some(&client), out);
                Ok(())
            }
            Operator::EmergencyStop => {
                self.emergency_stop(now_s, out);
                Ok(())
            }
            Operator::Drive { velocity_m_s, hold } => self.drive(now_s, velocity_m_s, hold),
            Operator::Stop => {
                self.hand.set.velocity_m_s = 0.0;
                if self.running() {
                    self.pause("stopped by the operator".into(), out);
                }
                // Sent even if the core believes the robot stands: the operator asked.
                self.sent.velocity = None;
                Ok(())
            }
            Operator::Preload { frame, target } => {
                self.by_hand("setting the preload")?;
                self.hand.set.preload[frame_index(frame)] = Some(target);
                Ok(())
            }
            Operator::Arm { rpm } => {
                self.by_hand("running the arm")?;
                if rpm > 0.0 {
                    self.not_held()?;
                }
                self.hand.set.arm_rpm = rpm;
                Ok(())
            }
            Operator::Jet { on, pressure_pa } => {
                self.by_hand("opening the jet")?;
                if on {
                    self.not_held()?;
                }
                self.hand.set.jet_pa = if on { pressure_pa.max(0.0) } else { 0.0 };
                Ok(())
            }
            Operator::Shutdown => {
                self.shutdown(out);
                Ok(())
            }
        }
    }

    /// A mission is running (not paused).
    pub(super) fn running(&self) -> bool {
        self.mission.as_ref().is_some_and(|m| m.state == State::Running)
    }

    /// What is set by hand waits while a mission runs.
    fn by_hand(&self, what: &str) -> Result<(), Refusal> {
        if self.running() {
            Err(Refusal::new("mission_running", format!("a mission is running; pause it before {what}")))
        } else {
            Ok(())
        }
    }

    fn plan(&mut self, profile: domain::profile::Profile) -> Result<(), Refusal> {
        if self.mission_active() {
            return Err(Refusal::new("mission_active", "a run is in progress; the plan stays"));
        }
        self.traction = TractionMonitor::new(self.traction.params.clone(), profile);
        Ok(())
    }

    fn start_mission(
        &mut self,
        steps: Vec<super::mission::Step>,
        out: &mut Vec<Output>,
    ) -> Result<(), Refusal> {
        if self.mission_active() {
            return Err(Refusal::new("mission_active", "a run is in progress (running or paused)"));
        }
        if self.stopping {
            return Err(Refusal::new("stopping", "the station is shutting down"));
        }
        // A new run sets the robot moving: what refuses a resume refuses a start (a latched
        // alarm, no link), or clearing the alarm would drive off unasked.
        self.may_move()?;
        // The mission takes over from anything set by hand.
        self.hand.set = Manual::default();
        self.mission = Some(Checkpoint::start(steps));
        self.checkpoint(out);
        Ok(())
    }

    fn pause_by_operator(&mut self, out: &mut Vec<Output>) -> Result<(), Refusal> {
        if !self.running() {
            return Err(Refusal::new("not_running", "no mission is running"));
        }
        self.pause("paused by the operator".into(), out);
        Ok(())
    }

    fn resume(&mut self, out: &mut Vec<Output>) -> Result<(), Refusal> {
        if !self.mission.as_ref().is_some_and(|m| m.state == State::Paused) {
            return Err(Refusal::new("not_paused", "no mission is paused"));
        }
        self.may_move()?;
        if let Some(m) = &mut self.mission {
            m.state = State::Running;
            m.reason = None;
        }
        self.hand.set = Manual { preload: self.hand.set.preload, ..Manual::default() };
        self.checkpoint(out);
        Ok(())
    }

    fn abort(&mut self, out: &mut Vec<Output>) -> Result<(), Refusal> {
        if !self.mission_active() {
            return Err(Refusal::new("no_mission", "no mission is running or paused"));
        }
        if let Some(m) = &mut self.mission {
            m.state = State::Aborted;
            m.reason = Some("aborted by the operator".into());
        }
        self.checkpoint(out);
        Ok(())
    }

    /// An operator clears an alarm, saying why: refused while its cause is known to persist;
    /// the robot's failsafe it names is cleared on the robot too, and only that one.
    fn clear_alarm(
        &mut self,
        now_s: f64,
        kind: AlarmKind,
        why: &str,
        out: &mut Vec<Output>,
    ) -> Result<(), Refusal> {
        if !self.alarms.active.contains_key(&kind) {
            return Err(Refusal::new("not_active", format!("no {} alarm is active", kind.name())));
        }
        if kind == AlarmKind::LinkLoss && !self.link_up {
            return Err(Refusal::new("link_down", "the link is still down"));
        }
        // An alarm that stands for a failsafe latched on the robot is cleared there too: not
        // while the robot cannot be told, or the station would show clear what the robot holds.
        let bits = self.failsafes_of(kind);
        if !bits.is_empty() && !self.link_up {
            return Err(Refusal::new(
                "link_down",
                format!(
                    "the link is down: the robot holds its failsafe ({}) until it is told to clear it; clear the {} alarm once the link is up",
                    names(bits),
                    kind.name()
                ),
            ));
        }
        if kind == AlarmKind::WinchLink
            && self.winch.last_at_s.is_none_or(|at| self.now_s.max(now_s) - at > self.cfg.winch_stale_s / 2.0)
        {
            return Err(Refusal::new(
                "cause_persists",
                "the winch drive is still not answering; it must read again before the alarm is cleared",
            ));
        }
        let a = self.alarms.active.remove(&kind).expect("checked");
        out.push(Output::Alarm(Alarm {
            kind,
            severity: a.severity,
            reason: format!("cleared: {why}"),
            phase: AlarmPhase::Cleared,
        }));
        match kind {
            AlarmKind::Slip => self.alarms.slipping_since = None,
            AlarmKind::Snag => self.alarms.snag_since = None,
            // The drive's latched faults are reset through its command register.
            AlarmKind::WinchFault => {
                out.push(Output::WinchResetFaults);
                self.winch.reset_at_s = Some(now_s);
            }
            _ => {}
        }
        if kind == AlarmKind::RobotFailsafe {
            self.alarms.robot_alarm_bits = Failsafes::NONE;
        }
        if !bits.is_empty() {
            self.clear_on_robot(now_s, bits, out);
        }
        Ok(())
    }

    fn set_winch(&mut self, now_s: f64, mode: WinchMode, hold: Option<super::Hold>) -> Result<(), Refusal> {
        // (Telemetry from before a link loss says nothing: the robot has stopped on its own
        // failsafe, and the operator may need to brake or reel by hand.)
        let moving = (self.link_up && self.last_telemetry.is_some_and(|t| t.speed_m_s.abs() > 0.005))
            || self.hand.set.velocity_m_s != 0.0
            || self.running();
        if self.winch.last.is_none() {
            return Err(Refusal::new(
                "no_winch",
                "no readings from a winch drive (none configured, or it does not answer)",
            ));
        }
        // A brake or a fixed line speed under a moving robot pulls the tether against it or
        // leaves it slack: both are set with the robot stopped.
        if matches!(mode, WinchMode::Lock | WinchMode::Manual(_)) && moving {
            return Err(Refusal::new(
                "robot_moving",
                format!(
                    "the robot is moving: stop it before the winch goes to {} (the tether would be pulled or left slack)",
                    mode.name()
                ),
            ));
        }
        self.winch.mode = mode;
        self.hand.winch = match (mode, hold) {
            (WinchMode::Manual(v), Some(h)) if v != 0.0 => {
                Some(HandLease { until_s: now_s + h.hold_s, client: h.client, hold_s: h.hold_s })
            }
            _ => None,
        };
        Ok(())
    }

    fn renew(&mut self, now_s: f64, h: super::Hold) -> Result<(), Refusal> {
        let mut renewed = false;
        for lease in [&mut self.hand.drive, &mut self.hand.winch].into_iter().flatten() {
            if lease.client == h.client {
                lease.hold_s = h.hold_s;
                lease.until_s = now_s + h.hold_s;
                renewed = true;
            }
        }
        if !renewed {
            return Err(Refusal::new(
                "no_hand_motion",
                format!("{} has no motion by hand to renew", h.client),
            ));
        }
        Ok(())
    }

    fn emergency_stop(&mut self, now_s: f64, out: &mut Vec<Output>) {
        out.push(Output::Robot(Command::EmergencyStop));
        self.alarms.estop_pending = true;
        self.sent.velocity = Some(0.0);
        self.hand.set.velocity_m_s = 0.0;
        self.raise(
            now_s,
            AlarmKind::EmergencyStop,
            Severity::Critical,
            "emergency stop by an operator".into(),
            out,
        );
    }

    fn drive(&mut self, now_s: f64, velocity_m_s: f64, hold: Option<super::Hold>) -> Result<(), Refusal> {
        self.by_hand("driving by hand")?;
        let max = MAX_SPEED_M_S;
        if !(velocity_m_s.is_finite() && velocity_m_s.abs() <= max + 1e-9) {
            return Err(Refusal::new(
                "out_of_range",
                format!("velocity {velocity_m_s} m/s is outside ±{max:.4} m/s"),
            ));
        }
        if velocity_m_s != 0.0 {
            self.may_move()?;
        }
        let x = self.last_traction.map_or(0.0, |t| t.chainage_m);
        if velocity_m_s < 0.0 && x <= ENTRANCE_M {
            return Err(Refusal::new(
                "at_entrance",
                format!("the robot is at the entrance ({x:.2} m): it cannot reverse further"),
            ));
        }
        self.hand.set.velocity_m_s = velocity_m_s;
        self.hand.drive = match hold {
            Some(h) if velocity_m_s != 0.0 => {
                Some(HandLease { until_s: now_s + h.hold_s, client: h.client, hold_s: h.hold_s })
            }
            _ => None,
        };
        Ok(())
    }

    fn shutdown(&mut self, out: &mut Vec<Output>) {
        self.stopping = true;
        self.hand.set = Manual { preload: self.hand.set.preload, ..Manual::default() };
        if let Some(m) = &mut self.mission
            && matches!(m.state, State::Running | State::Paused)
        {
            m.state = State::Paused;
            m.reason = Some("the station was stopped".into());
            self.checkpoint(out);
        }
    }

    /// What a reconnect sends again, in words for the event log.
    pub(super) fn restore_text(&self) -> String {
        let x = self.last_traction.map_or(0.0, |t| t.chainage_m);
        let [front, rear] = self.preload_targets(x);
        let mut text = format!(
            "link up: preload front {}, rear {} sent again; the robot stays stopped",
            describe_preload(front),
            describe_preload(rear)
        );
        let m = self.hand.set;
        if m.arm_rpm > 0.0 || m.jet_pa > 0.0 {
            text.push_str(&format!(
                "; arm {:.0} rpm and jet {:.0} bar come back once no critical alarm holds the robot",
                m.arm_rpm,
                m.jet_pa / 1e5
            ));
        }
        if self.alarms.estop_pending {
            text.push_str("; the emergency stop is sent again");
        }
        text
    }

    /// No critical alarm holds the robot, and the robot reports no failsafe latched that no
    /// clear is under way for (its own word counts, whatever the station's alarms say).
    fn not_held(&self) -> Result<(), Refusal> {
        if let Some(k) = self.blocking() {
            return Err(Refusal::new(
                "alarm_active",
                format!(
                    "the {} alarm holds the robot; clear it first (POST /api/v1/alarms/{}/clear)",
                    k.name().replace('_', " "),
                    k.name()
                ),
            ));
        }
        let latched = self.alarms.robot_failsafes;
        if self.link_up && !latched.is_empty() {
            return Err(Refusal::new(
                "robot_failsafe",
                format!(
                    "the robot holds its failsafe ({}) latched; clear it first (POST /api/v1/robot/failsafes/clear)",
                    names(latched).replace('_', " ")
                ),
            ));
        }
        Ok(())
    }

    /// The robot may be set moving: nothing holds it and the link is up.
    fn may_move(&self) -> Result<(), Refusal> {
        self.not_held()?;
        if self.link_up { Ok(()) } else { Err(Refusal::new("link_down", "no link to the robot")) }
    }
}
