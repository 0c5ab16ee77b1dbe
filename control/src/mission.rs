//! Missions: a planned profile plus steps, executed step by step. The executor says what the
//! robot and the winch should do next; the core applies safety on top. Its state is a plain,
//! serialisable [`Checkpoint`], emitted after every change so a restarted station resumes.

/// One step of a mission.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Step {
    /// Drive to a chainage.
    Advance {
        /// Target chainage, m.
        to_m: f64,
        /// Speed, m/s.
        speed_m_s: f64,
    },
    /// Clean from → to at a speed with the arm and jet running (drives to `from_m` first).
    Clean {
        /// Start, m.
        from_m: f64,
        /// End, m.
        to_m: f64,
        /// Speed, m/s.
        speed_m_s: f64,
        /// Arm speed, rpm.
        arm_rpm: f64,
        /// Jet pressure, Pa.
        jet_pa: f64,
    },
    /// Stand still for a time.
    Hold {
        /// Duration, s.
        secs: f64,
    },
    /// Reverse to the entrance with the winch in TENSION.
    Return {
        /// Speed, m/s (positive; the robot reverses).
        speed_m_s: f64,
    },
}

/// Where the mission stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    /// Executing.
    Running,
    /// Stopped by the operator or by safety; resumes only on an operator's resume.
    Paused,
    /// Aborted: stopped and holding; a return is a separate, explicit mission.
    Aborted,
    /// Every step done.
    Completed,
}

impl State {
    /// snake_case name.
    pub const fn name(self) -> &'static str {
        match self {
            State::Running => "running",
            State::Paused => "paused",
            State::Aborted => "aborted",
            State::Completed => "completed",
        }
    }
}

/// The mission's whole state: enough to resume after a restart.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// The steps.
    pub steps: Vec<Step>,
    /// Index of the step in progress.
    pub step: usize,
    /// Within a clean step: the approach to `from_m` is done.
    pub cleaning: bool,
    /// Within a clean step's approach: going back to `from_m` from beyond it (not stored: a
    /// restored run beyond the stretch finds it so again).
    pub backing: bool,
    /// Within a hold: when it started (station clock, s).
    pub hold_started_s: Option<f64>,
    /// Run state.
    pub state: State,
    /// Why it is paused or aborted.
    pub reason: Option<String>,
}

/// What the mission wants now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Want {
    /// Robot velocity, m/s (signed).
    pub velocity_m_s: f64,
    /// Arm rpm (0 off).
    pub arm_rpm: f64,
    /// Jet pressure, Pa (0 off).
    pub jet_pa: f64,
    /// The winch should hold tension (reversing) rather than follow.
    pub winch_tension: bool,
}

impl Want {
    /// Everything stopped.
    pub const STOP: Want = Want { velocity_m_s: 0.0, arm_rpm: 0.0, jet_pa: 0.0, winch_tension: false };
}

/// Robot this close to a target counts as there, m.
const AT_M: f64 = 0.05;
/// A robot within a clean step this far before its stretch is not cleaning it (it was moved
/// back, or came back from a restart elsewhere): it approaches again with the jet off, m. (Well
/// beyond the jitter of odometry at the stretch's start, so the jet does not flicker there.)
const BEFORE_STRETCH_M: f64 = 0.5;
/// A clean step keeps the arm and the jet on until the robot is this far past its end, m (unless
/// a clean step goes on from there): the jet's ring of wall reaches a few centimetres either side
/// of the robot (MODEL.md: a 60 mm footprint), so the wall just before the end gets all its sweeps.
pub const RING_PAST_M: f64 = 0.05;
/// The least speed of a clean step's approach from beyond its start, m/s (3 m/min, the
/// console's return: the jet is off, the clean's own speed may be much slower).
const BACK_M_S: f64 = 3.0 / 60.0;
/// A robot this close past a clean step's start, coming forward (the step before ended there,
/// [`RING_PAST_M`] beyond it), starts cleaning where it is, m.
const START_PAST_M: f64 = 0.15;

impl Checkpoint {
    /// How far past its end the clean step in progress ends, m: [`RING_PAST_M`], so that the
    /// jet's ring passes over the end; but a clean step that goes on from its end is begun a
    /// little before it instead (its settings then sweep the wall at the boundary).
    fn end_past_m(&self, to_m: f64) -> f64 {
        match self.steps.get(self.step + 1) {
            Some(Step::Clean { from_m, .. }) if (from_m - to_m).abs() <= AT_M => -AT_M,
            _ => RING_PAST_M,
        }
    }

