//! Driving by hand in the lockstep harness. The operator's commands are inputs of the control
//! core, so its alarms stop a robot driven by hand exactly as they stop a mission, the e-stop
//! is one command, an alarm's clear clears the failsafe it names, and a reconnect restores what
//! the operator set without moving the robot.

use protocol::{Command, Failsafes, PreloadTarget, WheelFrame};
use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::model::Params;
use robot_stub::plant::{Plant, PreloadGoal, TetherParams};
use robot_stub::profile::Profile;
use station::control::{AlarmKind, AlarmPhase, ControlConfig, Core, Operator, Output};
use station::sim::lockstep::Lockstep;

const FULL: f64 = 5.0 / 60.0;
/// The control period: the robot must be told to stop within one.
const PERIOD_S: f64 = 0.1;

fn harness(profile: Profile, at_m: f64) -> Lockstep {
    let core = Core::new(ControlConfig::default(), Params::default(), profile.clone());
    let mut plant = Plant::new(Params::default(), TetherParams::default(), profile);
    plant.place_at(at_m);
    Lockstep::new(core, Firmware::with_plant(FirmwareConfig::default(), plant))
}

/// Give the core an operator's command; panics if it refuses.
fn operate(h: &mut Lockstep, op: Operator) {
    let now = h.now.as_secs_f64();
    let (verdict, outs) = h.core.operate(now, op.clone());
    verdict.unwrap_or_else(|r| panic!("{op:?} refused: {}", r.reason));
    h.carry_out(outs);
}

fn raised(h: &Lockstep, kind: AlarmKind) -> Option<f64> {
    h.log.iter().find_map(|(t, o)| match o {
        Output::Alarm(a) if a.kind == kind && a.phase == AlarmPhase::Raised => Some(*t),
        _ => None,
    })
}

fn commands_since(h: &Lockstep, from_s: f64) -> Vec<(f64, Command)> {
    h.log
        .iter()
        .filter_map(|(t, o)| match o {
            Output::Robot(c) if *t >= from_s => Some((*t, *c)),
            _ => None,
        })
        .collect()
}

/// Drive by hand until `kind` is raised; the robot must be told to stop within one control
/// period of it, and stand still soon after.
fn driving_by_hand_is_stopped_by(mut h: Lockstep, kind: AlarmKind, limit_s: f64) {
    let start_m = h.fw.plant.position_m;
    operate(&mut h, Operator::Drive { velocity_m_s: FULL, hold: None });
    let hit = h.run_until(limit_s, |h| raised(h, kind).is_some());
    let all: Vec<_> = h
        .log
        .iter()
        .filter_map(|(t, o)| match o {
            Output::Alarm(a) if a.phase == AlarmPhase::Raised => Some(format!("{t:.1}s {}", a.kind.name())),
            _ => None,
        })
        .collect();
    assert!(hit, "no {} alarm within {limit_s} s; alarms {all:?}", kind.name());
    let at = raised(&h, kind).unwrap();
    assert!(h.fw.plant.position_m > start_m + 1.0, "the robot was driving by hand before the alarm");
    let stop = commands_since(&h, at)
        .into_iter()
        .find(|(_, c)| *c == Command::Stop)
        .map(|(t, _)| t)
        .unwrap_or_else(|| panic!("no Stop after the {} alarm at {at:.2} s", kind.name()));
    eprintln!("{}: raised at {at:.2} s, Stop sent at {stop:.2} s", kind.name());
    assert!(stop - at <= PERIOD_S, "Stop {:.3} s after the alarm", stop - at);
    h.run_until(15.0, |_| false);
    assert_eq!(h.fw.plant.velocity_m_s, 0.0, "the robot stands");
    // The operator's speed is forgotten: clearing the alarm does not drive it again.
    operate(&mut h, Operator::ClearAlarm(kind, "checked".into()));
    h.run_until(5.0, |_| false);
    assert_eq!(h.fw.plant.velocity_m_s, 0.0, "motion never resumes by itself");
}

#[test]
fn a_snag_stops_a_robot_driven_by_hand_within_one_control_period() {
    let mut h = harness(Profile::level(), 200.0);
    h.fw.plant.faults.snag = Some((205.0, 6000.0));
    driving_by_hand_is_stopped_by(h, AlarmKind::Snag, 600.0);
}

