//! The one injected clock. Production is the wall clock (`speedup` 1); simulation runs it
//! `speedup` times faster. Every timer of the simulator and of the station in `--sim` goes
//! through one shared `Clock`, so a 1.5 s failsafe stays 1.5 s of simulated time at any
//! speedup. Built on `tokio::time::Instant`, so tests can pause and advance it.
//!
//! A **paced** clock ([`Clock::paced`], the station's `--sim`) is a virtual clock that runs at
//! most `speedup` times faster than wall time and never further ahead than its [`Keeper`]s
//! allow: each keeper (the simulated robot's tick, the station's link and control loops, the
//! bytes in flight between them) says since when it owes work, and time stops at that instant
//! plus [`Pace::ALLOWANCE`] until the work is done. A starved task (a loaded machine, a debug
//! build at 100×) therefore slows the simulation instead of being seen as a dead robot; time
//! lost while held is not made up afterwards. A keeper that owes nothing holds nothing, so a
//! real silence (a cut tether in the simulator) still runs on and is still detected.
//!
//! A debt that is never paid holds the clock for [`Pace::HOLD_LIMIT`] of the time the process
//! was seen running, not of wall time. [`Clock::pulse`] reads the clock every 5 ms of wall
//! time while the process runs, whatever the speedup; a stretch in which no task read it (the
//! process not scheduled, stopped, or its runtime blocked) counts as at most
//! [`Pace::STALL_GAP`], so a station that is not seen running keeps its debts held for as long
//! as that lasts, while a task that waits on clock time itself (the one cycle the limit is for)
//! still costs at most the limit. What it does not see: a process scheduled in slices closer
//! together than the gap but too short to do its work, or a task waiting on a slow disk while
//! the others run, is seen running, and a debt it owes can still expire.

pub mod paced_pipe;

use protocol::Micros;
use std::sync::Mutex;
use std::time::Duration;
use tokio::time::{Instant, Interval, MissedTickBehavior};

/// A monotonic clock running `speedup` times faster than the tokio clock.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    /// The tokio instant that is simulated time zero.
    origin: Instant,
    /// Simulated seconds per wall second.
    speedup: f64,
    /// The keepers of a paced clock (one per process run: leaked so that the clock stays
    /// `Copy` like an `Instant`).
    pace: Option<&'static Pace>,
}

/// The shared state of a paced clock.
#[derive(Debug)]
pub struct Pace {
    state: Mutex<PaceState>,
}

#[derive(Debug)]
struct PaceState {
    /// Simulated seconds at `base_wall`.
    base_s: f64,
    base_wall: Instant,
    /// The last time handed out (the clock never goes back).
    last_s: f64,
    /// Per keeper slot: the clock time it holds the clock at (simulated seconds) and when it
    /// said so (in `awake` time), `None` when it holds nothing.
    owed: Vec<Option<(f64, Duration)>>,
    /// Slots free for reuse.
    free: Vec<usize>,
    /// Simulated seconds the clock was held back in total.
    held_s: f64,
    /// Debts given up after [`Pace::HOLD_LIMIT`] of awake time.
    expired: u64,
    /// When the clock was last read (wall); `None` before its first read.
    seen: Option<Instant>,
    /// Wall time the process was seen running: the gaps between reads of the clock, each
    /// counted up to [`Pace::STALL_GAP`].
    awake: Duration,
    /// Wall time beyond that: the process not seen running.
    stalled: Duration,
}

/// A paced clock's figures (see [`Clock::pace_stats`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PaceStats {
    /// Simulated seconds the clock was held back by late keepers.
    pub held_s: f64,
    /// Debts given up after [`Pace::HOLD_LIMIT`].
    pub expired: u64,
    /// Wall seconds in which no task read the clock beyond [`Pace::STALL_GAP`] at a time: the
    /// process not seen running.
    pub stalled_s: f64,
}

impl Pace {
    /// How far the clock may run past the oldest work owed. The allowances of a frame's path
    /// add up (the robot's tick, its pipe to the fault injector, the injector's queue, the
    /// pipe to the link: each holds from when it got the frame), so four of them and a tick
    /// (0.41 s) stay well under the link's timeout (1 s) and the robot's watchdog (1.5 s).
    pub const ALLOWANCE_S: f64 = 0.1;

    /// A debt holds the clock for at most this much awake time (wall time in which the
    /// process was seen running): a keeper that cannot pay because it waits on clock time
    /// itself (a paced line queue behind a full buffer) costs a stall, never a deadlock.
    /// Counted in [`Clock::pace_stats`].
    pub const HOLD_LIMIT: Duration = Duration::from_secs(2);

    /// The longest gap between two reads of the clock counted as awake time. A running
    /// process reads it at least every [`Pace::PULSE`] ([`Clock::pulse`]); a gap ten times as
    /// long is the process not scheduled.
    pub const STALL_GAP: Duration = Duration::from_millis(50);

