//! The command table, sans-IO: ids, timeouts, resends with a bounded count, and one final
//! result for every command. The link task owns one (across sessions: a session's end fails
//! what it left with `link_lost`) and feeds it acks and time;
//! whoever submitted a command gets its result through the token it left (a `oneshot` in the
//! station, anything in tests).
//!
//! Invariant: a command ends exactly once — done, rejected with the robot's reason, failed
//! after its tries, superseded by a later stop, or failed because the link went down — and a
//! resend reuses its id, so the robot executes it at most once.
//!
//! Invariant (WIRE.md v3, "Order and supersession"): ids strictly increase, and a `Stop` or
//! `EmergencyStop` ends every motion command with a lower id still in the table as
//! `superseded`: none is sent again after the stop. At most `max_tries` frames go out for an
//! unanswered id, stops included; status queries of accepted commands are counted apart.

use protocol::{Ack, AckStatus, Command, CommandFrame, CommandId, Reject};
use std::collections::BTreeMap;

/// How a command ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CommandResult {
    /// The robot reports it done.
    Done,
    /// The robot refused it; nothing was executed.
    Rejected {
        /// The robot's reason.
        reason: Reject,
    },
    /// No final answer after every try.
    NoAnswer {
        /// Frames sent.
        tries: u32,
    },
    /// The robot accepted it but gave no final answer within the command's deadline (each
    /// `InProgress` extends it).
    Unfinished {
        /// Seconds since the last `Accepted` or `InProgress`.
        after_s: f64,
    },
    /// The link went down before a final answer (not resent into a new session).
    LinkLost,
    /// A later stop, or a later command of its slot, overtook it (it is never sent again), or
    /// the robot refused it as stale (`Rejected(Superseded)`): nothing of it was executed after
    /// the newer command.
    Superseded {
        /// The id of the command that overtook it.
        by: CommandId,
        /// That command was a stop (`Stop`, `EmergencyStop`), not a newer one of the same slot.
        by_stop: bool,
    },
}

impl CommandResult {
    /// snake_case name, for records and JSON.
    pub fn name(&self) -> &'static str {
        match self {
            CommandResult::Done => "done",
            CommandResult::Rejected { .. } => "rejected",
            CommandResult::NoAnswer { .. } => "no_answer",
            CommandResult::Unfinished { .. } => "unfinished",
            CommandResult::LinkLost => "link_lost",
            CommandResult::Superseded { .. } => "superseded",
        }
    }
}

/// Plain words: "done", "rejected: the robot holds latched failsafes: emergency_stop".
impl std::fmt::Display for CommandResult {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CommandResult::Done => f.write_str("done"),
            CommandResult::Rejected { reason } => write!(f, "rejected: {reason}"),
            CommandResult::NoAnswer { tries } => write!(f, "no answer after {tries} tries"),
            CommandResult::Unfinished { after_s } => {
                write!(f, "accepted but not finished within {after_s:.1} s")
            }
            CommandResult::LinkLost => f.write_str("the link went down before the robot answered"),
            CommandResult::Superseded { by, .. } => {
                write!(f, "superseded by the later command {}: never executed after it", by.0)
            }
        }
    }
}

/// Resend an unanswered command after this at least, s (WIRE.md's timer table). On a slower
/// link the timeout follows the measured round trip: SRTT + 4·RTTVAR (RFC 6298's estimator),
/// up to [`ACK_TIMEOUT_MAX_S`].
pub const ACK_TIMEOUT_S: f64 = 0.25;
/// The longest ack timeout, however slow the round trip, s.
pub const ACK_TIMEOUT_MAX_S: f64 = 3.0;
/// Frames per unanswered command at most, the first send included.
pub const MAX_TRIES: u32 = 5;
/// An accepted command's id is resent this often to ask for its final result (a lost `Done`
/// is recovered: the robot repeats its latest ack for an id it has seen), s.
pub const STATUS_QUERY_S: f64 = 1.0;

