//! The same commands at the same simulated times give the same run at any speedup: the plant
//! integrates on a fixed 10 ms grid of simulated time, and every timer runs on the one clock.

mod common;

use common::Rig;
use protocol::*;
use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::server::Robot;
use std::time::Duration;

/// The commanded speed, m/s (4.8 m/min).
const SPEED_M_S: f32 = 0.08;

/// Drive from 0.5 s to 3.5 s of simulated time at 4.8 m/min, then stop; returns where the
/// robot came to rest, its failsafes, and how long it drove: from the drive's first
/// acknowledgement to the stop's, in simulated time as the rig saw them.
async fn scripted_run(speedup: f64) -> (f64, Failsafes, f64) {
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
    rig.command(1, Command::Drive { velocity_m_s: SPEED_M_S }).await;
    at(3.5).await;
    rig.command(2, Command::Stop).await;
    let v = rig
        .until_view(Duration::from_secs(30), "at rest after the stop", |v| {
            v.time_s > 4.0 && v.velocity_m_s == 0.0
        })
        .await;
    rig.stop.cancel();
    let acked = |id: u32| {
        let seen = rig.seen.lock().unwrap();
        seen.messages
            .iter()
            .find(|(_, m)| matches!(m, Uplink::Ack(a) if a.id == CommandId(id)))
            .map(|(t, _)| *t)
            .unwrap_or_else(|| panic!("no acknowledgement of command {id}"))
    };
    (v.position_m, v.failsafes, acked(2) - acked(1))
}

#[tokio::test]
async fn the_physics_is_the_same_at_speedup_1_and_100() {
    let (slow, f1, drove1) = scripted_run(1.0).await;
    let (fast, f100, drove100) = scripted_run(100.0).await;
    eprintln!(
        "rest at {slow:.4} m at 1x ({drove1:.3} s driven), {fast:.4} m at 100x ({drove100:.3} s driven)"
    );
    assert!(f1.is_empty() && f100.is_empty(), "no failsafe at either speed: {f1:?} {f100:?}");
    assert!(slow > 0.15, "the robot moved: {slow}");
    // At 100× a command lands later in simulated time the longer the test's task waits for
    // the CPU (1 ms of wall is 0.1 s): the drive's length is as the commands were taken, and
    // the physics is the same if the same drive ends at the same place. What is left: the
    // plant applies a command from its last step, up to one tick before the acknowledgement
    // (a tick at 100× is at least 1 ms of wall, 0.1 s), for each of the two commands: at
    // this speed, up to 8 mm either way (seen: under 1 mm beside two CPU burners).
    let v = f64::from(SPEED_M_S);
    let (rest1, rest100) = (slow - v * drove1, fast - v * drove100);
    assert!(
        (rest1 - rest100).abs() < 0.01,
        "rest at {slow:.4} m at 1× after {drove1:.3} s, {fast:.4} m at 100× after {drove100:.3} s: \
         {rest1:.4} against {rest100:.4} m beyond the drive's length"
    );
    // And the drive was the one scripted, near enough (3 s).
    assert!((drove100 - 3.0).abs() < 0.5, "{drove100}");
}
