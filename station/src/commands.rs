//! The command table, sans-IO: ids, timeouts, resends with a bounded count, and one final
//! result for every command. The link task owns one per session and feeds it acks and time;
//! whoever submitted a command gets its result through the token it left (a `oneshot` in the
//! station, anything in tests).
//!
//! Invariant: a command ends exactly once — done, rejected with the robot's reason, failed
//! after its tries, or failed because the link went down — and a resend reuses its id, so the
//! robot executes it at most once.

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
    /// The link went down before a final answer (not resent into a new session).
    LinkLost,
}

/// Timing and limits.
#[derive(Debug, Clone, Copy)]
pub struct TableConfig {
    /// Resend when no ack came within this, s.
    pub ack_timeout_s: f64,
    /// Frames per command at most (first send included).
    pub max_tries: u32,
    /// An accepted command (e.g. a stop still decelerating) must finish within this, s.
    pub finish_timeout_s: f64,
}

impl Default for TableConfig {
    fn default() -> Self {
        TableConfig { ack_timeout_s: 0.25, max_tries: 5, finish_timeout_s: 30.0 }
    }
}

/// Counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct TableStats {
    /// Commands submitted.
    pub submitted: u64,
    /// Resends.
    pub resends: u64,
    /// Ended done.
    pub done: u64,
    /// Ended rejected.
    pub rejected: u64,
    /// Ended without an answer.
    pub no_answer: u64,
    /// Ended by a link loss.
    pub link_lost: u64,
}

struct Pending<T> {
    command: Command,
    token: T,
    tries: u32,
    last_sent_s: f64,
    accepted_at_s: Option<f64>,
}

/// The table.
pub struct CommandTable<T> {
    cfg: TableConfig,
    next: u32,
    pending: BTreeMap<CommandId, Pending<T>>,
    stats: TableStats,
}

impl<T> CommandTable<T> {
    /// An empty table; ids start at 1.
    pub fn new(cfg: TableConfig) -> CommandTable<T> {
        CommandTable { cfg, next: 1, pending: BTreeMap::new(), stats: TableStats::default() }
    }

    /// Counters so far.
    pub fn stats(&self) -> TableStats {
        self.stats
    }

    /// Commands without a final result.
    pub fn in_flight(&self) -> usize {
        self.pending.len()
    }

    /// Register a command; returns the frame to send now.
    pub fn submit(&mut self, now_s: f64, command: Command, token: T) -> CommandFrame {
        let id = CommandId(self.next);
        self.next = self.next.wrapping_add(1).max(1);
        self.pending
            .insert(id, Pending { command, token, tries: 1, last_sent_s: now_s, accepted_at_s: None });
        self.stats.submitted += 1;
        CommandFrame { id, command }
    }

    /// An ack arrived; returns the command's token and result if it is final.
    pub fn on_ack(&mut self, now_s: f64, ack: &Ack) -> Option<(T, CommandResult)> {
        let p = self.pending.get_mut(&ack.id)?; // late or duplicate ack: already final
        let result = match ack.status {
            AckStatus::Accepted | AckStatus::InProgress => {
                p.accepted_at_s.get_or_insert(now_s);
                return None;
            }
            AckStatus::Done => {
                self.stats.done += 1;
                CommandResult::Done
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
        let mut resend = Vec::new();
        let mut expired = Vec::new();
        for (id, p) in self.pending.iter_mut() {
            match p.accepted_at_s {
                Some(at) if now_s - at > self.cfg.finish_timeout_s => expired.push(*id),
                Some(_) => {}
                None if now_s - p.last_sent_s >= self.cfg.ack_timeout_s => {
                    if p.tries >= self.cfg.max_tries {
                        expired.push(*id);
                    } else {
                        p.tries += 1;
                        p.last_sent_s = now_s;
                        self.stats.resends += 1;
                        resend.push(CommandFrame { id: *id, command: p.command });
                    }
                }
                None => {}
            }
        }
        let failed = expired
            .into_iter()
            .map(|id| {
                let p = self.pending.remove(&id).expect("present");
                self.stats.no_answer += 1;
                (p.token, CommandResult::NoAnswer { tries: p.tries })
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
        let mut t =
            CommandTable::new(TableConfig { ack_timeout_s: 0.25, max_tries: 3, finish_timeout_s: 5.0 });
        let a = t.submit(0.0, Command::Stop, "a").id;
        let b = t.submit(0.0, Command::Stop, "b").id;
        let c = t.submit(0.0, Command::Stop, "c").id;
        let d = t.submit(0.0, Command::Stop, "d").id;
        assert_eq!(t.on_ack(0.1, &ack(a, AckStatus::Done)), Some(("a", CommandResult::Done)));
        assert_eq!(t.on_ack(0.2, &ack(a, AckStatus::Done)), None, "a late duplicate ack is ignored");
        assert!(matches!(
            t.on_ack(0.1, &ack(b, AckStatus::Rejected(Reject::Unavailable))),
            Some(("b", CommandResult::Rejected { .. }))
        ));
        // d is accepted and still running: not resent, finishes later.
        assert_eq!(t.on_ack(0.1, &ack(d, AckStatus::Accepted)), None);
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
        let e = t.submit(2.0, Command::Stop, "e");
        assert!(e.id.0 > d.0, "ids keep increasing");
        assert_eq!(t.fail_all(), [("e", CommandResult::LinkLost)]);
        assert_eq!(t.in_flight(), 0);
        let s = t.stats();
        assert_eq!(
            (s.submitted, s.done, s.rejected, s.no_answer, s.link_lost, s.resends),
            (5, 2, 1, 1, 1, 2)
        );
    }

    #[test]
    fn an_accepted_command_that_never_finishes_fails_after_its_finish_timeout() {
        let mut t =
            CommandTable::new(TableConfig { ack_timeout_s: 0.25, max_tries: 3, finish_timeout_s: 5.0 });
        let a = t.submit(0.0, Command::Stop, ()).id;
        t.on_ack(0.1, &ack(a, AckStatus::InProgress));
        assert!(t.poll(4.0).1.is_empty());
        assert_eq!(t.poll(5.2).1.len(), 1);
    }
}
