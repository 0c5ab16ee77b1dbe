//! Missions in the lockstep harness: the station's control core against the robot-stub plant,
//! no I/O, no wall clock.

use protocol::Failsafes;
use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::model::Params;
use robot_stub::plant::{Plant, TetherParams};
use robot_stub::profile::Profile;
use station::control::mission::{State, Step};
use station::control::{AlarmPhase, ControlConfig, Core, Input, Operator, Output};
use station::sim::lockstep::Lockstep;

const FULL: f64 = 5.0 / 60.0;

fn harness(planned: Profile, truth: Profile, at_m: f64) -> Lockstep {
    let core = Core::new(ControlConfig::default(), Params::default(), planned);
    let mut plant = Plant::new(Params::default(), TetherParams::default(), truth);
    plant.place_at(at_m);
    Lockstep::new(core, Firmware::with_plant(FirmwareConfig::default(), plant))
}

fn alarms(h: &Lockstep) -> Vec<String> {
    h.log
        .iter()
        .filter_map(|(t, o)| match o {
            Output::Alarm(a) if a.phase == AlarmPhase::Raised => {
                Some(format!("{t:.0}s {:?}: {}", a.kind, a.reason))
            }
            _ => None,
        })
        .collect()
}

#[test]
fn a_1500_m_cleaning_mission_on_the_level_main_runs_to_completion() {
    let mut h = harness(Profile::level(), Profile::level(), 0.0);
    h.feed(Input::Operator(Operator::StartMission(vec![
        Step::Advance { to_m: 5.0, speed_m_s: FULL },
        Step::Clean { from_m: 5.0, to_m: 1500.0, speed_m_s: FULL, arm_rpm: 20.0, jet_pa: 1.5e7 },
    ])));
    let (mut t_min, mut t_max, mut slack_max, mut track_max) = (f64::MAX, 0.0f64, 0.0f64, 0.0f64);
    let done = h.run_until(30_000.0, |h| {
        let p = &h.fw.plant;
        if h.now.as_secs_f64() > 60.0 {
            t_min = t_min.min(p.winch.tension_n);
            t_max = t_max.max(p.winch.tension_n);
        }
        slack_max = slack_max.max(p.slack_m());
        track_max = track_max.max((p.winch.payout_m - p.position_m).abs());
        h.core.mission().is_some_and(|m| m.state != State::Running)
    });
    eprintln!(
        "level mission: {:.0} s simulated; back-tension {t_min:.0}–{t_max:.0} N; max slack {slack_max:.2} m; payout within {track_max:.2} m of the robot",
        h.now.as_secs_f64()
    );
    assert!(done, "mission did not end; alarms {:?}", alarms(&h));
    let m = h.core.mission().unwrap();
    assert_eq!(
        m.state,
        State::Completed,
        "mission state {:?} ({:?}); alarms {:?}",
        m.state,
        m.reason,
        alarms(&h)
    );
    assert!(h.fw.plant.position_m >= 1499.9, "robot at {}", h.fw.plant.position_m);
    assert!(alarms(&h).is_empty(), "alarms: {:?}", alarms(&h));
    assert_eq!(h.fw.failsafes(), Failsafes::NONE);
    // AUTO holds 150 N: the band is the drum's floor (50 N) to 600 N.
    assert!(t_min >= 50.0 && t_max <= 600.0, "back-tension left its band: {t_min:.0}–{t_max:.0} N");
    assert!(slack_max < TetherParams::default().slack_limit_m, "slack reached {slack_max:.2} m");
    assert!(track_max < 0.5, "payout strayed {track_max:.2} m from the robot's chainage");
}

fn raised(h: &Lockstep, kind: station::control::AlarmKind) -> Option<(f64, String)> {
    h.log.iter().find_map(|(t, o)| match o {
        Output::Alarm(a) if a.kind == kind && a.phase == AlarmPhase::Raised => Some((*t, a.reason.clone())),
        _ => None,
    })
}