#[test]
fn slip_stops_a_robot_driven_by_hand_within_one_control_period() {
    let mut h = harness(Profile::level(), 200.0);
    h.fw.plant.faults.slippery = Some((203.0, 260.0, 0.03));
    driving_by_hand_is_stopped_by(h, AlarmKind::Slip, 600.0);
}

#[test]
fn low_margin_stops_a_robot_driven_by_hand_within_one_control_period() {
    // On the climb the tether's weight eats the margin; the core slows, then stops the robot.
    let h = harness(Profile::climb(), 1200.0);
    driving_by_hand_is_stopped_by(h, AlarmKind::LowMargin, 20_000.0);
}

#[test]
fn an_emergency_stop_while_driving_by_hand_is_one_command_and_its_clear_clears_only_it() {
    let mut h = harness(Profile::level(), 50.0);
    operate(&mut h, Operator::Drive { velocity_m_s: FULL, hold: None });
    h.run_until(5.0, |_| false);
    assert!(h.fw.plant.velocity_m_s > 0.05, "driving");
    let t0 = h.now.as_secs_f64();
    operate(&mut h, Operator::EmergencyStop);
    h.run_until(10.0, |_| false);
    let sent = commands_since(&h, t0);
    let estops = sent.iter().filter(|(_, c)| *c == Command::EmergencyStop).count();
    assert_eq!(estops, 1, "exactly one EmergencyStop reached the robot: {sent:?}");
    assert!(h.acks.iter().any(|a| a.status == protocol::AckStatus::Done));
    assert_eq!(h.fw.plant.velocity_m_s, 0.0);
    assert_eq!(h.fw.failsafes(), Failsafes::EMERGENCY_STOP);
    let snap = h.core.snapshot();
    let kinds: Vec<_> = snap.alarms.iter().map(|(k, _, _)| *k).collect();
    assert_eq!(kinds, [AlarmKind::EmergencyStop], "the robot's latch is the e-stop's, no second alarm");

    // Driving is refused while it holds, and nothing is sent.
    let (verdict, outs) =
        h.core.operate(h.now.as_secs_f64(), Operator::Drive { velocity_m_s: FULL, hold: None });
    let r = verdict.expect_err("refused while the e-stop holds");
    assert_eq!(r.code, "alarm_active");
    assert!(!outs.iter().any(|o| matches!(o, Output::Robot(Command::Drive { .. }))));

    // The clear sends ClearFailsafe for the failsafe the alarm names, not every bit.
    let t1 = h.now.as_secs_f64();
    operate(&mut h, Operator::ClearAlarm(AlarmKind::EmergencyStop, "area checked".into()));
    h.run_until(1.0, |_| false);
    let clears: Vec<_> = commands_since(&h, t1)
        .into_iter()
        .filter_map(|(_, c)| match c {
            Command::ClearFailsafe { failsafes } => Some(failsafes),
            _ => None,
        })
        .collect();
    assert_eq!(clears, [Failsafes::EMERGENCY_STOP]);
    assert!(h.fw.failsafes().is_empty());
    operate(&mut h, Operator::Drive { velocity_m_s: FULL, hold: None });
    h.run_until(5.0, |_| false);
    assert!(h.fw.plant.velocity_m_s > 0.05, "driving again after the operator's clear and drive");
}

#[test]
fn an_alarm_for_a_robot_failsafe_is_not_cleared_while_the_link_is_down_and_motion_waits_for_the_robots_clear()
{
    let mut h = harness(Profile::level(), 50.0);
    operate(&mut h, Operator::EmergencyStop);
    h.run_until(2.0, |_| false);
    assert_eq!(h.fw.failsafes(), Failsafes::EMERGENCY_STOP);
    h.set_link(false);
    h.run_until(1.0, |_| false);
    // The robot cannot be told: the station's alarm stays, naming why, and nothing is sent.
    let now = h.now.as_secs_f64();
    let (verdict, outs) =
        h.core.operate(now, Operator::ClearAlarm(AlarmKind::EmergencyStop, "checked".into()));
    let r = verdict.expect_err("an e-stop's alarm is not cleared while the robot cannot be told");
    assert_eq!(r.code, "link_down");
    assert!(r.reason.contains("emergency_stop") && r.reason.contains("link is up"), "{}", r.reason);
    assert!(outs.iter().all(|o| !matches!(o, Output::Robot(_))), "{outs:?}");
    let kinds: Vec<_> = h.core.snapshot().alarms.iter().map(|(k, _, _)| *k).collect();
    assert!(kinds.contains(&AlarmKind::EmergencyStop), "{kinds:?}");

    h.set_link(true);
    h.run_until(2.0, |_| false);
    assert!(h.fw.failsafes().contains(Failsafes::EMERGENCY_STOP), "the robot still holds it");
    let now = h.now.as_secs_f64();
    let (verdict, _) = h.core.operate(now, Operator::Drive { velocity_m_s: FULL, hold: None });
    let r = verdict.expect_err("no motion while the e-stop holds");
    assert_eq!(r.code, "alarm_active");
    assert!(r.reason.contains("POST /api/v1/alarms/"), "the refusal says how to clear: {}", r.reason);
    for kind in [AlarmKind::LinkLoss, AlarmKind::EmergencyStop] {
        if h.core.snapshot().alarms.iter().any(|(k, _, _)| *k == kind) {
            operate(&mut h, Operator::ClearAlarm(kind, "checked".into()));
        }
    }
    h.run_until(1.0, |_| false);
    assert!(h.fw.failsafes().is_empty(), "cleared on the robot: {:?}", h.fw.failsafes());
    operate(&mut h, Operator::Drive { velocity_m_s: FULL, hold: None });
    h.run_until(5.0, |_| false);
    assert!(h.fw.plant.velocity_m_s > 0.05, "driving once the robot's failsafe is cleared");
}

