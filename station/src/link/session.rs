//! The link task itself: connect with backoff, handshake, then one session at a time
//! (heartbeats, pings, silence, commands and their acks, telemetry and events) until the
//! session ends or the station stops.

use super::*;

/// How often the session's watchdog looks at the commands and the robot's silence.
const WATCHDOG: Duration = Duration::from_millis(50);

pub(super) struct Link {
    pub(super) connector: Box<dyn Connector>,
    pub(super) cfg: LinkConfig,
    pub(super) clock: Clock,
    pub(super) status: watch::Sender<LinkStatus>,
    pub(super) telemetry: watch::Sender<Option<TelemetrySample>>,
    pub(super) params: std::sync::Arc<watch::Sender<std::collections::BTreeMap<u16, ParamValue>>>,
    pub(super) shutdown: CancellationToken,
    /// Commands in flight, across sessions (ids keep increasing).
    pub(super) table: CommandTable<oneshot::Sender<CommandResult>>,
    pub(super) commands_rx: mpsc::Receiver<CommandRequest>,
    pub(super) beats_rx: mpsc::Receiver<()>,
    pub(super) events: broadcast::Sender<Event>,
    pub(super) tap: watch::Receiver<Option<Tap>>,
}

/// Why a session ended.
#[derive(Debug, thiserror::Error)]
enum SessionEnd {
    #[error("shutting down")]
    Shutdown,
    #[error("{0}")]
    Refused(#[from] Incompatible),
    #[error("{0}")]
    Lost(String),
}

type Stream = Framed<BoxedStream, StationCodec>;

impl Link {
    pub(super) async fn run(mut self) {
        let mut backoff = self.cfg.backoff_min;
        loop {
            self.set_state(LinkState::Connecting, None);
            self.status.send_modify(|s| s.attempts += 1);
            let opened = loop {
                tokio::select! {
                    _ = self.shutdown.cancelled() => return,
                    r = self.connector.connect() => break r,
                    Some((_, reply)) = self.commands_rx.recv() => { let _ = reply.send(CommandResult::LinkLost); }
                }
            };
            let end = match opened {
                Err(e) => SessionEnd::Lost(format!("cannot open {}: {e}", self.connector.describe())),
                Ok(stream) => {
                    let mut framed = Framed::new(stream, StationCodec::new());
                    let Err(end) = self.session(&mut framed, &mut backoff).await;
                    for (reply, result) in self.table.fail_all() {
                        let _ = reply.send(result);
                    }
                    let stats = self.table.stats();
                    self.status.send_modify(|s| s.commands = stats);
                    let c = framed.codec().counters();
                    self.status.send_modify(|s| {
                        s.publish_session(c);
                        add(&mut s.closed, &c);
                    });
                    end
                }
            };
            let delay = match end {
                SessionEnd::Shutdown => return,
                SessionEnd::Refused(e) => {
                    tracing::error!("link refused: {e}");
                    self.set_state(LinkState::Refused, Some(e.to_string()));
                    self.cfg.backoff_max
                }
                SessionEnd::Lost(why) => {
                    tracing::warn!("link down: {why}");
                    self.set_state(LinkState::Down, Some(why));
                    let d = backoff;
                    backoff = (backoff * 2).min(self.cfg.backoff_max);
                    d
                }
            };
            let pause = self.clock.sleep(delay);
            tokio::pin!(pause);
            loop {
                tokio::select! {
                    _ = self.shutdown.cancelled() => return,
                    _ = &mut pause => break,
                    Some((_, reply)) = self.commands_rx.recv() => { let _ = reply.send(CommandResult::LinkLost); }
                }
            }
        }
    }

    fn set_state(&self, state: LinkState, error: Option<String>) {
        let now = self.clock.now().as_secs_f64();
        self.status.send_modify(|s| {
            if s.state != state {
                s.state = state;
                s.state_since_s = now;
            }
            if error.is_some() {
                s.last_error = error;
            }
        });
    }