#[test]
fn on_the_climb_the_reach_is_predicted_and_the_robot_stopped_before_it_stalls() {
    use station::control::AlarmKind;
    // Where the plant alone stalls: drive it with no station until its STALL failsafe.
    let stall_x = {
        let mut h = harness(Profile::climb(), Profile::climb(), 1150.0);
        h.fw.plant.drive(FULL);
        h.fw.plant.brake = false;
        // Bypass the core: command the robot directly through the firmware's plant.
        let mut max_x: f64 = 0.0;
        while !h.fw.failsafes().contains(Failsafes::STALL) && h.now.as_secs_f64() < 20_000.0 {
            h.tick();
            max_x = max_x.max(h.fw.plant.position_m);
        }
        max_x
    };
    let mut h = harness(Profile::climb(), Profile::climb(), 900.0);
    h.feed(Input::Operator(Operator::StartMission(vec![Step::Advance { to_m: 1690.0, speed_m_s: FULL }])));
    let mut predicted = None;
    let mut slowed = false;
    h.run_until(20_000.0, |h| {
        let snap = h.core.snapshot();
        if predicted.is_none() && h.fw.plant.position_m > 1000.0 {
            predicted = snap.traction.and_then(|t| t.reach_m);
        }
        slowed |= h.fw.plant.target_velocity_m_s > 0.0 && h.fw.plant.target_velocity_m_s < FULL * 0.9;
        snap.mission.is_some_and(|m| m.state != State::Running)
    });
    let predicted = predicted.expect("a reach prediction on the climb");
    let err = (predicted - stall_x).abs() / stall_x;
    eprintln!(
        "climb: plant stalls at {stall_x:.1} m; station predicted {predicted:.1} m ({:.2} %); stopped at {:.1} m",
        err * 100.0,
        h.fw.plant.position_m
    );
    assert!(err < 0.02, "predicted reach {predicted:.1} m vs the plant's stall at {stall_x:.1} m");
    assert!(slowed, "the robot was slowed as the margin shrank");
    let (_, reason) = raised(&h, AlarmKind::LowMargin).expect("a low-margin alarm");
    assert!(reason.contains("tether load"), "{reason}");
    assert!(
        h.fw.plant.position_m < stall_x,
        "stopped at {:.1} m, before the stall at {stall_x:.1} m",
        h.fw.plant.position_m
    );
    h.run_until(10.0, |_| false);
    assert_eq!(h.fw.plant.velocity_m_s, 0.0, "at rest");
    assert!(!h.fw.failsafes().contains(Failsafes::STALL), "the robot never stalled");
}

#[test]
fn a_link_cut_mid_mission_stops_both_sides_and_only_an_operator_resumes() {
    use station::control::{AlarmKind, WinchSetpoint};
    let mut h = harness(Profile::level(), Profile::level(), 100.0);
    h.feed(Input::Operator(Operator::StartMission(vec![Step::Advance { to_m: 130.0, speed_m_s: FULL }])));
    h.run_until(120.0, |h| h.fw.plant.position_m > 105.0);
    h.set_link(false);
    let cut_at = h.now.as_secs_f64();
    // The robot's own failsafe stops it within its link timeout.
    assert!(h.run_until(5.0, |h| h.fw.failsafes().contains(Failsafes::LINK_LOSS)), "robot failsafe");
    assert!(h.now.as_secs_f64() - cut_at <= 1.5 + 0.011);
    h.run_until(5.0, |_| false);
    assert_eq!(h.fw.plant.velocity_m_s, 0.0, "robot stopped");
    // The station held the winch and paused the mission.
    let after_cut = h.log.iter().filter(|(t, _)| *t >= cut_at);
    assert!(after_cut.clone().any(|(_, o)| matches!(o, Output::Winch(WinchSetpoint::Lock))), "winch locked");
    assert_eq!(h.core.mission().unwrap().state, State::Paused);
    // The link returns: nothing moves by itself.
    h.set_link(true);
    h.run_until(30.0, |_| false);
    let parked = h.fw.plant.position_m;
    assert_eq!(h.fw.plant.velocity_m_s, 0.0);
    assert_eq!(h.core.mission().unwrap().state, State::Paused);
    // Resume is refused while the alarms stand; the operator clears them, then resumes.
    h.feed(Input::Operator(Operator::Resume));
    assert_eq!(h.core.mission().unwrap().state, State::Paused, "resume refused with alarms active");
    h.feed(Input::Operator(Operator::ClearAlarm(AlarmKind::LinkLoss, "link restored, checked".into())));
    h.feed(Input::Operator(Operator::ClearAlarm(AlarmKind::RobotFailsafe, "robot checked".into())));
    h.feed(Input::Operator(Operator::Resume));
    assert_eq!(h.core.mission().unwrap().state, State::Running);
    assert!(
        h.run_until(2000.0, |h| h.core.mission().is_some_and(|m| m.state == State::Completed)),
        "mission completed; alarms {:?}",
        alarms(&h)
    );
    assert!(h.fw.plant.position_m > parked + 20.0);
}

