//! The control core's features through its small API, one `check` helper per feature.

use crate::harness::bin;
use protocol::{Telemetry, WheelTelemetry};
use robot_stub::model::{Inputs, Params};
use robot_stub::profile::Profile;
use station::control::mission::Step;
use station::control::traction::TractionMonitor;
use station::control::{
    AlarmKind, ControlConfig, Core, Input, Operator, Output, WinchMode, WinchReading, WinchSetpoint,
};

/// Telemetry of a robot at `x` m moving at `v` m/s with the given wall forces.
fn telemetry(x: f64, v: f64, forces: [f64; 6], compression_m: f64) -> Telemetry {
    Telemetry {
        odometry_m: x as f32,
        speed_m_s: v as f32,
        wheels: core::array::from_fn(|i| WheelTelemetry {
            speed_m_s: v as f32,
            torque_nm: 0.0,
            compression_m: compression_m as f32,
            normal_force_n: forces[i] as f32,
        }),
        ..Telemetry::default()
    }
}

// ---- the winch coordinator ----

struct Case {
    v: f64,
    payout_m: f64,
    tension_n: f64,
    mode: WinchMode,
    link: bool,
    returning: bool,
}

const BASE: Case =
    Case { v: 0.08, payout_m: 500.0, tension_n: 150.0, mode: WinchMode::Auto, link: true, returning: false };

/// Feed one situation to a fresh core; the last winch setpoint must be `expected`.
fn check(case: Case, expected: impl Fn(WinchSetpoint) -> bool, what: &str) {
    let mut core = Core::new(ControlConfig::default(), Params::default(), Profile::level());
    let f = Params::default()
        .analyze(&Inputs {
            diameter_m: 1.4,
            compression_m: 0.031_219,
            roll_rad: 0.0,
            slope_rad: 0.0,
            tether_m: 0.0,
            step_m: None,
        })
        .unwrap()
        .wheel_forces_n;
    let mut outs = Vec::new();
    if case.link {
        outs.extend(core.step(0.0, Input::LinkUp));
    }
    let reading = Input::Winch(WinchReading {
        payout_m: case.payout_m,
        line_speed_m_s: case.v,
        tension_n: case.tension_n,
        faults: 0,
    });
    // The mode is set with a drive answering and the robot stopped, as the core demands.
    outs.extend(core.step(0.0, reading.clone()));
    outs.extend(core.step(0.0, Input::Operator(Operator::Winch { mode: case.mode, hold: None })));
    if case.returning {
        outs.extend(
            core.step(0.0, Input::Operator(Operator::StartMission(vec![Step::Return { speed_m_s: 0.08 }]))),
        );
    }
    outs.extend(core.step(0.1, reading));
    outs.extend(core.step(
        0.2,
        Input::Telemetry(telemetry(
            case.payout_m,
            if case.returning { -case.v } else { case.v },
            f,
            0.031_219,
        )),
    ));
    if !case.link {
        outs.extend(core.step(0.3, Input::LinkDown));
        // The robot stops by its own failsafe meanwhile; then the winch brakes.
        outs.extend(core.step(0.3 + ControlConfig::default().link_loss_tension_s + 0.1, Input::Tick));
    }
    let last = outs
        .iter()
        .rev()
        .find_map(|o| match o {
            Output::Winch(sp) => Some(*sp),
            _ => None,
        })
        .expect("a winch setpoint");
    assert!(expected(last), "{what}: got {last:?}");
}

