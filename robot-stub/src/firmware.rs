//! The robot's firmware as a sans-IO state machine: frames and ticks in, messages out, time
//! passed in. It does what a real robot's firmware does: the handshake, command validation
//! with reasons, acknowledgements, duplicate detection, the link-loss failsafe, heartbeats and
//! periodic telemetry. The async server in [`crate::server`] only moves bytes.

use crate::plant::{Plant, PreloadGoal};
use protocol::params::{self, ParamInfo};
use protocol::*;
use std::collections::VecDeque;

/// A deliberate breach of WIRE.md, for testing `station conformance` (each must be caught by
/// the rule that names it). `--misbehave NAME` on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Misbehave {
    /// A resent command id is executed again (and acked as if new).
    DuplicateExec,
    /// A `Stop` accepted while moving never gets its final `Done`.
    NoFinalAck,
    /// The link-loss watchdog latches after twice its time.
    LateWatchdog,
    /// The `HelloAck` carries a fingerprint other than the protocol's (and accepts).
    LieFingerprint,
    /// A `Drive` is executed while a failsafe is latched.
    DriveInFailsafe,
    /// A stale command (below the latest stop, or below the latest of its slot) is executed.
    NoSupersede,
    /// `SetParam` is answered `Done` with no `Param`.
    NoParamEcho,
}

impl Misbehave {
    /// Every kind, with its command-line name.
    pub const ALL: [(Misbehave, &'static str); 7] = [
        (Misbehave::DuplicateExec, "duplicate-exec"),
        (Misbehave::NoFinalAck, "no-final-ack"),
        (Misbehave::LateWatchdog, "late-watchdog"),
        (Misbehave::LieFingerprint, "lie-fingerprint"),
        (Misbehave::DriveInFailsafe, "drive-in-failsafe"),
        (Misbehave::NoSupersede, "no-supersede"),
        (Misbehave::NoParamEcho, "no-param-echo"),
    ];
}

impl std::str::FromStr for Misbehave {
    type Err = String;
    fn from_str(s: &str) -> Result<Misbehave, String> {
        Misbehave::ALL.iter().find(|(_, n)| *n == s).map(|(m, _)| *m).ok_or_else(|| {
            let names: Vec<_> = Misbehave::ALL.iter().map(|(_, n)| *n).collect();
            format!("unknown misbehaviour {s:?}; one of {}", names.join(", "))
        })
    }
}

/// Firmware limits and timings.
#[derive(Debug, Clone)]
pub struct FirmwareConfig {
    /// Station heartbeat silence that latches `LINK_LOSS`, s.
    pub link_timeout_s: f64,
    /// Telemetry frames per second.
    pub telemetry_rate_hz: f64,
    /// Robot heartbeat period, s.
    pub heartbeat_period_s: f64,
    /// Speed limit, m/s (5 m/min).
    pub max_speed_m_s: f64,
    /// Drive acceleration limit, m/s².
    pub max_accel_m_s2: f64,
    /// Arm speed range when running, rpm.
    pub arm_rpm_range: (f64, f64),
    /// Jet pressure limit, Pa.
    pub max_jet_pressure_pa: f64,
    /// Usable spring compression, m.
    pub max_compression_m: f64,
    /// Highest normal-force target, N.
    pub max_normal_force_n: f64,
    /// Wheel–wall adhesion μ.
    pub wheel_mu: f64,
    /// The most telemetry the robot sends, Hz: a `SetParam` above it is applied as this and
    /// the `Param` answer says so (none: no cap below the parameter's limit).
    pub telemetry_rate_cap_hz: Option<f64>,
    /// Deliberate breaches of WIRE.md (none in a correct robot).
    pub misbehave: Vec<Misbehave>,
}

impl Default for FirmwareConfig {
    fn default() -> Self {
        FirmwareConfig {
            link_timeout_s: 1.5,
            telemetry_rate_hz: 50.0,
            heartbeat_period_s: 0.2,
            max_speed_m_s: domain::limits::MAX_SPEED_M_S,
            max_accel_m_s2: 0.05,
            arm_rpm_range: domain::limits::ARM_RPM,
            max_jet_pressure_pa: domain::limits::MAX_JET_PA,
            max_compression_m: domain::limits::COMPRESSION_MM.1 / 1000.0,
            max_normal_force_n: domain::limits::NORMAL_FORCE_N.1,
            wheel_mu: 0.5,
            telemetry_rate_cap_hz: None,
            misbehave: Vec::new(),
        }
    }
}

/// The plant's fixed integration step.
pub const PLANT_STEP: Micros = Micros(10_000);

/// Wheels turning without motion for this long latch the `STALL` failsafe, s.
pub const STALL_TIME_S: f64 = 2.0;

/// How many command ids the firmware remembers for duplicate detection.
pub const REMEMBERED_COMMANDS: usize = 64;

/// Observable counters, for tests and fault-injection checks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FirmwareCounters {
    /// Commands executed (not counting duplicates or rejections).
    pub executed: u64,
    /// Commands rejected.
    pub rejected: u64,
    /// Resends recognised as duplicates.
    pub duplicates: u64,
    /// Frames ignored because no handshake had been accepted.
    pub before_handshake: u64,
    /// Handshakes refused.
    pub refused: u64,
}