#[test]
fn a_snagged_tether_is_detected_and_the_robot_stopped_before_the_tension_limit() {
    use station::control::AlarmKind;
    let mut h = harness(Profile::level(), Profile::level(), 200.0);
    h.fw.plant.faults.snag = Some((210.0, 6000.0));
    h.feed(Input::Operator(Operator::StartMission(vec![Step::Advance { to_m: 300.0, speed_m_s: FULL }])));
    let mut t_max: f64 = 0.0;
    h.run_until(3000.0, |h| {
        t_max = t_max.max(h.fw.plant.winch.tension_n);
        h.core.mission().is_some_and(|m| m.state != State::Running)
    });
    let (at, reason) =
        raised(&h, AlarmKind::Snag).unwrap_or_else(|| panic!("no snag alarm; alarms {:?}", alarms(&h)));
    eprintln!("snag: {reason} (at {at:.0} s)");
    h.run_until(10.0, |_| false);
    assert_eq!(h.fw.plant.velocity_m_s, 0.0, "robot stopped");
    assert!(h.fw.plant.position_m < 211.0);
    assert!(t_max < TetherParams::default().tension_limit_n, "winch tension reached {t_max:.0} N");
}

#[test]
fn return_to_the_entrance_recovers_the_tether_under_tension() {
    let mut h = harness(Profile::level(), Profile::level(), 0.0);
    h.feed(Input::Operator(Operator::StartMission(vec![
        Step::Advance { to_m: 40.0, speed_m_s: FULL },
        Step::Hold { secs: 10.0 },
        Step::Return { speed_m_s: FULL },
    ])));
    let (mut t_max, mut slack_max, mut reversed) = (0.0f64, 0.0f64, false);
    let done = h.run_until(5000.0, |h| {
        let p = &h.fw.plant;
        t_max = t_max.max(p.winch.tension_n);
        slack_max = slack_max.max(p.slack_m());
        reversed |= p.velocity_m_s < -0.05;
        h.core.mission().is_some_and(|m| m.state != State::Running)
    });
    eprintln!(
        "return: tension max {t_max:.0} N, slack max {slack_max:.2} m, robot at {:.2} m, payout {:.2} m",
        h.fw.plant.position_m, h.fw.plant.winch.payout_m
    );
    assert!(done && h.core.mission().unwrap().state == State::Completed, "alarms {:?}", alarms(&h));
    assert!(reversed, "the robot drove back");
    assert!(h.fw.plant.position_m < 0.6, "at the entrance: {}", h.fw.plant.position_m);
    assert!(h.fw.plant.winch.payout_m < 5.0, "tether recovered: {} m still out", h.fw.plant.winch.payout_m);
    assert!(t_max < TetherParams::default().tension_limit_n);
    assert!(slack_max < TetherParams::default().slack_limit_m);
}

/// A return straight after a short advance, at full speed: the tether is hauled in as fast as
/// the robot reverses, so no slack builds at the entrance and nothing pauses (it paused 12
/// times on "slack 4.0 m" from 8 m, 279 times from 20 m, when TENSION waited for the tension
/// to fall before hauling in).
#[test]
fn a_full_speed_return_right_after_a_short_advance_never_builds_slack() {
    for to_m in [8.0, 20.0] {
        let mut h = harness(Profile::level(), Profile::level(), 0.0);
        h.feed(Input::Operator(Operator::StartMission(vec![
            Step::Advance { to_m, speed_m_s: FULL },
            Step::Return { speed_m_s: FULL },
        ])));
        let (mut slack_max, mut t_max) = (0.0f64, 0.0f64);
        let done = h.run_until(2000.0, |h| {
            let p = &h.fw.plant;
            if p.velocity_m_s < 0.0 {
                slack_max = slack_max.max(p.winch.payout_m - p.position_m);
            }
            t_max = t_max.max(p.winch.tension_n);
            h.core.mission().is_some_and(|m| m.state != State::Running)
        });
        let raised = alarms(&h);
        eprintln!(
            "return from {to_m} m: payout − position at most {slack_max:.2} m while reversing, tension max {t_max:.0} N"
        );
        assert!(done && h.core.mission().unwrap().state == State::Completed, "from {to_m} m: {raised:?}");
        assert!(raised.is_empty(), "from {to_m} m, alarms: {raised:?}");
        assert!(slack_max < 1.0, "from {to_m} m: {slack_max:.2} m of slack while reversing");
        assert!(h.fw.plant.winch.payout_m < 1.5, "tether in: {:.2} m out", h.fw.plant.winch.payout_m);
    }
}