/// How long an accepted command may take to finish, s, counted from its `Accepted` and again
/// from every `InProgress`: a preload move may take a minute, a stop a few seconds.
pub fn finish_deadline_s(c: &Command) -> f64 {
    match c {
        Command::SetPreload { .. } => FINISH_PRELOAD_S,
        Command::Stop => FINISH_STOP_S,
        _ => FINISH_OTHER_S,
    }
}
/// [`finish_deadline_s`] of `SetPreload`.
pub const FINISH_PRELOAD_S: f64 = 90.0;
/// [`finish_deadline_s`] of `Stop`.
pub const FINISH_STOP_S: f64 = 30.0;
/// [`finish_deadline_s`] of every other command.
pub const FINISH_OTHER_S: f64 = 10.0;

/// Stop ids the table remembers (see [`CommandTable::on_ack`]).
const REMEMBERED_STOPS: usize = 16;

/// A command that sets something moving (WIRE.md S1): a stop supersedes these.
pub fn starts_motion(c: &Command) -> bool {
    c.starts_motion()
}

pub use protocol::Slot;

/// The command's slot (WIRE.md S3).
pub fn slot(c: &Command) -> Option<Slot> {
    c.slot()
}

/// Timing and limits.
#[derive(Debug, Clone, Copy)]
pub struct TableConfig {
    /// Resend when no ack came within this, s, at least (the round trip may make it longer).
    pub ack_timeout_s: f64,
    /// The ack timeout at most, s.
    pub ack_timeout_max_s: f64,
    /// Frames per command at most (first send included), before any ack.
    pub max_tries: u32,
    /// After an `Accepted`, resend the id this often to ask for the final result, s.
    pub status_query_s: f64,
    /// Scales [`finish_deadline_s`] (1 in the station; tests shorten it).
    pub finish_scale: f64,
}

impl Default for TableConfig {
    fn default() -> Self {
        TableConfig {
            ack_timeout_s: ACK_TIMEOUT_S,
            ack_timeout_max_s: ACK_TIMEOUT_MAX_S,
            max_tries: MAX_TRIES,
            status_query_s: STATUS_QUERY_S,
            finish_scale: 1.0,
        }
    }
}

/// Counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TableStats {
    /// Commands submitted.
    pub submitted: u64,
    /// Resends of unanswered commands.
    pub resends: u64,
    /// Resends of accepted commands, asking for their final result.
    pub status_queries: u64,
    /// Ended done.
    pub done: u64,
    /// Ended rejected.
    pub rejected: u64,
    /// Ended without an answer.
    pub no_answer: u64,
    /// Ended accepted but unfinished.
    pub unfinished: u64,
    /// Ended by a link loss.
    pub link_lost: u64,
    /// Ended superseded by a later stop (here, or refused as stale by the robot).
    pub superseded: u64,
}

struct Pending<T> {
    command: Command,
    token: T,
    tries: u32,
    last_sent_s: f64,
    /// Once accepted: when the last `Accepted`/`InProgress` came, and the deadline it set.
    accepted: Option<(f64, f64)>,
}

/// The table.
pub struct CommandTable<T> {
    cfg: TableConfig,
    next: u32,
    /// The latest stops' ids, to tell what a robot's `Superseded { by }` names.
    stops: std::collections::VecDeque<CommandId>,
    pending: BTreeMap<CommandId, Pending<T>>,
    stats: TableStats,
    rtt: RttEstimator,
}

/// The round trip as RFC 6298 estimates it (smoothed mean and mean deviation), from pongs and
/// the first ack of commands sent once (Karn: a resent command's ack says nothing sure).
#[derive(Debug, Clone, Copy, Default)]
struct RttEstimator {
    /// (SRTT, RTTVAR), s; `None` before the first sample.
    est: Option<(f64, f64)>,
}

