//! The control core, sans-IO: `step(now, input) -> outputs`. Fed by telemetry, winch
//! readings, link state, operator commands and ticks; it answers with robot commands, winch
//! setpoints, alarms and mission checkpoints. It holds
//! - the winch coordinator (AUTO: line speed follows the robot, trimmed to hold a small
//!   back-tension; TENSION; LOCK; MANUAL),
//! - the traction monitor ([`traction`]),
//! - the safety supervisor: every alarm raised once with its reason, repeated while active,
//!   cleared only by an operator,
//! - the mission executor ([`mission`]).
//!
//! Invariant: no I/O and no clock; `now` is an argument. The same core runs in the station
//! and in the lockstep harness against the plant.

pub mod mission;
pub mod traction;

use crate::commands::CommandResult;
use domain::model::Params;
use domain::profile::Profile;
use mission::{Checkpoint, State, Step, Want};
use protocol::{Command, Failsafes, PreloadTarget, Reject, Telemetry, WheelFrame};
use serde::Serialize;
use std::collections::BTreeMap;
use traction::{TractionMonitor, TractionState};

/// The robot's speed limit, m/s (5 m/min).
pub const MAX_SPEED_M_S: f64 = 5.0 / 60.0;

/// How often the predicted reach is recomputed, s.
pub const REACH_EVERY_S: f64 = 5.0;

/// After a `ClearFailsafe`, telemetry that still shows the cleared bits (sent before the robot
/// acted on it) is not taken as a new failsafe for this long, s. A cause that persists is
/// reported by the robot's refusal at once.
pub const CLEAR_GRACE_S: f64 = 1.0;

pub use domain::winch::{
    Reading as WinchReading, Setpoint as WinchSetpoint, fault_names as winch_fault_names,
};

/// How the coordinator runs the winch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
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

/// Operator commands. Every operator action reaches the robot through these, so the core
/// always knows what the robot was told and its alarms act on manual driving as on missions.
#[derive(Debug, Clone, PartialEq)]
pub enum Operator {
    /// Drive at a signed speed, m/s (no mission running).
    Drive {
        /// m/s, positive into the pipe.
        velocity_m_s: f64,
    },
    /// Stop driving (pauses a running mission).
    Stop,
    /// Hold a preload target on one frame (no mission running).
    Preload {
        /// Which frame.
        frame: WheelFrame,
        /// What to hold.
        target: PreloadTarget,
    },
    /// Run the cleaning arm, rpm (0 off; no mission running).
    Arm {
        /// rpm.
        rpm: f64,
    },
    /// The water jet (no mission running).
    Jet {
        /// Valve open.
        on: bool,
        /// Pa.
        pressure_pa: f64,
    },
    /// Clear latched failsafes on the robot (one whose cause persists stays).
    ClearFailsafes(Failsafes),
    /// The station is shutting down: stop the robot, hold the winch, pause the mission.
    Shutdown,
    /// Start a mission.
    StartMission(Vec<Step>),
    /// Pause the mission (stops the robot).
    Pause,
    /// Resume a paused mission.
    Resume,
    /// Abort: stop and hold.
    Abort,
    /// Clear an alarm (the operator's decision, with a reason).
    ClearAlarm(AlarmKind, String),
    /// Winch mode.
    Winch(WinchMode),
    /// Emergency stop.
    EmergencyStop,
    /// Plan with another pipeline profile (ignored while a mission is running or paused).
    Plan(Profile),
}

/// Inputs of the core.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// A telemetry sample.
    Telemetry(Telemetry),
    /// A winch reading.
    Winch(WinchReading),
    /// The link came up.
    LinkUp,
    /// The link went down.
    LinkDown,
    /// An operator command.
    Operator(Operator),
    /// Time passed.
    Tick,
    /// A robot command ended (its result from the link's command table).
    CommandEnded(Command, CommandResult),
    /// The recorder cannot write (a full disk, say).
    RecorderFault(String),
}

/// Kinds of alarm the supervisor raises.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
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
}

