//! The winch over Modbus TCP with a real tokio-modbus client, following WINCH.md, while the
//! robot drives through the real protocol over an in-memory link.

use futures::{SinkExt, StreamExt};
use protocol::codec::StationCodec;
use protocol::*;
use robot_stub::clock::Clock;
use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::server::{self, RobotView};
use robot_stub::winch::{WinchDrive, fault, holding, input};
use std::time::Duration;
use tokio::sync::{mpsc, watch};
use tokio_modbus::prelude::*;
use tokio_util::codec::Framed;
use tokio_util::sync::CancellationToken;

struct Readings {
    payout_m: f64,
    line_speed_m_s: f64,
    tension_n: f64,
    faults: u16,
    mode: u16,
}

async fn read(ctx: &mut tokio_modbus::client::Context) -> Readings {
    let r = ctx.read_input_registers(0, input::COUNT).await.expect("transport").expect("no exception");
    let payout_mm = ((r[0] as u32) << 16 | r[1] as u32) as i32;
    Readings {
        payout_m: f64::from(payout_mm) * 1e-3,
        line_speed_m_s: f64::from(r[2] as i16) * 1e-4,
        tension_n: f64::from(r[3]),
        faults: r[4],
        mode: r[5],
    }
}

/// Wait on the robot's view until `cond`, at most `limit` of wall time.
async fn until(
    view: &mut watch::Receiver<RobotView>,
    limit: Duration,
    cond: impl Fn(&RobotView) -> bool,
) -> RobotView {
    tokio::time::timeout(limit, async {
        loop {
            let v = *view.borrow_and_update();
            if cond(&v) {
                return v;
            }
            view.changed().await.expect("robot running");
        }
    })
    .await
    .unwrap_or_else(|_| panic!("condition not met; last view {:?}", *view.borrow()))
}

/// A robot with its winch drive served on a loopback Modbus port, on a shared clock.
async fn drive(
    speedup: f64,
) -> (
    CancellationToken,
    Clock,
    std::net::SocketAddr,
    mpsc::Sender<protocol::transport::BoxedStream>,
    watch::Receiver<RobotView>,
) {
    let stop = CancellationToken::new();
    let clock = Clock::new(speedup);
    let winch = WinchDrive::new();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(winch.clone().serve(listener, stop.clone().cancelled_owned()));
    let (links_tx, links_rx) = mpsc::channel(1);
    let (view_tx, view) = watch::channel(RobotView::default());
    tokio::spawn(server::run(
        server::Robot { winch, ..server::Robot::new(Firmware::new(FirmwareConfig::default())) },
        clock,
        links_rx,
        view_tx,
        stop.clone(),
    ));
    (stop, clock, addr, links_tx, view)
}

