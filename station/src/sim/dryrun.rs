//! The dry run of a mission: the station's own control core against the robot-stub plant in
//! the lockstep harness, on the mission's pipeline profile with the robot's parameters, before
//! anything moves. It answers what the run would do: its duration and per-step ETAs, the least
//! traction margin and where, the stall the model predicts, the highest tether tension, the
//! lowest robot voltage, the energy, the alarms that would be raised, and series over chainage.
//!
//! Fast by long steps: in a steady stretch (cruising at the step's speed, no slip, nothing
//! ahead within the look-ahead — no diameter step, bend, section change or step end, and no
//! margin or voltage threshold crossed) the plant cruises over up to [`LONG_STEP_M`] at once
//! ([`Lockstep::fast_forward`]); everything else — starts, stops, steps, bends, thresholds —
//! runs on the fine 10 ms tick. The answer agrees with the fine run within the tolerances the
//! tests state (duration and least margin within 1 %).

use super::lockstep::Lockstep;
use crate::control::mission::{State, Step};
use crate::control::{AlarmKind, AlarmPhase, ControlConfig, Core, Input, Operator, Output};
use domain::model::Params;
use domain::profile::Profile;
use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::plant::{Plant, TetherParams};
use serde::Serialize;

/// The longest stretch cruised at once, m.
pub const LONG_STEP_M: f64 = 100.0;
/// Nothing (a diameter step and the core's preload changes a lead before and after it, a
/// bend, a section change, a step's end) within this of a long step's ends, m.
pub const EVENT_CLEARANCE_M: f64 = 10.0;
/// Fine ticks after a long step before the next one, s (the loops settle, the samples land).
const SETTLE_S: f64 = 3.0;
/// Series points every this much chainage, m.
const SERIES_EVERY_M: f64 = 10.0;
/// A mission longer than this simulated is cut off, s (40 h).
const LIMIT_S: f64 = 40.0 * 3600.0;

/// How the dry run steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stepping {
    /// Long steps over steady stretches (the default).
    Fast,
    /// The 10 ms tick throughout (the reference the fast one is checked against).
    Fine,
}

/// One mission step's predicted end.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct StepEta {
    /// Index of the step.
    pub step: usize,
    /// `advance`, `clean`, `hold` or `return`.
    pub kind: &'static str,
    /// When it ends, s from the start.
    pub ends_at_s: f64,
    /// Where the robot is then, m.
    pub ends_at_m: f64,
}

/// An alarm the run would raise.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct DryRunAlarm {
    /// When, s from the start.
    pub at_s: f64,
    /// Where, m.
    pub at_m: f64,
    /// snake_case kind.
    pub kind: &'static str,
    /// `warning` or `critical`.
    pub severity: &'static str,
    /// Why, with the numbers.
    pub reason: String,
}

/// A point of the series over chainage.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct SeriesPoint {
    /// Chainage, m.
    pub chainage_m: f64,
    /// Traction margin, N.
    pub margin_n: f64,
    /// Tether tension at the robot, N.
    pub tether_tension_n: f64,
    /// The robot's input voltage, V.
    pub voltage_v: f64,
}

/// What the dry run predicts.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct DryRun {
    /// `completes`, `stalls` (the margin runs out: the core stops the robot first),
    /// `browns_out` (the tether cannot carry the draw: the core stops it first), `stops`
    /// (another critical alarm) or `too_long` (beyond 40 h).
    pub outcome: &'static str,
    /// Why it would not complete, in the alarm's words.
    pub cause: Option<String>,
    /// Where the robot would be stopped, m.
    pub stopped_at_m: Option<f64>,
    /// Predicted duration, s (to completion, or to the stop).
    pub duration_s: f64,
    /// Each step's predicted end.
    pub steps: Vec<StepEta>,
    /// The least traction margin met while moving, N, and where, m.
    pub least_margin_n: f64,
    /// Where the least margin is, m.
    pub least_margin_at_m: f64,
    /// Where, on the way the mission goes, the model's traction runs out at the cruise
    /// preload (`null`: it never does).
    pub stall_chainage_m: Option<f64>,
    /// The highest tether tension at the robot, N, and where, m.
    pub max_tether_tension_n: f64,
    /// Where the highest tension is, m.
    pub max_tether_tension_at_m: f64,
    /// The highest tension at the winch, N.
    pub max_winch_tension_n: f64,
    /// The lowest robot input voltage, V, and where, m.
    pub min_voltage_v: f64,
    /// Where the lowest voltage is, m.
    pub min_voltage_at_m: f64,
    /// Energy the robot draws, kWh.
    pub energy_kwh: f64,
    /// Distance driven, m.
    pub distance_m: f64,
    /// Alarms the run would raise, in order.
    pub alarms: Vec<DryRunAlarm>,
    /// Margin, tension and voltage every 10 m of chainage.
    pub series: Vec<SeriesPoint>,
    /// Long steps taken (0 in the fine run).
    pub long_steps: usize,
    /// What its clean steps will clean (MODEL.md's closed form), each said in words.
    pub coverage: super::coverage_plan::CoveragePlan,
}

