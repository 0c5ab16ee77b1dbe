//! The session's rules: the handshake (H), pings, the parameter table and its limits (P).

use super::*;

impl Tester {
    /// H1, H2, W3, Q1.
    pub(super) async fn handshake(&mut self) -> bool {
        let first_seq = self.mismatched_hello().await;
        self.nothing_before_the_handshake().await;
        if !self.our_hello(first_seq).await {
            return false;
        }
        self.armed_by_the_first_hello().await;
        self.settle_to_a_known_state().await;
        true
    }

    /// H1: a Hello of another version first: refused. The robot's first frame's seq, for Q1.
    async fn mismatched_hello(&mut self) -> Option<u32> {
        let bad = Hello { version: PROTOCOL_VERSION + 100, schema: Fingerprint(0x0123_4567_89ab_cdef) };
        self.send(Downlink::Hello(bad)).await;
        let refused = self
            .wait_for(Duration::from_secs(2), |m| match m {
                Uplink::HelloAck(a) => Some(*a),
                _ => None,
            })
            .await;
        let first_seq = self.log.first().map(|(_, e)| e.seq.0);
        match refused {
            Some((_, a)) => self.check(
                "H1",
                "4",
                "a mismatched Hello is refused",
                Some(!a.accepted),
                format!(
                    "Hello v{} answered HelloAck v{} schema {} accepted={}",
                    bad.version, a.version, a.schema, a.accepted
                ),
            ),
            None => self.check(
                "H1",
                "4",
                "a mismatched Hello is refused",
                Some(false),
                "no HelloAck within 2 s".into(),
            ),
        }
        first_seq
    }

    /// H2: before a good handshake, a command, a ping and heartbeats are not acted on, and the
    /// watchdog is not armed by them (W3, on a freshly booted robot).
    async fn nothing_before_the_handshake(&mut self) {
        let from = self.log.len();
        let probe = self.new_id();
        self.send(Downlink::Command(CommandFrame {
            id: probe,
            command: Command::GetParam { id: params::LINK_TIMEOUT_S },
        }))
        .await;
        self.send(Downlink::Ping(Ping { id: PingId(1), station_time: self.now_micros() })).await;
        let now = self.now_micros();
        self.send(Downlink::Heartbeat(StationHeartbeat { station_time: now })).await;
        // Longer than the default watchdog, without heartbeats.
        self.idle(Duration::from_millis(2000)).await;
        let answered: Vec<String> = self.log[from..]
            .iter()
            .filter_map(|(_, e)| match &e.msg {
                Uplink::Ack(a) => Some(format!("Ack {} {}", a.id.0, ack_text(&a.status))),
                Uplink::Pong(_) => Some("Pong".into()),
                Uplink::Param(_) => Some("Param".into()),
                _ => None,
            })
            .collect();
        self.check(
            "H2",
            "4",
            "nothing acted on before an accepted Hello",
            Some(answered.is_empty()),
            if answered.is_empty() {
                "GetParam, Ping, Heartbeat after the refused Hello: no Ack, Pong or Param in 2 s".into()
            } else {
                format!("answered before a handshake: {}", answered.join(", "))
            },
        );
    }

    /// H1 and Q1: our Hello is accepted with our version and fingerprint, and the robot's seq
    /// started at 0; false if not accepted.
    async fn our_hello(&mut self, first_seq: Option<u32>) -> bool {
        let hello_at = self.send(Downlink::Hello(Hello::ours())).await;
        self.beating = true;
        self.last_beat = None;
        let ack = self
            .wait_for(Duration::from_secs(2), |m| match m {
                Uplink::HelloAck(a) => Some(*a),
                _ => None,
            })
            .await;
        let Some((at, ack)) = ack else {
            self.check(
                "H1",
                "4",
                "HelloAck with the v3 version and fingerprint",
                Some(false),
                "no HelloAck within 2 s".into(),
            );
            return false;
        };
        let ok = ack.version == PROTOCOL_VERSION && ack.schema == SCHEMA_FINGERPRINT && ack.accepted;
        self.check(
            "H1",
            "4",
            "HelloAck with the v3 version and fingerprint",
            Some(ok),
            format!(
                "HelloAck v{} schema {} accepted={} after {} (expected v{} {})",
                ack.version,
                ack.schema,
                ack.accepted,
                ms(at - hello_at),
                PROTOCOL_VERSION,
                SCHEMA_FINGERPRINT
            ),
        );
        self.check(
            "Q1",
            "5.2",
            "the robot's seq starts at 0 on a connection",
            first_seq.map(|s| s == 0),
            first_seq.map_or("no frame".into(), |s| format!("first frame seq {s}")),
        );
        ack.accepted
    }

