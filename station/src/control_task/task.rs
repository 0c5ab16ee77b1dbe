//! The control task's loop: one method per thing it waits for (the control period, a winch
//! reading, robot commands ending, telemetry, the link's state, an operator's request), then
//! the clean stop. [`super::start`] builds it.

use super::*;
use std::sync::Arc;

/// Where the loop's outputs are published.
pub(super) struct Published {
    pub(super) snapshot: watch::Sender<Snapshot>,
    /// Counts the snapshots published.
    pub(super) seq: Arc<std::sync::atomic::AtomicU64>,
    pub(super) run: watch::Sender<Option<RunId>>,
    pub(super) started: watch::Sender<Option<RunId>>,
    pub(super) alarms: watch::Sender<AlarmLog>,
}

/// The control task: the core, its books, and the I/O it does for them.
pub(super) struct ControlTask {
    pub(super) core: Core,
    pub(super) books: Books,
    pub(super) link: LinkHandle,
    pub(super) clock: Clock,
    pub(super) setpoint: Option<watch::Sender<Option<WinchSetpoint>>>,
    pub(super) reset: Option<mpsc::Sender<()>>,
    pub(super) published: Published,
    pub(super) stats: Arc<LoopStats>,
    /// Robot commands in flight, and who waits for them.
    pub(super) in_flight: FuturesUnordered<InFlight>,
    /// The link was up when last seen.
    pub(super) was_up: bool,
    /// When the last control period began (station clock, s).
    pub(super) last_tick_s: f64,
    /// The period in progress: its wall-clock start, and whether it began late.
    pub(super) tick_started: Option<(std::time::Instant, bool)>,
}

/// What the loop waits on (besides the task's own state).
pub(super) struct Waits {
    pub(super) ops: mpsc::Receiver<Request>,
    pub(super) readings: Option<mpsc::Receiver<WinchReading>>,
    pub(super) written: Option<watch::Receiver<Option<WinchSetpoint>>>,
    pub(super) heartbeat: Duration,
    pub(super) shutdown: CancellationToken,
}

impl ControlTask {
    /// Run until `shutdown`, then stop cleanly (see [`super::start`]).
    pub(super) async fn run(mut self, mut waits: Waits) {
        let link = self.link.clone();
        let mut telemetry = link.telemetry.clone();
        let mut status = link.status.clone();
        let mut robot_events = link.robot_events();
        let mut tick = self.clock.interval(PERIOD);
        // On a paced clock (`--sim`), time waits for the control loop's next period.
        let keeper = self.clock.keeper();
        keeper.owe_next(PERIOD);
        let mut beat = self.clock.interval(waits.heartbeat);
        loop {
            let input = tokio::select! {
                _ = waits.shutdown.cancelled() => break,
                _ = beat.tick() => {
                    link.heartbeat();
                    continue;
                }
                _ = tick.tick() => {
                    keeper.owe_next(PERIOD);
                    self.period_begins()
                }
                Some(r) = next_reading(&mut waits.readings) => self.winch_reading(r),
                Some((ended, reply)) = self.in_flight.next(), if !self.in_flight.is_empty() => {
                    self.commands_ended(ended, reply).await;
                    continue;
                }
                Ok(()) = telemetry.changed() => {
                    let sample = *telemetry.borrow_and_update();
                    match sample {
                        Some(s) => self.telemetry(&s),
                        None => continue,
                    }
                }
                Ok(()) = status.changed() => {
                    let up = status.borrow_and_update().state == LinkState::Up;
                    if up == self.was_up {
                        continue;
                    }
                    self.was_up = up;
                    if up { Input::LinkUp } else { Input::LinkDown }
                }
                ev = robot_events.recv() => {
                    if let Ok(e) = ev {
                        self.books.robot_event(&e, self.clock);
                    }
                    continue;
                }
                Some(req) = waits.ops.recv() => {
                    self.request(req).await;
                    continue;
                }
            };
            self.step(input).await;
        }
        // The loop is over: the clock no longer waits for it (the robot needs clock time to
        // come to a stand below).
        keeper.owe(None);
        self.stop(waits.written, beat).await;
    }

    /// The core's outputs carried out; robot commands among them join those in flight.
    async fn carry_out(&mut self, outs: Vec<Output>, reply: Option<oneshot::Sender<OpOutcome>>) {
        let mut io = Io {
            link: &self.link,
            setpoint: self.setpoint.as_ref(),
            reset: self.reset.as_ref(),
            alarms: &self.published.alarms,
            clock: self.clock,
        };
        if let Some(f) = io.carry_out(outs, &mut self.books, reply).await {
            self.in_flight.push(f);
        }
    }

    fn publish(&self) {
        let (p, books) = (&self.published, &self.books);
        p.snapshot.send_replace(self.core.snapshot());
        p.seq.fetch_add(1, std::sync::atomic::Ordering::Release);
        p.run.send_if_modified(|r| std::mem::replace(r, books.run) != books.run);
        p.started.send_if_modified(|r| std::mem::replace(r, books.last_started) != books.last_started);
    }

