//! The same commands at the same simulated times give the same run at any speedup: the plant
//! integrates on a fixed 10 ms grid of simulated time, and every timer runs on the one clock.

mod common;

use common::Rig;
use protocol::*;
use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::server::Robot;
use std::time::Duration;

/// Drive from 0.5 s to 3.5 s of simulated time at 4.8 m/min, then stop; returns where the
/// robot came to rest and the simulated time the link-loss watchdog saw no gap.
async fn scripted_run(speedup: f64) -> (f64, Failsafes) {
    let mut rig = Rig::start(Robot::new(Firmware::new(FirmwareConfig::default())), speedup).await;
    let at = |t: f64| {
        let clock = rig.clock;
        async move {
            let wait = t - clock.now().as_secs_f64();
            if wait > 0.0 {
                clock.sleep(Duration::from_secs_f64(wait)).await;
            }
        }
    };
    at(0.5).await;
    rig.command(1, Command::Drive { velocity_m_s: 0.08 }).await;
    at(3.5).await;
    rig.command(2, Command::Stop).await;
    let v = rig
        .until_view(Duration::from_secs(30), "at rest after the stop", |v| {
            v.time_s > 4.0 && v.velocity_m_s == 0.0
        })
        .await;
    rig.stop.cancel();
    (v.position_m, v.failsafes)
}

#[tokio::test]
async fn the_physics_is_the_same_at_speedup_1_and_100() {
    let (slow, f1) = scripted_run(1.0).await;
    let (fast, f100) = scripted_run(100.0).await;
    eprintln!("rest at {slow:.4} m at 1x, {fast:.4} m at 100x");
    assert!(f1.is_empty() && f100.is_empty(), "no failsafe at either speed: {f1:?} {f100:?}");
    assert!(slow > 0.15, "the robot moved: {slow}");
    // Command timing at 100× is quantised by the 1 ms timer: 0.1 s of simulated time at most,
    // 8 mm at this speed, twice.
    assert!((slow - fast).abs() < 0.02, "rest at {slow:.4} m at 1×, {fast:.4} m at 100×");
}
