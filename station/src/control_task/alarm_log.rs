//! The recent alarm events the control task publishes, with a running total so a reader finds
//! the new ones even after the oldest were dropped.

use crate::control::Alarm;

/// Alarm events kept for the status document.
const RECENT_ALARMS: usize = 50;

/// The latest alarm events and a count of all of them, so a reader that last saw `seen`
/// events can tell which are new even after the oldest have been dropped.
#[derive(Debug, Clone, Default)]
pub struct AlarmLog {
    /// Alarm events since the station started.
    pub total: u64,
    /// The latest of them, newest last, at most [`RECENT_ALARMS`].
    pub recent: Vec<Alarm>,
}

impl AlarmLog {
    pub(super) fn push(&mut self, a: Alarm) {
        self.total += 1;
        self.recent.push(a);
        if self.recent.len() > RECENT_ALARMS {
            self.recent.remove(0);
        }
    }

    /// The events after the first `seen` (those dropped from the log are not returned).
    pub fn since(&self, seen: u64) -> &[Alarm] {
        let new = self.total.saturating_sub(seen).min(self.recent.len() as u64) as usize;
        &self.recent[self.recent.len() - new..]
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
        let new: Vec<_> = log.since(seen).iter().map(|a| a.reason.as_str()).collect();
        assert_eq!(new, ["1000", "1001"]);
        assert!(log.since(log.total).is_empty());
        assert_eq!(log.since(0).len(), RECENT_ALARMS, "what was dropped is not returned");
    }
}
