//! The control core, sans-IO: `step(now, input) -> outputs`. Fed by telemetry, winch
//! readings, link state, operator commands and ticks; it answers with robot commands, winch
//! setpoints, alarms and mission checkpoints. One file per responsibility: [`io`] (inputs and
//! outputs), `operator` (operator commands and command results), [`alarms`] (the safety
//! supervisor), [`coordinator`] (the winch), [`mission`], [`traction`]; this file the core's
//! state and its `act` (what the robot is told). It holds
//! - the winch coordinator (AUTO: line speed follows the robot, trimmed to hold a small
//!   back-tension; TENSION; LOCK; MANUAL),
//! - the traction monitor ([`traction`]),
//! - the safety supervisor: every alarm raised once with its reason, repeated while active,
//!   cleared only by an operator,
//! - the mission executor ([`mission`]).
//!
//! Invariant: no I/O and no clock; `now` is an argument. The same core runs in the station
//! and in the lockstep harness against the plant.

mod act;
pub mod alarms;
pub mod commands;
mod config;
pub mod coordinator;
mod ended;
pub mod io;
pub mod mission;
mod operator;
mod snapshot;
pub mod traction;

use act::Sent;
use alarms::Supervision;
pub use alarms::{Alarm, AlarmKind, AlarmPhase, Severity};
pub use config::ControlConfig;
pub use coordinator::WinchMode;
use coordinator::WinchSide;
pub use io::{Hold, Input, Operator, Output, Refusal};
use operator::Hand;
pub use snapshot::{HandEnded, HandMotion, MissionProgress, PowerState, Snapshot};

use domain::model::Params;
use domain::profile::Profile;
use mission::{Checkpoint, State, Want};
use protocol::{Command, Failsafes, PreloadTarget, Telemetry, WheelFrame};
use traction::{TractionMonitor, TractionState};

/// Reversing by hand stops here, m of chainage: the robot stays in the pipe (a Return step
/// ends at the same place).
pub const ENTRANCE_M: f64 = 0.5;

/// The robot's top speed, m/s (`domain::limits`).
pub use domain::limits::MAX_SPEED_M_S;

/// How often the predicted reach is recomputed, s.
pub const REACH_EVERY_S: f64 = 5.0;

/// After a `ClearFailsafe`, telemetry that still shows the cleared bits (sent before the robot
/// acted on it) is not taken as a new failsafe for this long, s. A cause that persists is
/// reported by the robot's refusal at once.
pub const CLEAR_GRACE_S: f64 = 1.0;

/// An odometry step between two samples beyond this (and beyond what full speed covers in
/// their interval) is a restart, not motion, m.
pub const ODOMETRY_JUMP_M: f64 = 0.5;

/// After the winch drive is told to reset its faults, readings older than the reset may still
/// arrive (one is in flight, the drive applies the reset on its next cycle): their faults are
/// not taken as new for this share of [`ControlConfig::winch_stale_s`] (0.5 s at 1×). Faults
/// still latched after it raise `winch_fault` again.
pub const WINCH_RESET_GRACE: f64 = 0.5;
/// A gap between two steps of the core longer than this (the control task steps at least
/// every 0.1 s) is time the station was away, not scheduled; see [`Core::step`].
pub const AWAY_S: f64 = 0.5;

pub use domain::winch::{
    Reading as WinchReading, Setpoint as WinchSetpoint, fault_names as winch_fault_names,
};

/// What the operator set by hand (used while no mission runs). Motion is forgotten on a
/// critical alarm; arm and jet survive a link loss (restored once it is cleared); a preload
/// target is kept until the operator changes it or a mission starts.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Manual {
    velocity_m_s: f64,
    arm_rpm: f64,
    jet_pa: f64,
    preload: [Option<PreloadTarget>; 2],
}

/// A hand motion's lease on the core's time.
#[derive(Debug, Clone, PartialEq)]
struct HandLease {
    client: String,
    hold_s: f64,
    until_s: f64,
}