    /// W3: a freshly booted robot says Boot after its first accepted handshake; its watchdog
    /// was not armed during the silence before, so it holds no link_loss.
    async fn armed_by_the_first_hello(&mut self) {
        let boot = self
            .wait_for(Duration::from_millis(500), |m| match m {
                Uplink::Event(Event { kind: EventKind::Boot, .. }) => Some(()),
                _ => None,
            })
            .await
            .is_some();
        let fs = self.failsafes(Duration::from_secs(1)).await;
        if boot {
            let ok = fs.is_some_and(|f| !f.contains(Failsafes::LINK_LOSS));
            self.check(
                "W3",
                "5.8",
                "the watchdog is armed by the first accepted Hello",
                Some(ok),
                format!(
                    "freshly booted (Boot event); after 2 s of silence before the handshake its failsafes are [{}]",
                    fs.map_or("unknown".into(), |f| f.names().collect::<Vec<_>>().join(", "))
                ),
            );
        } else {
            self.check(
                "W3",
                "5.8",
                "the watchdog is armed by the first accepted Hello",
                None,
                "not judged: the robot was not freshly booted (no Boot event)".into(),
            );
        }
    }

    /// Start from a known state: standing, nothing latched that a clear can clear.
    async fn settle_to_a_known_state(&mut self) {
        let stop = self.stop_and_wait().await;
        if !matches!(stop, Some(AckStatus::Done)) {
            self.check(
                "C3",
                "5.3",
                "a Stop ends Done",
                Some(false),
                format!("the first Stop ended {stop:?}"),
            );
        }
        let (id, _) = self.command(Command::ClearFailsafe { failsafes: Failsafes::ALL }).await;
        let _ = self.final_ack(id, Duration::from_secs(2)).await;
        // If a persisting cause refused that whole clear, the bits without a cause (F4) on
        // their own.
        let causeless = Failsafes::LINK_LOSS.union(Failsafes::EMERGENCY_STOP).union(Failsafes::STALL);
        let (id, _) = self.command(Command::ClearFailsafe { failsafes: causeless }).await;
        let _ = self.final_ack(id, Duration::from_secs(2)).await;
        // A clear takes effect by the next heartbeat.
        self.idle(Duration::from_millis(300)).await;
        self.held = self.failsafes(Duration::from_secs(1)).await.unwrap_or(Failsafes::NONE);
    }

    /// The checks that need motion cannot be judged while the robot holds a failsafe (F1
    /// refuses their first step): say so instead of failing the robot.
    pub(super) fn skip_if_held(
        &mut self,
        rule: &'static str,
        section: &'static str,
        name: &'static str,
    ) -> bool {
        if self.held.is_empty() {
            return false;
        }
        let names = self.held.names().collect::<Vec<_>>().join(", ");
        self.check(
            rule,
            section,
            name,
            None,
            format!(
                "not judged: the robot holds [{names}], which a clear did not clear (its cause persists)"
            ),
        );
        true
    }

    /// W5.
    pub(super) async fn ping(&mut self) {
        let st = self.now_micros();
        let sent = self.send(Downlink::Ping(Ping { id: PingId(77), station_time: st })).await;
        let pong = self
            .wait_for(AT_ONCE * 4, |m| match m {
                Uplink::Pong(p) if p.id == PingId(77) => Some(*p),
                _ => None,
            })
            .await;
        let (ok, ev) = match pong {
            Some((at, p)) => (
                p.station_time == st,
                format!(
                    "Pong id 77 after {}, station_time {} (sent {})",
                    ms(at - sent),
                    p.station_time.0,
                    st.0
                ),
            ),
            None => (false, "no Pong within 1 s".into()),
        };
        self.check("W5", "5.8", "Ping answered by Pong with its id and time", Some(ok), ev);
    }

    /// P1, P2, P3, C5 for parameters.
    pub(super) async fn params(&mut self) {
        let table = self.read_params().await;
        self.write_params(&table).await;
    }

