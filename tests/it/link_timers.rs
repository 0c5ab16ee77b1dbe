//! The link's timers on tokio's paused clock: heartbeat period, link timeout, command resends
//! and reconnect backoff, each measured to the millisecond with no wall-time window. The
//! robot is a fake (named so): an in-test peer built from the protocol crate's codec that
//! answers the handshake, logs every frame with its time, and sends only what it is told to.

use futures::future::BoxFuture;
use futures::{SinkExt, StreamExt};
use protocol::codec::RobotCodec;
use protocol::transport::BoxedStream;
use protocol::*;
use robot_stub::clock::Clock;
use station::commands::{ACK_TIMEOUT_S, CommandResult, MAX_TRIES};
use station::link::{
    self, BACKOFF_MAX, BACKOFF_MIN, Connector, HEARTBEAT, LINK_TIMEOUT, LinkConfig, LinkState,
};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::watch;
use tokio_util::codec::Framed;
use tokio_util::sync::CancellationToken;

/// What the fake robot saw: every downlink message with the clock time (s) it arrived.
type Log = Arc<Mutex<Vec<(f64, Downlink)>>>;

/// Connects to a fresh fake robot each time, or fails while `refuse` is set; logs the times
/// of the attempts.
struct FakeRobots {
    clock: Clock,
    log: Log,
    /// The fake sends its heartbeats while this is true.
    talking: watch::Receiver<bool>,
    refuse: bool,
    attempts: Arc<Mutex<Vec<f64>>>,
}

impl Connector for FakeRobots {
    fn connect(&self) -> BoxFuture<'_, std::io::Result<BoxedStream>> {
        Box::pin(async move {
            self.attempts.lock().unwrap().push(self.clock.now().as_secs_f64());
            if self.refuse {
                return Err(std::io::Error::other("no robot here"));
            }
            let (station_end, robot_end) = protocol::transport::memory_pair(4096);
            tokio::spawn(fake_robot(robot_end, self.clock, self.log.clone(), self.talking.clone()));
            Ok(Box::new(station_end) as BoxedStream)
        })
    }
    fn describe(&self) -> String {
        "memory (fake robot)".into()
    }
}

/// Answers `Hello`, sends a heartbeat every 200 ms while `talking`, answers no command.
async fn fake_robot(stream: tokio::io::DuplexStream, clock: Clock, log: Log, talking: watch::Receiver<bool>) {
    let mut f = Framed::new(stream, RobotCodec::new());
    let mut beat = tokio::time::interval(Duration::from_millis(200));
    loop {
        tokio::select! {
            _ = beat.tick() => {
                if *talking.borrow() {
                    let hb = RobotHeartbeat { robot_time: clock.now(), mode: Mode::Idle, failsafes: Failsafes::NONE };
                    if f.send(Uplink::Heartbeat(hb)).await.is_err() { return; }
                }
            }
            frame = f.next() => match frame {
                Some(Ok(Ok(env))) => {
                    log.lock().unwrap().push((clock.now().as_secs_f64(), env.msg.clone()));
                    if let Downlink::Hello(h) = env.msg
                        && f.send(Uplink::HelloAck(HelloAck::answer(&h))).await.is_err()
                    {
                        return;
                    }
                }
                Some(Ok(Err(_))) => {}
                _ => return,
            },
        }
    }
}

struct Harness {
    link: link::LinkHandle,
    log: Log,
    talking: watch::Sender<bool>,
    attempts: Arc<Mutex<Vec<f64>>>,
    clock: Clock,
    _stop: tokio_util::sync::DropGuard,
}

fn start(refuse: bool) -> Harness {
    let clock = Clock::wall();
    let log: Log = Default::default();
    let (talking, rx) = watch::channel(true);
    let attempts: Arc<Mutex<Vec<f64>>> = Default::default();
    let connector = FakeRobots { clock, log: log.clone(), talking: rx, refuse, attempts: attempts.clone() };
    let stop = CancellationToken::new();
    let (link, task) = link::start(Box::new(connector), LinkConfig::default(), clock, stop.clone());
    tokio::spawn(task);
    Harness { link, log, talking, attempts, clock, _stop: stop.drop_guard() }
}

