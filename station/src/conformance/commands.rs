//! The command rules (C): duplicates, supersession, a motion overtaken by a stop, a stop
//! at a stand.

use super::*;

impl Tester {
    /// C5: a resent id is not executed again; its latest ack is repeated. The command whose
    /// second execution would show: a `ClearFailsafe` resent after a newer e-stop must not
    /// clear it (nor may a robot that executes duplicates hide behind S3: a clear has no slot).
    pub(super) async fn duplicates(&mut self) {
        let (e1, _) = self.command(Command::EmergencyStop).await;
        let e1_ack = self.final_ack(e1, Duration::from_secs(1)).await.0;
        let clear = CommandFrame {
            id: self.new_id(),
            command: Command::ClearFailsafe { failsafes: Failsafes::EMERGENCY_STOP },
        };
        self.send(Downlink::Command(clear)).await;
        let first = self.final_ack(clear.id, Duration::from_secs(1)).await.0;
        let (e2, _) = self.command(Command::EmergencyStop).await;
        let e2_ack = self.final_ack(e2, Duration::from_secs(1)).await.0;
        let before = self.latched(Failsafes::EMERGENCY_STOP, Duration::from_secs(1)).await;
        let from = self.log.len();
        self.send(Downlink::Command(clear)).await;
        let repeat = self.ack(clear.id, AT_ONCE * 4).await.map(|(_, s)| s);
        self.idle(Duration::from_millis(600)).await;
        let after = self.failsafes(Duration::from_secs(1)).await;
        let event = self.log[from..].iter().any(
            |(_, e)| matches!(e.msg, Uplink::Event(Event { kind: EventKind::DuplicateCommand { id }, .. }) if id == clear.id),
        );
        let latched = |f: Option<Failsafes>| f.is_some_and(|f| f.contains(Failsafes::EMERGENCY_STOP));
        let ok = e1_ack == Some(AckStatus::Done)
            && first == Some(AckStatus::Done)
            && e2_ack == Some(AckStatus::Done)
            && latched(before)
            && repeat == first
            && latched(after)
            && event;
        let names =
            |f: Option<Failsafes>| f.map_or("unknown".into(), |f| f.names().collect::<Vec<_>>().join(", "));
        self.check(
            "C5",
            "5.3",
            "a resent id is not executed again, its ack repeated",
            Some(ok),
            format!(
                "EmergencyStop {}, ClearFailsafe id {} {}, EmergencyStop again {} ([{}]); the clear resent: ack {}, DuplicateCommand event {}, failsafes then [{}]",
                e1_ack.map_or("none".into(), |s| ack_text(&s)),
                clear.id.0,
                first.map_or("none".into(), |s| ack_text(&s)),
                e2_ack.map_or("none".into(), |s| ack_text(&s)),
                names(before),
                repeat.map_or("none".into(), |s| ack_text(&s)),
                if event { "seen" } else { "missing" },
                names(after)
            ),
        );
        let (c, _) = self.command(Command::ClearFailsafe { failsafes: Failsafes::EMERGENCY_STOP }).await;
        let _ = self.final_ack(c, Duration::from_secs(1)).await;
        self.idle(Duration::from_millis(300)).await;
    }

    /// S1: a motion command the robot never saw, with an id below the latest stop's.
    pub(super) async fn supersession(&mut self) {
        if self.skip_if_held("S1", "5.4", "a stale motion command is refused Superseded") {
            return;
        }
        // The drive's first frame is "lost": its id is taken before the stop's, and it is sent
        // only after the stop, as a resend would be.
        let stale = self.new_id();
        let (stop, _) = self.command(Command::Stop).await;
        let stop_ack = self.final_ack(stop, Duration::from_secs(5)).await.0;
        self.send(Downlink::Command(CommandFrame {
            id: stale,
            command: Command::Drive { velocity_m_s: 0.0167 },
        }))
        .await;
        let answer = self.final_ack(stale, Duration::from_secs(1)).await.0;
        let (v, _, _, _, n) = self.watch(Duration::from_millis(1000)).await;
        let superseded = matches!(answer, Some(AckStatus::Rejected(Reject::Superseded { by })) if by == stop);
        if !matches!(answer, Some(AckStatus::Done)) || v > 1e-3 {
            // Whatever happened, the robot must stand still again.
            self.stop_and_wait().await;
        }
        self.check(
            "S1",
            "5.4",
            "a stale motion command is refused Superseded",
            Some(superseded && v <= 1e-3 && n > 0),
            format!(
                "Stop id {} {}, then Drive 1 m/min id {}: {}; speed at most {v:.4} m/s over {n} samples",
                stop.0,
                stop_ack.map_or("none".into(), |s| ack_text(&s)),
                stale.0,
                answer.map_or("no answer".into(), |s| ack_text(&s))
            ),
        );
    }