    /// A control period begins: what the core is told (a recorder or store change, or a tick).
    fn period_begins(&mut self) -> Input {
        let started = std::time::Instant::now();
        let now_s = self.clock.now().as_secs_f64();
        // Late: more than one and a half periods since the last tick began.
        let late = now_s - self.last_tick_s > PERIOD.as_secs_f64() * 1.5;
        self.last_tick_s = now_s;
        self.tick_started = Some((started, late));
        let books = &mut self.books;
        match books.rec.recorder.error() {
            Some(e) if !books.recorder_fault => {
                books.recorder_fault = true;
                Input::RecorderFault(e)
            }
            error => {
                // A recorder that writes again (a new file after space returned) raises its
                // alarm again the next time it fails.
                books.recorder_fault &= error.is_some();
                books
                    .store_news()
                    .or_else(|| books.recorder_losses().map(Input::RecordsLost))
                    .unwrap_or(Input::Tick)
            }
        }
    }

    fn winch_reading(&mut self, r: WinchReading) -> Input {
        if self.books.publishing(Topic::Winch) {
            let ns = self.books.ns(self.clock);
            self.books.publish(Topic::Winch, ns, &crate::recorder::WinchRecord::from(&r));
        }
        Input::Winch(r)
    }

    /// Robot commands of one batch ended: whoever waits is answered, and the core told each.
    async fn commands_ended(
        &mut self,
        ended: Vec<(Command, CommandResult)>,
        reply: Option<oneshot::Sender<OpOutcome>>,
    ) {
        let outcome = ended
            .iter()
            .find(|(_, r)| *r != CommandResult::Done)
            .map_or(OpOutcome::Done, |(c, r)| OpOutcome::Robot { command: *c, result: *r });
        if let Some(reply) = reply {
            let _ = reply.send(outcome);
        }
        for (cmd, result) in ended {
            self.books.command_ended(&cmd, &result, self.clock);
            if result != CommandResult::Done {
                tracing::warn!("{}: {result}", command_name(&cmd));
            }
            let outs = self.core.step(self.clock.now().as_secs_f64(), Input::CommandEnded(cmd, result));
            self.carry_out(outs, None).await;
        }
    }

    /// A telemetry sample: the run's one-second summary, when one is due, and the input.
    fn telemetry(&mut self, s: &crate::link::TelemetrySample) -> Input {
        let now_s = self.clock.now().as_secs_f64();
        let books = &mut self.books;
        if let Some(run_id) = books.run
            && now_s - books.last_summary_s >= 1.0
        {
            books.last_summary_s = now_s;
            let snap = self.core.snapshot();
            let t = &s.telemetry;
            let tr = snap.traction;
            books.rec.store.record(Record::Summary(SummaryRow {
                run_id,
                // The same instant as the one-second check above.
                at_ms: books.rec.timeline.ms_at_secs(now_s),
                // The core's chainage (odometry carried over robot restarts).
                chainage_m: tr.map_or(f64::from(t.odometry_m), |x| x.chainage_m),
                speed_m_min: f64::from(t.speed_m_s) * 60.0,
                tension_n: snap.winch.map(|w| w.tension_n),
                payout_m: snap.winch.map(|w| w.payout_m),
                traction_n: tr.map(|x| x.available_n),
                load_n: tr.map(|x| x.load_n),
                margin_n: tr.map(|x| x.margin_n),
                slip_ratio: f64::from(t.slip),
                pitch_deg: f64::from(t.pitch_rad).to_degrees(),
                roll_deg: f64::from(t.roll_rad).to_degrees(),
                supply_voltage_v: Some(f64::from(t.supply_voltage_v)),
                supply_power_w: Some(f64::from(t.supply_power_w)),
                arm_rpm: Some(f64::from(t.arm_rpm)),
                jet_pressure_bar: Some(f64::from(t.jet_pressure_pa) / 1e5),
            }));
        }
        Input::Telemetry(s.telemetry)
    }

    /// An operator's request: to the core, answered once the robot commands it led to end
    /// (at once with none; with the core's refusal if it refused).
    async fn request(&mut self, req: Request) {
        let (op, reply) = match req {
            Request::Op(op, reply) => (op, reply),
            Request::Observe(row, done) => {
                self.books.observation(row, self.clock.now());
                let _ = done.send(());
                return;
            }
            Request::Start { mission_id, steps, profile, reply } => {
                let now_s = self.clock.now().as_secs_f64();
                let (planned, outs) = self.core.operate(now_s, Operator::Plan(profile));
                self.carry_out(outs, None).await;
                if let Err(r) = planned {
                    let _ = reply.send(OpOutcome::Refused(r));
                    return;
                }
                self.books.pending_mission = Some(mission_id);
                (Operator::StartMission(steps), Some(reply))
            }
        };
        let (verdict, outs) = self.core.operate(self.clock.now().as_secs_f64(), op);
        let reply = match verdict {
            Ok(()) => reply,
            Err(r) => {
                self.books.pending_mission = None;
                if let Some(reply) = reply {
                    let _ = reply.send(OpOutcome::Refused(r));
                }
                None
            }
        };
        self.carry_out(outs, reply).await;
        self.publish();
    }