#[test]
fn a_reconnect_restores_the_operators_preload_arm_and_jet_but_never_motion() {
    let mut h = harness(Profile::level(), 50.0);
    let preload = PreloadTarget::CompressionM(0.045);
    operate(&mut h, Operator::Preload { frame: WheelFrame::Front, target: preload });
    operate(&mut h, Operator::Arm { rpm: 20.0 });
    operate(&mut h, Operator::Jet { on: true, pressure_pa: 1.0e7 });
    operate(&mut h, Operator::Drive { velocity_m_s: FULL, hold: None });
    h.run_until(5.0, |_| false);
    assert_eq!(h.fw.plant.arm_rpm, 20.0);
    // A cut long enough for the robot's own link-loss failsafe.
    h.set_link(false);
    h.run_until(3.0, |_| false);
    assert!(h.fw.failsafes().contains(Failsafes::LINK_LOSS));
    // The robot is told to forget the front preload; the reconnect sends it again.
    h.fw.plant.preload_goal[0] = PreloadGoal::Compression(0.031_219);
    let t0 = h.now.as_secs_f64();
    h.set_link(true);
    h.run_until(2.0, |_| false);
    let after: Vec<_> = commands_since(&h, t0).into_iter().map(|(_, c)| c).collect();
    assert!(
        after.contains(&Command::SetPreload { frame: WheelFrame::Front, target: preload }),
        "the operator's preload sent again: {after:?}"
    );
    assert_eq!(h.fw.plant.preload_goal[0], PreloadGoal::Compression(f64::from(0.045f32)));
    assert!(!after.iter().any(|c| matches!(c, Command::Drive { .. })), "no motion: {after:?}");
    assert!(!after.iter().any(|c| matches!(c, Command::SetArm { rpm } if *rpm > 0.0)), "arm held back");
    let notice = h.log.iter().rev().find_map(|(_, o)| match o {
        Output::Notice { kind: "state_restored", text } => Some(text.clone()),
        _ => None,
    });
    let notice = notice.expect("the restore is recorded");
    assert!(notice.contains("45.0 mm") && notice.contains("arm 20 rpm"), "{notice}");

    // The operator clears the link loss: arm and jet come back, the robot stays put.
    let t1 = h.now.as_secs_f64();
    operate(&mut h, Operator::ClearAlarm(AlarmKind::LinkLoss, "link back".into()));
    h.run_until(3.0, |_| false);
    let after: Vec<_> = commands_since(&h, t1).into_iter().map(|(_, c)| c).collect();
    assert_eq!(after.first(), Some(&Command::ClearFailsafe { failsafes: Failsafes::LINK_LOSS }), "{after:?}");
    assert!(h.fw.failsafes().is_empty());
    assert_eq!(h.fw.plant.arm_rpm, 20.0, "arm restored");
    assert_eq!(h.fw.plant.jet_pressure_pa, 1.0e7, "jet restored");
    assert_eq!(h.fw.plant.velocity_m_s, 0.0, "motion never resumes by itself");
}

