use super::*;

fn ack(id: CommandId, status: AckStatus) -> Ack {
    Ack { id, status }
}

#[test]
fn a_command_ends_once_done_rejected_unanswered_or_lost() {
    let mut t = CommandTable::new(TableConfig { max_tries: 3, ..TableConfig::default() });
    let a = t.submit(0.0, Command::Stop, "a").0.id;
    let b = t.submit(0.0, Command::Stop, "b").0.id;
    let c = t.submit(0.0, Command::Stop, "c").0.id;
    let d = t.submit(0.0, Command::Stop, "d").0.id;
    // (Answers within 10 ms: a fast link, so the ack timeout stays at its floor.)
    assert_eq!(t.on_ack(0.01, &ack(a, AckStatus::Done)), Some(("a", CommandResult::Done)));
    assert_eq!(t.on_ack(0.02, &ack(a, AckStatus::Done)), None, "a late duplicate ack is ignored");
    assert!(matches!(
        t.on_ack(0.01, &ack(b, AckStatus::Rejected(Reject::Unavailable))),
        Some(("b", CommandResult::Rejected { .. }))
    ));
    // d is accepted and still running: not resent before its status query, finishes later.
    assert_eq!(t.on_ack(0.01, &ack(d, AckStatus::Accepted)), None);
    // c gets no answer: resent with its id at 0.25 and 0.5, failed at 0.75.
    let (r1, f1) = t.poll(0.25);
    assert_eq!(r1.iter().map(|f| f.id).collect::<Vec<_>>(), [c]);
    assert!(f1.is_empty());
    let (r2, _) = t.poll(0.5);
    assert_eq!(r2.len(), 1);
    let (r3, f3) = t.poll(0.75);
    assert!(r3.is_empty());
    assert_eq!(f3, [("c", CommandResult::NoAnswer { tries: 3 })]);
    assert_eq!(t.on_ack(1.0, &ack(d, AckStatus::Done)), Some(("d", CommandResult::Done)));
    let (e, _) = t.submit(2.0, Command::Stop, "e");
    assert!(e.id.0 > d.0, "ids keep increasing");
    assert_eq!(t.fail_all(), [("e", CommandResult::LinkLost)]);
    assert_eq!(t.in_flight(), 0);
    let s = t.stats();
    assert_eq!((s.submitted, s.done, s.rejected, s.no_answer, s.link_lost, s.resends), (5, 2, 1, 1, 1, 2));
}

/// Poll every 50 ms from `from` to `to` (as the link's watchdog does); the frames resent.
fn poll_until<T>(
    t: &mut CommandTable<T>,
    from: f64,
    to: f64,
) -> (Vec<CommandFrame>, Vec<(T, CommandResult)>) {
    let (mut resent, mut ended) = (Vec::new(), Vec::new());
    let mut now = from;
    while now <= to + 1e-9 {
        let (r, e) = t.poll(now);
        resent.extend(r);
        ended.extend(e);
        now += 0.05;
    }
    (resent, ended)
}

#[test]
fn an_accepted_command_that_never_finishes_fails_after_its_deadline() {
    let mut t = CommandTable::new(TableConfig::default());
    let a = t.submit(0.0, Command::Stop, ()).0.id;
    t.on_ack(0.1, &ack(a, AckStatus::Accepted));
    // Asked about once a second, never failed before the stop's deadline.
    let (queries, ended) = poll_until(&mut t, 0.15, 0.1 + FINISH_STOP_S - 0.1);
    assert!(ended.is_empty());
    assert!(queries.iter().all(|f| f.id == a));
    assert!((28..=30).contains(&queries.len()), "{} status queries", queries.len());
    // A repeated Accepted (the robot answering a query) does not extend it.
    t.on_ack(20.0, &ack(a, AckStatus::Accepted));
    let (_, ended) = poll_until(&mut t, 0.1 + FINISH_STOP_S - 0.05, 0.1 + FINISH_STOP_S + 0.1);
    assert!(matches!(ended[..], [((), CommandResult::Unfinished { .. })]), "{ended:?}");
    assert_eq!(t.stats().unfinished, 1);
}

