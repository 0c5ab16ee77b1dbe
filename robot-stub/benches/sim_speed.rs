//! How fast the simulator runs: `cargo bench -p robot-stub --bench sim_speed`.
//!
//! 1. Lockstep: firmware and plant stepped with no clock and no I/O, the robot driving the
//!    level main at 5 m/min: simulated seconds per wall second.
//! 2. Served: the real server task at `--speedup 100` with a link attached (the test-side
//!    station sends heartbeats), 30 simulated minutes: the wall time it takes, and how far
//!    the plant's own time trails the clock at the end (zero means it kept up).

use protocol::*;
use robot_stub::clock::Clock;
use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::server::{self, Robot, RobotView};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};

fn lockstep() {
    let mut fw = Firmware::new(FirmwareConfig::default());
    fw.plant.drive(5.0 / 60.0);
    let mut out = Vec::new();
    let sim_s = 1800.0;
    let t = Instant::now();
    let mut now = Micros(0);
    while now.as_secs_f64() < sim_s {
        now = Micros(now.0 + 10_000);
        if now.0.is_multiple_of(200_000) {
            fw.on_frame(
                now,
                Envelope { seq: Seq(0), msg: Downlink::Heartbeat(StationHeartbeat { station_time: now }) },
                &mut out,
            );
        }
        fw.on_tick(now, &mut out);
        out.clear();
    }
    let wall = t.elapsed().as_secs_f64();
    println!(
        "lockstep: {sim_s:.0} s simulated in {wall:.3} s wall = {:.0}x real time (robot at {:.1} m)",
        sim_s / wall,
        fw.plant.position_m
    );
}

async fn served() {
    let clock = Clock::new(100.0);
    let stop = tokio_util::sync::CancellationToken::new();
    let (links_tx, links_rx) = mpsc::channel(1);
    let (view_tx, mut view) = watch::channel(RobotView::default());
    let mut fw = Firmware::new(FirmwareConfig::default());
    fw.plant.drive(5.0 / 60.0);
    tokio::spawn(server::run(Robot::new(fw), clock, links_rx, view_tx, stop.clone()));
    let (station, robot) = protocol::transport::memory_pair(64 * 1024);
    links_tx.send(Box::new(robot)).await.unwrap();
    let mut link = tokio_util::codec::Framed::new(station, protocol::codec::StationCodec::new());
    use futures::{SinkExt, StreamExt};
    link.send(Downlink::Hello(Hello::ours())).await.unwrap();
    let (mut tx, mut rx) = link.split();
    tokio::spawn(async move { while rx.next().await.is_some() {} });
    tokio::spawn(async move {
        let mut i = clock.interval(Duration::from_millis(200));
        loop {
            i.tick().await;
            if tx.send(Downlink::Heartbeat(StationHeartbeat { station_time: clock.now() })).await.is_err() {
                return;
            }
        }
    });
    let t = Instant::now();
    loop {
        view.changed().await.unwrap();
        if view.borrow().time_s >= 1800.0 {
            break;
        }
    }
    let wall = t.elapsed().as_secs_f64();
    let v = *view.borrow();
    let lag = clock.now().as_secs_f64() - v.time_s;
    println!(
        "served at --speedup 100: 30 simulated minutes in {wall:.1} s wall; plant trails the clock by {lag:.3} s; robot at {:.1} m, failsafes {:?}",
        v.position_m,
        v.failsafes.names().collect::<Vec<_>>()
    );
    stop.cancel();
}

fn main() {
    lockstep();
    tokio::runtime::Runtime::new().unwrap().block_on(served());
}
