//! The failsafe, framing and watchdog rules (F, W, S), a re-handshake, and the robot left
//! safe; the summary of the whole run.

use super::*;

impl Tester {
    /// F1, F3, F4, C6 (out of range before failsafe).
    pub(super) async fn failsafe(&mut self) {
        self.emergency_stop_latches().await;
        self.motion_refused_during_a_failsafe().await;
        self.out_of_range_wins().await;
        self.clear_clears_the_latched().await;
    }

    /// F3: EmergencyStop latches emergency_stop, Done at once.
    async fn emergency_stop_latches(&mut self) {
        let (e, e_at) = self.command(Command::EmergencyStop).await;
        let e_ack = self.ack(e, AT_ONCE * 4).await;
        let latched = self.latched(Failsafes::EMERGENCY_STOP, Duration::from_secs(1)).await;
        self.check(
            "F3",
            "5.7",
            "EmergencyStop latches emergency_stop, Done at once",
            Some(
                matches!(e_ack, Some((_, AckStatus::Done)))
                    && latched.is_some_and(|f| f.contains(Failsafes::EMERGENCY_STOP)),
            ),
            format!(
                "EmergencyStop {}; failsafes then [{}]",
                e_ack.map_or("no ack".into(), |(at, s)| format!("{} after {}", ack_text(&s), ms(at - e_at))),
                latched.map_or("unknown".into(), |f| f.names().collect::<Vec<_>>().join(", "))
            ),
        );
    }

    /// F1: during a failsafe motion is refused, the rest accepted, and nothing moves.
    async fn motion_refused_during_a_failsafe(&mut self) {
        let refused_cmds = [
            Command::Drive { velocity_m_s: 0.0167 },
            Command::SetArm { rpm: 20.0 },
            Command::SetJet { on: true, pressure_pa: 1.0e7 },
        ];
        let mut bad = Vec::new();
        for c in refused_cmds {
            let (id, _) = self.command(c).await;
            match self.final_ack(id, Duration::from_secs(1)).await.0 {
                Some(AckStatus::Rejected(Reject::FailsafeActive { failsafes }))
                    if failsafes.contains(Failsafes::EMERGENCY_STOP) => {}
                other => bad.push(format!(
                    "{}: {}",
                    crate::control_task::command_name(&c),
                    other.map_or("no answer".into(), |s| ack_text(&s))
                )),
            }
        }
        let accepted_cmds = [
            Command::Stop,
            Command::SetArm { rpm: 0.0 },
            Command::SetJet { on: false, pressure_pa: 0.0 },
            Command::SetBend { curvature_per_m: 0.0, centre_rad: 0.0 },
            Command::GetParam { id: params::TELEMETRY_RATE_HZ },
        ];
        for c in accepted_cmds {
            let (id, _) = self.command(c).await;
            match self.final_ack(id, Duration::from_secs(5)).await.0 {
                Some(AckStatus::Done) => {}
                other => bad.push(format!(
                    "{} (always accepted): {}",
                    crate::control_task::command_name(&c),
                    other.map_or("no answer".into(), |s| ack_text(&s))
                )),
            }
        }
        let (v, arm, jet, _, n) = self.watch(Duration::from_millis(800)).await;
        if v > 1e-3 || arm > 0.5 || jet > 1.0 {
            bad.push(format!("moving during the failsafe: {v:.4} m/s, arm {arm:.0} rpm, jet {jet:.0} Pa"));
            self.stop_and_wait().await;
        }
        self.check(
            "F1",
            "5.7",
            "during a failsafe motion is refused, the rest accepted",
            Some(bad.is_empty() && n > 0),
            if bad.is_empty() {
                format!("drive, arm 20, jet on refused failsafe_active; stop, arm 0, jet off, set_bend, get_param done; still over {n} samples")
            } else {
                bad.join("; ")
            },
        );
    }

    /// C6: out of range wins over the failsafe.
    async fn out_of_range_wins(&mut self) {
        let (id, _) = self.command(Command::Drive { velocity_m_s: 1.0 }).await;
        let got = self.final_ack(id, Duration::from_secs(1)).await.0;
        self.check(
            "C6",
            "5.3",
            "out of range wins over a failsafe",
            Some(matches!(
                got,
                Some(AckStatus::Rejected(Reject::OutOfRange { field: Field::VelocityMS, .. }))
            )),
            format!(
                "Drive 60 m/min during emergency_stop: {}",
                got.map_or("no answer".into(), |s| ack_text(&s))
            ),
        );
    }

