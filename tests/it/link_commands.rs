//! The link's command lifecycle as WIRE.md states it, against a fake robot: the robot-stub
//! firmware behind a filter that loses the first `Done` of every command, and that answers
//! `SetPreload` as a slow preload move would (Accepted, InProgress every 5 s for 60 s, then
//! Done). The fake is in-test, built from the protocol crate's codec; the link runs in-process
//! on tokio's paused clock, so a minute of robot work takes no wall time.

use futures::future::BoxFuture;
use futures::{SinkExt, StreamExt};
use protocol::codec::RobotCodec;
use protocol::transport::BoxedStream;
use protocol::*;
use robot_stub::clock::Clock;
use robot_stub::firmware::{Firmware, FirmwareConfig, FirmwareCounters};
use station::commands::CommandResult;
use station::link::{self, Connector, LinkConfig, LinkState};
use std::collections::{HashMap, HashSet};
use std::sync::Mutex;
use std::time::Duration;
use tokio::sync::watch;
use tokio_util::codec::Framed;
use tokio_util::sync::CancellationToken;

/// Hands out one in-memory stream, then refuses.
struct OneStream(Mutex<Option<BoxedStream>>);

impl Connector for OneStream {
    fn connect(&self) -> BoxFuture<'_, std::io::Result<BoxedStream>> {
        let s = self.0.lock().unwrap().take();
        Box::pin(async move { s.ok_or_else(|| std::io::Error::other("no second stream")) })
    }
    fn describe(&self) -> String {
        "memory (fake robot)".into()
    }
}

/// What the fake robot did.
#[derive(Debug, Clone, Default)]
struct Seen {
    /// The firmware's counters (commands executed, duplicates recognised).
    counters: FirmwareCounters,
    /// `Done` acks the filter lost.
    lost: u64,
    /// Slow preloads started.
    slow_started: u64,
}

/// Serve the fake robot on `stream` until it closes.
async fn fake_robot(stream: tokio::io::DuplexStream, clock: Clock, seen: watch::Sender<Seen>) {
    let mut f = Framed::new(stream, RobotCodec::new());
    let mut fw = Firmware::new(FirmwareConfig::default());
    let mut lost_done: HashSet<CommandId> = HashSet::new();
    // Slow preload moves: id → (started, last InProgress, finished).
    let mut slow: HashMap<CommandId, (f64, f64, bool)> = HashMap::new();
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    let mut out = Vec::new();
    loop {
        tokio::select! {
            _ = tick.tick() => {
                let now = clock.now();
                fw.on_tick(now, &mut out);
                let t = now.as_secs_f64();
                for (id, (started, last, done)) in slow.iter_mut() {
                    if *done {
                        continue;
                    }
                    if t - *started >= 60.0 {
                        *done = true;
                        out.push(Uplink::Ack(Ack { id: *id, status: AckStatus::Done }));
                    } else if t - *last >= 5.0 {
                        *last = t;
                        out.push(Uplink::Ack(Ack { id: *id, status: AckStatus::InProgress }));
                    }
                }
            }
            frame = f.next() => match frame {
                None | Some(Err(_)) => return,
                Some(Ok(Err(_))) => continue,
                Some(Ok(Ok(env))) => {
                    let now = clock.now();
                    match env.msg {
                        Downlink::Command(CommandFrame { id, command: Command::SetPreload { .. } }) => {
                            let t = now.as_secs_f64();
                            let status = match slow.get(&id) {
                                None => {
                                    slow.insert(id, (t, t, false));
                                    seen.send_modify(|s| s.slow_started += 1);
                                    AckStatus::Accepted
                                }
                                Some((_, _, true)) => AckStatus::Done,
                                Some(_) => AckStatus::InProgress,
                            };
                            out.push(Uplink::Ack(Ack { id, status }));
                        }
                        _ => fw.on_frame(now, env, &mut out),
                    }
                }
            },
        }
        for m in out.drain(..) {
            if let Uplink::Ack(Ack { id, status: AckStatus::Done }) = m
                && lost_done.insert(id)
            {
                seen.send_modify(|s| s.lost += 1);
                continue;
            }
            if f.send(m).await.is_err() {
                return;
            }
        }
        seen.send_modify(|s| s.counters = fw.counters);
    }
}