#[test]
fn low_margin_comes_with_advice() {
    let mut h = harness(Profile::climb(), Profile::climb(), 1200.0);
    h.feed(Input::Operator(Operator::StartMission(vec![Step::Advance { to_m: 1690.0, speed_m_s: FULL }])));
    let mut advice = Vec::new();
    h.run_until(5000.0, |h| {
        let s = h.core.snapshot();
        if !s.advice.is_empty() {
            advice = s.advice;
            return true;
        }
        false
    });
    assert!(advice.iter().any(|a| a.contains("raise the preload")), "{advice:?}");
    assert!(advice.iter().any(|a| a.contains("slow down")), "{advice:?}");
}

/// Issue 14, acceptance 3: on a long tether with a thin conductor (0.25 mm²) the station warns
/// (`low_voltage`), then stops motion (`voltage_limit`) before the robot's input falls below
/// its minimum; the plant never browns out.
#[test]
fn on_a_thin_conductor_the_station_warns_then_stops_before_the_robot_browns_out() {
    use robot_stub::power::PowerParams;
    use station::control::AlarmKind;
    let thin = PowerParams { conductor_mm2: 0.25, ..PowerParams::default() };
    let core = Core::new(
        ControlConfig { power: thin, ..ControlConfig::default() },
        Params::default(),
        Profile::level(),
    );
    let tether = TetherParams { power: thin, ..TetherParams::default() };
    let plant = Plant::new(Params::default(), tether, Profile::level());
    let mut h = Lockstep::new(core, Firmware::with_plant(FirmwareConfig::default(), plant));
    h.feed(Input::Operator(Operator::StartMission(vec![Step::Clean {
        from_m: 0.0,
        to_m: 1000.0,
        speed_m_s: 3.0 / 60.0,
        arm_rpm: 30.0,
        jet_pa: 150e5,
    }])));
    let (mut v_min, mut browned) = (f64::INFINITY, false);
    let stopped = h.run_until(40_000.0, |h| {
        let p = &h.fw.plant;
        if p.time_s > 1.0 {
            v_min = v_min.min(p.supply_voltage_v());
        }
        browned |= p.browned_out || h.fw.failsafes().contains(Failsafes::UNDERVOLTAGE);
        h.core.mission().is_some_and(|m| m.state != State::Running) && p.velocity_m_s == 0.0
    });
    let warned = raised(&h, AlarmKind::LowVoltage).expect("a low_voltage warning");
    let stop = raised(&h, AlarmKind::VoltageLimit).expect("a voltage_limit stop");
    eprintln!(
        "thin conductor: warned at {:.0} s ({}), stopped at {:.0} s ({}); robot at {:.1} m; lowest input {v_min:.1} V",
        warned.0, warned.1, stop.0, stop.1, h.fw.plant.position_m
    );
    assert!(stopped, "the robot stopped: {:?}", alarms(&h));
    assert!(warned.0 < stop.0, "the warning came first");
    assert_eq!(h.core.mission().unwrap().state, State::Paused);
    assert!(!browned, "the plant browned out");
    assert!(v_min >= thin.min_input_v, "input fell to {v_min:.1} V");
    // The stop came near the end of what the tether carries, not at the start.
    assert!(h.fw.plant.position_m > 100.0, "stopped at {:.1} m", h.fw.plant.position_m);
}