/// The firmware.
#[derive(Debug)]
pub struct Firmware {
    /// Limits and timings.
    pub cfg: FirmwareConfig,
    /// The body it drives.
    pub plant: Plant,
    /// An accepted handshake on the current link.
    session: bool,
    /// Mode, reported in telemetry and heartbeats.
    mode: Mode,
    /// Latched failsafes.
    failsafes: Failsafes,
    /// Last station heartbeat; `None` until the first one since boot (the watchdog is armed
    /// by the first heartbeat, so a robot powered up without a station just stands still).
    last_station_heartbeat: Option<Micros>,
    /// Time up to which the plant has been integrated.
    plant_time: Option<Micros>,
    /// Next telemetry due.
    next_telemetry: Micros,
    /// Next heartbeat due.
    next_heartbeat: Micros,
    /// Recently seen command ids and their latest status.
    seen: VecDeque<(CommandId, AckStatus)>,
    /// `Stop`s waiting for standstill to report `Done` (a second stop while braking does not
    /// overtake the first: both end `Done` at the stand).
    pending_stop: Vec<CommandId>,
    /// The session's latest `Stop` or `EmergencyStop` id: a motion command with a lower id is
    /// stale and refused `Superseded` (WIRE.md, "Order and supersession").
    last_stop: Option<CommandId>,
    /// The session's latest executed id of each slot: an unseen command of that slot with a
    /// lower id is stale (WIRE.md S3).
    last_of_slot: Vec<(Slot, CommandId)>,
    /// How long the wheels have been turning without the robot moving, s.
    stalled_s: f64,
    /// `Boot` has been reported.
    boot_reported: bool,
    /// Counters.
    pub counters: FirmwareCounters,
}

impl Firmware {
    /// A freshly booted robot at the entrance of the reference world (level profile).
    pub fn new(cfg: FirmwareConfig) -> Firmware {
        Firmware::with_plant(cfg, Plant::reference())
    }

    /// A freshly booted robot in the given world.
    pub fn with_plant(cfg: FirmwareConfig, plant: Plant) -> Firmware {
        Firmware {
            cfg,
            plant,
            session: false,
            mode: Mode::Idle,
            failsafes: Failsafes::NONE,
            last_station_heartbeat: None,
            plant_time: None,
            next_telemetry: Micros(0),
            next_heartbeat: Micros(0),
            seen: VecDeque::with_capacity(REMEMBERED_COMMANDS),
            pending_stop: Vec::new(),
            last_stop: None,
            last_of_slot: Vec::new(),
            stalled_s: 0.0,
            boot_reported: false,
            counters: FirmwareCounters::default(),
        }
    }