/// Dry-run `steps` with the tether as the station knows it (its stiffness, surface run and
/// conductors from `cfg`; the rest the simulator's defaults): what the API's dry run and a
/// start's check use.
pub fn dry_run_as_configured(
    steps: &[Step],
    profile: &Profile,
    params: &Params,
    cfg: &ControlConfig,
    from_m: f64,
) -> DryRun {
    let tether = TetherParams {
        ea_n: cfg.tether_ea_n,
        surface_run_m: cfg.surface_run_m,
        power: cfg.power,
        ..TetherParams::default()
    };
    // The drive's silence is judged on the station's clock here: no wall time to scale for.
    let cfg = ControlConfig { winch_stale_s: ControlConfig::default().winch_stale_s, ..cfg.clone() };
    dry_run_from(steps, profile, params, &cfg, &tether, Stepping::Fast, from_m)
}

/// Dry-run `steps` on `profile` with the robot's `params`, the station's `cfg` and the
/// tether's parameters.
pub fn dry_run(
    steps: &[Step],
    profile: &Profile,
    params: &Params,
    cfg: &ControlConfig,
    tether: &TetherParams,
    stepping: Stepping,
) -> DryRun {
    dry_run_from(steps, profile, params, cfg, tether, stepping, 0.0)
}

impl DryRun {
    /// Before the first step: nothing seen yet.
    fn starting() -> DryRun {
        DryRun {
            outcome: "completes",
            cause: None,
            stopped_at_m: None,
            duration_s: 0.0,
            steps: Vec::new(),
            least_margin_n: f64::INFINITY,
            least_margin_at_m: 0.0,
            stall_chainage_m: None,
            max_tether_tension_n: 0.0,
            max_tether_tension_at_m: 0.0,
            max_winch_tension_n: 0.0,
            min_voltage_v: f64::INFINITY,
            min_voltage_at_m: 0.0,
            energy_kwh: 0.0,
            distance_m: 0.0,
            alarms: Vec::new(),
            series: Vec::new(),
            long_steps: 0,
            coverage: Default::default(),
        }
    }

    /// The least margin (while moving), the greatest tether and winch tensions, the lowest
    /// voltage, and where.
    fn extremes(&mut self, traction: Option<crate::control::traction::TractionState>, p: &Plant) {
        let x = p.position_m;
        if let Some(t) = traction
            && p.velocity_m_s.abs() > 0.005
            && t.margin_n < self.least_margin_n
        {
            self.least_margin_n = t.margin_n;
            self.least_margin_at_m = t.chainage_m;
        }
        if p.tail_load_n > self.max_tether_tension_n {
            self.max_tether_tension_n = p.tail_load_n;
            self.max_tether_tension_at_m = x;
        }
        self.max_winch_tension_n = self.max_winch_tension_n.max(p.winch.tension_n);
        let v = p.supply_voltage_v();
        if v < self.min_voltage_v {
            self.min_voltage_v = v;
            self.min_voltage_at_m = x;
        }
    }

    /// The mission ended (not running) at `now_s`, at `x`: how, and why if it did not complete.
    fn ended(
        &mut self,
        m: &crate::control::mission::Checkpoint,
        blocking: Option<AlarmKind>,
        now_s: f64,
        x: f64,
    ) {
        self.duration_s = now_s;
        if m.state != State::Completed {
            self.outcome = match blocking {
                Some(AlarmKind::LowMargin | AlarmKind::Slip) => "stalls",
                Some(AlarmKind::VoltageLimit) => "browns_out",
                _ => "stops",
            };
            self.cause = m.reason.clone();
            self.stopped_at_m = Some(x);
        }
    }

    /// The alarms the core raised in `log`, at `x`.
    fn alarms_raised(&mut self, log: &[(f64, Output)], x: f64) {
        for (at, o) in log {
            if let Output::Alarm(a) = o
                && a.phase == AlarmPhase::Raised
            {
                self.alarms.push(DryRunAlarm {
                    at_s: *at,
                    at_m: x,
                    kind: a.kind.name(),
                    severity: a.severity.name(),
                    reason: a.reason.clone(),
                });
            }
        }
    }

