//! The dry run of the level 1500 m mission: long steps over steady stretches against the fine
//! 10 ms run, `cargo bench -p station --bench dry_run`. Target: under 1 s, and the duration
//! and least margin within 1 % of the fine run.

use robot_stub::model::Params;
use robot_stub::plant::TetherParams;
use robot_stub::profile::Profile;
use station::control::ControlConfig;
use station::control::mission::Step;
use station::sim::dryrun::{Stepping, dry_run};
use std::time::Instant;

fn main() {
    let full = 5.0 / 60.0;
    let steps = [
        Step::Advance { to_m: 5.0, speed_m_s: full },
        Step::Clean { from_m: 5.0, to_m: 1500.0, speed_m_s: full, arm_rpm: 20.0, jet_pa: 1.5e7 },
    ];
    let (params, cfg, tether) = (Params::default(), ControlConfig::default(), TetherParams::default());
    let profile = Profile::level();
    let mut walls = Vec::new();
    let mut fast = None;
    for _ in 0..5 {
        let t = Instant::now();
        let r = dry_run(&steps, &profile, &params, &cfg, &tether, Stepping::Fast);
        walls.push(t.elapsed().as_secs_f64());
        fast = Some(r);
    }
    let fast = fast.expect("ran");
    walls.sort_by(f64::total_cmp);
    let t = Instant::now();
    let fine = dry_run(&steps, &profile, &params, &cfg, &tether, Stepping::Fine);
    let fine_wall = t.elapsed().as_secs_f64();
    let rel = |a: f64, b: f64| 100.0 * (a - b) / b;
    println!(
        "dry run, level 1500 m: {:.3} s wall (median of 5; {:?}), {} long steps; fine run {fine_wall:.2} s",
        walls[2],
        walls.iter().map(|w| format!("{w:.3}")).collect::<Vec<_>>(),
        fast.long_steps
    );
    println!(
        "duration {:.1} s vs {:.1} s ({:+.3} %); least margin {:.1} N at {:.0} m vs {:.1} N at {:.0} m ({:+.3} %); \
         energy {:.3} kWh vs {:.3} kWh ({:+.3} %); lowest input {:.1} V vs {:.1} V",
        fast.duration_s,
        fine.duration_s,
        rel(fast.duration_s, fine.duration_s),
        fast.least_margin_n,
        fast.least_margin_at_m,
        fine.least_margin_n,
        fine.least_margin_at_m,
        rel(fast.least_margin_n, fine.least_margin_n),
        fast.energy_kwh,
        fine.energy_kwh,
        rel(fast.energy_kwh, fine.energy_kwh),
        fast.min_voltage_v,
        fine.min_voltage_v
    );
}