#[test]
fn coordinator() {
    let speed = |sp: WinchSetpoint| match sp {
        WinchSetpoint::Speed(v) => v,
        other => panic!("not a speed: {other:?}"),
    };
    check(
        BASE,
        |sp| (speed(sp) - 0.08).abs() < 1e-4,
        "AUTO at the target tension pays out at the robot's speed",
    );
    check(
        Case { tension_n: 400.0, ..BASE },
        |sp| speed(sp) > 0.08,
        "tension above the target pays out faster",
    );
    check(
        Case { tension_n: 60.0, ..BASE },
        |sp| speed(sp) < 0.08,
        "tension below the target pays out slower",
    );
    check(
        Case { tension_n: 3000.0, ..BASE },
        |sp| speed(sp) <= 10.0 / 60.0 + 1e-9,
        "line speed limited to 10 m/min",
    );
    check(
        Case { mode: WinchMode::Tension, ..BASE },
        |sp| sp == WinchSetpoint::Tension(150.0),
        "TENSION holds the back-tension",
    );
    check(Case { mode: WinchMode::Lock, ..BASE }, |sp| sp == WinchSetpoint::Lock, "LOCK brakes");
    check(
        Case { mode: WinchMode::Manual(0.5), ..BASE },
        |sp| sp == WinchSetpoint::Speed(10.0 / 60.0),
        "MANUAL is limited too",
    );
    check(
        Case { link: false, ..BASE },
        |sp| sp == WinchSetpoint::Lock,
        "link loss brakes the winch once the robot stood",
    );
    check(
        Case { returning: true, ..BASE },
        |sp| (speed(sp) + 0.08).abs() < 1e-4,
        "reversing hauls in at the robot's speed (at the target tension, no trim)",
    );
    check(
        Case { tension_n: 3600.0, ..BASE },
        |sp| sp == WinchSetpoint::Tension(150.0),
        "over-tension switches to TENSION",
    );
}

// ---- the traction monitor ----