    /// How often [`Clock::pulse`] reads a paced clock (wall time).
    pub const PULSE: Duration = Duration::from_millis(5);

    /// The time now, settled: when it would pass the cap, it stops there and runs on from
    /// there (`base` moves).
    fn settle(st: &mut PaceState, speedup: f64, wall: Instant) -> f64 {
        let gap = st.seen.map_or(Duration::ZERO, |seen| wall.saturating_duration_since(seen));
        let counted = gap.min(Pace::STALL_GAP);
        st.awake += counted;
        st.stalled += gap - counted;
        st.seen = Some(st.seen.map_or(wall, |seen| seen.max(wall)));
        let awake = st.awake;
        let mut cap = f64::INFINITY;
        let mut expired = false;
        for debt in st.owed.iter_mut() {
            match *debt {
                Some((_, said)) if awake.saturating_sub(said) > Pace::HOLD_LIMIT => {
                    *debt = None;
                    expired = true;
                }
                Some((t, _)) => cap = cap.min(t),
                None => {}
            }
        }
        if expired {
            // Given up: time runs on from where it was last seen, without a jump.
            st.expired += 1;
            st.base_s = st.last_s.max(st.base_s);
            st.base_wall = wall;
        }
        let free_run = st.base_s + wall.saturating_duration_since(st.base_wall).as_secs_f64() * speedup;
        let t = if free_run > cap {
            // (A hold below the time already handed out stops the clock where it is.)
            let at = cap.max(st.last_s);
            st.held_s += (free_run - at).max(0.0);
            st.base_s = at;
            st.base_wall = wall;
            st.base_s
        } else {
            free_run
        };
        st.last_s = st.last_s.max(t);
        st.last_s
    }
}

/// A participant in a paced clock's time: it says since when it owes work, and the clock waits
/// for it. On an unpaced clock it does nothing. Dropping it releases whatever it held.
#[derive(Debug)]
pub struct Keeper {
    clock: Clock,
    slot: usize,
}

impl Keeper {
    /// The longest period a loop is owed for when the timer keeps a longer one than asked.
    const MAX_KEPT_PERIOD_S: f64 = 0.2;

    /// Owe work since `since` (clock time), or none: the clock waits at `since` plus
    /// [`Pace::ALLOWANCE_S`].
    pub fn owe(&self, since: Option<Micros>) {
        self.hold_until(since.map(|t| Micros(t.0 + (Pace::ALLOWANCE_S * 1e6) as u64)));
    }

    /// Hold the clock at `until` (clock time) at the latest, or not at all.
    pub fn hold_until(&self, until: Option<Micros>) {
        if let Some(pace) = self.clock.pace {
            let mut st = pace.state.lock().unwrap_or_else(|e| e.into_inner());
            // Settle under the old cap first: a release must not hand out the held time.
            let wall = Instant::now();
            Pace::settle(&mut st, self.clock.speedup, wall);
            let said = st.awake;
            st.owed[self.slot] = until.map(|t| (t.as_secs_f64(), said));
        }
    }

    /// Owe the next round of a loop with this period (a [`Clock::interval`]), due one period
    /// after now: the period as the timer keeps it, which at a high speedup is tokio's 1 ms
    /// resolution times the speedup rather than the period asked for.
    pub fn owe_next(&self, period: Duration) {
        if self.clock.pace.is_some() {
            // (At most 0.2 s: beyond it, as at 1000x where the timer keeps 1 s, a tick's frames
            // would come further apart than the link's timeout allows.)
            let asked = period.as_secs_f64();
            let kept = (self.clock.wall_duration(period).as_secs_f64() * self.clock.speedup)
                .min(asked.max(Self::MAX_KEPT_PERIOD_S));
            self.owe(Some(Micros(self.clock.now().0 + (kept * 1e6) as u64)));
        }
    }

    /// Owe work that must be done within `span` of clock time from now (a request to a
    /// device that answers in milliseconds: time waits for the answer).
    pub fn owe_within(&self, span: Duration) {
        if self.clock.pace.is_some() {
            self.hold_until(Some(Micros(self.clock.now().0 + span.as_micros() as u64)));
        }
    }
}

impl Drop for Keeper {
    fn drop(&mut self) {
        if let Some(pace) = self.clock.pace {
            let mut st = pace.state.lock().unwrap_or_else(|e| e.into_inner());
            Pace::settle(&mut st, self.clock.speedup, Instant::now());
            st.owed[self.slot] = None;
            st.free.push(self.slot);
        }
    }
}

impl Clock {
    /// A clock starting now at zero.
    pub fn new(speedup: f64) -> Clock {
        assert!(speedup.is_finite() && speedup > 0.0, "speedup must be positive, got {speedup}");
        Clock { origin: Instant::now(), speedup, pace: None }
    }

