//! The rules judged on the whole run's log: ack sequences (C2), the robot's heartbeat gaps
//! (W1) and its frame numbering (Q1).

use super::*;

impl Tester {
    /// C2, W1, Q2 over the whole run.
    pub(super) fn whole_run(&mut self) {
        self.ack_sequences();
        self.heartbeat_gaps();
        self.seq_without_gaps();
    }

    /// C2: every id's acks follow one of the allowed sequences (a resend's repeated ack
    /// repeats the latest one, so a repeated Done or Accepted is allowed).
    fn ack_sequences(&mut self) {
        use std::collections::BTreeMap;
        let mut by_id: BTreeMap<u32, Vec<AckStatus>> = BTreeMap::new();
        for (_, e) in &self.log {
            if let Uplink::Ack(a) = &e.msg {
                by_id.entry(a.id.0).or_default().push(a.status);
            }
        }
        let mut bad = Vec::new();
        for (id, acks) in &by_id {
            let mut finished: Option<AckStatus> = None;
            for s in acks {
                match (finished, s) {
                    (Some(f), s) if *s != f => {
                        bad.push(format!("id {id}: {} after the final {}", ack_text(s), ack_text(&f)));
                        break;
                    }
                    (Some(_), _) => {}
                    (None, s) if s.is_final() => finished = Some(*s),
                    (None, _) => {}
                }
            }
        }
        self.check(
            "C2",
            "5.3",
            "every id's acks follow an allowed sequence",
            Some(bad.is_empty()),
            if bad.is_empty() {
                format!("{} ids, {} acks", by_id.len(), by_id.values().map(Vec::len).sum::<usize>())
            } else {
                bad.join("; ")
            },
        );
    }

    /// W1: heartbeats at most 1.5 periods apart, as the robot sends them: judged on the
    /// robot's own clock in each heartbeat (`robot_time`), so the line's and this host's
    /// delays are not counted against it; 95 % of the gaps within 300 ms, none over 550 ms.
    fn heartbeat_gaps(&mut self) {
        let beats: Vec<f64> = self
            .log
            .iter()
            .filter_map(|(_, e)| match &e.msg {
                Uplink::Heartbeat(h) => Some(h.robot_time.as_secs_f64()),
                _ => None,
            })
            .collect();
        let mut gaps: Vec<f64> = beats.windows(2).map(|w| w[1] - w[0]).filter(|g| *g >= 0.0).collect();
        gaps.sort_by(f64::total_cmp);
        let p95 = gaps.get(gaps.len().saturating_sub(1) * 95 / 100).copied();
        let worst = gaps.last().copied();
        let arrived: Vec<Instant> =
            self.log.iter().filter(|(_, e)| matches!(e.msg, Uplink::Heartbeat(_))).map(|(t, _)| *t).collect();
        let arrival_worst = arrived.windows(2).map(|w| w[1] - w[0]).max();
        self.check(
            "W1",
            "5.8",
            "robot heartbeats every 200 ms (≤ 300 ms apart)",
            Some(p95.is_some_and(|g| g <= 0.3) && worst.is_some_and(|g| g <= 0.55)),
            format!(
                "{} heartbeats; by the robot's clock 95 % of the gaps within {}, the longest {} (arriving here: the longest {})",
                beats.len(),
                p95.map_or("-".into(), |g| ms(Duration::from_secs_f64(g))),
                worst.map_or("-".into(), |g| ms(Duration::from_secs_f64(g))),
                arrival_worst.map_or("-".into(), ms)
            ),
        );
    }

    /// Q1/Q2: the robot's own numbering has no gaps on this link.
    fn seq_without_gaps(&mut self) {
        let mut gaps = 0u64;
        let mut resets = 0u64;
        for w in self.log.windows(2) {
            let n = w[1].1.seq.0.wrapping_sub(w[0].1.seq.0.wrapping_add(1));
            if n == 0 {
                continue;
            }
            if n < 1 << 31 { gaps += u64::from(n) } else { resets += 1 }
        }
        self.check(
            "Q1",
            "5.2",
            "the robot's seq counts +1 per frame",
            Some(gaps == 0 && resets == 0),
            format!("{} frames, {gaps} missing, {resets} jumps back", self.log.len()),
        );
    }
}