impl RttEstimator {
    fn sample(&mut self, r: f64) {
        if !(r.is_finite() && r >= 0.0) {
            return;
        }
        self.est = Some(match self.est {
            None => (r, r / 2.0),
            Some((srtt, var)) => {
                let var = 0.75 * var + 0.25 * (srtt - r).abs();
                (0.875 * srtt + 0.125 * r, var)
            }
        });
    }

    fn timeout(&self, min_s: f64, max_s: f64) -> f64 {
        self.est.map_or(min_s, |(srtt, var)| (srtt + 4.0 * var).clamp(min_s, max_s.max(min_s)))
    }
}

impl<T> CommandTable<T> {
    /// An empty table; ids start at 1.
    pub fn new(cfg: TableConfig) -> CommandTable<T> {
        CommandTable {
            cfg,
            next: 1,
            stops: Default::default(),
            pending: BTreeMap::new(),
            stats: TableStats::default(),
            rtt: Default::default(),
        }
    }

    /// A measured round trip (a pong), s.
    pub fn observe_rtt(&mut self, rtt_s: f64) {
        self.rtt.sample(rtt_s);
    }

    /// The ack timeout now, s: [`TableConfig::ack_timeout_s`] at least, longer on a slow link.
    pub fn ack_timeout_s(&self) -> f64 {
        self.rtt.timeout(self.cfg.ack_timeout_s, self.cfg.ack_timeout_max_s)
    }

    /// Counters so far.
    pub fn stats(&self) -> TableStats {
        self.stats
    }

    /// Commands without a final result.
    pub fn in_flight(&self) -> usize {
        self.pending.len()
    }

    /// Register a command; returns the frame to send now and, for a stop, the motion
    /// commands it supersedes (ended here: none of them is sent again).
    pub fn submit(
        &mut self,
        now_s: f64,
        command: Command,
        token: T,
    ) -> (CommandFrame, Vec<(T, CommandResult)>) {
        let id = CommandId(self.next);
        // Ids strictly increase within a session; a table lives for the station's life, so
        // they increase across sessions too (u32: 13 years at 10 commands a second).
        self.next = self.next.saturating_add(1);
        let mut superseded = Vec::new();
        // A stop supersedes every motion command (S1); any command an older one of its slot
        // (S3). An e-stop is never superseded: nothing replaces it.
        let is_stop = matches!(command, Command::Stop | Command::EmergencyStop);
        let new_slot = slot(&command);
        // (A stop never replaces a stop: both end done at the stand.)
        let replaced = |old: &Command| {
            let old_stop = matches!(old, Command::Stop | Command::EmergencyStop);
            (is_stop && starts_motion(old))
                || (new_slot.is_some() && slot(old) == new_slot && !(old_stop && is_stop))
        };
        {
            let stale: Vec<CommandId> =
                self.pending.iter().filter(|(_, p)| replaced(&p.command)).map(|(k, _)| *k).collect();
            for k in stale {
                let p = self.pending.remove(&k).expect("present");
                self.stats.superseded += 1;
                superseded.push((p.token, CommandResult::Superseded { by: id, by_stop: is_stop }));
            }
        }
        if is_stop {
            if self.stops.len() == REMEMBERED_STOPS {
                self.stops.pop_front();
            }
            self.stops.push_back(id);
        }
        self.pending.insert(id, Pending { command, token, tries: 1, last_sent_s: now_s, accepted: None });
        self.stats.submitted += 1;
        (CommandFrame { id, command }, superseded)
    }