async fn up(h: &Harness) {
    let mut s = h.link.status.clone();
    tokio::time::timeout(Duration::from_secs(5), s.wait_for(|s| s.state == LinkState::Up))
        .await
        .unwrap()
        .unwrap();
}

#[tokio::test(start_paused = true)]
async fn heartbeats_go_out_at_the_heartbeat_period() {
    let h = start(false);
    up(&h).await;
    tokio::time::sleep(Duration::from_secs(10)).await;
    let beats: Vec<f64> = h
        .log
        .lock()
        .unwrap()
        .iter()
        .filter(|(_, m)| matches!(m, Downlink::Heartbeat(_)))
        .map(|(t, _)| *t)
        .collect();
    let gaps: Vec<f64> = beats.windows(2).map(|w| w[1] - w[0]).collect();
    let period = HEARTBEAT.as_secs_f64();
    assert!(beats.len() >= 49, "{} heartbeats in 10 s", beats.len());
    assert!(gaps.iter().all(|g| (g - period).abs() < 0.002), "heartbeat gaps {gaps:?}");
}

#[tokio::test(start_paused = true)]
async fn the_link_is_down_one_link_timeout_after_the_robot_falls_silent() {
    let h = start(false);
    up(&h).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let last_rx = h.link.status.borrow().last_rx_s.unwrap();
    h.talking.send_replace(false);
    let mut s = h.link.status.clone();
    s.wait_for(|s| s.state != LinkState::Up).await.unwrap();
    let down_after = h.clock.now().as_secs_f64() - last_rx;
    let timeout = LINK_TIMEOUT.as_secs_f64();
    // Checked every 50 ms: down within one check after the timeout, never before it.
    assert!(
        down_after > timeout && down_after <= timeout + 0.06,
        "down {down_after:.3} s after the last frame"
    );
}

#[tokio::test(start_paused = true)]
async fn an_unanswered_command_is_resent_with_its_id_at_the_ack_timeout_then_fails() {
    let h = start(false);
    up(&h).await;
    let t0 = h.clock.now().as_secs_f64();
    let result = h.link.command(Command::SetArm { rpm: 20.0 }).await;
    let took = h.clock.now().as_secs_f64() - t0;
    assert_eq!(result, CommandResult::NoAnswer { tries: MAX_TRIES });
    let sent: Vec<(f64, CommandId)> = h
        .log
        .lock()
        .unwrap()
        .iter()
        .filter_map(|(t, m)| match m {
            Downlink::Command(c) => Some((*t, c.id)),
            _ => None,
        })
        .collect();
    assert_eq!(sent.len() as u32, MAX_TRIES, "{sent:?}");
    assert!(sent.iter().all(|(_, id)| *id == sent[0].1), "one id for every resend");
    let gaps: Vec<f64> = sent.windows(2).map(|w| w[1].0 - w[0].0).collect();
    assert!(
        gaps.iter().all(|g| *g >= ACK_TIMEOUT_S && *g <= ACK_TIMEOUT_S + 0.06),
        "resent every {ACK_TIMEOUT_S} s (checked every 50 ms): {gaps:?}"
    );
    let expected = ACK_TIMEOUT_S * f64::from(MAX_TRIES);
    assert!(took >= expected && took <= expected + 0.3, "ended after {took:.3} s");
}

#[tokio::test(start_paused = true)]
async fn reconnects_back_off_doubling_to_the_maximum() {
    let h = start(true);
    tokio::time::sleep(Duration::from_secs(12)).await;
    let at = h.attempts.lock().unwrap().clone();
    let gaps: Vec<f64> = at.windows(2).map(|w| w[1] - w[0]).collect();
    let (min, max) = (BACKOFF_MIN.as_secs_f64(), BACKOFF_MAX.as_secs_f64());
    let mut expected = Vec::new();
    let mut d = min;
    for _ in 0..gaps.len() {
        expected.push(d);
        d = (d * 2.0).min(max);
    }
    assert!(gaps.len() >= 8, "{} attempts in 12 s", at.len());
    for (g, e) in gaps.iter().zip(&expected) {
        assert!((g - e).abs() < 0.002, "backoff gaps {gaps:?}, expected {expected:?}");
    }
    assert_eq!(h.link.status.borrow().state, LinkState::Down);
}