    /// Current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Latched failsafes.
    pub fn failsafes(&self) -> Failsafes {
        self.failsafes
    }

    fn misbehaves(&self, m: Misbehave) -> bool {
        self.cfg.misbehave.contains(&m)
    }

    /// An accepted handshake on the current link.
    pub fn handshaken(&self) -> bool {
        self.session
    }

    /// A new byte stream was attached (or the old one lost): a handshake is needed again.
    pub fn on_link_change(&mut self) {
        self.session = false;
    }

    /// Handle one received envelope.
    pub fn on_frame(&mut self, now: Micros, env: Envelope<Downlink>, out: &mut Vec<Uplink>) {
        match env.msg {
            Downlink::Hello(hello) => {
                let mut ack = HelloAck::answer(&hello);
                if self.misbehaves(Misbehave::LieFingerprint) {
                    ack.schema = Fingerprint(ack.schema.0 ^ 1);
                }
                if ack.accepted {
                    self.session = true;
                    self.seen.clear();
                    // A stop still coming to a stand goes on, but its final ack belongs to the
                    // ended session and is not sent in this one.
                    self.pending_stop.clear();
                    self.last_stop = None;
                    self.last_of_slot.clear();
                    // A handshake is a sign of life: restart the watchdog from here.
                    self.last_station_heartbeat = Some(now);
                    self.next_telemetry = now;
                    self.next_heartbeat = now;
                } else {
                    self.session = false;
                    self.counters.refused += 1;
                }
                out.push(Uplink::HelloAck(ack));
                if ack.accepted && !self.boot_reported {
                    self.boot_reported = true;
                    self.event(now, Severity::Info, EventKind::Boot, out);
                }
            }
            _ if !self.session => {
                self.counters.before_handshake += 1;
                // Report once per burst would need state; one event per frame is bounded by
                // the station's own send rate and tells an integrator exactly what is wrong.
                if self.counters.before_handshake == 1 {
                    self.event(now, Severity::Warning, EventKind::NotHandshaken, out);
                }
            }
            Downlink::Heartbeat(_) => self.last_station_heartbeat = Some(now),
            Downlink::Ping(p) => {
                out.push(Uplink::Pong(Pong { id: p.id, station_time: p.station_time, robot_time: now }))
            }
            Downlink::Command(CommandFrame { id, command }) => self.on_command(now, id, command, out),
        }
    }

    fn on_command(&mut self, now: Micros, id: CommandId, command: Command, out: &mut Vec<Uplink>) {
        if let Some(&(_, status)) = self.seen.iter().find(|(seen, _)| *seen == id)
            && !self.misbehaves(Misbehave::DuplicateExec)
        {
            self.counters.duplicates += 1;
            // A resent GetParam/SetParam repeats its Param (the value now) before the ack.
            if let Command::GetParam { id: p } | Command::SetParam { id: p, .. } = command
                && let Ok(v) = self.param(p)
            {
                out.push(Uplink::Param(v));
            }
            out.push(Uplink::Ack(Ack { id, status }));
            self.event(now, Severity::Info, EventKind::DuplicateCommand { id }, out);
            return;
        }
        // Refusals in this order: superseded, out of range, failsafe (WIRE.md C6). Stale: a
        // motion command below the latest stop (S1), or any command below the latest executed
        // one of its slot (S3); a stop is never stale.
        let is_stop = matches!(command, Command::Stop | Command::EmergencyStop);
        let by_stop = self.last_stop.filter(|stop| command.starts_motion() && id.0 < stop.0);
        let slot = command.slot();
        let by_slot = slot
            .and_then(|sl| self.last_of_slot.iter().find(|(s, _)| *s == sl).map(|(_, last)| *last))
            .filter(|last| !is_stop && id.0 < last.0);
        let result = match by_stop.or(by_slot) {
            Some(by) if !self.misbehaves(Misbehave::NoSupersede) => Err(Reject::Superseded { by }),
            _ => self.execute(now, id, command, out),
        };
        if let (Some(sl), Ok(_)) = (slot, &result) {
            match self.last_of_slot.iter_mut().find(|(s, _)| *s == sl) {
                Some(entry) if id.0 > entry.1.0 => entry.1 = id,
                Some(_) => {}
                None => self.last_of_slot.push((sl, id)),
            }
        }
        if matches!(command, Command::Stop | Command::EmergencyStop)
            && self.last_stop.is_none_or(|s| id.0 > s.0)
        {
            self.last_stop = Some(id);
        }
        let status = match result {
            Ok(status) => {
                self.counters.executed += 1;
                status
            }
            Err(reason) => {
                self.counters.rejected += 1;
                AckStatus::Rejected(reason)
            }
        };
        self.remember(id, status);
        out.push(Uplink::Ack(Ack { id, status }));
    }