/// The monitor's numbers for a robot at `x` with forces from the model at (d, dx), against
/// `robot-stub analyze --json` for the same inputs.
fn check_traction(d_mm: f64, dx_mm: f64, x: f64) {
    let out = std::process::Command::new(bin("robot-stub"))
        .args([
            "analyze",
            "--json",
            "--diameter-mm",
            &d_mm.to_string(),
            "--compression-mm",
            &dx_mm.to_string(),
            "--tether-m",
            &x.to_string(),
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let forces: Vec<f64> =
        j["wheel_forces_n"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let profile = Profile::parse(
        &format!("name = \"flat\"\n[[section]]\nlength_m = 2000.0\ndiameter_mm = {d_mm}\n"),
        "flat",
    )
    .unwrap();
    let m = TractionMonitor::new(Params::default(), profile);
    let st = m.assess(&telemetry(x, 0.08, forces.try_into().unwrap(), dx_mm * 1e-3), 0.0);
    let close = |a: f64, b: f64, what: &str| {
        assert!((a - b).abs() < 0.05, "{what}: monitor {a}, analyze {b} (d {d_mm}, dx {dx_mm}, x {x})")
    };
    close(st.available_n, j["traction_n"].as_f64().unwrap(), "traction");
    close(st.load_n, j["tether_load_n"].as_f64().unwrap(), "load (Eq. 42 with no back-tension)");
    close(st.margin_n, j["margin_n"].as_f64().unwrap(), "margin");
    let reach = m.reach_from(0.0, dx_mm * 1e-3, 0.0);
    let eq42 = j["reach_m"].as_f64().unwrap();
    match reach {
        Some(r) => close(r, eq42, "reach"),
        None => assert!(eq42 > 2000.0, "no stall on the 2000 m profile, analyze reach {eq42}"),
    }
}

#[test]
fn traction_monitor_agrees_with_robot_stub_analyze() {
    check_traction(1400.0, 31.219, 0.0);
    check_traction(1400.0, 31.219, 1500.0);
    check_traction(1200.0, 20.0, 800.0);
    check_traction(1300.0, 15.0, 1200.0);
}

/// Issue 15's fault matrix: a 3 s cut near the entrance raised `over_tension` because the
/// winch braked at once under a robot still coasting to its failsafe stop (the tether there is
/// short and stiff). Now it holds the back-tension for `link_loss_tension_s`, then brakes.
#[test]
fn a_link_loss_holds_the_tension_while_the_robot_stops_then_brakes() {
    let mut core = Core::new(ControlConfig::default(), Params::default(), Profile::level());
    let f = Params::default()
        .analyze(&Inputs {
            diameter_m: 1.4,
            compression_m: 0.031_219,
            roll_rad: 0.0,
            slope_rad: 0.0,
            tether_m: 0.0,
            step_m: None,
        })
        .unwrap()
        .wheel_forces_n;
    core.step(0.0, Input::LinkUp);
    let reading =
        Input::Winch(WinchReading { payout_m: 1.0, line_speed_m_s: 0.08, tension_n: 150.0, faults: 0 });
    core.step(0.0, reading.clone());
    core.step(0.1, reading.clone());
    core.step(0.2, Input::Telemetry(telemetry(1.0, 0.08, f, 0.031_219)));
    let last = |outs: Vec<Output>| {
        outs.into_iter().rev().find_map(|o| match o {
            Output::Winch(sp) => Some(sp),
            _ => None,
        })
    };
    let hold = ControlConfig::default().link_loss_tension_s;
    assert_eq!(last(core.step(1.0, Input::LinkDown)), Some(WinchSetpoint::Tension(150.0)), "taut at once");
    assert_eq!(last(core.step(1.0 + hold - 0.1, reading.clone())), None, "still taut");
    assert_eq!(last(core.step(1.0 + hold + 0.1, Input::Tick)), Some(WinchSetpoint::Lock), "then braked");
    // Back up, the operator's mode again; a second loss starts its own wait.
    core.step(10.0, Input::LinkUp);
    assert_eq!(last(core.step(20.0, Input::LinkDown)), Some(WinchSetpoint::Tension(150.0)));
    // The line running out faster than the robot drives (a robot without power sliding down a
    // slope): braked at once, not after the wait.
    let sliding =
        Input::Winch(WinchReading { payout_m: 1.05, line_speed_m_s: 0.2, tension_n: 400.0, faults: 0 });
    assert_eq!(last(core.step(20.2, sliding)), Some(WinchSetpoint::Lock), "a robot sliding away is braked");
    // And further than it could have driven since the loss, even slowly.
    core.step(30.0, Input::LinkUp);
    core.step(
        30.0,
        Input::Winch(WinchReading { payout_m: 2.0, line_speed_m_s: 0.0, tension_n: 150.0, faults: 0 }),
    );
    assert_eq!(last(core.step(31.0, Input::LinkDown)), Some(WinchSetpoint::Tension(150.0)));
    let crept =
        Input::Winch(WinchReading { payout_m: 2.3, line_speed_m_s: 0.09, tension_n: 300.0, faults: 0 });
    assert_eq!(
        last(core.step(32.0, crept)),
        Some(WinchSetpoint::Lock),
        "0.3 m in 1 s is more than 5 m/min allows"
    );
}

/// The winch pays out as the robot is told to drive, not only once telemetry shows it moving:
/// on a short, stiff tether the link's latency alone (or a late station) was enough for an
/// `over_tension` at a start or at the resume after a cut. Not while it reverses or slows.
#[test]
fn the_winch_pays_out_as_the_robot_is_told_to_drive_at_a_start_and_at_a_resume() {
    use station::control::coordinator::FEEDFORWARD_S;
    let mut core = Core::new(ControlConfig::default(), Params::default(), Profile::level());
    let f = Params::default()
        .analyze(&Inputs {
            diameter_m: 1.4,
            compression_m: 0.031_219,
            roll_rad: 0.0,
            slope_rad: 0.0,
            tether_m: 0.0,
            step_m: None,
        })
        .unwrap()
        .wheel_forces_n;
    let speed = |outs: Vec<Output>| {
        outs.into_iter().rev().find_map(|o| match o {
            Output::Winch(WinchSetpoint::Speed(v)) => Some(v),
            _ => None,
        })
    };
    let drives = |outs: &[Output]| {
        outs.iter().any(
            |o| matches!(o, Output::Robot(protocol::Command::Drive { velocity_m_s }) if *velocity_m_s > 0.0),
        )
    };
    let reading =
        Input::Winch(WinchReading { payout_m: 1.0, line_speed_m_s: 0.0, tension_n: 150.0, faults: 0 });
    let standing = Input::Telemetry(telemetry(1.0, 0.0, f, 0.031_219));
    core.step(0.0, Input::LinkUp);
    core.step(0.0, reading.clone());
    core.step(0.1, standing.clone());
    let told = 5.0 / 60.0;
    let outs = core.step(
        0.2,
        Input::Operator(Operator::StartMission(vec![Step::Advance { to_m: 50.0, speed_m_s: told }])),
    );
    let mut outs = outs;
    outs.extend(core.step(0.25, standing.clone()));
    assert!(drives(&outs), "the mission drives: {outs:?}");
    let v = speed(outs).expect("a winch speed with the drive");
    assert!((v - told).abs() < 2e-4, "the winch pays out at the speed told ({told:.4} m/s) at once, got {v}");
    // A robot that does not come up to speed (held, slipping) is not followed for long.
    let mut outs = core.step(0.2 + FEEDFORWARD_S + 0.1, reading.clone());
    outs.extend(core.step(0.2 + FEEDFORWARD_S + 0.2, standing.clone()));
    let v = speed(outs).expect("a new winch speed");
    assert!(v.abs() < 1e-3, "after {FEEDFORWARD_S} s the measured speed again, got {v}");

    // A cut: the robot stops by its failsafe, the winch brakes; then the resume.
    core.step(5.0, Input::LinkDown);
    core.step(5.0 + ControlConfig::default().link_loss_tension_s + 0.5, Input::Tick);
    core.step(12.0, Input::LinkUp);
    core.step(12.0, reading.clone());
    core.step(12.1, standing.clone());
    // The operator clears what the cut raised, as the console does, and resumes.
    for kind in [AlarmKind::LinkLoss, AlarmKind::WinchLink] {
        core.step(12.15, Input::Operator(Operator::ClearAlarm(kind, "line restored".into())));
    }
    let mut outs = core.step(12.2, Input::Operator(Operator::Resume));
    outs.extend(core.step(12.25, standing.clone()));
    assert!(drives(&outs), "the resume drives again: {outs:?}");
    let v = speed(outs).expect("a winch speed with the resumed drive");
    assert!((v - told).abs() < 2e-4, "at the resume too the winch pays out at once, got {v}");
}

/// The drive's silence is judged in the time the station ran: a station that did not step for
/// 1.9 s (its control task not scheduled) and then finds no reading yet does not raise
/// `winch_link`; a drive silent for `winch_stale_s` of the station's running time does.
#[test]
fn the_drive_is_not_taken_for_dead_while_the_station_itself_was_away() {
    let cfg = ControlConfig::default();
    let stale_s = cfg.winch_stale_s;
    let mut core = Core::new(cfg, Params::default(), Profile::level());
    let reading =
        Input::Winch(WinchReading { payout_m: 1.0, line_speed_m_s: 0.0, tension_n: 150.0, faults: 0 });
    let raised = |outs: &[Output]| {
        outs.iter().any(|o| {
            matches!(o, Output::Alarm(a) if a.kind == AlarmKind::WinchLink && a.phase == station::control::AlarmPhase::Raised)
        })
    };
    core.step(0.0, Input::LinkUp);
    core.step(0.0, reading.clone());
    core.step(0.1, Input::Tick);
    // Away for 1.9 s, then ticks every 0.1 s with the reading still on its way.
    let mut t = 2.0;
    let outs = core.step(t, Input::Tick);
    assert!(!raised(&outs), "raised on the first tick after the station was away: {outs:?}");
    let mut first = None;
    while t < 2.0 + 2.0 * stale_s {
        t += 0.1;
        if raised(&core.step(t, Input::Tick)) {
            first = Some(t);
            break;
        }
    }
    let first = first.expect("a drive silent while the station runs raises winch_link");
    // 0.1 s ran before the stop; the rest of the drive's silence is after it.
    assert!(first > 2.0 + stale_s - 0.15 && first < 2.0 + stale_s + 0.15, "raised at {first:.2} s");
}
