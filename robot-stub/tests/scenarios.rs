//! The plant and firmware in lockstep on the shipped profiles: no I/O, no wall clock. A
//! minimal stand-in for the station sends heartbeats and commands on the simulated clock.

use protocol::*;
use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::model::Params;
use robot_stub::plant::{Plant, TetherParams};
use robot_stub::profile::Profile;
use robot_stub::winch::WinchDrive;

/// 10 ms ticks, heartbeats every 200 ms, commands with fresh ids.
struct World {
    fw: Firmware,
    winch: WinchDrive,
    now: Micros,
    next_id: u32,
    out: Vec<Uplink>,
}

impl World {
    fn new(profile: Profile, at_m: f64) -> World {
        let mut plant = Plant::new(Params::default(), TetherParams::default(), profile);
        plant.place_at(at_m);
        let mut fw = Firmware::with_plant(FirmwareConfig::default(), plant);
        let mut out = Vec::new();
        fw.on_frame(Micros(0), Envelope { seq: Seq(0), msg: Downlink::Hello(Hello::ours()) }, &mut out);
        World { fw, winch: WinchDrive::new(), now: Micros(0), next_id: 1, out }
    }
    fn command(&mut self, c: Command) -> AckStatus {
        let id = CommandId(self.next_id);
        self.next_id += 1;
        let mut out = Vec::new();
        self.fw.on_frame(
            self.now,
            Envelope { seq: Seq(id.0), msg: Downlink::Command(CommandFrame { id, command: c }) },
            &mut out,
        );
        out.iter()
            .find_map(|m| match m {
                Uplink::Ack(a) if a.id == id => Some(a.status),
                _ => None,
            })
            .expect("an ack")
    }
    fn tick(&mut self) {
        self.now = Micros(self.now.0 + 10_000);
        if self.now.0.is_multiple_of(200_000) {
            self.fw.on_frame(
                self.now,
                Envelope {
                    seq: Seq(0),
                    msg: Downlink::Heartbeat(StationHeartbeat { station_time: self.now }),
                },
                &mut self.out,
            );
        }
        self.winch.sync(&mut self.fw.plant, self.now.as_secs_f64());
        self.fw.on_tick(self.now, &mut self.out);
        self.out.clear();
    }
    fn x(&self) -> f64 {
        self.fw.plant.position_m
    }
}

const FULL_SPEED: f32 = 5.0 / 60.0;

#[test]
fn level_main_both_steps_passed_with_preload_and_the_bounce_shows() {
    let mut w = World::new(Profile::level(), 470.0);
    // The narrowing at 500 m needs more preload than the reference 31 mm against ~500 m of
    // tether (Eq. 40); raise both frames to 56 mm before it.
    for f in [WheelFrame::Front, WheelFrame::Rear] {
        assert_eq!(
            w.command(Command::SetPreload { frame: f, target: PreloadTarget::CompressionM(0.056) }),
            AckStatus::Done
        );
    }
    for _ in 0..2000 {
        w.tick(); // 20 s for the sliders to move
    }
    assert_eq!(w.command(Command::Drive { velocity_m_s: FULL_SPEED }), AckStatus::Done);
    let mut pitch_before: f64 = 0.0;
    let mut pitch_after_first: f64 = 0.0;
    let mut crossed = [false; 2];
    while w.x() < 1010.0 {
        w.tick();
        let pitch = w.fw.plant.pitch_rad() - w.fw.plant.slope();
        let x = w.x();
        if x < 495.0 {
            pitch_before = pitch_before.max(pitch.abs());
        } else if x < 505.0 {
            pitch_after_first = pitch_after_first.max(pitch.abs());
        }
        crossed[0] |= w.fw.plant.frame_diameter_m(0) < 1.39;
        crossed[1] |= w.fw.plant.frame_diameter_m(1) < 1.39;
        assert!(
            w.fw.failsafes().is_empty(),
            "failsafe {:?} at {x:.1} m",
            w.fw.failsafes().names().collect::<Vec<_>>()
        );
        assert!(w.now.as_secs_f64() < 9000.0, "stuck at {x:.1} m (blocked at {:?})", w.fw.plant.blocked_at_m);
    }
    assert!(crossed[0] && crossed[1], "both frames went over the narrowing");
    assert!((w.fw.plant.frame_diameter_m(0) - 1.4).abs() < 1e-9, "and back over the widening at 1000 m");
    assert!(pitch_before < 1e-6, "no pitch before the step: {pitch_before}");
    assert!(pitch_after_first > 1e-4, "the step excites pitch: {pitch_after_first}");
}

#[test]
fn level_main_step_refused_without_preload() {
    // With the reference preload and 500 m of tether Eq. 40 fails: the robot stops there.
    let mut w = World::new(Profile::level(), 490.0);
    w.command(Command::Drive { velocity_m_s: FULL_SPEED });
    for _ in 0..60_000 {
        w.tick();
        if !w.fw.failsafes().is_empty() {
            break;
        }
    }
    let front_at = w.x() + Params::default().s1_s2(1.4).0;
    assert!((front_at - 500.0).abs() < 0.01, "front frame held at the step: {front_at}");
    assert_eq!(w.fw.plant.blocked_at_m, Some(500.0));
    assert!(w.fw.failsafes().contains(Failsafes::STALL), "stall failsafe latched");
    assert_eq!(w.fw.plant.velocity_m_s, 0.0);
}

#[test]
fn climbing_main_stalls_where_the_model_says_the_margin_reaches_zero() {
    let p = Params::default();
    let profile = Profile::climb();
    let predicted = p
        .profile_reach(&profile, 0.031_219, 0.0, robot_stub::plant::DEFAULT_BACK_TENSION_N, 1.0)
        .unwrap()
        .stall_chainage_m
        .expect("the model predicts a stall");
    let mut w = World::new(profile, predicted - 40.0);
    w.command(Command::Drive { velocity_m_s: FULL_SPEED });
    let mut max_x: f64 = 0.0;
    for _ in 0..200_000 {
        w.tick();
        max_x = max_x.max(w.x());
        if w.fw.failsafes().contains(Failsafes::STALL) {
            break;
        }
    }
    assert!(w.fw.failsafes().contains(Failsafes::STALL), "the robot stalled");
    // The tether is ~1300 m long here; the robot's centre of mass is where the model's
    // chainage refers to. Tolerance: 2 m (the winch's tension loop ripple, the speed loop).
    assert!((max_x - predicted).abs() < 2.0, "stalled at {max_x:.2} m, model says {predicted:.2} m");
    assert!(w.fw.plant.winch.payout_m > 1300.0);
}

#[test]
fn odometry_drifts_under_slip() {
    let mut w = World::new(Profile::level(), 490.0);
    w.command(Command::Drive { velocity_m_s: FULL_SPEED });
    for _ in 0..12_000 {
        w.tick();
    }
    // Held at the step, the wheels spin: odometry runs ahead of the true chainage.
    assert!(w.fw.plant.odometry_m > w.x() + 0.05, "odometry {} vs chainage {}", w.fw.plant.odometry_m, w.x());
}