    fn remember(&mut self, id: CommandId, status: AckStatus) {
        if let Some(entry) = self.seen.iter_mut().find(|(seen, _)| *seen == id) {
            entry.1 = status;
            return;
        }
        if self.seen.len() == REMEMBERED_COMMANDS {
            self.seen.pop_front();
        }
        self.seen.push_back((id, status));
    }

    fn motion_allowed(&self) -> Result<(), Reject> {
        if self.failsafes.is_empty() {
            Ok(())
        } else {
            Err(Reject::FailsafeActive { failsafes: self.failsafes })
        }
    }

    fn execute(
        &mut self,
        now: Micros,
        id: CommandId,
        command: Command,
        out: &mut Vec<Uplink>,
    ) -> Result<AckStatus, Reject> {
        let cfg = &self.cfg;
        match command {
            Command::Drive { velocity_m_s } => {
                let v = in_range(Field::VelocityMS, velocity_m_s, -cfg.max_speed_m_s, cfg.max_speed_m_s)?;
                if !self.misbehaves(Misbehave::DriveInFailsafe) {
                    self.motion_allowed()?;
                }
                self.plant.drive(v);
                // A stop still coming to a stand is overtaken by the newer drive: it ends now.
                for stop in std::mem::take(&mut self.pending_stop) {
                    let status = AckStatus::Rejected(Reject::Superseded { by: id });
                    self.remember(stop, status);
                    out.push(Uplink::Ack(Ack { id: stop, status }));
                }
                self.set_mode(now, if v == 0.0 { Mode::Stopping } else { Mode::Driving }, out);
                Ok(AckStatus::Done)
            }
            Command::Stop => {
                self.plant.drive(0.0);
                if self.plant.velocity_m_s == 0.0 {
                    if self.mode != Mode::Failsafe {
                        self.set_mode(now, Mode::Idle, out);
                    }
                    Ok(AckStatus::Done)
                } else {
                    self.pending_stop.push(id);
                    if self.mode != Mode::Failsafe {
                        self.set_mode(now, Mode::Stopping, out);
                    }
                    Ok(AckStatus::Accepted)
                }
            }
            Command::EmergencyStop => {
                self.raise(now, Failsafes::EMERGENCY_STOP, out);
                Ok(AckStatus::Done)
            }
            Command::ClearFailsafe { failsafes } => {
                let asked = failsafes.intersection(self.failsafes);
                let mut persisting = if self.plant.faults.leak {
                    asked.intersection(Failsafes::LEAK)
                } else {
                    Failsafes::NONE
                };
                // Undervoltage clears once the input is back above the minimum.
                if asked.contains(Failsafes::UNDERVOLTAGE) {
                    if self.plant.supply_voltage_v() < self.plant.tether.power.min_input_v {
                        persisting = persisting.union(Failsafes::UNDERVOLTAGE);
                    } else {
                        self.plant.browned_out = false;
                    }
                }
                if !persisting.is_empty() {
                    return Err(Reject::CausePersists { failsafes: persisting });
                }
                if !asked.is_empty() {
                    self.failsafes = self.failsafes.difference(asked);
                    self.event(now, Severity::Info, EventKind::FailsafeCleared { failsafes: asked }, out);
                    if self.failsafes.is_empty() {
                        self.set_mode(now, Mode::Idle, out);
                    }
                }
                Ok(AckStatus::Done)
            }
            Command::SetPreload { frame, target } => {
                let goal = match target {
                    PreloadTarget::CompressionM(c) => PreloadGoal::Compression(in_range(
                        Field::PreloadCompressionM,
                        c,
                        0.0,
                        cfg.max_compression_m,
                    )?),
                    PreloadTarget::NormalForceN(f) => PreloadGoal::NormalForce(in_range(
                        Field::PreloadNormalForceN,
                        f,
                        0.0,
                        cfg.max_normal_force_n,
                    )?),
                };
                let i = match frame {
                    WheelFrame::Front => 0,
                    WheelFrame::Rear => 1,
                };
                self.plant.preload_goal[i] = goal;
                Ok(AckStatus::Done)
            }
            Command::SetArm { rpm } => {
                let (lo, hi) = cfg.arm_rpm_range;
                let r = if rpm == 0.0 { 0.0 } else { in_range(Field::ArmRpm, rpm, lo, hi)? };
                if r != 0.0 {
                    self.motion_allowed()?;
                }
                self.plant.arm_rpm = r;
                Ok(AckStatus::Done)
            }
            // Turning the jet off never fails: its pressure is not read (WIRE.md section 6).
            Command::SetJet { on: false, .. } => {
                self.plant.jet_pressure_pa = 0.0;
                Ok(AckStatus::Done)
            }
            Command::SetJet { on: true, pressure_pa } => {
                let p = in_range(Field::JetPressurePa, pressure_pa, 0.0, cfg.max_jet_pressure_pa)?;
                self.motion_allowed()?;
                self.plant.jet_pressure_pa = p;
                Ok(AckStatus::Done)
            }
            Command::SetBend { curvature_per_m, centre_rad } => {
                // Moves nothing: accepted in any mode, also during a failsafe.
                let k = in_range(
                    Field::BendCurvature,
                    curvature_per_m,
                    0.0,
                    1.0 / crate::profile::BEND_RADIUS_MIN_M,
                )?;
                if !centre_rad.is_finite() {
                    return Err(Reject::OutOfRange {
                        field: Field::BendCentreRad,
                        value: centre_rad,
                        min: 0.0,
                        max: std::f32::consts::TAU,
                    });
                }
                self.plant.bend_told = (k > 0.0).then(|| (1.0 / k, f64::from(centre_rad)));
                Ok(AckStatus::Done)
            }
            Command::GetParam { id } => {
                let value = self.param(id)?;
                out.push(Uplink::Param(value));
                Ok(AckStatus::Done)
            }
            Command::SetParam { id, value } => {
                let current = self.param(id)?;
                if !current.writable {
                    return Err(Reject::ReadOnlyParam { id });
                }
                let v = in_range(Field::ParamValue, value, f64::from(current.min), f64::from(current.max))?;
                match id {
                    params::LINK_TIMEOUT_S => self.cfg.link_timeout_s = v,
                    params::TELEMETRY_RATE_HZ => {
                        self.cfg.telemetry_rate_hz =
                            self.cfg.telemetry_rate_cap_hz.map_or(v, |cap| v.min(cap))
                    }
                    params::MAX_ACCEL_M_S2 => self.cfg.max_accel_m_s2 = v,
                    params::WHEEL_MU => self.cfg.wheel_mu = v,
                    _ => return Err(Reject::ReadOnlyParam { id }),
                }
                if !self.misbehaves(Misbehave::NoParamEcho) {
                    out.push(Uplink::Param(self.param(id)?));
                }
                Ok(AckStatus::Done)
            }
        }
    }