/// Alarm severity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Severity {
    /// Needs attention; motion continues (slowed).
    Warning,
    /// Motion stopped until an operator clears it.
    Critical,
}

/// An alarm event.
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum AlarmPhase {
    /// First raised.
    Raised,
    /// Still active (every [`ControlConfig::repeat_s`]).
    Repeated,
    /// Cleared by an operator.
    Cleared,
}

/// Outputs of the core.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// Send to the robot.
    Robot(Command),
    /// Set the winch.
    Winch(WinchSetpoint),
    /// An alarm event.
    Alarm(Alarm),
    /// The mission changed: store this.
    Checkpoint(Checkpoint),
    /// Something the core did on its own that the operator should find in the log (say, the
    /// state restored after a reconnect).
    Notice {
        /// snake_case kind.
        kind: &'static str,
        /// Plain words.
        text: String,
    },
}

/// Why the core refused an operator's command.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    /// snake_case code (`mission_running`, `alarm_active`, `link_down`, …).
    pub code: &'static str,
    /// Plain words for the operator.
    pub reason: String,
}

impl Refusal {
    fn new(code: &'static str, reason: impl Into<String>) -> Refusal {
        Refusal { code, reason: reason.into() }
    }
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
            auto_tau_s: 2.0,
            tether_ea_n: 2.0e6,
            surface_run_m: 20.0,
            line_speed_max_m_s: 10.0 / 60.0,
            step_preload_m: 0.056,
            cruise_preload_m: 0.031_219,
            step_lead_m: 25.0,
        }
    }
}

/// An active alarm.
#[derive(Debug, Clone)]
struct Active {
    severity: Severity,
    reason: String,
    last_said_s: f64,
}

/// A snapshot of the core, for the API and tests.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct Snapshot {
    /// Link up.
    pub link_up: bool,
    /// Winch mode the operator chose.
    pub winch_mode: WinchMode,
    /// Winch mode actually commanded (TENSION while reversing or on slack, LOCK on link
    /// loss, …); `None` before the first setpoint.
    pub winch_commanded: Option<WinchSetpoint>,
    /// The winch drive's latest reading.
    pub winch: Option<WinchReading>,
    /// Latest traction assessment.
    pub traction: Option<TractionState>,
    /// Active alarms.
    pub alarms: Vec<(AlarmKind, String)>,
    /// The critical alarm that holds the robot (a mission cannot resume until it is cleared).
    pub blocking: Option<AlarmKind>,
    /// What the operator could do about a shrinking margin.
    pub advice: Vec<String>,
    /// Mission state.
    pub mission: Option<MissionProgress>,
}

/// Mission progress.
#[derive(Debug, Clone, Serialize, schemars::JsonSchema)]
pub struct MissionProgress {
    /// Run state.
    pub state: State,
    /// Step in progress (0-based) and the number of steps.
    pub step: usize,
    /// Number of steps.
    pub steps: usize,
    /// Estimated time to completion, s.
    pub eta_s: f64,
    /// Why paused.
    pub reason: Option<String>,
}

/// The control core.
#[derive(Debug)]
pub struct Core {
    cfg: ControlConfig,
    traction: TractionMonitor,
    link_up: bool,
    winch_mode: WinchMode,
    last_winch: Option<WinchReading>,
    last_telemetry: Option<Telemetry>,
    last_traction: Option<TractionState>,
    alarms: BTreeMap<AlarmKind, Active>,
    mission: Option<Checkpoint>,
    /// What was last sent, to send only changes.
    sent_velocity: Option<f64>,
    sent_arm: Option<f64>,
    sent_jet: Option<f64>,
    sent_preload: [Option<PreloadTarget>; 2],
    sent_winch: Option<WinchSetpoint>,
    /// When slipping / excess effort started.
    slipping_since: Option<f64>,
    snag_since: Option<f64>,
    /// The robot's failsafes in the last telemetry.
    robot_failsafes: Failsafes,
    /// The robot's failsafes the `RobotFailsafe` alarm stands for (those no other alarm names).
    robot_alarm_bits: Failsafes,
    /// Failsafes being cleared, and until when telemetry showing them is not news.
    clearing: (Failsafes, f64),
    /// What the operator set by hand.
    manual: Manual,
    /// An emergency stop not yet confirmed done by the robot (sent again on reconnect).
    estop_pending: bool,
    /// The station is shutting down.
    stopping: bool,
    /// The last reach scan: when (s) and its result.
    reach: Option<(f64, Option<f64>)>,
}