/// A link to the fake robot, up.
async fn link_to_fake() -> (link::LinkHandle, watch::Receiver<Seen>, CancellationToken, Clock) {
    let clock = Clock::wall();
    let (station_end, robot_end) = protocol::transport::memory_pair(4096);
    let (seen_tx, seen) = watch::channel(Seen::default());
    tokio::spawn(fake_robot(robot_end, clock, seen_tx));
    let stop = CancellationToken::new();
    let connector = OneStream(Mutex::new(Some(Box::new(station_end))));
    let (handle, task) = link::start(Box::new(connector), LinkConfig::default(), clock, stop.clone());
    tokio::spawn(task);
    let mut status = handle.status.clone();
    tokio::time::timeout(Duration::from_secs(5), status.wait_for(|s| s.state == LinkState::Up))
        .await
        .expect("link up within 5 s")
        .unwrap();
    (handle, seen, stop, clock)
}

/// What a command's result must be.
type Expect = fn(&CommandResult) -> bool;

#[tokio::test(start_paused = true)]
async fn against_a_robot_that_loses_every_first_done_every_command_ends_with_its_true_result() {
    let (link, seen, stop, _) = link_to_fake().await;
    let full = 5.0 / 60.0;
    let cases: Vec<(Command, Expect)> = vec![
        (Command::Drive { velocity_m_s: full }, |r| *r == CommandResult::Done),
        (Command::SetArm { rpm: 50.0 }, |r| {
            matches!(r, CommandResult::Rejected { reason: Reject::OutOfRange { field: Field::ArmRpm, .. } })
        }),
        (Command::SetArm { rpm: 20.0 }, |r| *r == CommandResult::Done),
        (Command::GetParam { id: ParamId(1) }, |r| *r == CommandResult::Done),
        // A stop while moving: Accepted, then Done once standing (that Done is lost too).
        (Command::Stop, |r| *r == CommandResult::Done),
        (Command::EmergencyStop, |r| *r == CommandResult::Done),
        (Command::Drive { velocity_m_s: full }, |r| {
            matches!(r, CommandResult::Rejected { reason: Reject::FailsafeActive { .. } })
        }),
        (Command::ClearFailsafe { failsafes: Failsafes::EMERGENCY_STOP }, |r| *r == CommandResult::Done),
    ];
    let mut executed_before = seen.borrow().counters.executed;
    for (cmd, ok) in &cases {
        if *cmd == Command::Stop {
            // Let the robot get going, so the stop takes a while.
            tokio::time::sleep(Duration::from_secs(3)).await;
        }
        let result = link.command(*cmd).await;
        assert!(ok(&result), "{cmd:?} ended {result:?}");
        let executed = seen.borrow().counters.executed;
        let rejected = matches!(result, CommandResult::Rejected { .. });
        assert_eq!(executed - executed_before, u64::from(!rejected), "{cmd:?} executed once");
        executed_before = executed;
    }
    let s = seen.borrow().clone();
    let done = cases.len() as u64 - 2;
    assert_eq!(s.lost, done, "the fake lost the first Done of every command that was done");
    assert!(s.counters.duplicates >= done, "each recovered by a resend of its id: {s:?}");
    assert!(link.params.borrow().contains_key(&1), "the GetParam answer arrived");
    let st = link.status.borrow().clone();
    assert_eq!(st.commands.no_answer + st.commands.unfinished, 0, "{:?}", st.commands);
    assert!(st.commands.status_queries >= 1, "the stop's Done came back through a status query");
    stop.cancel();
}

#[tokio::test(start_paused = true)]
async fn a_command_in_progress_for_sixty_seconds_ends_done_not_failed() {
    let (link, seen, stop, clock) = link_to_fake().await;
    let t0 = clock.now().as_secs_f64();
    let result = link
        .command(Command::SetPreload { frame: WheelFrame::Front, target: PreloadTarget::CompressionM(0.05) })
        .await;
    let took = clock.now().as_secs_f64() - t0;
    assert_eq!(result, CommandResult::Done, "after {took:.1} s");
    assert!((60.0..70.0).contains(&took), "the robot worked on it for 60 s; it ended after {took:.1} s");
    assert_eq!(seen.borrow().slow_started, 1, "started once, whatever the resends");
    assert!(link.status.borrow().state == LinkState::Up, "the link stayed up throughout");
    stop.cancel();
}
