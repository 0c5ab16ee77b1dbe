//! The lockstep harness: the control core and the robot-stub plant stepped together in one
//! process, no I/O, no wall clock. Commands go to the firmware as protocol envelopes, winch
//! setpoints into the drive's registers (the same map the Modbus driver writes), telemetry
//! and winch readings back into the core. Scenario tests and the mission benchmark use it.

use crate::commands::CommandResult;
use crate::control::{Core, Input, Output, WinchReading};
use domain::winch::{decode_inputs, encode_setpoint};
use protocol::*;
use robot_stub::firmware::Firmware;
use robot_stub::winch::{WinchDrive, holding, input};

/// The plant's tick, µs.
const TICK_US: u64 = 10_000;

/// Core + plant in lockstep.
pub struct Lockstep {
    /// The station's control core.
    pub core: Core,
    /// The robot's firmware and plant.
    pub fw: Firmware,
    /// The winch drive's registers.
    pub winch: WinchDrive,
    /// Simulated time.
    pub now: Micros,
    next_id: u32,
    seq: u32,
    /// Every output of the core so far (alarms, commands, checkpoints), with its time (s).
    pub log: Vec<(f64, Output)>,
    /// Acks received, for counting.
    pub acks: Vec<Ack>,
    /// Commands sent and not yet final, by id (their results go back to the core).
    pending: std::collections::BTreeMap<u32, Command>,
    /// Station heartbeats on (a link cut stops them).
    pub link: bool,
    uplink: Vec<Uplink>,
}

impl Lockstep {
    /// A harness around a core and a firmware, link up and handshaken.
    pub fn new(core: Core, fw: Firmware) -> Lockstep {
        let mut h = Lockstep {
            core,
            fw,
            winch: WinchDrive::new(),
            now: Micros(0),
            next_id: 1,
            seq: 0,
            log: Vec::new(),
            acks: Vec::new(),
            pending: Default::default(),
            link: true,
            uplink: Vec::new(),
        };
        h.down(Downlink::Hello(Hello::ours()));
        h.feed(Input::LinkUp);
        h
    }

    fn down(&mut self, msg: Downlink) {
        self.seq = self.seq.wrapping_add(1);
        let env = Envelope { seq: Seq(self.seq), msg };
        self.fw.on_frame(self.now, env, &mut self.uplink);
    }

    /// Give the core an input and carry out its outputs.
    pub fn feed(&mut self, input: Input) {
        let outs = self.core.step(self.now.as_secs_f64(), input);
        self.carry_out(outs);
    }

    /// Carry out outputs of the core (for example those of [`Core::operate`]).
    pub fn carry_out(&mut self, outs: Vec<Output>) {
        let mut lost = Vec::new();
        for o in outs {
            match &o {
                Output::Robot(c) if self.link => {
                    let id = CommandId(self.next_id);
                    self.next_id += 1;
                    self.pending.insert(id.0, *c);
                    self.down(Downlink::Command(CommandFrame { id, command: *c }));
                }
                Output::Winch(sp) => {
                    // The same registers the Modbus driver writes.
                    self.winch
                        .write(holding::MODE, &encode_setpoint(*sp))
                        .expect("setpoint within the register limits");
                }
                // Given while the link is down: it fails at once, as the station's link does.
                Output::Robot(c) => lost.push(*c),
                _ => {}
            }
            self.log.push((self.now.as_secs_f64(), o));
        }
        for c in lost {
            self.feed(Input::CommandEnded(c, CommandResult::LinkLost));
        }
    }

    /// The winch drive's readings, decoded as the Modbus driver does.
    pub fn winch_reading(&self) -> WinchReading {
        decode_inputs(&self.winch.read_input(0, input::COUNT).expect("map")).expect("a full map")
    }

    /// Advance one plant tick (10 ms).
    pub fn tick(&mut self) {
        self.now = Micros(self.now.0 + TICK_US);
        if self.link && self.now.0.is_multiple_of(200_000) {
            let now = self.now;
            self.down(Downlink::Heartbeat(StationHeartbeat { station_time: now }));
        }
        self.winch.sync(&mut self.fw.plant, self.now.as_secs_f64());
        let now = self.now;
        self.fw.on_tick(now, &mut self.uplink);
        let up = std::mem::take(&mut self.uplink);
        if self.link {
            for m in up {
                match m {
                    Uplink::Telemetry(t) => self.feed(Input::Telemetry(t)),
                    Uplink::Ack(a) => {
                        self.acks.push(a);
                        let result = match a.status {
                            AckStatus::Done => Some(CommandResult::Done),
                            AckStatus::Rejected(reason) => Some(CommandResult::Rejected { reason }),
                            _ => None,
                        };
                        if let Some(result) = result
                            && let Some(c) = self.pending.remove(&a.id.0)
                        {
                            self.feed(Input::CommandEnded(c, result));
                        }
                    }
                    _ => {}
                }
            }
        }
        if self.now.0.is_multiple_of(100_000) {
            let w = self.winch_reading();
            self.feed(Input::Winch(w));
        }
        if self.now.0.is_multiple_of(1_000_000) {
            self.feed(Input::Tick);
        }
    }

    /// Run until `done` holds or `limit_s` of simulated time pass; returns whether it held.
    pub fn run_until(&mut self, limit_s: f64, mut done: impl FnMut(&Lockstep) -> bool) -> bool {
        let end = self.now.as_secs_f64() + limit_s;
        while self.now.as_secs_f64() < end {
            self.tick();
            if done(self) {
                return true;
            }
        }
        false
    }

    /// Skip `dt_s` of steady motion at once (rounded down to whole ticks): the plant cruises,
    /// the firmware takes the heartbeats as given, and the core gets a fresh telemetry sample
    /// and winch reading at once (so no silence is seen). For the dry run's long steps over
    /// stretches with nothing in them.
    pub fn fast_forward(&mut self, dt_s: f64) {
        let ticks = (dt_s * 1e6 / TICK_US as f64) as u64;
        if ticks == 0 {
            return;
        }
        // The core hears, at the new time: the drive's reading from before the jump (so the
        // drive is not silent), the robot's telemetry from after it, the drive's after it
        // (each consistent with what the core already knows: no false slack, no false loss).
        let before = self.winch_reading();
        self.now = Micros(self.now.0 + ticks * TICK_US);
        let now = self.now;
        self.fw.fast_forward(now);
        self.feed(Input::Winch(before));
        if self.link {
            self.down(Downlink::Heartbeat(StationHeartbeat { station_time: now }));
            let t = self.fw.telemetry(now);
            self.feed(Input::Telemetry(t));
        }
        self.winch.sync(&mut self.fw.plant, now.as_secs_f64());
        let after = self.winch_reading();
        self.feed(Input::Winch(after));
    }

    /// Cut the link (heartbeats and telemetry stop) or restore it.
    pub fn set_link(&mut self, up: bool) {
        if up && !self.link {
            self.link = true;
            self.down(Downlink::Hello(Hello::ours()));
            self.feed(Input::LinkUp);
        } else if !up && self.link {
            self.link = false;
            // The core learns of the loss first, then commands in flight end with the link, as
            // the station's command table ends them (the other order had a core still
            // thinking the link up resend them, each lost at once, without end).
            self.feed(Input::LinkDown);
            for (_, c) in std::mem::take(&mut self.pending) {
                self.feed(Input::CommandEnded(c, CommandResult::LinkLost));
            }
        }
    }
}