/// Issue 14, acceptance 4: the dry run with long steps agrees with the fine 10 ms run within
/// 1 % on the duration and the least margin, here over 400 m of the level main across its
/// first diameter step (the whole 1500 m mission, and its time, are the `dry_run` bench's: a
/// fine 1500 m run in a debug build would load the rest of the suite for half a minute); one
/// that would stall says where.
#[test]
fn the_dry_run_agrees_with_the_fine_run_and_names_a_stall() {
    use station::sim::dryrun::{Stepping, dry_run_from};
    let steps = [Step::Clean { from_m: 300.0, to_m: 700.0, speed_m_s: FULL, arm_rpm: 20.0, jet_pa: 1.5e7 }];
    let (params, cfg, tether) = (Params::default(), ControlConfig::default(), TetherParams::default());
    let t = std::time::Instant::now();
    let fast = dry_run_from(&steps, &Profile::level(), &params, &cfg, &tether, Stepping::Fast, 300.0);
    let fast_wall = t.elapsed();
    let t = std::time::Instant::now();
    let fine = dry_run_from(&steps, &Profile::level(), &params, &cfg, &tether, Stepping::Fine, 300.0);
    let fine_wall = t.elapsed();
    eprintln!(
        "dry run: fast {:.0} s, least margin {:.0} N at {:.0} m, {} long steps, {fast_wall:?}; fine {:.0} s, {:.0} N at {:.0} m, {fine_wall:?}",
        fast.duration_s,
        fast.least_margin_n,
        fast.least_margin_at_m,
        fast.long_steps,
        fine.duration_s,
        fine.least_margin_n,
        fine.least_margin_at_m
    );
    assert_eq!((fast.outcome, fine.outcome), ("completes", "completes"), "{:?} {:?}", fast.cause, fine.cause);
    assert!(fast.long_steps >= 3, "long steps taken: {}", fast.long_steps);
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
    assert!(
        rel(fast.duration_s, fine.duration_s) < 0.01,
        "duration {} against {}",
        fast.duration_s,
        fine.duration_s
    );
    assert!(
        rel(fast.least_margin_n, fine.least_margin_n) < 0.01,
        "margin {} against {}",
        fast.least_margin_n,
        fine.least_margin_n
    );
    assert_eq!(fast.steps.len(), 1);
    assert!(
        fast.energy_kwh > 0.0 && fast.min_voltage_v > 320.0 && fast.series.len() > 30,
        "energy {} kWh, {} V, {} points",
        fast.energy_kwh,
        fast.min_voltage_v,
        fast.series.len()
    );
    assert!(
        rel(fast.energy_kwh, fine.energy_kwh) < 0.02,
        "energy {} against {}",
        fast.energy_kwh,
        fine.energy_kwh
    );

    // The climb: the core stops the robot before the stall the model places on the slope.
    let climb = [Step::Advance { to_m: 1500.0, speed_m_s: FULL }];
    let r = dry_run_from(&climb, &Profile::climb(), &params, &cfg, &tether, Stepping::Fast, 1100.0);
    eprintln!(
        "climb dry run: {} at {:?} m, stall at {:?} m: {:?}",
        r.outcome, r.stopped_at_m, r.stall_chainage_m, r.cause
    );
    assert_eq!(r.outcome, "stalls", "{r:?}");
    let stall = r.stall_chainage_m.expect("a stall chainage");
    assert!(stall > 800.0 && stall < 1500.0, "{stall}");
    assert!(r.stopped_at_m.unwrap() < stall);
}

/// Issue 14, acceptance 2 (the stall): two right-angle bends with a tuberculated stretch
/// between them; the station's predicted stall (its traction monitor's reach, with the
/// capstan effect and the dirty stretch's friction) is within 2 % of where the plant stalls.
#[test]
fn in_two_bends_and_a_tuberculated_stretch_the_predicted_stall_is_where_the_plant_stalls() {
    use station::control::AlarmKind;
    let stall_x = {
        let mut h = harness(Profile::two_bends(), Profile::two_bends(), 700.0);
        h.fw.plant.drive(FULL);
        h.fw.plant.brake = false;
        let mut max_x: f64 = 0.0;
        while !h.fw.failsafes().contains(Failsafes::STALL) && h.now.as_secs_f64() < 5_000.0 {
            h.tick();
            max_x = max_x.max(h.fw.plant.position_m);
        }
        assert!(h.fw.failsafes().contains(Failsafes::STALL), "the plant stalls");
        max_x
    };
    let mut h = harness(Profile::two_bends(), Profile::two_bends(), 600.0);
    h.feed(Input::Operator(Operator::StartMission(vec![Step::Advance { to_m: 1000.0, speed_m_s: FULL }])));
    let mut predicted = None;
    h.run_until(10_000.0, |h| {
        let snap = h.core.snapshot();
        if predicted.is_none() && h.fw.plant.position_m > 650.0 {
            predicted = snap.traction.and_then(|t| t.reach_m);
        }
        snap.mission.is_some_and(|m| m.state != State::Running)
    });
    let predicted = predicted.expect("a reach prediction");
    let err = (predicted - stall_x).abs() / stall_x;
    eprintln!(
        "two bends: plant stalls at {stall_x:.1} m; station predicted {predicted:.1} m ({:.2} %); stopped at {:.1} m",
        err * 100.0,
        h.fw.plant.position_m
    );
    assert!(err < 0.02, "predicted {predicted:.1} m vs the plant's stall at {stall_x:.1} m");
    raised(&h, AlarmKind::LowMargin).expect("stopped on the margin");
    assert!(h.fw.plant.position_m < stall_x, "stopped before the stall");
    assert!(!h.fw.failsafes().contains(Failsafes::STALL), "the robot never stalled");
}