    /// A parameter's value and limits.
    pub fn param(&self, id: ParamId) -> Result<ParamValue, Reject> {
        let info: &ParamInfo = params::by_id(id).ok_or(Reject::UnknownParam { id })?;
        let c = &self.cfg;
        let (value, min, max, writable) = match info.id {
            params::LINK_TIMEOUT_S => (c.link_timeout_s, 0.2, 30.0, true),
            params::TELEMETRY_RATE_HZ => (c.telemetry_rate_hz, 1.0, 100.0, true),
            params::MAX_SPEED_M_S => (c.max_speed_m_s, c.max_speed_m_s, c.max_speed_m_s, false),
            params::MAX_ACCEL_M_S2 => (c.max_accel_m_s2, 0.005, 0.2, true),
            params::MAX_JET_PRESSURE_PA => {
                (c.max_jet_pressure_pa, c.max_jet_pressure_pa, c.max_jet_pressure_pa, false)
            }
            params::WHEEL_MU => (c.wheel_mu, 0.05, 1.0, true),
            _ => return Err(Reject::UnknownParam { id }),
        };
        Ok(ParamValue { id, value: value as f32, min: min as f32, max: max as f32, writable })
    }

    /// Skip to `to` at once in steady motion ([`crate::plant::Plant::cruise`]), as if the station's
    /// heartbeats had kept coming (the dry run's long steps; see the station's lockstep).
    pub fn fast_forward(&mut self, to: Micros) {
        let from = self.plant_time.unwrap_or(to);
        if to.0 > from.0 {
            self.plant.cruise((to.0 - from.0) as f64 * 1e-6);
            self.plant_time = Some(to);
        }
        if self.last_station_heartbeat.is_some() {
            self.last_station_heartbeat = Some(to);
        }
    }