    /// S3: a command the robot never saw, below the latest executed one of its slot.
    pub(super) async fn slot_supersession(&mut self) {
        // `SetArm 20`'s first frame is "lost"; `SetArm 0` is done; then the resend of the first.
        let stale = self.new_id();
        let (off, _) = self.command(Command::SetArm { rpm: 0.0 }).await;
        let off_ack = self.final_ack(off, Duration::from_secs(1)).await.0;
        self.send(Downlink::Command(CommandFrame { id: stale, command: Command::SetArm { rpm: 20.0 } }))
            .await;
        let answer = self.final_ack(stale, Duration::from_secs(1)).await.0;
        let (_, arm, _, _, n) = self.watch(Duration::from_millis(800)).await;
        if arm > 0.5 {
            let (id, _) = self.command(Command::SetArm { rpm: 0.0 }).await;
            let _ = self.final_ack(id, Duration::from_secs(1)).await;
        }
        let ok = matches!(answer, Some(AckStatus::Rejected(Reject::Superseded { by })) if by == off);
        self.check(
            "S3",
            "5.4",
            "an older command of a slot after a newer one is refused",
            Some(ok && arm <= 0.5 && n > 0 && off_ack == Some(AckStatus::Done)),
            format!(
                "SetArm 0 id {} {}, then SetArm 20 id {}: {}; arm at most {arm:.0} rpm over {n} samples",
                off.0,
                off_ack.map_or("none".into(), |s| ack_text(&s)),
                stale.0,
                answer.map_or("no answer".into(), |s| ack_text(&s))
            ),
        );
    }

    /// C7 and C3: a Stop while moving goes Accepted … Done; a Stop overtaken by a Drive ends
    /// Rejected(Superseded).
    pub(super) async fn overtaken_and_stop(&mut self) {
        if self.skip_if_held("C7", "5.3", "a Stop overtaken by a newer Drive ends Superseded") {
            self.skip_if_held("C3", "5.3", "a Stop while moving: Accepted at once, Done at a stand");
            self.stop_at_a_stand().await;
            return;
        }
        self.stop_overtaken_by_a_drive().await;
        self.stop_while_moving().await;
    }

    /// C7: moving, a Stop overtaken by a newer Drive ends Superseded, and the Drive runs.
    async fn stop_overtaken_by_a_drive(&mut self) {
        let (d1, _) = self.command(Command::Drive { velocity_m_s: 0.05 }).await;
        let d1_ack = self.final_ack(d1, Duration::from_secs(1)).await.0;
        // Moving: wait for telemetry that shows it.
        let mut moving = false;
        for _ in 0..40 {
            if self.telemetry(Duration::from_millis(200)).await.is_some_and(|t| t.speed_m_s > 0.01) {
                moving = true;
                break;
            }
        }
        let from = self.log.len();
        let (s1, _) = self.command(Command::Stop).await;
        let first = self.ack(s1, AT_ONCE * 4).await;
        let (d2, _) = self.command(Command::Drive { velocity_m_s: 0.02 }).await;
        let d2_ack = self.final_ack(d2, Duration::from_secs(1)).await.0;
        // The stop's final ack may come before the drive's: read it from the log.
        let _ = self.wait_for(Duration::from_millis(500), |_| None::<()>).await;
        let s1_end = self.log[from..].iter().find_map(|(_, e)| match &e.msg {
            Uplink::Ack(a) if a.id == s1 && a.status.is_final() => Some(a.status),
            _ => None,
        });
        let overtaken = match s1_end {
            Some(AckStatus::Rejected(Reject::Superseded { by })) => Some(by),
            _ => None,
        };
        self.check(
            "C7",
            "5.3",
            "a Stop overtaken by a newer Drive ends Superseded",
            Some(moving && overtaken == Some(d2) && d2_ack == Some(AckStatus::Done)),
            format!(
                "Drive 3 m/min {} (moving: {moving}); Stop id {}: first {}, then Drive id {} {}, the Stop ended {}",
                d1_ack.map_or("none".into(), |s| ack_text(&s)),
                s1.0,
                first.map_or("none".into(), |(_, s)| ack_text(&s)),
                d2.0,
                d2_ack.map_or("none".into(), |s| ack_text(&s)),
                s1_end.map_or("no final ack".into(), |s| ack_text(&s))
            ),
        );
    }