#[test]
fn the_winch_cannot_be_locked_under_a_moving_robot_and_a_winch_fault_clear_resets_the_drive() {
    use station::control::{WinchMode, WinchReading};
    let mut h = harness(Profile::level(), 50.0);
    operate(&mut h, Operator::Drive { velocity_m_s: FULL, hold: None });
    h.run_until(5.0, |_| false);
    let (verdict, outs) =
        h.core.operate(h.now.as_secs_f64(), Operator::Winch { mode: WinchMode::Lock, hold: None });
    assert_eq!(verdict.expect_err("refused while moving").code, "robot_moving");
    assert!(!outs.iter().any(|o| matches!(o, Output::Winch(_))), "the winch is not touched: {outs:?}");
    operate(&mut h, Operator::Stop);
    h.run_until(10.0, |h| h.fw.plant.velocity_m_s == 0.0);
    h.run_until(1.0, |_| false);
    operate(&mut h, Operator::Winch { mode: WinchMode::Lock, hold: None });

    // A latched drive fault raises winch_fault; clearing it resets the drive's faults.
    let faulty = WinchReading { faults: robot_stub::winch::fault::WATCHDOG, ..h.winch_reading() };
    h.feed(station::control::Input::Winch(faulty));
    assert!(raised(&h, AlarmKind::WinchFault).is_some());
    let (verdict, outs) = h
        .core
        .operate(h.now.as_secs_f64(), Operator::ClearAlarm(AlarmKind::WinchFault, "drive checked".into()));
    verdict.unwrap();
    assert!(outs.contains(&Output::WinchResetFaults), "{outs:?}");
}

#[test]
fn reversing_by_hand_stops_at_the_entrance_and_is_refused_there() {
    let mut h = harness(Profile::level(), 3.0);
    h.run_until(1.0, |_| false);
    operate(&mut h, Operator::Drive { velocity_m_s: -FULL, hold: None });
    let stopped = h.run_until(120.0, |h| {
        h.log.iter().any(|(_, o)| matches!(o, Output::Notice { kind: "entrance_reached", .. }))
    });
    assert!(stopped, "the core stopped the reversing robot at the entrance");
    h.run_until(10.0, |_| false);
    assert_eq!(h.fw.plant.velocity_m_s, 0.0);
    let x = h.fw.plant.position_m;
    assert!(x > 0.2 && x <= 0.55, "stands at {x:.2} m, inside the pipe");
    let (verdict, outs) =
        h.core.operate(h.now.as_secs_f64(), Operator::Drive { velocity_m_s: -FULL, hold: None });
    assert_eq!(verdict.expect_err("refused at the entrance").code, "at_entrance");
    assert!(!outs.iter().any(|o| matches!(o, Output::Robot(Command::Drive { .. }))));
    operate(&mut h, Operator::Drive { velocity_m_s: FULL, hold: None });
}

/// Found trying the console: with `link_loss` latched and holding the robot, a new run was
/// accepted, and clearing the alarms then drove the robot off with no resume.
#[test]
fn a_new_run_is_refused_while_an_alarm_holds_the_robot_and_a_clear_never_starts_it() {
    use station::control::mission::Step;
    let mut h = harness(Profile::level(), 50.0);
    h.set_link(false);
    h.run_until(3.0, |_| false);
    assert!(h.fw.failsafes().contains(Failsafes::LINK_LOSS));
    h.set_link(true);
    h.run_until(2.0, |_| false);
    assert_eq!(h.core.snapshot().blocking, Some(AlarmKind::LinkLoss), "the link loss holds the robot");
    let (verdict, outs) =
        h.core.operate(h.now.as_secs_f64(), Operator::StartMission(vec![Step::Return { speed_m_s: FULL }]));
    let r = verdict.expect_err("a run is refused while the alarm holds");
    assert_eq!(r.code, "alarm_active", "{}", r.reason);
    assert!(h.core.snapshot().mission.is_none(), "no run started");
    assert!(!outs.iter().any(|o| matches!(o, Output::Robot(Command::Drive { .. }))));
    // Clearing it sends the robot's clear and nothing that moves it.
    let t0 = h.now.as_secs_f64();
    operate(&mut h, Operator::ClearAlarm(AlarmKind::LinkLoss, "tether checked".into()));
    h.run_until(5.0, |_| false);
    let sent = commands_since(&h, t0);
    assert!(!sent.iter().any(|(_, c)| matches!(c, Command::Drive { .. })), "{sent:?}");
    assert_eq!(h.fw.plant.velocity_m_s, 0.0, "the robot stands");
    // Now a run may start.
    operate(&mut h, Operator::StartMission(vec![Step::Return { speed_m_s: FULL }]));
    h.run_until(5.0, |_| false);
    assert!(h.fw.plant.velocity_m_s < -0.05, "returning once asked");
}