    /// F4: a clear clears the latched bits (and a bit that is not latched is ignored).
    async fn clear_clears_the_latched(&mut self) {
        let (c, _) = self
            .command(Command::ClearFailsafe { failsafes: Failsafes::EMERGENCY_STOP.union(Failsafes::STALL) })
            .await;
        let cleared = self.final_ack(c, Duration::from_secs(1)).await.0;
        let mut after = None;
        for _ in 0..10 {
            after = self.failsafes(Duration::from_millis(300)).await;
            if after.is_some_and(|f| !f.contains(Failsafes::EMERGENCY_STOP)) {
                break;
            }
        }
        self.check(
            "F4",
            "5.7",
            "ClearFailsafe clears the latched bits, ignores the rest",
            Some(
                cleared == Some(AckStatus::Done)
                    && after.is_some_and(|f| !f.contains(Failsafes::EMERGENCY_STOP)),
            ),
            format!(
                "ClearFailsafe [emergency_stop, stall]: {}; failsafes then [{}]",
                cleared.map_or("no answer".into(), |s| ack_text(&s)),
                after.map_or("unknown".into(), |f| f.names().collect::<Vec<_>>().join(", "))
            ),
        );
    }

    /// SetBend (section 6): accepted, moves nothing.
    pub(super) async fn bend(&mut self) {
        let mut ev = Vec::new();
        let mut ok = true;
        for (k, c) in [(0.1f32, core::f32::consts::FRAC_PI_2), (0.0, 0.0), (0.25, 7.0)] {
            let (id, at) = self.command(Command::SetBend { curvature_per_m: k, centre_rad: c }).await;
            let a = self.ack(id, AT_ONCE * 4).await;
            ok &= matches!(a, Some((_, AckStatus::Done)));
            ev.push(format!(
                "κ {k} ψ {c}: {}",
                a.map_or("no ack".into(), |(t, s)| format!("{} after {}", ack_text(&s), ms(t - at)))
            ));
        }
        let (v, _, _, _, _) = self.watch(Duration::from_millis(300)).await;
        self.check(
            "SetBend",
            "6",
            "SetBend is Done at once and moves nothing",
            Some(ok && v <= 1e-3),
            ev.join("; "),
        );
    }

    /// Section 1: a broken CRC and an oversize frame are ignored, and the robot reads on.
    pub(super) async fn framing(&mut self) {
        let id = self.new_id();
        let mut f = self.frame(Downlink::Command(CommandFrame {
            id,
            command: Command::GetParam { id: params::WHEEL_MU },
        }));
        // Flip a bit of the CRC (the byte before the delimiter is COBS data, never zero).
        let n = f.len();
        f[n - 2] ^= 0x01;
        if f[n - 2] == 0 {
            f[n - 2] = 0x02;
        }
        self.write_raw(&f).await;
        let broken = self.ack(id, Duration::from_millis(500)).await;
        // The same command intact: executed once, as new.
        let good = self.frame(Downlink::Command(CommandFrame {
            id,
            command: Command::GetParam { id: params::WHEEL_MU },
        }));
        self.write_raw(&good).await;
        let after = self.final_ack(id, Duration::from_secs(1)).await.0;
        self.check(
            "§1",
            "1",
            "a frame with a bad CRC is ignored",
            Some(broken.is_none() && after == Some(AckStatus::Done)),
            format!(
                "GetParam id {} with a flipped CRC bit: {}; intact: {}",
                id.0,
                broken.map_or("no answer".into(), |(_, s)| ack_text(&s)),
                after.map_or("no answer".into(), |s| ack_text(&s))
            ),
        );
        // 600 bytes with no delimiter, then one; empty frames; then a ping that must be answered.
        let id = self.new_id();
        let big = self.frame(Downlink::Command(CommandFrame {
            id,
            command: Command::GetParam { id: params::WHEEL_MU },
        }));
        let mut junk = vec![0x11u8; 600];
        junk.extend_from_slice(&big[..big.len() - 1]); // the command inside the oversize frame
        junk.push(0);
        junk.extend_from_slice(&[0, 0]);
        self.write_raw(&junk).await;
        let st = self.now_micros();
        let ping = self.frame(Downlink::Ping(Ping { id: PingId(88), station_time: st }));
        self.write_raw(&ping).await;
        let mut inside = false;
        let pong = self
            .wait_for(Duration::from_secs(1), |m| match m {
                Uplink::Ack(a) if a.id == id => {
                    inside = true;
                    None
                }
                Uplink::Pong(p) if p.id == PingId(88) => Some(()),
                _ => None,
            })
            .await;
        self.check(
            "§1",
            "1",
            "an oversize frame is dropped, the next one read",
            Some(pong.is_some() && !inside),
            format!(
                "612 bytes without a delimiter, then two empty frames, then a Ping: {}{}",
                if pong.is_some() { "Pong" } else { "no Pong" },
                if inside { "; the command inside the oversize frame was answered" } else { "" }
            ),
        );
    }

