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

mod commands;
mod run;
mod safety;
mod session;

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

    /// A telemetry sample the robot took after now: answers go before telemetry (WIRE.md O1),
    /// so the next sample to arrive may be one taken before an answer just read. Judged by the
    /// robot's clock: a sample at or after the robot time of the next heartbeat (an answer,
    /// sent after what was read before it).
    async fn telemetry_taken_after(&mut self, within: Duration) -> Option<Telemetry> {
        let deadline = Instant::now() + within;
        let (_, since) = self
            .wait_for(within, |m| match m {
                Uplink::Heartbeat(h) => Some(h.robot_time),
                _ => None,
            })
            .await?;
        let left = deadline.saturating_duration_since(Instant::now());
        self.wait_for(left, |m| match m {
            Uplink::Telemetry(t) if t.robot_time >= since => Some(*t),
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
}
