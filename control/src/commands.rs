//! The command table, sans-IO: ids, timeouts, resends with a bounded count, and one final
//! result for every command. The link task owns one per session and feeds it acks and time;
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
use serde::Serialize;
use std::collections::BTreeMap;

/// How a command ended.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "result", rename_all = "snake_case")]
pub enum CommandResult {
    /// The robot reports it done.
    Done,
    /// The robot refused it; nothing was executed.
    Rejected {
        /// The robot's reason.
        #[serde(skip)]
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
        #[serde(skip)]
        by: CommandId,
        /// That command was a stop (`Stop`, `EmergencyStop`), not a newer one of the same slot.
        #[serde(skip)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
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
mod tests {
    use super::*;

    fn ack(id: CommandId, status: AckStatus) -> Ack {
        Ack { id, status }
    }

    #[test]
    fn a_command_ends_once_done_rejected_unanswered_or_lost() {
        let mut t = CommandTable::new(TableConfig { max_tries: 3, ..TableConfig::default() });
        let a = t.submit(0.0, Command::Stop, "a").0.id;
        let b = t.submit(0.0, Command::Stop, "b").0.id;
        let c = t.submit(0.0, Command::Stop, "c").0.id;
        let d = t.submit(0.0, Command::Stop, "d").0.id;
        // (Answers within 10 ms: a fast link, so the ack timeout stays at its floor.)
        assert_eq!(t.on_ack(0.01, &ack(a, AckStatus::Done)), Some(("a", CommandResult::Done)));
        assert_eq!(t.on_ack(0.02, &ack(a, AckStatus::Done)), None, "a late duplicate ack is ignored");
        assert!(matches!(
            t.on_ack(0.01, &ack(b, AckStatus::Rejected(Reject::Unavailable))),
            Some(("b", CommandResult::Rejected { .. }))
        ));
        // d is accepted and still running: not resent before its status query, finishes later.
        assert_eq!(t.on_ack(0.01, &ack(d, AckStatus::Accepted)), None);
        // c gets no answer: resent with its id at 0.25 and 0.5, failed at 0.75.
        let (r1, f1) = t.poll(0.25);
        assert_eq!(r1.iter().map(|f| f.id).collect::<Vec<_>>(), [c]);
        assert!(f1.is_empty());
        let (r2, _) = t.poll(0.5);
        assert_eq!(r2.len(), 1);
        let (r3, f3) = t.poll(0.75);
        assert!(r3.is_empty());
        assert_eq!(f3, [("c", CommandResult::NoAnswer { tries: 3 })]);
        assert_eq!(t.on_ack(1.0, &ack(d, AckStatus::Done)), Some(("d", CommandResult::Done)));
        let (e, _) = t.submit(2.0, Command::Stop, "e");
        assert!(e.id.0 > d.0, "ids keep increasing");
        assert_eq!(t.fail_all(), [("e", CommandResult::LinkLost)]);
        assert_eq!(t.in_flight(), 0);
        let s = t.stats();
        assert_eq!(
            (s.submitted, s.done, s.rejected, s.no_answer, s.link_lost, s.resends),
            (5, 2, 1, 1, 1, 2)
        );
    }

    /// Poll every 50 ms from `from` to `to` (as the link's watchdog does); the frames resent.
    fn poll_until<T>(
        t: &mut CommandTable<T>,
        from: f64,
        to: f64,
    ) -> (Vec<CommandFrame>, Vec<(T, CommandResult)>) {
        let (mut resent, mut ended) = (Vec::new(), Vec::new());
        let mut now = from;
        while now <= to + 1e-9 {
            let (r, e) = t.poll(now);
            resent.extend(r);
            ended.extend(e);
            now += 0.05;
        }
        (resent, ended)
    }

    #[test]
    fn an_accepted_command_that_never_finishes_fails_after_its_deadline() {
        let mut t = CommandTable::new(TableConfig::default());
        let a = t.submit(0.0, Command::Stop, ()).0.id;
        t.on_ack(0.1, &ack(a, AckStatus::Accepted));
        // Asked about once a second, never failed before the stop's deadline.
        let (queries, ended) = poll_until(&mut t, 0.15, 0.1 + FINISH_STOP_S - 0.1);
        assert!(ended.is_empty());
        assert!(queries.iter().all(|f| f.id == a));
        assert!((28..=30).contains(&queries.len()), "{} status queries", queries.len());
        // A repeated Accepted (the robot answering a query) does not extend it.
        t.on_ack(20.0, &ack(a, AckStatus::Accepted));
        let (_, ended) = poll_until(&mut t, 0.1 + FINISH_STOP_S - 0.05, 0.1 + FINISH_STOP_S + 0.1);
        assert!(matches!(ended[..], [((), CommandResult::Unfinished { .. })]), "{ended:?}");
        assert_eq!(t.stats().unfinished, 1);
    }

    #[test]
    fn in_progress_extends_the_deadline_and_a_lost_done_is_recovered_by_a_status_query() {
        let mut t = CommandTable::new(TableConfig::default());
        let a = t.submit(0.0, Command::SetArm { rpm: 20.0 }, "a").0.id;
        t.on_ack(0.05, &ack(a, AckStatus::Accepted));
        // InProgress every 5 s for 60 s: six times the plain deadline, never failed.
        let mut now = 0.05;
        while now < 60.0 {
            let (_, ended) = poll_until(&mut t, now + 0.05, now + 5.0);
            assert!(ended.is_empty(), "ended at {now}: {ended:?}");
            now += 5.0;
            t.on_ack(now, &ack(a, AckStatus::InProgress));
        }
        // The robot's Done is lost; the next status query is answered with Done.
        let (queries, ended) = poll_until(&mut t, now + 0.05, now + STATUS_QUERY_S + 0.05);
        assert!(ended.is_empty());
        assert_eq!(queries.iter().map(|f| f.id).collect::<Vec<_>>(), [a]);
        assert_eq!(t.on_ack(now + 1.1, &ack(a, AckStatus::Done)), Some(("a", CommandResult::Done)));
    }

    /// Issue 11, finding 8: at 700 ms of latency each way every command ended "no answer"
    /// (the ack timeout was a fixed 0.25 s against a 1.4 s round trip).
    #[test]
    fn the_ack_timeout_follows_a_slow_round_trip_within_its_bounds() {
        let mut t: CommandTable<()> = CommandTable::new(TableConfig::default());
        assert_eq!(t.ack_timeout_s(), ACK_TIMEOUT_S, "no sample yet: the floor");
        for _ in 0..20 {
            t.observe_rtt(0.002);
        }
        assert_eq!(t.ack_timeout_s(), ACK_TIMEOUT_S, "a fast link keeps the floor");
        for _ in 0..20 {
            t.observe_rtt(1.4);
        }
        let rto = t.ack_timeout_s();
        assert!(rto > 1.4 && rto <= ACK_TIMEOUT_MAX_S, "{rto}");
        // A command over that link is not resent before its ack can be back, and ends done.
        let a = t.submit(0.0, Command::SetArm { rpm: 20.0 }, ()).0.id;
        let (resent, ended) = poll_until(&mut t, 0.05, 1.4);
        assert!(resent.is_empty() && ended.is_empty(), "{resent:?} {ended:?}");
        assert_eq!(t.on_ack(1.4, &ack(a, AckStatus::Done)), Some(((), CommandResult::Done)));
        assert_eq!(t.stats().resends, 0);
        // An e-stop is resent at the short timeout all the same, and given as long as others.
        let e = t.submit(2.0, Command::EmergencyStop, ()).0.id;
        let (resent, ended) = poll_until(&mut t, 2.05, 3.0);
        assert!(resent.len() >= 3 && resent.iter().all(|f| f.id == e) && ended.is_empty(), "{resent:?}");
        assert_eq!(t.on_ack(3.4, &ack(e, AckStatus::Done)), Some(((), CommandResult::Done)));
        for _ in 0..50 {
            t.observe_rtt(30.0);
        }
        assert_eq!(t.ack_timeout_s(), ACK_TIMEOUT_MAX_S, "bounded however slow");
    }

    #[test]
    fn a_preload_may_take_a_minute() {
        assert!(
            finish_deadline_s(&Command::SetPreload {
                frame: protocol::WheelFrame::Front,
                target: protocol::PreloadTarget::CompressionM(0.05)
            }) >= 60.0
        );
    }

    /// Issue 23, finding 1: a drive the robot had not answered was resent after an
    /// acknowledged stop, and the robot (which had never seen its id) drove. A stop ends every
    /// lower motion command at once, and none is sent again.
    #[test]
    fn a_stop_supersedes_every_lower_motion_command_and_nothing_of_them_is_sent_again() {
        let mut t = CommandTable::new(TableConfig::default());
        let drive = t.submit(0.0, Command::Drive { velocity_m_s: 0.0167 }, "drive").0.id;
        let arm = t.submit(0.0, Command::SetArm { rpm: 20.0 }, "arm").0.id;
        let preload = t
            .submit(
                0.0,
                Command::SetPreload {
                    frame: protocol::WheelFrame::Front,
                    target: protocol::PreloadTarget::CompressionM(0.03),
                },
                "preload",
            )
            .0
            .id;
        let bend = t.submit(0.0, Command::SetBend { curvature_per_m: 0.0, centre_rad: 0.0 }, "bend").0.id;
        let (stop, ended) = t.submit(0.1, Command::Stop, "stop");
        assert!(stop.id.0 > drive.0 && stop.id.0 > arm.0, "ids strictly increase");
        assert_eq!(
            ended,
            [
                ("drive", CommandResult::Superseded { by: stop.id, by_stop: true }),
                ("arm", CommandResult::Superseded { by: stop.id, by_stop: true })
            ]
        );
        assert_eq!(t.on_ack(0.15, &ack(stop.id, AckStatus::Done)), Some(("stop", CommandResult::Done)));
        // Three seconds on: only what does not move anything is resent; never the drive.
        let (resent, _) = poll_until(&mut t, 0.2, 3.0);
        assert!(resent.iter().all(|f| f.id == preload || f.id == bend), "{resent:?}");
        assert!(!resent.iter().any(|f| matches!(f.command, Command::Drive { .. })));
        // A late ack of the superseded drive is no news.
        assert_eq!(t.on_ack(3.1, &ack(drive, AckStatus::Done)), None);
        assert_eq!(t.stats().superseded, 2);
        // The robot's own refusal of a stale command is the same outcome.
        let d2 = t.submit(4.0, Command::Drive { velocity_m_s: 0.01 }, "d2").0.id;
        let refused = ack(d2, AckStatus::Rejected(Reject::Superseded { by: stop.id }));
        assert_eq!(
            t.on_ack(4.01, &refused),
            Some(("d2", CommandResult::Superseded { by: stop.id, by_stop: true }))
        );
    }

    /// Issue 23, finding 2: one stop id went out in 12–13 frames after a late handshake (the
    /// round trip had raised the ack timeout, and a stop's budget grew with it). Every id gets
    /// at most `max_tries` frames, however slow the round trip.
    #[test]
    fn no_id_goes_out_in_more_than_max_tries_frames_however_slow_the_round_trip() {
        let mut t = CommandTable::new(TableConfig::default());
        // A handshake answered 0.8 s late, then nothing more from the robot.
        t.observe_rtt(0.8);
        assert!(t.ack_timeout_s() > 2.0);
        let mut frames: std::collections::BTreeMap<CommandId, u32> = Default::default();
        for c in [
            Command::Stop,
            Command::EmergencyStop,
            Command::SetArm { rpm: 0.0 },
            Command::GetParam { id: protocol::ParamId(1) },
        ] {
            *frames.entry(t.submit(0.0, c, ()).0.id).or_default() += 1;
        }
        let (resent, ended) = poll_until(&mut t, 0.05, 30.0);
        for f in &resent {
            *frames.entry(f.id).or_default() += 1;
        }
        assert!(frames.values().all(|n| *n == MAX_TRIES), "frames per id: {frames:?}");
        assert_eq!(ended.len(), 4);
        assert!(ended.iter().all(|(_, r)| *r == CommandResult::NoAnswer { tries: MAX_TRIES }), "{ended:?}");
    }

    /// WIRE.md S3 (a helper's review of v3): `SetArm 20` whose frame was lost, then `SetArm 0`
    /// done; the resend of the first would switch the arm on again. A newer command of the same
    /// slot supersedes an older one, which is never sent again; an e-stop is never superseded.
    #[test]
    fn a_newer_command_of_the_same_slot_supersedes_an_older_one() {
        let mut t = CommandTable::new(TableConfig::default());
        let on = t.submit(0.0, Command::SetArm { rpm: 20.0 }, "on").0.id;
        let front = t
            .submit(
                0.0,
                Command::SetPreload {
                    frame: protocol::WheelFrame::Front,
                    target: protocol::PreloadTarget::CompressionM(0.03),
                },
                "front",
            )
            .0
            .id;
        let (off, ended) = t.submit(0.1, Command::SetArm { rpm: 0.0 }, "off");
        assert_eq!(ended, [("on", CommandResult::Superseded { by: off.id, by_stop: false })]);
        let (rear, ended) = t.submit(
            0.1,
            Command::SetPreload {
                frame: protocol::WheelFrame::Rear,
                target: protocol::PreloadTarget::CompressionM(0.03),
            },
            "rear",
        );
        assert!(ended.is_empty(), "another frame's preload is another slot: {ended:?}");
        let estop = t.submit(0.1, Command::EmergencyStop, "estop").0.id;
        let (_, ended) = t.submit(0.1, Command::Stop, "stop");
        assert!(ended.is_empty(), "nothing in motion, and a stop never supersedes a stop: {ended:?}");
        let (resent, _) = poll_until(&mut t, 0.2, 2.0);
        assert!(resent.iter().all(|f| f.id != on), "{resent:?}");
        assert!(
            resent.iter().any(|f| f.id == estop)
                && resent.iter().any(|f| f.id == front)
                && resent.iter().any(|f| f.id == rear.id)
        );
        // The robot's refusal naming a newer arm command is not a stop's.
        let a = t.submit(3.0, Command::SetArm { rpm: 25.0 }, "a").0.id;
        let r = t.on_ack(3.01, &ack(a, AckStatus::Rejected(Reject::Superseded { by: CommandId(a.0 + 7) })));
        assert_eq!(r, Some(("a", CommandResult::Superseded { by: CommandId(a.0 + 7), by_stop: false })));
    }
}
