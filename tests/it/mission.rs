//! Missions in the lockstep harness: the station's control core against the robot-stub plant,
//! no I/O, no wall clock.

use protocol::Failsafes;
use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::model::Params;
use robot_stub::plant::{Plant, TetherParams};
use robot_stub::profile::Profile;
use station::control::mission::{State, Step};
use station::control::{AlarmPhase, ControlConfig, Core, Input, Operator, Output};
use station::lockstep::Lockstep;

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