    /// Advance time: integrate the plant, run the watchdog, emit due telemetry and heartbeats.
    pub fn on_tick(&mut self, now: Micros, out: &mut Vec<Uplink>) {
        // The plant advances on a fixed grid of PLANT_STEP, whatever the tick spacing: the
        // same commands at the same simulated times give the same run at any speedup.
        let mut t = *self.plant_time.get_or_insert(now);
        let mut dt = 0.0;
        while t.0 + PLANT_STEP.0 <= now.0 {
            self.plant.step(PLANT_STEP.as_secs_f64(), self.cfg.max_accel_m_s2);
            t.0 += PLANT_STEP.0;
            dt += PLANT_STEP.as_secs_f64();
        }
        self.plant_time = Some(t);

        if let Some(last) = self.last_station_heartbeat {
            let silent = now.saturating_sub(last).as_secs_f64();
            let timeout_s =
                self.cfg.link_timeout_s * if self.misbehaves(Misbehave::LateWatchdog) { 2.0 } else { 1.0 };
            if silent > timeout_s && !self.failsafes.contains(Failsafes::LINK_LOSS) {
                self.raise(now, Failsafes::LINK_LOSS, out);
            }
        }
        // Stall: the drive asks for motion, the wheels turn, the robot does not move.
        let asked = self.plant.target_velocity_m_s.abs();
        if asked > 0.0 && self.plant.slip() > 0.8 && self.plant.velocity_m_s.abs() < 0.2 * asked {
            self.stalled_s += dt;
        } else {
            self.stalled_s = 0.0;
        }
        if self.stalled_s > STALL_TIME_S && !self.failsafes.contains(Failsafes::STALL) {
            self.raise(now, Failsafes::STALL, out);
        }
        if self.plant.faults.leak && !self.failsafes.contains(Failsafes::LEAK) {
            self.raise(now, Failsafes::LEAK, out);
        }
        if self.plant.browned_out && !self.failsafes.contains(Failsafes::UNDERVOLTAGE) {
            self.raise(now, Failsafes::UNDERVOLTAGE, out);
        }

        if self.plant.velocity_m_s == 0.0 && self.plant.target_velocity_m_s == 0.0 {
            self.plant.brake = true;
            for id in std::mem::take(&mut self.pending_stop) {
                if self.misbehaves(Misbehave::NoFinalAck) {
                    continue;
                }
                self.remember(id, AckStatus::Done);
                if self.session {
                    out.push(Uplink::Ack(Ack { id, status: AckStatus::Done }));
                }
            }
            if self.mode == Mode::Stopping {
                self.set_mode(now, Mode::Idle, out);
            }
        }

        if !self.session {
            return;
        }
        if now >= self.next_heartbeat {
            out.push(Uplink::Heartbeat(RobotHeartbeat {
                robot_time: now,
                mode: self.mode,
                failsafes: self.failsafes,
            }));
            self.next_heartbeat = advance(self.next_heartbeat, now, self.cfg.heartbeat_period_s);
        }
        if now >= self.next_telemetry {
            out.push(Uplink::Telemetry(self.telemetry(now)));
            self.next_telemetry = advance(self.next_telemetry, now, 1.0 / self.cfg.telemetry_rate_hz);
        }
    }

