//! The core's inputs and outputs: what reaches it (telemetry, winch readings, link changes,
//! operator commands, command results, time) and what it answers (robot commands, winch
//! setpoints, alarms, checkpoints, notices), and why it refuses an operator's command.

use super::alarms::{Alarm, AlarmKind};
use super::mission::{Checkpoint, Step};
use super::{WinchMode, WinchReading, WinchSetpoint};
use crate::commands::CommandResult;
use domain::profile::Profile;
use protocol::{Command, Failsafes, PreloadTarget, Telemetry, WheelFrame};

/// Operator commands. Every operator action reaches the robot through these, so the core
/// always knows what the robot was told and its alarms act on manual driving as on missions.
#[derive(Debug, Clone, PartialEq)]
pub enum Operator {
    /// Drive at a signed speed, m/s (no mission running).
    Drive {
        /// m/s, positive into the pipe.
        velocity_m_s: f64,
        /// Who drives by hand and how long the drive lasts unrenewed (`None`: until changed,
        /// for the lockstep harness; the API always gives one).
        hold: Option<Hold>,
    },
    /// The client renews its motion by hand (a console's button still held, another
    /// `POST /robot/drive`): each of its hand motions lasts `hold_s` more.
    Renew(Hold),
    /// The client went away (its console's WebSocket closed): its motion by hand ends now.
    EndHand {
        /// The client (token name).
        client: String,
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
    /// Winch mode; a hand-set line speed (`Manual`) lasts as long as its hold.
    Winch {
        /// The mode.
        mode: WinchMode,
        /// For `Manual`: who set it and how long it lasts unrenewed (`None`: until changed).
        hold: Option<Hold>,
    },
    /// Emergency stop.
    EmergencyStop,
    /// Plan with another pipeline profile (ignored while a mission is running or paused).
    Plan(Profile),
}

/// Motion by hand expires unless its client renews it (issue 23, item 7): a console closed
/// with a drive button latched must not leave a 450 kg robot driving.
#[derive(Debug, Clone, PartialEq)]
pub struct Hold {
    /// The client: the token name that holds the lease.
    pub client: String,
    /// How long the motion lasts without a renewal, s (the API allows 0.1–10, default 1).
    pub hold_s: f64,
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
    /// The recorder lost messages (its queue full, a write that failed): how many, by topic.
    RecordsLost(String),
    /// The database cannot be written, or records were dropped: what waits, what was lost.
    StoreFault(String),
    /// The database takes writes again (what waited is written): its alarm ends, saying why.
    StoreRecovered(String),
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
    /// Reset the winch drive's latched faults (an operator cleared the `winch_fault` alarm).
    WinchResetFaults,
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
    pub(super) fn new(code: &'static str, reason: impl Into<String>) -> Refusal {
        Refusal { code, reason: reason.into() }
    }
}