/// The control core.
#[derive(Debug)]
pub struct Core {
    cfg: ControlConfig,
    traction: TractionMonitor,
    link_up: bool,
    /// Added to the robot's odometry for the chainage: what its restarts reset, m.
    odometry_offset_m: f64,
    /// The first time the core was stepped, s.
    started_s: Option<f64>,
    /// The latest time the core was stepped, s.
    now_s: f64,
    /// When the link went down (none while it is up, or before it was ever up), s, and the
    /// payout then, m.
    link_down_at_s: Option<f64>,
    link_down_payout_m: Option<f64>,
    last_telemetry: Option<Telemetry>,
    last_traction: Option<TractionState>,
    mission: Option<Checkpoint>,
    /// The station is shutting down.
    stopping: bool,
    /// The last reach scan: when (s) and its result.
    reach: Option<(f64, Option<f64>)>,
    /// Power over the tether, from the latest telemetry.
    last_power: Option<PowerState>,
    /// What the robot and the winch were last told (`act.rs`).
    sent: Sent,
    /// The winch coordinator's state (`coordinator.rs`).
    winch: WinchSide,
    /// What the operator set by hand, and its leases (`operator.rs`).
    hand: Hand,
    /// The safety supervisor's state (`alarms.rs`).
    alarms: Supervision,
}

impl Core {
    /// A core for a planned profile.
    pub fn new(cfg: ControlConfig, params: Params, planned: Profile) -> Core {
        Core {
            cfg,
            traction: TractionMonitor::new(params, planned),
            link_up: false,
            odometry_offset_m: 0.0,
            started_s: None,
            now_s: 0.0,
            link_down_at_s: None,
            link_down_payout_m: None,
            last_telemetry: None,
            last_traction: None,
            mission: None,
            stopping: false,
            reach: None,
            last_power: None,
            sent: Sent::default(),
            winch: WinchSide::default(),
            hand: Hand::default(),
            alarms: Supervision::default(),
        }
    }

    /// A mission is running or paused.
    pub fn mission_active(&self) -> bool {
        self.mission.as_ref().is_some_and(|m| matches!(m.state, State::Running | State::Paused))
    }

    /// Resume from a stored checkpoint (after a restart): the mission comes back paused.
    pub fn restore(&mut self, mut cp: Checkpoint) {
        if cp.state == State::Running {
            cp.state = State::Paused;
            cp.reason = Some("station restarted".into());
        }
        self.mission = Some(cp);
    }

    /// The latest traction assessment.
    pub fn traction(&self) -> Option<TractionState> {
        self.last_traction
    }

    /// No alarm is active.
    pub fn alarms_quiet(&self) -> bool {
        self.alarms.active.is_empty()
    }

    /// The traction monitor (same equations as `robot-stub analyze`).
    pub fn traction_monitor(&self) -> &TractionMonitor {
        &self.traction
    }

    /// The current state, for the API.
    pub fn snapshot(&self) -> Snapshot {
        let x = self.last_traction.map_or(0.0, |t| t.chainage_m);
        Snapshot {
            link_up: self.link_up,
            winch_mode: self.winch.mode,
            winch_commanded: self.sent.winch,
            winch: self.winch.last,
            winch_age_s: self.winch.last_at_s.map(|at| (self.now_s - at).max(0.0)),
            traction: self.last_traction,
            power: self.last_power,
            hand: [("drive", &self.hand.drive), ("winch", &self.hand.winch)]
                .into_iter()
                .filter_map(|(kind, l)| {
                    l.as_ref().map(|l| HandMotion {
                        kind,
                        client: l.client.clone(),
                        expires_in_s: (l.until_s - self.now_s).max(0.0),
                        hold_s: l.hold_s,
                    })
                })
                .collect(),
            hand_ended: self.hand.ended.clone(),
            alarms: self.alarms.active.iter().map(|(k, a)| (*k, a.severity, a.reason.clone())).collect(),
            blocking: self.blocking(),
            advice: self.advice(),
            mission: self.mission.as_ref().map(|m| MissionProgress {
                state: m.state,
                step: m.step,
                steps: m.steps.len(),
                eta_s: m.eta_s(x),
                reason: m.reason.clone(),
            }),
        }
    }

    /// Advice when the margin is low: more preload (within its limit) and less speed.
    fn advice(&self) -> Vec<String> {
        let Some(t) = self.last_traction else { return Vec::new() };
        if t.margin_n >= self.cfg.slow_margin_n {
            return Vec::new();
        }
        let p = &self.traction.params;
        let mut out = Vec::new();
        let d = self.traction.profile().diameter_at(t.chainage_m);
        if t.compression_m < p.dx_max_m - 0.001
            && let Ok(f) = p.normal_force(d, p.dx_max_m, p.mu)
        {
            let gain = 6.0 * p.mu * f - t.available_n;
            if gain > 0.0 {
                out.push(format!(
                    "raise the preload from {:.1} mm toward {:.0} mm: up to {:.0} N more traction",
                    t.compression_m * 1e3,
                    p.dx_max_m * 1e3,
                    gain
                ));
            }
        }
        out.push(format!("slow down: margin {:.0} N at {:.1} m", t.margin_n, t.chainage_m));
        out
    }