    /// Latch failsafes: drive off, brake, jet and arm off.
    fn raise(&mut self, now: Micros, f: Failsafes, out: &mut Vec<Uplink>) {
        let new = f.difference(self.failsafes);
        self.failsafes = self.failsafes.union(f);
        self.plant.halt();
        // A stop in progress ends `Done` once the robot stands (WIRE.md F2): on the next tick.
        self.set_mode(now, Mode::Failsafe, out);
        if !new.is_empty() {
            self.event(now, Severity::Critical, EventKind::FailsafeRaised { failsafes: new }, out);
        }
    }

    fn set_mode(&mut self, now: Micros, to: Mode, out: &mut Vec<Uplink>) {
        if self.mode != to {
            let from = self.mode;
            self.mode = to;
            self.event(now, Severity::Info, EventKind::ModeChanged { from, to }, out);
        }
    }

    fn event(&self, now: Micros, severity: Severity, kind: EventKind, out: &mut Vec<Uplink>) {
        if self.session {
            out.push(Uplink::Event(Event { robot_time: now, severity, kind }));
        }
    }

    /// The current telemetry sample.
    pub fn telemetry(&self, now: Micros) -> Telemetry {
        let p = &self.plant;
        let forces = p.wheel_forces_n();
        let torques = p.wheel_torques_nm();
        let ratios = p.wheel_ratios_driven();
        let wheel = |i: usize| WheelTelemetry {
            speed_m_s: (p.wheel_speed_m_s * ratios[i]) as f32,
            torque_nm: torques[i] as f32,
            compression_m: p.compression_m(i / 3) as f32,
            normal_force_n: forces[i] as f32,
        };
        Telemetry {
            robot_time: now,
            odometry_m: p.odometry_m as f32,
            speed_m_s: p.velocity_m_s as f32,
            wheels: core::array::from_fn(wheel),
            roll_rad: p.roll_rad as f32,
            pitch_rad: p.pitch_rad() as f32,
            arm_rpm: p.arm_rpm as f32,
            jet_pressure_pa: p.jet_pressure_pa as f32,
            supply_voltage_v: p.supply_voltage_v() as f32,
            supply_power_w: p.power_w() as f32,
            cabin_temp_c: [30.0, 35.0],
            leak: p.faults.leak,
            mode: self.mode,
            failsafes: self.failsafes,
            slip: p.slip() as f32,
        }
    }
}

/// The next due time after `now` on a grid of `period` seconds from `due`.
fn advance(due: Micros, now: Micros, period: f64) -> Micros {
    let p = Micros::from_secs_f64(period).0.max(1);
    let behind = now.0.saturating_sub(due.0) / p;
    Micros(due.0 + (behind + 1) * p)
}

/// `value` as f64 if finite and in `[min, max]`, else the rejection naming the field.
fn in_range(field: Field, value: f32, min: f64, max: f64) -> Result<f64, Reject> {
    let v = f64::from(value);
    // Compare in f32, as the wire carries f32: a limit sent back in a rejection is then exactly
    // the boundary a client may use.
    if value.is_finite() && value >= min as f32 && value <= max as f32 {
        Ok(v)
    } else {
        Err(Reject::OutOfRange { field, value, min: min as f32, max: max as f32 })
    }
}