    /// C3 (and C5): a Stop while moving is Accepted at once and Done at a stand; a status
    /// query while it runs answers the latest ack again.
    async fn stop_while_moving(&mut self) {
        let (s2, s2_at) = self.command(Command::Stop).await;
        let first = self.ack(s2, AT_ONCE * 4).await;
        // A status query while it runs: the latest ack comes again (C5).
        let query = CommandFrame { id: s2, command: Command::Stop };
        self.send(Downlink::Command(query)).await;
        let mut stood_at = None;
        let mut done_at = None;
        let deadline = Instant::now() + Duration::from_secs(6);
        while Instant::now() < deadline && done_at.is_none() {
            let got = self
                .wait_for(Duration::from_millis(200), |m| match m {
                    Uplink::Ack(a) if a.id == s2 && a.status.is_final() => Some(Some(a.status)),
                    Uplink::Telemetry(t) if t.speed_m_s.abs() < 1e-4 => Some(None),
                    _ => None,
                })
                .await;
            match got {
                Some((at, Some(s))) => done_at = Some((at, s)),
                Some((at, None)) => {
                    stood_at.get_or_insert(at);
                    // Standing for 2 s without a Done: it is not coming.
                    if stood_at.is_some_and(|s| at - s > Duration::from_secs(2)) {
                        break;
                    }
                }
                None => {}
            }
        }
        let accepted_first = matches!(first, Some((_, AckStatus::Accepted)));
        // Done means standing: a sample the robot took after it shows no speed (the next one to
        // arrive may be older, O1).
        let after = match done_at {
            Some(_) => self.telemetry_taken_after(Duration::from_secs(2)).await.map(|t| t.speed_m_s.abs()),
            None => None,
        };
        let ok = accepted_first
            && matches!(done_at, Some((_, AckStatus::Done)))
            && after.is_some_and(|v| v < 1e-3);
        self.check(
            "C3",
            "5.3",
            "a Stop while moving: Accepted at once, Done at a stand",
            Some(ok),
            format!(
                "Stop id {}: first {} after {}; final {}; speed in a sample taken after it {}{}",
                s2.0,
                first.map_or("none".into(), |(_, s)| ack_text(&s)),
                first.map_or("-".into(), |(at, _)| ms(at - s2_at)),
                done_at.map_or("none".into(), |(at, s)| format!("{} after {}", ack_text(&s), ms(at - s2_at))),
                after.map_or("-".into(), |v| format!("{v:.4} m/s")),
                stood_at.map_or(String::new(), |at| format!(
                    "; telemetry showed a stand after {}",
                    ms(at - s2_at)
                ))
            ),
        );
        if done_at.is_none() {
            self.stop_and_wait().await;
        }
        self.stop_at_a_stand().await;
    }

    /// C3: a Stop at a stand is Done at once.
    pub(super) async fn stop_at_a_stand(&mut self) {
        let (s3, s3_at) = self.command(Command::Stop).await;
        let a = self.ack(s3, AT_ONCE * 4).await;
        self.check(
            "C3",
            "5.3",
            "a Stop at a stand: Done at once",
            Some(matches!(a, Some((_, AckStatus::Done)))),
            a.map_or("no ack within 1 s".into(), |(at, s)| {
                format!("{} after {}", ack_text(&s), ms(at - s3_at))
            }),
        );
    }
}