impl Core {
    /// A core for a planned profile.
    pub fn new(cfg: ControlConfig, params: Params, planned: Profile) -> Core {
        Core {
            cfg,
            traction: TractionMonitor::new(params, planned),
            link_up: false,
            winch_mode: WinchMode::Auto,
            last_winch: None,
            last_telemetry: None,
            last_traction: None,
            alarms: BTreeMap::new(),
            mission: None,
            sent_velocity: None,
            sent_arm: None,
            sent_jet: None,
            sent_preload: [None, None],
            sent_winch: None,
            slipping_since: None,
            snag_since: None,
            robot_failsafes: Failsafes::NONE,
            robot_alarm_bits: Failsafes::NONE,
            clearing: (Failsafes::NONE, f64::NEG_INFINITY),
            manual: Manual::default(),
            estop_pending: false,
            stopping: false,
            reach: None,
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

    /// The traction monitor (same equations as `robot-stub analyze`).
    pub fn traction_monitor(&self) -> &TractionMonitor {
        &self.traction
    }

    /// The current state, for the API.
    pub fn snapshot(&self) -> Snapshot {
        let x = self.last_traction.map_or(0.0, |t| t.chainage_m);
        Snapshot {
            link_up: self.link_up,
            winch_mode: self.winch_mode,
            winch_commanded: self.sent_winch,
            winch: self.last_winch,
            traction: self.last_traction,
            alarms: self.alarms.iter().map(|(k, a)| (*k, a.reason.clone())).collect(),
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

    /// The mission's checkpoint.
    pub fn mission(&self) -> Option<&Checkpoint> {
        self.mission.as_ref()
    }

    /// One step of the core at station time `now_s`.
    pub fn step(&mut self, now_s: f64, input: Input) -> Vec<Output> {
        match input {
            Input::Operator(op) => self.operate(now_s, op).1,
            other => {
                let mut out = Vec::new();
                self.input(now_s, other, &mut out);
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
        self.repeat_alarms(now_s, &mut out);
        self.act(now_s, &mut out);
        (verdict, out)
    }

    fn input(&mut self, now_s: f64, input: Input, out: &mut Vec<Output>) {
        match input {
            Input::Telemetry(t) => {
                self.last_telemetry = Some(t);
                let t_w = self.last_winch.map_or(self.cfg.back_tension_n, |w| w.tension_n);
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
            }
            Input::Winch(w) => {
                self.last_winch = Some(w);
                self.supervise_winch(now_s, &w, out);
            }
            Input::LinkUp => {
                self.link_up = true;
                // A new session: nothing sent before counts, so `act` sends the whole state
                // again. Motion never resumes by itself (a link loss is a critical alarm).
                self.sent_velocity = None;
                self.sent_arm = None;
                self.sent_jet = None;
                self.sent_preload = [None, None];
                if self.estop_pending {
                    out.push(Output::Robot(Command::EmergencyStop));
                }
                out.push(Output::Notice { kind: "state_restored", text: self.restore_text() });
            }
            Input::LinkDown => {
                self.link_up = false;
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
            Input::Tick => {}
            Input::RecorderFault(why) => self.raise(
                now_s,
                AlarmKind::Recorder,
                Severity::Warning,
                format!("recording failed: {why}"),
                out,
            ),
            Input::CommandEnded(cmd, result) => self.command_ended(now_s, cmd, result, out),
        }
    }

    /// What a reconnect sends again, in words for the event log.
    fn restore_text(&self) -> String {
        let x = self.last_traction.map_or(0.0, |t| t.chainage_m);
        let [front, rear] = self.preload_targets(x);
        let mut text = format!(
            "link up: preload front {}, rear {} sent again; the robot stays stopped",
            describe_preload(front),
            describe_preload(rear)
        );
        let m = self.manual;
        if m.arm_rpm > 0.0 || m.jet_pa > 0.0 {
            text.push_str(&format!(
                "; arm {:.0} rpm and jet {:.0} bar come back once no critical alarm holds the robot",
                m.arm_rpm,
                m.jet_pa / 1e5
            ));
        }
        if self.estop_pending {
            text.push_str("; the emergency stop is sent again");
        }
        text
    }

    /// A robot command ended. A failed one leaves the robot's state unknown: it is sent again
    /// from what the core wants, and an operator's setting the robot refused is dropped.
    fn command_ended(&mut self, now_s: f64, cmd: Command, result: CommandResult, out: &mut Vec<Output>) {
        if let CommandResult::Rejected { reason } = result {
            match reason {
                Reject::FailsafeActive { failsafes } => self.robot_failsafes_seen(now_s, failsafes, out),
                Reject::CausePersists { failsafes } => {
                    // Still latched: the alarm that stands for it comes back, saying why.
                    self.clearing.0 = self.clearing.0.difference(failsafes);
                    self.robot_failsafes = self.robot_failsafes.union(failsafes);
                    let mut rest = failsafes;
                    for kind in [AlarmKind::LinkLoss, AlarmKind::EmergencyStop, AlarmKind::Leak] {
                        let bits = self.failsafes_of(kind);
                        if failsafes.contains(bits) {
                            rest = rest.difference(bits);
                            self.raise(
                                now_s,
                                kind,
                                Severity::Critical,
                                format!("{} is still latched on the robot: its cause persists", names(bits)),
                                out,
                            );
                        }
                    }
                    if !rest.is_empty() {
                        self.robot_alarm_bits = self.robot_alarm_bits.union(rest);
                        self.raise(
                            now_s,
                            AlarmKind::RobotFailsafe,
                            Severity::Critical,
                            format!("robot failsafe: {} (its cause persists)", names(rest)),
                            out,
                        );
                    }
                }
                _ => {}
            }
        }
        if cmd == Command::EmergencyStop && result == CommandResult::Done {
            self.estop_pending = false;
        }
        if result == CommandResult::Done {
            return;
        }
        let refused = matches!(result, CommandResult::Rejected { .. });
        match cmd {
            Command::Drive { velocity_m_s } => {
                if refused && self.manual.velocity_m_s as f32 == velocity_m_s {
                    self.manual.velocity_m_s = 0.0;
                }
                self.sent_velocity = None;
            }
            Command::Stop => self.sent_velocity = None,
            Command::SetArm { rpm } => {
                if refused && self.manual.arm_rpm as f32 == rpm {
                    self.manual.arm_rpm = 0.0;
                }
                self.sent_arm = None;
            }
            Command::SetJet { pressure_pa, .. } => {
                if refused && self.manual.jet_pa as f32 == pressure_pa {
                    self.manual.jet_pa = 0.0;
                }
                self.sent_jet = None;
            }
            Command::SetPreload { frame, target } => {
                let i = frame_index(frame);
                if refused && self.manual.preload[i] == Some(target) {
                    self.manual.preload[i] = None;
                }
                self.sent_preload[i] = None;
            }
            Command::ClearFailsafe { failsafes } if !refused => {
                // Not known to have been cleared: take the latched bits as news again.
                self.clearing.0 = self.clearing.0.difference(failsafes);
            }
            _ => {}
        }
    }

    fn operator(&mut self, now_s: f64, op: Operator, out: &mut Vec<Output>) -> Result<(), Refusal> {
        let running = self.mission.as_ref().is_some_and(|m| m.state == State::Running);
        let by_hand = |what: &str| -> Result<(), Refusal> {
            if running {
                Err(Refusal::new("mission_running", format!("a mission is running; pause it before {what}")))
            } else {
                Ok(())
            }
        };
        match op {
            Operator::Plan(profile) => {
                if self.mission_active() {
                    return Err(Refusal::new("mission_active", "a run is in progress; the plan stays"));
                }
                self.traction = TractionMonitor::new(self.traction.params.clone(), profile);
            }
            Operator::StartMission(steps) => {
                if self.mission_active() {
                    return Err(Refusal::new("mission_active", "a run is in progress (running or paused)"));
                }
                if self.stopping {
                    return Err(Refusal::new("stopping", "the station is shutting down"));
                }
                // The mission takes over from anything set by hand.
                self.manual = Manual::default();
                self.mission = Some(Checkpoint::start(steps));
                self.checkpoint(out);
            }
            Operator::Pause => {
                if !running {
                    return Err(Refusal::new("not_running", "no mission is running"));
                }
                self.pause("paused by the operator".into(), out);
            }
            Operator::Resume => {
                if !self.mission.as_ref().is_some_and(|m| m.state == State::Paused) {
                    return Err(Refusal::new("not_paused", "no mission is paused"));
                }
                if let Some(k) = self.blocking() {
                    return Err(Refusal::new(
                        "alarm_active",
                        format!("the {} alarm holds the robot; clear it first", k.name()),
                    ));
                }
                if !self.link_up {
                    return Err(Refusal::new("link_down", "no link to the robot"));
                }
                if let Some(m) = &mut self.mission {
                    m.state = State::Running;
                    m.reason = None;
                }
                self.manual = Manual { preload: self.manual.preload, ..Manual::default() };
                self.checkpoint(out);
            }
            Operator::Abort => {
                if !self.mission_active() {
                    return Err(Refusal::new("no_mission", "no mission is running or paused"));
                }
                if let Some(m) = &mut self.mission {
                    m.state = State::Aborted;
                    m.reason = Some("aborted by the operator".into());
                }
                self.checkpoint(out);
            }
            Operator::ClearAlarm(kind, why) => {
                if !self.alarms.contains_key(&kind) {
                    return Err(Refusal::new("not_active", format!("no {} alarm is active", kind.name())));
                }
                if kind == AlarmKind::LinkLoss && !self.link_up {
                    return Err(Refusal::new("link_down", "the link is still down"));
                }
                let a = self.alarms.remove(&kind).expect("checked");
                out.push(Output::Alarm(Alarm {
                    kind,
                    severity: a.severity,
                    reason: format!("cleared: {why}"),
                    phase: AlarmPhase::Cleared,
                }));
                match kind {
                    AlarmKind::Slip => self.slipping_since = None,
                    AlarmKind::Snag => self.snag_since = None,
                    _ => {}
                }
                // The failsafe the alarm names is cleared on the robot, and only that one.
                let bits = self.failsafes_of(kind);
                if kind == AlarmKind::RobotFailsafe {
                    self.robot_alarm_bits = Failsafes::NONE;
                }
                if !bits.is_empty() && self.link_up {
                    self.clear_on_robot(now_s, bits, out);
                }
            }
            Operator::ClearFailsafes(f) => {
                if !self.link_up {
                    return Err(Refusal::new("link_down", "no link to the robot"));
                }
                self.clear_on_robot(now_s, f, out);
            }
            Operator::Winch(mode) => self.winch_mode = mode,
            Operator::EmergencyStop => {
                out.push(Output::Robot(Command::EmergencyStop));
                self.estop_pending = true;
                self.sent_velocity = Some(0.0);
                self.manual.velocity_m_s = 0.0;
                self.raise(
                    now_s,
                    AlarmKind::EmergencyStop,
                    Severity::Critical,
                    "emergency stop by an operator".into(),
                    out,
                );
            }
            Operator::Drive { velocity_m_s } => {
                by_hand("driving by hand")?;
                let max = MAX_SPEED_M_S;
                if !(velocity_m_s.is_finite() && velocity_m_s.abs() <= max + 1e-9) {
                    return Err(Refusal::new(
                        "out_of_range",
                        format!("velocity {velocity_m_s} m/s is outside ±{max:.4} m/s"),
                    ));
                }
                if velocity_m_s != 0.0 {
                    if let Some(k) = self.blocking() {
                        return Err(Refusal::new(
                            "alarm_active",
                            format!("the {} alarm holds the robot; clear it first", k.name()),
                        ));
                    }
                    if !self.link_up {
                        return Err(Refusal::new("link_down", "no link to the robot"));
                    }
                }
                self.manual.velocity_m_s = velocity_m_s;
            }
            Operator::Stop => {
                self.manual.velocity_m_s = 0.0;
                if running {
                    self.pause("stopped by the operator".into(), out);
                }
                // Sent even if the core believes the robot stands: the operator asked.
                self.sent_velocity = None;
            }
            Operator::Preload { frame, target } => {
                by_hand("setting the preload")?;
                self.manual.preload[frame_index(frame)] = Some(target);
            }
            Operator::Arm { rpm } => {
                by_hand("running the arm")?;
                if rpm > 0.0
                    && let Some(k) = self.blocking()
                {
                    return Err(Refusal::new(
                        "alarm_active",
                        format!("the {} alarm holds the robot; clear it first", k.name()),
                    ));
                }
                self.manual.arm_rpm = rpm;
            }
            Operator::Jet { on, pressure_pa } => {
                by_hand("opening the jet")?;
                if on && let Some(k) = self.blocking() {
                    return Err(Refusal::new(
                        "alarm_active",
                        format!("the {} alarm holds the robot; clear it first", k.name()),
                    ));
                }
                self.manual.jet_pa = if on { pressure_pa.max(0.0) } else { 0.0 };
            }
            Operator::Shutdown => {
                self.stopping = true;
                self.manual = Manual { preload: self.manual.preload, ..Manual::default() };
                if let Some(m) = &mut self.mission
                    && matches!(m.state, State::Running | State::Paused)
                {
                    m.state = State::Paused;
                    m.reason = Some("the station was stopped".into());
                    self.checkpoint(out);
                }
            }
        }
        Ok(())
    }

    /// Send `ClearFailsafe` for `bits`; telemetry still showing them is not news for a moment.
    fn clear_on_robot(&mut self, now_s: f64, bits: Failsafes, out: &mut Vec<Output>) {
        out.push(Output::Robot(Command::ClearFailsafe { failsafes: bits }));
        self.clearing = (self.clearing.0.union(bits), now_s + CLEAR_GRACE_S);
        self.robot_failsafes = self.robot_failsafes.difference(bits);
    }

    /// The robot failsafes an alarm stands for.
    fn failsafes_of(&self, kind: AlarmKind) -> Failsafes {
        match kind {
            AlarmKind::LinkLoss => Failsafes::LINK_LOSS,
            AlarmKind::EmergencyStop => Failsafes::EMERGENCY_STOP,
            AlarmKind::Leak => Failsafes::LEAK,
            AlarmKind::RobotFailsafe => self.robot_alarm_bits,
            _ => Failsafes::NONE,
        }
    }

    /// The robot reports latched failsafes (telemetry, or a refusal naming them): those that
    /// are new and that no active alarm already stands for raise `RobotFailsafe`.
    fn robot_failsafes_seen(&mut self, now_s: f64, latched: Failsafes, out: &mut Vec<Output>) {
        if now_s > self.clearing.1 {
            self.clearing.0 = Failsafes::NONE;
        }
        let latched_news = latched.difference(self.clearing.0);
        let new = latched_news.difference(self.robot_failsafes);
        self.robot_failsafes = latched_news;
        let mut covered = Failsafes::NONE;
        for k in self.alarms.keys() {
            covered = covered.union(self.failsafes_of(*k));
        }
        let uncovered = new.difference(covered);
        if uncovered.is_empty() {
            return;
        }
        self.robot_alarm_bits = self.robot_alarm_bits.union(uncovered);
        self.raise(
            now_s,
            AlarmKind::RobotFailsafe,
            Severity::Critical,
            format!("robot failsafe: {}", names(self.robot_alarm_bits)),
            out,
        );
    }

    /// A critical alarm that blocks motion, if any.
    fn blocking(&self) -> Option<AlarmKind> {
        self.alarms.iter().find(|(_, a)| a.severity == Severity::Critical).map(|(k, _)| *k)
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

    fn raise(
        &mut self,
        now_s: f64,
        kind: AlarmKind,
        severity: Severity,
        reason: String,
        out: &mut Vec<Output>,
    ) {
        if self.alarms.contains_key(&kind) {
            return;
        }
        out.push(Output::Alarm(Alarm { kind, severity, reason: reason.clone(), phase: AlarmPhase::Raised }));
        self.alarms.insert(kind, Active { severity, reason: reason.clone(), last_said_s: now_s });
        if severity == Severity::Critical {
            self.pause(format!("{}: {reason}", kind.name()), out);
            // Driving by hand ends as a mission does; arm and jet survive only a link loss
            // (restored once it is cleared).
            self.manual.velocity_m_s = 0.0;
            if kind != AlarmKind::LinkLoss {
                self.manual.arm_rpm = 0.0;
                self.manual.jet_pa = 0.0;
            }
        }
    }

    fn repeat_alarms(&mut self, now_s: f64, out: &mut Vec<Output>) {
        for (kind, a) in self.alarms.iter_mut() {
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

    fn supervise(&mut self, now_s: f64, t: &Telemetry, st: &TractionState, out: &mut Vec<Output>) {
        let c = self.cfg.clone();
        if t.leak {
            self.raise(now_s, AlarmKind::Leak, Severity::Critical, "leak sensor wet".into(), out);
        }
        self.robot_failsafes_seen(now_s, t.failsafes, out);
        let moving = t.speed_m_s.abs() > 0.005 || t.wheels.iter().any(|w| w.speed_m_s.abs() > 0.005);
        if f64::from(t.slip) > c.slip_ratio && moving {
            let since = *self.slipping_since.get_or_insert(now_s);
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
            self.slipping_since = None;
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
        // Snag: effort far above the model while the winch tension is normal.
        let tension_normal = self.last_winch.is_none_or(|w| w.tension_n < c.over_tension_n);
        if moving && st.effort_excess_n > traction::SNAG_EXCESS_N && tension_normal {
            let since = *self.snag_since.get_or_insert(now_s);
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
            self.snag_since = None;
        }
    }

    fn supervise_winch(&mut self, now_s: f64, w: &WinchReading, out: &mut Vec<Output>) {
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
        if w.faults != 0 {
            self.raise(
                now_s,
                AlarmKind::WinchFault,
                Severity::Critical,
                format!("winch drive faults: {}", winch_fault_names(w.faults).join(", ")),
                out,
            );
        }
    }

    /// Decide the robot's and the winch's commands from the mission and the alarms.
    fn act(&mut self, now_s: f64, out: &mut Vec<Output>) {
        let x = self.last_traction.map_or(0.0, |t| t.chainage_m);
        let running = self.mission.as_ref().is_some_and(|m| m.state == State::Running);
        let mut want = match &mut self.mission {
            // Nothing is decided before the robot's position is known.
            Some(m) if running && self.last_traction.is_some() => {
                let (w, changed) = m.advance(x, now_s);
                if changed {
                    out.push(Output::Checkpoint(m.clone()));
                }
                w
            }
            Some(_) if running => Want::STOP,
            // No mission running: what the operator set by hand (reversing holds tension).
            _ => Want {
                velocity_m_s: self.manual.velocity_m_s,
                arm_rpm: self.manual.arm_rpm,
                jet_pa: self.manual.jet_pa,
                winch_tension: self.manual.velocity_m_s < 0.0,
            },
        };
        if self.blocking().is_some() || !self.link_up || self.stopping {
            want = Want::STOP;
        }
        if want.velocity_m_s > 0.0 && self.last_traction.is_some_and(|t| t.margin_n < self.cfg.slow_margin_n)
        {
            want.velocity_m_s *= self.cfg.slow_factor;
        }

        // Robot commands, only when they change.
        if self.link_up {
            let targets = self.preload_targets(x);
            for (i, frame) in [WheelFrame::Front, WheelFrame::Rear].into_iter().enumerate() {
                if self.sent_preload[i] != Some(targets[i]) {
                    out.push(Output::Robot(Command::SetPreload { frame, target: targets[i] }));
                    self.sent_preload[i] = Some(targets[i]);
                }
            }
            if self.sent_jet != Some(want.jet_pa) {
                out.push(Output::Robot(Command::SetJet {
                    on: want.jet_pa > 0.0,
                    pressure_pa: want.jet_pa as f32,
                }));
                self.sent_jet = Some(want.jet_pa);
            }
            if self.sent_arm != Some(want.arm_rpm) {
                out.push(Output::Robot(Command::SetArm { rpm: want.arm_rpm as f32 }));
                self.sent_arm = Some(want.arm_rpm);
            }
            if self.sent_velocity != Some(want.velocity_m_s) {
                out.push(Output::Robot(if want.velocity_m_s == 0.0 {
                    Command::Stop
                } else {
                    Command::Drive { velocity_m_s: want.velocity_m_s as f32 }
                }));
                self.sent_velocity = Some(want.velocity_m_s);
            }
        }

        // The winch: hold on link loss; tension while reversing; else the operator's mode.
        let mode = if self.stopping {
            WinchMode::Lock
        } else if !self.link_up || self.alarms.contains_key(&AlarmKind::OverTension) {
            if self.alarms.contains_key(&AlarmKind::OverTension) {
                WinchMode::Tension
            } else {
                WinchMode::Lock
            }
        } else if want.winch_tension || self.alarms.contains_key(&AlarmKind::Slack) {
            WinchMode::Tension
        } else {
            self.winch_mode
        };
        let sp = match mode {
            WinchMode::Lock => WinchSetpoint::Lock,
            WinchMode::Tension => WinchSetpoint::Tension(self.cfg.back_tension_n),
            WinchMode::Manual(v) => {
                WinchSetpoint::Speed(v.clamp(-self.cfg.line_speed_max_m_s, self.cfg.line_speed_max_m_s))
            }
            WinchMode::Auto => self.auto_speed(),
        };
        if self.sent_winch != Some(sp) {
            out.push(Output::Winch(sp));
            self.sent_winch = Some(sp);
        }
    }

    /// AUTO: pay out at the robot's speed, trimmed by the tension error with a gain from the
    /// tether's stiffness (so the loop has the same time constant at 10 m and at 1500 m).
    fn auto_speed(&self) -> WinchSetpoint {
        let (Some(t), Some(w)) = (self.last_telemetry, self.last_winch) else {
            return WinchSetpoint::Tension(self.cfg.back_tension_n);
        };
        let k = self.cfg.tether_ea_n / (w.payout_m.max(0.0) + self.cfg.surface_run_m);
        let trim = (w.tension_n - self.cfg.back_tension_n) / (k * self.cfg.auto_tau_s);
        // Quantise to the drive's 0.1 mm/s so unchanged setpoints are not resent, then limit.
        let v = ((f64::from(t.speed_m_s) + trim) * 1e4).round() / 1e4;
        WinchSetpoint::Speed(v.clamp(-self.cfg.line_speed_max_m_s, self.cfg.line_speed_max_m_s))
    }

    /// Preload targets (front, rear) for chainage `x`: the operator's while no mission runs,
    /// else the policy's.
    fn preload_targets(&self, x: f64) -> [PreloadTarget; 2] {
        let policy = PreloadTarget::CompressionM(self.preload_for(x) as f32);
        let running = self.mission.as_ref().is_some_and(|m| m.state == State::Running);
        if running { [policy; 2] } else { self.manual.preload.map(|p| p.unwrap_or(policy)) }
    }

    /// Preload for chainage `x`: raised near a narrowing step of the planned profile (Eq. 40
    /// needs it), the cruise value elsewhere.
    fn preload_for(&self, x: f64) -> f64 {
        let lead = self.cfg.step_lead_m;
        let near_step =
            self.traction.steps().iter().any(|s| x > s.chainage_m - lead && x < s.chainage_m + lead);
        if near_step { self.cfg.step_preload_m } else { self.cfg.cruise_preload_m }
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