/// Issue 14, acceptance 2 (the wheels): through two right-angle bends at the robot's minimum
/// radius with a tuberculated stretch between them (short enough to pass), a robot told the curvature (`SetBend`, from the station's profile) drives each
/// wheel at its path's speed and passes without a slip alarm; with it withheld, every wheel
/// runs at one speed and the plant scrubs: slip beyond the alarm's threshold, extra effort
/// the station takes for a snag, and the robot is stopped in the bend.
#[test]
fn told_the_curvature_the_robot_passes_the_bends_clean_and_withheld_it_scrubs() {
    use robot_stub::profile::{BendPlane, Section};
    use station::control::AlarmKind;
    let profile = Profile {
        name: "two right angles, tuberculated between".into(),
        sections: vec![
            Section::straight(20.0, 1400.0, 0.0),
            Section::bend(90.0, 2.0, BendPlane::Right, 1400.0),
            // Tuberculated between the bends.
            Section { tether_mu: Some(0.3), ..Section::straight(20.0, 1400.0, 0.0) },
            Section::bend(90.0, 2.0, BendPlane::Left, 1400.0),
            Section::straight(20.0, 1400.0, 0.0),
        ],
    };
    let run = |tell: bool| {
        let cfg = ControlConfig { tell_bends: tell, ..ControlConfig::default() };
        let core = Core::new(cfg, Params::default(), profile.clone());
        let plant = Plant::new(Params::default(), TetherParams::default(), profile.clone());
        let mut h = Lockstep::new(core, Firmware::with_plant(FirmwareConfig::default(), plant));
        h.feed(Input::Operator(Operator::StartMission(vec![Step::Advance { to_m: 55.0, speed_m_s: FULL }])));
        let (mut scrub, mut force, mut wheel_spread) = (0.0f64, 0.0f64, 0.0f64);
        h.run_until(3000.0, |h| {
            let p = &h.fw.plant;
            scrub = scrub.max(p.scrub);
            force = force.max(p.scrub_force_n);
            let t = h.fw.telemetry(h.now);
            let speeds: Vec<f64> = t.wheels.iter().map(|w| f64::from(w.speed_m_s)).collect();
            let spread = speeds.iter().copied().fold(f64::MIN, f64::max)
                - speeds.iter().copied().fold(f64::MAX, f64::min);
            wheel_spread = wheel_spread.max(spread);
            h.core.mission().is_some_and(|m| m.state != State::Running)
        });
        (h, scrub, force, wheel_spread)
    };
    let (told, scrub, force, spread) = run(true);
    eprintln!(
        "told: scrub at most {scrub:.3}, scrub force {force:.0} N, wheel speed spread {:.1} mm/s; alarms {:?}",
        spread * 1e3,
        alarms(&told)
    );
    assert_eq!(told.core.mission().unwrap().state, State::Completed, "{:?}", alarms(&told));
    assert!(raised(&told, AlarmKind::Slip).is_none(), "no slip alarm: {:?}", alarms(&told));
    assert!(scrub < 0.05, "scrub {scrub}");
    assert!(spread > 0.04, "the wheels ran at their paths' speeds: spread {spread}");
    let (withheld, scrub, force, _) = run(false);
    eprintln!("withheld: scrub at most {scrub:.3}, scrub force {force:.0} N; alarms {:?}", alarms(&withheld));
    assert!(scrub > 0.28, "the plant scrubs: {scrub}");
    assert!(force > 1000.0, "extra effort: {force:.0} N");
    // The station sees it as effort far above its model (the snag detector, after 1 s) or as
    // slip (after 1.5 s), and stops the robot in the bend.
    assert!(
        raised(&withheld, AlarmKind::Snag).or(raised(&withheld, AlarmKind::Slip)).is_some(),
        "an alarm: {:?}",
        alarms(&withheld)
    );
    assert_ne!(withheld.core.mission().unwrap().state, State::Completed);
}