    /// Hand a frame to the recorder, re-encoded: for a good frame these are exactly the bytes
    /// on the wire (same envelope, same sequence number). One byte of direction (1 up, 0
    /// down), then the frame with its delimiter.
    fn tap<M: serde::Serialize>(&self, uplink: bool, env: &Envelope<M>) {
        let tap = self.tap.borrow();
        let Some(tap) = tap.as_ref() else { return };
        // (Encoded only for a recording, or a live client subscribed to the raw frames.)
        let live = tap.live.as_ref().filter(|l| l.wants(Topic::RawFrames));
        if tap.recorder.is_none() && live.is_none() {
            return;
        }
        let mut buf = [0u8; MAX_FRAME_LEN + 1];
        buf[0] = u8::from(uplink);
        if let Ok(n) = encode_frame(env, &mut buf[1..]) {
            let ns = tap.timeline.ns_at(self.clock.now());
            if let Some(l) = live {
                l.bytes(Topic::RawFrames, ns, buf[..=n].to_vec());
            }
            if let Some(r) = &tap.recorder {
                r.raw(Topic::RawFrames, ns, buf[..=n].to_vec());
            }
        }
    }

    async fn send(&self, framed: &mut Stream, msg: Downlink) -> Result<(), SessionEnd> {
        self.tap(false, &Envelope { seq: framed.codec().next_tx_seq(), msg: msg.clone() });
        // A transport that accepts no bytes for this long (clock time: on a paced clock the
        // bytes in flight hold it) is as good as cut.
        tokio::select! {
            r = framed.send(msg) => r.map_err(|e| SessionEnd::Lost(format!("write failed: {e}"))),
            _ = self.clock.sleep(self.cfg.timeout) => Err(SessionEnd::Lost("write stalled".into())),
        }
    }

    /// The link's last word to a robot it leaves: a stop, not waited for. The control task has
    /// stopped the robot already when the station stops as asked; when it did not (it died),
    /// the robot stops now rather than when its watchdog runs out.
    async fn last_word(&mut self, framed: &mut Stream) {
        let (reply, _) = oneshot::channel();
        let (frame, superseded) = self.table.submit(self.clock.now().as_secs_f64(), Command::Stop, reply);
        for (reply, result) in superseded {
            let _ = reply.send(result);
        }
        let _ = tokio::time::timeout(Duration::from_millis(200), framed.send(Downlink::Command(frame))).await;
    }

    async fn session(
        &mut self,
        framed: &mut Stream,
        backoff: &mut Duration,
    ) -> Result<Infallible, SessionEnd> {
        let ack = self.handshake(framed).await?;
        *backoff = self.cfg.backoff_min;
        let mut last_rx = self.clock.now();
        self.status.send_modify(|s| {
            s.sessions += 1;
            s.last_error = None;
            s.last_rx_s = Some(last_rx.as_secs_f64());
        });
        // A new session may be a restarted robot with other values: read them afresh.
        self.params.send_modify(std::collections::BTreeMap::clear);
        self.set_state(LinkState::Up, None);
        tracing::info!(
            "link up: {} (robot v{}, schema {})",
            self.connector.describe(),
            ack.version,
            ack.schema
        );

        let mut heartbeat = self.clock.interval(self.cfg.heartbeat);
        let mut watchdog = self.clock.interval(WATCHDOG);
        // On a paced clock (`--sim`), time waits for this loop's next watchdog round.
        let keeper = self.clock.keeper();
        keeper.owe_next(WATCHDOG);
        let mut beats: u32 = 0;
        let mut next_ping = PingId(0);
        let mut last_round_s = self.clock.now().as_secs_f64();
        loop {
            tokio::select! {
                _ = self.shutdown.cancelled() => {
                    self.last_word(framed).await;
                    return Err(SessionEnd::Shutdown);
                }
                _ = heartbeat.tick(), if !self.cfg.external_heartbeat => {
                    self.beat(framed, &mut beats, &mut next_ping).await?;
                }
                Some(()) = self.beats_rx.recv(), if self.cfg.external_heartbeat => {
                    self.beat(framed, &mut beats, &mut next_ping).await?;
                }
                Some((command, reply)) = self.commands_rx.recv() => {
                    let (frame, superseded) = self.table.submit(self.clock.now().as_secs_f64(), command, reply);
                    for (reply, result) in superseded {
                        tracing::info!("{result}");
                        let _ = reply.send(result);
                    }
                    self.send(framed, Downlink::Command(frame)).await?;
                }
                _ = watchdog.tick() => {
                    keeper.owe_next(WATCHDOG);
                    self.watchdog(framed, &mut last_round_s, last_rx).await?;
                }
                frame = framed.next() => match frame {
                    None => return Err(SessionEnd::Lost("closed by the robot".into())),
                    Some(Err(e)) => return Err(SessionEnd::Lost(format!("read failed: {e}"))),
                    Some(Ok(Err(e))) => tracing::debug!("dropped frame: {e}"),
                    Some(Ok(Ok(env))) => {
                        last_rx = self.clock.now();
                        self.tap(true, &env);
                        self.on_message(last_rx, env.msg);
                    }
                },
            }
        }
    }