    /// P1: every parameter read (Param, then Done), an unknown id refused; the table read.
    async fn read_params(&mut self) -> std::collections::BTreeMap<u16, ParamValue> {
        let mut bad = Vec::new();
        let mut values = Vec::new();
        let mut table = std::collections::BTreeMap::new();
        for info in params::PARAMS {
            let (id, _) = self.command(Command::GetParam { id: info.id }).await;
            let mut param = None;
            let mut order_ok = true;
            let got = self
                .wait_for(Duration::from_secs(1), |m| match m {
                    Uplink::Param(p) if p.id == info.id => {
                        param = Some(*p);
                        None
                    }
                    Uplink::Ack(a) if a.id == id && a.status.is_final() => {
                        if param.is_none() {
                            order_ok = false;
                        }
                        Some(a.status)
                    }
                    _ => None,
                })
                .await;
            match (got, param) {
                (Some((_, AckStatus::Done)), Some(p)) if order_ok => {
                    values.push(format!("{}={}", info.name, p.value));
                    table.insert(info.id.0, p);
                }
                (got, p) => bad.push(format!(
                    "{}: {} {}",
                    info.name,
                    got.map_or("no final ack".into(), |(_, s)| ack_text(&s)),
                    if p.is_none() { "without Param before it" } else { "" }
                )),
            }
        }
        let (id, _) = self.command(Command::GetParam { id: ParamId(999) }).await;
        let unknown = self.final_ack(id, Duration::from_secs(1)).await.0;
        let unknown_ok =
            matches!(unknown, Some(AckStatus::Rejected(Reject::UnknownParam { id: ParamId(999) })));
        if !unknown_ok {
            bad.push(format!("GetParam 999 answered {}", unknown.map_or("nothing".into(), |s| ack_text(&s))));
        }
        self.check(
            "P1",
            "5.6",
            "GetParam answered Param then Done",
            Some(bad.is_empty()),
            if bad.is_empty() {
                format!("{}; id 999 unknown_param", values.join(", "))
            } else {
                bad.join("; ")
            },
        );
        if let Some(lt) = table.get(&params::LINK_TIMEOUT_S.0) {
            self.link_timeout_s = f64::from(lt.value);
        }
        table
    }

    /// P2: a write of the current value comes back as applied; out of range and read only
    /// are refused by name.
    async fn write_params(&mut self, table: &std::collections::BTreeMap<u16, ParamValue>) {
        let mut bad = Vec::new();
        let mut ev = Vec::new();
        if let Some(p) = table.get(&params::TELEMETRY_RATE_HZ.0).copied() {
            // A lower rate than now (a robot's clamp caps from above, so it must apply this
            // one as asked), read back, then the old one again.
            let lower = ((p.value + p.min) / 2.0).round().max(p.min);
            let frame =
                CommandFrame { id: self.new_id(), command: Command::SetParam { id: p.id, value: lower } };
            self.send(Downlink::Command(frame)).await;
            let (echo, done) = self.param_then_ack(frame.id, p.id).await;
            let (id, _) = self.command(Command::GetParam { id: p.id }).await;
            let (read, _) = self.param_then_ack(id, p.id).await;
            match (echo, done) {
                (Some(v), Some(AckStatus::Done)) if v == lower && read == Some(v) => {
                    ev.push(format!("SetParam telemetry_rate_hz {lower} → Param {v}, Done; GetParam {v}"))
                }
                (e, d) => bad.push(format!(
                    "SetParam telemetry_rate_hz {lower} (from {}): Param {}, final {}; GetParam then {}",
                    p.value,
                    e.map_or("missing".into(), |v| v.to_string()),
                    d.map_or("none".into(), |s| ack_text(&s)),
                    read.map_or("missing".into(), |v| v.to_string())
                )),
            }
            let restore =
                CommandFrame { id: self.new_id(), command: Command::SetParam { id: p.id, value: p.value } };
            self.send(Downlink::Command(restore)).await;
            let (back, _) = self.param_then_ack(restore.id, p.id).await;
            ev.push(format!(
                "back to {} → Param {}",
                p.value,
                back.map_or("missing".into(), |v| v.to_string())
            ));
            let frame = restore;
            // P3: the same frame again: its Param is repeated before the ack, and it is a
            // duplicate.
            self.send(Downlink::Command(frame)).await;
            let (echo, again) = self.param_then_ack(frame.id, p.id).await;
            self.check(
                "P3",
                "5.6",
                "a resent SetParam repeats its Param",
                Some(echo.is_some() && again == Some(AckStatus::Done)),
                format!(
                    "resent id {}: Param {}, ack {}",
                    frame.id.0,
                    echo.map_or("missing".into(), |v| v.to_string()),
                    again.map_or("none".into(), |s| ack_text(&s))
                ),
            );
            let over = p.max + 1.0 + p.max.abs();
            let (id, _) = self.command(Command::SetParam { id: p.id, value: over }).await;
            match self.final_ack(id, Duration::from_secs(1)).await.0 {
                Some(AckStatus::Rejected(Reject::OutOfRange { field: Field::ParamValue, .. })) => {
                    ev.push(format!("{over} out_of_range(value)"))
                }
                other => bad.push(format!(
                    "SetParam telemetry_rate_hz {over}: {}",
                    other.map_or("none".into(), |s| ack_text(&s))
                )),
            }
        } else {
            bad.push("no telemetry_rate_hz to write".into());
        }
        if let Some(p) = table.values().find(|p| !p.writable).copied() {
            match self.read_only_refused(p).await {
                Ok(said) => ev.push(said),
                Err(said) => bad.push(said),
            }
        }
        self.check(
            "P2",
            "5.6",
            "SetParam answered Param as applied, then Done",
            Some(bad.is_empty()),
            if bad.is_empty() { ev.join("; ") } else { bad.join("; ") },
        );
    }

