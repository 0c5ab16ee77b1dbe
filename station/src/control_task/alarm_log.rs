//! The recent alarm events and log events the control task publishes, with a running total so
//! a reader finds the new ones even after the oldest were dropped.

use crate::control::Alarm;

/// Alarm events kept for the status document.
const RECENT_ALARMS: usize = 50;
/// Events kept for a WebSocket client that connects.
const RECENT_EVENTS: usize = 100;

/// The latest alarm events.
pub type AlarmLog = Recent<Alarm, RECENT_ALARMS>;
/// The latest events of the log (alarms' phases, robots' events, notices), as stored.
pub type EventLog = Recent<crate::store::EventRow, RECENT_EVENTS>;

/// The latest `N` items and a count of all of them, so a reader that last saw `seen` items can
/// tell which are new even after the oldest have been dropped.
#[derive(Debug, Clone)]
pub struct Recent<T, const N: usize> {
    /// Items since the station started.
    pub total: u64,
    /// The latest of them, newest last, at most `N`.
    pub recent: std::collections::VecDeque<T>,
}

impl<T, const N: usize> Default for Recent<T, N> {
    fn default() -> Self {
        Recent { total: 0, recent: Default::default() }
    }
}

impl<T, const N: usize> Recent<T, N> {
    pub(super) fn push(&mut self, a: T) {
        self.total += 1;
        self.recent.push_back(a);
        if self.recent.len() > N {
            self.recent.pop_front();
        }
    }

    /// The items after the first `seen` (those dropped from the log are not returned).
    pub fn since(&self, seen: u64) -> impl Iterator<Item = &T> {
        let new = self.total.saturating_sub(seen).min(self.recent.len() as u64) as usize;
        self.recent.iter().skip(self.recent.len() - new)
    }
}

#[cfg(test)]
mod tests {
    use super::{AlarmLog, RECENT_ALARMS};
    use crate::control::{Alarm, AlarmKind, AlarmPhase, Severity};

    fn alarm(i: usize) -> Alarm {
        Alarm {
            kind: AlarmKind::Slip,
            severity: Severity::Warning,
            reason: format!("{i}"),
            phase: AlarmPhase::Raised,
        }
    }

    #[test]
    fn a_reader_finds_the_new_alarms_after_the_log_is_full() {
        let mut log = AlarmLog::default();
        for i in 0..RECENT_ALARMS + 10 {
            log.push(alarm(i));
        }
        assert_eq!(log.recent.len(), RECENT_ALARMS);
        let seen = log.total;
        log.push(alarm(1000));
        log.push(alarm(1001));
        let new: Vec<_> = log.since(seen).map(|a| a.reason.as_str()).collect();
        assert_eq!(new, ["1000", "1001"]);
        assert_eq!(log.since(log.total).count(), 0);
        assert_eq!(log.since(0).count(), RECENT_ALARMS, "what was dropped is not returned");
    }
}
