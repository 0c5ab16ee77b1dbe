//! `station conformance --link LINK [--json]`: plays the station's side of the tether against a
//! robot (serial or TCP) and checks every rule of `protocol/WIRE.md` that a station can observe,
//! each by the id WIRE.md gives it (H1, C5, S1, …). It prints a table (rule, section, result,
//! evidence: frames seen, times) or, with `--json`, one JSON document; the exit code is 0 only
//! if no rule failed.
//!
//! It moves the robot a few centimetres (at most 3 m/min for about a second) and runs its arm
//! briefly with the jet off; it ends with the robot stopped, the arm and the jet off, and the
//! failsafes it raised cleared (`link_loss` comes back once the tester hangs up, as it must).
//!
//! The tester writes its own frames (so it can send a broken CRC, an oversize frame, an id out
//! of order) and reads through the protocol crate's codec; every check waits for its event with
//! a timeout, never a bare sleep.

use futures::StreamExt;
use protocol::codec::StationCodec;
use protocol::transport::{self, LinkAddr};
use protocol::*;
use serde::Serialize;
use std::time::Duration;
use tokio::io::AsyncWriteExt;
use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_util::codec::FramedRead;

/// The outcome of one rule.
#[derive(Debug, Clone, Serialize)]
pub struct Check {
    /// WIRE.md's rule id (`S1`), or the section's name for the framing rules.
    pub rule: &'static str,
    /// WIRE.md's section.
    pub section: &'static str,
    /// What the rule says, in a few words.
    pub name: &'static str,
    /// `pass`, `fail` or `skipped`.
    pub result: &'static str,
    /// What was seen: frames, times.
    pub evidence: String,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The link tested.
    pub link: String,
    /// The protocol version and fingerprint the tester speaks.
    pub protocol_version: u16,
    /// Hex fingerprint.
    pub schema: String,
    /// Rules checked.
    pub checks: Vec<Check>,
    /// Rules that failed.
    pub failed: usize,
    /// Rules that passed.
    pub passed: usize,
    /// Rules that could not be judged (said why).
    pub skipped: usize,
}

/// Run the tester; `Err` only if the link cannot be opened at all.
pub async fn run(link: &LinkAddr) -> std::io::Result<Report> {
    let stream = transport::connect(link).await?;
    let (r, w) = tokio::io::split(stream);
    let (tx, rx) = mpsc::unbounded_channel();
    let reader = tokio::spawn(async move {
        let mut frames = FramedRead::new(r, StationCodec::new());
        while let Some(item) = frames.next().await {
            match item {
                Ok(Ok(env)) => {
                    if tx.send((Instant::now(), env)).is_err() {
                        return;
                    }
                }
                Ok(Err(_)) => {} // a broken frame from the robot: counted nowhere, acted on never
                Err(_) => return,
            }
        }
    });
    let mut t = Tester {
        w: Box::new(w),
        rx,
        log: Vec::new(),
        seq: 0,
        next_id: 1,
        t0: Instant::now(),
        beating: false,
        last_beat: None,
        checks: Vec::new(),
        link_timeout_s: 1.5,
        held: Failsafes::NONE,
    };
    t.all().await;
    reader.abort();
    let failed = t.checks.iter().filter(|c| c.result == "fail").count();
    let passed = t.checks.iter().filter(|c| c.result == "pass").count();
    let skipped = t.checks.len() - failed - passed;
    Ok(Report {
        link: link.to_string(),
        protocol_version: PROTOCOL_VERSION,
        schema: SCHEMA_FINGERPRINT.to_string(),
        checks: t.checks,
        failed,
        passed,
        skipped,
    })
}

/// The report as a table for a terminal.
pub fn table(r: &Report) -> String {
    let mut out = format!(
        "conformance of {} to WIRE.md v{} (schema {})\n\n{:<5} {:<8} {:<6} {:<44} evidence\n",
        r.link, r.protocol_version, r.schema, "rule", "section", "result", "what"
    );
    for c in &r.checks {
        out.push_str(&format!(
            "{:<7} {:<7} {:<6} {:<56} {}\n",
            c.rule, c.section, c.result, c.name, c.evidence
        ));
    }
    out.push_str(&format!("\n{} passed, {} failed, {} skipped\n", r.passed, r.failed, r.skipped));
    out
}