    /// W2, W4: silence of heartbeats (pings go on) latches link_loss in its time.
    pub(super) async fn watchdog(&mut self) {
        let limit = self.link_timeout_s;
        let now_latched = self.failsafes(Duration::from_secs(1)).await;
        if now_latched.is_some_and(|f| f.contains(Failsafes::LINK_LOSS)) {
            let why = "not judged: link_loss was latched before the silence (a clear did not clear it)";
            self.check("W4", "5.8", "no heartbeat for link_timeout_s latches link_loss", None, why.into());
            self.check("W2", "5.8", "only heartbeats feed the watchdog", None, why.into());
            return;
        }
        let latched_at = self.silence_until_link_loss(limit).await;
        // Heartbeats again, the first at once, before the clear below (a clear does not feed
        // the watchdog, W2: without a heartbeat first, link_loss would latch again at once).
        self.beating = true;
        self.last_beat = None;
        self.idle(Duration::from_millis(50)).await;
        let ok = latched_at.is_some_and(|d| {
            let s = d.as_secs_f64();
            // W4 gives the robot 100 ms; the line and a busy host get 300 ms more.
            s >= limit - 0.05 && s <= limit + 0.4
        });
        self.check(
            "W4",
            "5.8",
            "no heartbeat for link_timeout_s latches link_loss",
            Some(ok),
            format!(
                "link_timeout_s {limit} s (allowed: up to {:.2} s here); pings every 200 ms, no heartbeats: link_loss {}",
                limit + 0.4,
                latched_at.map_or(format!("not latched within {:.1} s", limit * 2.0 + 1.0), |d| format!(
                    "after {}",
                    ms(d)
                ))
            ),
        );
        if latched_at.is_none() {
            self.check(
                "W2",
                "5.8",
                "only heartbeats feed the watchdog",
                Some(false),
                "pings kept it fed (or it never fires)".into(),
            );
        } else {
            self.check(
                "W2",
                "5.8",
                "only heartbeats feed the watchdog",
                Some(true),
                "latched while pings went on".into(),
            );
        }
        self.link_loss_clears().await;
    }

    /// No heartbeats, pings every 200 ms meanwhile (they must not feed the watchdog, W2),
    /// until link_loss latches or twice the timeout and a second have passed: how long after
    /// the last heartbeat link_loss latched.
    async fn silence_until_link_loss(&mut self, limit: f64) -> Option<Duration> {
        self.beating = false;
        let now = self.now_micros();
        let last = self.send(Downlink::Heartbeat(StationHeartbeat { station_time: now })).await;
        let mut latched_at = None;
        let deadline = last + Duration::from_secs_f64(limit * 2.0 + 1.0);
        let mut pid = 200;
        while Instant::now() < deadline {
            pid += 1;
            let st = self.now_micros();
            self.send(Downlink::Ping(Ping { id: PingId(pid), station_time: st })).await;
            let got = self
                .wait_for(Duration::from_millis(200), |m| match m {
                    Uplink::Heartbeat(h) if h.failsafes.contains(Failsafes::LINK_LOSS) => Some(()),
                    Uplink::Telemetry(t) if t.failsafes.contains(Failsafes::LINK_LOSS) => Some(()),
                    Uplink::Event(Event { kind: EventKind::FailsafeRaised { failsafes }, .. })
                        if failsafes.contains(Failsafes::LINK_LOSS) =>
                    {
                        Some(())
                    }
                    _ => None,
                })
                .await;
            if let Some((at, ())) = got {
                latched_at = Some(at - last);
                break;
            }
        }
        latched_at
    }