    /// The run is over: where the model's stall is on the mission's way, the energy, and no
    /// infinity left for an extreme never seen.
    fn finish(
        &mut self,
        steps: &[Step],
        profile: &Profile,
        params: &Params,
        cfg: &ControlConfig,
        max_reach_x: f64,
        energy_j: f64,
    ) {
        let r = self;
        // Where the model's traction would run out on the way the mission goes (whether or not
        // the core stops the robot before it).
        let monitor = crate::control::traction::TractionMonitor::new(params.clone(), profile.clone());
        let farthest = steps.iter().fold(0.0f64, |far, s| match *s {
            Step::Advance { to_m, .. } | Step::Clean { to_m, .. } => far.max(to_m),
            _ => far,
        });
        r.stall_chainage_m = monitor
            .reach_from(0.0, cfg.cruise_preload_m, cfg.back_tension_n)
            .filter(|&s| s <= farthest.max(max_reach_x));
        r.energy_kwh = energy_j / 3.6e6;
        if !r.least_margin_n.is_finite() {
            r.least_margin_n = 0.0;
        }
        if !r.min_voltage_v.is_finite() {
            r.min_voltage_v = 0.0;
        }
    }

    /// A point of the series. Across a long step the stretch was steady: its points lie on the
    /// line between.
    fn push_point(&mut self, point: SeriesPoint) {
        let r = self;
        if let Some(prev) = r.series.last().cloned() {
            let gap = point.chainage_m - prev.chainage_m;
            let n = (gap.abs() / SERIES_EVERY_M).floor() as usize;
            for i in 1..n {
                let f = i as f64 / n as f64;
                let lerp = |a: f64, b: f64| a + (b - a) * f;
                r.series.push(SeriesPoint {
                    chainage_m: lerp(prev.chainage_m, point.chainage_m),
                    margin_n: lerp(prev.margin_n, point.margin_n),
                    tether_tension_n: lerp(prev.tether_tension_n, point.tether_tension_n),
                    voltage_v: lerp(prev.voltage_v, point.voltage_v),
                });
            }
        }
        r.series.push(point);
    }
}

/// The core and the plant in lockstep, the robot at `from_m`, the mission started.
fn started(
    steps: &[Step],
    profile: &Profile,
    params: &Params,
    cfg: &ControlConfig,
    tether: &TetherParams,
    from_m: f64,
) -> Lockstep {
    let core = Core::new(cfg.clone(), params.clone(), profile.clone());
    let mut plant = Plant::new(params.clone(), tether.clone(), profile.clone());
    if from_m > 0.0 {
        plant.place_at(from_m.min(profile.length_m()));
    }
    let mut h = Lockstep::new(core, Firmware::with_plant(FirmwareConfig::default(), plant));
    h.feed(Input::Operator(Operator::StartMission(steps.to_vec())));
    h
}

/// [`dry_run`] with the robot at `from_m` when the mission starts (the tether paid out to it).
pub fn dry_run_from(
    steps: &[Step],
    profile: &Profile,
    params: &Params,
    cfg: &ControlConfig,
    tether: &TetherParams,
    stepping: Stepping,
    from_m: f64,
) -> DryRun {
    let mut h = started(steps, profile, params, cfg, tether, from_m);
    let events = events_of(profile, steps, cfg.step_lead_m);
    let mut r = DryRun::starting();
    let mut step = 0usize;
    let mut last_x = h.fw.plant.position_m;
    let mut last_series_x = f64::NEG_INFINITY;
    let mut energy_j = 0.0;
    let mut settle_until = 0.0;
    let mut logged = 0usize;
    let mut max_reach_x = 0.0f64;
    loop {
        let t0 = h.now.as_secs_f64();
        let jumped = match stepping {
            Stepping::Fast if t0 >= settle_until => long_step(&h, &events, cfg, params, profile),
            _ => None,
        };
        match jumped {
            Some(dt) => {
                energy_j += h.fw.plant.power_w() * dt;
                h.fast_forward(dt);
                r.long_steps += 1;
                settle_until = h.now.as_secs_f64() + SETTLE_S;
            }
            None => {
                h.tick();
                energy_j += h.fw.plant.power_w() * (h.now.as_secs_f64() - t0);
            }
        }
        let now_s = h.now.as_secs_f64();
        let p = &h.fw.plant;
        let x = p.position_m;
        r.distance_m += (x - last_x).abs();
        last_x = x;
        max_reach_x = max_reach_x.max(x);
        r.extremes(h.core.traction(), p);
        let v = p.supply_voltage_v();
        if (x - last_series_x).abs() >= SERIES_EVERY_M
            && let Some(t) = h.core.traction()
        {
            last_series_x = x;
            let point = SeriesPoint {
                chainage_m: x,
                margin_n: t.margin_n,
                tether_tension_n: p.tail_load_n,
                voltage_v: v,
            };
            r.push_point(point);
        }
        r.alarms_raised(&h.log[logged..], x);
        logged = h.log.len();
        let Some(m) = h.core.mission() else { break };
        while step < m.step.min(m.steps.len()) {
            r.steps.push(StepEta { step, kind: step_kind(&m.steps[step]), ends_at_s: now_s, ends_at_m: x });
            step += 1;
        }
        if m.state != State::Running {
            r.ended(m, h.core.snapshot().blocking, now_s, x);
            break;
        }
        if now_s > LIMIT_S {
            r.outcome = "too_long";
            r.cause = Some(format!("not done after {:.0} h simulated", LIMIT_S / 3600.0));
            r.duration_s = now_s;
            break;
        }
    }
    r.finish(steps, profile, params, cfg, max_reach_x, energy_j);
    r
}