    /// A write of a read-only parameter is refused by name: what was seen, as evidence (`Err`
    /// if not refused so).
    async fn read_only_refused(&mut self, p: ParamValue) -> Result<String, String> {
        let (id, _) = self.command(Command::SetParam { id: p.id, value: p.value }).await;
        match self.final_ack(id, Duration::from_secs(1)).await.0 {
            Some(AckStatus::Rejected(Reject::ReadOnlyParam { id: r })) if r == p.id => {
                Ok(format!("read-only {} read_only_param", p.id.0))
            }
            other => Err(format!(
                "SetParam of read-only {}: {}",
                p.id.0,
                other.map_or("none".into(), |s| ack_text(&s))
            )),
        }
    }

    /// A `Param` for `param` and the final ack for `id`: the value, if it came before the ack.
    pub(super) async fn param_then_ack(
        &mut self,
        id: CommandId,
        param: ParamId,
    ) -> (Option<f32>, Option<AckStatus>) {
        let mut value = None;
        let got = self
            .wait_for(Duration::from_secs(1), |m| match m {
                Uplink::Param(p) if p.id == param => {
                    value = Some(p.value);
                    None
                }
                Uplink::Ack(a) if a.id == id && a.status.is_final() => Some(a.status),
                _ => None,
            })
            .await;
        (value, got.map(|(_, s)| s))
    }

    /// C6 (out of range), every command's limits named by field.
    pub(super) async fn out_of_range(&mut self) {
        let cases: [(Command, Field); 7] = [
            (Command::Drive { velocity_m_s: 1.0 }, Field::VelocityMS),
            (Command::Drive { velocity_m_s: f32::NAN }, Field::VelocityMS),
            (Command::SetArm { rpm: 5.0 }, Field::ArmRpm),
            (Command::SetJet { on: true, pressure_pa: 3.0e8 }, Field::JetPressurePa),
            (
                Command::SetPreload { frame: WheelFrame::Front, target: PreloadTarget::CompressionM(0.5) },
                Field::PreloadCompressionM,
            ),
            (Command::SetBend { curvature_per_m: 0.9, centre_rad: 0.0 }, Field::BendCurvature),
            (Command::SetBend { curvature_per_m: 0.1, centre_rad: f32::NAN }, Field::BendCentreRad),
        ];
        let mut bad = Vec::new();
        let mut ok = Vec::new();
        for (c, field) in cases {
            let (id, _) = self.command(c).await;
            match self.final_ack(id, Duration::from_secs(1)).await.0 {
                Some(AckStatus::Rejected(Reject::OutOfRange { field: f, .. })) if f == field => {
                    ok.push(field.name())
                }
                other => bad.push(format!(
                    "{} expected out_of_range({}), got {}",
                    crate::control_task::command_name(&c),
                    field.name(),
                    other.map_or("nothing".into(), |s| match s {
                        AckStatus::Rejected(Reject::OutOfRange { field: f, .. }) =>
                            format!("out_of_range({})", f.name()),
                        s => ack_text(&s),
                    })
                )),
            }
        }
        let (v, _, _, _, _) = self.watch(Duration::from_millis(300)).await;
        if v > 1e-3 {
            bad.push(format!("the robot moved at {v} m/s"));
        }
        self.check(
            "C6",
            "5.3",
            "out-of-range values refused naming the field",
            Some(bad.is_empty()),
            if bad.is_empty() { format!("refused: {}", ok.join(", ")) } else { bad.join("; ") },
        );
    }
}