type Writer = Box<dyn tokio::io::AsyncWrite + Send + Unpin>;

struct Tester {
    w: Writer,
    rx: mpsc::UnboundedReceiver<(Instant, Envelope<Uplink>)>,
    /// Everything received, with its arrival time.
    log: Vec<(Instant, Envelope<Uplink>)>,
    seq: u32,
    next_id: u32,
    t0: Instant,
    /// Station heartbeats are being sent (every 200 ms while waiting).
    beating: bool,
    last_beat: Option<Instant>,
    checks: Vec<Check>,
    /// The robot's `link_timeout_s`, as it reports it.
    link_timeout_s: f64,
    /// Failsafes the robot held after the tester's first clear (a cause that persists: a wet
    /// leak sensor): the checks that need motion are not judged then.
    held: Failsafes,
}

const BEAT: Duration = Duration::from_millis(200);
/// How long an "at once" answer may take here (waited for up to four times this on a busy
/// host): the station's shortest resend (C3 asks 50 ms of
/// the robot; the line and a loaded host take the rest).
const AT_ONCE: Duration = Duration::from_millis(250);

fn ms(d: Duration) -> String {
    format!("{:.0} ms", d.as_secs_f64() * 1e3)
}

fn ack_text(s: &AckStatus) -> String {
    match s {
        AckStatus::Accepted => "Accepted".into(),
        AckStatus::InProgress => "InProgress".into(),
        AckStatus::Done => "Done".into(),
        AckStatus::Rejected(Reject::Superseded { by }) => format!("Rejected(superseded by {})", by.0),
        AckStatus::Rejected(r) => format!("Rejected({})", r.name()),
    }
}

impl Tester {
    fn now_micros(&self) -> Micros {
        Micros::from_secs_f64(self.t0.elapsed().as_secs_f64())
    }

    fn check(
        &mut self,
        rule: &'static str,
        section: &'static str,
        name: &'static str,
        ok: Option<bool>,
        evidence: String,
    ) {
        let result = match ok {
            Some(true) => "pass",
            Some(false) => "fail",
            None => "skipped",
        };
        self.checks.push(Check { rule, section, name, result, evidence });
    }

    async fn write_raw(&mut self, bytes: &[u8]) {
        let _ = self.w.write_all(bytes).await;
        let _ = self.w.flush().await;
    }

    fn frame(&mut self, msg: Downlink) -> Vec<u8> {
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(&Envelope { seq: Seq(self.seq), msg }, &mut buf).expect("a downlink frame fits");
        self.seq = self.seq.wrapping_add(1);
        buf[..n].to_vec()
    }

    async fn send(&mut self, msg: Downlink) -> Instant {
        let f = self.frame(msg);
        self.write_raw(&f).await;
        Instant::now()
    }

    fn new_id(&mut self) -> CommandId {
        let id = CommandId(self.next_id);
        self.next_id += 1;
        id
    }

    async fn command(&mut self, command: Command) -> (CommandId, Instant) {
        let id = self.new_id();
        let at = self.send(Downlink::Command(CommandFrame { id, command })).await;
        (id, at)
    }

    /// Wait up to `within` for a message that `pred` picks, sending heartbeats meanwhile when
    /// beating; every message is logged.
    async fn wait_for<T>(
        &mut self,
        within: Duration,
        mut pred: impl FnMut(&Uplink) -> Option<T>,
    ) -> Option<(Instant, T)> {
        let deadline = Instant::now() + within;
        loop {
            if self.beating && self.last_beat.is_none_or(|b| b.elapsed() >= BEAT) {
                let now = self.now_micros();
                self.send(Downlink::Heartbeat(StationHeartbeat { station_time: now })).await;
                self.last_beat = Some(Instant::now());
            }
            let next_beat = match (self.beating, self.last_beat) {
                (true, Some(b)) => (b + BEAT).min(deadline),
                _ => deadline,
            };
            tokio::select! {
                m = self.rx.recv() => match m {
                    None => {
                        tokio::time::sleep_until(next_beat).await;
                        if Instant::now() >= deadline { return None; }
                    }
                    Some((at, env)) => {
                        let hit = pred(&env.msg);
                        self.log.push((at, env));
                        if let Some(v) = hit { return Some((at, v)); }
                    }
                },
                _ = tokio::time::sleep_until(next_beat) => {
                    if Instant::now() >= deadline { return None; }
                }
            }
        }
    }