    /// F4: link_loss has no cause once a command arrives.
    async fn link_loss_clears(&mut self) {
        let (c, _) = self.command(Command::ClearFailsafe { failsafes: Failsafes::LINK_LOSS }).await;
        let cleared = self.final_ack(c, Duration::from_secs(1)).await.0;
        self.idle(Duration::from_millis(300)).await;
        let after = self.failsafes(Duration::from_secs(1)).await;
        self.check(
            "F4",
            "5.7",
            "link_loss clears once the station is back",
            Some(
                cleared == Some(AckStatus::Done) && after.is_some_and(|f| !f.contains(Failsafes::LINK_LOSS)),
            ),
            format!(
                "heartbeats again, then ClearFailsafe [link_loss]: {}; failsafes then [{}]",
                cleared.map_or("no answer".into(), |s| ack_text(&s)),
                after.map_or("unknown".into(), |f| f.names().collect::<Vec<_>>().join(", "))
            ),
        );
    }

    /// H5: a new Hello restarts the session; seen ids are forgotten.
    pub(super) async fn rehandshake(&mut self) {
        let frame =
            CommandFrame { id: self.new_id(), command: Command::GetParam { id: params::MAX_ACCEL_M_S2 } };
        self.send(Downlink::Command(frame)).await;
        let _ = self.final_ack(frame.id, Duration::from_secs(1)).await;
        let at = self.send(Downlink::Hello(Hello::ours())).await;
        let ack = self
            .wait_for(Duration::from_secs(2), |m| match m {
                Uplink::HelloAck(a) => Some(*a),
                _ => None,
            })
            .await;
        let from = self.log.len();
        self.send(Downlink::Command(frame)).await;
        let again = self.final_ack(frame.id, Duration::from_secs(1)).await.0;
        let dup = self.log[from..].iter().any(|(_, e)| {
            matches!(e.msg, Uplink::Event(Event { kind: EventKind::DuplicateCommand { .. }, .. }))
        });
        self.check(
            "H5",
            "4",
            "a new Hello restarts the session (ids forgotten)",
            Some(ack.is_some_and(|(_, a)| a.accepted) && again == Some(AckStatus::Done) && !dup),
            format!(
                "Hello on a running session: {}; id {} sent again: {}{}",
                ack.map_or("no HelloAck".into(), |(t, a)| format!(
                    "accepted={} after {}",
                    a.accepted,
                    ms(t - at)
                )),
                frame.id.0,
                again.map_or("no answer".into(), |s| ack_text(&s)),
                if dup { ", reported as a duplicate" } else { ", as new" }
            ),
        );
    }

    /// The tester leaves the robot stopped, arm and jet off.
    pub(super) async fn leave_safe(&mut self) {
        let mut bad = Vec::new();
        for c in
            [Command::Stop, Command::SetArm { rpm: 0.0 }, Command::SetJet { on: false, pressure_pa: 0.0 }]
        {
            let (id, _) = self.command(c).await;
            if self.final_ack(id, Duration::from_secs(10)).await.0 != Some(AckStatus::Done) {
                bad.push(crate::control_task::command_name(&c));
            }
        }
        let t = self.telemetry(Duration::from_secs(1)).await;
        let still = t.is_some_and(|t| t.speed_m_s.abs() < 1e-3 && t.arm_rpm < 0.5 && t.jet_pressure_pa < 1.0);
        let _ = bad.is_empty() && still; // reported by the table below, not a rule of WIRE.md
        if !(bad.is_empty() && still) {
            self.check(
                "end",
                "-",
                "the robot is left stopped, arm and jet off",
                Some(false),
                format!("not done: [{}]; last telemetry {t:?}", bad.join(", ")),
            );
        }
    }
}
