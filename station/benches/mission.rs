//! A full 1500 m cleaning mission on the level main, station core and plant in lockstep:
//! `cargo bench -p station --bench mission`. Target: under 60 s of wall time.

use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::model::Params;
use robot_stub::profile::Profile;
use station::control::mission::{State, Step};
use station::control::{ControlConfig, Core, Input, Operator};
use station::sim::lockstep::Lockstep;
use std::time::Instant;

fn main() {
    let full = 5.0 / 60.0;
    let mut runs = Vec::new();
    for _ in 0..3 {
        let core = Core::new(ControlConfig::default(), Params::default(), Profile::level());
        let mut h = Lockstep::new(core, Firmware::new(FirmwareConfig::default()));
        let t = Instant::now();
        h.feed(Input::Operator(Operator::StartMission(vec![
            Step::Advance { to_m: 5.0, speed_m_s: full },
            Step::Clean { from_m: 5.0, to_m: 1500.0, speed_m_s: full, arm_rpm: 20.0, jet_pa: 1.5e7 },
        ])));
        h.run_until(30_000.0, |h| h.core.mission().is_some_and(|m| m.state != State::Running));
        let wall = t.elapsed().as_secs_f64();
        assert_eq!(h.core.mission().unwrap().state, State::Completed);
        runs.push((wall, h.now.as_secs_f64()));
    }
    runs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (wall, sim) = runs[1];
    println!(
        "1500 m level mission in lockstep: {sim:.0} s simulated in {wall:.2} s wall (median of 3; runs {:?})",
        runs.iter().map(|r| format!("{:.2}", r.0)).collect::<Vec<_>>()
    );
}