    /// Hello, and the robot's HelloAck within the handshake timeout (anything else before it
    /// is ignored, counted by the codec); refused if the robot is not compatible.
    async fn handshake(&mut self, framed: &mut Stream) -> Result<HelloAck, SessionEnd> {
        let clock = self.clock;
        let hello_at = clock.now();
        self.send(framed, Downlink::Hello(Hello::ours())).await?;
        let deadline = clock.sleep(self.cfg.handshake_timeout);
        tokio::pin!(deadline);
        let ack = loop {
            tokio::select! {
                _ = self.shutdown.cancelled() => return Err(SessionEnd::Shutdown),
                _ = &mut deadline => return Err(SessionEnd::Lost(format!(
                    "no handshake reply within {:.1} s", self.cfg.handshake_timeout.as_secs_f64()))),
                frame = framed.next() => match frame {
                    None => return Err(SessionEnd::Lost("closed during handshake".into())),
                    Some(Err(e)) => return Err(SessionEnd::Lost(format!("read failed: {e}"))),
                    Some(Ok(Ok(Envelope { msg: Uplink::HelloAck(ack), .. }))) => {
                        // The connection's first round trip, one of the estimator's three
                        // sources (WIRE.md, "Resends"): the commands sent at once after the
                        // handshake (the restored preload, …) already wait as long as the link
                        // needs.
                        self.table.observe_rtt(clock.now().saturating_sub(hello_at).as_secs_f64());
                        break ack;
                    }
                    Some(Ok(_)) => {}
                },
            }
        };
        self.status
            .send_modify(|s| s.peer = Some(PeerInfo { protocol_version: ack.version, schema: ack.schema }));
        check_hello_ack(&ack)?;
        Ok(ack)
    }

    /// A watchdog round: commands resent or failed, and the robot's silence judged.
    async fn watchdog(
        &mut self,
        framed: &mut Stream,
        last_round_s: &mut f64,
        last_rx: Micros,
    ) -> Result<(), SessionEnd> {
        let now_s = self.clock.now().as_secs_f64();
        // A round long after the last one: the station itself was away (not scheduled: a loaded
        // machine), and frames it has not read yet are not the robot's silence (the select may
        // pick this round before a read that is ready too). The silence is judged from the next
        // round, 50 ms on.
        let away = now_s - *last_round_s > self.cfg.timeout.as_secs_f64() / 2.0;
        *last_round_s = now_s;
        if away {
            tracing::debug!("the link's watchdog ran late: silence judged next round");
            return Ok(());
        }
        let (resend, failed) = self.table.poll(now_s);
        for (reply, result) in failed {
            tracing::warn!("command without a final answer: {result}");
            let _ = reply.send(result);
        }
        for frame in resend {
            self.send(framed, Downlink::Command(frame)).await?;
        }
        let silent = self.clock.now().saturating_sub(last_rx);
        if silent.as_secs_f64() > self.cfg.timeout.as_secs_f64() {
            return Err(SessionEnd::Lost(format!(
                "no frames from the robot for {:.2} s",
                silent.as_secs_f64()
            )));
        }
        Ok(())
    }