#[tokio::test]
async fn payout_and_tension_follow_the_robot_over_modbus() {
    // 50× so a minute of driving takes about a second; the clock is shared by everything.
    let (stop, clock, modbus_addr, links_tx, mut view) = drive(50.0).await;

    // The station side of the tether, minimal: handshake, heartbeats, one drive command.
    let (station_end, robot_end) = protocol::transport::memory_pair(64 * 1024);
    links_tx.send(Box::new(robot_end)).await.unwrap();
    let mut link = Framed::new(station_end, StationCodec::new());
    link.send(Downlink::Hello(Hello::ours())).await.unwrap();
    loop {
        if let Some(Ok(Ok(Envelope { msg: Uplink::HelloAck(a), .. }))) = link.next().await {
            assert!(a.accepted);
            break;
        }
    }
    let (mut tx, mut rx) = link.split();
    tokio::spawn(async move { while rx.next().await.is_some() {} });
    tx.send(Downlink::Command(CommandFrame {
        id: CommandId(1),
        command: Command::Drive { velocity_m_s: 0.08 },
    }))
    .await
    .unwrap();
    let beat_stop = stop.clone();
    tokio::spawn(async move {
        let mut i = clock.interval(Duration::from_millis(200));
        while !beat_stop.is_cancelled() {
            i.tick().await;
            if tx.send(Downlink::Heartbeat(StationHeartbeat { station_time: clock.now() })).await.is_err() {
                return;
            }
        }
    });

    let mut ctx = tokio_modbus::client::tcp::connect(modbus_addr).await.unwrap();
    let r0 = read(&mut ctx).await;
    assert_eq!(r0.mode, 2, "power-up mode TENSION");

    // TENSION mode: the payout follows the robot and the load cell settles near 150 N.
    let v = until(&mut view, Duration::from_secs(10), |v| v.position_m > 3.0).await;
    let r = read(&mut ctx).await;
    assert!((r.payout_m - v.position_m).abs() < 0.5, "payout {} vs robot {}", r.payout_m, v.position_m);
    assert!(r.payout_m > r0.payout_m + 2.5);
    assert!(r.line_speed_m_s > 0.05, "paying out at {}", r.line_speed_m_s);
    assert!((r.tension_n - 150.0).abs() < 100.0, "tension {}", r.tension_n);

    // LOCK: the robot keeps pulling, the tether stretches, the tension climbs steeply.
    ctx.write_single_register(holding::MODE, 0).await.unwrap().unwrap();
    let locked_at = read(&mut ctx).await.tension_n;
    until(&mut view, Duration::from_secs(10), |v| v.tension_n > 1500.0).await;
    let r = read(&mut ctx).await;
    assert_eq!(r.mode, 0);
    assert!(r.tension_n > locked_at + 1000.0, "tension {} after locking at {}", r.tension_n, locked_at);

    // SPEED mode paying out faster than the robot: slack grows, tension falls to the drum's floor.
    ctx.write_multiple_registers(holding::MODE, &[1, 1500]).await.unwrap().unwrap();
    let v = until(&mut view, Duration::from_secs(20), |v| v.slack_m > 6.0).await;
    let r = read(&mut ctx).await;
    assert!(r.tension_n <= 60.0, "slack tether: tension {} (slack {:.1} m)", r.tension_n, v.slack_m);
    assert_ne!(r.faults & fault::SLACK, 0, "slack beyond 5 m is flagged");

    // A bad setpoint is refused with the exception WINCH.md names, and changes nothing.
    let e = ctx.write_single_register(holding::LINE_SPEED_SET, 5000).await.unwrap();
    assert_eq!(e, Err(ExceptionCode::IllegalDataValue));
    let e = ctx.write_multiple_registers(holding::MODE, &[2, 9999]).await.unwrap();
    assert_eq!(e, Err(ExceptionCode::IllegalDataValue));
    let h = ctx.read_holding_registers(0, holding::COUNT).await.unwrap().unwrap();
    assert_eq!(&h[..2], &[1, 1500], "nothing changed");
    let e = ctx.read_input_registers(6, 5).await.unwrap();
    assert_eq!(e, Err(ExceptionCode::IllegalDataAddress));

    // Fault reset clears the latched bits once the cause is gone.
    ctx.write_multiple_registers(holding::MODE, &[2]).await.unwrap().unwrap();
    until(&mut view, Duration::from_secs(30), |v| v.slack_m < 4.0).await;
    ctx.write_single_register(holding::COMMAND, 1).await.unwrap().unwrap();
    tokio::time::timeout(Duration::from_secs(5), async {
        while read(&mut ctx).await.faults & fault::SLACK != 0 {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await
    .expect("fault cleared");
    stop.cancel();
}

#[tokio::test]
async fn the_watchdog_locks_the_drive_when_the_master_goes_quiet() {
    let (stop, _clock, addr, _links_tx, mut view) = drive(20.0).await;
    let mut ctx = tokio_modbus::client::tcp::connect(addr).await.unwrap();
    ctx.write_single_register(holding::WATCHDOG, 1).await.unwrap().unwrap();
    let t0 = until(&mut view, Duration::from_secs(5), |v| v.time_s > 0.0).await.time_s;
    // Say nothing more: within 2 s of drive time (plus a tick) the drive locks.
    tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            let r = read(&mut ctx).await;
            if r.faults & fault::WATCHDOG != 0 {
                assert_eq!(r.mode, 0, "locked");
                return;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    })
    .await
    .expect("watchdog fault");
    let t1 = view.borrow().time_s;
    assert!(t1 - t0 >= 1.9 && t1 - t0 < 2.6, "locked after {:.2} s of drive time", t1 - t0);
    stop.cancel();
}