#[test]
fn in_progress_extends_the_deadline_and_a_lost_done_is_recovered_by_a_status_query() {
    let mut t = CommandTable::new(TableConfig::default());
    let a = t.submit(0.0, Command::SetArm { rpm: 20.0 }, "a").0.id;
    t.on_ack(0.05, &ack(a, AckStatus::Accepted));
    // InProgress every 5 s for 60 s: six times the plain deadline, never failed.
    let mut now = 0.05;
    while now < 60.0 {
        let (_, ended) = poll_until(&mut t, now + 0.05, now + 5.0);
        assert!(ended.is_empty(), "ended at {now}: {ended:?}");
        now += 5.0;
        t.on_ack(now, &ack(a, AckStatus::InProgress));
    }
    // The robot's Done is lost; the next status query is answered with Done.
    let (queries, ended) = poll_until(&mut t, now + 0.05, now + STATUS_QUERY_S + 0.05);
    assert!(ended.is_empty());
    assert_eq!(queries.iter().map(|f| f.id).collect::<Vec<_>>(), [a]);
    assert_eq!(t.on_ack(now + 1.1, &ack(a, AckStatus::Done)), Some(("a", CommandResult::Done)));
}

/// Issue 11, finding 8: at 700 ms of latency each way every command ended "no answer"
/// (the ack timeout was a fixed 0.25 s against a 1.4 s round trip).
#[test]
fn the_ack_timeout_follows_a_slow_round_trip_within_its_bounds() {
    let mut t: CommandTable<()> = CommandTable::new(TableConfig::default());
    assert_eq!(t.ack_timeout_s(), ACK_TIMEOUT_S, "no sample yet: the floor");
    for _ in 0..20 {
        t.observe_rtt(0.002);
    }
    assert_eq!(t.ack_timeout_s(), ACK_TIMEOUT_S, "a fast link keeps the floor");
    for _ in 0..20 {
        t.observe_rtt(1.4);
    }
    let rto = t.ack_timeout_s();
    assert!(rto > 1.4 && rto <= ACK_TIMEOUT_MAX_S, "{rto}");
    // A command over that link is not resent before its ack can be back, and ends done.
    let a = t.submit(0.0, Command::SetArm { rpm: 20.0 }, ()).0.id;
    let (resent, ended) = poll_until(&mut t, 0.05, 1.4);
    assert!(resent.is_empty() && ended.is_empty(), "{resent:?} {ended:?}");
    assert_eq!(t.on_ack(1.4, &ack(a, AckStatus::Done)), Some(((), CommandResult::Done)));
    assert_eq!(t.stats().resends, 0);
    // An e-stop is resent at the short timeout all the same, and given as long as others.
    let e = t.submit(2.0, Command::EmergencyStop, ()).0.id;
    let (resent, ended) = poll_until(&mut t, 2.05, 3.0);
    assert!(resent.len() >= 3 && resent.iter().all(|f| f.id == e) && ended.is_empty(), "{resent:?}");
    assert_eq!(t.on_ack(3.4, &ack(e, AckStatus::Done)), Some(((), CommandResult::Done)));
    for _ in 0..50 {
        t.observe_rtt(30.0);
    }
    assert_eq!(t.ack_timeout_s(), ACK_TIMEOUT_MAX_S, "bounded however slow");
}

#[test]
fn a_preload_may_take_a_minute() {
    assert!(
        finish_deadline_s(&Command::SetPreload {
            frame: protocol::WheelFrame::Front,
            target: protocol::PreloadTarget::CompressionM(0.05)
        }) >= 60.0
    );
}

/// Issue 23, finding 1: a drive the robot had not answered was resent after an
/// acknowledged stop, and the robot (which had never seen its id) drove. A stop ends every
/// lower motion command at once, and none is sent again.
#[test]
fn a_stop_supersedes_every_lower_motion_command_and_nothing_of_them_is_sent_again() {
    let mut t = CommandTable::new(TableConfig::default());
    let drive = t.submit(0.0, Command::Drive { velocity_m_s: 0.0167 }, "drive").0.id;
    let arm = t.submit(0.0, Command::SetArm { rpm: 20.0 }, "arm").0.id;
    let preload = t
        .submit(
            0.0,
            Command::SetPreload {
                frame: protocol::WheelFrame::Front,
                target: protocol::PreloadTarget::CompressionM(0.03),
            },
            "preload",
        )
        .0
        .id;
    let bend = t.submit(0.0, Command::SetBend { curvature_per_m: 0.0, centre_rad: 0.0 }, "bend").0.id;
    let (stop, ended) = t.submit(0.1, Command::Stop, "stop");
    assert!(stop.id.0 > drive.0 && stop.id.0 > arm.0, "ids strictly increase");
    assert_eq!(
        ended,
        [
            ("drive", CommandResult::Superseded { by: stop.id, by_stop: true }),
            ("arm", CommandResult::Superseded { by: stop.id, by_stop: true })
        ]
    );
    assert_eq!(t.on_ack(0.15, &ack(stop.id, AckStatus::Done)), Some(("stop", CommandResult::Done)));
    // Three seconds on: only what does not move anything is resent; never the drive.
    let (resent, _) = poll_until(&mut t, 0.2, 3.0);
    assert!(resent.iter().all(|f| f.id == preload || f.id == bend), "{resent:?}");
    assert!(!resent.iter().any(|f| matches!(f.command, Command::Drive { .. })));
    // A late ack of the superseded drive is no news.
    assert_eq!(t.on_ack(3.1, &ack(drive, AckStatus::Done)), None);
    assert_eq!(t.stats().superseded, 2);
    // The robot's own refusal of a stale command is the same outcome.
    let d2 = t.submit(4.0, Command::Drive { velocity_m_s: 0.01 }, "d2").0.id;
    let refused = ack(d2, AckStatus::Rejected(Reject::Superseded { by: stop.id }));
    assert_eq!(
        t.on_ack(4.01, &refused),
        Some(("d2", CommandResult::Superseded { by: stop.id, by_stop: true }))
    );
}