/// Found trying the console: reeling in by hand (manual −2 m/min) under a robot driving
/// forward was accepted and over-tensioned the tether to 3.7 kN; with no winch drive at all,
/// a winch mode was answered "done".
#[test]
fn a_fixed_winch_speed_under_a_moving_robot_is_refused_and_without_a_drive_every_mode_is() {
    use station::control::{Input, WinchMode};
    let mut h = harness(Profile::level(), 50.0);
    operate(&mut h, Operator::Drive { velocity_m_s: FULL, hold: None });
    h.run_until(3.0, |_| false);
    for mode in [WinchMode::Manual(-2.0 / 60.0), WinchMode::Manual(0.1), WinchMode::Lock] {
        let (verdict, _) = h.core.operate(h.now.as_secs_f64(), Operator::Winch { mode, hold: None });
        assert_eq!(verdict.expect_err("refused under a moving robot").code, "robot_moving", "{mode:?}");
    }
    assert_eq!(h.core.snapshot().winch_mode, WinchMode::Auto, "the winch still follows");
    operate(&mut h, Operator::Stop);
    h.run_until(5.0, |h| h.fw.plant.velocity_m_s == 0.0);
    h.run_until(1.0, |_| false);
    operate(&mut h, Operator::Winch { mode: WinchMode::Manual(0.1), hold: None });

    let mut core = Core::new(ControlConfig::default(), Params::default(), Profile::level());
    core.step(0.0, Input::LinkUp);
    for mode in [WinchMode::Auto, WinchMode::Tension, WinchMode::Lock] {
        let (verdict, _) = core.operate(0.1, Operator::Winch { mode, hold: None });
        assert_eq!(verdict.expect_err("no drive to command").code, "no_winch", "{mode:?}");
    }
}

/// Issue 11, finding 10: a robot that restarted mid-run went unnoticed (odometry 8.26 m → 0,
/// no alarm beyond the link loss); after the clears the mission drove on 28 m with its
/// chainage wrong.
#[test]
fn a_robot_restart_is_an_alarm_the_chainage_is_carried_over_and_motion_waits_for_the_operator() {
    let mut h = harness(Profile::level(), 50.0);
    h.fw.plant.odometry_m = 50.0;
    operate(&mut h, Operator::Drive { velocity_m_s: FULL, hold: None });
    h.run_until(20.0, |_| false);
    operate(&mut h, Operator::Stop);
    h.run_until(5.0, |h| h.fw.plant.velocity_m_s == 0.0);
    h.run_until(1.0, |_| false);
    let before = h.core.snapshot().traction.unwrap().chainage_m;
    assert!(before > 51.0, "{before}");
    // The robot reboots where it stands: a new firmware, its odometry from 0.
    h.set_link(false);
    let mut plant = h.fw.plant.clone();
    plant.odometry_m = 0.0;
    h.fw = Firmware::with_plant(FirmwareConfig::default(), plant);
    h.set_link(true);
    h.run_until(2.0, |_| false);
    let snap = h.core.snapshot();
    let restart = snap.alarms.iter().find(|(k, _, _)| *k == AlarmKind::RobotRestart);
    let (_, _, why) = restart.expect("robot_restart raised");
    eprintln!("{why}");
    assert!(why.contains("chainage carried over"), "{why}");
    let after = snap.traction.unwrap().chainage_m;
    assert!((after - before).abs() < 0.05, "chainage carried over: {before:.2} → {after:.2}");
    // Motion waits for the operator's confirmation.
    let (verdict, _) =
        h.core.operate(h.now.as_secs_f64(), Operator::Drive { velocity_m_s: FULL, hold: None });
    assert_eq!(verdict.expect_err("held").code, "alarm_active");
    for (k, _, _) in h.core.snapshot().alarms {
        operate(&mut h, Operator::ClearAlarm(k, "chainage checked against the payout".into()));
    }
    h.run_until(2.0, |_| false);
    operate(&mut h, Operator::Drive { velocity_m_s: FULL, hold: None });
    h.run_until(12.0, |_| false);
    let moved = h.core.snapshot().traction.unwrap().chainage_m;
    assert!(
        moved > after + 0.5 && moved < after + 2.0,
        "driving on from the carried-over chainage: {moved:.2}"
    );
}