#[test]
fn a_clean_step_restored_with_its_robot_before_the_stretch_approaches_it_with_the_jet_off() {
    // A run paused mid-clean (20–30 m) at about 25 m.
    let mut h = harness(Profile::level(), Profile::level(), 0.0);
    h.feed(Input::Operator(Operator::StartMission(vec![Step::Clean {
        from_m: 20.0,
        to_m: 30.0,
        speed_m_s: FULL,
        arm_rpm: 20.0,
        jet_pa: 1.5e7,
    }])));
    assert!(h.run_until(600.0, |h| h.fw.plant.position_m > 25.0), "cleaning the stretch");
    assert!(h.fw.plant.jet_pressure_pa > 1e6, "the jet on within the stretch");
    let cp = h.core.mission().cloned().expect("a checkpoint");
    assert!(cp.cleaning, "the checkpoint is within the clean");

    // The station restarts beside a robot that is not where the run paused (a simulator
    // started afresh, a robot whose odometry began again): it is at the entrance.
    let mut h = harness(Profile::level(), Profile::level(), 0.0);
    h.run_until(2.0, |_| false);
    h.core.restore(cp);
    let now = h.now.as_secs_f64();
    let (verdict, outs) = h.core.operate(now, Operator::Resume);
    verdict.expect("resumed");
    h.carry_out(outs);
    let mut jet_before_m: Option<f64> = None;
    let done = h.run_until(900.0, |h| {
        if h.fw.plant.position_m < 20.0 - 0.5 && h.fw.plant.jet_pressure_pa > 1e5 && jet_before_m.is_none() {
            jet_before_m = Some(h.fw.plant.position_m);
        }
        h.core.mission().is_some_and(|m| m.state == State::Completed)
    });
    assert_eq!(jet_before_m, None, "the jet came on before the stretch, at {jet_before_m:?} m");
    assert!(done, "the mission completes: {:?}", alarms(&h));
    assert!(h.fw.plant.position_m >= 29.5, "the stretch cleaned to its end: {} m", h.fw.plant.position_m);
}

/// A mission started with the robot beyond its clean step's stretch (a second mission over a
/// stretch already passed, a re-clean of gaps behind the robot) goes back to the stretch's
/// start with the jet off, then cleans all of it forward. (It completed at once and cleaned
/// nothing: the robot was "past" every step.)
#[test]
fn a_clean_step_behind_the_robot_is_gone_back_to_and_cleaned_whole() {
    let mut h = harness(Profile::level(), Profile::level(), 40.0);
    h.feed(Input::Operator(Operator::StartMission(vec![Step::Clean {
        from_m: 20.0,
        to_m: 30.0,
        speed_m_s: FULL,
        arm_rpm: 20.0,
        jet_pa: 1.5e7,
    }])));
    let (mut least_m, mut jet_behind_m, mut jet_from_m) = (f64::INFINITY, None::<f64>, None::<f64>);
    let done = h.run_until(1200.0, |h| {
        let x = h.fw.plant.position_m;
        least_m = least_m.min(x);
        let jet = h.fw.plant.jet_pressure_pa > 1e5;
        if jet && jet_from_m.is_none() {
            jet_from_m = Some(x);
        }
        if jet && x > 30.5 && jet_behind_m.is_none() {
            jet_behind_m = Some(x);
        }
        h.core.mission().is_some_and(|m| m.state == State::Completed)
    });
    assert!(done, "the mission completes: {:?}", alarms(&h));
    assert!(least_m < 20.2, "it went back to the stretch's start: least {least_m:.2} m");
    assert_eq!(jet_behind_m, None, "the jet was on beyond the stretch, at {jet_behind_m:?} m");
    let from = jet_from_m.expect("the jet came on");
    assert!((from - 20.0).abs() < 0.3, "the jet came on at the stretch's start: {from:.2} m");
    assert!(h.fw.plant.position_m >= 29.5, "the stretch cleaned to its end: {} m", h.fw.plant.position_m);
}