fn step_kind(s: &Step) -> &'static str {
    match s {
        Step::Advance { .. } => "advance",
        Step::Clean { .. } => "clean",
        Step::Hold { .. } => "hold",
        Step::Return { .. } => "return",
    }
}

/// Chainages near which the run goes on the fine tick: diameter steps, section boundaries
/// (slope, bends, friction), and the steps' ends.
fn events_of(profile: &Profile, steps: &[Step], lead_m: f64) -> Vec<f64> {
    let mut e: Vec<f64> = profile.placed().map(|p| p.start_m).collect();
    for s in profile.steps() {
        e.extend([s.chainage_m - lead_m, s.chainage_m + lead_m]);
    }
    e.push(profile.length_m());
    e.push(0.0);
    for s in steps {
        match *s {
            Step::Advance { to_m, .. } => e.push(to_m),
            Step::Clean { from_m, to_m, .. } => e.extend([from_m, to_m]),
            _ => {}
        }
    }
    e
}

/// How long (s) the run may cruise at once from here, if it is in a steady stretch.
fn long_step(
    h: &Lockstep,
    events: &[f64],
    cfg: &ControlConfig,
    params: &Params,
    profile: &Profile,
) -> Option<f64> {
    let m = h.core.mission()?;
    if m.state != State::Running {
        return None;
    }
    let p = &h.fw.plant;
    // A hold with the robot standing: on to a second before its end, alarms or none (a
    // warning changes nothing while the robot stands; a day's hold is not 8.6 million ticks).
    if let (Some(Step::Hold { secs }), Some(started)) = (m.steps.get(m.step), m.hold_started_s)
        && p.velocity_m_s == 0.0
        && p.target_velocity_m_s == 0.0
    {
        let left = secs - (h.now.as_secs_f64() - started) - 1.0;
        return (left > 2.0).then_some(left);
    }
    if !h.core.alarms_quiet() {
        return None;
    }
    let v = p.velocity_m_s;
    // Cruising: at the commanded speed, wheels not slipping, brake off.
    if v.abs() < 0.01 || (v - p.target_velocity_m_s).abs() > 1e-4 || p.slip() > 0.01 || p.brake {
        return None;
    }
    let dir = v.signum();
    let x = p.position_m;
    let clear = events
        .iter()
        .map(|&e| (e - x) * dir)
        .filter(|d| *d > -EVENT_CLEARANCE_M)
        .fold(f64::INFINITY, f64::min);
    let d = (clear - EVENT_CLEARANCE_M).min(LONG_STEP_M);
    if d < 5.0 {
        return None;
    }
    let end = x + dir * d;
    // No threshold crossed on the way: the margin stays clear of the slow-down and stop
    // thresholds, the voltage clear of the warning.
    let margin = |c: f64| {
        params.traction_at(profile, c, cfg.cruise_preload_m, 0.0).unwrap_or(0.0)
            - profile.load_at(params, c, cfg.back_tension_n)
    };
    let (m0, m1) = (margin(x), margin(end));
    let guard = 150.0;
    for threshold in [cfg.slow_margin_n, cfg.stop_margin_n] {
        if (m0 - threshold).signum() != (m1 - threshold).signum() || (m1 - threshold).abs() < guard {
            return None;
        }
    }
    let pw = &h.fw.plant.tether.power;
    let more = (profile.load_at(params, end, cfg.back_tension_n)
        - profile.load_at(params, x, cfg.back_tension_n))
    .max(0.0);
    let draw = p.power_w() + more * v.abs() / pw.drive_efficiency;
    let v_end = pw.robot_v(draw, pw.loop_ohm(p.winch.payout_m + dir * d))?;
    if v_end < pw.min_input_v + cfg.voltage_warn_margin_v + 5.0 {
        return None;
    }
    Some(d / v.abs())
}