    /// An ack arrived; returns the command's token and result if it is final.
    pub fn on_ack(&mut self, now_s: f64, ack: &Ack) -> Option<(T, CommandResult)> {
        let p = self.pending.get_mut(&ack.id)?; // late or duplicate ack: already final
        if p.tries == 1 && p.accepted.is_none() {
            self.rtt.sample(now_s - p.last_sent_s);
        }
        let result = match ack.status {
            // The first acceptance starts the deadline; every `InProgress` restarts it.
            AckStatus::Accepted if p.accepted.is_some() => return None,
            AckStatus::Accepted | AckStatus::InProgress => {
                let deadline = now_s + finish_deadline_s(&p.command) * self.cfg.finish_scale;
                p.accepted = Some((now_s, deadline));
                return None;
            }
            AckStatus::Done => {
                self.stats.done += 1;
                CommandResult::Done
            }
            AckStatus::Rejected(Reject::Superseded { by }) => {
                self.stats.superseded += 1;
                CommandResult::Superseded { by, by_stop: self.stops.contains(&by) }
            }
            AckStatus::Rejected(reason) => {
                self.stats.rejected += 1;
                CommandResult::Rejected { reason }
            }
        };
        let p = self.pending.remove(&ack.id).expect("present");
        Some((p.token, result))
    }

    /// Time passed: frames to resend, and commands that ran out of tries.
    pub fn poll(&mut self, now_s: f64) -> (Vec<CommandFrame>, Vec<(T, CommandResult)>) {
        let ack_timeout_s = self.ack_timeout_s();
        // Asking an accepted command for its result is no use faster than the round trip.
        let status_query_s = self.cfg.status_query_s.max(ack_timeout_s);
        let floor_s = self.cfg.ack_timeout_s;
        let stop = |c: &Command| matches!(c, Command::Stop | Command::EmergencyStop);
        let resend_s = |c: &Command| if stop(c) { floor_s } else { ack_timeout_s };
        // The same budget for every id (WIRE.md): a stop that ran out of it ends `no_answer`
        // and the control core sends a new stop, with a new id.
        let max_tries = self.cfg.max_tries;
        let mut resend = Vec::new();
        let mut expired = Vec::new();
        for (id, p) in self.pending.iter_mut() {
            match p.accepted {
                Some((at, deadline)) if now_s >= deadline => {
                    expired.push((*id, CommandResult::Unfinished { after_s: now_s - at }))
                }
                // Accepted: ask for the final result now and then (a lost `Done` is answered
                // again, since the robot repeats its latest ack for a resent id).
                Some(_) if now_s - p.last_sent_s >= status_query_s => {
                    p.last_sent_s = now_s;
                    self.stats.status_queries += 1;
                    resend.push(CommandFrame { id: *id, command: p.command });
                }
                Some(_) => {}
                // The last frame is given the whole ack timeout (the round trip) before the
                // command ends unanswered: a stop's frames go out fast, its answer may be slow.
                None if p.tries >= max_tries && now_s - p.last_sent_s >= ack_timeout_s => {
                    expired.push((*id, CommandResult::NoAnswer { tries: p.tries }))
                }
                None if p.tries >= max_tries => {}
                // A stop is resent at the short timeout whatever the round trip (a lost e-stop
                // frame must not wait seconds; the robot knows a resent id).
                None if now_s - p.last_sent_s >= resend_s(&p.command) => {
                    p.tries += 1;
                    p.last_sent_s = now_s;
                    self.stats.resends += 1;
                    resend.push(CommandFrame { id: *id, command: p.command });
                }
                None => {}
            }
        }
        let failed = expired
            .into_iter()
            .map(|(id, result)| {
                let p = self.pending.remove(&id).expect("present");
                match result {
                    CommandResult::Unfinished { .. } => self.stats.unfinished += 1,
                    _ => self.stats.no_answer += 1,
                }
                (p.token, result)
            })
            .collect();
        (resend, failed)
    }

    /// The link went down: every pending command ends as `LinkLost`.
    pub fn fail_all(&mut self) -> Vec<(T, CommandResult)> {
        let all = std::mem::take(&mut self.pending);
        self.stats.link_lost += all.len() as u64;
        all.into_values().map(|p| (p.token, CommandResult::LinkLost)).collect()
    }
}

#[cfg(test)]
mod tests;