    /// Shutting down, the robot's stop confirmed (or given up on): brake the winch.
    pub fn lock_winch_for_shutdown(&mut self, now_s: f64) -> Vec<Output> {
        self.winch.locked_for_shutdown = true;
        let mut out = Vec::new();
        self.act(now_s, &mut out);
        out
    }

    /// The mission's checkpoint.
    pub fn mission(&self) -> Option<&Checkpoint> {
        self.mission.as_ref()
    }

    /// One step of the core at station time `now_s`.
    pub fn step(&mut self, now_s: f64, input: Input) -> Vec<Output> {
        // Time in which the station did not step at all (its control task not scheduled: a
        // loaded machine) is not the drive's silence: that clock stops while the station is
        // away, so a reading on its way is not taken for a dead drive.
        let away_s = now_s - self.now_s;
        if self.started_s.is_some() && away_s > AWAY_S {
            self.winch.away_s += away_s;
        }
        self.now_s = self.now_s.max(now_s);
        self.started_s.get_or_insert(now_s);
        match input {
            Input::Operator(op) => self.operate(now_s, op).1,
            other => {
                let mut out = Vec::new();
                self.input(now_s, other, &mut out);
                self.expire_hand(now_s, None, &mut out);
                self.repeat_alarms(now_s, &mut out);
                self.act(now_s, &mut out);
                out
            }
        }
    }

    /// An operator's command: whether the core takes it (or refuses it, saying why) and the
    /// outputs it leads to. The robot commands among them carry it out; their results are the
    /// rest of the operator's answer.
    pub fn operate(&mut self, now_s: f64, op: Operator) -> (Result<(), Refusal>, Vec<Output>) {
        let mut out = Vec::new();
        let verdict = self.operator(now_s, op, &mut out);
        self.expire_hand(now_s, None, &mut out);
        self.repeat_alarms(now_s, &mut out);
        self.act(now_s, &mut out);
        (verdict, out)
    }

    fn input(&mut self, now_s: f64, input: Input, out: &mut Vec<Output>) {
        match input {
            Input::Telemetry(t) => self.telemetry(now_s, t, out),
            Input::Winch(w) => {
                self.winch.last = Some(w);
                self.winch.last_at_s = Some(now_s);
                self.winch.away_s = 0.0;
                self.supervise_winch(now_s, &w, out);
            }
            Input::LinkUp => self.link_is_up(out),
            Input::LinkDown => {
                self.link_up = false;
                if self.link_down_at_s.is_none() {
                    self.link_down_at_s = Some(now_s);
                    self.link_down_payout_m = self.winch.last.map(|w| w.payout_m);
                }
                if !self.stopping {
                    self.raise(
                        now_s,
                        AlarmKind::LinkLoss,
                        Severity::Critical,
                        "no link to the robot".into(),
                        out,
                    );
                }
            }
            Input::Operator(op) => {
                let _ = self.operator(now_s, op, out);
            }
            Input::Tick => self.supervise_winch_link(now_s, out),
            Input::RecorderFault(why) => {
                let why = format!("recording failed: {why}");
                self.raise(now_s, AlarmKind::Recorder, Severity::Warning, why, out)
            }
            Input::StoreFault(why) => self.raise(now_s, AlarmKind::Database, Severity::Warning, why, out),
            Input::StoreRecovered(why) => {
                if let Some(a) = self.alarms.active.remove(&AlarmKind::Database) {
                    out.push(Output::Alarm(Alarm {
                        kind: AlarmKind::Database,
                        severity: a.severity,
                        reason: format!("cleared: {why}"),
                        phase: AlarmPhase::Cleared,
                    }));
                }
            }
            Input::RecordsLost(why) => self.raise(now_s, AlarmKind::Recorder, Severity::Warning, why, out),
            Input::CommandEnded(cmd, result) => self.command_ended(now_s, cmd, result, out),
        }
    }