/// Issue 23, finding 2: one stop id went out in 12–13 frames after a late handshake (the
/// round trip had raised the ack timeout, and a stop's budget grew with it). Every id gets
/// at most `max_tries` frames, however slow the round trip.
#[test]
fn no_id_goes_out_in_more_than_max_tries_frames_however_slow_the_round_trip() {
    let mut t = CommandTable::new(TableConfig::default());
    // A handshake answered 0.8 s late, then nothing more from the robot.
    t.observe_rtt(0.8);
    assert!(t.ack_timeout_s() > 2.0);
    let mut frames: std::collections::BTreeMap<CommandId, u32> = Default::default();
    for c in [
        Command::Stop,
        Command::EmergencyStop,
        Command::SetArm { rpm: 0.0 },
        Command::GetParam { id: protocol::ParamId(1) },
    ] {
        *frames.entry(t.submit(0.0, c, ()).0.id).or_default() += 1;
    }
    let (resent, ended) = poll_until(&mut t, 0.05, 30.0);
    for f in &resent {
        *frames.entry(f.id).or_default() += 1;
    }
    assert!(frames.values().all(|n| *n == MAX_TRIES), "frames per id: {frames:?}");
    assert_eq!(ended.len(), 4);
    assert!(ended.iter().all(|(_, r)| *r == CommandResult::NoAnswer { tries: MAX_TRIES }), "{ended:?}");
}

/// WIRE.md S3 (a helper's review of v3): `SetArm 20` whose frame was lost, then `SetArm 0`
/// done; the resend of the first would switch the arm on again. A newer command of the same
/// slot supersedes an older one, which is never sent again; an e-stop is never superseded.
#[test]
fn a_newer_command_of_the_same_slot_supersedes_an_older_one() {
    let mut t = CommandTable::new(TableConfig::default());
    let on = t.submit(0.0, Command::SetArm { rpm: 20.0 }, "on").0.id;
    let front = t
        .submit(
            0.0,
            Command::SetPreload {
                frame: protocol::WheelFrame::Front,
                target: protocol::PreloadTarget::CompressionM(0.03),
            },
            "front",
        )
        .0
        .id;
    let (off, ended) = t.submit(0.1, Command::SetArm { rpm: 0.0 }, "off");
    assert_eq!(ended, [("on", CommandResult::Superseded { by: off.id, by_stop: false })]);
    let (rear, ended) = t.submit(
        0.1,
        Command::SetPreload {
            frame: protocol::WheelFrame::Rear,
            target: protocol::PreloadTarget::CompressionM(0.03),
        },
        "rear",
    );
    assert!(ended.is_empty(), "another frame's preload is another slot: {ended:?}");
    let estop = t.submit(0.1, Command::EmergencyStop, "estop").0.id;
    let (_, ended) = t.submit(0.1, Command::Stop, "stop");
    assert!(ended.is_empty(), "nothing in motion, and a stop never supersedes a stop: {ended:?}");
    let (resent, _) = poll_until(&mut t, 0.2, 2.0);
    assert!(resent.iter().all(|f| f.id != on), "{resent:?}");
    assert!(
        resent.iter().any(|f| f.id == estop)
            && resent.iter().any(|f| f.id == front)
            && resent.iter().any(|f| f.id == rear.id)
    );
    // The robot's refusal naming a newer arm command is not a stop's.
    let a = t.submit(3.0, Command::SetArm { rpm: 25.0 }, "a").0.id;
    let r = t.on_ack(3.01, &ack(a, AckStatus::Rejected(Reject::Superseded { by: CommandId(a.0 + 7) })));
    assert_eq!(r, Some(("a", CommandResult::Superseded { by: CommandId(a.0 + 7), by_stop: false })));
}