    /// One step of the core with `input`, its outputs carried out, the control state recorded
    /// once a second and published.
    async fn step(&mut self, input: Input) {
        let sample = match &input {
            Input::Telemetry(t) => Some(*t),
            _ => None,
        };
        let outs = self.core.step(self.clock.now().as_secs_f64(), input);
        self.carry_out(outs, None).await;
        if let Some(t) = sample {
            self.feed_coverage(&t);
        }
        let now_s = self.clock.now().as_secs_f64();
        if self.books.publishing(Topic::Control) && now_s - self.books.last_control_s >= 1.0 {
            self.books.last_control_s = now_s;
            let ns = self.books.ns(self.clock);
            self.books.publish(Topic::Control, ns, &ControlJson::from(&self.core.snapshot()));
        }
        self.publish();
        if let Some((started, late)) = self.tick_started.take() {
            self.stats.tick(late, started.elapsed());
        }
    }

    /// A telemetry sample into the run's coverage map (made at the run's first sample, on the
    /// pipeline the core planned with, from what an earlier station stored of it); its changes
    /// handed on once a second.
    fn feed_coverage(&mut self, t: &protocol::Telemetry) {
        let Some(run) = self.books.run else { return };
        if self.books.coverage.as_ref().is_none_or(|l| l.run != run) {
            let Some(m) = self.core.mission() else { return };
            let earlier: Vec<_> = std::mem::take(&mut self.books.rec.carried.coverage)
                .into_iter()
                .filter(|r| r.run_id == run)
                .collect();
            let segment = self.books.at_ms(self.clock);
            let profile = self.core.traction_monitor().profile();
            self.books.coverage =
                coverage::Live::new(run, segment, self.books.rec.jet, profile, &m.steps, &earlier);
        }
        let now_s = self.clock.now().as_secs_f64();
        let Some(live) = self.books.coverage.as_mut() else { return };
        // The core's chainage (odometry carried over robot restarts), at the robot's instant.
        let chainage_m = self.core.traction().map_or(f64::from(t.odometry_m), |x| x.chainage_m);
        live.feed(
            t.robot_time.as_secs_f64(),
            chainage_m,
            f64::from(t.arm_rpm),
            f64::from(t.jet_pressure_pa) / 1e5,
        );
        if now_s - live.last_s >= coverage::EVERY_S {
            live.last_s = now_s;
            self.books.coverage_changes(self.clock);
        }
    }

    /// Shutting down, the link still up: stop the robot, hold the winch, pause the mission
    /// (recorded as `stopped`), then finish the recording. Heartbeats go on meanwhile, so the
    /// robot sees an orderly stop rather than a lost link.
    async fn stop(
        mut self,
        written: Option<watch::Receiver<Option<WinchSetpoint>>>,
        mut beat: tokio::time::Interval,
    ) {
        self.books.stopping = true;
        let (_, outs) = self.core.operate(self.clock.now().as_secs_f64(), Operator::Shutdown);
        self.carry_out(outs, None).await;
        let link = self.link.clone();
        let sequence = self.stop_sequence(written);
        let beating = async {
            loop {
                beat.tick().await;
                link.heartbeat();
            }
        };
        tokio::select! {
            () = sequence => {}
            () = beating => {}
        }
    }

    async fn stop_sequence(&mut self, mut written: Option<watch::Receiver<Option<WinchSetpoint>>>) {
        let clock = self.clock;
        let (in_flight, books) = (&mut self.in_flight, &mut self.books);
        let drain = async {
            while let Some((ended, _)) = in_flight.next().await {
                for (cmd, result) in ended {
                    books.command_ended(&cmd, &result, clock);
                }
            }
        };
        if tokio::time::timeout(SHUTDOWN_WAIT, drain).await.is_err() {
            tracing::warn!("shutting down: the robot did not confirm its stop within {SHUTDOWN_WAIT:?}");
        }
        // The robot stands (or did not say so in time): now brake the winch.
        let outs = self.core.lock_winch_for_shutdown(clock.now().as_secs_f64());
        self.carry_out(outs, None).await;
        // The winch held: wait for the drive to acknowledge LOCK, and a period to act on it.
        if let Some(w) = written.as_mut() {
            let locked = async { w.wait_for(|sp| *sp == Some(WinchSetpoint::Lock)).await.is_ok() };
            if tokio::time::timeout(SHUTDOWN_WAIT, locked).await == Ok(true) {
                clock.sleep(PERIOD).await;
            } else {
                tracing::warn!("shutting down: the winch drive did not acknowledge LOCK");
            }
        }
        self.publish();
        if let Some(closing) = self.books.close_recording(clock) {
            self.books.closing.push(closing);
        }
        for closing in std::mem::take(&mut self.books.closing) {
            let _ = closing.await;
        }
        if let Err(e) = self.books.rec.store.flush().await {
            tracing::error!("shutting down: the last records were not written: {e}");
        }
    }
}