    /// A new mission, running from its first step.
    pub fn start(steps: Vec<Step>) -> Checkpoint {
        Checkpoint {
            steps,
            step: 0,
            cleaning: false,
            backing: false,
            hold_started_s: None,
            state: State::Running,
            reason: None,
        }
    }

    /// Advance the executor with the robot at `x` (m) at time `now_s`; returns what it wants
    /// and whether the checkpoint changed.
    pub fn advance(&mut self, x: f64, now_s: f64) -> (Want, bool) {
        if self.state != State::Running {
            return (Want::STOP, false);
        }
        let mut changed = false;
        loop {
            let Some(&step) = self.steps.get(self.step) else {
                self.state = State::Completed;
                return (Want::STOP, true);
            };
            let want = match step {
                Step::Advance { to_m, speed_m_s } => {
                    if (x - to_m).abs() <= AT_M || (speed_m_s > 0.0 && x > to_m) {
                        None
                    } else {
                        Some(Want { velocity_m_s: speed_m_s.copysign(to_m - x), ..Want::STOP })
                    }
                }
                Step::Clean { from_m, to_m, speed_m_s, arm_rpm, jet_pa } => {
                    if !self.cleaning {
                        let past = if self.backing { AT_M } else { START_PAST_M };
                        if (x - from_m).abs() <= AT_M || (x > from_m && x - from_m <= past) {
                            self.cleaning = true;
                            self.backing = false;
                            changed = true;
                            continue;
                        }
                        self.backing = x > from_m;
                        if self.backing {
                            // Beyond its start (a mission started past its stretch, a re-clean
                            // of gaps behind the robot): back to its start with the jet off and
                            // the winch hauling in, then the whole stretch is cleaned. (It was
                            // skipped: the mission completed and cleaned nothing.)
                            let back = speed_m_s.abs().max(BACK_M_S);
                            Some(Want { velocity_m_s: -back, winch_tension: true, ..Want::STOP })
                        } else {
                            Some(Want { velocity_m_s: speed_m_s, ..Want::STOP })
                        }
                    } else if x >= to_m + self.end_past_m(to_m) {
                        None
                    } else if x < from_m - BEFORE_STRETCH_M {
                        // Before its stretch (a run restored after a restart, a robot moved
                        // back): the jet stays off until the robot is at its start again.
                        self.cleaning = false;
                        changed = true;
                        continue;
                    } else {
                        Some(Want { velocity_m_s: speed_m_s, arm_rpm, jet_pa, winch_tension: false })
                    }
                }
                Step::Hold { secs } => {
                    let started = *self.hold_started_s.get_or_insert_with(|| {
                        changed = true;
                        now_s
                    });
                    if now_s - started >= secs { None } else { Some(Want::STOP) }
                }
                Step::Return { speed_m_s } => {
                    if x <= AT_M.max(0.5) {
                        None
                    } else {
                        Some(Want { velocity_m_s: -speed_m_s.abs(), winch_tension: true, ..Want::STOP })
                    }
                }
            };
            match want {
                Some(w) => return (w, changed),
                None => {
                    self.step += 1;
                    self.cleaning = false;
                    self.backing = false;
                    self.hold_started_s = None;
                    changed = true;
                }
            }
        }
    }

    /// Estimated time to completion at the steps' speeds, s.
    pub fn eta_s(&self, x: f64) -> f64 {
        let (mut t, mut pos) = (0.0, x);
        for (i, s) in self.steps.iter().enumerate().skip(self.step) {
            match *s {
                Step::Advance { to_m, speed_m_s } => {
                    t += (to_m - pos).abs() / speed_m_s.abs().max(1e-6);
                    pos = to_m;
                }
                Step::Clean { from_m, to_m, speed_m_s, .. } => {
                    let start = if i == self.step && self.cleaning { pos } else { from_m };
                    t += ((start - pos).abs() + (to_m - start).abs()) / speed_m_s.abs().max(1e-6);
                    pos = to_m;
                }
                Step::Hold { secs } => t += secs,
                Step::Return { speed_m_s } => {
                    t += pos / speed_m_s.abs().max(1e-6);
                    pos = 0.0;
                }
            }
        }
        t
    }
}