    /// Let `d` pass (heartbeats go on when beating), logging what arrives.
    async fn idle(&mut self, d: Duration) {
        let _ = self.wait_for(d, |_| None::<()>).await;
    }

    /// The next ack for `id` within `within`.
    async fn ack(&mut self, id: CommandId, within: Duration) -> Option<(Instant, AckStatus)> {
        self.wait_for(within, |m| match m {
            Uplink::Ack(a) if a.id == id => Some(a.status),
            _ => None,
        })
        .await
    }

    /// The final ack for `id` within `within`, and every ack seen for it on the way.
    async fn final_ack(&mut self, id: CommandId, within: Duration) -> (Option<AckStatus>, Vec<AckStatus>) {
        let deadline = Instant::now() + within;
        let mut seen = Vec::new();
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            match self.ack(id, left).await {
                Some((_, s)) => {
                    seen.push(s);
                    if s.is_final() {
                        return (Some(s), seen);
                    }
                }
                None => break,
            }
        }
        (None, seen)
    }

    /// The latest telemetry within `within`.
    async fn telemetry(&mut self, within: Duration) -> Option<Telemetry> {
        self.wait_for(within, |m| match m {
            Uplink::Telemetry(t) => Some(*t),
            _ => None,
        })
        .await
        .map(|(_, t)| t)
    }

    /// Watch telemetry for `d`: the highest |speed|, arm rpm and jet pressure seen, and the
    /// failsafes of the last sample.
    async fn watch(&mut self, d: Duration) -> (f32, f32, f32, Option<Failsafes>, usize) {
        let from = self.log.len();
        self.idle(d).await;
        let (mut v, mut arm, mut jet, mut fs, mut n) = (0f32, 0f32, 0f32, None, 0);
        for (_, e) in &self.log[from..] {
            if let Uplink::Telemetry(t) = &e.msg {
                v = v.max(t.speed_m_s.abs());
                arm = arm.max(t.arm_rpm);
                jet = jet.max(t.jet_pressure_pa);
                fs = Some(t.failsafes);
                n += 1;
            }
        }
        (v, arm, jet, fs, n)
    }

    /// The robot's latched failsafes as its next heartbeat or telemetry says.
    async fn failsafes(&mut self, within: Duration) -> Option<Failsafes> {
        self.wait_for(within, |m| match m {
            Uplink::Telemetry(t) => Some(t.failsafes),
            Uplink::Heartbeat(h) => Some(h.failsafes),
            _ => None,
        })
        .await
        .map(|(_, f)| f)
    }

    /// The robot's failsafes once its heartbeat or telemetry shows `bits` latched (within
    /// `within`), else the last it showed: a sample produced before the command took effect
    /// may still arrive after its ack (answers overtake queued telemetry, O1).
    async fn latched(&mut self, bits: Failsafes, within: Duration) -> Option<Failsafes> {
        let mut last = None;
        let got = self
            .wait_for(within, |m| {
                let f = match m {
                    Uplink::Telemetry(t) => t.failsafes,
                    Uplink::Heartbeat(h) => h.failsafes,
                    _ => return None,
                };
                last = Some(f);
                f.contains(bits).then_some(f)
            })
            .await;
        got.map(|(_, f)| f).or(last)
    }

    /// Bring the robot to a stand and wait for it (a Stop's final ack).
    async fn stop_and_wait(&mut self) -> Option<AckStatus> {
        let (id, _) = self.command(Command::Stop).await;
        self.final_ack(id, Duration::from_secs(10)).await.0
    }

    async fn all(&mut self) {
        if !self.handshake().await {
            return;
        }
        self.ping().await;
        self.params().await;
        self.out_of_range().await;
        self.duplicates().await;
        self.supersession().await;
        self.slot_supersession().await;
        self.overtaken_and_stop().await;
        self.failsafe().await;
        self.bend().await;
        self.framing().await;
        self.watchdog().await;
        self.rehandshake().await;
        self.leave_safe().await;
        self.whole_run();
    }

    /// H1, H2, W3, Q1.
    async fn handshake(&mut self) -> bool {
        // A Hello of another version first: refused, and nothing acted on before a good one.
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
        // Before a good handshake: a command, a ping and heartbeats are not acted on, and the
        // watchdog is not armed by them (W3, on a freshly booted robot).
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
        if !ack.accepted {
            return false;
        }
        // A freshly booted robot says Boot after its first accepted handshake; its watchdog
        // was not armed during the silence above, so it holds no link_loss.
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
        // Start from a known state: standing, nothing latched that a clear can clear.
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
        true
    }

    /// The checks that need motion cannot be judged while the robot holds a failsafe (F1
    /// refuses their first step): say so instead of failing the robot.
    fn skip_if_held(&mut self, rule: &'static str, section: &'static str, name: &'static str) -> bool {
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
    async fn ping(&mut self) {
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
    async fn params(&mut self) {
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

        // P2: a write of the current value comes back as applied; out of range and read only
        // are refused by name.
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
            let (id, _) = self.command(Command::SetParam { id: p.id, value: p.value }).await;
            match self.final_ack(id, Duration::from_secs(1)).await.0 {
                Some(AckStatus::Rejected(Reject::ReadOnlyParam { id: r })) if r == p.id => {
                    ev.push(format!("read-only {} read_only_param", p.id.0))
                }
                other => bad.push(format!(
                    "SetParam of read-only {}: {}",
                    p.id.0,
                    other.map_or("none".into(), |s| ack_text(&s))
                )),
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

    /// A `Param` for `param` and the final ack for `id`: the value, if it came before the ack.
    async fn param_then_ack(&mut self, id: CommandId, param: ParamId) -> (Option<f32>, Option<AckStatus>) {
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
    async fn out_of_range(&mut self) {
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

    /// C5: a resent id is not executed again; its latest ack is repeated. The command whose
    /// second execution would show: a `ClearFailsafe` resent after a newer e-stop must not
    /// clear it (nor may a robot that executes duplicates hide behind S3: a clear has no slot).
    async fn duplicates(&mut self) {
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
    async fn supersession(&mut self) {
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
    async fn slot_supersession(&mut self) {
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
    async fn overtaken_and_stop(&mut self) {
        if self.skip_if_held("C7", "5.3", "a Stop overtaken by a newer Drive ends Superseded") {
            self.skip_if_held("C3", "5.3", "a Stop while moving: Accepted at once, Done at a stand");
            self.stop_at_a_stand().await;
            return;
        }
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
        // C3: a Stop while moving is Accepted at once and Done at a stand.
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
        // Done means standing: the next telemetry after it shows no speed.
        let after = match done_at {
            Some(_) => self.telemetry(Duration::from_secs(1)).await.map(|t| t.speed_m_s.abs()),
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
                "Stop id {}: first {} after {}; final {}; speed in the next telemetry {}{}",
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
    async fn stop_at_a_stand(&mut self) {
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

    /// F1, F3, F4, C6 (out of range before failsafe).
    async fn failsafe(&mut self) {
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
        // C6: out of range wins over the failsafe.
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
        // F4: clear it (and a bit that is not latched, ignored).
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
    async fn bend(&mut self) {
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
    async fn framing(&mut self) {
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
    async fn watchdog(&mut self) {
        let limit = self.link_timeout_s;
        let now_latched = self.failsafes(Duration::from_secs(1)).await;
        if now_latched.is_some_and(|f| f.contains(Failsafes::LINK_LOSS)) {
            let why = "not judged: link_loss was latched before the silence (a clear did not clear it)";
            self.check("W4", "5.8", "no heartbeat for link_timeout_s latches link_loss", None, why.into());
            self.check("W2", "5.8", "only heartbeats feed the watchdog", None, why.into());
            return;
        }
        self.beating = false;
        let now = self.now_micros();
        let last = self.send(Downlink::Heartbeat(StationHeartbeat { station_time: now })).await;
        // Pings every 200 ms meanwhile: they must not feed the watchdog (W2).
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
        // F4: link_loss has no cause once a command arrives.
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
    async fn rehandshake(&mut self) {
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
    async fn leave_safe(&mut self) {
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

    /// C2, W1, Q2 over the whole run.
    fn whole_run(&mut self) {
        use std::collections::BTreeMap;
        // C2: every id's acks follow one of the allowed sequences (a resend's repeated ack
        // repeats the latest one, so a repeated Done or Accepted is allowed).
        let mut by_id: BTreeMap<u32, Vec<AckStatus>> = BTreeMap::new();
        for (_, e) in &self.log {
            if let Uplink::Ack(a) = &e.msg {
                by_id.entry(a.id.0).or_default().push(a.status);
            }
        }
        let mut bad = Vec::new();
        for (id, acks) in &by_id {
            let mut finished: Option<AckStatus> = None;
            for s in acks {
                match (finished, s) {
                    (Some(f), s) if *s != f => {
                        bad.push(format!("id {id}: {} after the final {}", ack_text(s), ack_text(&f)));
                        break;
                    }
                    (Some(_), _) => {}
                    (None, s) if s.is_final() => finished = Some(*s),
                    (None, _) => {}
                }
            }
        }
        self.check(
            "C2",
            "5.3",
            "every id's acks follow an allowed sequence",
            Some(bad.is_empty()),
            if bad.is_empty() {
                format!("{} ids, {} acks", by_id.len(), by_id.values().map(Vec::len).sum::<usize>())
            } else {
                bad.join("; ")
            },
        );
        // W1: heartbeats at most 1.5 periods apart, as the robot sends them: judged on the
        // robot's own clock in each heartbeat (`robot_time`), so the line's and this host's
        // delays are not counted against it; 95 % of the gaps within 300 ms, none over 550 ms.
        let beats: Vec<f64> = self
            .log
            .iter()
            .filter_map(|(_, e)| match &e.msg {
                Uplink::Heartbeat(h) => Some(h.robot_time.as_secs_f64()),
                _ => None,
            })
            .collect();
        let mut gaps: Vec<f64> = beats.windows(2).map(|w| w[1] - w[0]).filter(|g| *g >= 0.0).collect();
        gaps.sort_by(f64::total_cmp);
        let p95 = gaps.get(gaps.len().saturating_sub(1) * 95 / 100).copied();
        let worst = gaps.last().copied();
        let arrived: Vec<Instant> =
            self.log.iter().filter(|(_, e)| matches!(e.msg, Uplink::Heartbeat(_))).map(|(t, _)| *t).collect();
        let arrival_worst = arrived.windows(2).map(|w| w[1] - w[0]).max();
        self.check(
            "W1",
            "5.8",
            "robot heartbeats every 200 ms (≤ 300 ms apart)",
            Some(p95.is_some_and(|g| g <= 0.3) && worst.is_some_and(|g| g <= 0.55)),
            format!(
                "{} heartbeats; by the robot's clock 95 % of the gaps within {}, the longest {} (arriving here: the longest {})",
                beats.len(),
                p95.map_or("-".into(), |g| ms(Duration::from_secs_f64(g))),
                worst.map_or("-".into(), |g| ms(Duration::from_secs_f64(g))),
                arrival_worst.map_or("-".into(), ms)
            ),
        );
        // Q1/Q2: the robot's own numbering has no gaps on this link.
        let mut gaps = 0u64;
        let mut resets = 0u64;
        for w in self.log.windows(2) {
            let n = w[1].1.seq.0.wrapping_sub(w[0].1.seq.0.wrapping_add(1));
            if n == 0 {
                continue;
            }
            if n < 1 << 31 { gaps += u64::from(n) } else { resets += 1 }
        }
        self.check(
            "Q1",
            "5.2",
            "the robot's seq counts +1 per frame",
            Some(gaps == 0 && resets == 0),
            format!("{} frames, {gaps} missing, {resets} jumps back", self.log.len()),
        );
    }
}
