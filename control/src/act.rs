//! What the robot is told each step: the mission's or the hand's motion, clamped by the
//! supervisor and the winch, and the preload for the diameter ahead.

use super::*;

/// What the robot and the winch were last told, so only changes are sent.
#[derive(Debug, Default)]
pub(crate) struct Sent {
    /// Robot velocity, m/s.
    pub(crate) velocity: Option<f64>,
    /// Arm speed, rpm.
    pub(crate) arm: Option<f64>,
    /// Jet pressure, Pa.
    pub(crate) jet: Option<f64>,
    /// Preload targets, front and rear.
    pub(crate) preload: [Option<PreloadTarget>; 2],
    /// The winch setpoint.
    pub(crate) winch: Option<WinchSetpoint>,
    /// The bend (curvature 1/m, centre rad).
    pub(crate) bend: Option<(f32, f32)>,
}

impl Sent {
    /// The robot forgets nothing it was told, but a new session must be told it all again
    /// (a reconnect, a restart): everything but the winch's setpoint.
    pub(crate) fn forget_robot(&mut self) {
        *self = Sent { winch: self.winch, ..Sent::default() };
    }
}

/// Whether `v` is news for `slot` (what was last sent), taking it if so: each command is sent
/// only when what it says changes.
pub(crate) fn changed<T: PartialEq + Copy>(slot: &mut Option<T>, v: T) -> bool {
    let news = *slot != Some(v);
    if news {
        *slot = Some(v);
    }
    news
}

impl Core {
    /// Decide the robot's and the winch's commands from the mission and the alarms.
    pub(crate) fn act(&mut self, now_s: f64, out: &mut Vec<Output>) {
        let x = self.last_traction.map_or(0.0, |t| t.chainage_m);
        let mut want = self.want(now_s, x, out);
        if self.blocking().is_some() || !self.link_up || self.stopping {
            want = Want::STOP;
        }
        if want.velocity_m_s > 0.0 && self.last_traction.is_some_and(|t| t.margin_n < self.cfg.slow_margin_n)
        {
            want.velocity_m_s *= self.cfg.slow_factor;
        }

        // Robot commands, only when they change.
        if self.link_up && want.velocity_m_s == 0.0 {
            self.send_velocity(now_s, 0.0, out);
        }
        if self.link_up {
            let targets = self.preload_targets(x);
            for (i, frame) in [WheelFrame::Front, WheelFrame::Rear].into_iter().enumerate() {
                if changed(&mut self.sent.preload[i], targets[i]) {
                    out.push(Output::Robot(Command::SetPreload { frame, target: targets[i] }));
                }
            }
            self.send_settings(x, &want, out);
            // A stop goes before the arm and the jet, a drive after them: a stop supersedes
            // the motion commands with lower ids (WIRE.md v3), so what the same step starts
            // must come after it.
            if want.velocity_m_s != 0.0 {
                self.send_velocity(now_s, want.velocity_m_s, out);
            }
        } else {
            // A robot without a link stops on its own failsafe: the next drive starts it anew.
            self.winch.told_forward = None;
        }

        self.act_winch(want.winch_tension, out);
    }

    pub(crate) fn send_velocity(&mut self, now_s: f64, v: f64, out: &mut Vec<Output>) {
        if changed(&mut self.sent.velocity, v) {
            out.push(Output::Robot(if v == 0.0 {
                Command::Stop
            } else {
                Command::Drive { velocity_m_s: v as f32 }
            }));
            if v <= 0.0 {
                self.winch.told_forward = None;
            } else if self.winch.told_forward.is_none_or(|(old, _)| old != v) {
                self.winch.told_forward = Some((v, now_s));
            }
        }
    }

    /// End motion by hand whose lease ran out (or, with `gone`, that client's at once): the
    /// drive stops, a hand-set line speed becomes LOCK, and the notice says why.
    pub(crate) fn expire_hand(&mut self, now_s: f64, gone: Option<&str>, out: &mut Vec<Output>) {
        // A lease outlives nothing it stood for.
        if self.hand.set.velocity_m_s == 0.0 || self.mission_active() {
            self.hand.drive = None;
        }
        if !matches!(self.winch.mode, WinchMode::Manual(_)) {
            self.hand.winch = None;
        }
        let ends = |l: &Option<HandLease>| {
            l.as_ref().is_some_and(|l| gone.map_or(now_s >= l.until_s, |c| c == l.client))
        };
        let why = |l: &HandLease| match gone {
            Some(_) => format!("the console of {} closed its connection", l.client),
            None => format!("{} did not renew it within {:.1} s", l.client, l.hold_s),
        };
        if ends(&self.hand.drive) {
            let l = self.hand.drive.take().expect("checked");
            let reason =
                format!("hand drive at {:.2} m/min stopped: {}", self.hand.set.velocity_m_s * 60.0, why(&l));
            self.hand.set.velocity_m_s = 0.0;
            out.push(Output::Notice { kind: "manual_drive_expired", text: reason.clone() });
            self.hand.ended = Some(HandEnded { kind: "manual_drive_expired", reason, at_s: now_s });
        }
        if ends(&self.hand.winch) {
            let l = self.hand.winch.take().expect("checked");
            let speed = match self.winch.mode {
                WinchMode::Manual(v) => v * 60.0,
                _ => 0.0,
            };
            let reason = format!("hand-set line speed {speed:.2} m/min ended, winch locked: {}", why(&l));
            self.winch.mode = WinchMode::Lock;
            out.push(Output::Notice { kind: "manual_winch_expired", text: reason.clone() });
            self.hand.ended = Some(HandEnded { kind: "manual_winch_expired", reason, at_s: now_s });
        }
    }