    /// A telemetry sample: the odometry carried over a robot restart, the traction assessed
    /// (the reach scanned every few seconds), the supervisor run.
    fn telemetry(&mut self, now_s: f64, t: Telemetry, out: &mut Vec<Output>) {
        if let Some(prev) = self.last_telemetry {
            self.check_restart(now_s, &prev, &t, out);
        }
        self.last_telemetry = Some(t);
        // The chainage the station works with: the robot's odometry plus the offset carried
        // over its restarts.
        let mut t = t;
        t.odometry_m = (f64::from(t.odometry_m) + self.odometry_offset_m) as f32;
        let t_w = self.winch.last.map_or(self.cfg.back_tension_n, |w| w.tension_n);
        let mut st = self.traction.assess(&t, t_w);
        // The reach scan walks the profile ahead: every few seconds is plenty.
        let reach = match self.reach {
            Some((at, r)) if now_s - at < REACH_EVERY_S => r,
            _ => {
                let r = self.traction.reach_from(st.chainage_m, st.compression_m, t_w);
                self.reach = Some((now_s, r));
                r
            }
        };
        st.reach_m = reach;
        self.last_traction = Some(st);
        self.supervise(now_s, &t, &st, out);
        self.supervise_winch_link(now_s, out);
    }

    /// A restarted robot starts its clock and its odometry again: the chainage is carried over
    /// from before (a restart does not move it) and held for the operator to confirm.
    fn check_restart(&mut self, now_s: f64, prev: &Telemetry, t: &Telemetry, out: &mut Vec<Output>) {
        let back_s = prev.robot_time.as_secs_f64() - t.robot_time.as_secs_f64();
        let jump_m = f64::from(t.odometry_m) - f64::from(prev.odometry_m);
        let dt = (t.robot_time.as_secs_f64() - prev.robot_time.as_secs_f64()).abs().max(0.02);
        let impossible = jump_m.abs() > ODOMETRY_JUMP_M.max(2.0 * MAX_SPEED_M_S * dt);
        if !(back_s > 1.0 || impossible) {
            return;
        }
        let before = f64::from(prev.odometry_m) + self.odometry_offset_m;
        self.odometry_offset_m = before - f64::from(t.odometry_m);
        let payout = self.winch.last.map_or(String::new(), |w| format!(", winch payout {:.2} m", w.payout_m));
        let why = format!(
            "the robot restarted (its clock {:.1} s → {:.1} s, odometry {:.2} m → {:.2} m): chainage carried over at {before:.2} m{payout}; confirm it before motion",
            prev.robot_time.as_secs_f64(),
            t.robot_time.as_secs_f64(),
            prev.odometry_m,
            t.odometry_m
        );
        self.raise(now_s, AlarmKind::RobotRestart, Severity::Critical, why, out);
    }

    /// A new session: nothing sent before counts, so `act` sends the whole state again. Motion
    /// never resumes by itself (a link loss is a critical alarm).
    fn link_is_up(&mut self, out: &mut Vec<Output>) {
        self.link_up = true;
        self.link_down_at_s = None;
        self.link_down_payout_m = None;
        self.sent.forget_robot();
        if self.alarms.estop_pending {
            out.push(Output::Robot(Command::EmergencyStop));
        }
        out.push(Output::Notice { kind: "state_restored", text: self.restore_text() });
    }

    fn pause(&mut self, reason: String, out: &mut Vec<Output>) {
        if let Some(m) = &mut self.mission
            && m.state == State::Running
        {
            m.state = State::Paused;
            m.reason = Some(reason);
            self.checkpoint(out);
        }
    }

    fn checkpoint(&self, out: &mut Vec<Output>) {
        if let Some(m) = &self.mission {
            out.push(Output::Checkpoint(m.clone()));
        }
    }
}

fn frame_index(f: WheelFrame) -> usize {
    match f {
        WheelFrame::Front => 0,
        WheelFrame::Rear => 1,
    }
}

fn names(f: Failsafes) -> String {
    let v: Vec<_> = f.names().collect();
    if v.is_empty() { "none".into() } else { v.join(", ") }
}

fn describe_preload(p: PreloadTarget) -> String {
    match p {
        PreloadTarget::CompressionM(c) => format!("{:.1} mm", f64::from(c) * 1e3),
        PreloadTarget::NormalForceN(f) => format!("{f:.0} N"),
    }
}