    /// A paced clock starting now at zero: at most `speedup` times faster than wall time, and
    /// held back by its keepers (see the module's text). Meant for one per process run (the
    /// state is leaked, a few hundred bytes).
    pub fn paced(speedup: f64) -> Clock {
        let mut c = Clock::new(speedup);
        let state = PaceState {
            base_s: 0.0,
            base_wall: c.origin,
            last_s: 0.0,
            owed: Vec::new(),
            free: Vec::new(),
            held_s: 0.0,
            expired: 0,
            seen: None,
            awake: Duration::ZERO,
            stalled: Duration::ZERO,
        };
        c.pace = Some(Box::leak(Box::new(Pace { state: Mutex::new(state) })));
        c
    }

    /// Whether keepers hold this clock back.
    pub fn is_paced(&self) -> bool {
        self.pace.is_some()
    }

    /// A new keeper of this clock, owing nothing yet.
    pub fn keeper(&self) -> Keeper {
        let slot = match self.pace {
            Some(pace) => {
                let mut st = pace.state.lock().unwrap_or_else(|e| e.into_inner());
                match st.free.pop() {
                    Some(i) => i,
                    None => {
                        st.owed.push(None);
                        st.owed.len() - 1
                    }
                }
            }
            None => 0,
        };
        Keeper { clock: *self, slot }
    }

    /// Simulated seconds a paced clock was held back by its keepers so far (0 unpaced).
    pub fn held_s(&self) -> f64 {
        self.pace_stats().held_s
    }

    /// A paced clock's figures: simulated seconds held back, debts given up after
    /// [`Pace::HOLD_LIMIT`], wall seconds the process was not seen running (zeros unpaced).
    pub fn pace_stats(&self) -> PaceStats {
        self.pace.map_or(PaceStats::default(), |p| {
            let st = p.state.lock().unwrap_or_else(|e| e.into_inner());
            PaceStats { held_s: st.held_s, expired: st.expired, stalled_s: st.stalled.as_secs_f64() }
        })
    }

    /// Wall time in which the process was not seen running (see [`Pace::STALL_GAP`]), up to
    /// now: the gap since the last read of the clock counts (zero unpaced).
    pub fn stalled(&self) -> Duration {
        self.pace.map_or(Duration::ZERO, |p| {
            let mut st = p.state.lock().unwrap_or_else(|e| e.into_inner());
            Pace::settle(&mut st, self.speedup, Instant::now());
            st.stalled
        })
    }

    /// Read a paced clock every [`Pace::PULSE`] of wall time, forever: the evidence that the
    /// process runs, whatever the speedup and whichever of its loops are waiting (see the
    /// module's text). Spawn it beside the clock's keepers; on an unpaced clock it returns at
    /// once.
    pub async fn pulse(self) {
        if self.pace.is_none() {
            return;
        }
        let mut beat = tokio::time::interval(Pace::PULSE);
        beat.set_missed_tick_behavior(MissedTickBehavior::Delay);
        loop {
            beat.tick().await;
            let _ = self.now();
        }
    }

    /// The wall clock (speedup 1).
    pub fn wall() -> Clock {
        Clock::new(1.0)
    }

    /// Simulated seconds per wall second.
    pub fn speedup(&self) -> f64 {
        self.speedup
    }

    /// Time since the clock's origin.
    pub fn now(&self) -> Micros {
        match self.pace {
            None => Micros::from_secs_f64(self.origin.elapsed().as_secs_f64() * self.speedup),
            Some(pace) => {
                let mut st = pace.state.lock().unwrap_or_else(|e| e.into_inner());
                Micros::from_secs_f64(Pace::settle(&mut st, self.speedup, Instant::now()))
            }
        }
    }

    /// The wall duration of a span of clock time (never below 1 ms, tokio's timer resolution).
    pub fn wall_duration(&self, clock: Duration) -> Duration {
        clock.div_f64(self.speedup).max(Duration::from_millis(1))
    }

    /// Sleep for a span of clock time (on a paced clock, until that much clock time passed).
    pub async fn sleep(&self, clock: Duration) {
        if self.pace.is_none() {
            return tokio::time::sleep(clock.div_f64(self.speedup)).await;
        }
        let until = self.now().as_secs_f64() + clock.as_secs_f64();
        loop {
            let left = until - self.now().as_secs_f64();
            if left <= 0.0 {
                return;
            }
            tokio::time::sleep(Duration::from_secs_f64(left / self.speedup)).await;
        }
    }

    /// A ticker with a period of clock time. Missed ticks are delayed, not bunched: callers
    /// read [`Clock::now`] and integrate the real elapsed time.
    pub fn interval(&self, clock: Duration) -> Interval {
        let mut i = tokio::time::interval(self.wall_duration(clock));
        i.set_missed_tick_behavior(MissedTickBehavior::Delay);
        i
    }
}

#[cfg(test)]
mod tests;
