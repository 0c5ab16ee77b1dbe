//! The results of the robot commands an operator's command led to, fed back: a refusal that
//! names the robot's failsafes, a cause that persists, a command a stop overtook, one that
//! failed (its setting dropped, or sent again from what the core wants).

use super::alarms::{AlarmKind, Severity};
use super::io::Output;
use super::{Core, frame_index, names};
use crate::commands::CommandResult;
use protocol::{Command, Failsafes, Reject};

impl Core {
    /// A robot command ended. A failed one leaves the robot's state unknown: it is sent again
    /// from what the core wants, and an operator's setting the robot refused is dropped.
    pub(super) fn command_ended(
        &mut self,
        now_s: f64,
        cmd: Command,
        result: CommandResult,
        out: &mut Vec<Output>,
    ) {
        match result {
            CommandResult::Rejected { reason: Reject::FailsafeActive { failsafes } } => {
                self.robot_failsafes_seen(now_s, failsafes, out)
            }
            CommandResult::Rejected { reason: Reject::CausePersists { failsafes } } => {
                self.cause_persists(now_s, failsafes, out)
            }
            _ => {}
        }
        if cmd == Command::EmergencyStop && result == CommandResult::Done {
            self.alarms.estop_pending = false;
        }
        if result == CommandResult::Done {
            return;
        }
        if let CommandResult::Superseded { by_stop, .. } = result {
            if by_stop {
                self.overtaken_by_stop(cmd);
            }
            // (Else a newer command of the same slot replaced it: what the core sent since is
            // what it wants, nothing to do.)
            return;
        }
        self.failed(cmd, matches!(result, CommandResult::Rejected { .. }));
    }

    /// A robot failsafe still latched after a clear: the alarm that stands for it comes back,
    /// saying why.
    fn cause_persists(&mut self, now_s: f64, failsafes: Failsafes, out: &mut Vec<Output>) {
        self.alarms.clearing.0 = self.alarms.clearing.0.difference(failsafes);
        self.alarms.robot_failsafes = self.alarms.robot_failsafes.union(failsafes);
        let mut rest = failsafes;
        for kind in [AlarmKind::LinkLoss, AlarmKind::EmergencyStop, AlarmKind::Leak] {
            let bits = self.failsafes_of(kind);
            if failsafes.contains(bits) {
                rest = rest.difference(bits);
                let why = format!("{} is still latched on the robot: its cause persists", names(bits));
                self.raise(now_s, kind, Severity::Critical, why, out);
            }
        }
        if !rest.is_empty() {
            self.alarms.robot_alarm_bits = self.alarms.robot_alarm_bits.union(rest);
            let why = format!("robot failsafe: {} (its cause persists)", names(rest));
            self.raise(now_s, AlarmKind::RobotFailsafe, Severity::Critical, why, out);
        }
    }

    /// A stop overtook `cmd`: the robot may have run it before the stop, never after. A drive
    /// is the stop's business; the arm or the jet it started by hand is dropped (the core never
    /// starts motion again on its own after a stop: a new operator command must ask) and its
    /// off state sent, since the robot may or may not have run it.
    fn overtaken_by_stop(&mut self, cmd: Command) {
        let running = self.running();
        match cmd {
            Command::SetArm { .. } => {
                if !running {
                    self.hand.set.arm_rpm = 0.0;
                }
                self.sent.arm = None;
            }
            Command::SetJet { .. } => {
                if !running {
                    self.hand.set.jet_pa = 0.0;
                }
                self.sent.jet = None;
            }
            _ => {}
        }
    }

    /// `cmd` failed (`refused` by the robot, or no final answer): the robot's state is unknown,
    /// so what the core wants is sent again; an operator's setting the robot refused is dropped.
    fn failed(&mut self, cmd: Command, refused: bool) {
        let running = self.running();
        match cmd {
            Command::Drive { velocity_m_s } => {
                // A hand drive that failed in any way ends: its operator was told so, and the
                // core does not drive again on its own (issue 23, finding 1). The robot's
                // state is unknown, so a stop is sent. A mission's drive is sent again.
                if (refused || !running) && self.hand.set.velocity_m_s as f32 == velocity_m_s {
                    self.hand.set.velocity_m_s = 0.0;
                }
                self.sent.velocity = None;
            }
            Command::Stop => self.sent.velocity = None,
            Command::SetArm { rpm } => {
                if refused && self.hand.set.arm_rpm as f32 == rpm {
                    self.hand.set.arm_rpm = 0.0;
                }
                self.sent.arm = None;
            }
            Command::SetJet { pressure_pa, .. } => {
                if refused && self.hand.set.jet_pa as f32 == pressure_pa {
                    self.hand.set.jet_pa = 0.0;
                }
                self.sent.jet = None;
            }
            Command::SetPreload { frame, target } => {
                let i = frame_index(frame);
                if refused && self.hand.set.preload[i] == Some(target) {
                    self.hand.set.preload[i] = None;
                }
                self.sent.preload[i] = None;
            }
            Command::SetBend { .. } => self.sent.bend = None,
            Command::ClearFailsafe { failsafes } if !refused => {
                // Not known to have been cleared: take the latched bits as news again.
                self.alarms.clearing.0 = self.alarms.clearing.0.difference(failsafes);
            }
            _ => {}
        }
    }
}