    /// Send a heartbeat (and every few, a ping), and publish the counters.
    async fn beat(
        &mut self,
        framed: &mut Stream,
        beats: &mut u32,
        next_ping: &mut PingId,
    ) -> Result<(), SessionEnd> {
        let now = self.clock.now();
        self.send(framed, Downlink::Heartbeat(StationHeartbeat { station_time: now })).await?;
        *beats = beats.wrapping_add(1);
        if beats.is_multiple_of(self.cfg.ping_every) {
            *next_ping = PingId(next_ping.0.wrapping_add(1));
            self.send(framed, Downlink::Ping(Ping { id: *next_ping, station_time: now })).await?;
        }
        let c = framed.codec().counters();
        let stats = self.table.stats();
        self.status.send_modify(|s| {
            s.publish_session(c);
            s.commands = stats;
        });
        Ok(())
    }

    fn on_message(&mut self, now: Micros, msg: Uplink) {
        match msg {
            Uplink::Telemetry(t) => {
                if let Some(tap) = self.tap.borrow().as_ref() {
                    let ns = tap.timeline.ns_at(now);
                    if let Some(r) = &tap.recorder {
                        r.telemetry(ns, &t);
                    }
                    if let Some(l) = &tap.live {
                        l.telemetry(ns, &t);
                    }
                }
                let count = self.telemetry.borrow().map_or(0, |s| s.count) + 1;
                self.telemetry.send_replace(Some(TelemetrySample { telemetry: t, received: now, count }));
            }
            Uplink::Heartbeat(h) => self.status.send_modify(|s| {
                s.robot_mode = Some(h.mode);
                s.robot_failsafes = Some(h.failsafes);
                s.last_rx_s = Some(now.as_secs_f64());
            }),
            Uplink::Pong(p) => {
                let rtt = now.saturating_sub(p.station_time).as_secs_f64();
                self.table.observe_rtt(rtt);
                let offset = p.robot_time.as_secs_f64() - (p.station_time.as_secs_f64() + rtt / 2.0);
                self.status.send_modify(|s| {
                    // (To the microsecond: `0.06`, not `0.060000000000000005`.)
                    s.rtt_ms = Some(crate::views::at(rtt * 1e3, 1e-3));
                    s.clock_offset_ms = Some(offset * 1e3);
                });
            }
            Uplink::Event(e) => {
                tracing::info!("robot event ({}): {}", e.severity.name(), e.kind);
                let _ = self.events.send(e);
            }
            Uplink::HelloAck(_) => tracing::warn!("unexpected HelloAck on an open link"),
            Uplink::Ack(a) => {
                if let Some((reply, result)) = self.table.on_ack(now.as_secs_f64(), &a) {
                    let _ = reply.send(result);
                }
            }
            // The robot sends `Param` before the command's `Done`, so a caller that waited for
            // the command finds the value here.
            Uplink::Param(p) => {
                self.params.send_modify(|m| {
                    m.insert(p.id.0, p);
                });
            }
        }
        if !matches!(msg, Uplink::Heartbeat(_)) {
            // Read by whoever looks; nobody is woken for it (a flood would wake them all for
            // every frame).
            self.status.send_if_modified(|s| {
                s.last_rx_s = Some(now.as_secs_f64());
                false
            });
        }
    }
}

pub(super) fn add(total: &mut LinkCounters, c: &LinkCounters) {
    total.frames_rx += c.frames_rx;
    total.frames_tx += c.frames_tx;
    total.bytes_rx += c.bytes_rx;
    total.bytes_tx += c.bytes_tx;
    total.crc_errors += c.crc_errors;
    total.framing_errors += c.framing_errors;
    total.decode_errors += c.decode_errors;
    total.oversize += c.oversize;
    total.seq_gaps += c.seq_gaps;
    total.frames_lost += c.frames_lost;
}