    /// Preload targets (front, rear) for chainage `x`: the operator's while no mission runs,
    /// else the policy's.
    pub(crate) fn preload_targets(&self, x: f64) -> [PreloadTarget; 2] {
        let policy = PreloadTarget::CompressionM(self.preload_for(x) as f32);
        let running = self.mission.as_ref().is_some_and(|m| m.state == State::Running);
        if running { [policy; 2] } else { self.hand.set.preload.map(|p| p.unwrap_or(policy)) }
    }

    /// Preload for chainage `x`: raised near a narrowing step of the planned profile (Eq. 40
    /// needs it), the cruise value elsewhere.
    pub(crate) fn preload_for(&self, x: f64) -> f64 {
        let lead = self.cfg.step_lead_m;
        let near_step =
            self.traction.steps().iter().any(|s| x > s.chainage_m - lead && x < s.chainage_m + lead);
        if near_step { self.cfg.step_preload_m } else { self.cfg.cruise_preload_m }
    }

    /// What the mission wants now (it advances, and says so at a new step), or, with none
    /// running, what the operator set by hand (reversing holds tension and stops at the
    /// entrance). Nothing is decided before the robot's position is known.
    fn want(&mut self, now_s: f64, x: f64, out: &mut Vec<Output>) -> Want {
        let running = self.mission.as_ref().is_some_and(|m| m.state == State::Running);
        match &mut self.mission {
            // Nothing is decided before the robot's position is known.
            Some(m) if running && self.last_traction.is_some() => {
                let (w, changed) = m.advance(x, now_s);
                if changed {
                    out.push(Output::Checkpoint(m.clone()));
                }
                w
            }
            Some(_) if running => Want::STOP,
            // No mission running: what the operator set by hand (reversing holds tension and
            // stops at the entrance).
            _ if self.hand.set.velocity_m_s < 0.0 && x <= ENTRANCE_M => {
                self.hand.set.velocity_m_s = 0.0;
                out.push(Output::Notice {
                    kind: "entrance_reached",
                    text: format!("reversing by hand stopped at the entrance ({x:.2} m)"),
                });
                Want { arm_rpm: self.hand.set.arm_rpm, jet_pa: self.hand.set.jet_pa, ..Want::STOP }
            }
            _ => Want {
                velocity_m_s: self.hand.set.velocity_m_s,
                arm_rpm: self.hand.set.arm_rpm,
                jet_pa: self.hand.set.jet_pa,
                winch_tension: self.hand.set.velocity_m_s < 0.0,
            },
        }
    }

    /// The jet, the arm and the bend, each sent only when it changes.
    fn send_settings(&mut self, x: f64, want: &Want, out: &mut Vec<Output>) {
        if changed(&mut self.sent.jet, want.jet_pa) {
            out.push(Output::Robot(Command::SetJet {
                on: want.jet_pa > 0.0,
                pressure_pa: want.jet_pa as f32,
            }));
        }
        if changed(&mut self.sent.arm, want.arm_rpm) {
            out.push(Output::Robot(Command::SetArm { rpm: want.arm_rpm as f32 }));
        }
        // The pipe's curvature where the robot is, from the planned profile: the firmware
        // drives each wheel at its path's speed (MODEL.md, "Wheels in a bend").
        let bend = match self.traction.profile().placed_at(x).section.bend_of() {
            Some((_, r, plane)) => ((1.0 / r) as f32, plane.centre_angle_rad() as f32),
            None => (0.0, 0.0),
        };
        if self.cfg.tell_bends && changed(&mut self.sent.bend, bend) {
            out.push(Output::Robot(Command::SetBend { curvature_per_m: bend.0, centre_rad: bend.1 }));
        }
    }
}
