//! A minimal station for the robot-stub's I/O tests: the real protocol over an in-memory
//! link, handshake, heartbeats on the shared clock, and a record of what arrives.
#![allow(dead_code)]

use futures::{SinkExt, StreamExt};
use protocol::codec::StationCodec;
use protocol::*;
use robot_stub::clock::Clock;
use robot_stub::server::{self, Robot, RobotView};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{mpsc, watch};
use tokio_util::codec::Framed;
use tokio_util::sync::CancellationToken;

/// What the test station has received.
#[derive(Default)]
pub struct Seen {
    /// Every good message with the station-clock time it arrived (s).
    pub messages: Vec<(f64, Uplink)>,
    /// Frames dropped by the decoder, and why.
    pub errors: Vec<WireError>,
    /// Frames missing by sequence number.
    pub lost: u64,
    /// Bytes of good frames (as decoded, a lower bound of the line bytes).
    pub last_seq: Option<u32>,
}

/// A running robot and a test station talking to it.
pub struct Rig {
    pub clock: Clock,
    pub stop: CancellationToken,
    pub view: watch::Receiver<RobotView>,
    pub seen: Arc<Mutex<Seen>>,
    pub tx: mpsc::Sender<Downlink>,
}

impl Rig {
    /// Start `robot` at `speedup`, connect, handshake, and send heartbeats every 200 ms.
    pub async fn start(robot: Robot, speedup: f64) -> Rig {
        let clock = Clock::new(speedup);
        let stop = CancellationToken::new();
        let (links_tx, links_rx) = mpsc::channel(1);
        let (view_tx, view) = watch::channel(RobotView::default());
        tokio::spawn(server::run(robot, clock, links_rx, view_tx, stop.clone()));
        let (station_end, robot_end) = protocol::transport::memory_pair(64 * 1024);
        links_tx.send(Box::new(robot_end)).await.unwrap();
        // Keep the channel open for the whole test: a closed channel would stop the robot.
        std::mem::forget(links_tx);
        let framed = Framed::new(station_end, StationCodec::new());
        let (mut sink, mut stream) = framed.split();
        let seen = Arc::new(Mutex::new(Seen::default()));
        let (tx, mut rx) = mpsc::channel::<Downlink>(64);
        let s2 = seen.clone();
        tokio::spawn(async move {
            while let Some(item) = stream.next().await {
                let Ok(item) = item else { return };
                let now = clock.now().as_secs_f64();
                let mut seen = s2.lock().unwrap();
                match item {
                    Ok(env) => {
                        if let Some(last) = seen.last_seq {
                            seen.lost += u64::from(env.seq.0.wrapping_sub(last).wrapping_sub(1));
                        }
                        seen.last_seq = Some(env.seq.0);
                        seen.messages.push((now, env.msg));
                    }
                    Err(e) => seen.errors.push(e),
                }
            }
        });
        tokio::spawn(async move {
            while let Some(m) = rx.recv().await {
                if sink.send(m).await.is_err() {
                    return;
                }
            }
        });
        tx.send(Downlink::Hello(Hello::ours())).await.unwrap();
        let hb = tx.clone();
        let hb_stop = stop.clone();
        tokio::spawn(async move {
            let mut i = clock.interval(Duration::from_millis(200));
            while !hb_stop.is_cancelled() {
                i.tick().await;
                if hb.send(Downlink::Heartbeat(StationHeartbeat { station_time: clock.now() })).await.is_err()
                {
                    return;
                }
            }
        });
        Rig { clock, stop, view, seen, tx }
    }

    /// Wait (wall `limit`) until `cond` holds on what was seen.
    pub async fn until_seen(&self, limit: Duration, what: &str, cond: impl Fn(&Seen) -> bool) {
        tokio::time::timeout(limit, async {
            loop {
                if cond(&self.seen.lock().unwrap()) {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        })
        .await
        .unwrap_or_else(|_| panic!("not {what} within {limit:?}"))
    }

    /// Wait (wall `limit`) until the robot's view satisfies `cond`.
    pub async fn until_view(
        &mut self,
        limit: Duration,
        what: &str,
        cond: impl Fn(&RobotView) -> bool,
    ) -> RobotView {
        tokio::time::timeout(limit, async {
            loop {
                let v = *self.view.borrow_and_update();
                if cond(&v) {
                    return v;
                }
                self.view.changed().await.expect("robot running");
            }
        })
        .await
        .unwrap_or_else(|_| panic!("not {what} within {limit:?}; last {:?}", *self.view.borrow()))
    }

    /// Send a command.
    pub async fn command(&self, id: u32, command: Command) {
        self.tx.send(Downlink::Command(CommandFrame { id: CommandId(id), command })).await.unwrap();
    }

    /// Messages matching `f`, with their arrival times.
    pub fn count(&self, f: impl Fn(&Uplink) -> bool) -> usize {
        self.seen.lock().unwrap().messages.iter().filter(|(_, m)| f(m)).count()
    }
}
